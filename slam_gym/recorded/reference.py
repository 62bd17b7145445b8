"""Reference identities for the detections of a log without origin truth: a causal EKF-SLAM run on the real
detections alone (:class:`ReferenceAssociations`)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from ..backend import backend_from_scenario
from ..problem import CLUTTER, NEW
from ..scenarios import Scenario

__all__ = ["ReferenceAssociations"]


class ReferenceAssociations:
    """Reference landmark identities for a log without origin truth (Victoria Park), computed causally frame by frame.

    The log says nothing about which landmark (a Victoria Park tree) a detection came from. The labels here are those
    of a reference EKF-SLAM run on the real detections alone (no added clutter), on the env's own back-end and models:
    per frame, the globally nearest assignment (Hungarian on the squared Mahalanobis distance d2) among gated pairs,
    confirmed and tentative landmarks alike; an unassigned detection starts a new landmark when its d2 to every
    landmark exceeds ``new_gate`` and is discarded otherwise. The label of a detection is the id of the reference
    landmark it was assigned to or started; a discarded one gets the id of its nearest landmark (its most likely
    origin). Labels of frame k depend on frames 0..k only, so they are computed as far as a replay has gone and kept
    (by the source that owns them) for its later episodes.

    What the labels mean: an agent that follows them (the ``oracle``) reproduces the reference run; TPR is agreement
    with the reference, not accuracy against an unknown truth. Added clutter is known exactly (ORIGIN_CLUTTER), so TNR
    is exact. The oracle's TPR is not 1: the detections the reference discarded carry their nearest landmark's label,
    and the oracle, like the reference, leaves them out when they are outside the gate (or lose a conflict for their
    landmark), which the env counts as a missed association.
    """

    def __init__(self, scenario: Scenario, motion_model, sensor_model, initial_pose, times, seg_start, controls, dts,
                 det_start, detections, new_gate: float | None = None):
        self.scenario = scenario
        self.new_gate = float(chi2.ppf(1.0 - 1e-6, 2)) if new_gate is None else float(new_gate)
        self._times, self._seg_start, self._controls, self._dts = times, seg_start, controls, dts
        self._det_start, self._detections = det_start, detections
        self.backend = backend_from_scenario(scenario, motion_model, sensor_model)
        self.initial_pose = np.asarray(initial_pose, dtype=float)
        self.labels: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []  # the reference run's pose after each frame's update

    @property
    def det_start(self) -> np.ndarray:
        """(F + 1,) the replay's frame boundaries the labels are computed for: frame k's detections are rows
        ``det_start[k]:det_start[k + 1]``. A replay whose boundaries are a prefix of these can share the labels.
        A read-only view."""
        view = self._det_start.view()
        view.flags.writeable = False
        return view

    def __call__(self, k: int) -> np.ndarray:
        """(n_k,) labels of frame ``k``'s detections (file order)."""
        while len(self.labels) <= k:
            self._advance()
        return self.labels[k]

    def _advance(self):
        b, k = self.backend, len(self.labels)
        z = self._detections[self._det_start[k]:self._det_start[k + 1]]
        if k == 0:
            b.reset(self.initial_pose, frame=0, time=float(self._times[0]), z=z)
        else:
            s0, s1 = self._seg_start[k], self._seg_start[k + 1]
            b.next_frame(k, float(self._times[k]), self._controls[s0:s1], self._dts[s0:s1], z)
        p = b.problem()
        n, L = p.n_measurements, p.n_landmarks
        decisions = np.full(n, NEW, dtype=np.int64)
        labels = np.full(n, -1, dtype=np.int64)
        if L:
            d2 = np.where(np.isfinite(p.d2), p.d2, np.inf)
            cols = np.flatnonzero(p.gated.any(axis=0))
            if cols.size:
                cost = np.where(p.gated[:, cols], d2[:, cols], 1e12)
                r, c = linear_sum_assignment(cost)
                ok = p.gated[r, cols[c]]
                decisions[r[ok]] = p.landmark_ids[cols[c[ok]]]
            rest = np.flatnonzero(decisions == NEW)
            near = np.argmin(d2[rest], axis=1)
            ambiguous = d2[rest, near] <= self.new_gate
            decisions[rest[ambiguous]] = CLUTTER
            labels[rest[ambiguous]] = p.landmark_ids[near[ambiguous]]
        assoc = decisions >= 0
        labels[assoc] = decisions[assoc]
        result = b.apply(decisions)
        labels[result["new_rows"]] = result["created"]
        self.labels.append(labels)
        self.poses.append(b.pose)
