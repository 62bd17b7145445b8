"""Compiled pose prediction with the velocity motion model (numba), behind the interface of
:func:`agents.phd.motion.predict_pose`.

The model is :func:`slam_gym.models.velocity_motion` (eq. 49 in its sinc form) and the propagation that of
``predict_pose``: ``P += Q_n`` once, then per control ``x = f(x, u)``, ``P = F_x P F_x^T + F_u Q_u F_u^T``, and
``P = (P + P^T) / 2`` at the end. Any other motion model takes the numpy path. :func:`is_pd` tells whether the
predicted covariance can be sampled from.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.phd import motion as reference
from agents.phd.kernels.small import cholesky3, finite3
from slam_gym.models import velocity_motion

__all__ = ["predict_pose", "is_pd"]


@njit(cache=True, error_model="numpy")
def _predict(pose, cov, controls, dts, Q_u, Q_n):
    x = pose.copy()
    P = cov + Q_n
    Fx = np.eye(3)
    Fu = np.zeros((3, 2))
    A = np.empty((3, 3))
    B = np.empty((3, 2))
    for k in range(controls.shape[0]):
        v, w, dt = controls[k, 0], controls[k, 1], dts[k]
        half = 0.5 * w * dt
        c = x[2] + half
        s = math.sin(half) / half if half != 0.0 else 1.0  # sinc(wT/2)
        if abs(half) < 1e-3:  # its derivative, a series where the closed form cancels
            ds = -half / 3.0 + half**3 / 30.0
        else:
            ds = (half * math.cos(half) - math.sin(half)) / half**2
        cos_c, sin_c = math.cos(c), math.sin(c)
        vts = v * dt * s
        x[0] = x[0] + vts * cos_c
        x[1] = x[1] + vts * sin_c
        x[2] = x[2] + w * dt
        Fx[0, 2] = -vts * sin_c
        Fx[1, 2] = vts * cos_c
        kk = v * dt * 0.5 * dt
        Fu[0, 0], Fu[0, 1] = dt * s * cos_c, kk * (ds * cos_c - s * sin_c)
        Fu[1, 0], Fu[1, 1] = dt * s * sin_c, kk * (ds * sin_c + s * cos_c)
        Fu[2, 0], Fu[2, 1] = 0.0, dt
        for i in range(3):  # A = F_x P, B = F_u Q_u
            for j in range(3):
                A[i, j] = Fx[i, 0] * P[0, j] + Fx[i, 1] * P[1, j] + Fx[i, 2] * P[2, j]
            for j in range(2):
                B[i, j] = Fu[i, 0] * Q_u[0, j] + Fu[i, 1] * Q_u[1, j]
        for i in range(3):  # P = A F_x^T + B F_u^T
            for j in range(3):
                P[i, j] = ((A[i, 0] * Fx[j, 0] + A[i, 1] * Fx[j, 1] + A[i, 2] * Fx[j, 2])
                           + (B[i, 0] * Fu[j, 0] + B[i, 1] * Fu[j, 1]))
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.5 * (P[i, j] + P[j, i])
    return x, out


def predict_pose(pose, cov, controls, dts, Q_u, Q_n, motion=velocity_motion):
    """:func:`agents.phd.motion.predict_pose` (another ``motion`` than the velocity model, or no control, takes
    the numpy path)."""
    if motion is not velocity_motion or controls.shape[0] == 0:
        return reference.predict_pose(pose, cov, controls, dts, Q_u, Q_n, motion)
    return _predict(np.asarray(pose, dtype=float), np.asarray(cov, dtype=float), np.asarray(controls, dtype=float),
                    np.asarray(dts, dtype=float).reshape(-1), np.asarray(Q_u, dtype=float),
                    np.asarray(Q_n, dtype=float))


@njit(cache=True, error_model="numpy")
def _is_pd(P):
    return finite3(P) and cholesky3(P, np.empty((3, 3)))


def is_pd(P):
    """:func:`agents.phd._numerics.is_pd`: P (3, 3) finite and its Cholesky factorisation (of the lower triangle)
    succeeds."""
    return bool(_is_pd(np.asarray(P, dtype=float)))
