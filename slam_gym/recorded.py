"""Recorded data sets as environments: UTIAS MRCLAM and Victoria Park replayed through the same env.

A *recorded source* replays a data set's log frame by frame with the interface of
:class:`~slam_gym.sources.SimulatedSource` (``reset(rng) -> Frame``, ``next() -> Frame | None``, ``motion_model``,
``sensor_model``, ``initial_pose``, ``landmarks``, ``scenario``, ``n_frames``):

- a *frame* is one sensor reading with at least one detection kept by the scenario's field of view (an MRCLAM camera
  image, a Victoria Park laser scan), at its recorded time;
- the inputs between two frames are every input sample logged between them, each held until the next sample or the
  frame (zero-order hold with the real time stamps, :func:`zero_order_hold`); before the first sample the input is 0;
- optional artificial clutter, Poisson(``clutter_rate``) per frame, uniform in range and bearing over the field of view
  (or uniform in area with ``clutter_model="area"``), no noise, drawn from the env's generator handed to ``reset``;
  the frame is shuffled with the same generator;
- ground truth where the data set has it (see the two env classes for what each one has).

:class:`MrclamEnv` (``SlamGym/Mrclam-v0``) and :class:`VictoriaParkEnv` (``SlamGym/VictoriaPark-v0``) are thin
subclasses of :class:`~slam_gym.env.SlamGymEnv` that build their source from the data directory; without the data
``gym.make`` raises :class:`~slam_gym.datasets.DataNotFoundError` saying what to download where.

References
----------
- MRCLAM: Leung, Halpern, Barfoot and Liu, IJRR 30(8), 2011, pp. 969-974.
- Victoria Park: Guivant and Nebot, IEEE T-RA 17(3), 2001, pp. 242-257; the PHD-SLAM settings used here:
  Kaltiokallio et al., IEEE T-RO 40, 2024 (``specs/phd-slam-3.md``, "Victoria Park in the same code").
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from . import datasets, models
from .backend import EkfSlamBackend
from .kernels import load as load_kernels
from .env import SlamGymEnv
from .metrics import gospa
from .problem import CLUTTER, NEW, SensorGeometry
from .scenarios import Scenario
from .sources import ORIGIN_CLUTTER, ORIGIN_MOVING, Frame

__all__ = [
    "zero_order_hold",
    "interpolate_poses",
    "RecordedSource",
    "MrclamSource",
    "TruthCoverageWarning",
    "VictoriaParkSource",
    "ReferenceAssociations",
    "known_map_localisation",
    "MRCLAM_SCENARIO",
    "VICTORIA_PARK_SCENARIO",
    "VICTORIA_PARK_INITIAL_HEADING",
    "GPS_MATCH_WINDOW",
    "MrclamEnv",
    "VictoriaParkEnv",
]

GPS_MATCH_WINDOW = 0.025  #: [s] a Victoria Park scan is scored against a GPS fix at most this far from it in time
VICON_MAX_GAP = 0.5  #: [s] MRCLAM frames between Vicon samples further apart than this have no pose truth
MRCLAM_INPUT_PERIOD = 0.01  #: [s] nominal period of the MRCLAM velocity commands (100 Hz)
#: [s] the MRCLAM robots move as commanded about this long after a command's time stamp (actuation latency): the
#: Vicon turn over 0.5 s windows matches the commanded turn best with a 0.2-0.3 s lag on all five robots of data set 7
#: (it halves the mismatch, 0.03-0.05 -> 0.02-0.03 rad), while the camera detections match Vicon without a lag.
MRCLAM_COMMAND_DELAY = 0.25
VICTORIA_PARK_INPUT_PERIOD = 0.025  #: [s] nominal period of the Victoria Park speed and steering samples (40 Hz)

#: [rad] heading of the Victoria Park laser at the first scan in the frame of ``gps.dat``. The log does not record it:
#: the GPS file's frame is the ACFR GPS frame (x = east, y = north) rotated by -33.0 deg (fitted here against
#: the RFS-SLAM ``GPS.txt`` copy) and translated; PHD-SLAM 3.0's code starts at 35.5 deg in the unrotated frame, i.e.
#: 2.5 deg here.
VICTORIA_PARK_INITIAL_HEADING = float(np.deg2rad(2.5))


# ---------------------------------------------------------------------------------------------------------------------
# Replay helpers
# ---------------------------------------------------------------------------------------------------------------------


def zero_order_hold(input_times: np.ndarray, inputs: np.ndarray, frame_times: np.ndarray,
                    max_dt: float | None = None):
    """Input segments between consecutive frames: every logged sample, held until the next sample or frame.

    The back-end adds the control noise Q once per segment (through F_u, so a segment of length T adds ~T^2 Q): Q is
    the covariance of one sample held for the nominal sample period. A sample held longer (a gap in the log) is split
    into equal pieces no longer than ``max_dt``, so that over a gap the noise grows like a random walk (linearly in
    time), as it does between regular samples, and not with the square of the gap.

    Parameters
    ----------
    input_times : (I,) non-decreasing sample times [s]; of equal times the last sample wins
    inputs : (I, 2) input samples
    frame_times : (K,) strictly increasing frame times [s]
    max_dt : the nominal sample period [s] (None: no splitting)

    Returns
    -------
    seg_start : (K + 1,) int, frame ``k``'s segments are ``seg_start[k]:seg_start[k + 1]`` (none for frame 0)
    controls : (S, 2) the input held over each segment (0 before the first sample)
    dts : (S,) segment lengths [s], all > 0; frame k's sum to ``frame_times[k] - frame_times[k - 1]``
    """
    input_times = np.asarray(input_times, dtype=float)
    inputs = np.asarray(inputs, dtype=float).reshape(-1, 2)
    frame_times = np.asarray(frame_times, dtype=float)
    K = frame_times.shape[0]
    if K and np.any(np.diff(frame_times) <= 0):
        raise ValueError("zero_order_hold: frame_times must be strictly increasing")
    if K < 2:
        return np.zeros(K + 1, dtype=np.int64), np.zeros((0, 2)), np.zeros(0)
    inner = input_times[(input_times > frame_times[0]) & (input_times < frame_times[-1])]
    bounds = np.union1d(frame_times, inner)
    starts, dts = bounds[:-1], np.diff(bounds)
    j = np.searchsorted(input_times, starts, side="right") - 1  # the sample in force at each segment's start
    controls = np.where((j >= 0)[:, None], inputs[np.maximum(j, 0)], 0.0)
    frame_of = np.searchsorted(frame_times, starts, side="right")  # a segment in [t_{k-1}, t_k) leads to frame k
    if max_dt is not None:
        if not max_dt > 0:
            raise ValueError(f"zero_order_hold: max_dt must be > 0 [s], got {max_dt!r}")
        pieces = np.maximum(np.ceil(dts / max_dt - 1e-9), 1).astype(np.int64)
        controls, frame_of = np.repeat(controls, pieces, axis=0), np.repeat(frame_of, pieces)
        dts = np.repeat(dts / pieces, pieces)
    seg_start = np.searchsorted(frame_of, np.arange(K + 1), side="left").astype(np.int64)
    return seg_start, controls, dts


def interpolate_poses(times: np.ndarray, poses: np.ndarray, at: np.ndarray, max_gap: float = np.inf) -> np.ndarray:
    """Poses (x, y linear; heading unwrapped, linear, wrapped) at times ``at``; NaN outside or across long gaps.

    Parameters
    ----------
    times : (G,) increasing sample times [s]; poses : (G, 3); at : (K,) query times [s]
    max_gap : [s] a query between two samples further apart than this gets NaN (one at a sample never does)

    Returns
    -------
    (K, 3) poses
    """
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    at = np.asarray(at, dtype=float)
    heading = np.unwrap(poses[:, 2])
    out = np.column_stack([np.interp(at, times, poses[:, 0]), np.interp(at, times, poses[:, 1]),
                           models.wrap_angle(np.interp(at, times, heading))])
    i = np.clip(np.searchsorted(times, at, side="right"), 1, max(len(times) - 1, 1))
    on_sample = (times[i - 1] == at) | (times[i] == at)  # a query at a sample needs no interpolation
    bad = (at < times[0]) | (at > times[-1]) | (((times[i] - times[i - 1]) > max_gap) & ~on_sample)
    out[bad] = np.nan
    return out


def _in_view(z: np.ndarray, max_range: float, half_fov: float) -> np.ndarray:
    return (z[..., 0] <= max_range) & (np.abs(z[..., 1]) <= half_fov)


# ---------------------------------------------------------------------------------------------------------------------
# The generic recorded source
# ---------------------------------------------------------------------------------------------------------------------


class RecordedSource:
    """Replays precomputed frames of a log, adding clutter and shuffling with the env's generator.

    Parameters
    ----------
    scenario : Scenario, its sensor (``max_range``, ``half_fov``) and clutter settings (``clutter_rate``,
        ``clutter_model``) are used; the noise fields are the filter's model, the data bring their own noise
    motion_model, sensor_model : the models handed to the back-end
    initial_pose : (3,) the pose at the first frame (it fixes the map frame)
    times : (K,) frame times [s]
    seg_start, controls, dts : the inputs before each frame, as returned by :func:`zero_order_hold`
    det_start : (K + 1,) int, frame ``k`` holds detections ``det_start[k]:det_start[k + 1]``
    detections : (D, 2) [range m, bearing rad]
    origins : (D,) int truth of each detection (landmark index >= 0, ORIGIN_CLUTTER, ORIGIN_MOVING); or None with
        ``label_frame``, a callable ``k -> (n_k,) origins`` for sources whose labels are computed as the replay goes
    true_poses : (K, 3) NaN where unknown
    landmarks : (L, 2) true landmark positions, or None (no map truth)
    detectable : (K,) list of int arrays, landmarks in view at each frame (empty arrays where unknown)
    """

    def __init__(self, scenario: Scenario, motion_model, sensor_model, initial_pose, times, seg_start, controls,
                 dts, det_start, detections, origins, true_poses, landmarks=None, detectable=None, label_frame=None):
        self.scenario = scenario
        self.motion_model = motion_model
        self.sensor_model = sensor_model
        self.initial_pose = np.asarray(initial_pose, dtype=float).copy()
        self.times = np.asarray(times, dtype=float)
        self.seg_start = np.asarray(seg_start, dtype=np.int64)
        self.controls = np.asarray(controls, dtype=float).reshape(-1, 2)
        self.dts = np.asarray(dts, dtype=float)
        self.det_start = np.asarray(det_start, dtype=np.int64)
        self.detections = np.asarray(detections, dtype=float).reshape(-1, 2)
        self.origins = None if origins is None else np.asarray(origins, dtype=np.int64)
        self._label_frame = label_frame
        self.true_poses = np.asarray(true_poses, dtype=float).reshape(-1, 3)
        self.landmarks = None if landmarks is None else np.asarray(landmarks, dtype=float).reshape(-1, 2)
        K = self.times.shape[0]
        self._detectable = detectable if detectable is not None else [np.zeros(0, dtype=np.int64)] * K
        if K < 1:
            raise ValueError("a recorded source needs at least one frame")
        if self.seg_start.shape != (K + 1,) or self.det_start.shape != (K + 1,) or self.true_poses.shape[0] != K:
            raise ValueError("recorded source: per-frame arrays disagree on the number of frames")
        if (self.origins is None) == (label_frame is None):
            raise ValueError("recorded source: give exactly one of origins and label_frame")
        self._rng: np.random.Generator | None = None
        self._k = 0

    @property
    def n_frames(self) -> int:
        return int(self.times.shape[0])

    def reset(self, rng: np.random.Generator, landmarks: np.ndarray | None = None) -> Frame:
        if landmarks is not None:
            raise ValueError("a recorded data set's landmarks are fixed by the data; reset option 'landmarks' "
                             "is only for simulated worlds")
        self._rng = rng
        self._k = 0
        return self._frame(0)

    def next(self) -> Frame | None:
        """The next frame, or None after the last one."""
        if self._k + 1 >= self.n_frames:
            return None
        self._k += 1
        return self._frame(self._k)

    def frame_origins(self, k: int) -> np.ndarray:
        """(n_k,) truth of frame ``k``'s real detections, in file order (for evaluation; never agent-visible)."""
        if self.origins is not None:
            return self.origins[self.det_start[k]:self.det_start[k + 1]]
        return np.asarray(self._label_frame(k), dtype=np.int64)

    def _frame(self, k: int) -> Frame:
        sc, rng = self.scenario, self._rng
        z_real = self.detections[self.det_start[k]:self.det_start[k + 1]]
        o_real = self.frame_origins(k)
        n_clutter = int(rng.poisson(sc.clutter_rate)) if sc.clutter_rate else 0
        u = rng.random((n_clutter, 2))
        cr = sc.max_range * (np.sqrt(u[:, 0]) if sc.clutter_model == "area" else u[:, 0])
        clutter = np.column_stack([cr, sc.half_fov * (2.0 * u[:, 1] - 1.0)])
        z = np.concatenate([z_real, clutter])
        origin = np.concatenate([o_real, np.full(n_clutter, ORIGIN_CLUTTER, dtype=np.int64)])
        perm = rng.permutation(z.shape[0])
        s0, s1 = self.seg_start[k], self.seg_start[k + 1]
        return Frame(
            index=k,
            time=float(self.times[k]),
            controls=self.controls[s0:s1].copy(),
            control_dts=self.dts[s0:s1].copy(),
            z=z[perm],
            true_pose=self.true_poses[k].copy(),
            origin=origin[perm],
            detectable=np.asarray(self._detectable[k], dtype=np.int64),
        )


