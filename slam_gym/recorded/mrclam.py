"""UTIAS MRCLAM as an environment: one robot's camera log, commands and Vicon truth (``SlamGym/Mrclam-v0``).

Without the data ``gym.make`` raises :class:`~slam_gym.datasets.DataNotFoundError` saying what to download where.

References
----------
Leung, Halpern, Barfoot and Liu, "The UTIAS multi-robot cooperative localization and mapping dataset", IJRR 30(8),
2011, pp. 969-974.
"""

from __future__ import annotations

import warnings

import numpy as np

from .. import datasets, models
from ..scenarios import Scenario
from ..sources import ORIGIN_CLUTTER, ORIGIN_MOVING
from .env import RecordedEnv
from .source import (RECORDED_FIELDS, RecordedSource, TruthCoverageWarning, frames_from_detections, in_view,
                     interpolate_poses, zero_order_hold)

__all__ = ["MRCLAM_SCENARIO", "MrclamSource", "MrclamEnv", "VICON_MAX_GAP", "MRCLAM_INPUT_PERIOD",
           "MRCLAM_COMMAND_DELAY"]

VICON_MAX_GAP = 0.5  #: [s] MRCLAM frames between Vicon samples further apart than this have no pose truth
MRCLAM_INPUT_PERIOD = 0.01  #: [s] nominal period of the MRCLAM velocity commands (100 Hz)
#: [s] the MRCLAM robots move as commanded about this long after a command's time stamp (actuation latency): the
#: Vicon turn over 0.5 s windows matches the commanded turn best with a 0.2-0.3 s lag on all five robots of data set 7
#: (it halves the mismatch, 0.03-0.05 -> 0.02-0.03 rad), while the camera detections match Vicon without a lag.
MRCLAM_COMMAND_DELAY = 0.25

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
    **RECORDED_FIELDS,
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
        viewed = in_view(data.meas, sc.max_range, sc.half_fov)
        inside = (data.meas_times >= data.gt_times[0]) & (data.meas_times <= data.gt_times[-1])
        keep = viewed & inside
        # detections outside the Vicon record have no pose truth to score against: dropped, and said so
        dropped = viewed & ~inside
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
        rows, times, det_start = frames_from_detections(data.meas_times, keep, max_frames)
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
        all_rows, all_times, _ = frames_from_detections(data.meas_times, keep, None)
        n_false = sum(1 for s in data.meas_subjects[all_rows].tolist() if int(s) not in lm_index)
        self.recorded_false_rate = float(n_false / all_times.size)
        super().__init__(sc, models.VelocityMotion(), models.RangeBearingSensor(), true_poses[0], times, seg_start,
                         controls, dts, det_start, data.meas[rows], origins, true_poses, data.landmarks, detectable)


class MrclamEnv(RecordedEnv):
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
    The :class:`~slam_gym.env.SlamGymEnv` observation: 32 measurement slots (``max_measurements``), 4 candidates a
    slot (``n_candidates``).

    Action Space
    ------------
    ``MultiDiscrete([7] * 32)``, the codes of :class:`~slam_gym.env.SlamGymEnv`.

    Rewards
    -------
    Those of :class:`~slam_gym.env.SlamGymEnv`, against the barcode truth.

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
    ``episode_steps`` (default: the whole log; more than the log has is refused), ``gospa_c`` (final-map GOSPA
    cut-off, default 1 m), ``false_return_rate``, ``p_detect_fn``, ``render_mode``, ``expose_truth``, ``kernels``
    (as :class:`~slam_gym.env.SlamGymEnv`), and any :class:`~slam_gym.scenarios.Scenario` field of
    :data:`MRCLAM_SCENARIO` (for example ``clutter_rate``: added clutter per image, default 0). The model facts
    handed to agents (``problem.clutter_rate`` and ``clutter_density``) are, unless ``false_return_rate`` says
    otherwise, ``clutter_rate`` plus the data's own false-return rate per image (other robots and misreads: 0.27-0.48
    by robot, counted once over the robot's whole log, whatever ``episode_steps``).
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
                 data_dir=None, gospa_c: float = 1.0, kernels: str = "auto", allow_unpinned: bool = False,
                 false_return_rate: float | None = None, p_detect_fn=None, **overrides):
        if not isinstance(allow_unpinned, bool):
            raise ValueError(f"allow_unpinned must be a bool, got {allow_unpinned!r}")
        pinned = datasets.mrclam_info(dataset).pinned  # a bad number fails before anything is read

        def make_source(sc, max_frames):
            return MrclamSource(datasets.load_mrclam(robot, dataset, data_dir, allow_unpinned=allow_unpinned), sc,
                                max_frames)

        super().__init__(make_source, MRCLAM_SCENARIO, render_mode=render_mode, expose_truth=expose_truth,
                         kernels=kernels, gospa_c=gospa_c, false_return_rate=false_return_rate,
                         p_detect_fn=p_detect_fn, data_pinned=pinned, **overrides)
