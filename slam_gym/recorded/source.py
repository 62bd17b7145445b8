"""The generic recorded source: a log's frames replayed with the interface of a simulated source.

A *recorded source* replays a log frame by frame with the interface of :class:`~slam_gym.sources.SimulatedSource`
(``reset(rng) -> Frame``, ``next() -> Frame | None``, ``motion_model``, ``sensor_model``, ``initial_pose``,
``landmarks``, ``scenario``, ``n_frames``):

- a *frame* is one sensor reading with at least one detection kept by the scenario's field of view, at its recorded
  time (:func:`frames_from_detections` groups flat detection rows into frames);
- the inputs between two frames are every input sample logged between them, each held until the next sample or the
  frame (zero-order hold with the real time stamps, :func:`zero_order_hold`); before the first sample the input is 0;
- optional artificial clutter, Poisson(``clutter_rate``) per frame, uniform in range and bearing over the field of view
  (or uniform in area with ``clutter_model="area"``), no noise, drawn from the env's generator handed to ``reset``;
  the frame is shuffled with the same generator;
- ground truth where the log has it: the pose at each frame (NaN where unknown), the landmark map, the origin of
  each detection.
"""

from __future__ import annotations

import copy

import numpy as np

from .. import models
from ..scenarios import Scenario
from ..sources import ORIGIN_CLUTTER, Frame

__all__ = ["zero_order_hold", "interpolate_poses", "in_view", "frames_from_detections", "RecordedSource",
           "TruthCoverageWarning", "RECORDED_FIELDS", "episode_frames"]

#: what every recorded data set's scenario shares: the world and the path are the log's, the episode is the log
#: (the envs replace ``episode_steps`` by its length; the placeholder is longer than any log, so that a scenario
#: handed to ``SlamGymEnv(scenario, source=...)`` unchanged is refused with the log's length, not cut to a few
#: frames), and the source sets the initial pose (``initial_pose`` is unused)
RECORDED_FIELDS = dict(world="recorded", path="recorded", initial_pose=(0.0, 0.0, 0.0), episode_steps=100_000)


class TruthCoverageWarning(UserWarning):
    """A recorded log's truth covers less than the log: the frames it does not cover are dropped (and counted)."""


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


def in_view(z: np.ndarray, max_range: float, half_fov: float) -> np.ndarray:
    """(...,) bool: range-bearing detections ``z`` (..., 2) inside the field of view (r <= max_range,
    |bearing| <= half_fov)."""
    return (z[..., 0] <= max_range) & (np.abs(z[..., 1]) <= half_fov)


def frames_from_detections(times: np.ndarray, keep: np.ndarray | None = None, max_frames: int | None = None):
    """Group flat detection rows into frames: consecutive rows of equal time are one frame.

    Parameters
    ----------
    times : (D,) non-decreasing time of each detection row [s] (the rows of one sensor reading share a time)
    keep : (D,) bool, the rows to keep (default: all); a frame without a kept row is left out
    max_frames : keep at most this many frames (the first ones; None: all)

    Returns
    -------
    rows : (d,) int, the indices of the kept rows, frame by frame
    frame_times : (K,) the time of each frame [s]
    det_start : (K + 1,) int, frame ``k`` holds ``rows[det_start[k]:det_start[k + 1]]``
    """
    times = np.asarray(times, dtype=float)
    if keep is None:
        keep = np.ones(times.shape, dtype=bool)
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


def episode_frames(episode_steps) -> int | None:
    """The frame limit of an ``episode_steps`` keyword of a recorded env: None (the whole log) or an int >= 1.

    Raises
    ------
    ValueError
        for anything else (a bool, a float, a number < 1), naming the field
    """
    if episode_steps is None:
        return None
    if isinstance(episode_steps, bool) or not isinstance(episode_steps, (int, np.integer)) or episode_steps < 1:
        raise ValueError("Scenario.episode_steps: must be an integer >= 1 (or None: the whole log), "
                         f"got {episode_steps!r}")
    return int(episode_steps)  # one env step per frame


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

    Attributes
    ----------
    recorded_false_rate : float, the data's own false returns per frame (a model fact for the filter; 0 unless a
        data set's source measures it)
    truth_dropped_frames, truth_dropped_detections : int, the frames and detections of the log left out because its
        truth does not cover them (0 unless a data set's source drops some, with a :class:`TruthCoverageWarning`)
    """

    recorded_false_rate = 0.0
    truth_dropped_frames = 0
    truth_dropped_detections = 0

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
        self.label_frame = label_frame
        self.true_poses = np.asarray(true_poses, dtype=float).reshape(-1, 3)
        self.landmarks = None if landmarks is None else np.asarray(landmarks, dtype=float).reshape(-1, 2)
        K = self.times.shape[0]
        self.detectable = detectable if detectable is not None else [np.zeros(0, dtype=np.int64)] * K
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

    def for_scenario(self, scenario: Scenario) -> "RecordedSource":
        """This replay for an episode of ``scenario``: its clutter settings, its first ``episode_steps`` frames.

        The source itself where nothing changes, else a shallow copy (the arrays are shared, read as slices).

        Raises
        ------
        ValueError
            where ``scenario.episode_steps`` exceeds the frames of the replay
        """
        n = scenario.episode_steps
        if n > self.n_frames:
            raise ValueError(f"Scenario.episode_steps={n}: the log has only {self.n_frames} frames (those with a "
                             "detection in the field of view that the truth covers); ask for at most that many")
        if n == self.n_frames and scenario is self.scenario:
            return self
        out = copy.copy(self)
        out.scenario = scenario
        if n < self.n_frames:
            d, s = self.det_start[n], self.seg_start[n]
            out.times, out.true_poses, out.detectable = self.times[:n], self.true_poses[:n], self.detectable[:n]
            out.seg_start, out.controls, out.dts = self.seg_start[:n + 1], self.controls[:s], self.dts[:s]
            out.det_start, out.detections = self.det_start[:n + 1], self.detections[:d]
            out.origins = None if self.origins is None else self.origins[:d]
        return out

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
        return np.asarray(self.label_frame(k), dtype=np.int64)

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
            detectable=np.asarray(self.detectable[k], dtype=np.int64),
        )
