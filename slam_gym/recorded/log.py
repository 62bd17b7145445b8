"""Your own recorded log: :class:`RecordedLog` holds it, :func:`RecordedLog.from_detections` builds it from flat
detection lists, :meth:`RecordedLog.save` / :func:`load_log` keep it in a plain ``.npz`` file;
:class:`~slam_gym.recorded.RecordedLogEnv` replays it with your motion and sensor models.

The file format (``.npz``, NumPy's zip of ``.npy`` arrays, read with ``allow_pickle=False``: loading runs no code):

=================  ==========  =======================================================================================
array              shape       meaning
=================  ==========  =======================================================================================
``frame_times``    (K,)        time of each measurement frame [s], strictly increasing
``frame_start``    (K + 1,)    int, frame ``k`` holds detections ``frame_start[k]:frame_start[k + 1]``
``detections``     (D, 2)      range [m], bearing [rad] (counter-clockwise from the heading), frame by frame
``input_times``    (I,)        time of each input sample [s], non-decreasing
``inputs``         (I, 2)      the input samples (controls, or odometry rates such as speed and turn rate), each held
                               until the next one (zero-order hold)
``initial_pose``   (3,)        optional: x [m], y [m], heading [rad] at the first frame (default: the true pose there)
``true_poses``     (K, 3)      optional: the true pose at each frame, NaN where unknown (a heading of NaN: position
                               truth only)
``landmarks``      (L, 2)      optional: the true landmark positions [m] (the map truth of GOSPA)
``origins``        (D,)        optional: int, the origin of each detection: a landmark's row of ``landmarks`` (>= 0),
                               -1 a false return (clutter), -2 a moving object
``meta``           ()          a JSON text: ``{"format": "slam-gym-log", "version": 1, "name": ..., "input_period":
                               ..., "false_return_rate": ..., "truth_dropped_frames": ...,
                               "truth_dropped_detections": ...}``
=================  ==========  =======================================================================================
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import models
from ..scenarios import Scenario
from ..sources import ORIGIN_CLUTTER, ORIGIN_MOVING
from .reference import ReferenceAssociations
from .source import (RECORDED_FIELDS, RecordedSource, TruthCoverageWarning, frames_from_detections, in_view,
                     interpolate_poses, zero_order_hold)

__all__ = ["RecordedLog", "load_log", "log_scenario", "LOG_FORMAT", "LOG_FORMAT_VERSION"]

LOG_FORMAT = "slam-gym-log"  #: the ``format`` of a saved log's ``meta``
LOG_FORMAT_VERSION = 1  #: the ``version`` of a saved log's ``meta`` this code writes and reads

_ARRAYS = ("frame_times", "frame_start", "detections", "input_times", "inputs")
_OPTIONAL = ("initial_pose", "true_poses", "landmarks", "origins")


def _array(value, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
    """A read-only copy of ``value`` with ``shape`` (None: any length), or a ValueError naming the field."""
    try:
        a = np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"RecordedLog.{name}: not an array of numbers ({exc})") from None
    if a.ndim != len(shape) or any(s is not None and a.shape[i] != s for i, s in enumerate(shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"RecordedLog.{name}: must have shape {want}, got {a.shape}")
    if dtype is np.float64 and name not in ("true_poses",) and not np.all(np.isfinite(a)):
        raise ValueError(f"RecordedLog.{name}: must be finite")
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class RecordedLog:
    """A recorded log: timed inputs, timed measurement frames, and the truth the log has.

    Attributes
    ----------
    frame_times : (K,) strictly increasing frame times [s]
    frame_start : (K + 1,) int, frame ``k`` holds detections ``frame_start[k]:frame_start[k + 1]``
    detections : (D, 2) range [m], bearing [rad]
    input_times : (I,) non-decreasing input sample times [s]
    inputs : (I, 2) input samples (a control, or odometry rates), each held until the next (zero-order hold); the
        motion model of the env gives them their meaning (:class:`~slam_gym.models.VelocityMotion`: [v m/s, w rad/s])
    initial_pose : (3,) or None, the pose at the first frame (None: ``true_poses[0]``, which must then be finite)
    true_poses : (K, 3) or None, the true pose at each frame, NaN where unknown (not scored there)
    landmarks : (L, 2) or None, the true landmark map (None: no map truth, GOSPA is NaN)
    origins : (D,) int or None, the origin of each detection (a row of ``landmarks``, ``ORIGIN_CLUTTER`` = -1 or
        ``ORIGIN_MOVING`` = -2); None: the env labels the detections with a reference run
        (:class:`~slam_gym.recorded.ReferenceAssociations`), as Victoria Park does
    input_period : float or None, the nominal input period [s]: a sample held longer (a gap) is split into pieces no
        longer than this, so that the control noise grows linearly over a gap (:func:`zero_order_hold`)
    false_return_rate : float or None, the data's own false returns per frame, a model fact handed to the filter
        (None: measured from ``origins`` over the whole log where they are given, else 0)
    name : a name for messages and the scenario
    truth_dropped_frames, truth_dropped_detections : int, what the builder left out because the truth did not
        cover it (:meth:`from_detections`), reported by the env

    Every array is a read-only copy; a bad field raises a ValueError naming it.
    """

    frame_times: np.ndarray
    frame_start: np.ndarray
    detections: np.ndarray
    input_times: np.ndarray
    inputs: np.ndarray
    initial_pose: np.ndarray | None = None
    true_poses: np.ndarray | None = None
    landmarks: np.ndarray | None = None
    origins: np.ndarray | None = None
    input_period: float | None = None
    false_return_rate: float | None = None
    name: str = "log"
    truth_dropped_frames: int = 0
    truth_dropped_detections: int = 0

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        put("frame_times", _array(self.frame_times, "frame_times", (None,)))
        K = self.frame_times.shape[0]
        if K < 1:
            raise ValueError("RecordedLog.frame_times: the log needs at least one frame")
        if np.any(np.diff(self.frame_times) <= 0):
            raise ValueError("RecordedLog.frame_times: must be strictly increasing")
        put("frame_start", _array(self.frame_start, "frame_start", (K + 1,), np.int64))
        put("detections", _array(self.detections, "detections", (None, 2)))
        D = self.detections.shape[0]
        fs = self.frame_start
        if fs[0] != 0 or fs[-1] != D or np.any(np.diff(fs) < 0):
            raise ValueError(f"RecordedLog.frame_start: must rise from 0 to the {D} detections, got {fs[0]}..{fs[-1]}")
        put("input_times", _array(self.input_times, "input_times", (None,)))
        put("inputs", _array(self.inputs, "inputs", (self.input_times.shape[0], 2)))
        if np.any(np.diff(self.input_times) < 0):
            raise ValueError("RecordedLog.input_times: must be non-decreasing")
        if self.true_poses is not None:
            put("true_poses", _array(self.true_poses, "true_poses", (K, 3)))
        if self.landmarks is not None:
            put("landmarks", _array(self.landmarks, "landmarks", (None, 2)))
        if self.origins is not None:
            put("origins", _array(self.origins, "origins", (D,), np.int64))
            top = -1 if self.landmarks is None else self.landmarks.shape[0] - 1
            bad = (self.origins > top) | (self.origins < ORIGIN_MOVING)
            if np.any(bad):
                raise ValueError(f"RecordedLog.origins: each must be a row of landmarks (0..{top}), "
                                 f"{ORIGIN_CLUTTER} (clutter) or {ORIGIN_MOVING} (moving object); "
                                 f"detection {int(np.flatnonzero(bad)[0])} has {int(self.origins[bad][0])}")
        if self.initial_pose is None:
            if self.true_poses is None or not np.all(np.isfinite(self.true_poses[0])):
                raise ValueError("RecordedLog.initial_pose: needed where the true pose at the first frame is not "
                                 "known (x, y and heading)")
        else:
            put("initial_pose", _array(self.initial_pose, "initial_pose", (3,)))
        for name in ("input_period", "false_return_rate"):
            v = getattr(self, name)
            if v is not None:
                low_ok = v > 0 if name == "input_period" else v >= 0
                if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not np.isfinite(v) \
                        or not low_ok:
                    raise ValueError(f"RecordedLog.{name}: must be None or a finite number "
                                     f"{'> 0 [s]' if name == 'input_period' else '>= 0 [per frame]'}, got {v!r}")
                put(name, float(v))
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"RecordedLog.name: must be a non-empty string, got {self.name!r}")

    # ---- derived ---------------------------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return int(self.frame_times.shape[0])

    @property
    def start_pose(self) -> np.ndarray:
        """(3,) the pose at the first frame: ``initial_pose``, else the true pose there."""
        return self.initial_pose if self.initial_pose is not None else self.true_poses[0]

    @property
    def own_false_rate(self) -> float:
        """The data's own false returns per frame: ``false_return_rate``, else measured from ``origins`` over the
        whole log (the detections that are not a landmark's, per frame), else 0."""
        if self.false_return_rate is not None:
            return self.false_return_rate
        if self.origins is None:
            return 0.0
        return float(np.count_nonzero(self.origins < 0) / self.n_frames)

    # ---- builders --------------------------------------------------------------------------------------------
    @classmethod
    def from_detections(cls, times, detections, input_times, inputs, *, origins=None, truth_times=None,
                        truth_poses=None, truth_max_gap: float = np.inf, landmarks=None, initial_pose=None,
                        input_period: float | None = None, false_return_rate: float | None = None,
                        name: str = "log") -> "RecordedLog":
        """A log from flat lists: one row per detection, one row per input sample, truth at its own times.

        Parameters
        ----------
        times : (D,) non-decreasing time of each detection [s]; the rows of one time are one frame
        detections : (D, 2) range [m], bearing [rad]
        input_times, inputs : (I,) times [s] and (I, 2) samples of the inputs
        origins : (D,) int or None, the origin of each detection (see the class)
        truth_times, truth_poses : (G,) increasing times [s] and (G, 3) true poses (e.g. a motion-capture or GPS
            record; a NaN heading for position-only truth), interpolated at the frames (:func:`interpolate_poses`);
            frames outside the truth's time span are left out with a :class:`TruthCoverageWarning` and counted in
            ``truth_dropped_frames`` and ``truth_dropped_detections``; None: no pose truth (NaN)
        truth_max_gap : [s] a frame between two truth samples further apart than this gets NaN (not scored)
        landmarks, initial_pose, input_period, false_return_rate, name : as the class

        Raises
        ------
        ValueError
            naming the field, for arrays of the wrong shape, times that go backwards, or nothing left
        """
        times = _array(times, "times", (None,))
        detections = _array(detections, "detections", (times.shape[0], 2))
        if np.any(np.diff(times) < 0):
            raise ValueError("RecordedLog.from_detections: times must be non-decreasing (one frame's rows together)")
        keep = np.ones(times.shape, dtype=bool)
        dropped_frames = dropped_dets = 0
        if (truth_times is None) != (truth_poses is None):
            raise ValueError("RecordedLog.from_detections: give truth_times and truth_poses together")
        if truth_times is not None:
            truth_times = _array(truth_times, "truth_times", (None,))
            truth_poses = _array(truth_poses, "truth_poses", (truth_times.shape[0], 3))
            if truth_times.size < 1 or np.any(np.diff(truth_times) <= 0):
                raise ValueError("RecordedLog.from_detections: truth_times must be strictly increasing (and not empty)")
            keep = (times >= truth_times[0]) & (times <= truth_times[-1])
            dropped_dets = int(np.count_nonzero(~keep))
            dropped_frames = int(np.unique(times[~keep]).size)
            if dropped_dets:
                warnings.warn(f"log {name!r}: the truth covers t = {truth_times[0]:.2f}..{truth_times[-1]:.2f} s and "
                              f"the detections t = {times[0]:.2f}..{times[-1]:.2f} s, so {dropped_frames} frame(s) "
                              f"with {dropped_dets} detection(s) are dropped (counted as truth_dropped_*)",
                              TruthCoverageWarning, stacklevel=2)
        rows, frame_times, frame_start = frames_from_detections(times, keep)
        if frame_times.size == 0:
            raise ValueError(f"RecordedLog.from_detections: no detection left in log {name!r} (none inside the "
                             "truth's time span)")
        true_poses = None
        if truth_times is not None:
            true_poses = interpolate_poses(truth_times, truth_poses, frame_times, truth_max_gap)
        return cls(frame_times, frame_start, detections[rows], input_times, inputs, initial_pose=initial_pose,
                   true_poses=true_poses, landmarks=landmarks,
                   origins=None if origins is None else np.asarray(origins)[rows], input_period=input_period,
                   false_return_rate=false_return_rate, name=name, truth_dropped_frames=dropped_frames,
                   truth_dropped_detections=dropped_dets)

    # ---- the file --------------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the log to ``path`` (``.npz``, the format of :mod:`slam_gym.recorded.log`); returns the path."""
        path = Path(path)
        meta = {"format": LOG_FORMAT, "version": LOG_FORMAT_VERSION, "name": self.name,
                "input_period": self.input_period, "false_return_rate": self.false_return_rate,
                "truth_dropped_frames": int(self.truth_dropped_frames),
                "truth_dropped_detections": int(self.truth_dropped_detections)}
        arrays = {n: getattr(self, n) for n in _ARRAYS + _OPTIONAL if getattr(self, n) is not None}
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:  # a file object: np.savez would otherwise append ".npz" to another suffix
            np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)
        return path

    # ---- the replay ------------------------------------------------------------------------------------------
    def source(self, scenario: Scenario, motion_model, sensor_model, max_frames: int | None = None) -> RecordedSource:
        """The replay of this log under ``scenario``: the detections inside its field of view (``max_range``,
        ``half_fov``), frames without one left out, the inputs held between frames, at most ``max_frames`` frames;
        origins from the log or, without them, from a reference run (:class:`ReferenceAssociations`)."""
        frame_of = np.repeat(np.arange(self.n_frames), np.diff(self.frame_start))
        keep = in_view(self.detections, scenario.max_range, scenario.half_fov)
        rows, times, det_start = frames_from_detections(self.frame_times[frame_of], keep, max_frames)
        if times.size == 0:
            raise ValueError(f"log {self.name!r}: no detection inside the field of view (max_range="
                             f"{scenario.max_range}, half_fov={scenario.half_fov})")
        frames = frame_of[rows[det_start[:-1]]]  # the log's index of each kept frame
        seg_start, controls, dts = zero_order_hold(self.input_times, self.inputs, times, self.input_period)
        true_poses = np.full((times.size, 3), np.nan) if self.true_poses is None else self.true_poses[frames]
        detections = self.detections[rows]
        label_frame = None
        origins = None if self.origins is None else self.origins[rows]
        if origins is None:
            label_frame = ReferenceAssociations(scenario, motion_model, sensor_model, self.start_pose, times,
                                                seg_start, controls, dts, det_start, detections)
        src = RecordedSource(scenario, motion_model, sensor_model, self.start_pose, times, seg_start, controls, dts,
                             det_start, detections, origins, true_poses, self.landmarks, label_frame=label_frame)
        src.reference = label_frame
        src.recorded_false_rate = self.own_false_rate
        src.truth_dropped_frames = int(self.truth_dropped_frames)
        src.truth_dropped_detections = int(self.truth_dropped_detections)
        return src


