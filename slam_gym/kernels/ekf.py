"""numba kernels of the EKF's update and of the prediction's covariance propagation (``kernels="numba"``).

:func:`update_full` is the full-gain Joseph update :func:`slam_gym.kernels.reference.update_full`,
:func:`update_schmidt` the Schmidt ("consider") update :func:`~slam_gym.kernels.reference.update_schmidt` and
:func:`predict_cov` the prediction's covariance :func:`~slam_gym.kernels.reference.predict_cov`. They compute what
the reference computes, through the same sparsity (each measurement's Jacobian touches 5 state entries), with their
own small Cholesky factorisation and triangular solves; the two dense (d, d) x (d, m) products of the full update
go to BLAS (``np.dot``), as in the reference, so that the kernel is never slower than the reference where the map is
large. See :mod:`slam_gym.kernels` for how far the two agree.

Shapes: d state entries, k >= 1 measurements, m = 2k measurement rows. ``idx`` (k, 5) holds each measurement's state
indices [pose 3 (the current pose or a clone), landmark 2], ``H`` (k, 2, 5) its Jacobian over those entries, so the
dense (m, d) Jacobian has row 2j+u equal to H[j, u] at columns idx[j] and zero elsewhere.

Status codes of the updates: 0 done, :data:`NOT_POSITIVE_DEFINITE` when S has a non-positive (or NaN) Cholesky
pivot, in which case nothing was written.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .reference import NOT_POSITIVE_DEFINITE


@njit(cache=True, error_model="numpy")
def _gain_terms(P, idx, H, R):
    """M^T = H P (m, d) and S = H P H^T + blockdiag(R, ..., R) (m, m), symmetrised, for an exactly symmetric P.

    M^T[2j+u, c] = sum_a H[j, u, a] P[idx[j, a], c] (the rows P[idx_j, :] are the columns P H_j^T needs), and
    S[2i+u, 2j+v] = sum_b M^T[2i+u, idx[j, b]] H[j, v, b] + R[u, v] [i = j], then S <- (S + S^T) / 2.
    """
    k = idx.shape[0]
    d = P.shape[0]
    m = 2 * k
    Mt = np.zeros((m, d))
    for j in range(k):
        for u in range(2):
            r = 2 * j + u
            for a in range(5):
                h = H[j, u, a]
                p = idx[j, a]
                for c in range(d):
                    Mt[r, c] += h * P[p, c]
    S = np.empty((m, m))
    for i in range(m):
        for j in range(k):
            for v in range(2):
                s = 0.0
                for b in range(5):
                    s += Mt[i, idx[j, b]] * H[j, v, b]
                S[i, 2 * j + v] = s
    for j in range(k):
        for u in range(2):
            for v in range(2):
                S[2 * j + u, 2 * j + v] += R[u, v]
    for i in range(m):
        for j in range(i + 1, m):
            s = (S[i, j] + S[j, i]) * 0.5
            S[i, j] = s
            S[j, i] = s
    return Mt, S


@njit(cache=True, error_model="numpy")
def _cholesky(S):
    """The lower-triangular L with S = L L^T (zeros above the diagonal), and False when a pivot
    S[j, j] - sum_p L[j, p]^2 is not positive (NaN included): S is then not positive definite.

    L[j, j] = sqrt(S[j, j] - sum_{p<j} L[j, p]^2), L[i, j] = (S[i, j] - sum_{p<j} L[i, p] L[j, p]) / L[j, j], i > j.
    """
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        s = S[j, j]
        for p in range(j):
            s -= L[j, p] * L[j, p]
        if not s > 0.0:  # (NaN fails the comparison too)
            return L, False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, m):
            t = S[i, j]
            for p in range(j):
                t -= L[i, p] * L[j, p]
            L[i, j] = t / ljj
    return L, True


@njit(cache=True, error_model="numpy")
def _solve_spd(L, B):
    """S^-1 B for S = L L^T and B (m, n), by forward substitution L Y = B, then back substitution L^T X = Y.

    Y[i] = (B[i] - sum_{p<i} L[i, p] Y[p]) / L[i, i]; X[i] = (Y[i] - sum_{p>i} L[p, i] X[p]) / L[i, i], row by row.
    """
    m, n = B.shape
    X = np.empty((m, n))
    for i in range(m):
        for c in range(n):
            X[i, c] = B[i, c]
        for p in range(i):
            a = L[i, p]
            for c in range(n):
                X[i, c] -= a * X[p, c]
        inv = 1.0 / L[i, i]
        for c in range(n):
            X[i, c] *= inv
    for i in range(m - 1, -1, -1):
        for p in range(i + 1, m):
            a = L[p, i]
            for c in range(n):
                X[i, c] -= a * X[p, c]
        inv = 1.0 / L[i, i]
        for c in range(n):
            X[i, c] *= inv
    return X


@njit(cache=True, error_model="numpy")
def _lower_inverse(L):
    """L^-1 of a lower-triangular L with a positive diagonal, column by column by forward substitution:
    X[i, c] = ([i = c] - sum_{c<=p<i} L[i, p] X[p, c]) / L[i, i] (zeros above the diagonal)."""
    m = L.shape[0]
    X = np.zeros((m, m))
    for c in range(m):
        X[c, c] = 1.0 / L[c, c]
        for i in range(c + 1, m):
            t = 0.0
            for p in range(c, i):
                t -= L[i, p] * X[p, c]
            X[i, c] = t / L[i, i]
    return X


@njit(cache=True, error_model="numpy")
def update_full(x, P, idx, H, nu, R):
    """Full-gain EKF update in Joseph form, :func:`slam_gym.kernels.reference.update_full` (its docstring states the
    equations): x (d,), P (d, d) exactly symmetric (only read), idx (k, 5), H (k, 2, 5), nu (m,), R (2, 2).

    Returns (x+, P+, status): new arrays; empty ones and :data:`NOT_POSITIVE_DEFINITE` where S is not positive
    definite. The one (d, 2m) x (2m, d) product C = [K, G] [M, K]^T goes to BLAS.
    """
    k = idx.shape[0]
    d = P.shape[0]
    m = 2 * k
    Mt, S = _gain_terms(P, idx, H, R)
    L, ok = _cholesky(S)
    if not ok:
        return np.empty(0), np.empty((0, 0)), NOT_POSITIVE_DEFINITE
    Linv = _lower_inverse(L)
    Kt = np.dot(Linv.T, np.dot(Linv, Mt))  # (m, d) = K^T = S^-1 M^T = L^-T L^-1 M^T, BLAS
    x_new = x + np.dot(nu, Kt)
    # the columns idx of B = P - K M^T (d, 5k), BLAS, then X = [K, G] (d, 2m) with G = B H^T - K blockdiag(R)
    n5 = 5 * k
    Mi = np.empty((m, n5))
    Bi = np.empty((d, n5))
    for j in range(k):
        for b in range(5):
            c = idx[j, b]
            for i in range(m):
                Mi[i, 5 * j + b] = Mt[i, c]
            for r in range(d):
                Bi[r, 5 * j + b] = P[r, c]
    Bi -= np.dot(Kt.T, Mi)
    X = np.empty((d, 2 * m))
    for r in range(d):
        for i in range(m):
            X[r, i] = Kt[i, r]
        for j in range(k):
            for v in range(2):
                s = 0.0
                for b in range(5):
                    s += Bi[r, 5 * j + b] * H[j, v, b]
                X[r, m + 2 * j + v] = s - (Kt[2 * j, r] * R[0, v] + Kt[2 * j + 1, r] * R[1, v])
    Y = np.empty((2 * m, d))  # [M, K]^T
    Y[:m] = Mt
    Y[m:] = Kt
    C = np.dot(X, Y)  # BLAS
    # P+ = P - (C + C^T) / 2, in C's storage
    for r in range(d):
        C[r, r] = P[r, r] - C[r, r]
        for c in range(r + 1, d):
            s = (C[r, c] + C[c, r]) * 0.5
            C[r, c] = P[r, c] - s
            C[c, r] = P[c, r] - s
    return x_new, C, 0


@njit(cache=True, error_model="numpy")
def update_schmidt(x, P, idx, H, nu, R):
    """Schmidt ("consider") EKF update, as :func:`slam_gym.kernels.reference.update_schmidt`: the
    gain K = M S^-1 is kept only on the rows ``rows`` of the measured landmarks (the sorted distinct idx[:, 3:5]).

    With K_r = (S^-1 M^T[:, rows])^T (r, m), T = K_r M^T (r, d) and W = K_r S K_r^T (r, r), the Joseph form
    P - K M^T - M K^T + K S K^T changes only those rows and columns:

        x[rows] += K_r nu
        P[rows, :] -= T;  P[:, rows] -= T^T;  P[rows, rows] += W;  P[rows, rows] <- (P[rows, rows] + its transpose) / 2

    x and P (exactly symmetric, writeable) are changed in place, and only when the returned status is 0.
    """
    k = idx.shape[0]
    d = P.shape[0]
    m = 2 * k
    Mt, S = _gain_terms(P, idx, H, R)
    L, ok = _cholesky(S)
    if not ok:
        return NOT_POSITIVE_DEFINITE
    rows = np.unique(idx[:, 3:].copy().reshape(-1))
    nr = rows.shape[0]
    Mr = np.empty((m, nr))
    for i in range(m):
        for q in range(nr):
            Mr[i, q] = Mt[i, rows[q]]
    Kr = _solve_spd(L, Mr)  # (m, r) = K_r^T
    for q in range(nr):
        s = 0.0
        for i in range(m):
            s += Kr[i, q] * nu[i]
        x[rows[q]] += s
    T = np.zeros((nr, d))
    for q in range(nr):
        for i in range(m):
            a = Kr[i, q]
            for c in range(d):
                T[q, c] += a * Mt[i, c]
    KS = np.zeros((nr, m))  # K_r S
    for q in range(nr):
        for i in range(m):
            a = Kr[i, q]
            for j in range(m):
                KS[q, j] += a * S[i, j]
    W = np.zeros((nr, nr))
    for q in range(nr):
        for p in range(nr):
            s = 0.0
            for j in range(m):
                s += KS[q, j] * Kr[j, p]
            W[q, p] = s
    for q in range(nr):
        rq = rows[q]
        for c in range(d):
            P[rq, c] -= T[q, c]
    for c in range(d):
        for q in range(nr):
            P[c, rows[q]] -= T[q, c]
    for q in range(nr):
        for p in range(nr):
            P[rows[q], rows[p]] += W[q, p]
    for q in range(nr):
        for p in range(q + 1, nr):
            a, b = rows[q], rows[p]
            s = (P[a, b] + P[b, a]) * 0.5
            P[a, b] = s
            P[b, a] = s
    return 0


@njit(cache=True, error_model="numpy")
def predict_cov(P, F, Fu, Q):
    """The covariance part of :meth:`slam_gym.backend.EkfSlamBackend._predict`, in place on P (d, d), writeable:

        P[:3, 3:] <- F P[:3, 3:],  P[3:, :3] <- its transpose,
        P[:3, :3] <- (A + A^T) / 2  with  A = F P[:3, :3] F^T + Fu Q Fu^T

    for the pose Jacobian F (3, 3), the control Jacobian Fu (3, n) and the control noise Q (n, n).
    """
    d = P.shape[0]
    for c in range(3, d):
        p0, p1, p2 = P[0, c], P[1, c], P[2, c]
        for a in range(3):
            v = F[a, 0] * p0 + F[a, 1] * p1 + F[a, 2] * p2
            P[a, c] = v
            P[c, a] = v
    n = Q.shape[0]
    FP = np.empty((3, 3))  # F P[:3, :3]
    FuQ = np.empty((3, n))
    for a in range(3):
        for b in range(3):
            FP[a, b] = F[a, 0] * P[0, b] + F[a, 1] * P[1, b] + F[a, 2] * P[2, b]
        for b in range(n):
            s = 0.0
            for e in range(n):
                s += Fu[a, e] * Q[e, b]
            FuQ[a, b] = s
    A = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            s = FP[a, 0] * F[b, 0] + FP[a, 1] * F[b, 1] + FP[a, 2] * F[b, 2]
            t = 0.0
            for e in range(n):
                t += FuQ[a, e] * Fu[b, e]
            A[a, b] = s + t
    for a in range(3):
        for b in range(3):
            P[a, b] = (A[a, b] + A[b, a]) * 0.5
