"""MDA's program enumeration compiled by numba (``MDASettings(kernels="numba")``; ``"auto"`` takes it where numba
imports), for the range-bearing sensor.

:func:`expand` is the frame-by-frame loop of :func:`agents.mda._expand` (the numpy reference; read
:mod:`agents.mda` for the equations): each node gets its dummy child and one child for each gated measurement of the
frame, with the same cost (eq. 37-41, 53) and, before the last frame, the same EKF update (eq. 43-48, Joseph form).
It works one node at a time where the reference stacks the nodes, and inverts each 2 x 2 innovation covariance in
closed form where the reference calls LAPACK, so the costs agree to rounding, not bit for bit. The variables come out
in another order; the caller sorts them as the reference does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from slam_gym.kernels.pairs import wrap

__all__ = ["expand"]

_LOG_2PI = math.log(2.0 * math.pi)


@njit(cache=True, error_model="numpy")
def expand(mean0, cov0, pd, rows_ptr, rows_idx, gated_w, z, lam, zp0, Hx0, Hm0, R, max_variables):
    """The program's variables.

    mean0 (F, D), cov0 (F, D, D): each feature's local joint Gaussian (the N window poses, then the landmark);
    pd (F, N) the detection probabilities; rows_idx[rows_ptr[l]:rows_ptr[l + 1]] the measurements of window frame
    l, ascending; gated_w (n, F) the gate of measurement i and feature f; z (n, 2); lam (n,) the clutter intensity;
    zp0 (N, F, 2), Hx0 (N, F, 2, 3), Hm0 (N, F, 2, 2) the problem's prediction of feature f from frame l's pose.

    Returns (node_f (V,) the feature row of each variable, seq (V, N), cost (V,), too_large): too_large when more
    than max_variables nodes exist after some frame (then the other returns are partial).
    """
    F, D = mean0.shape
    N = pd.shape[1]
    lm = 3 * N
    node_f = np.arange(F)
    mean = mean0.copy()
    cov = cov0.copy()
    cost = np.zeros(F)
    seq = np.full((F, N), -1, np.int64)
    cond = np.zeros(F, np.bool_)
    H = np.zeros((2, D))
    PHt = np.zeros((D, 2))
    K = np.zeros((D, 2))
    IKH = np.zeros((D, D))
    T = np.zeros((D, D))
    for l in range(N):
        V = node_f.shape[0]
        r0, r1 = rows_ptr[l], rows_ptr[l + 1]
        n_max = V
        for v in range(V):
            for r in range(r0, r1):
                if gated_w[rows_idx[r], node_f[v]]:
                    n_max += 1
        last = l + 1 == N
        nf2 = np.empty(n_max, np.int64)
        cost2 = np.empty(n_max)
        seq2 = np.empty((n_max, N), np.int64)
        cond2 = np.empty(n_max, np.bool_)
        m_keep = 0 if last else n_max  # the last frame's children need no Gaussian
        mean2 = np.empty((m_keep, D))
        cov2 = np.empty((m_keep, D, D))
        for v in range(V):  # the dummies, eq. 37 / 38 / 40
            f = node_f[v]
            nf2[v] = f
            cost2[v] = cost[v] - math.log1p(-pd[f, l])
            seq2[v] = seq[v]
            seq2[v, l] = -1
            cond2[v] = cond[v]
            if not last:
                mean2[v] = mean[v]
                cov2[v] = cov[v]
        w = V
        ps = 3 * l
        for v in range(V):
            f = node_f[v]
            i0 = -1
            for r in range(r0, r1):
                if gated_w[rows_idx[r], f]:
                    i0 = rows_idx[r]
                    break
            if i0 < 0:
                continue
            H[:] = 0.0
            if cond[v]:  # eq. 49-52: predict at the updated estimate
                dx = mean[v, lm] - mean[v, ps]
                dy = mean[v, lm + 1] - mean[v, ps + 1]
                q = dx * dx + dy * dy
                rr = math.sqrt(q)
                zp_r = rr
                zp_b = wrap(math.atan2(dy, dx) - mean[v, ps + 2])
                H[0, lm] = dx / rr
                H[0, lm + 1] = dy / rr
                H[1, lm] = -dy / q
                H[1, lm + 1] = dx / q
                H[0, ps] = -H[0, lm]
                H[0, ps + 1] = -H[0, lm + 1]
                H[1, ps] = -H[1, lm]
                H[1, ps + 1] = -H[1, lm + 1]
                H[1, ps + 2] = -1.0
            else:  # eq. 29-32: the problem's own prediction from this frame's pose
                zp_r = zp0[l, f, 0]
                zp_b = zp0[l, f, 1]
                for a in range(2):
                    for b in range(3):
                        H[a, ps + b] = Hx0[l, f, a, b]
                    for b in range(2):
                        H[a, lm + b] = Hm0[l, f, a, b]
            for a in range(D):
                s0 = 0.0
                s1 = 0.0
                for b in range(D):
                    s0 += cov[v, a, b] * H[0, b]
                    s1 += cov[v, a, b] * H[1, b]
                PHt[a, 0] = s0
                PHt[a, 1] = s1
            S00 = R[0, 0]
            S01 = R[0, 1]
            S10 = R[1, 0]
            S11 = R[1, 1]
            for b in range(D):
                S00 += H[0, b] * PHt[b, 0]
                S01 += H[0, b] * PHt[b, 1]
                S10 += H[1, b] * PHt[b, 0]
                S11 += H[1, b] * PHt[b, 1]
            S01 = 0.5 * (S01 + S10)
            det = S00 * S11 - S01 * S01
            if not (det > 0 and S00 > 0 and math.isfinite(det)):
                continue  # not positive definite: no measurement child (the reference's -inf likelihood)
            log_det = math.log(det)
            if not last:  # K = PHt S^-1
                i00, i01, i11 = S11 / det, -S01 / det, S00 / det
                for a in range(D):
                    K[a, 0] = PHt[a, 0] * i00 + PHt[a, 1] * i01
                    K[a, 1] = PHt[a, 0] * i01 + PHt[a, 1] * i11
                for a in range(D):
                    for b in range(D):
                        IKH[a, b] = (1.0 if a == b else 0.0) - K[a, 0] * H[0, b] - K[a, 1] * H[1, b]
                for a in range(D):  # T = IKH cov
                    for b in range(D):
                        s = 0.0
                        for c in range(D):
                            s += IKH[a, c] * cov[v, c, b]
                        T[a, b] = s
            for r in range(r0, r1):
                i = rows_idx[r]
                if not gated_w[i, f]:
                    continue
                x = z[i, 0] - zp_r
                y = wrap(z[i, 1] - zp_b)  # eq. 31 / 51
                m = (S11 * x * x - 2.0 * S01 * x * y + S00 * y * y) / det
                ll = -0.5 * m - 0.5 * log_det - _LOG_2PI  # eq. 39 / 41 / 53
                if not math.isfinite(ll):
                    continue
                nf2[w] = f
                cost2[w] = cost[v] - math.log(pd[f, l]) + math.log(lam[i]) - ll  # -ln(p_d V_s L)
                seq2[w] = seq[v]
                seq2[w, l] = i
                cond2[w] = True
                if not last:  # the EKF update (eq. 43-48), Joseph form
                    for a in range(D):
                        mean2[w, a] = mean[v, a] + K[a, 0] * x + K[a, 1] * y
                        for b in range(D):
                            s = K[a, 0] * (R[0, 0] * K[b, 0] + R[0, 1] * K[b, 1]) + \
                                K[a, 1] * (R[1, 0] * K[b, 0] + R[1, 1] * K[b, 1])
                            for c in range(D):
                                s += T[a, c] * IKH[b, c]
                            cov2[w, a, b] = s
                w += 1
        node_f = nf2[:w]
        cost = cost2[:w]
        seq = seq2[:w]
        cond = cond2[:w]
        if not last:
            mean = mean2[:w]
            cov = cov2[:w]
        if w > max_variables:
            return node_f, seq, cost, True
    return node_f, seq, cost, False
