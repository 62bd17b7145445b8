"""Compiled closed forms on 2x2 and 3x3 matrices shared by the PHD-SLAM kernels (numba).

Each one is the scalar form of a numpy operation of the reference code: the wrapped angle of
:func:`slam_gym.models.wrap_angle`, the adjugate inverse of :func:`agents.phd._numerics.inv2`, the Cholesky
factorisation that LAPACK's ``potrf`` performs on the lower triangle (refused where a pivot is not positive or is
NaN), and Sylvester's criterion of :func:`agents.phd.proposal.ipl_moments`' positive-definiteness check.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LOG_2PI = math.log(2.0 * math.pi)
TWO_PI = 2.0 * math.pi


@njit(cache=True, error_model="numpy")
def wrap(a):
    """An angle [rad] wrapped to [-pi, pi): ``(a + pi) mod 2 pi - pi``, numpy's floor remainder."""
    return (a + np.pi) % TWO_PI - np.pi


@njit(cache=True, error_model="numpy")
def cholesky3(S, L):
    """Lower Cholesky factor of the 3x3 matrix whose lower triangle is S (3, 3), into L (3, 3); False (L
    undefined) where a pivot is not positive, as LAPACK refuses it."""
    a = S[0, 0]
    if not a > 0.0:
        return False
    l00 = math.sqrt(a)
    l10 = S[1, 0] / l00
    l20 = S[2, 0] / l00
    a = S[1, 1] - l10 * l10
    if not a > 0.0:
        return False
    l11 = math.sqrt(a)
    l21 = (S[2, 1] - l20 * l10) / l11
    a = S[2, 2] - (l20 * l20 + l21 * l21)
    if not a > 0.0:
        return False
    L[0, 0], L[0, 1], L[0, 2] = l00, 0.0, 0.0
    L[1, 0], L[1, 1], L[1, 2] = l10, l11, 0.0
    L[2, 0], L[2, 1], L[2, 2] = l20, l21, math.sqrt(a)
    return True


@njit(cache=True, error_model="numpy")
def logpdf3(x, mu, L):
    """log N(x; mu, L L^T) of 3-vectors through a lower Cholesky factor L (3, 3): forward substitution
    ``L y = x - mu``, ``-0.5 (3 log 2 pi + 2 sum log L_ii + |y|^2)``."""
    y0 = (x[0] - mu[0]) / L[0, 0]
    y1 = ((x[1] - mu[1]) - L[1, 0] * y0) / L[1, 1]
    y2 = ((x[2] - mu[2]) - (L[2, 0] * y0 + L[2, 1] * y1)) / L[2, 2]
    log_det = 2.0 * (math.log(L[0, 0]) + math.log(L[1, 1]) + math.log(L[2, 2]))
    return -0.5 * (3.0 * LOG_2PI + log_det + (y0 * y0 + y1 * y1 + y2 * y2))


@njit(cache=True, error_model="numpy")
def det3(S):
    """Determinant of a 3x3 matrix by cofactors of the first row."""
    return (S[0, 0] * (S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]) - S[0, 1] * (S[1, 0] * S[2, 2] - S[1, 2] * S[2, 0])
            + S[0, 2] * (S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]))


@njit(cache=True, error_model="numpy")
def finite3(S):
    """Whether every entry of a 3x3 matrix is finite."""
    for i in range(3):
        for j in range(3):
            if not math.isfinite(S[i, j]):
                return False
    return True


@njit(cache=True, error_model="numpy")
def is_pd3(S):
    """Whether a symmetric 3x3 matrix is finite with positive leading minors (Sylvester's criterion)."""
    if not finite3(S):
        return False
    return S[0, 0] > 0.0 and S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0] > 0.0 and det3(S) > 0.0


@njit(cache=True, error_model="numpy")
def kl3(mu0, S0, mu1, S1):
    """KL(N(mu0, S0) || N(mu1, S1)) of 3-D Gaussians, symmetric positive definite S0, S1 (3, 3):
    ``0.5 [tr(S1^-1 S0) + dm^T S1^-1 dm - 3 + log|S1| - log|S0|]``, ``dm = mu1 - mu0``, S1^-1 by the adjugate."""
    c00 = S1[1, 1] * S1[2, 2] - S1[1, 2] * S1[2, 1]
    c01 = S1[0, 2] * S1[2, 1] - S1[0, 1] * S1[2, 2]
    c02 = S1[0, 1] * S1[1, 2] - S1[0, 2] * S1[1, 1]
    c10 = S1[1, 2] * S1[2, 0] - S1[1, 0] * S1[2, 2]
    c11 = S1[0, 0] * S1[2, 2] - S1[0, 2] * S1[2, 0]
    c12 = S1[0, 2] * S1[1, 0] - S1[0, 0] * S1[1, 2]
    c20 = S1[1, 0] * S1[2, 1] - S1[1, 1] * S1[2, 0]
    c21 = S1[0, 1] * S1[2, 0] - S1[0, 0] * S1[2, 1]
    c22 = S1[0, 0] * S1[1, 1] - S1[0, 1] * S1[1, 0]
    det1 = S1[0, 0] * c00 + S1[0, 1] * c10 + S1[0, 2] * c20
    tr = (c00 * S0[0, 0] + c01 * S0[1, 0] + c02 * S0[2, 0] + c10 * S0[0, 1] + c11 * S0[1, 1] + c12 * S0[2, 1]
          + c20 * S0[0, 2] + c21 * S0[1, 2] + c22 * S0[2, 2]) / det1
    d0, d1, d2 = mu1[0] - mu0[0], mu1[1] - mu0[1], mu1[2] - mu0[2]
    maha = (d0 * (c00 * d0 + c01 * d1 + c02 * d2) + d1 * (c10 * d0 + c11 * d1 + c12 * d2)
            + d2 * (c20 * d0 + c21 * d1 + c22 * d2)) / det1
    return 0.5 * (tr + maha - 3.0 + math.log(det1) - math.log(det3(S0)))
