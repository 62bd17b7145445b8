"""Closed forms on single tiny matrices in Python floats, for the per-step work of one PHD-SLAM particle.

A 3x3 pose covariance or a 2x2 innovation covariance is too small for numpy: a call on it costs a microsecond or more
of overhead for a few dozen flops, and a filter step makes hundreds of such calls. These helpers do the same
arithmetic on Python floats (``math``), the way the batched numpy code does it (adjugate inverses, Sylvester's
criterion, Cholesky-Banachiewicz), so their results agree with it to rounding. A symmetric 3x3 matrix is a
6-tuple ``(s00, s01, s02, s11, s12, s22)`` of its upper triangle.
"""

from __future__ import annotations

import math

LOG_2PI = math.log(2.0 * math.pi)
_TWO_PI = 2.0 * math.pi


def wrap(a: float) -> float:
    """An angle [rad] wrapped to [-pi, pi), as :func:`slam_gym.models.wrap_angle` (the same float remainder; the
    float loops of :mod:`agents.phd.proposal` write this formula inline)."""
    return (a + math.pi) % _TWO_PI - math.pi


def sym3(A) -> tuple:
    """The upper triangle of a 3x3 matrix (nested sequences or an array) as a 6-tuple of floats."""
    return (float(A[0][0]), float(A[0][1]), float(A[0][2]), float(A[1][1]), float(A[1][2]), float(A[2][2]))


def lower3(A) -> tuple:
    """The lower triangle of a 3x3 matrix as the 6-tuple of the symmetric matrix it stands for (what LAPACK's
    lower Cholesky factorisation reads)."""
    return (float(A[0][0]), float(A[1][0]), float(A[2][0]), float(A[1][1]), float(A[2][1]), float(A[2][2]))


def full3(s) -> list:
    """The 3x3 nested list of a symmetric 6-tuple."""
    s00, s01, s02, s11, s12, s22 = s
    return [[s00, s01, s02], [s01, s11, s12], [s02, s12, s22]]


def det3(s) -> float:
    s00, s01, s02, s11, s12, s22 = s
    return s00 * (s11 * s22 - s12 * s12) - s01 * (s01 * s22 - s12 * s02) + s02 * (s01 * s12 - s11 * s02)


def is_pd3(s) -> bool:
    """Whether a symmetric 3x3 is positive definite (finite and every leading minor > 0, Sylvester's criterion)."""
    s00, s01, s02, s11, s12, s22 = s
    if not (s00 > 0.0 and s00 * s11 - s01 * s01 > 0.0 and det3(s) > 0.0):
        return False
    return all(math.isfinite(v) for v in s)


def cholesky3(s):
    """Lower Cholesky factor of a symmetric 3x3 as ``(l00, l10, l11, l20, l21, l22)``, or None when a pivot is not
    positive (where LAPACK's factorisation fails too)."""
    s00, s01, s02, s11, s12, s22 = s
    if not s00 > 0.0:
        return None
    l00 = math.sqrt(s00)
    l10 = s01 / l00
    l20 = s02 / l00
    d1 = s11 - l10 * l10
    if not d1 > 0.0:
        return None
    l11 = math.sqrt(d1)
    l21 = (s12 - l20 * l10) / l11
    d2 = s22 - l20 * l20 - l21 * l21
    if not d2 > 0.0:
        return None
    return l00, l10, l11, l20, l21, math.sqrt(d2)


def logpdf3(x, mu, L) -> float:
    """log N(x; mu, L L^T) of 3-vectors through a Cholesky factor (as from :func:`cholesky3`)."""
    l00, l10, l11, l20, l21, l22 = L
    d0, d1, d2 = x[0] - mu[0], x[1] - mu[1], x[2] - mu[2]
    y0 = d0 / l00  # forward substitution, L y = x - mu
    y1 = (d1 - l10 * y0) / l11
    y2 = (d2 - l20 * y0 - l21 * y1) / l22
    log_det = 2.0 * (math.log(l00) + math.log(l11) + math.log(l22))
    return -0.5 * (3.0 * LOG_2PI + log_det + (y0 * y0 + y1 * y1 + y2 * y2))


def kl3(mu0, s0, mu1, s1) -> float:
    """KL(N(mu0, S0) || N(mu1, S1)) of 3-D Gaussians with positive definite symmetric 6-tuples S0, S1.

    Exactly 0 for identical Gaussians (the closed form would leave a rounding residue of either sign there).
    """
    if tuple(mu0) == tuple(mu1) and tuple(s0) == tuple(s1):
        return 0.0
    a00, a01, a02, a11, a12, a22 = s1
    # adjugate of S1 (symmetric), S1^-1 = adj / det
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det1 = a00 * c00 + a01 * c01 + a02 * c02
    b00, b01, b02, b11, b12, b22 = s0
    tr = (c00 * b00 + c11 * b11 + c22 * b22 + 2.0 * (c01 * b01 + c02 * b02 + c12 * b12)) / det1
    d0, d1, d2 = mu1[0] - mu0[0], mu1[1] - mu0[1], mu1[2] - mu0[2]
    maha = (
        c00 * d0 * d0 + c11 * d1 * d1 + c22 * d2 * d2 + 2.0 * (c01 * d0 * d1 + c02 * d0 * d2 + c12 * d1 * d2)
    ) / det1
    return 0.5 * (tr + maha - 3.0 + math.log(det1) - math.log(det3(s0)))
