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
from .. import datasets, models
from ..scenarios import Scenario
from .env import RecordedEnv
from .reference import ReferenceAssociations
from .source import RECORDED_FIELDS, RecordedSource, frames_from_detections, in_view, zero_order_hold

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


class VictoriaParkEnv(RecordedEnv):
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
    ``data_dir`` (default ``SLAM_GYM_DATA``), ``episode_steps`` (default: the whole log; more than the log has is
    refused), ``clutter_rate`` (added clutter per scan, default 5), ``false_return_rate`` (what the filter is told,
    default ``clutter_rate``), ``p_detect_fn``, ``gospa_c`` (no map truth here: GOSPA is NaN whatever it is),
    ``render_mode``, ``expose_truth``, ``kernels`` (as :class:`~slam_gym.env.SlamGymEnv`), and any
    :class:`~slam_gym.scenarios.Scenario` field of :data:`VICTORIA_PARK_SCENARIO`. Initial pose: the first GPS fix,
    heading ``VICTORIA_PARK_INITIAL_HEADING``.

    Version History
    ---------------
    v0: first release.
    """

    def __init__(self, render_mode: str | None = None, expose_truth: bool = False, data_dir=None,
                 kernels: str = "auto", gospa_c: float | None = None, false_return_rate: float | None = None,
                 p_detect_fn=None, **overrides):
        def make_source(sc, max_frames):
            return VictoriaParkSource(datasets.load_victoria_park(data_dir), sc, max_frames)

        super().__init__(make_source, VICTORIA_PARK_SCENARIO, render_mode=render_mode, expose_truth=expose_truth,
                         kernels=kernels, gospa_c=gospa_c, false_return_rate=false_return_rate,
                         p_detect_fn=p_detect_fn, **overrides)
