"""Mahalanobis nearest neighbour with chi-square gating and a new-landmark option, and its global variant.

Local (greedy) nearest neighbour
    Within each frame, the gated pairs (``d2 <= gate``) are taken in increasing order of their cost (the squared
    Mahalanobis distance d2, or ``d2 + ln det S`` with ``metric="likelihood"``); a pair is accepted when neither
    its measurement nor its landmark is taken yet. So each measurement gets its nearest free gated landmark and no
    landmark is taken twice in a frame (the classical NN of Bar-Shalom and Fortmann 1988, with conflicts resolved
    nearest first).

Global nearest neighbour (``global_assignment=True``)
    Within each frame, the optimal 2-D assignment of measurements to landmarks (one measurement per landmark)
    minimising the summed cost, where leaving a measurement unassociated costs ``miss_cost`` as CLUTTER and
    ``new_cost`` as NEW (default: equal to the miss cost), solved with ``scipy.optimize.linear_sum_assignment`` on
    the n x (L + n) matrix [pair costs | diagonal of min(miss cost, new cost)]; ungated pairs are forbidden. The
    default miss cost keeps a gated pair never worse than a miss on its own: the gate with the Mahalanobis metric,
    and with ``metric="likelihood"`` (pair cost d2 + ln det S, which the gate does not bound) the gate plus the
    largest ln det S among that measurement's gated pairs (the gate alone where it has none).

Measurements left without a landmark (after ``tentative="after"`` has offered them to tentative landmarks) become
NEW or CLUTTER by the rule of :mod:`agents._common`. In the global variant with unequal costs they take the cheaper
label instead, in every frame: CLUTTER where the miss is cheaper, else NEW (CLUTTER with ``new_landmarks=False``,
or where ``birth_density`` is below the clutter density, as in the shared rule). NN never defers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from slam_gym.problem import CLUTTER, NEW, AssociationProblem

from ._common import (TENTATIVE_RULES, UNDECIDED, check_problem, finish_decisions, frame_groups, is_number,
                      make_settings, pair_tentative, validate_fields)

__all__ = ["NNSettings", "NearestNeighbourAgent", "nn"]

_METRICS = ("mahalanobis", "likelihood")
_FORBIDDEN = 1e12  # cost of an ungated pair in the assignment matrix (never chosen: every row has a finite miss)


@dataclass(frozen=True)
class NNSettings:
    """Settings of :class:`NearestNeighbourAgent` / :func:`nn`.

    Attributes
    ----------
    global_assignment : optimal 2-D assignment per frame instead of greedy nearest-first
    metric : "mahalanobis" (d2) or "likelihood" (d2 + ln det S, the normalised distance)
    miss_cost : cost of leaving a measurement unassociated (CLUTTER) in the global assignment (None: the gate, plus
        the measurement's largest gated ln det S with the likelihood metric; see the module docstring)
    new_cost : cost of starting a landmark from it (NEW) in the global assignment (None: equal to miss_cost)
    new_landmarks : start a tentative landmark from a measurement outside every gate (see agents._common)
    birth_density : intensity of unmapped landmarks [m^-2]; None: no clutter check on NEW
    tentative : "together" (tentative landmarks are candidates like confirmed ones) or "after" (confirmed landmarks
        first; what they leave goes to gated tentative landmarks, nearest first): see agents._common
    """

    global_assignment: bool = False
    metric: str = "mahalanobis"
    miss_cost: float | None = None
    new_cost: float | None = None
    new_landmarks: bool = True
    birth_density: float | None = None
    tentative: str = "together"

    def __post_init__(self):
        validate_fields(self, [
            ("tentative", self.tentative in TENTATIVE_RULES, f"must be one of {TENTATIVE_RULES}"),
            ("global_assignment", isinstance(self.global_assignment, bool), "must be True or False"),
            ("metric", self.metric in _METRICS, f"must be one of {_METRICS}"),
            ("miss_cost", self.miss_cost is None or is_number(self.miss_cost), "must be None or a finite number"),
            ("new_cost", self.new_cost is None or is_number(self.new_cost), "must be None or a finite number"),
            ("new_landmarks", isinstance(self.new_landmarks, bool), "must be True or False"),
            ("birth_density", self.birth_density is None or is_number(self.birth_density, 0.0),
             "must be None or a finite number >= 0"),
        ])


def _pair_costs(problem: AssociationProblem, rows: np.ndarray, metric: str, confirmed_only: bool = False):
    """(len(rows), L) cost of each pair, inf outside the gate (and, with ``confirmed_only``, for tentative ones), and
    (len(rows),) the largest ln det S among each row's gated pairs with the likelihood metric (0 where it has none;
    None with the Mahalanobis metric)."""
    d2 = problem.d2[rows]
    cost = d2.copy()
    ok = d2 <= problem.gate
    if confirmed_only:
        ok = ok & np.asarray(problem.landmark_confirmed, dtype=bool)[None, :]
    log_det_max = None
    if metric == "likelihood":
        S = problem.S[rows]
        det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
        log_det = np.log(np.where(det > 0, det, 1.0))
        cost = np.where(det > 0, d2 + log_det, np.inf)
        usable = ok & np.isfinite(cost)
        log_det_max = np.where(usable, log_det, -np.inf).max(axis=1, initial=-np.inf)
        log_det_max = np.where(np.isfinite(log_det_max), log_det_max, 0.0)  # no gated pair: no correction
    return np.where(ok, cost, np.inf), log_det_max


def _label_costs(problem: AssociationProblem, s: NNSettings, log_det_max, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(m,) miss and new costs of the global assignment for m rows whose largest gated ln det S is ``log_det_max``
    (None with the Mahalanobis metric)."""
    miss = np.full(m, problem.gate if s.miss_cost is None else float(s.miss_cost))
    if s.miss_cost is None and log_det_max is not None:
        miss += log_det_max
    new = miss if s.new_cost is None else np.full(m, float(s.new_cost))
    return miss, new


