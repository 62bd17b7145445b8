"""The multi-hypothesis importance density of PHD-SLAM 3.0 (Kaltiokallio et al., IEEE T-RO 40, 2024, Sec. V).

Steps b-e of ``../shared/specs/phd-slam-3.md`` for one particle:

- :func:`association_log_likelihoods` -- the cost matrix of eq. (29)-(31) in log-likelihood form (step b);
- :func:`rank_hypotheses` -- the Gamma best data associations by Murty's algorithm on ``-L`` (step c);
- :func:`ipl_moments` -- the moments of every mixture component by partitioned iterated posterior linearisation
  (Algorithm 1, eq. 42-43; step d);
- :func:`mixture_log_weights` -- the mixture weights of eq. (44) at the converged moments (step e);
- :func:`importance_density` -- all of the above plus the appended all-missed component;
- :func:`sample_importance` -- draw a pose from the mixture (41) and the particle-weight correction
  ``log N(x; x_pred, P_pred) - log sum_t w_t N(x; mu_t, Sigma_t)`` (eq. 45, 47, 48; step e).

A data-association hypothesis is an integer array ``assoc`` (J,) over the map components (the rows of the cost
matrix): ``assoc[i] = j >= 0`` when component i made measurement j, ``-1`` when it is missed (the paper's phi of
eq. 33, zero-based, with -1 for 0). Measurements assigned to no component are clutter (or births) in that hypothesis.

Poses are ``[x [m], y [m], heading [rad]]``; measurements ``[range [m], bearing [rad]]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from agents.phd._numerics import cholesky_or_none, inv2, log0, log1m, logsumexp, quad, symmetrize
from agents.phd.gmphd import GATE_CHI2_2DOF, LOG_2PI
from agents.phd.murty import murty
from slam_gym.models import range_bearing, wrap_angle

__all__ = [
    "association_log_likelihoods",
    "rank_hypotheses",
    "ipl_moments",
    "gaussian_kl",
    "mixture_log_weights",
    "ImportanceDensity",
    "importance_density",
    "mixture_density",
    "sample_importance",
    "gaussian_logpdf",
    "check_ipl_tolerance",
    "IPL_MIN_TOLERANCE",
]


# --------------------------------------------------------------------------------------------------------------
# Batched measurement of one or many landmarks from many poses, through slam_gym.models.range_bearing.


def _measure_pairs(poses: np.ndarray, landmarks: np.ndarray):
    """h(m_k, x_k) and its Jacobians for paired poses (K, 3) and landmarks (K, 2).

    ``range_bearing`` takes one pose; the range-bearing model is invariant to translating both pose and landmark and
    its Jacobians do not depend on the heading, so the pairs are measured from the origin with the landmark offset
    ``m_k - p_k`` and the heading subtracted afterwards. Returns z (K, 2), H_x (K, 2, 3), H_m (K, 2, 2).
    """
    z, H_x, H_m = range_bearing(np.zeros(3), landmarks - poses[:, :2])
    z[:, 1] = wrap_angle(z[:, 1] - poses[:, 2])
    return z, H_x, H_m


def _is_pd3(S: np.ndarray) -> np.ndarray:
    """(T,) bool: which symmetric 3x3 matrices (T, 3, 3) are positive definite (Sylvester's criterion), i.e. where a
    Cholesky factorisation succeeds."""
    m1 = S[:, 0, 0]
    m2 = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    m3 = np.linalg.det(S) if S.shape[0] else np.empty(0)
    return (m1 > 0) & (m2 > 0) & (m3 > 0) & np.all(np.isfinite(S), axis=(1, 2))


def gaussian_logpdf(x: np.ndarray, mu: np.ndarray, Sigma: np.ndarray) -> np.ndarray:
    """log N(x; mu_t, Sigma_t) of one point x (d,) under T Gaussians mu (T, d), Sigma (T, d, d).

    Through a Cholesky factor per component; ``-inf`` for a component whose covariance is not positive definite.
    """
    mu = np.atleast_2d(mu)
    Sigma = np.asarray(Sigma).reshape(-1, mu.shape[1], mu.shape[1])
    T, d = mu.shape
    out = np.full(T, -np.inf)
    Lc = cholesky_or_none(Sigma)
    idx = np.arange(T)
    if Lc is None:  # some factor failed: take the good ones one by one
        good, Ls = [], []
        for t in range(T):
            f = cholesky_or_none(Sigma[t])
            if f is not None:
                good.append(t)
                Ls.append(f)
        if not good:
            return out
        idx, Lc = np.array(good), np.stack(Ls)
    diff = (np.asarray(x, dtype=float) - mu[idx])[..., None]
    y = np.linalg.solve(Lc, diff)[..., 0]  # L y = x - mu
    log_det = 2.0 * np.sum(np.log(np.diagonal(Lc, axis1=1, axis2=2)), axis=1)
    out[idx] = -0.5 * (d * LOG_2PI + log_det + np.sum(y * y, axis=1))
    return out


def gaussian_kl(mu0: np.ndarray, S0: np.ndarray, mu1: np.ndarray, S1: np.ndarray) -> np.ndarray:
    """KL(N(mu0, S0) || N(mu1, S1)) for stacks mu (T, d), S (T, d, d).

    ``0.5 [tr(S1^-1 S0) + (mu1 - mu0)^T S1^-1 (mu1 - mu0) - d + log|S1| - log|S0|]``.
    """
    d = mu0.shape[1]
    dm = (mu1 - mu0)[..., None]
    X = np.linalg.solve(S1, np.concatenate([S0, dm], axis=2))
    tr = np.trace(X[:, :, :d], axis1=1, axis2=2)
    maha = np.sum(dm[..., 0] * X[:, :, d], axis=1)
    _, ld1 = np.linalg.slogdet(S1)
    _, ld0 = np.linalg.slogdet(S0)
    return 0.5 * (tr + maha - d + ld1 - ld0)


# --------------------------------------------------------------------------------------------------------------
# Step b: cost matrix.


def association_log_likelihoods(
    pose: np.ndarray,
    pose_cov: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    log_weights: np.ndarray,
    p_d: np.ndarray,
    z: np.ndarray,
    R: np.ndarray,
    clutter_intensity: float,
    gate: float = GATE_CHI2_2DOF,
) -> np.ndarray:
    """The log-likelihood matrix ``L`` (J, n + J) of eq. (29)-(31); Murty runs on ``-L`` (spec step b).

    Rows are the J map components, columns the n measurements and then one misdetection column per component:

    - ``L[i, j] = log p_D,i + eta_i - log lambda_c + log N(z_j; h(m_i, x), S_i)`` for gated pairs (d_ij < gate,
      p_D,i > 0), ``S_i = H_m P_i H_m^T + H_x P_x H_x^T + R`` at the predicted pose (eq. 30 with a first-order
      expansion);
    - ``L[i, n + i] = log(1 - p_D,i) + eta_i`` (eq. 31);
    - ``-inf`` everywhere else.

    Parameters: pose (3,) and pose_cov (3, 3) the predicted pose and covariance; means (J, 2), covs (J, 2, 2),
    log_weights (J,) and p_d (J,) (p_D at the predicted component mean) of the components; z (n, 2); R (2, 2).
    """
    means = np.asarray(means, dtype=float).reshape(-1, 2)
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    J, n = means.shape[0], z.shape[0]
    L = np.full((J, n + J), -np.inf)
    if J == 0:
        return L
    p_d = np.asarray(p_d, dtype=float)
    log_pd, log_miss = log0(p_d), log1m(p_d)
    L.ravel()[n :: n + J + 1] = log_miss + log_weights  # L[i, n + i]: flat index n + i (n + J + 1)
    if n == 0:
        return L
    z_hat, H_x, H_m = range_bearing(np.asarray(pose, dtype=float), means)
    S = H_m @ covs @ H_m.swapaxes(1, 2) + H_x @ pose_cov @ H_x.swapaxes(1, 2) + R
    S_inv, S_det = inv2(S)
    nu = z[None, :, :] - z_hat[:, None, :]
    nu[..., 1] = wrap_angle(nu[..., 1])
    d = quad(nu, S_inv)
    gated = (d < gate) & (p_d > 0.0)[:, None]
    row = log_pd + log_weights - math.log(clutter_intensity) - 0.5 * (2.0 * LOG_2PI + np.log(S_det))
    L[:, :n] = np.where(gated, row[:, None] - 0.5 * d, -np.inf)
    return L


# --------------------------------------------------------------------------------------------------------------
# Step c: ranked hypotheses.


def rank_hypotheses(
    L: np.ndarray, n_meas: int, max_count: int, min_log_ratio: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """The ``max_count`` best data associations of a log-likelihood matrix L (J, n + J), best first (spec step c).

    Components with no finite measurement entry are missed in every hypothesis, and measurements with no finite
    entry are clutter in every one; both are taken out before Murty's algorithm runs on the rest (which changes no
    ranking: they add the same constant to every hypothesis).

    Returns
    -------
    assoc : (T, J) int64, measurement index per component or -1 (missed), T <= max_count
    log_gamma : (T,) float, ``log gamma_t = sum_i L[i, col_t(i)]`` (eq. 32), non-increasing. T = 0 when no
        assignment has a finite likelihood (e.g. p_D = 1 for a component gated to nothing) or max_count = 0.
    """
    L = np.asarray(L, dtype=float)
    J = L.shape[0]
    n = int(n_meas)
    if L.shape != (J, n + J):
        raise ValueError(f"rank_hypotheses: L must have shape (J, n_meas + J) = ({J}, {n + J}), got {L.shape}")
    if max_count == 0:
        return np.empty((0, J), dtype=np.int64), np.empty(0)
    miss = np.diagonal(L, offset=n)  # L[i, n + i]
    finite = np.isfinite(L[:, :n])
    has_meas = finite.any(axis=1)
    rows = has_meas.nonzero()[0]
    const = float(miss[~has_meas].sum())
    if not math.isfinite(const):
        return np.empty((0, J), dtype=np.int64), np.empty(0)
    cols = finite.any(axis=0).nonzero()[0]  # a finite entry lies in a row of `rows`
    q, p = rows.size, cols.size
    sub = np.full((q, p + q), np.inf)
    sub[:, :p] = -L[rows][:, cols]
    sub[np.arange(q), p + np.arange(q)] = -miss[rows]
    a, c = murty(sub, max_count, min_log_ratio)
    assoc = np.full((a.shape[0], J), -1, dtype=np.int64)
    if q:  # q > 0 implies p > 0
        assoc[:, rows] = np.where(a < p, cols[np.minimum(a, p - 1)], -1)
    return assoc, const - c


# --------------------------------------------------------------------------------------------------------------
# Step d: partitioned iterated posterior linearisation.


def ipl_moments(
    x_pred: np.ndarray,
    P_pred: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    z: np.ndarray,
    assoc: np.ndarray,
    R: np.ndarray,
    iterations: int = 5,
    tol: float = 1e-3,
    joint: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moments of every mixture component by partitioned IPL (Algorithm 1, eq. 42-43), vectorised over hypotheses.

    For each hypothesis t the linearisation density starts at the prior ``N(x_pred, P_pred)``. Iteration l restarts
    from the prior and applies one 2-D Kalman update per assigned component, in component order; each update uses
    the first-order (Taylor) statistical linearisation of ``h(m_i, .)`` about the mean xbar of the linearisation
    density of the iteration (eq. 42-43 with B = H_x), with the component covariance folded into the noise::

        mu_z  = h(m_i, xbar) + H_x (mu - xbar)                 (43b)
        S     = H_x Sigma H_x^T + H_m P_i H_m^T + R            (42b, 43c)
        K     = Sigma H_x^T S^-1                               (43d, Algorithm 1 line 7)
        mu   += K (z_j - mu_z)                                 (bearing of z_j - h wrapped)
        Sigma -= K S K^T                                       (as in Algorithm 1, symmetrised; a loss of positive
                                                                definiteness is caught by the Cholesky check below)

    After the iteration the posterior becomes the next linearisation density. The iteration of hypothesis t stops
    when ``KL(new || previous) < tol`` (the new iterate is kept), or, if the new covariance is not positive definite
    (its Cholesky factorisation fails), with the previous iterate. With one iteration this is the EKF update at the
    prior mean; iterated to convergence it is the iterated EKF (Gauss-Newton) fixed point.

    Stopping rules that do not read rounding:

    - a hypothesis that assigns no measurement has nothing to linearise: its moments are the prior, with 0
      iterations, and it never enters the loop;
    - ``tol = 0`` runs exactly ``iterations`` iterations, with no KL test: at convergence the KL is zero up to a
      rounding residue of either sign, so comparing it with 0 would decide by the last bit;
    - ``0 < tol < IPL_MIN_TOLERANCE`` is refused for the same reason (a KL that small is rounding).

    Within an iteration the linearisation point is fixed, so the linearised measurements are linear-Gaussian and
    conditionally independent: the sequence of 2-D updates equals one joint update with the stacked measurement
    (``joint=True``: one batched solve of size 2k per hypothesis instead of k sequential steps). The two agree to
    rounding (tested to 1e-10); the partitioned form is Algorithm 1 as published.

    Parameters
    ----------
    x_pred : (3,) predicted pose, P_pred : (3, 3) its covariance
    means : (J, 2), covs : (J, 2, 2) the map components (the rows of ``assoc``)
    z : (n, 2) measurements
    assoc : (T, J) int, measurement per component or -1
    R : (2, 2) measurement noise covariance
    iterations : L >= 0 (0 returns the prior for every hypothesis)
    tol : KL convergence threshold (epsilon): 0 (no early stop) or at least ``IPL_MIN_TOLERANCE``
    joint : one stacked update per iteration instead of the partitioned sequence (same result)

    Returns
    -------
    mu : (T, 3), Sigma : (T, 3, 3), n_iter : (T,) iterations whose result was kept
    """
    check_ipl_tolerance(tol)
    assoc = np.asarray(assoc, dtype=np.int64)
    T = assoc.shape[0]
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    x_pred = np.asarray(x_pred, dtype=float)
    P_pred = np.asarray(P_pred, dtype=float)
    xbar = np.tile(x_pred, (T, 1))  # linearisation density, one per hypothesis
    Pbar = np.tile(P_pred, (T, 1, 1))
    n_iter = np.zeros(T, dtype=np.int64)
    running = (assoc >= 0).any(axis=1)  # a hypothesis that assigns nothing keeps the prior, with 0 iterations
    prior_pd = bool(_is_pd3(P_pred[None])[0])
    for _ in range(int(iterations)):
        run = np.flatnonzero(running)
        if run.size == 0:
            break
        Tr = run.size
        A = assoc[run]
        rows = np.flatnonzero((A >= 0).any(axis=0))  # components assigned in some running hypothesis
        Rr = rows.size
        lin = xbar[run]
        mu = np.tile(x_pred, (Tr, 1))  # restart from the prior (Algorithm 1 line 3)
        Sig = np.tile(P_pred, (Tr, 1, 1))
        if Rr:
            # Linearise every (hypothesis, component) pair at once: the linearisation point xbar is fixed within an
            # iteration, so h, H_x, H_m and the folded noise do not depend on the sequential updates.
            Ar = A[:, rows]
            assigned = (Ar >= 0).astype(float)  # (Tr, Rr); unassigned pairs get a zero gain (no update)
            z_lin, Hx, Hm = _measure_pairs(np.repeat(lin, Rr, axis=0), np.tile(means[rows], (Tr, 1)))
            Hx = Hx.reshape(Tr, Rr, 2, 3)
            Hm = Hm.reshape(Tr, Rr, 2, 2)
            Rn = Hm @ covs[rows][None] @ np.swapaxes(Hm, -1, -2) + R  # (42b): E{G_m P G_m^T} + R
            nu0 = z[np.maximum(Ar, 0)] - z_lin.reshape(Tr, Rr, 2)
            nu0[..., 1] = wrap_angle(nu0[..., 1])
            if joint:
                mu, Sig = _joint_update(x_pred, P_pred, lin, Hx, Rn, nu0, assigned)
            else:
                mu, Sig = _partitioned_update(mu, Sig, lin, Hx, Rn, nu0, assigned)
        ok = _is_pd3(Sig)
        # failed Cholesky: keep the previous iterate and stop
        running[run[~ok]] = False
        good = run[ok]
        if good.size:
            kl = gaussian_kl(mu[ok], Sig[ok], xbar[good], Pbar[good]) if prior_pd else None
            xbar[good] = mu[ok]
            Pbar[good] = Sig[ok]
            n_iter[good] += 1
            if kl is not None and tol > 0.0:
                running[good[kl < tol]] = False
    return xbar, Pbar, n_iter


