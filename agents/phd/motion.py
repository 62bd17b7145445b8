"""Pose prediction of a PHD-SLAM particle (spec step a), the numpy reference of
:func:`agents.phd.kernels.motion.predict_pose`."""

from __future__ import annotations

import numpy as np

from slam_gym.models import velocity_motion

__all__ = ["predict_pose"]


def predict_pose(
    pose: np.ndarray,
    cov: np.ndarray,
    controls: np.ndarray,
    dts: np.ndarray,
    Q_u: np.ndarray,
    Q_n: np.ndarray,
    motion=velocity_motion,
) -> tuple[np.ndarray, np.ndarray]:
    """Pose prediction of spec step a: ``P += Q_n`` once, then per control ``x = f(x, u)``,
    ``P = F_x P F_x^T + F_u Q_u F_u^T`` (by default the velocity model, eq. 49). No controls: nothing changes.

    pose (3,), cov (3, 3), controls (s, 2), dts (s,), Q_u (2, 2), Q_n (3, 3), ``motion(pose, u, dt) -> (pose, F_x,
    F_u)``; returns the predicted pose (3,) and covariance (3, 3).
    """
    x, P = pose, cov
    if controls.shape[0]:
        P = P + Q_n
        for u, dt in zip(controls, dts):
            x, F_x, F_u = motion(x, u, dt)
            P = F_x @ P @ F_x.T + F_u @ Q_u @ F_u.T
        P = 0.5 * (P + P.T)
    return x, P
