"""ACFR Victoria Park as an environment: laser tree detections, speed and steering, GPS (``SlamGym/VictoriaPark-v0``).

Without the data ``gym.make`` raises :class:`~slam_gym.datasets.DataNotFoundError` saying what to download where.

References
----------
Guivant and Nebot, IEEE T-RA 17(3), 2001, pp. 242-257; the PHD-SLAM settings used here: Kaltiokallio et al.,
IEEE T-RO 40, 2024 (``specs/phd-slam-3.md``, "Victoria Park in the same code").
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from .. import datasets, models
from ..backend import backend_from_scenario
from ..env import SlamGymEnv
from ..kernels import load as load_kernels
from ..problem import CLUTTER, NEW
from ..scenarios import Scenario
from .source import RECORDED_FIELDS, RecordedSource, episode_frames, frames_from_detections, in_view, zero_order_hold

__all__ = ["VICTORIA_PARK_SCENARIO", "VictoriaParkSource", "ReferenceAssociations", "VictoriaParkEnv",
           "GPS_MATCH_WINDOW", "VICTORIA_PARK_INITIAL_HEADING", "VICTORIA_PARK_INPUT_PERIOD"]

GPS_MATCH_WINDOW = 0.025  #: [s] a Victoria Park scan is scored against a GPS fix at most this far from it in time
VICTORIA_PARK_INPUT_PERIOD = 0.025  #: [s] nominal period of the Victoria Park speed and steering samples (40 Hz)

#: [rad] heading of the Victoria Park laser at the first scan in the frame of ``gps.dat``. The log does not record it:
#: the GPS file's frame is the ACFR GPS frame (x = east, y = north) rotated by -33.0 deg (fitted here against
#: the RFS-SLAM ``GPS.txt`` copy) and translated; PHD-SLAM 3.0's code starts at 35.5 deg in the unrotated frame, i.e.
#: 2.5 deg here.
VICTORIA_PARK_INITIAL_HEADING = float(np.deg2rad(2.5))

#: The PHD-SLAM 3.0 Victoria Park settings (specs/phd-slam-3.md): detections kept if r <= 50 m and
#: |bearing| <= 85 deg; Poisson(5) clutter uniform in range and bearing; p_D = 0.7 (1 - r / 50);
#: R = diag(1 m, 1 deg)^2; Q_u = diag(1 m/s, 4 deg)^2 per input sample (40 Hz); Q_n = diag(1e-9, 1e-9, 1e-18).
VICTORIA_PARK_SCENARIO = Scenario(
    name="VictoriaPark",
    **RECORDED_FIELDS,
    n_landmarks=0,
    world_box=(-150.0, 250.0, -150.0, 250.0),
    speed=3.0,
    dt=0.214,
    motion="ackermann",
    wheelbase=datasets.VICTORIA_PARK_VEHICLE.wheelbase,
    control_noise=(1.0, float(np.deg2rad(4.0))),
    pose_noise=(float(np.sqrt(1e-9)), float(np.sqrt(1e-9)), 1e-9),
    range_noise=1.0,
    bearing_noise=float(np.deg2rad(1.0)),
    max_range=50.0,
    half_fov=float(np.deg2rad(85.0)),
    p_detect=0.7,
    p_detect_model="linear",
    clutter_model="range_bearing",
    clutter_density=0.0,
    clutter_rate=5.0,
    max_measurements=64,
)


class ReferenceAssociations:
    """Reference tree identities for Victoria Park, computed causally frame by frame.

    The data set says nothing about which tree a detection came from. The labels here are those of a reference
    EKF-SLAM run on the real detections alone (no added clutter), on the env's own back-end and models: per frame,
    the globally nearest assignment (Hungarian on the squared Mahalanobis distance d2) among gated pairs, confirmed and
    tentative landmarks alike; an unassigned detection starts a new landmark when its d2 to every landmark exceeds
    ``new_gate`` and is discarded otherwise. The label of a detection is the id of the reference landmark it was
    assigned to or started; a discarded one gets the id of its nearest landmark (its most likely origin). Labels of
    frame k depend on frames 0..k only, so they are computed as far as a replay has gone and kept for later episodes.

    What the labels mean: an agent that follows them (the ``oracle``) reproduces the reference run; TPR is agreement
    with the reference, not accuracy against an unknown truth. Added clutter is known exactly (ORIGIN_CLUTTER), so TNR
    is exact. The oracle's TPR is not 1 (0.98 over the whole log): the detections the reference discarded carry their
    nearest landmark's label, and the oracle, like the reference, leaves them out when they are outside the gate (or
    lose a conflict for their landmark), which the env counts as a missed association.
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