#: The smallest positive KL tolerance of the IPL: the KL of two 3-D Gaussians sums terms of order 1 (the trace is
#: about 3), so its rounding error is some 1e-15; a threshold below 1e-12 would compare rounding.
IPL_MIN_TOLERANCE = 1e-12


def check_ipl_tolerance(tol: float) -> None:
    """ValueError unless the IPL's KL tolerance is 0 (no early stop) or at least :data:`IPL_MIN_TOLERANCE`."""
    if not (tol == 0.0 or tol >= IPL_MIN_TOLERANCE):
        raise ValueError(f"ipl_moments: tol must be 0 (no early stop) or at least {IPL_MIN_TOLERANCE:g} (a smaller "
                         f"KL divergence is rounding), got {tol!r}")


def _partitioned_update(mu, Sig, lin, Hx, Rn, nu0, assigned):
    """One IPL iteration as Algorithm 1: a 2-D Kalman update per component, in order, vectorised over hypotheses.

    mu (T, 3), Sig (T, 3, 3) the prior; lin (T, 3) the linearisation mean; Hx (T, k, 2, 3), Rn (T, k, 2, 2) the
    Jacobians and folded noise at lin; nu0 (T, k, 2) = z - h(m, lin) (bearing wrapped); assigned (T, k) 0/1.
    """
    HxT = np.swapaxes(Hx, -1, -2)
    everywhere = (assigned > 0).all(axis=0).tolist()
    dlin = (mu - lin)[..., None]
    for k in range(Hx.shape[1]):  # partitioned updates, in component order
        H = Hx[:, k]
        PHt = Sig @ HxT[:, k]  # Sigma_xz = Sigma H^T (43d)
        S_inv, _ = inv2(H @ PHt + Rn[:, k])  # Sigma_zz = H Sigma H^T + H_m P_i H_m^T + R (43c)
        K = PHt @ S_inv
        if not everywhere[k]:
            K = K * assigned[:, k, None, None]  # an unassigned pair gets no update
        nu = nu0[:, k, :, None] - H @ dlin  # z - mu_z (43b)
        dlin = dlin + K @ nu  # mu += K (z - mu_z), tracked as mu - xbar
        Sig = symmetrize(Sig - K @ np.swapaxes(PHt, 1, 2))  # Sigma - K Sigma_zz K^T (Algorithm 1 line 7)
    return lin + dlin[..., 0], Sig


