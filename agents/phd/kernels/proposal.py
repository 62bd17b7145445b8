"""Compiled steps of the multi-hypothesis importance density (numba), behind the interfaces of
:mod:`agents.phd.proposal`.

:func:`association_log_likelihoods` (eq. 29-31), :func:`rank_hypotheses` (the reduction around Murty's algorithm and
the bounds that skip its hopeless children), :func:`ipl_moments` (Algorithm 1, the partitioned form; the joint form
takes the numpy path), :func:`mixture_log_weights` (eq. 44), :func:`mixture_density` (the mixture 41 with its
all-missed component) and :func:`sample_importance` (eq. 45, 47, 48) take and return what the numpy functions of the
same names do and evaluate the same equations, one hypothesis and one (component, measurement) pair at a time.
:func:`sample_importance` draws from the generator what the numpy function draws, in the same order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.phd import proposal as reference
from agents.phd.murty import murty
from agents.phd.kernels.small import LOG_2PI, cholesky3, is_pd3, kl3, logpdf3, wrap

__all__ = ["association_log_likelihoods", "rank_hypotheses", "ipl_moments", "mixture_log_weights",
           "mixture_density", "sample_importance"]


@njit(cache=True, error_model="numpy")
def _measure(x, m, H, twice):
    """h(m, x) = (range, bearing) of landmark m (2,) from pose x (3,), and H_m (2, 2) into H (H_x is
    ``[-H_m, (0, -1)^T]``). The bearing is ``wrap(atan2(dy, dx) - heading)``, or with ``twice``
    ``wrap(wrap(atan2(dy, dx)) - heading)``, as the numpy IPL and mixture weights measure pairs (from the origin,
    the heading subtracted after)."""
    dx = m[0] - x[0]
    dy = m[1] - x[1]
    q = dx * dx + dy * dy
    r = math.sqrt(q)
    H[0, 0], H[0, 1], H[1, 0], H[1, 1] = dx / r, dy / r, -dy / q, dx / q
    a = math.atan2(dy, dx)
    if twice:
        a = wrap(a)
    return r, wrap(a - x[2])


@njit(cache=True, error_model="numpy")
def _hph(H, P, out):
    """out (2, 2) = H_m P H_m^T, P (2, 2)."""
    for u in range(2):
        hp0 = H[u, 0] * P[0, 0] + H[u, 1] * P[1, 0]
        hp1 = H[u, 0] * P[0, 1] + H[u, 1] * P[1, 1]
        for v in range(2):
            out[u, v] = hp0 * H[v, 0] + hp1 * H[v, 1]


@njit(cache=True, error_model="numpy")
def _pose_cov(H, Sig, PHt, out):
    """PHt (3, 2) = Sigma H_x^T and out (2, 2) = H_x Sigma H_x^T, H_x = [-H_m, (0, -1)^T] from H_m (2, 2)."""
    for i in range(3):
        for u in range(2):
            PHt[i, u] = Sig[i, 0] * -H[u, 0] + Sig[i, 1] * -H[u, 1] + Sig[i, 2] * (0.0 if u == 0 else -1.0)
    for u in range(2):
        for v in range(2):
            out[u, v] = -H[u, 0] * PHt[0, v] + -H[u, 1] * PHt[1, v] + (0.0 if u == 0 else -1.0) * PHt[2, v]


@njit(cache=True, error_model="numpy")
def _scratch():
    """Work arrays of one pair: H_m, two 2x2 terms and S (2, 2), Sigma H_x^T (3, 2)."""
    return np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2)), np.empty((3, 2))


@njit(cache=True, error_model="numpy")
def _add3(A, B, C, out):
    """out (2, 2) = (A + B) + C, in that order."""
    for u in range(2):
        for v in range(2):
            out[u, v] = (A[u, v] + B[u, v]) + C[u, v]


@njit(cache=True, error_model="numpy")
def _quad_inv(S, n0, n1):
    """nu^T S^-1 nu (S^-1 by the adjugate) and det S, of a 2x2 S and nu = (n0, n1)."""
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    i00, i01, i10, i11 = S[1, 1] / det, -S[0, 1] / det, -S[1, 0] / det, S[0, 0] / det
    return (n0 * i00 + n1 * i10) * n0 + (n0 * i01 + n1 * i11) * n1, det


@njit(cache=True, error_model="numpy")
def _cost(pose, pose_cov, means, covs, log_weights, p_d, z, R, log_lc, gate):
    """L (J, n + J) of eq. (29)-(31)."""
    J, n = means.shape[0], z.shape[0]
    L = np.full((J, n + J), -np.inf)
    H, A, B, S, PHt = _scratch()
    for i in range(J):
        pd = p_d[i]
        L[i, n + i] = (math.log1p(-pd) if pd < 1.0 else -np.inf) + log_weights[i]
        if n == 0:
            continue
        r, b = _measure(pose, means[i], H, False)
        _hph(H, covs[i], A)
        _pose_cov(H, pose_cov, PHt, B)
        _add3(A, B, R, S)  # S_i = H_m P_i H_m^T + H_x P_x H_x^T + R
        log_pd = math.log(pd) if pd > 0.0 else -np.inf
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        row = ((log_pd + log_weights[i]) - log_lc) - 0.5 * (2.0 * LOG_2PI + np.log(det))
        for j in range(n):
            n0 = z[j, 0] - r
            n1 = wrap(z[j, 1] - b)
            d, _ = _quad_inv(S, n0, n1)
            if d < gate and pd > 0.0:
                L[i, j] = row - 0.5 * d
    return L


def association_log_likelihoods(pose, pose_cov, means, covs, log_weights, p_d, z, R, clutter_intensity,
                                gate=reference.GATE_CHI2_2DOF):
    """:func:`agents.phd.proposal.association_log_likelihoods`."""
    return _cost(np.asarray(pose, dtype=float), np.asarray(pose_cov, dtype=float),
                 np.asarray(means, dtype=float).reshape(-1, 2), np.asarray(covs, dtype=float).reshape(-1, 2, 2),
                 np.asarray(log_weights, dtype=float), np.asarray(p_d, dtype=float),
                 np.asarray(z, dtype=float).reshape(-1, 2), np.asarray(R, dtype=float), math.log(clutter_intensity),
                 float(gate))


@njit(cache=True, error_model="numpy")
def _ipl(x_pred, P_pred, means, covs, z, assoc, R, iterations, tol):
    """mu (T, 3), Sigma (T, 3, 3), n_iter (T,) of the partitioned IPL, one hypothesis at a time."""
    T, J = assoc.shape
    mu_out = np.empty((T, 3))
    Sig_out = np.empty((T, 3, 3))
    n_iter = np.zeros(T, np.int64)
    prior_pd = is_pd3(P_pred)
    H = np.empty((2, 2))
    Rn = np.empty((2, 2))
    S = np.empty((2, 2))
    PHt = np.empty((3, 2))
    K = np.empty((3, 2))
    xbar = np.empty(3)
    Pbar = np.empty((3, 3))
    mu = np.empty(3)
    Sig = np.empty((3, 3))
    A = np.empty((3, 3))
    dlin = np.empty(3)
    for t in range(T):
        xbar[:] = x_pred
        Pbar[:] = P_pred
        any_assigned = False
        for i in range(J):
            any_assigned = any_assigned or assoc[t, i] >= 0
        for _ in range(iterations if any_assigned else 0):
            Sig[:] = P_pred  # restart from the prior (Algorithm 1 line 3), linearised at xbar
            for k in range(3):
                dlin[k] = x_pred[k] - xbar[k]  # mu - xbar
            for i in range(J):
                j = assoc[t, i]
                if j < 0:
                    continue
                r, b = _measure(xbar, means[i], H, True)
                _hph(H, covs[i], Rn)
                for u in range(2):
                    for v in range(2):
                        Rn[u, v] += R[u, v]  # (42b) folded noise H_m P_i H_m^T + R
                _pose_cov(H, Sig, PHt, S)  # Sigma_xz = Sigma H^T (43d), H Sigma H^T
                for u in range(2):
                    for v in range(2):
                        S[u, v] += Rn[u, v]  # Sigma_zz (43c)
                det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
                i00, i01, i10, i11 = S[1, 1] / det, -S[0, 1] / det, -S[1, 0] / det, S[0, 0] / det
                for k in range(3):  # K = Sigma_xz S^-1
                    K[k, 0] = PHt[k, 0] * i00 + PHt[k, 1] * i10
                    K[k, 1] = PHt[k, 0] * i01 + PHt[k, 1] * i11
                # z - mu_z (43b), mu_z = h(m, xbar) + H_x (mu - xbar)
                w0 = (z[j, 0] - r) - (-H[0, 0] * dlin[0] + -H[0, 1] * dlin[1] + 0.0 * dlin[2])
                w1 = wrap(z[j, 1] - b) - (-H[1, 0] * dlin[0] + -H[1, 1] * dlin[1] + -1.0 * dlin[2])
                for k in range(3):
                    dlin[k] = dlin[k] + (K[k, 0] * w0 + K[k, 1] * w1)
                for k in range(3):  # Sigma - K Sigma_xz^T, symmetrised (Algorithm 1 line 7)
                    for m in range(3):
                        A[k, m] = Sig[k, m] - (K[k, 0] * PHt[m, 0] + K[k, 1] * PHt[m, 1])
                for k in range(3):
                    for m in range(3):
                        Sig[k, m] = 0.5 * (A[k, m] + A[m, k])
            if not is_pd3(Sig):
                break  # failed Cholesky: keep the previous iterate and stop
            for k in range(3):
                mu[k] = xbar[k] + dlin[k]
            stop = False
            if prior_pd and tol > 0.0:
                stop = kl3(mu, Sig, xbar, Pbar) < tol
            xbar[:] = mu
            Pbar[:] = Sig
            n_iter[t] += 1
            if stop:
                break
        mu_out[t] = xbar
        Sig_out[t] = Pbar
    return mu_out, Sig_out, n_iter


def ipl_moments(x_pred, P_pred, means, covs, z, assoc, R, iterations=5, tol=1e-3, joint=False):
    """:func:`agents.phd.proposal.ipl_moments` (``joint=True`` takes the numpy path)."""
    reference.check_ipl_tolerance(tol)
    if joint:
        return reference.ipl_moments(x_pred, P_pred, means, covs, z, assoc, R, iterations, tol, joint)
    return _ipl(np.asarray(x_pred, dtype=float), np.asarray(P_pred, dtype=float),
                np.asarray(means, dtype=float).reshape(-1, 2), np.asarray(covs, dtype=float).reshape(-1, 2, 2),
                np.asarray(z, dtype=float).reshape(-1, 2), np.asarray(assoc, dtype=np.int64),
                np.asarray(R, dtype=float), int(iterations), float(tol))


@njit(cache=True, error_model="numpy")
def _weights(mu, Sigma, means, covs, log_weights, p_d, z, assoc, R, log_lc):
    """log kappa_t (T,) of eq. (44)."""
    T, J = assoc.shape
    out = np.zeros(T)
    H, A, B, S, PHt = _scratch()
    for t in range(T):
        missed = 0.0
        for i in range(J):
            if assoc[t, i] < 0:
                pd = p_d[i]
                missed += (math.log1p(-pd) if pd < 1.0 else -np.inf) + log_weights[i]
        acc = 0.0
        for i in range(J):
            j = assoc[t, i]
            if j < 0:
                continue
            r, b = _measure(mu[t], means[i], H, True)
            _pose_cov(H, Sigma[t], PHt, B)
            _hph(H, covs[i], A)
            _add3(B, A, R, S)  # S_ti = H_x Sigma_t H_x^T + H_m P_i H_m^T + R
            d, det = _quad_inv(S, z[j, 0] - r, wrap(z[j, 1] - b))
            pd = p_d[i]
            log_pd = math.log(pd) if pd > 0.0 else -np.inf
            acc += ((log_pd + log_weights[i]) - log_lc) - 0.5 * ((2.0 * LOG_2PI + np.log(det)) + d)
        out[t] = missed + acc
    return out


def mixture_log_weights(mu, Sigma, means, covs, log_weights, p_d, z, assoc, R, clutter_intensity):
    """:func:`agents.phd.proposal.mixture_log_weights`."""
    return _weights(np.asarray(mu, dtype=float).reshape(-1, 3), np.asarray(Sigma, dtype=float).reshape(-1, 3, 3),
                    np.asarray(means, dtype=float).reshape(-1, 2), np.asarray(covs, dtype=float).reshape(-1, 2, 2),
                    np.asarray(log_weights, dtype=float), np.asarray(p_d, dtype=float),
                    np.asarray(z, dtype=float).reshape(-1, 2), np.asarray(assoc, dtype=np.int64),
                    np.asarray(R, dtype=float), math.log(clutter_intensity))


@njit(cache=True, error_model="numpy")
def _component(log_weights, Sigma, u):
    """The component t drawn by the uniform u (the categorical inverse CDF, ``searchsorted(cdf, u cdf[-1],
    "right")``, at most T - 1) and the Cholesky factor of Sigma_t (ok False where it fails)."""
    T = log_weights.shape[0]
    cdf = np.empty(T)
    acc = 0.0
    for k in range(T):
        acc += math.exp(log_weights[k])
        cdf[k] = acc
    target = u * cdf[T - 1]
    t = 0
    while t < T and cdf[t] <= target:
        t += 1
    t = min(t, T - 1)
    L = np.empty((3, 3))
    ok = cholesky3(Sigma[t], L)
    return t, L, ok


@njit(cache=True, error_model="numpy")
def _correction(x, x_pred, P_pred, mu, Sigma, log_weights):
    """``log N(x; x_pred, P_pred) - log sum_t kappa~_t N(x; mu_t, Sigma_t)`` (eq. 47, 48); 0 where either is not
    finite."""
    L = np.empty((3, 3))
    if not cholesky3(P_pred, L):
        return 0.0
    prior = logpdf3(x, x_pred, L)
    T = log_weights.shape[0]
    a = np.empty(T)
    top = -np.inf
    for t in range(T):
        a[t] = log_weights[t] + logpdf3(x, mu[t], L) if cholesky3(Sigma[t], L) else -np.inf
        top = max(top, a[t])
    if not (math.isfinite(prior) and math.isfinite(top)):
        return 0.0
    s = 0.0
    for t in range(T):
        s += math.exp(a[t] - top)
    return prior - (math.log(s) + top)


def sample_importance(density, rng):
    """:func:`agents.phd.proposal.sample_importance`: the same draws from ``rng``, in the same order."""
    t, L, ok = _component(density.log_weights, density.Sigma, rng.random())
    x = density.mu[t] + L @ rng.standard_normal(3) if ok else density.x_pred.copy()
    return x, int(t), float(_correction(x, density.x_pred, density.P_pred, density.mu, density.Sigma,
                                        density.log_weights))


@njit(cache=True, error_model="numpy")
def _child_lower_bounds(matrix, rows, cols, a, cost, c):
    """:func:`agents.phd.murty.child_lower_bounds`, a loop over the free rows."""
    q = rows.size
    row_min = np.empty(q)
    alt_min = np.empty(q)
    row_cost = np.empty(q)
    total = 0.0
    for k in range(q):
        r = rows[k]
        lo, alt = np.inf, np.inf
        for j in cols:
            v = matrix[r, j]
            lo = min(lo, v)
            if j != a[r]:
                alt = min(alt, v)
        row_min[k], alt_min[k] = lo, alt
        row_cost[k] = cost[r, a[r]]
        total += row_cost[k]
    out = np.empty(q)
    rest = 0.0
    for k in range(q - 1, -1, -1):
        out[k] = rest
        rest += row_min[k]
    fixed = c - total
    for k in range(q):
        out[k] = (fixed + alt_min[k]) + out[k]
        fixed += row_cost[k]
    return out


@njit(cache=True, error_model="numpy")
def _reduce(L, n):
    """The rows with a finite measurement entry, the columns finite in one of them, Murty's cost matrix over them
    (q, p + q) and the log-likelihood of the rows always missed."""
    J = L.shape[0]
    has = np.zeros(J, np.bool_)
    used = np.zeros(n, np.bool_)
    const = 0.0
    for i in range(J):
        for j in range(n):
            if math.isfinite(L[i, j]):
                has[i] = True
                used[j] = True
        if not has[i]:
            const += L[i, n + i]
    rows = np.flatnonzero(has)
    cols = np.flatnonzero(used)
    q, p = rows.size, cols.size
    sub = np.full((q, p + q), np.inf)
    for a in range(q):
        for b in range(p):
            sub[a, b] = -L[rows[a], cols[b]]
        sub[a, p + a] = -L[rows[a], n + rows[a]]
    return rows, cols, sub, const


@njit(cache=True, error_model="numpy")
def _expand(a, rows, cols, J):
    """Hypotheses (T, J) from Murty's assignments (T, q) of the reduced matrix: its column < p is measurement
    cols[column], the others missed (-1), and every row outside ``rows`` missed."""
    T = a.shape[0]
    p = cols.size
    out = np.full((T, J), -1, np.int64)
    for t in range(T):
        for k in range(rows.size):
            if a[t, k] < p:
                out[t, rows[k]] = cols[a[t, k]]
    return out


def rank_hypotheses(L, n_meas, max_count, min_log_ratio):
    """:func:`agents.phd.proposal.rank_hypotheses`: the reduction around Murty's algorithm and its children's cost
    bounds compiled (the assignments themselves are scipy's, as on the numpy path)."""
    L = np.asarray(L, dtype=float)
    J, n = L.shape[0], int(n_meas)
    if L.shape != (J, n + J) or max_count == 0:
        return reference.rank_hypotheses(L, n_meas, max_count, min_log_ratio)  # its error, or no hypothesis
    rows, cols, sub, const = _reduce(L, n)
    if not math.isfinite(const):
        return np.empty((0, J), dtype=np.int64), np.empty(0)
    a, c = murty(sub, max_count, min_log_ratio, lower_bounds=_child_lower_bounds)
    return _expand(a, rows, cols, J), const - c


@njit(cache=True, error_model="numpy")
def _mixture(x_pred, P_pred, mu, Sigma, lw, assoc, n_iter, log_weights, p_d, append):
    """The arrays of :func:`agents.phd.proposal.mixture_density`."""
    T, J = assoc.shape
    if append or T == 0:
        miss = 0.0
        for i in range(J):
            pd = p_d[i]
            miss += (math.log1p(-pd) if pd < 1.0 else -np.inf) + log_weights[i]
        m2 = np.empty((T + 1, 3))
        S2 = np.empty((T + 1, 3, 3))
        lw2 = np.empty(T + 1)
        a2 = np.full((T + 1, J), -1, np.int64)
        n2 = np.zeros(T + 1, np.int64)
        m2[:T], S2[:T], lw2[:T], a2[:T], n2[:T] = mu, Sigma, lw, assoc, n_iter
        m2[T], S2[T], lw2[T] = x_pred, P_pred, miss
        mu, Sigma, lw, assoc, n_iter = m2, S2, lw2, a2, n2
    top = -np.inf
    for t in range(lw.size):
        top = max(top, lw[t])
    total = -np.inf
    if math.isfinite(top):
        s = 0.0
        for t in range(lw.size):
            s += math.exp(lw[t] - top)
        total = math.log(s) + top
    if math.isfinite(total):
        out = lw - total
    else:  # every weight zero (degenerate): equal weights
        out = np.full(lw.size, -math.log(lw.size))
    return mu, Sigma, out, assoc, n_iter


def mixture_density(x_pred, P_pred, mu, Sigma, lw, assoc, n_iter, log_weights, p_d, append_all_missed):
    """:func:`agents.phd.proposal.mixture_density`."""
    x_pred, P_pred = np.asarray(x_pred, dtype=float), np.asarray(P_pred, dtype=float)
    arrays = _mixture(x_pred, P_pred, mu, Sigma, lw, assoc, n_iter, np.asarray(log_weights, dtype=float),
                      np.asarray(p_d, dtype=float), bool(append_all_missed))
    return reference.ImportanceDensity(*arrays, x_pred, P_pred)