def _decide(problem: AssociationProblem, s: NNSettings) -> np.ndarray:
    n, L = problem.n_measurements, problem.n_landmarks
    out = np.full(n, UNDECIDED, dtype=np.int64)
    # the global variant's label costs of each row: where they differ, an unassociated row takes the cheaper label
    unequal = np.zeros(n, dtype=bool)
    new_cheaper = np.zeros(n, dtype=bool)
    for rows in frame_groups(problem) if n else ():
        cost, log_det_max = _pair_costs(problem, rows, s.metric, s.tentative == "after")
        if s.global_assignment:
            miss, new = _label_costs(problem, s, log_det_max, rows.size)
            unequal[rows] = new != miss
            new_cheaper[rows] = new < miss
        if not np.isfinite(cost).any():
            continue
        if s.global_assignment:
            m = rows.size
            big = np.full((m, m), _FORBIDDEN)
            np.fill_diagonal(big, np.minimum(miss, new))
            C = np.concatenate([np.where(np.isfinite(cost), cost, _FORBIDDEN), big], axis=1)
            r, c = linear_sum_assignment(C)
            keep = (c < L) & np.isfinite(cost[r, np.minimum(c, L - 1)])
            out[rows[r[keep]]] = problem.landmark_ids[c[keep]]
        else:
            ii, cc = np.nonzero(np.isfinite(cost))
            order = np.lexsort((cc, ii, cost[ii, cc]))  # nearest first; ties by measurement, then landmark
            used_i = np.zeros(rows.size, dtype=bool)
            used_c = np.zeros(L, dtype=bool)
            for k in order:
                i, c = ii[k], cc[k]
                if not (used_i[i] or used_c[c]):
                    used_i[i] = used_c[c] = True
                    out[rows[i]] = problem.landmark_ids[c]
    if s.tentative == "after" and n and L:
        pair_tentative(problem, out)
    left = (out == UNDECIDED) & unequal
    if left.any():
        allow_new = s.new_landmarks and not (s.birth_density is not None and s.birth_density < problem.clutter_density)
        out[left] = np.where(new_cheaper[left] & allow_new, NEW, CLUTTER)
    return finish_decisions(problem, out, s.new_landmarks, s.birth_density)


def nn(problem: AssociationProblem, **settings) -> np.ndarray:
    """Nearest-neighbour decisions (n,) for a problem: landmark ids, NEW or CLUTTER. Settings: :class:`NNSettings`."""
    s = make_settings(NNSettings, "nn", settings)
    return _decide(check_problem(problem, "nn"), s)


class NearestNeighbourAgent:
    """Mahalanobis nearest neighbour (``nn``), local or global; see the module docstring.

    References: Bar-Shalom and Fortmann, *Tracking and Data Association*, 1988; the NN baseline of Wijesoma et al.,
    IEEE T-RO 22(2), 2006.
    """

    name = "nn"

    def __init__(self, **settings):
        self.settings = make_settings(NNSettings, "nn", settings)
        self._steps = 0
        self._assoc = 0

    def reset(self, seed: int | None = None) -> None:
        self._steps = 0
        self._assoc = 0

    def act(self, problem: AssociationProblem) -> np.ndarray:
        d = _decide(check_problem(problem, "nn"), self.settings)
        self._steps += 1
        self._assoc += int(np.sum(d >= 0))
        return d

    def stats(self) -> dict:
        return {"steps": self._steps, "associations": self._assoc}