def _joint_update(x_pred, P_pred, lin, Hx, Rn, nu0, assigned):
    """The same iteration as one stacked Kalman update per hypothesis (arguments as for _partitioned_update).

    Unassigned pairs get a zero Jacobian, a zero residual and unit noise, which leaves the update unchanged.
    """
    T, k = assigned.shape
    H = (Hx * assigned[..., None, None]).reshape(T, 2 * k, 3)
    Rb = np.zeros((T, k, 2, k, 2))
    ar = np.arange(k)
    Rn_eff = np.where(assigned[..., None, None] > 0, Rn, np.eye(2))
    Rb[:, ar, :, ar, :] = np.moveaxis(Rn_eff, 1, 0)
    Rb = Rb.reshape(T, 2 * k, 2 * k)
    nu = (nu0 * assigned[..., None]).reshape(T, 2 * k) - (H @ (x_pred - lin)[..., None])[..., 0]
    HP = H @ P_pred  # (T, 2k, 3)
    S = HP @ np.swapaxes(H, 1, 2) + Rb
    X = np.linalg.solve(S, np.concatenate([HP, nu[..., None]], axis=2))  # S^-1 [H P, nu]
    mu = x_pred + np.sum(HP * X[:, :, 3:], axis=1)  # x + P H^T S^-1 nu
    Sig = symmetrize(P_pred - np.swapaxes(HP, 1, 2) @ X[:, :, :3])  # P - P H^T S^-1 H P
    return mu, Sig