#: what every recorded data set's scenario shares: the world and the path are the log's, the episode is the log
#: (``episode_steps`` is replaced by its length), and the source sets the initial pose (``initial_pose`` is unused)
_RECORDED = dict(world="recorded", path="recorded", initial_pose=(0.0, 0.0, 0.0), episode_steps=1)


class TruthCoverageWarning(UserWarning):
    """A recorded log's truth covers less than the log: the frames it does not cover are dropped (and counted)."""


def _frames_from_detections(times: np.ndarray, keep: np.ndarray, max_frames: int | None):
    """Group detection rows by equal time into frames, keeping rows ``keep`` and frames with a kept row.

    Returns the row indices of the kept detections, the frame times and det_start.
    """
    rows = np.flatnonzero(keep)
    t = times[rows]
    first = np.concatenate(([True], np.diff(t) != 0)) if t.size else np.zeros(0, dtype=bool)
    starts = np.flatnonzero(first)
    if max_frames is not None:
        starts = starts[:max_frames]
        end = np.flatnonzero(first)[max_frames] if np.count_nonzero(first) > max_frames else t.size
        rows, t = rows[:end], t[:end]
    det_start = np.concatenate([starts, [rows.size]]).astype(np.int64)
    return rows, t[starts], det_start


def _episode_frames(episode_steps) -> int | None:
    if episode_steps is None:
        return None
    if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) or episode_steps < 1:
        raise ValueError("Scenario.episode_steps: must be an integer >= 1 (or None: the whole log), "
                         f"got {episode_steps!r}")
    return int(episode_steps)  # one env step per frame


