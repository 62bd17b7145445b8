"""Frame sources: where the env's inputs and ground truth come from.

A source yields :class:`Frame` objects: the odometry since the previous frame, the measurement frame, and the ground
truth (true pose and the origin of every measurement). Truth stays inside the env; agents never see a ``Frame``.

:class:`SimulatedSource` is the seeded simulator of every ``Mda*`` and ``PhdSynthetic`` scenario.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from . import models, paths
from .kernels import reference as kernels_reference
from .kernels import select as select_kernels
from .paths import true_trajectory  # public here too (its earlier home)
from .scenarios import Scenario

__all__ = ["ORIGIN_CLUTTER", "ORIGIN_MOVING", "Frame", "SimulatedSource", "true_trajectory"]

ORIGIN_CLUTTER = -1  #: truth label of a clutter return
ORIGIN_MOVING = -2  #: truth label of a return from a moving object


@dataclass(frozen=True, eq=False)
class Frame:
    """One sensor frame with the inputs that led to it, and its ground truth.

    Attributes
    ----------
    index : int, frame number (0 = first frame, no input before it)
    time : float [s]
    controls : (s, 2) odometry inputs since the previous frame, applied in order (zero-order hold)
    control_dts : (s,) duration of each input [s]
    z : (n, 2) measurements [range m, bearing rad], in random order
    true_pose : (3,) true pose at the frame (NaN where the source has no pose truth)
    origin : (n,) truth of each measurement: landmark index >= 0, ORIGIN_CLUTTER or ORIGIN_MOVING
    detectable : (k,) landmark indices in view and not occluded at this frame (whether or not detected)
    """

    index: int
    time: float
    controls: np.ndarray
    control_dts: np.ndarray
    z: np.ndarray
    true_pose: np.ndarray
    origin: np.ndarray
    detectable: np.ndarray


class SimulatedSource:
    """Seeded simulator of a :class:`Scenario`.

    Per frame: landmarks in the field of view (and not hidden behind a moving object) are detected with probability
    p_D (constant or falling linearly with range); moving objects in view return too; a Poisson number of clutter
    points is drawn uniformly in the footprint area (or uniformly in range and bearing); Gaussian noise is added;
    bearings are wrapped, and the frame is shuffled so that the order of returns says nothing about their origin.
    With ``thin_after_noise`` (the PHD-SLAM 3.0 generator) noise is added to every return, clutter included, and then
    every return is kept with probability p_D.

    Known tell, kept under the ``-v0`` ids so that episodes stay as recorded: without ``thin_after_noise`` the noise
    is added after the field-of-view test and clutter gets none, so a return just outside the field of view (about
    1 % of landmark returns on the MDA presets, never a clutter one) is certainly a landmark's.
    """

    def __init__(self, scenario: Scenario, world_landmarks: np.ndarray | None = None,
                 world_controls: np.ndarray | None = None, kernels=None):
        self.scenario = scenario
        self.kernels = select_kernels(kernels)  # the numpy reference or the compiled kernels: the same frames
        self.motion_model = paths.motion_model(scenario)
        self.sensor_model = models.RangeBearingSensor()
        self.initial_pose = np.asarray(scenario.initial_pose, dtype=float)  # known start: it fixes the map frame
        self._world_landmarks = None if world_landmarks is None else np.asarray(world_landmarks, dtype=float)
        self.true_poses, self.true_controls = true_trajectory(scenario, world_controls)
        self._chol_Q = np.sqrt(scenario.Q)  # diagonal
        self._q_std = self._chol_Q.diagonal().copy()
        self._clutter_mean = scenario.expected_clutter
        self._sigma = np.array([scenario.range_noise, scenario.bearing_noise])  # measurement noise std [m, rad]
        self._rng: np.random.Generator | None = None
        self.landmarks = np.zeros((0, 2))
        self._k = 0

    # ------------------------------------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self.scenario.episode_steps

    def reset(self, rng: np.random.Generator, landmarks: np.ndarray | None = None) -> Frame:
        sc = self.scenario
        self._rng = rng
        if landmarks is not None:
            self.landmarks = np.asarray(landmarks, dtype=float).reshape(-1, 2)
        elif self._world_landmarks is not None:
            self.landmarks = self._world_landmarks.copy()
        else:
            x0, x1, y0, y1 = sc.world_box
            self.landmarks = np.column_stack(
                [rng.uniform(x0, x1, sc.n_landmarks), rng.uniform(y0, y1, sc.n_landmarks)]
            )
        n_obj = rng.poisson(sc.moving_object_density * (sc.world_box[1] - sc.world_box[0])
                            * (sc.world_box[3] - sc.world_box[2])) if sc.moving_object_density > 0 else 0
        x0, x1, y0, y1 = sc.world_box
        self.objects = np.column_stack([rng.uniform(x0, x1, n_obj), rng.uniform(y0, y1, n_obj)])
        self.object_vel = rng.normal(0.0, sc.moving_object_speed, (n_obj, 2))
        self._landmark_views = self._views_along_path(self.landmarks)
        self._k = 0
        return self._frame(0, np.zeros((0, 2)), np.zeros(0))

    def _views_along_path(self, landmarks: np.ndarray) -> list:
        """Per frame of the (fixed) true path: the landmarks in the field of view and their true range-bearing,
        (indices (v,), z (v, 2)), computed for the whole episode in one pass (the path and the world are fixed)."""
        poses = self.true_poses
        dx = landmarks[None, :, 0] - poses[:, 0, None]
        dy = landmarks[None, :, 1] - poses[:, 1, None]
        z = np.empty(dx.shape + (2,))
        z[..., 0] = np.sqrt(dx * dx + dy * dy)
        z[..., 1] = models.wrap_angle(np.arctan2(dy, dx) - poses[:, 2, None])
        view = (z[..., 0] <= self.scenario.max_range) & (np.abs(z[..., 1]) <= self.scenario.half_fov)
        frame, idx = view.nonzero()
        bounds = np.searchsorted(frame, np.arange(poses.shape[0] + 1))
        zv = z[frame, idx]
        return [(idx[a:b], zv[a:b]) for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist())]

    def next(self) -> Frame | None:
        """The next frame, or None after the last one."""
        if self._k + 1 >= self.n_frames:
            return None
        sc = self.scenario
        u_true = self.true_controls[self._k]
        odo = u_true + self._q_std * self._rng.standard_normal(2)
        self._k += 1
        self._move_objects()
        return self._frame(self._k, odo[None, :], np.array([sc.dt]))

    # ------------------------------------------------------------------------------------------------------
    def _move_objects(self):
        if self.objects.shape[0] == 0:
            return
        sc, rng = self.scenario, self._rng
        self.object_vel += rng.normal(0.0, sc.moving_object_accel * np.sqrt(sc.dt), self.object_vel.shape)
        self.objects += self.object_vel * sc.dt
        x0, x1, y0, y1 = sc.world_box
        for axis, (lo, hi) in enumerate(((x0, x1), (y0, y1))):  # reflect at the walls
            low, high = self.objects[:, axis] < lo, self.objects[:, axis] > hi
            self.objects[low, axis] = 2 * lo - self.objects[low, axis]
            self.objects[high, axis] = 2 * hi - self.objects[high, axis]
            self.object_vel[low | high, axis] *= -1.0

    def _p_detect(self, r: np.ndarray) -> np.ndarray:
        sc = self.scenario
        if sc.p_detect_model == "linear":
            return sc.p_detect * np.clip(1.0 - r / sc.max_range, 0.0, 1.0)
        out = np.empty(r.shape)
        out.fill(sc.p_detect)
        return out

    def _in_view(self, z: np.ndarray) -> np.ndarray:
        sc = self.scenario
        return (z[:, 0] <= sc.max_range) & (np.abs(z[:, 1]) <= sc.half_fov)

    def _frame(self, k: int, controls: np.ndarray, dts: np.ndarray) -> Frame:
        sc, rng = self.scenario, self._rng
        pose = self.true_poses[k]
        in_view, z_view = self._landmark_views[k]
        if self.objects.shape[0]:
            z_obj = _range_bearing(pose, self.objects)
            zo = z_obj[self._in_view(z_obj)]
            # a landmark is hidden when an object nearer than it crosses the ray to it
            dth = models.wrap_angle(z_view[:, 1][:, None] - zo[None, :, 1])
            perp = zo[None, :, 0] * np.abs(np.sin(dth))
            hidden = ((zo[None, :, 0] < z_view[:, 0][:, None]) & (np.abs(dth) < np.pi / 2)
                      & (perp < sc.moving_object_radius)).any(axis=1)
            in_view, z_view = in_view[~hidden], z_view[~hidden]
        else:
            zo = _NO_Z
        n_view, n_obj = in_view.shape[0], zo.shape[0]
        n_clutter = rng.poisson(self._clutter_mean)
        u = rng.random((n_clutter, 2))
        area = sc.clutter_model == "area"
        if not n_obj and not sc.thin_after_noise:  # the common case, through the kernels
            p_d = sc.p_detect if sc.p_detect_model == "constant" else self._p_detect(z_view[:, 0])
            kept = rng.random(n_view) < p_d
            noise = rng.standard_normal((int(np.count_nonzero(kept)), 2))
            perm = rng.permutation(noise.shape[0] + n_clutter)
            z, org = self.kernels.common_frame(z_view, in_view, kept, noise, self._sigma, u, sc.max_range, sc.half_fov,
                                               area, perm, ORIGIN_CLUTTER)
            return self._new_frame(k, controls, dts, z, org, pose, in_view)
        # every return, true ones first: landmarks in view, moving objects, then clutter
        z = np.concatenate([z_view, zo, kernels_reference.clutter_returns(u, sc.max_range, sc.half_fov, area)])
        org = np.concatenate([in_view, np.full(n_obj, ORIGIN_MOVING), np.full(n_clutter, ORIGIN_CLUTTER)])
        org = org.astype(np.int64)
        sigma = self._sigma
        if sc.thin_after_noise:
            z = z + sigma * rng.standard_normal(z.shape)
            keep = rng.random(z.shape[0]) < sc.p_detect
            z, org = z[keep], org[keep]
        else:
            n_true = n_view + n_obj
            keep = np.ones(z.shape[0], dtype=bool)
            keep[:n_true] = rng.random(n_true) < self._p_detect(z[:n_true, 0])
            z, org = z[keep], org[keep]
            n_kept = z.shape[0] - n_clutter
            z[:n_kept] += sigma * rng.standard_normal((n_kept, 2))
        z, org = kernels_reference.fold_and_shuffle(z, org, rng.permutation(z.shape[0]))
        return self._new_frame(k, controls, dts, z, org, pose, in_view)

    def _new_frame(self, k, controls, dts, z, org, pose, in_view) -> Frame:
        # Frame(...) without the frozen dataclass's per-field object.__setattr__ (the same object)
        frame = object.__new__(Frame)
        frame.__dict__.update(index=k, time=k * self.scenario.dt, controls=controls, control_dts=dts, z=z,
                              true_pose=pose.copy(), origin=org, detectable=in_view.astype(np.int64))
        return frame


_NO_Z = np.zeros((0, 2))
_NO_Z.flags.writeable = False


def _range_bearing(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(n, 2) range-bearing of points (n, 2) from a pose, as :func:`slam_gym.models.range_bearing` without Jacobians."""
    dx = points[:, 0] - pose[0]
    dy = points[:, 1] - pose[1]
    z = np.empty((points.shape[0], 2))
    z[:, 0] = np.sqrt(dx * dx + dy * dy)
    z[:, 1] = models.wrap_angle(np.arctan2(dy, dx) - pose[2])
    return z