# --------------------------------------------------------------------------------------------------------------
# Step e: mixture weights, the importance density, sampling.


def mixture_log_weights(
    mu: np.ndarray,
    Sigma: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    log_weights: np.ndarray,
    p_d: np.ndarray,
    z: np.ndarray,
    assoc: np.ndarray,
    R: np.ndarray,
    clutter_intensity: float,
) -> np.ndarray:
    """Unnormalised log mixture weights log kappa_t (T,) of eq. (44), evaluated at the converged moments.

    ``log kappa_t = sum_{i missed} [log(1 - p_D,i) + eta_i] + sum_{i -> j} [log p_D,i + eta_i - log lambda_c +
    log N(z_j; h(m_i, mu_t), S_ti)]`` with ``S_ti = H_x Sigma_t H_x^T + H_m P_i H_m^T + R``, Jacobians at mu_t. The
    factor ``exp(-lambda_c) prod_j c(z_j)`` is common to all hypotheses and left out.
    """
    assoc = np.asarray(assoc, dtype=np.int64)
    T, J = assoc.shape
    p_d = np.asarray(p_d, dtype=float)
    log_pd, log_miss = log0(p_d), log1m(p_d)
    detected = assoc >= 0
    out = np.where(detected, 0.0, (log_miss + log_weights)[None, :]).sum(axis=1)
    tt, ii = np.nonzero(detected)
    if tt.size:
        z_hat, Hx, Hm = _measure_pairs(mu[tt], means[ii])
        S = Hx @ Sigma[tt] @ Hx.swapaxes(1, 2) + Hm @ covs[ii] @ Hm.swapaxes(1, 2) + R
        S_inv, S_det = inv2(S)
        nu = z[assoc[tt, ii]] - z_hat
        nu[:, 1] = wrap_angle(nu[:, 1])
        d = quad(nu[:, None, :], S_inv)[:, 0]
        term = log_pd[ii] + log_weights[ii] - math.log(clutter_intensity) - 0.5 * (2.0 * LOG_2PI + np.log(S_det) + d)
        out += np.bincount(tt, weights=term, minlength=T)
    return out


