"""The Python-float closed forms on 3x3 / 2x2 matrices against numpy and scipy, and the float paths of the proposal
against their vectorised twins (the filter takes the float path for a few hypotheses, numpy for many)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

import agents.phd.proposal as proposal
from agents.phd import _numerics
from agents.phd._small import cholesky3, det3, is_pd3, kl3, logpdf3, lower3, sym3, wrap
from agents.phd.proposal import (
    association_log_likelihoods,
    gaussian_kl,
    gaussian_logpdf,
    importance_density,
    ipl_moments,
    mixture_log_weights,
    rank_hypotheses,
    sample_importance,
)
from slam_gym.models import wrap_angle
from test_phd_proposal import LAMBDA_C, R, scene


def spd(rng, scale=(1.0, 1.0, 0.02)):
    A = rng.normal(size=(3, 3)) * np.array(scale)[:, None]
    return A @ A.T + np.diag([0.05, 0.05, 1e-4])


@pytest.mark.parametrize("seed", range(5))
def test_small_helpers_match_numpy(seed):
    rng = np.random.default_rng(seed)
    S0, S1 = spd(rng), spd(rng)
    mu0, mu1, x = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    L = cholesky3(sym3(S0))
    Lref = np.linalg.cholesky(S0)
    np.testing.assert_allclose([L[0], L[1], L[2], L[3], L[4], L[5]], Lref[np.tril_indices(3)][[0, 1, 2, 3, 4, 5]],
                               rtol=1e-12)
    assert math.isclose(det3(sym3(S0)), np.linalg.det(S0), rel_tol=1e-12)
    lp = logpdf3(x.tolist(), mu0.tolist(), L)
    assert math.isclose(lp, gaussian_logpdf(x, mu0[None], S0[None])[0], rel_tol=1e-12)  # the numpy path it replaces
    assert math.isclose(lp, multivariate_normal(mu0, S0).logpdf(x), rel_tol=1e-9)  # scipy, by eigendecomposition
    kl = kl3(mu0.tolist(), sym3(S0), mu1.tolist(), sym3(S1))
    assert math.isclose(kl, gaussian_kl(mu0[None], S0[None], mu1[None], S1[None])[0], rel_tol=1e-10)
    assert is_pd3(sym3(S0))


def test_small_helpers_refuse_what_lapack_refuses():
    for bad in (np.diag([1.0, -1.0, 1.0]), np.diag([1.0, 1.0, 0.0]), np.zeros((3, 3)), -np.eye(3)):
        assert cholesky3(lower3(bad)) is None and not is_pd3(sym3(bad))
        with pytest.raises(np.linalg.LinAlgError):
            np.linalg.cholesky(bad)
    nan = np.full((3, 3), np.nan)  # LAPACK returns NaN factors without an error; the helpers refuse
    assert cholesky3(lower3(nan)) is None and not is_pd3(sym3(nan))
    # only the lower triangle is read, as by np.linalg.cholesky
    A = spd(np.random.default_rng(9))
    A_upper_garbage = np.tril(A) + np.triu(np.full((3, 3), 7.0), 1)
    Lref = np.linalg.cholesky(A_upper_garbage)
    np.testing.assert_allclose(cholesky3(lower3(A_upper_garbage)), Lref[np.tril_indices(3)], rtol=1e-12)


def test_wrap_is_wrap_angle():
    a = np.concatenate([np.linspace(-20, 20, 4001), [-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.0, -0.0]])
    np.testing.assert_array_equal([wrap(v) for v in a.tolist()], wrap_angle(a))


@pytest.mark.parametrize("n", [1, 2, 5, 16, 17, 40])
def test_logsumexp_small_and_large_paths(n):
    rng = np.random.default_rng(n)
    a = rng.normal(size=n) * 50
    a[::3] = -np.inf
    a[-1] = 3.0
    assert math.isclose(float(_numerics.logsumexp(a)), logsumexp(a), rel_tol=1e-13)
    assert float(_numerics.logsumexp(np.full(n, -np.inf))) == -np.inf
    assert float(_numerics.logsumexp(np.array([np.inf, 1.0]))) == np.inf


def _hypotheses(seed, count):
    x, P, means, covs, lw, p_d, z = scene(seed, J=6, n_clutter=3, spread=3.0 if seed % 2 else 30.0)
    P = P * (1 + 20 * (seed % 3))
    L = association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assoc, _ = rank_hypotheses(L, len(z), count, None)
    partial = assoc[0].copy()
    partial[::2] = -1
    # the best ones, then (from three on) one with some and one with all components missed
    extra = [partial, np.full_like(partial, -1)] if count >= 3 else []
    assoc = np.vstack([assoc[: count - len(extra)], *extra])
    return x, P, means, covs, lw, p_d, z, assoc


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("count", [1, 3, 6, 16])
def test_float_ipl_and_weights_equal_vectorised(seed, count, monkeypatch):
    """The per-hypothesis float loop gives the vectorised result (moments, iterations kept, eq. 44 weights)."""
    x, P, means, covs, lw, p_d, z, assoc = _hypotheses(seed, count)
    assert assoc.shape[0] <= proposal.IPL_SCALAR_MAX_HYPOTHESES
    for iters, tol in ((1, 0.0), (5, 0.0), (5, 1e-3)):
        fast = ipl_moments(x, P, means, covs, z, assoc, R, iters, tol)
        w_fast = mixture_log_weights(fast[0], fast[1], means, covs, lw, p_d, z, assoc, R, LAMBDA_C)
        with monkeypatch.context() as m:
            m.setattr(proposal, "IPL_SCALAR_MAX_HYPOTHESES", 0)  # force the vectorised code
            slow = ipl_moments(x, P, means, covs, z, assoc, R, iters, tol)
            w_slow = mixture_log_weights(fast[0], fast[1], means, covs, lw, p_d, z, assoc, R, LAMBDA_C)
        # the moments and weights must agree (rounding apart); of the counts only the structural ones are
        # compared (no KL test at tol 0; 0 iterations for a hypothesis that assigns nothing): at tol > 0 a count
        # hangs on a KL near tol, which two correct computations may round to either side
        np.testing.assert_allclose(fast[0], slow[0], atol=1e-10, rtol=0)
        np.testing.assert_allclose(fast[1], slow[1], atol=1e-10, rtol=0)
        empty = ~(assoc >= 0).any(axis=1)
        assert (fast[2][empty] == 0).all() and (slow[2][empty] == 0).all()
        if tol == 0.0:
            np.testing.assert_array_equal(fast[2], slow[2])
        np.testing.assert_allclose(w_fast, w_slow, atol=1e-9, rtol=1e-12)


def test_float_ipl_component_at_the_pose_fails_like_numpy(monkeypatch):
    """A component mean exactly at the pose: numpy's inf / nan fail the Cholesky check; the float loop's division by
    zero ends the iteration the same way (the previous iterate, here the prior, is kept)."""
    x, P, means, covs, lw, p_d, z = scene(1)
    means = means.copy()
    means[0] = x[:2]
    assoc = np.array([[0, -1, -1, -1]])
    fast = ipl_moments(x, P, means, covs, z, assoc, R)
    with monkeypatch.context() as m, np.errstate(all="ignore"):
        m.setattr(proposal, "IPL_SCALAR_MAX_HYPOTHESES", 0)
        slow = ipl_moments(x, P, means, covs, z, assoc, R)
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a, b)
    assert fast[2].tolist() == [0]


@pytest.mark.parametrize("seed", range(4))
def test_float_sampling_equals_batched(seed, monkeypatch):
    """Same generator state, same draw: pose, component and weight correction of both paths agree."""
    x, P, means, covs, lw, p_d, z = scene(seed)
    dens = importance_density(x, P, means, covs, lw, p_d, z, R, LAMBDA_C, max_hypotheses=5, min_log_ratio=None)
    assert 1 < dens.mu.shape[0] <= proposal.SAMPLE_SCALAR_MAX_COMPONENTS
    for k in range(5):
        fast = sample_importance(dens, np.random.default_rng([seed, k]))
        with monkeypatch.context() as m:
            m.setattr(proposal, "SAMPLE_SCALAR_MAX_COMPONENTS", 0)
            slow = sample_importance(dens, np.random.default_rng([seed, k]))
        np.testing.assert_allclose(fast[0], slow[0], atol=1e-12, rtol=0)
        assert fast[1] == slow[1]
        assert math.isclose(fast[2], slow[2], rel_tol=1e-10, abs_tol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_float_velocity_prediction_equals_general_path(seed):
    """predict_pose with the default velocity model (float path) against the same model through the general path
    (any motion callable other than velocity_motion itself takes it), straight and turning, several controls."""
    from agents.phd.filter import PhdSettings, predict_pose
    from slam_gym.models import velocity_motion

    s = PhdSettings()
    rng = np.random.default_rng(seed)
    for k in range(300):
        pose = rng.normal(size=3) * [10.0, 10.0, 3.0]
        A = rng.normal(size=(3, 3))
        P = A @ A.T * rng.uniform(0.0, 1.0)
        nc = int(rng.integers(1, 4))
        w = rng.normal(size=nc) * [0.5, 1e-4, 1.0][k % 3]  # turning, below the series threshold, fast
        if k % 5 == 0:
            w[:] = 0.0
        u = np.column_stack([rng.normal(size=nc) * 3.0, w])
        dt = rng.uniform(0.0, 0.5, size=nc)
        fast = predict_pose(pose, P, u, dt, s.Q_u, s.Q_n)
        general = predict_pose(pose, P, u, dt, s.Q_u, s.Q_n, motion=lambda *a: velocity_motion(*a))
        np.testing.assert_allclose(fast[0], general[0], atol=1e-12, rtol=0)
        np.testing.assert_allclose(fast[1], general[1], atol=1e-12 * max(1.0, np.abs(general[1]).max()), rtol=0)
        np.testing.assert_array_equal(fast[1], fast[1].T)
    # no controls: nothing changes (the same objects back)
    x, Pn = predict_pose(pose, P, np.empty((0, 2)), np.empty(0), s.Q_u, s.Q_n)
    assert x is pose and Pn is P


def test_float_births_equal_numpy(monkeypatch):
    import agents.phd.gmphd as gmphd

    rng = np.random.default_rng(4)
    Rm = np.array([[0.64, 0.001], [0.002, 2.7e-5]])  # not symmetric: the products are taken as written
    for _ in range(50):
        pose = rng.normal(size=3) * [10.0, 10.0, 3.0]
        z = np.column_stack([rng.uniform(1.0, 150.0, 5), rng.uniform(-1.6, 1.6, 5)])
        fast = gmphd.birth_components(pose, z, Rm, -3.0)
        with monkeypatch.context() as m:
            m.setattr(gmphd, "_BIRTH_FLOAT_MAX", 0)
            slow = gmphd.birth_components(pose, z, Rm, -3.0)
        for a, b in zip(fast, slow):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-12)
