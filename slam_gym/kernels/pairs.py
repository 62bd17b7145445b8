"""numba kernels of the association problem's pairs and of the observation (``kernels="numba"``).

:func:`pairs_current` is :func:`slam_gym.kernels.reference.pairs` for its common case: every pending measurement taken
from the current pose, the range-bearing sensor at the pose origin (:func:`slam_gym.models.range_bearing`, eq. 50).
:func:`encode` is :func:`slam_gym.kernels.reference.encode`. Both compute what the reference computes, element by
element; see :mod:`slam_gym.kernels` for how far the two agree.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi


@njit(cache=True, error_model="numpy")
def wrap(a):
    """:func:`slam_gym.models.wrap_angle` of one angle."""
    return (a + math.pi) % _TWO_PI - math.pi


@njit(cache=True, error_model="numpy")
def pairs_current(x, P, lm_idx, pz, R):
    """:func:`slam_gym.kernels.reference.pairs` with every measurement from the current pose (state entries 0-2) and
    the range-bearing sensor, L >= 1 landmarks and n >= 1 measurements; the same returns."""
    L = lm_idx.shape[0]
    n = pz.shape[0]
    zp = np.empty((L, 2))
    Hx = np.zeros((L, 2, 3))
    Hm = np.empty((L, 2, 2))
    Sp = np.empty((L, 2, 2))
    Pmm = np.empty((L, 2, 2))
    H = np.zeros((2, 5))  # [H_x, H_m] of one landmark
    H[1, 2] = -1.0
    idx = np.empty(5, np.int64)
    idx[0], idx[1], idx[2] = 0, 1, 2
    P5 = np.empty((5, 5))
    for j in range(L):
        dx = x[lm_idx[j, 0]] - x[0]
        dy = x[lm_idx[j, 1]] - x[1]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        zp[j, 0] = r
        zp[j, 1] = wrap(math.atan2(dy, dx) - x[2])
        h00, h01, h10, h11 = dx / r, dy / r, -dy / q, dx / q
        Hm[j, 0, 0], Hm[j, 0, 1], Hm[j, 1, 0], Hm[j, 1, 1] = h00, h01, h10, h11
        Hx[j, 0, 0], Hx[j, 0, 1], Hx[j, 1, 0], Hx[j, 1, 1] = -h00, -h01, -h10, -h11
        Hx[j, 1, 2] = -1.0
        H[0, 0], H[0, 1], H[1, 0], H[1, 1] = -h00, -h01, -h10, -h11
        H[0, 3], H[0, 4], H[1, 3], H[1, 4] = h00, h01, h10, h11
        idx[3], idx[4] = lm_idx[j, 0], lm_idx[j, 1]
        for a in range(5):
            for b in range(5):
                P5[a, b] = P[idx[a], idx[b]]
        for u in range(2):
            for v in range(2):
                s = 0.0
                for a in range(5):
                    t = 0.0
                    for b in range(5):
                        t += P5[a, b] * H[v, b]
                    s += H[u, a] * t
                Sp[j, u, v] = s + R[u, v]
        Pmm[j, 0, 0], Pmm[j, 0, 1], Pmm[j, 1, 0], Pmm[j, 1, 1] = P5[3, 3], P5[3, 4], P5[4, 3], P5[4, 4]
    z_pred = np.empty((n, L, 2))
    H_pose = np.empty((n, L, 2, 3))
    H_lm = np.empty((n, L, 2, 2))
    S = np.empty((n, L, 2, 2))
    innov = np.empty((n, L, 2))
    d2 = np.empty((n, L))
    for i in range(n):
        for j in range(L):
            z_pred[i, j, 0], z_pred[i, j, 1] = zp[j, 0], zp[j, 1]
            for u in range(2):
                for v in range(3):
                    H_pose[i, j, u, v] = Hx[j, u, v]
                for v in range(2):
                    H_lm[i, j, u, v] = Hm[j, u, v]
                    S[i, j, u, v] = Sp[j, u, v]
            v0 = pz[i, 0] - zp[j, 0]
            v1 = wrap(pz[i, 1] - zp[j, 1])
            innov[i, j, 0], innov[i, j, 1] = v0, v1
            # nu^T S^-1 nu with the closed-form 2x2 inverse (reference.mahalanobis)
            a, b, c, e = Sp[j, 0, 0], Sp[j, 0, 1], Sp[j, 1, 0], Sp[j, 1, 1]
            det = a * e - b * c
            if det > 0:
                inv_det = 1.0 / det
                d2[i, j] = v0 * (v0 * (e * inv_det) - v1 * ((b + c) * inv_det)) + v1 * v1 * (a * inv_det)
            else:
                d2[i, j] = np.inf
    return zp, Pmm, z_pred, H_pose, H_lm, S, innov, d2


@njit(cache=True, error_model="numpy")
def clip(v, lo, hi):
    """min(max(v, lo), hi), NaN kept (np.maximum / np.minimum)."""
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@njit(cache=True, error_model="numpy")
def encode(z, z_age, can_defer, d2, gate, innovation, S, confirmed, M, K, big):
    """:func:`slam_gym.kernels.reference.encode`: per slot (the first M pending measurements) the gated landmarks by
    increasing d2 (ties: lower column first), the first K kept; the same returns."""
    n = min(z.shape[0], M)
    L = confirmed.shape[0]
    meas = np.zeros((M, 3), np.float32)
    meas_mask = np.zeros(M, np.int8)
    cand_cols = np.full((M, K), -1, np.int64)
    innov = np.zeros((M, K, 2), np.float32)
    s_flat = np.zeros((M, K, 3), np.float32)
    dd = np.zeros((M, K), np.float32)
    conf = np.zeros((M, K), np.int8)
    cmask = np.zeros((M, K), np.int8)
    amask = np.zeros((M, K + 3), np.int8)
    gate_finite = np.isfinite(gate)
    vals = np.empty(L)
    cols = np.empty(L, np.int64)
    for i in range(M):
        amask[i, K + 1] = 1  # CLUTTER is always allowed (and the only choice of an empty slot)
    for i in range(n):
        meas[i, 0] = clip(np.float32(z[i, 0]), np.float32(-big), np.float32(big))
        meas[i, 1] = clip(np.float32(z[i, 1]), np.float32(-math.pi), np.float32(math.pi))
        meas[i, 2] = clip(np.float32(z_age[i]), np.float32(-big), np.float32(big))
        meas_mask[i] = 1
        amask[i, K] = 1
        amask[i, K + 2] = 1 if can_defer[i] else 0
        k = 0
        for j in range(L):
            v = d2[i, j]
            if v <= gate and (gate_finite or np.isfinite(v)):
                vals[k] = v
                cols[k] = j
                k += 1
        if k == 0:
            continue
        order = np.argsort(vals[:k], kind="mergesort")  # stable: equal d2 keep the lower column first
        for rank in range(min(k, K)):
            j = cols[order[rank]]
            cand_cols[i, rank] = j
            innov[i, rank, 0] = clip(innovation[i, j, 0], -big, big)
            innov[i, rank, 1] = clip(innovation[i, j, 1], -big, big)
            s_flat[i, rank, 0] = clip(S[i, j, 0, 0], -big, big)
            s_flat[i, rank, 1] = clip(S[i, j, 0, 1], -big, big)
            s_flat[i, rank, 2] = clip(S[i, j, 1, 1], -big, big)
            dd[i, rank] = clip(vals[order[rank]], -big, big)
            conf[i, rank] = 1 if confirmed[j] else 0
            cmask[i, rank] = 1
            amask[i, rank] = 1
    return meas, meas_mask, cand_cols, innov, s_flat, dd, conf, cmask, amask
