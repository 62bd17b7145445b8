"""Compiled GM-PHD map steps of one particle (numba), behind the interfaces of :mod:`agents.phd.gmphd`.

:func:`birth_components`, :func:`detection_probability`, :func:`phd_update`, :func:`prune_and_merge` and
:func:`update_activity` take and return what the numpy functions of the same names do, and evaluate the same
equations (see :mod:`agents.phd.gmphd`) as loops over components and measurements.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.phd.gmphd import GaussianMixtureMap, PhdUpdate
from agents.phd.kernels.small import LOG_2PI, wrap

__all__ = ["birth_components", "detection_probability", "phd_update", "prune_and_merge", "update_activity"]


@njit(cache=True, error_model="numpy")
def _birth(pose, z, R):
    """Means (n, 2) ``p + r [cos(th + b), sin(th + b)]`` and covariances (n, 2, 2) ``sym(G R G^T)``,
    ``G = [[c, -r s], [s, r c]]``."""
    n = z.shape[0]
    m = np.empty((n, 2))
    P = np.empty((n, 2, 2))
    G = np.empty((2, 2))
    for k in range(n):
        r = z[k, 0]
        ang = pose[2] + z[k, 1]
        c, s = math.cos(ang), math.sin(ang)
        m[k, 0] = pose[0] + r * c
        m[k, 1] = pose[1] + r * s
        G[0, 0], G[0, 1], G[1, 0], G[1, 1] = c, -r * s, s, r * c
        for i in range(2):
            gr0 = G[i, 0] * R[0, 0] + G[i, 1] * R[1, 0]
            gr1 = G[i, 0] * R[0, 1] + G[i, 1] * R[1, 1]
            for j in range(2):
                P[k, i, j] = gr0 * G[j, 0] + gr1 * G[j, 1]
        off = 0.5 * (P[k, 0, 1] + P[k, 1, 0])
        P[k, 0, 1] = off
        P[k, 1, 0] = off
    return m, P


def birth_components(pose, z, R, log_weight):
    """:func:`agents.phd.gmphd.birth_components`."""
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    m, P = _birth(np.asarray(pose, dtype=float), z, np.asarray(R, dtype=float))
    return m, P, np.full(z.shape[0], float(log_weight))


@njit(cache=True, error_model="numpy")
def _in_fov(pose, means, max_range, half_fov):
    """(J,) bool: range ``hypot(dx, dy) <= max_range`` and ``|wrap(atan2(dy, dx) - heading)| <= half_fov``."""
    J = means.shape[0]
    out = np.empty(J, np.bool_)
    for i in range(J):
        dx = means[i, 0] - pose[0]
        dy = means[i, 1] - pose[1]
        out[i] = math.hypot(dx, dy) <= max_range and abs(wrap(math.atan2(dy, dx) - pose[2])) <= half_fov
    return out


@njit(cache=True, error_model="numpy")
def _p_d(pose, means, p_detect, max_range, half_fov, linear):
    """``p_detect`` inside the field of view (``linear``: ``p_detect (1 - r / max_range)``), 0 outside."""
    inside = _in_fov(pose, means, max_range, half_fov)
    out = np.zeros(inside.size)
    for i in range(inside.size):
        if inside[i]:
            out[i] = p_detect
            if linear:
                out[i] *= 1.0 - math.hypot(means[i, 0] - pose[0], means[i, 1] - pose[1]) / max_range
    return out


def detection_probability(pose, means, p_detect, max_range, half_fov, linear=False):
    """:func:`agents.phd.gmphd.detection_probability`."""
    return _p_d(np.asarray(pose, dtype=float), np.asarray(means, dtype=float).reshape(-1, 2), float(p_detect),
                float(max_range), float(half_fov), bool(linear))


@njit(cache=True, error_model="numpy")
def _empty_map(size):
    """Uninitialised arrays of a map of ``size`` components (log weights, means, covariances, active flags set to
    True, ids)."""
    return (np.empty(size), np.empty((size, 2)), np.empty((size, 2, 2)), np.ones(size, np.bool_),
            np.empty(size, np.int64))


@njit(cache=True, error_model="numpy")
def _copy_passive(lw, means, covs, active, ids, o_lw, o_m, o_P, o_act, o_id):
    """Copy the passive components, in order, to the head of the output arrays; returns how many."""
    k = 0
    for i in range(lw.shape[0]):
        if not active[i]:
            o_lw[k] = lw[i]
            o_m[k] = means[i]
            o_P[k] = covs[i]
            o_act[k] = False
            o_id[k] = ids[i]
            k += 1
    return k


@njit(cache=True, error_model="numpy")
def _update(lw, means, covs, active, ids, pose, z, R, p_d, log_lc, gate):
    """The arrays of :func:`agents.phd.gmphd.phd_update` for n > 0 measurements: the updated map (passive, missed,
    detected), sum_j log D_j, unused (n,), the active indices, log_assoc (Ja, n), log_clutter (n,)."""
    J = lw.shape[0]
    n = z.shape[0]
    a_idx = np.flatnonzero(active)
    Ja = a_idx.size
    l = np.full((Ja, n), -np.inf)
    Kg = np.empty((Ja, 2, 2))
    Pu = np.empty((Ja, 2, 2))
    nus = np.empty((Ja, n, 2))
    gated = np.zeros((Ja, n), np.bool_)
    H = np.empty((2, 2))
    S = np.empty((2, 2))
    for a in range(Ja):
        i = a_idx[a]
        # h(m_i, x), H_m, S_i = H_m P_i H_m^T + R (eq. 22)
        dx = means[i, 0] - pose[0]
        dy = means[i, 1] - pose[1]
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        zb = wrap(math.atan2(dy, dx) - pose[2])
        H[0, 0], H[0, 1], H[1, 0], H[1, 1] = dx / r, dy / r, -dy / q, dx / q
        P = covs[i]
        for u in range(2):
            hp0 = H[u, 0] * P[0, 0] + H[u, 1] * P[1, 0]
            hp1 = H[u, 0] * P[0, 1] + H[u, 1] * P[1, 1]
            for v in range(2):
                S[u, v] = (hp0 * H[v, 0] + hp1 * H[v, 1]) + R[u, v]
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        i00, i01, i10, i11 = S[1, 1] / det, -S[0, 1] / det, -S[1, 0] / det, S[0, 0] / det
        pd = p_d[i]
        log_pd = math.log(pd) if pd > 0.0 else -np.inf
        row = (log_pd + lw[i]) - 0.5 * (2.0 * LOG_2PI + np.log(det))
        for j in range(n):
            n0 = z[j, 0] - r
            n1 = wrap(z[j, 1] - zb)
            nus[a, j, 0] = n0
            nus[a, j, 1] = n1
            d = (n0 * i00 + n1 * i10) * n0 + (n0 * i01 + n1 * i11) * n1
            if d < gate and pd > 0.0:
                gated[a, j] = True
                l[a, j] = row - 0.5 * d
        # K = P H^T S^-1; P+ = sym((I - K H) P (I - K H)^T + K R K^T) (Joseph form)
        pht00 = P[0, 0] * H[0, 0] + P[0, 1] * H[0, 1]
        pht01 = P[0, 0] * H[1, 0] + P[0, 1] * H[1, 1]
        pht10 = P[1, 0] * H[0, 0] + P[1, 1] * H[0, 1]
        pht11 = P[1, 0] * H[1, 0] + P[1, 1] * H[1, 1]
        k00, k01 = pht00 * i00 + pht01 * i10, pht00 * i01 + pht01 * i11
        k10, k11 = pht10 * i00 + pht11 * i10, pht10 * i01 + pht11 * i11
        Kg[a, 0, 0], Kg[a, 0, 1], Kg[a, 1, 0], Kg[a, 1, 1] = k00, k01, k10, k11
        a00 = 1.0 - (k00 * H[0, 0] + k01 * H[1, 0])
        a01 = 0.0 - (k00 * H[0, 1] + k01 * H[1, 1])
        a10 = 0.0 - (k10 * H[0, 0] + k11 * H[1, 0])
        a11 = 1.0 - (k10 * H[0, 1] + k11 * H[1, 1])
        b00, b01 = a00 * P[0, 0] + a01 * P[1, 0], a00 * P[0, 1] + a01 * P[1, 1]
        b10, b11 = a10 * P[0, 0] + a11 * P[1, 0], a10 * P[0, 1] + a11 * P[1, 1]
        c00, c01 = k00 * R[0, 0] + k01 * R[1, 0], k00 * R[0, 1] + k01 * R[1, 1]
        c10, c11 = k10 * R[0, 0] + k11 * R[1, 0], k10 * R[0, 1] + k11 * R[1, 1]
        p00 = (b00 * a00 + b01 * a01) + (c00 * k00 + c01 * k01)
        p01 = (b00 * a10 + b01 * a11) + (c00 * k10 + c01 * k11)
        p10 = (b10 * a00 + b11 * a01) + (c10 * k00 + c11 * k01)
        p11 = (b10 * a10 + b11 * a11) + (c10 * k10 + c11 * k11)
        off = 0.5 * (p01 + p10)
        Pu[a, 0, 0], Pu[a, 0, 1], Pu[a, 1, 0], Pu[a, 1, 1] = p00, off, off, p11
    # log D_j = log(lambda_c + sum_i exp(l_ij)), shifted by max(log lambda_c, max_i l_ij)
    log_D = np.empty(n)
    unused = np.ones(n, np.bool_)
    total = 0.0
    for j in range(n):
        top = log_lc
        for a in range(Ja):
            if l[a, j] > top:
                top = l[a, j]
            if gated[a, j]:
                unused[j] = False
        s = 0.0
        for a in range(Ja):
            s += math.exp(l[a, j] - top)
        log_D[j] = top + math.log(math.exp(log_lc - top) + s)
        total += log_D[j]
    log_assoc = np.empty((Ja, n))
    for a in range(Ja):
        for j in range(n):
            log_assoc[a, j] = l[a, j] - log_D[j]
    log_clutter = log_lc - log_D
    # the map: passive components, missed copies of the active ones, detected copies (component-major)
    n_det = 0
    for a in range(Ja):
        for j in range(n):
            n_det += gated[a, j]
    size = (J - Ja) + Ja + n_det
    o_lw, o_m, o_P, o_act, o_id = _empty_map(size)
    k = _copy_passive(lw, means, covs, active, ids, o_lw, o_m, o_P, o_act, o_id)
    for a in range(Ja):
        i = a_idx[a]
        pd = p_d[i]
        o_lw[k] = lw[i] + (math.log1p(-pd) if pd < 1.0 else -np.inf)
        o_m[k] = means[i]
        o_P[k] = covs[i]
        o_id[k] = ids[i]
        k += 1
    for a in range(Ja):
        i = a_idx[a]
        for j in range(n):
            if gated[a, j]:
                o_lw[k] = log_assoc[a, j]
                n0, n1 = nus[a, j, 0], nus[a, j, 1]
                o_m[k, 0] = means[i, 0] + (n0 * Kg[a, 0, 0] + n1 * Kg[a, 0, 1])  # m_i + K_i nu_ij
                o_m[k, 1] = means[i, 1] + (n0 * Kg[a, 1, 0] + n1 * Kg[a, 1, 1])
                o_P[k] = Pu[a]
                o_id[k] = ids[i]
                k += 1
    return o_lw, o_m, o_P, o_act, o_id, total, unused, a_idx, log_assoc, log_clutter


def phd_update(gm, pose, z, R, p_d, clutter_intensity, gate):
    """:func:`agents.phd.gmphd.phd_update`."""
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    a_idx = gm.active.nonzero()[0]
    if a_idx.size == 0 or z.shape[0] == 0:  # nothing to update: the reference's own early return
        from agents.phd.gmphd import phd_update as reference

        return reference(gm, pose, z, R, p_d, clutter_intensity, gate)
    lw, m, P, act, ids, total, unused, a_idx, log_assoc, log_clutter = _update(
        gm.log_weights, gm.means, gm.covs, gm.active, gm.ids, np.asarray(pose, dtype=float), z,
        np.asarray(R, dtype=float), np.asarray(p_d, dtype=float), math.log(clutter_intensity), float(gate))
    return PhdUpdate(GaussianMixtureMap.trusted(lw, m, P, act, ids), total, unused, a_idx, log_assoc, log_clutter)


@njit(cache=True, error_model="numpy")
def _prune_merge(lw, means, covs, active, ids, prune_log, merge_threshold):
    """The arrays of :func:`agents.phd.gmphd.prune_and_merge` for a map with active components."""
    J = lw.shape[0]
    a_idx = np.flatnonzero(active)
    best = a_idx[0]
    for i in a_idx:
        if lw[i] > lw[best]:
            best = i
    keep = np.empty(a_idx.size, np.int64)
    K = 0
    for i in a_idx:
        if lw[i] >= prune_log or i == best:
            keep[K] = i
            K += 1
    keep = keep[:K]
    a_lw = lw[keep]
    order = np.argsort(-a_lw, kind="mergesort")  # stable: the first of equal weights leads
    # P_i^-1 by the adjugate, then greedy clustering: the strongest unclustered leader j takes every unclustered i
    # with (m_i - m_j)^T P_i^-1 (m_i - m_j) <= merge_threshold
    inv = np.empty((K, 2, 2))
    for a in range(K):
        P = covs[keep[a]]
        det = P[0, 0] * P[1, 1] - P[0, 1] * P[1, 0]
        inv[a, 0, 0], inv[a, 0, 1] = P[1, 1] / det, -P[0, 1] / det
        inv[a, 1, 0], inv[a, 1, 1] = -P[1, 0] / det, P[0, 0] / det
    label = np.full(K, -1, np.int64)
    leaders = np.empty(K, np.int64)
    C = 0
    for j in order:
        if label[j] >= 0:
            continue
        label[j] = C
        mj = means[keep[j]]
        for i in range(K):
            if label[i] >= 0:
                continue
            mi = means[keep[i]]
            d0, d1 = mi[0] - mj[0], mi[1] - mj[1]
            A = inv[i]
            if (d0 * A[0, 0] + d1 * A[1, 0]) * d0 + (d0 * A[0, 1] + d1 * A[1, 1]) * d1 <= merge_threshold:
                label[i] = C
        leaders[C] = j
        C += 1
    # moment matching per cluster: W = sum w_i, m = sum w_i m_i / W, P = sum w_i (P_i + dm dm^T) / W,
    # w_i = exp(eta_i - eta_leader)
    w = np.empty(K)
    W = np.zeros(C)
    msum = np.zeros((C, 2))
    for a in range(K):
        c = label[a]
        w[a] = math.exp(a_lw[a] - a_lw[leaders[c]])
        W[c] += w[a]
        msum[c, 0] += w[a] * means[keep[a], 0]
        msum[c, 1] += w[a] * means[keep[a], 1]
    mean = np.empty((C, 2))
    for c in range(C):
        mean[c, 0] = msum[c, 0] / W[c]
        mean[c, 1] = msum[c, 1] / W[c]
    csum = np.zeros((C, 2, 2))
    for a in range(K):
        c = label[a]
        P = covs[keep[a]]
        d0 = mean[c, 0] - means[keep[a], 0]
        d1 = mean[c, 1] - means[keep[a], 1]
        csum[c, 0, 0] += w[a] * (P[0, 0] + d0 * d0)
        csum[c, 0, 1] += w[a] * (P[0, 1] + d0 * d1)
        csum[c, 1, 0] += w[a] * (P[1, 0] + d1 * d0)
        csum[c, 1, 1] += w[a] * (P[1, 1] + d1 * d1)
    n_pass = J - a_idx.size
    size = n_pass + C
    o_lw, o_m, o_P, o_act, o_id = _empty_map(size)
    k = _copy_passive(lw, means, covs, active, ids, o_lw, o_m, o_P, o_act, o_id)
    for c in range(C):
        o_lw[k] = a_lw[leaders[c]] + math.log(W[c])
        o_m[k] = mean[c]
        p00, p11 = csum[c, 0, 0] / W[c], csum[c, 1, 1] / W[c]
        off = 0.5 * (csum[c, 0, 1] / W[c] + csum[c, 1, 0] / W[c])
        o_P[k, 0, 0], o_P[k, 0, 1], o_P[k, 1, 0], o_P[k, 1, 1] = p00, off, off, p11
        o_id[k] = ids[keep[leaders[c]]]
        k += 1
    return o_lw, o_m, o_P, o_act, o_id


def prune_and_merge(gm, prune_log_threshold, merge_threshold):
    """:func:`agents.phd.gmphd.prune_and_merge`."""
    if not gm.active.any():
        return gm
    return GaussianMixtureMap.trusted(*_prune_merge(gm.log_weights, gm.means, gm.covs, gm.active, gm.ids,
                                                    float(prune_log_threshold), float(merge_threshold)))


@njit(cache=True, error_model="numpy")
def _activity(lw, means, pose, max_range, half_fov, delete_log):
    """Indices kept (inside, or eta > delete_log) and the inside flag of each."""
    inside = _in_fov(pose, means, max_range, half_fov)
    keep = np.flatnonzero(inside | (lw > delete_log))
    return keep, inside[keep]


def update_activity(gm, pose, max_range, half_fov, delete_log_threshold):
    """:func:`agents.phd.gmphd.update_activity`."""
    keep, inside = _activity(gm.log_weights, gm.means, np.asarray(pose, dtype=float), float(max_range),
                             float(half_fov), float(delete_log_threshold))
    return GaussianMixtureMap.trusted(gm.log_weights[keep], gm.means[keep], gm.covs[keep], inside, gm.ids[keep])