# ---------------------------------------------------------------------------------------------------------------------
# MRCLAM
# ---------------------------------------------------------------------------------------------------------------------

#: The MRCLAM camera and robots (data set 7; SOURCES.md, and checks against Vicon made for this module):
#:
#: - R: bearing 0.015 rad, the top of the bearing residual spreads against Vicon (SOURCES.md: 0.004-0.012 rad; robust
#:   per-robot spreads measured here 0.006-0.018 rad). Range 0.25 m, above SOURCES.md's overall 0.05-0.12 m: the range
#:   error is not uniform. Its robust spread grows with range (0.03-0.11 m at 1-2 m, 0.15-0.21 m at 4-6 m, 0.17-0.31 m
#:   at 6-8 m) and it has a bearing-dependent bias (+0.05..0.14 m at the image centre, -0.1..-0.2 m at the edges);
#:   with a constant R, 0.25 m weighs the far and edge detections right (the oracle's pose RMSE on robots 2, 4 and 5
#:   drops from 0.49 / 0.83 / 0.48 m with 0.15 m to 0.15 / 0.59 / 0.29 m). The ~3% gross outliers are left to the gate.
#: - Q: per command sample (100 Hz, held 10 ms, see :func:`zero_order_hold`), std 0.15 m/s and 0.5 rad/s, i.e.
#:   0.015 m and 0.05 rad over 1 s, 0.16 rad over 10 s and 0.27 rad over 30 s: the spread of the delayed commands'
#:   displacement and turn against Vicon (1 s: 0.010-0.013 m and 0.027-0.037 rad; 10 s: 0.11-0.15 rad; 30 s:
#:   0.20-0.29 rad; the turn error grows faster than a random walk, so Q is sized for the longer windows).
#: - Field of view: the detections' envelope (range up to 8.4 m, |bearing| up to 0.59 rad). p_D falls from about 0.45
#:   near the robot to about 0.05 at 8 m (landmarks in view by Vicon vs detected, per image): p_D = 0.5 (1 - r / 8.6);
#:   with so low a p_D a tentative landmark is confirmed after 2 associated images, not 3.
#: - Gate: chi-square 0.9999 (18.4): the robots bump into each other and then move far from their commands; a wider
#:   gate lets the map re-anchor the pose where the 0.99 gate rejects every landmark for good.
#: GOSPA cut-off: see :class:`MrclamEnv`.
MRCLAM_SCENARIO = Scenario(
    name="Mrclam",
    **_RECORDED,
    n_landmarks=15,
    world_box=(-2.0, 6.0, -6.0, 6.0),
    speed=0.1,
    dt=0.24,
    motion="velocity",
    control_noise=(0.15, 0.5),
    range_noise=0.25,
    bearing_noise=0.015,
    max_range=8.6,
    half_fov=0.6,
    p_detect=0.5,
    p_detect_model="linear",
    clutter_model="range_bearing",
    clutter_density=0.0,
    clutter_rate=0.0,
    gate_probability=0.9999,
    confirm_after=2,
    max_measurements=32,
)