def load_log(path: str | os.PathLike) -> RecordedLog:
    """Read a log written by :meth:`RecordedLog.save` (``allow_pickle=False``: no code runs).

    Raises
    ------
    ValueError
        where the file is not a slam-gym log of a version this code reads, or a field is bad (named)
    FileNotFoundError
        where there is no file
    """
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        names = set(z.files)
        if "meta" not in names:
            raise ValueError(f"{path} is not a slam-gym log: it has no 'meta' entry")
        meta = json.loads(str(z["meta"]))
        if meta.get("format") != LOG_FORMAT or meta.get("version") != LOG_FORMAT_VERSION:
            raise ValueError(f"{path} is not a slam-gym log of format version {LOG_FORMAT_VERSION} "
                             f"(its meta says {meta.get('format')!r} version {meta.get('version')!r})")
        missing = [n for n in _ARRAYS if n not in names]
        if missing:
            raise ValueError(f"{path}: the log lacks {missing}")
        arrays = {n: z[n] for n in _ARRAYS + _OPTIONAL if n in names}
    fields = {k: meta[k] for k in ("name", "input_period", "false_return_rate", "truth_dropped_frames",
                                   "truth_dropped_detections") if meta.get(k) is not None}
    return RecordedLog(**arrays, **fields)


def log_scenario(log: RecordedLog, motion_model=None) -> Scenario:
    """The default scenario of a log: its name, every detection in view (``max_range`` and ``half_fov`` the log's
    envelope), no added clutter, the world box around its truth, and Scenario's defaults otherwise (noise, p_D,
    gate): pass your sensor's and vehicle's as keywords."""
    z = log.detections
    points = [log.start_pose[None, :2]]
    if log.true_poses is not None:
        points.append(log.true_poses[np.all(np.isfinite(log.true_poses[:, :2]), axis=1), :2])
    if log.landmarks is not None:
        points.append(log.landmarks)
    pts = np.concatenate(points)
    lo, hi = pts.min(axis=0) - 5.0, pts.max(axis=0) + 5.0  # [m] a margin around the truth
    motion = "ackermann" if isinstance(motion_model, models.AckermannMotion) else "velocity"
    return Scenario(name=log.name, **RECORDED_FIELDS, n_landmarks=0 if log.landmarks is None else len(log.landmarks),
                    world_box=(float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])), motion=motion,
                    max_range=float(max(z[:, 0].max(), 1e-3)) if z.size else 1.0,
                    half_fov=float(min(max(np.abs(z[:, 1]).max(), 1e-3), np.pi)) if z.size else np.pi,
                    clutter_model="range_bearing", clutter_rate=0.0)