@dataclass(frozen=True, eq=False)
class ImportanceDensity:
    """The Gaussian-mixture importance density (41) of one particle, the all-missed component last.

    Attributes
    ----------
    mu : (T, 3) component means; Sigma : (T, 3, 3) covariances
    log_weights : (T,) normalised log weights log kappa~_t
    assoc : (T, J) hypothesis of each component (the last, all-missed one is all -1)
    n_iter : (T,) IPL iterations kept per component
    x_pred : (3,), P_pred : (3, 3) the prior (transition density) moments
    """

    mu: np.ndarray
    Sigma: np.ndarray
    log_weights: np.ndarray
    assoc: np.ndarray
    n_iter: np.ndarray
    x_pred: np.ndarray
    P_pred: np.ndarray


def importance_density(
    x_pred: np.ndarray,
    P_pred: np.ndarray,
    means: np.ndarray,
    covs: np.ndarray,
    log_weights: np.ndarray,
    p_d: np.ndarray,
    z: np.ndarray,
    R: np.ndarray,
    clutter_intensity: float,
    max_hypotheses: int = 50,
    min_log_ratio: float | None = float(np.log(1e-3)),
    iterations: int = 5,
    tol: float = 1e-3,
    joint: bool = False,
    gate: float = GATE_CHI2_2DOF,
    append_all_missed: bool = True,
    kernels=None,
) -> ImportanceDensity:
    """Steps b-e up to the mixture: cost matrix, Gamma best hypotheses, IPL moments and eq. (44) weights.

    With ``append_all_missed`` (the paper's Gamma = Gamma~ + 1) one more component is appended: the prior
    ``N(x_pred, P_pred)`` with the all-missed weight ``sum_i [log(1 - p_D,i) + eta_i]`` ("treat every measurement
    as clutter"). Components are over the map components given (pass the active ones); p_d (J,) is p_D at each
    component mean seen from the predicted pose. ``kernels``: the step functions of :func:`agents.phd.kernels.load`
    for the cost matrix, the ranking, the IPL, the weights and the mixture (None: this module's numpy functions).
    """
    means = np.asarray(means, dtype=float).reshape(-1, 2)
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    k = _NUMPY_STEPS if kernels is None else kernels
    L = k.association_log_likelihoods(x_pred, P_pred, means, covs, log_weights, p_d, z, R, clutter_intensity, gate)
    assoc, _ = k.rank_hypotheses(L, z.shape[0], max_hypotheses, min_log_ratio)
    mu, Sigma, n_iter = k.ipl_moments(x_pred, P_pred, means, covs, z, assoc, R, iterations, tol, joint)
    lw = k.mixture_log_weights(mu, Sigma, means, covs, log_weights, p_d, z, assoc, R, clutter_intensity)
    return k.mixture_density(x_pred, P_pred, mu, Sigma, lw, assoc, n_iter, log_weights, p_d, append_all_missed)


