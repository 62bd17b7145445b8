"""The multi-hypothesis importance density: cost matrix, ranking, IPL moments, weights and sampling."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from agents.phd.kernels import load as load_kernels
from agents.phd.proposal import (
    ImportanceDensity,
    association_log_likelihoods,
    gaussian_kl,
    gaussian_logpdf,
    importance_density,
    ipl_moments,
    mixture_log_weights,
    rank_hypotheses,
    sample_importance,
)

R = np.diag([0.8**2, np.radians(0.3) ** 2])
LAMBDA_C = 5.0 / (0.5 * np.pi * 150.0**2)


def h(x, m):
    dx, dy = m[0] - x[0], m[1] - x[1]
    r = math.hypot(dx, dy)
    b = (math.atan2(dy, dx) - x[2] + math.pi) % (2 * math.pi) - math.pi
    Hm = np.array([[dx / r, dy / r], [-dy / r**2, dx / r**2]])
    Hx = np.hstack([-Hm, [[0.0], [-1.0]]])
    return np.array([r, b]), Hx, Hm


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def scene(seed, J=4, n_clutter=2, spread=30.0):
    rng = np.random.default_rng(seed)
    x_pred = np.array([5.0, -3.0, rng.uniform(-1, 1)])
    A = rng.normal(size=(3, 3)) * np.array([1.0, 1.0, 0.02])[:, None]
    P_pred = A @ A.T + np.diag([0.05, 0.05, 1e-4])
    ahead = x_pred[:2] + 40 * np.array([math.cos(x_pred[2]), math.sin(x_pred[2])])
    means = ahead + rng.uniform(-spread, spread, size=(J, 2))
    B = rng.normal(size=(J, 2, 2)) * 0.4
    covs = B @ np.swapaxes(B, 1, 2) + 0.02 * np.eye(2)
    lw = np.log(rng.uniform(0.05, 1, size=J))
    x_true = rng.multivariate_normal(x_pred, P_pred)
    z = [h(x_true, m)[0] + rng.normal(size=2) * np.sqrt(np.diag(R)) for m in means if rng.random() < 0.8]
    z += [[rng.uniform(5, 100), rng.uniform(-1.5, 1.5)] for _ in range(n_clutter)]
    z = np.array(z).reshape(-1, 2)
    z = z[rng.permutation(len(z))]
    p_d = np.full(J, 0.9)
    return x_pred, P_pred, means, covs, lw, p_d, z


@pytest.mark.parametrize("seed", range(6))
def test_cost_matrix_against_loops(seed):
    x, P, means, covs, lw, p_d, z = scene(seed, spread=3.0 if seed % 2 else 30.0)
    p_d[0] = 0.0
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    J, n = len(means), len(z)
    assert L.shape == (J, n + J)
    for i in range(J):
        zh, Hx, Hm = h(x, means[i])
        S = Hm @ covs[i] @ Hm.T + Hx @ P @ Hx.T + R
        for j in range(n + J):
            if j < n:
                nu = z[j] - zh
                nu[1] = wrap(nu[1])
                d = nu @ np.linalg.solve(S, nu)
                if d < 41.4465 and p_d[i] > 0:
                    want = math.log(p_d[i]) + lw[i] - math.log(LAMBDA_C) + multivariate_normal(zh, S).logpdf(zh + nu)
                else:
                    want = -math.inf
            elif j == n + i:
                want = math.log(1 - p_d[i]) + lw[i]
            else:
                want = -math.inf
            assert L[i, j] == pytest.approx(want, abs=1e-9), (i, j)


def brute_hypotheses(L, n):
    J = L.shape[0]
    out = []
    for cols in itertools.permutations(range(n + J), J):
        v = sum(L[i, c] for i, c in enumerate(cols))
        if v > -math.inf:
            out.append((v, tuple(c if c < n else -1 for c in cols)))
    out.sort(key=lambda t: -t[0])
    return out


@pytest.mark.parametrize("seed", range(6))
def test_rank_hypotheses_against_brute_force(seed):
    x, P, means, covs, lw, p_d, z = scene(seed, J=4, n_clutter=1, spread=2.0 if seed % 2 else 20.0)
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C, gate=200.0)
    ref = brute_hypotheses(L, len(z))
    assoc, lg = rank_hypotheses(L, len(z), 1000, None)
    assert assoc.shape == (len(ref), len(means))
    np.testing.assert_allclose(lg, [r[0] for r in ref], atol=1e-8)
    assert {tuple(a) for a in assoc.tolist()} == {r[1] for r in ref}
    # with the stop rule: log gamma_t - log gamma_1 >= log 1e-3
    assoc3, lg3 = rank_hypotheses(L, len(z), 50, math.log(1e-3))
    want = [r[0] for r in ref if r[0] - ref[0][0] >= math.log(1e-3)][:50]
    np.testing.assert_allclose(lg3, want, atol=1e-8)


def test_rank_hypotheses_nothing_gated():
    L = np.full((2, 3 + 2), -np.inf)
    L[0, 3], L[1, 4] = -1.0, -2.0
    assoc, lg = rank_hypotheses(L, 3, 50, math.log(1e-3))
    assert assoc.tolist() == [[-1, -1]] and lg.tolist() == [-3.0]
    L[1, 4] = -np.inf  # a component that must be detected but is gated to nothing: no hypothesis
    assert rank_hypotheses(L, 3, 50, None)[0].shape == (0, 2)


def batch_iekf(x_pred, P, means, covs, z, a, iterations):
    """Joint (stacked) iterated EKF: x_l = x_pred + K (z - h(xbar) - H (x_pred - xbar)), relinearised at x_{l-1}."""
    xbar, Pbar = x_pred.copy(), P.copy()
    iterates = [(xbar, Pbar)]
    idx = [i for i in range(len(means)) if a[i] >= 0]
    for _ in range(iterations):
        res, Hs, Rs = [], [], []
        for i in idx:
            zh, Hx, Hm = h(xbar, means[i])
            nu = z[a[i]] - zh
            nu[1] = wrap(nu[1])
            res.append(nu - Hx @ (x_pred - xbar))
            Hs.append(Hx)
            Rs.append(Hm @ covs[i] @ Hm.T + R)
        if not idx:
            iterates.append((x_pred.copy(), P.copy()))
            xbar, Pbar = iterates[-1]
            continue
        H = np.vstack(Hs)
        Rn = np.zeros((2 * len(idx), 2 * len(idx)))
        for k, Rk in enumerate(Rs):
            Rn[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = Rk
        S = H @ P @ H.T + Rn
        K = P @ H.T @ np.linalg.inv(S)
        xbar = x_pred + K @ np.concatenate(res)
        Pbar = P - K @ S @ K.T
        iterates.append((xbar, Pbar))
    return iterates


@pytest.mark.parametrize("seed", range(5))
def test_ipl_one_iteration_equals_joint_ekf(seed):
    """One partitioned iteration (every Jacobian at x_pred) equals the joint batch Kalman update."""
    x, P, means, covs, lw, p_d, z = scene(seed)
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assoc, _ = rank_hypotheses(L, len(z), 5, None)
    assert (assoc >= 0).sum() > 0
    mu, Sig, n_iter = ipl_moments(x, P, means, covs, z, assoc, R, iterations=1, tol=0.0)
    for t, a in enumerate(assoc):
        xb, Pb = batch_iekf(x, P, means, covs, z, a, 1)[-1]
        np.testing.assert_allclose(mu[t], xb, atol=1e-10, rtol=0)
        np.testing.assert_allclose(Sig[t], Pb, atol=1e-10, rtol=0)
    assert n_iter.tolist() == (assoc >= 0).any(axis=1).astype(int).tolist()  # an empty hypothesis: 0 iterations


def _kl_stop(iterates, tol, margin=1e-9):
    """The iteration at which the KL rule stops on a sequence of iterates (the last if never), or None where some
    KL up to that point lies within ``margin`` of ``tol``: there two correct computations may stop differently."""
    for l in range(1, len(iterates)):
        kl = gaussian_kl(iterates[l][0][None], iterates[l][1][None], iterates[l - 1][0][None],
                         iterates[l - 1][1][None])[0]
        if abs(kl - tol) < margin:
            return None
        if kl < tol:
            return l
    return len(iterates) - 1


@pytest.mark.parametrize("seed", range(5))
def test_ipl_iterations_equal_batch_iekf_and_kl_rule(seed):
    x, P, means, covs, lw, p_d, z = scene(seed)
    P = P * 25.0  # a wide prior makes relinearisation matter
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assoc, _ = rank_hypotheses(L, len(z), 4, None)
    mu, Sig, n_iter = ipl_moments(x, P, means, covs, z, assoc, R, iterations=5, tol=0.0)  # tol 0: no KL test
    for t, a in enumerate(assoc):
        xb, Pb = batch_iekf(x, P, means, covs, z, a, 5)[-1]
        np.testing.assert_allclose(mu[t], xb, atol=1e-8, rtol=0)
        np.testing.assert_allclose(Sig[t], Pb, atol=1e-10, rtol=0)
    assert n_iter.tolist() == [5 if (a >= 0).any() else 0 for a in assoc]
    # KL stopping rule: stop at the first l with KL(iterate_l || iterate_{l-1}) < tol, keeping iterate_l
    tol = 1e-3
    mu, Sig, n_iter = ipl_moments(x, P, means, covs, z, assoc, R, iterations=5, tol=tol)
    checked = 0
    for t, a in enumerate(assoc):
        its = batch_iekf(x, P, means, covs, z, a, 5)
        stop = _kl_stop(its, tol) if (a >= 0).any() else 0
        if stop is None:  # a KL within rounding of tol: either count is right
            continue
        assert n_iter[t] == stop
        np.testing.assert_allclose(mu[t], its[stop][0], atol=1e-8)
        checked += 1
    assert checked >= len(assoc) - 1  # the margin leaves out at most a rare coincidence, not the test


def test_ipl_edge_cases():
    x, P, means, covs, lw, p_d, z = scene(0)
    # no assigned component: nothing to linearise, the prior with no iteration
    mu, Sig, n = ipl_moments(x, P, means, covs, z, np.full((1, len(means)), -1), R)
    np.testing.assert_array_equal(mu[0], x)
    np.testing.assert_array_equal(Sig[0], P)
    assert n.tolist() == [0]
    # L = 0: the prior
    a = np.array([[0, -1, -1, -1]])
    mu, Sig, n = ipl_moments(x, P, means, covs, z, a, R, iterations=0)
    np.testing.assert_array_equal(mu[0], x)
    assert n.tolist() == [0]
    # a singular prior (P = 0, the first step): the Cholesky of the iterate fails, the previous (prior) is kept
    mu, Sig, n = ipl_moments(x, np.zeros((3, 3)), means, covs, z, a, R)
    np.testing.assert_array_equal(mu[0], x)
    assert n.tolist() == [0] and not Sig.any()
    # no hypotheses at all
    mu, Sig, n = ipl_moments(x, P, means, covs, z, np.empty((0, 4), np.int64), R)
    assert mu.shape == (0, 3) and Sig.shape == (0, 3, 3)


def test_mixture_weights_against_loops():
    x, P, means, covs, lw, p_d, z = scene(3)
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assoc, _ = rank_hypotheses(L, len(z), 6, None)
    mu, Sig, _ = ipl_moments(x, P, means, covs, z, assoc, R)
    got = mixture_log_weights(mu, Sig, means, covs, lw, p_d, z, assoc, R, LAMBDA_C)
    for t, a in enumerate(assoc):
        want = 0.0
        for i in range(len(means)):
            if a[i] < 0:
                want += math.log(1 - p_d[i]) + lw[i]
            else:
                zh, Hx, Hm = h(mu[t], means[i])
                S = Hx @ Sig[t] @ Hx.T + Hm @ covs[i] @ Hm.T + R
                nu = z[a[i]] - zh
                nu[1] = wrap(nu[1])
                want += math.log(p_d[i]) + lw[i] - math.log(LAMBDA_C) + multivariate_normal(np.zeros(2), S).logpdf(nu)
        assert got[t] == pytest.approx(want, abs=1e-9)


def test_importance_density_appends_all_missed():
    x, P, means, covs, lw, p_d, z = scene(1)
    dens = importance_density(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assert (dens.assoc[-1] == -1).all()
    np.testing.assert_array_equal(dens.mu[-1], x)
    np.testing.assert_array_equal(dens.Sigma[-1], P)
    assert np.exp(dens.log_weights).sum() == pytest.approx(1.0)
    # the appended weight is sum_i log(1 - p_D) + eta_i before normalisation
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assoc, _ = rank_hypotheses(L, len(z), 50, math.log(1e-3))
    mu, Sig, _ = ipl_moments(x, P, means, covs, z, assoc, R)
    raw = mixture_log_weights(mu, Sig, means, covs, lw, p_d, z, assoc, R, LAMBDA_C)
    raw = np.append(raw, np.sum(np.log(1 - p_d) + lw))
    np.testing.assert_allclose(dens.log_weights, raw - np.logaddexp.reduce(raw), atol=1e-12)
    # Gamma = 0: the motion model only
    d0 = importance_density(x, P, means, covs, lw, p_d, z, R, LAMBDA_C, max_hypotheses=0)
    assert d0.mu.shape == (1, 3) and d0.log_weights.tolist() == [0.0]


def test_gaussian_helpers():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(4, 3, 3))
    S = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3)
    mu = rng.normal(size=(4, 3))
    x = rng.normal(size=3)
    want = [multivariate_normal(mu[t], S[t]).logpdf(x) for t in range(4)]
    np.testing.assert_allclose(gaussian_logpdf(x, mu, S), want, rtol=1e-12)
    S_bad = S.copy()
    S_bad[2] = -np.eye(3)
    got = gaussian_logpdf(x, mu, S_bad)
    assert got[2] == -np.inf and np.allclose(got[[0, 1, 3]], np.array(want)[[0, 1, 3]])
    np.testing.assert_allclose(gaussian_kl(mu, S, mu, S), 0.0, atol=1e-12)
    # KL against a Monte Carlo estimate
    xs = rng.multivariate_normal(mu[0], S[0], size=200_000)
    mc = np.mean(multivariate_normal(mu[0], S[0]).logpdf(xs) - multivariate_normal(mu[1], S[1]).logpdf(xs))
    assert gaussian_kl(mu[:1], S[:1], mu[1:2], S[1:2])[0] == pytest.approx(mc, rel=0.02)


def test_sampling_statistics_and_correction():
    """Samples follow the mixture; the correction is log prior - log mixture density at the sample."""
    rng = np.random.default_rng(11)
    mu = np.array([[0.0, 0.0, 0.0], [3.0, -1.0, 0.2]])
    Sig = np.array([np.diag([1.0, 0.5, 0.01]), np.diag([0.3, 0.3, 0.02])])
    w = np.array([0.3, 0.7])
    x_pred, P_pred = np.array([1.5, -0.5, 0.1]), np.diag([0.5, 0.5, 0.01])
    dens = ImportanceDensity(mu, Sig, np.log(w), np.full((2, 1), -1), np.zeros(2, int), x_pred, P_pred)
    xs, ts, cs = [], [], []
    for _ in range(20000):
        x, t, corr = sample_importance(dens, rng)
        xs.append(x)
        ts.append(t)
        cs.append(corr)
    xs, ts, cs = np.array(xs), np.array(ts), np.array(cs)
    assert abs(np.mean(ts == 1) - 0.7) < 4 * math.sqrt(0.21 / 20000)
    mean = w @ mu
    cov = sum(w[t] * (Sig[t] + np.outer(mu[t] - mean, mu[t] - mean)) for t in range(2))
    assert np.all(np.abs(xs.mean(axis=0) - mean) < 4 * np.sqrt(np.diag(cov) / 20000))
    np.testing.assert_allclose(np.cov(xs.T), cov, atol=0.05)
    mix = np.logaddexp(*(np.log(w[t]) + multivariate_normal(mu[t], Sig[t]).logpdf(x) for t in range(2)))
    assert corr == pytest.approx(multivariate_normal(x_pred, P_pred).logpdf(x) - mix, abs=1e-10)
    # the weights exp(corr) = prior / q make E_q[exp(corr) f(x)] = E_prior[f(x)]
    wts = np.exp(cs)
    assert wts.mean() == pytest.approx(1.0, abs=0.05)
    np.testing.assert_allclose((wts[:, None] * xs).sum(0) / wts.sum(), x_pred, atol=0.05)


def test_sampling_singular_component_keeps_predicted_mean():
    rng = np.random.default_rng(0)
    x_pred = np.array([1.0, 2.0, 0.3])
    dens = ImportanceDensity(x_pred[None] + 1.0, np.zeros((1, 3, 3)), np.zeros(1), np.full((1, 1), -1), np.zeros(1, int), x_pred, np.zeros((3, 3)))
    x, t, corr = sample_importance(dens, rng)
    np.testing.assert_array_equal(x, x_pred)
    assert t == 0 and corr == 0.0


@pytest.mark.parametrize("seed", range(6))
def test_ipl_joint_form_equals_partitioned(seed):
    """The stacked (joint) iteration gives the partitioned result, hypotheses with missed components included."""
    x, P, means, covs, lw, p_d, z = scene(seed, J=6, n_clutter=3, spread=3.0 if seed % 2 else 30.0)
    P = P * (1 + 20 * (seed % 3))
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assoc, _ = rank_hypotheses(L, len(z), 8, None)
    partial = assoc[0].copy()
    partial[::2] = -1
    assoc = np.vstack([assoc, partial, np.full_like(partial, -1)])  # some and all components missed
    for iters, tol in ((1, 0.0), (5, 0.0), (5, 1e-3)):
        a = ipl_moments(x, P, means, covs, z, assoc, R, iters, tol, joint=False)
        b = ipl_moments(x, P, means, covs, z, assoc, R, iters, tol, joint=True)
        # the moments must agree (rounding apart); a count at tol > 0 hangs on a KL near tol, so only the
        # structural counts are compared: no KL test at tol 0, and 0 iterations for the all-missed hypothesis
        np.testing.assert_allclose(a[0], b[0], atol=1e-10, rtol=0)
        np.testing.assert_allclose(a[1], b[1], atol=1e-10, rtol=0)
        assert a[2][-1] == b[2][-1] == 0
        if tol == 0.0:
            np.testing.assert_array_equal(a[2], b[2])


@pytest.mark.parametrize("joint", [False, True])
@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_ipl_all_missed_hypothesis_is_the_prior_at_once(joint, kernels):
    """Nothing assigned: nothing to linearise. Every path returns the prior itself with 0 iterations, whatever
    the tolerance (at tol 0 the KL of the prior against itself is a rounding residue of either sign, which once
    decided between 1 and 5 iterations by the CPU's BLAS kernel)."""
    if kernels == "numba":
        pytest.importorskip("numba")
    ipl = load_kernels(kernels).ipl_moments
    x, P, means, covs, lw, p_d, z = scene(0)
    assoc = np.vstack([np.arange(len(means)) % len(z), np.full(len(means), -1)])
    for tol in (0.0, 1e-3):
        mu, Sig, n_iter = ipl(x, P, means, covs, z, assoc, R, 5, tol, joint=joint)
        np.testing.assert_array_equal(mu[1], x)
        np.testing.assert_array_equal(Sig[1], P)
        assert n_iter[1] == 0 and n_iter[0] >= 1


@pytest.mark.parametrize("tol", [1e-13, -1e-3, 5e-300])
def test_ipl_refuses_a_tolerance_that_reads_rounding(tol):
    x, P, means, covs, lw, p_d, z = scene(0)
    with pytest.raises(ValueError, match="tol must be 0"):
        ipl_moments(x, P, means, covs, z, np.full((1, len(means)), -1), R, 5, tol)
    pytest.importorskip("numba")
    with pytest.raises(ValueError, match="tol must be 0"):
        load_kernels("numba").ipl_moments(x, P, means, covs, z, np.full((1, len(means)), -1), R, 5, tol)