class MrclamSource(RecordedSource):
    """One robot of an MRCLAM data set: camera detections with barcode truth, commands, Vicon.

    Truth: the barcode of each detection (a landmark's: that landmark's index into ``landmarks``; another robot's:
    ORIGIN_MOVING; a barcode in no row of the barcode table: ORIGIN_CLUTTER); the Vicon pose interpolated at each
    frame (NaN across Vicon gaps longer than ``VICON_MAX_GAP``); the Vicon landmark positions. The first frame is the
    first image with a kept detection inside the Vicon record; the initial pose is Vicon there. Barcodes stay here.
    """

    def __init__(self, data: datasets.MrclamRobot, scenario: Scenario, max_frames: int | None = None,
                 command_delay: float = MRCLAM_COMMAND_DELAY):
        sc = scenario
        in_view = _in_view(data.meas, sc.max_range, sc.half_fov)
        inside = (data.meas_times >= data.gt_times[0]) & (data.meas_times <= data.gt_times[-1])
        keep = in_view & inside
        # detections outside the Vicon record have no pose truth to score against: dropped, and said so
        dropped = in_view & ~inside
        #: frames and detections of the log dropped because the truth (Vicon) does not cover them
        self.truth_dropped_frames = int(np.unique(data.meas_times[dropped]).size)
        self.truth_dropped_detections = int(np.count_nonzero(dropped))
        if self.truth_dropped_detections:
            warnings.warn(f"MRCLAM robot {data.robot} (data set {data.dataset}): the Vicon record covers "
                          f"t = {data.gt_times[0]:.2f}..{data.gt_times[-1]:.2f} s and the camera log "
                          f"t = {data.meas_times[0]:.2f}..{data.meas_times[-1]:.2f} s, so "
                          f"{self.truth_dropped_frames} frame(s) with {self.truth_dropped_detections} detection(s) "
                          "in view are dropped (counted in the episode's metrics as truth_dropped_*)",
                          TruthCoverageWarning, stacklevel=3)
        rows, times, det_start = _frames_from_detections(data.meas_times, keep, max_frames)
        if times.size == 0:
            raise ValueError(f"MRCLAM robot {data.robot}: no detection inside the field of view and the Vicon record")
        subjects = data.meas_subjects[rows]
        lm_index = {int(s): i for i, s in enumerate(data.landmark_subjects)}
        robots = set(int(s) for s in data.robot_subjects)
        origins = np.array([lm_index.get(int(s), ORIGIN_MOVING if int(s) in robots else ORIGIN_CLUTTER)
                            for s in subjects], dtype=np.int64)
        seg_start, controls, dts = zero_order_hold(data.odometry_times + command_delay, data.odometry, times,
                                                   MRCLAM_INPUT_PERIOD)
        true_poses = interpolate_poses(data.gt_times, data.gt_poses, times, VICON_MAX_GAP)
        dx = data.landmarks[None, :, 0] - true_poses[:, None, 0]
        dy = data.landmarks[None, :, 1] - true_poses[:, None, 1]
        zb = models.wrap_angle(np.arctan2(dy, dx) - true_poses[:, None, 2])
        vis = (np.hypot(dx, dy) <= sc.max_range) & (np.abs(zb) <= sc.half_fov)
        detectable = [np.flatnonzero(v) for v in vis]
        self.robot, self.dataset = data.robot, data.dataset
        #: false returns in the data itself (other robots, misread barcodes) per frame: a model fact for the filter,
        #: calibrated once over the robot's whole log, so it says nothing about the frames an episode replays
        all_rows, all_times, _ = _frames_from_detections(data.meas_times, keep, None)
        n_false = sum(1 for s in data.meas_subjects[all_rows].tolist() if int(s) not in lm_index)
        self.recorded_false_rate = float(n_false / all_times.size)
        super().__init__(sc, models.VelocityMotion(), models.RangeBearingSensor(), true_poses[0], times, seg_start,
                         controls, dts, det_start, data.meas[rows], origins, true_poses, data.landmarks, detectable)


