"""Small numerics shared by the PHD-SLAM modules: batched 2 x 2 closed forms, logs that take 0, a log-sum-exp,
Cholesky and positive-definiteness tests.

A private module of :mod:`agents.phd`: its names are public to the sibling modules (gmphd, proposal, filter,
oracle), which import them from here, and are not part of the package's API. Every function is pure.
"""

from __future__ import annotations

import numpy as np

__all__ = ["inv2", "symmetrize", "log0", "log1m", "logsumexp", "quad", "cholesky_or_none", "is_pd"]

# --------------------------------------------------------------------------------------------------------------
# Small batched 2x2 helpers (closed forms; cheaper than np.linalg on stacks of tiny matrices).

_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])


def inv2(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and determinant of a stack of 2x2 matrices (..., 2, 2), by the adjugate."""
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    return A[..., ::-1, ::-1] * _ADJ_SIGN / det[..., None, None], det


def symmetrize(A: np.ndarray) -> np.ndarray:
    """The symmetric part ``(A + A^T) / 2`` of a stack of square matrices (..., d, d)."""
    return 0.5 * (A + A.swapaxes(-1, -2))


def quad(nu: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Quadratic forms ``nu^T A nu`` of 2-vectors nu (..., m, 2) under matrices A (..., 2, 2): (..., m).

    The same sums as ``einsum("...ma,...ab,...mb->...m")``, through one batched matmul (cheaper on small stacks).
    """
    return ((nu @ A) * nu).sum(axis=-1)


# --------------------------------------------------------------------------------------------------------------
# Logs of probabilities and weights.


def log0(x: np.ndarray) -> np.ndarray:
    """log x with log 0 = -inf and no warning (cheaper than an errstate context on these small arrays)."""
    x = np.asarray(x, dtype=float)
    return np.log(x, out=np.full(x.shape, -np.inf), where=x > 0.0)


def log1m(p: np.ndarray) -> np.ndarray:
    """log(1 - p) with log 0 = -inf at p = 1 and no warning."""
    p = np.asarray(p, dtype=float)
    return np.log1p(-p, out=np.full(p.shape, -np.inf), where=p < 1.0)


def logsumexp(a: np.ndarray, axis=None) -> np.ndarray:
    """log sum exp along an axis; -inf where every entry is -inf."""
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return np.sum(a, axis=axis) - np.inf  # log of an empty sum
    amax = a.max(axis=axis, keepdims=True)
    amax = np.where(np.isfinite(amax), amax, 0.0)
    out = log0(np.exp(a - amax).sum(axis=axis, keepdims=True)) + amax
    return np.squeeze(out, axis=axis) if axis is not None else out.reshape(())


# --------------------------------------------------------------------------------------------------------------
# Cholesky factors and positive definiteness.


def cholesky_or_none(S: np.ndarray) -> np.ndarray | None:
    """``np.linalg.cholesky(S)`` (a matrix or a stack), or None where LAPACK refuses one of the factors."""
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None


def is_pd(P: np.ndarray) -> bool:
    """Whether the Cholesky factorisation of a 3x3 covariance (its lower triangle, as LAPACK reads it) succeeds."""
    return bool(np.isfinite(P).all()) and cholesky_or_none(P) is not None