def mixture_density(
    x_pred: np.ndarray,
    P_pred: np.ndarray,
    mu: np.ndarray,
    Sigma: np.ndarray,
    lw: np.ndarray,
    assoc: np.ndarray,
    n_iter: np.ndarray,
    log_weights: np.ndarray,
    p_d: np.ndarray,
    append_all_missed: bool,
) -> ImportanceDensity:
    """The mixture (41) of the hypotheses' components mu (T, 3), Sigma (T, 3, 3) with unnormalised log weights lw
    (T,) (eq. 44), assoc (T, J), n_iter (T,).

    With ``append_all_missed``, or when there is no hypothesis, the prior ``N(x_pred, P_pred)`` is appended with the
    all-missed weight ``sum_i [log(1 - p_D,i) + eta_i]`` over the J components (log_weights, p_d). The weights are
    normalised by their log-sum-exp; where every weight is 0 (degenerate) they are all equal.
    """
    J = assoc.shape[1]
    if append_all_missed or assoc.shape[0] == 0:
        miss = float((log1m(p_d) + log_weights).sum())
        mu = np.concatenate([mu, x_pred[None]])
        Sigma = np.concatenate([Sigma, P_pred[None]])
        lw = np.concatenate([lw, [miss]])
        assoc = np.concatenate([assoc, np.full((1, J), -1, dtype=np.int64)])
        n_iter = np.concatenate([n_iter, [0]])
    total = float(logsumexp(lw))
    if math.isfinite(total):
        lw = lw - total
    else:  # every weight zero (degenerate): fall back to equal weights
        lw = np.full(lw.shape, -np.log(lw.size))
    return ImportanceDensity(mu, Sigma, lw, assoc, n_iter, np.asarray(x_pred, float), np.asarray(P_pred, float))