def known_map_localisation(source: RecordedSource, gate_probability: float = 0.9999):
    """EKF localisation against the source's true landmark map with the truth associations: a check of the models.

    What the motion and sensor models reach on the data when association and map are known (MRCLAM): the source's
    inputs through its motion model, each landmark detection (truth origin >= 0) as a range-bearing update with the
    scenario's R, Q and pose noise (Joseph form); a detection outside the chi-square gate is rejected (the data's
    gross outliers). No clutter is used and nothing random is drawn.

    Returns
    -------
    poses : (K, 3) the pose after each frame's update
    rejected : float, the fraction of landmark detections outside the gate
    """
    if source.landmarks is None:
        raise ValueError("known_map_localisation needs a source with map truth (landmarks)")
    sc = source.scenario
    R, Q, Qn = sc.R, sc.Q, np.diag(np.square(sc.pose_noise))
    gate = chi2.ppf(gate_probability, 2)
    x, P = source.initial_pose.copy(), np.zeros((3, 3))
    poses, rejected, used = np.empty((source.n_frames, 3)), 0, 0
    for k in range(source.n_frames):
        s0, s1 = source.seg_start[k], source.seg_start[k + 1]
        for u, dt in zip(source.controls[s0:s1], source.dts[s0:s1]):
            x, F, Fu = source.motion_model.predict(x, u, dt)
            P = F @ P @ F.T + Fu @ Q @ Fu.T
        if s1 > s0:
            P = P + Qn
        z = source.detections[source.det_start[k]:source.det_start[k + 1]]
        for zi, oi in zip(z, source.frame_origins(k)):
            if oi < 0:
                continue
            zp, Hx, _ = source.sensor_model.measure(x, source.landmarks[oi][None])
            H = Hx[0]
            nu = source.sensor_model.residual(zi[None], zp)[0]
            S = H @ P @ H.T + R
            used += 1
            if nu @ np.linalg.solve(S, nu) > gate:
                rejected += 1
                continue
            K = np.linalg.solve(S, H @ P).T  # P H^T S^-1 (S and P symmetric)
            x = x + K @ nu
            IKH = np.eye(3) - K @ H
            P = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form
        poses[k] = x
    return poses, rejected / max(used, 1)