class VictoriaParkSource(RecordedSource):
    """ACFR Victoria Park: tree detections per laser scan, speed and steering at 40 Hz, GPS.

    Frames are the scans with at least one detection inside the field of view (range <= ``max_range``, |vehicle-frame
    bearing| <= ``half_fov``, diameter >= 0). The pose is the laser's (Ackermann model at the laser offset, the data
    set's constants). Truth: the GPS fix within ``GPS_MATCH_WINDOW`` of a scan as the position, heading NaN (NaN
    everywhere without such a fix); no map truth (``landmarks`` is None, GOSPA is NaN); detection origins: added clutter
    is ORIGIN_CLUTTER, a real detection gets a reference tree identity (:class:`ReferenceAssociations`).
    Initial pose: the first GPS fix, heading ``VICTORIA_PARK_INITIAL_HEADING``.
    """

    def __init__(self, data: datasets.VictoriaPark, scenario: Scenario, max_frames: int | None = None):
        sc = scenario
        det = data.detections
        scan_of = np.repeat(np.arange(data.n_scans), np.diff(data.scan_start))
        keep = in_view(det[:, :2], sc.max_range, sc.half_fov) & (det[:, 2] >= 0)
        rows, times, det_start = frames_from_detections(data.scan_times[scan_of], keep, max_frames)
        seg_start, controls, dts = zero_order_hold(data.input_times, data.inputs, times,
                                                   VICTORIA_PARK_INPUT_PERIOD)
        j = np.clip(np.searchsorted(data.gps_times, times), 1, len(data.gps_times) - 1)
        j = np.where(np.abs(data.gps_times[j - 1] - times) <= np.abs(data.gps_times[j] - times), j - 1, j)
        has_fix = np.abs(data.gps_times[j] - times) <= GPS_MATCH_WINDOW
        true_poses = np.full((times.size, 3), np.nan)
        true_poses[has_fix, :2] = data.gps[j[has_fix]]
        initial_pose = np.array([data.gps[0, 0], data.gps[0, 1], VICTORIA_PARK_INITIAL_HEADING])
        motion = models.AckermannMotion(**dataclasses.asdict(data.vehicle))
        sensor = models.RangeBearingSensor()
        detections = det[rows, :2]
        ref = ReferenceAssociations(sc, motion, sensor, initial_pose, times, seg_start, controls, dts, det_start,
                                    detections)
        self.reference = ref
        self.gps_times, self.gps = data.gps_times, data.gps
        super().__init__(sc, motion, sensor, initial_pose, times, seg_start, controls, dts, det_start, detections,
                         None, true_poses, None, None, label_frame=ref)


class VictoriaParkEnv(SlamGymEnv):
    """ACFR Victoria Park: a utility vehicle in a Sydney park, laser tree detections, 26 minutes, GPS for reference.

    Description
    -----------
    The tree detections of the laser scans (7,230 scans, ~0.21 s apart) replayed through the slam-gym env with the
    PHD-SLAM 3.0 paper's settings: detections kept if range <= 50 m and |bearing| <= 85 deg (vehicle frame: the file's
    laser bearing minus 90 deg, counter-clockwise positive); scans without a kept tree skipped; Poisson(5) added
    clutter per scan, uniform in range [0, 50] m and bearing [-85, 85] deg (``clutter_rate``), drawn from the env's
    generator. The motion model is the Ackermann vehicle tracked at the laser (wheelbase 2.83 m, encoder offset
    0.76 m, laser 3.78 m ahead of the rear axle and 0.50 m to the side) on the logged speed and steering at 40 Hz,
    held from sample to sample between scans. Filter model: p_D = 0.7 (1 - r / 50) in view, R = diag(1 m, 1 deg)^2,
    Q = diag(1 m/s, 4 deg)^2 per input sample.

    Ground truth. Pose: the GPS fix within 25 ms of a scan, position only (no heading), compared with the laser
    position; scans without such a fix are not scored. Map: none (GOSPA is NaN). Origins: added clutter is known;
    real tree detections carry no identity in the data, so each gets the identity of a reference EKF-SLAM run on the
    clean detections (:class:`ReferenceAssociations`): ``assoc_tnr`` is exact (rejection of the added clutter),
    ``assoc_tpr`` and ``missed_assoc_pct`` measure agreement with that reference, and the ``oracle`` replays it.

    Observation Space
    -----------------
    As :class:`~slam_gym.env.SlamGymEnv` with ``max_measurements`` = 64 slots and ``n_candidates`` = 4.

    Action Space
    ------------
    As :class:`~slam_gym.env.SlamGymEnv`: ``MultiDiscrete([7] * 64)``.

    Rewards
    -------
    As :class:`~slam_gym.env.SlamGymEnv`, scored against the reference identities and the known clutter.

    Episode End
    -----------
    ``terminated`` after the last scan, or after ``episode_steps`` steps.

    Arguments
    ---------
    ``data_dir`` (default ``SLAM_GYM_DATA``), ``episode_steps`` (default: the whole log), ``clutter_rate`` (added
    clutter per scan, default 5), ``render_mode``, ``expose_truth``, ``kernels`` (as
    :class:`~slam_gym.env.SlamGymEnv`), and any :class:`~slam_gym.scenarios.Scenario` field of
    :data:`VICTORIA_PARK_SCENARIO`. Initial pose: the first GPS fix, heading ``VICTORIA_PARK_INITIAL_HEADING``.

    Version History
    ---------------
    v0: first release.
    """

    def __init__(self, render_mode: str | None = None, expose_truth: bool = False, data_dir=None,
                 kernels: str = "numpy", **overrides):
        load_kernels(kernels)  # a bad value fails before the log is read
        max_frames = episode_frames(overrides.pop("episode_steps", None))
        sc = VICTORIA_PARK_SCENARIO.replace(**overrides) if overrides else VICTORIA_PARK_SCENARIO
        data = datasets.load_victoria_park(data_dir)
        source = VictoriaParkSource(data, sc, max_frames)
        source.scenario = sc = sc.replace(episode_steps=source.n_frames)
        super().__init__(sc, render_mode=render_mode, expose_truth=expose_truth, source=source, kernels=kernels)