#: this module's own step functions, the ``kernels=None`` of :func:`importance_density`
_NUMPY_STEPS = SimpleNamespace(association_log_likelihoods=association_log_likelihoods,
                               rank_hypotheses=rank_hypotheses, ipl_moments=ipl_moments,
                               mixture_log_weights=mixture_log_weights, mixture_density=mixture_density)


def sample_importance(density: ImportanceDensity, rng: np.random.Generator) -> tuple[np.ndarray, int, float]:
    """Draw a pose from the mixture (41) and the particle's log-weight correction (eq. 45, 47, 48).

    A component t is drawn from the categorical distribution of the normalised weights, then ``x ~ N(mu_t,
    Sigma_t)``; if that Cholesky factorisation fails, x is the predicted mean ``x_pred`` (spec step e).

    Returns
    -------
    x : (3,) the sampled pose
    t : int, the component drawn
    log_correction : float, ``log N(x; x_pred, P_pred) - log sum_t kappa~_t N(x; mu_t, Sigma_t)``
        (w_prior - w_prop of eq. 45; the measurement term, eq. 46, is added by the PHD update)
    """
    w = np.exp(density.log_weights)
    cdf = np.cumsum(w)
    t = int(min(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"), w.size - 1))
    Lc = cholesky_or_none(density.Sigma[t])
    if Lc is None:
        x = density.x_pred.copy()
    else:
        x = density.mu[t] + Lc @ rng.standard_normal(3)
    prior = gaussian_logpdf(x, density.x_pred[None], density.P_pred[None])[0]  # (47)
    prop = logsumexp(density.log_weights + gaussian_logpdf(x, density.mu, density.Sigma))  # (48)
    if not (np.isfinite(prior) and np.isfinite(prop)):
        return x, t, 0.0  # degenerate prior (e.g. P_pred = 0 at the first step): proposal = prior point mass
    return x, t, float(prior - prop)