# ---------------------------------------------------------------------------------------------------------------------
# Victoria Park
# ---------------------------------------------------------------------------------------------------------------------

#: The PHD-SLAM 3.0 Victoria Park settings (specs/phd-slam-3.md): detections kept if r <= 50 m and
#: |bearing| <= 85 deg; Poisson(5) clutter uniform in range and bearing; p_D = 0.7 (1 - r / 50);
#: R = diag(1 m, 1 deg)^2; Q_u = diag(1 m/s, 4 deg)^2 per input sample (40 Hz); Q_n = diag(1e-9, 1e-9, 1e-18).
VICTORIA_PARK_SCENARIO = Scenario(
    name="VictoriaPark",
    **_RECORDED,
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


def _make_backend(scenario: Scenario, motion_model, sensor_model) -> EkfSlamBackend:
    """A back-end configured as :class:`~slam_gym.env.SlamGymEnv` configures its own."""
    sc = scenario

    def p_detect(r):
        if sc.p_detect_model == "linear":
            return sc.p_detect * np.clip(1.0 - np.asarray(r) / sc.max_range, 0.0, 1.0)
        return np.full(np.shape(r), sc.p_detect)

    return EkfSlamBackend(
        motion_model=motion_model, sensor_model=sensor_model, R=sc.R, Q=sc.Q,
        pose_noise=np.diag(np.square(sc.pose_noise)), gate=sc.gate, max_deferral=sc.max_deferral,
        confirm_after=sc.confirm_after, sensor=SensorGeometry(max_range=sc.max_range, half_fov=sc.half_fov),
        p_detect=sc.p_detect if sc.p_detect_model == "constant" else p_detect,
        clutter_density=sc.filter_clutter_density, clutter_rate=sc.expected_clutter, dt=sc.dt,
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
        self.backend = _make_backend(scenario, motion_model, sensor_model)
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


_REFERENCE_CACHE: dict[tuple, ReferenceAssociations] = {}


class VictoriaParkSource(RecordedSource):
    """ACFR Victoria Park: tree detections per laser scan, speed and steering at 40 Hz, GPS.

    Frames are the scans with at least one detection inside the field of view (range <= ``max_range``, |vehicle-frame
    bearing| <= ``half_fov``, diameter >= 0). The pose is the laser's (Ackermann model at the laser offset, the data
    set's constants). Truth: the GPS fix within ``GPS_MATCH_WINDOW`` of a scan as the position, heading NaN (NaN
    everywhere without such a fix); no map truth (``landmarks`` is None, GOSPA is NaN); detection origins: added clutter
    is ORIGIN_CLUTTER, a real detection gets a reference tree identity (:class:`ReferenceAssociations`).
    Initial pose: the first GPS fix, heading ``VICTORIA_PARK_INITIAL_HEADING``.
    """

    def __init__(self, data: datasets.VictoriaPark, scenario: Scenario, max_frames: int | None = None,
                 cache_key=None):
        sc = scenario
        det = data.detections
        scan_of = np.repeat(np.arange(data.n_scans), np.diff(data.scan_start))
        keep = _in_view(det[:, :2], sc.max_range, sc.half_fov) & (det[:, 2] >= 0)
        rows, times, det_start = _frames_from_detections(data.scan_times[scan_of], keep, max_frames)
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
        key = None if cache_key is None else (cache_key, _reference_settings(sc), tuple(initial_pose))
        ref = _REFERENCE_CACHE.get(key) if key is not None else None
        if ref is None or ref.det_start.size < det_start.size or not np.array_equal(
                ref.det_start[:det_start.size], det_start):
            # the cache holds the longest replay seen; a shorter one is its prefix
            ref = ReferenceAssociations(sc, motion, sensor, initial_pose, times, seg_start, controls, dts, det_start,
                                        detections)
            if key is not None:
                _REFERENCE_CACHE[key] = ref
        self.reference = ref
        self.gps_times, self.gps = data.gps_times, data.gps
        super().__init__(sc, motion, sensor, initial_pose, times, seg_start, controls, dts, det_start, detections,
                         None, true_poses, None, None, label_frame=ref)


def _reference_settings(sc: Scenario) -> tuple:
    """The scenario fields the reference associations depend on (clutter and observation fields do not matter)."""
    names = ("max_range", "half_fov", "control_noise", "pose_noise", "range_noise", "bearing_noise", "p_detect",
             "p_detect_model", "gate_probability", "max_deferral", "confirm_after")
    return tuple((n, getattr(sc, n)) for n in names)


# ---------------------------------------------------------------------------------------------------------------------
# Environments
# ---------------------------------------------------------------------------------------------------------------------


def _split_overrides(overrides: dict) -> tuple[int | None, dict]:
    overrides = dict(overrides)
    return _episode_frames(overrides.pop("episode_steps", None)), overrides


class MrclamEnv(SlamGymEnv):
    """UTIAS MRCLAM, data set 7: one robot among four others, 15 barcoded landmarks, camera detections, Vicon truth.

    Description
    -----------
    The recorded log of one robot (``robot`` 1..5, about 900 s) replayed through the slam-gym env. Each step is one
    camera image with at least one detection (range, bearing: a barcode read on a landmark or on another robot, about
    1500-2700 images per robot, ~0.24 s apart). The inputs between images are the logged velocity commands
    [v m/s, w rad/s] at ~100 Hz, held from sample to sample (zero-order hold, real time stamps), for the unicycle model
    (PHD-SLAM 3.0 eq. 49). The barcode of each detection is its ground-truth origin: a landmark's barcode -> that
    landmark; another robot's barcode -> a moving object; a barcode in no row of the barcode table -> clutter.
    Barcodes never reach the agent. About 20% of the detections are other robots, which an agent must reject.
    Optional artificial clutter (``clutter_rate``) is drawn from the env's generator.

    Observation Space
    -----------------
    As :class:`~slam_gym.env.SlamGymEnv` with ``max_measurements`` = 32 slots and ``n_candidates`` = 4.

    Action Space
    ------------
    As :class:`~slam_gym.env.SlamGymEnv`: ``MultiDiscrete([7] * 32)``.

    Rewards
    -------
    As :class:`~slam_gym.env.SlamGymEnv`, scored against the barcode truth.

    Episode End
    -----------
    ``terminated`` after the robot's last image inside the Vicon record, or after ``episode_steps`` steps. Images
    outside the Vicon record (truth that starts after or ends before the camera log) are dropped with a
    :class:`TruthCoverageWarning`, and counted in ``info`` at reset and in the episode's metrics
    (``truth_dropped_frames``, ``truth_dropped_detections``; 0 on data set 7).

    Arguments
    ---------
    ``dataset`` (1..9 in the layout of data set 7, default 7; only data set 7's files have pinned digests, any other
    is read unverified and only with ``allow_unpinned=True``, which the episode's metrics record as
    ``data_pinned`` = 0), ``robot`` (1..5, default 1), ``data_dir`` (default ``SLAM_GYM_DATA``),
    ``episode_steps`` (default: the whole log), ``gospa_c`` (final-map GOSPA cut-off, default 1 m), ``render_mode``,
    ``expose_truth``, ``kernels`` (as :class:`~slam_gym.env.SlamGymEnv`), and any
    :class:`~slam_gym.scenarios.Scenario` field of :data:`MRCLAM_SCENARIO` (for example ``clutter_rate``: added
    clutter per image, default 0). The model facts handed to agents (``problem.clutter_rate`` and
    ``clutter_density``) are ``clutter_rate`` plus the data's own false-return rate per image (other robots and
    misreads: 0.27-0.48 by robot, counted once over the robot's whole log, whatever ``episode_steps``).
    The PHD-SLAM agents take the camera's p_D model and noise with ``settings="mrclam"`` (``agents.phd.presets``).
    Metrics: pose error against Vicon interpolated at each image (position and heading); final-map
    GOSPA against the observed true landmarks with c = 1 m: the arena is 4 x 9 m and its 15 landmarks sit in groups a
    few metres apart (0.18-0.25 m within a group), so a map landmark more than 1 m from every true one is a wrong one.
    The first pose is Vicon at the first image. Robot 1's log is the hard one for SLAM: after two landmarks in the
    first 14 s it records no image for 31.7 s and then sees only other robots until t = 75 s, so dead reckoning
    reaches a 0.9 rad heading error before the rest of the map is built (EKF-SLAM with true associations: 2.4 m
    against 0.15-0.6 m on robots 2-5; EKF localisation on the known map: 0.14 m).

    Version History
    ---------------
    v0: first release.
    """

    def __init__(self, dataset: int = 7, robot: int = 1, render_mode: str | None = None, expose_truth: bool = False,
                 data_dir=None, gospa_c: float = 1.0, kernels: str = "numpy", allow_unpinned: bool = False,
                 **overrides):
        load_kernels(kernels)  # a bad value fails before the log is read
        max_frames, overrides = _split_overrides(overrides)
        if isinstance(gospa_c, bool) or not (isinstance(gospa_c, (int, float, np.integer, np.floating))
                                             and np.isfinite(gospa_c) and gospa_c > 0):
            raise ValueError(f"gospa_c must be a finite number > 0 [m], got {gospa_c!r}")
        sc = MRCLAM_SCENARIO.replace(**overrides) if overrides else MRCLAM_SCENARIO
        if not isinstance(allow_unpinned, bool):
            raise ValueError(f"allow_unpinned must be a bool, got {allow_unpinned!r}")
        data = datasets.load_mrclam(robot, dataset, data_dir, allow_unpinned=allow_unpinned)
        self.data_pinned = datasets.mrclam_info(dataset).pinned
        source = MrclamSource(data, sc, max_frames)
        source.scenario = sc = sc.replace(episode_steps=source.n_frames)
        super().__init__(sc, render_mode=render_mode, expose_truth=expose_truth, source=source, kernels=kernels)
        self.gospa_c = float(gospa_c)
        rate = sc.expected_clutter + source.recorded_false_rate
        self.backend.clutter_rate = rate
        self.backend.clutter_density = rate / sc.footprint_area

    def episode_metrics(self) -> dict:
        """The metric columns; ``gospa`` with this env's cut-off ``gospa_c``."""
        out = super().episode_metrics()
        est = self.backend.landmark_means[self.backend.lm_confirmed]
        out["gospa"] = gospa(self.map_truth(), est, c=self.gospa_c)["gospa"]
        out["data_pinned"] = int(self.data_pinned)  # 0: the log's files were read unverified (allow_unpinned)
        out.update(self._coverage())
        return out

    def _coverage(self) -> dict:
        return {"truth_dropped_frames": self.source.truth_dropped_frames,
                "truth_dropped_detections": self.source.truth_dropped_detections}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        info.update(self._coverage())  # what the truth does not cover, dropped from the log
        return obs, info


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
    Q = diag(1 m/s, 4 deg)^2 per input sample. (The PHD-SLAM agents' own settings for this log, the paper's: the
    preset ``settings="victoria-park"`` of ``agents.phd.presets``; ``slam-gym reproduce phd-table3`` plays them.)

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
        max_frames, overrides = _split_overrides(overrides)
        sc = VICTORIA_PARK_SCENARIO.replace(**overrides) if overrides else VICTORIA_PARK_SCENARIO
        data = datasets.load_victoria_park(data_dir)
        folder = datasets.require("victoria_park", data_dir, verify=False)
        source = VictoriaParkSource(data, sc, max_frames, cache_key=str(Path(folder).resolve()))
        source.scenario = sc = sc.replace(episode_steps=source.n_frames)
        super().__init__(sc, render_mode=render_mode, expose_truth=expose_truth, source=source, kernels=kernels)
