"""The JCBB tree search compiled by numba (``JCBBSettings(kernels="numba")``, and ``"auto"`` where numba imports).

:func:`search` is the depth-first search of :func:`agents.jcbb.jcbb_search` (the numpy reference, read its module
docstring for the maths) over flat arrays, with an explicit stack in place of the recursion: the same levels, the same
candidate order, the same pruning tests in the same places. Its products are loops over the triangle of ``L^-1``
where the reference calls numpy, so the joint NIS agrees to rounding, not bit for bit; the two visit the same nodes
and find the same hypothesis unless a joint test or a comparison of two NIS values falls within that rounding. The
time budget (``max_time_ms``) is the reference's alone; the caller hands such searches there.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["search"]


@njit(cache=True, error_model="numpy")
def _extend(k, t, idx_all, H_all, nu_all, P, R, Linv, w, idx_stack, H_stack, L21, out):
    """Joint NIS increment of candidate entry t (state indices idx_all[t], Jacobian H_all[t], innovation nu_all[t])
    given the k pairings on the stack, as the reference's ``extend``.

    Fills L21 (2, 2k) and out = (w0, w1, l11, l21, l22); returns the increment, or -1.0 when the conditional
    covariance is not positive definite."""
    idx_q = idx_all[t]
    H_q = H_all[t]
    # S_q = H_q P_qq H_q^T + R
    HP = np.zeros((2, 5))
    for r in range(2):
        for b in range(5):
            s = 0.0
            for a in range(5):
                s += H_q[r, a] * P[idx_q[a], idx_q[b]]
            HP[r, b] = s
    m00 = R[0, 0]
    m01 = R[0, 1]
    m11 = R[1, 1]
    for b in range(5):
        m00 += HP[0, b] * H_q[0, b]
        m01 += HP[0, b] * H_q[1, b]
        m11 += HP[1, b] * H_q[1, b]
    r0 = nu_all[t, 0]
    r1 = nu_all[t, 1]
    if k:
        # C (2k, 2): block j = H_j P[idx_j, idx_q] H_q^T
        C = np.zeros((2 * k, 2))
        for j in range(k):
            for r in range(2):
                for b in range(5):  # acc = (H_j P[idx_j, idx_q])[r, b]
                    acc = 0.0
                    for a in range(5):
                        acc += H_stack[j, r, a] * P[idx_stack[j, a], idx_q[b]]
                    C[2 * j + r, 0] += acc * H_q[0, b]
                    C[2 * j + r, 1] += acc * H_q[1, b]
        # L21 = (L^-1 C)^T, L^-1 lower triangular
        for r in range(2 * k):
            s0 = 0.0
            s1 = 0.0
            for t in range(r + 1):
                s0 += Linv[r, t] * C[t, 0]
                s1 += Linv[r, t] * C[t, 1]
            L21[0, r] = s0
            L21[1, r] = s1
        for r in range(2 * k):
            m00 -= L21[0, r] * L21[0, r]
            m01 -= L21[0, r] * L21[1, r]
            m11 -= L21[1, r] * L21[1, r]
            r0 -= L21[0, r] * w[r]
            r1 -= L21[1, r] * w[r]
    if not m00 > 0:
        return -1.0
    l11 = np.sqrt(m00)
    l21 = m01 / l11
    b = m11 - l21 * l21
    if not b > 0:
        return -1.0
    l22 = np.sqrt(b)
    w0 = r0 / l11
    w1 = (r1 - l21 * w0) / l22
    out[0] = w0
    out[1] = w1
    out[2] = l11
    out[3] = l21
    out[4] = l22
    return w0 * w0 + w1 * w1


@njit(cache=True, error_model="numpy")
def search(meas, cand_ptr, cand_cols, idx_all, H_all, nu_all, level_frame, n_frames, n_landmarks, P, R, thr,
           reach_from, max_nodes):
    """The tree search over M = len(meas) levels; level pos pairs measurement meas[pos] (frame index
    level_frame[pos] < n_frames) with one of its candidate entries t in cand_ptr[pos] .. cand_ptr[pos + 1] - 1, or
    with none. Entry t is landmark column cand_cols[t], with the pair's state indices idx_all[t] (5,) (pose, then
    landmark), Jacobian H_all[t] (2, 5) and innovation nu_all[t] (2,). P the state covariance, R (2, 2); thr (M + 1,)
    the joint thresholds, reach_from (M + 1,) the bound, max_nodes < 0 for no budget.

    Returns (pairs (k, 2), nis, nodes, truncated)."""
    M = meas.shape[0]
    L = n_landmarks
    Linv = np.zeros((2 * M, 2 * M))
    w = np.zeros(2 * M)
    idx_stack = np.zeros((M, 5), np.int64)
    H_stack = np.zeros((M, 2, 5))
    pair_stack = np.zeros((M, 2), np.int64)
    used = np.zeros((n_frames, L), np.bool_)
    L21 = np.zeros((2, 2 * M))
    ext = np.zeros(5)
    st_k = np.zeros(M + 1, np.int64)
    st_nis = np.zeros(M + 1)
    st_cur = np.zeros(M + 1, np.int64)  # next candidate of the level
    st_loop = np.zeros(M + 1, np.bool_)  # the level still tries candidates
    st_star = np.zeros(M + 1, np.bool_)  # the level's star branch is done
    st_col = np.full(M + 1, -1, np.int64)  # the column the level's current child paired (-1: none)

    best_k = 0
    best_nis = 0.0
    best_pairs = np.zeros((0, 2), np.int64)
    nodes = 0
    truncated = False
    depth = 0
    entering = True
    while True:
        pos = depth
        k = st_k[pos]
        nis = st_nis[pos]
        if entering:
            entering = False
            if max_nodes >= 0 and nodes >= max_nodes:
                truncated = True  # the budget is spent: this node is not visited
                break
            nodes += 1
            if pos == M:
                if k > best_k or (k == best_k and nis < best_nis):
                    best_k = k
                    best_nis = nis
                    best_pairs = pair_stack[:k].copy()
                depth = pos - 1
                continue
            st_loop[pos] = k + reach_from[pos] >= best_k
            st_cur[pos] = cand_ptr[pos]
            st_star[pos] = False
            st_col[pos] = -1
        f = level_frame[pos]
        if st_col[pos] >= 0:  # back from the child that paired this level
            used[f, st_col[pos]] = False
            st_col[pos] = -1
        descended = False
        if st_loop[pos]:
            i = meas[pos]
            reach = k + reach_from[pos]
            while st_cur[pos] < cand_ptr[pos + 1]:
                t = st_cur[pos]
                c = cand_cols[t]
                st_cur[pos] += 1
                if used[f, c]:
                    continue
                dn = _extend(k, t, idx_all, H_all, nu_all, P, R, Linv, w, idx_stack, H_stack, L21, ext)
                if dn < 0.0:
                    continue
                nis_q = nis + dn
                if nis_q > thr[k + 1]:
                    continue
                if reach < best_k or (reach == best_k and nis_q >= best_nis):
                    continue
                s = 2 * k
                # inverse of [[L, 0], [L21, L22]]: [[L^-1, 0], [-L22^-1 L21 L^-1, L22^-1]]
                l11, l21, l22 = ext[2], ext[3], ext[4]
                a00 = 1.0 / l11
                a10 = -l21 / (l11 * l22)
                a11 = 1.0 / l22
                for j in range(s):
                    u0 = 0.0
                    u1 = 0.0
                    for r in range(j, s):
                        u0 += L21[0, r] * Linv[r, j]
                        u1 += L21[1, r] * Linv[r, j]
                    Linv[s, j] = -(a00 * u0)
                    Linv[s + 1, j] = -(a10 * u0 + a11 * u1)
                Linv[s, s] = a00
                Linv[s, s + 1] = 0.0
                Linv[s + 1, s] = a10
                Linv[s + 1, s + 1] = a11
                w[s] = ext[0]
                w[s + 1] = ext[1]
                idx_stack[k] = idx_all[t]
                H_stack[k] = H_all[t]
                pair_stack[k, 0] = i
                pair_stack[k, 1] = c
                used[f, c] = True
                st_col[pos] = c
                st_k[pos + 1] = k + 1
                st_nis[pos + 1] = nis_q
                depth = pos + 1
                entering = True
                descended = True
                break
            if descended:
                continue
            st_loop[pos] = False
        if not st_star[pos]:
            st_star[pos] = True
            reach = k + reach_from[pos + 1]
            if reach > best_k or (reach == best_k and nis < best_nis):
                st_k[pos + 1] = k
                st_nis[pos + 1] = nis
                depth = pos + 1
                entering = True
                continue
        if pos == 0:
            break
        depth = pos - 1
    return best_pairs, best_nis, nodes, truncated
