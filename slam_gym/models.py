"""Motion and sensor models with analytic Jacobians.

Every model is a pure function of numpy arrays; the small frozen classes at the bottom bundle a model with its
constants so that the EKF back-end and the agents can be handed "the motion model" and "the sensor model" as one
object. Shapes are given in the docstrings; a pose is ``[x [m], y [m], heading [rad]]``.

References
----------
- Velocity motion model: Kaltiokallio et al., "PHD-SLAM 3.0", IEEE T-RO 40, 2024, eq. (49).
- Range-bearing sensor: same paper, eq. (50).
- Inverse sensor model (landmark initialisation): Wijesoma et al., "Toward multidimensional assignment data
  association in robot localization and mapping", IEEE T-RO 22(2), 2006, eq. (26)-(28).
- Ackermann vehicle at a laser offset: Guivant and Nebot's Victoria Park model (constants in the data set's notes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = [
    "wrap_angle",
    "velocity_motion",
    "ackermann_motion",
    "range_bearing",
    "inverse_range_bearing",
    "MotionModel",
    "SensorModel",
    "VelocityMotion",
    "AckermannMotion",
    "RangeBearingSensor",
    "LinearMotion",
    "CartesianSensor",
]


def wrap_angle(angle):
    """Wrap angles [rad] to the half-open interval [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def velocity_motion(pose: np.ndarray, control: np.ndarray, dt: float):
    """Velocity motion model, PHD-SLAM 3.0 eq. (49), with its Jacobians.

    Eq. (49) divides by the turn rate w. It is evaluated here in the equivalent form
    ``x' = x + v T sinc(w T / 2) cos(theta + w T / 2)`` (and ``sin`` for y), which is exact for every w and tends to
    straight-line motion as w -> 0, so the small-turn-rate limit needs no branch.

    Parameters
    ----------
    pose : (3,) array, [x [m], y [m], theta [rad]]
    control : (2,) array, [v [m/s], w [rad/s]]
    dt : float, step length T [s]

    Returns
    -------
    new_pose : (3,) array (heading not wrapped)
    F_x : (3, 3) Jacobian with respect to the pose
    F_u : (3, 2) Jacobian with respect to the control
    """
    # one pose at a time: scalar arithmetic (numpy's per-call cost is most of the time at this size)
    x, y, th = _floats(pose, 3)
    v, w = _floats(control, 2)
    dt = float(dt)
    half = 0.5 * w * dt
    c = th + half
    s = _sinc_scalar(half)
    ds = _dsinc_scalar(half)
    cos_c, sin_c = math.cos(c), math.sin(c)
    vts = v * dt * s
    new_pose = np.array([x + vts * cos_c, y + vts * sin_c, th + w * dt])
    F_x = np.array([[1.0, 0.0, -vts * sin_c], [0.0, 1.0, vts * cos_c], [0.0, 0.0, 1.0]])
    # d/dw of v T s(wT/2) cos(th + wT/2) = v T (T/2) [s' cos c - s sin c]
    k = v * dt * 0.5 * dt
    F_u = np.array(
        [
            [dt * s * cos_c, k * (ds * cos_c - s * sin_c)],
            [dt * s * sin_c, k * (ds * sin_c + s * cos_c)],
            [0.0, dt],
        ]
    )
    return new_pose, F_x, F_u


def _floats(a, n: int) -> list:
    """The n entries of a small vector as Python floats (ValueError naming the length otherwise)."""
    out = np.asarray(a, dtype=float).reshape(-1).tolist()
    if len(out) != n:
        raise ValueError(f"expected {n} values, got {len(out)}")
    return out


def _sinc_scalar(a: float) -> float:
    """sin(a) / a for one float, smooth through a = 0."""
    return math.sin(a) / a if a != 0.0 else 1.0


def _dsinc_scalar(a: float) -> float:
    """Derivative of sin(a) / a for one float; a series below |a| < 1e-3 where the closed form cancels."""
    if abs(a) < 1e-3:
        return -a / 3.0 + a**3 / 30.0
    return (a * math.cos(a) - math.sin(a)) / a**2


def ackermann_motion(
    pose: np.ndarray,
    control: np.ndarray,
    dt: float,
    wheelbase: float,
    encoder_offset: float = 0.0,
    laser_a: float = 0.0,
    laser_b: float = 0.0,
):
    """Ackermann (bicycle) vehicle whose tracked point is a laser mounted at an offset, with Jacobians.

    The pose is that of the laser; the speed is measured by an encoder on the left rear wheel,
    ``encoder_offset`` [m] (H) from the axle centre, so the centre speed is ``v_c = v / (1 - tan(alpha) H / L)``.

    ::

        x' = x + T v_c [cos(phi) - tan(alpha) / L (a sin(phi) + b cos(phi))]
        y' = y + T v_c [sin(phi) + tan(alpha) / L (a cos(phi) - b sin(phi))]
        phi' = phi + T v_c tan(alpha) / L

    With ``H = a = b = 0`` this is the plain kinematic bicycle at the rear axle.

    Parameters
    ----------
    pose : (3,) array, [x [m], y [m], phi [rad]]
    control : (2,) array, [v [m/s] (encoder speed), alpha [rad] (steering angle)]
    dt : float [s]
    wheelbase : float, L [m]
    encoder_offset : float, H [m]
    laser_a, laser_b : float, laser position forward of the rear axle and lateral [m]

    Returns
    -------
    new_pose : (3,) array; F_x : (3, 3); F_u : (3, 2)
    """
    # one pose at a time: scalar arithmetic (numpy's per-call cost is most of the time at this size)
    x, y, phi = _floats(pose, 3)
    v, alpha = _floats(control, 2)
    L, H, a, b = float(wheelbase), float(encoder_offset), float(laser_a), float(laser_b)
    dt = float(dt)
    t = math.tan(alpha)
    sec2 = 1.0 + t * t
    denom = 1.0 - t * H / L
    vc = v / denom
    dvc_dv = 1.0 / denom
    dvc_da = v * (H / L) * sec2 / denom**2
    cphi, sphi = math.cos(phi), math.sin(phi)
    lat_x = a * sphi + b * cphi  # lever-arm terms
    lat_y = a * cphi - b * sphi
    gx = cphi - t / L * lat_x
    gy = sphi + t / L * lat_y
    new_pose = np.array([x + dt * vc * gx, y + dt * vc * gy, phi + dt * vc * t / L])
    dgx_dphi = -sphi - t / L * lat_y
    dgy_dphi = cphi - t / L * lat_x
    F_x = np.array([[1.0, 0.0, dt * vc * dgx_dphi], [0.0, 1.0, dt * vc * dgy_dphi], [0.0, 0.0, 1.0]])
    F_u = np.array(
        [
            [dt * dvc_dv * gx, dt * (dvc_da * gx - vc * sec2 / L * lat_x)],
            [dt * dvc_dv * gy, dt * (dvc_da * gy + vc * sec2 / L * lat_y)],
            [dt * dvc_dv * t / L, dt / L * (dvc_da * t + vc * sec2)],
        ]
    )
    return new_pose, F_x, F_u


def range_bearing(pose: np.ndarray, landmarks: np.ndarray):
    """Range-bearing measurement of landmarks from a pose, PHD-SLAM 3.0 eq. (50), with Jacobians.

    Parameters
    ----------
    pose : (3,) array, or (n, 3), one pose per landmark
    landmarks : (n, 2) array of landmark positions [m]

    Returns
    -------
    z : (n, 2) array, [range [m], bearing [rad]] (bearing wrapped)
    H_x : (n, 2, 3) Jacobian with respect to the pose
    H_m : (n, 2, 2) Jacobian with respect to the landmark
    """
    landmarks = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    pose = np.asarray(pose, dtype=float)
    dx = landmarks[:, 0] - pose[..., 0]
    dy = landmarks[:, 1] - pose[..., 1]
    q = dx * dx + dy * dy
    r = np.sqrt(q)
    n = landmarks.shape[0]
    z = np.empty((n, 2))
    z[:, 0] = r
    z[:, 1] = wrap_angle(np.arctan2(dy, dx) - pose[..., 2])
    H_m = np.empty((n, 2, 2))
    H_m[:, 0, 0] = dx / r
    H_m[:, 0, 1] = dy / r
    H_m[:, 1, 0] = -dy / q
    H_m[:, 1, 1] = dx / q
    H_x = np.zeros((n, 2, 3))
    H_x[:, :, :2] = -H_m
    H_x[:, 1, 2] = -1.0
    return z, H_x, H_m


def inverse_range_bearing(pose: np.ndarray, z: np.ndarray):
    """Landmark position from a range-bearing measurement, MDA eq. (26), with Jacobians (eq. 28).

    Parameters
    ----------
    pose : (3,) array
    z : (n, 2) array of [range, bearing]

    Returns
    -------
    m : (n, 2) positions [m]; G_x : (n, 2, 3) Jacobian w.r.t. the pose; G_z : (n, 2, 2) w.r.t. the measurement
    """
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    r, b = z[:, 0], z[:, 1]
    ang = pose[2] + b
    c, s = np.cos(ang), np.sin(ang)
    n = z.shape[0]
    m = np.empty((n, 2))
    m[:, 0] = pose[0] + r * c
    m[:, 1] = pose[1] + r * s
    G_x = np.zeros((n, 2, 3))
    G_x[:, 0, 0] = 1.0
    G_x[:, 1, 1] = 1.0
    G_x[:, 0, 2] = -r * s
    G_x[:, 1, 2] = r * c
    G_z = np.empty((n, 2, 2))
    G_z[:, 0, 0] = c
    G_z[:, 0, 1] = -r * s
    G_z[:, 1, 0] = s
    G_z[:, 1, 1] = r * c
    return m, G_x, G_z


# --------------------------------------------------------------------------------------------------------------
# Model objects handed to the back-end and to agents.


class MotionModel(Protocol):
    """Anything with ``predict(pose, control, dt) -> (new_pose, F_x, F_u)``."""

    def predict(self, pose: np.ndarray, control: np.ndarray, dt: float): ...


class SensorModel(Protocol):
    """A 2-D point-landmark sensor: measurement, its inverse, and the innovation rule."""

    angular: tuple[bool, bool]  # which measurement components are angles (wrapped in residuals)

    def measure(self, pose: np.ndarray, landmarks: np.ndarray): ...  # pose (3,) or (n, 3), one per landmark

    def inverse(self, pose: np.ndarray, z: np.ndarray): ...

    def residual(self, z: np.ndarray, z_pred: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class VelocityMotion:
    """Unicycle with control [v [m/s], w [rad/s]], eq. (49)."""

    def predict(self, pose, control, dt):
        return velocity_motion(pose, control, dt)


@dataclass(frozen=True)
class AckermannMotion:
    """Ackermann vehicle with control [v [m/s], steering [rad]] tracked at a laser offset."""

    wheelbase: float = 2.83  # L [m]
    encoder_offset: float = 0.0  # H [m]
    laser_a: float = 0.0  # [m] forward of the rear axle
    laser_b: float = 0.0  # [m] lateral

    def __post_init__(self):
        if not self.wheelbase > 0:
            raise ValueError(f"AckermannMotion.wheelbase must be > 0, got {self.wheelbase!r}")

    def predict(self, pose, control, dt):
        return ackermann_motion(
            pose, control, dt, self.wheelbase, self.encoder_offset, self.laser_a, self.laser_b
        )


@dataclass(frozen=True)
class RangeBearingSensor:
    """Range-bearing sensor at the pose origin (eq. 50); bearings wrapped in residuals."""

    angular: tuple[bool, bool] = (False, True)

    def measure(self, pose, landmarks):
        return range_bearing(pose, landmarks)

    def inverse(self, pose, z):
        return inverse_range_bearing(pose, z)

    def residual(self, z, z_pred):
        d = np.asarray(z, dtype=float) - z_pred
        d[..., 1] = wrap_angle(d[..., 1])
        return d


@dataclass(frozen=True)
class LinearMotion:
    """x' = x + T u with a 3-D control [vx, vy, w]; linear, for exactness tests of the back-end."""

    def predict(self, pose, control, dt):
        return np.asarray(pose, dtype=float) + dt * np.asarray(control, dtype=float), np.eye(3), dt * np.eye(3)


@dataclass(frozen=True)
class CartesianSensor:
    """z = m - p (landmark position relative to the robot, world axes); linear, for exactness tests."""

    angular: tuple[bool, bool] = (False, False)

    def measure(self, pose, landmarks):
        landmarks = np.asarray(landmarks, dtype=float).reshape(-1, 2)
        n = landmarks.shape[0]
        H_x = np.zeros((n, 2, 3))
        H_x[:, 0, 0] = H_x[:, 1, 1] = -1.0
        H_m = np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
        return landmarks - np.asarray(pose, dtype=float)[..., :2], H_x, H_m

    def inverse(self, pose, z):
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        n = z.shape[0]
        G_x = np.zeros((n, 2, 3))
        G_x[:, 0, 0] = G_x[:, 1, 1] = 1.0
        G_z = np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
        return z + np.asarray(pose, dtype=float)[:2], G_x, G_z

    def residual(self, z, z_pred):
        return np.asarray(z, dtype=float) - z_pred
