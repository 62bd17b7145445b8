"""The compiled PHD-SLAM kernels (agents.phd.kernels) against the numpy reference: each step on random scenes, and
whole filters on the synthetic world.

Tolerances: the kernels sum in their own order where numpy hands products to BLAS, so the two agree to rounding,
not bit for bit (1e-15 relative a step). Single steps are compared at 1e-10 to 1e-12 absolute on quantities of
order 1-100; whole runs at 1e-8 over 300 steps, where the rounding differences of each step propagate through the
next (measured: below 1e-10). Counts that hang on a KL divergence close to the tolerance are compared only where
they are structural (no KL test at tol 0; 0 iterations for a hypothesis that assigns nothing), since two correct
computations may round such a KL to either side.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("numba")

from agents.phd import kernels
from agents.phd.filter import PhdSettings, PhdSlam
from agents.phd.gmphd import GaussianMixtureMap
from agents.phd.kernels.small import cholesky3, is_pd3, kl3, logpdf3, wrap
from agents.phd.proposal import gaussian_kl, gaussian_logpdf
from slam_gym.models import velocity_motion, wrap_angle
from test_phd_proposal import LAMBDA_C, R, scene

NP = kernels.load("numpy")
NB = kernels.load("numba")


def spd(rng, scale=(1.0, 1.0, 0.02)):
    A = rng.normal(size=(3, 3)) * np.array(scale)[:, None]
    return A @ A.T + np.diag([0.05, 0.05, 1e-4])


def test_load_rules():
    assert NB.name == "numba" and NP.name == "numpy"
    assert kernels.load() is NB  # auto: numba where it imports
    assert PhdSlam()._k is NB
    assert set(kernels.STEPS) <= set(vars(NB)) and set(kernels.STEPS) <= set(vars(NP))
    for bad in ("fast", None, 1):
        with pytest.raises(ValueError, match="kernels must be one of"):
            kernels.load(bad)
    with pytest.raises(ValueError, match="kernels must be one of"):
        PhdSlam(kernels="fortran")


@pytest.mark.parametrize("seed", range(5))
def test_small_closed_forms_match_numpy(seed):
    rng = np.random.default_rng(seed)
    S0, S1 = spd(rng), spd(rng)
    mu0, mu1, x = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    L = np.empty((3, 3))
    assert cholesky3(S0, L) and is_pd3(S0)
    np.testing.assert_allclose(L, np.linalg.cholesky(S0), rtol=1e-12, atol=1e-15)
    assert math.isclose(logpdf3(x, mu0, L), gaussian_logpdf(x, mu0[None], S0[None])[0], rel_tol=1e-12)
    assert math.isclose(kl3(mu0, S0, mu1, S1), gaussian_kl(mu0[None], S0[None], mu1[None], S1[None])[0],
                        rel_tol=1e-10)


def test_cholesky_refuses_what_lapack_refuses():
    L = np.empty((3, 3))
    for bad in (np.diag([1.0, -1.0, 1.0]), np.diag([1.0, 1.0, 0.0]), np.zeros((3, 3)), -np.eye(3)):
        assert not cholesky3(bad, L) and not is_pd3(bad)
        with pytest.raises(np.linalg.LinAlgError):
            np.linalg.cholesky(bad)
    assert not cholesky3(np.full((3, 3), np.nan), L)  # LAPACK returns NaN factors here; the kernel refuses
    A = spd(np.random.default_rng(9))  # only the lower triangle is read, as by np.linalg.cholesky
    assert cholesky3(np.tril(A) + np.triu(np.full((3, 3), 7.0), 1), L)
    np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=1e-12)


def test_wrap_is_wrap_angle():
    a = np.concatenate([np.linspace(-20, 20, 4001), [-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.0, -0.0]])
    np.testing.assert_array_equal([wrap(v) for v in a.tolist()], wrap_angle(a))


def _hypotheses(seed, count):
    x, P, means, covs, lw, p_d, z = scene(seed, J=6, n_clutter=3, spread=3.0 if seed % 2 else 30.0)
    P = P * (1 + 20 * (seed % 3))
    p_d[1] = 0.0  # a component outside the field of view
    L = NP.association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    assoc, _ = NP.rank_hypotheses(L, len(z), count, None)
    partial = assoc[0].copy()
    partial[::2] = -1
    extra = [partial, np.full_like(partial, -1)] if count >= 3 else []  # some, and all, components missed
    return x, P, means, covs, lw, p_d, z, np.vstack([assoc[: count - len(extra)], *extra]), L


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("count", [1, 3, 16, 40])
def test_proposal_kernels_equal_numpy(seed, count):
    """Cost matrix, ranking, IPL moments (iterations kept) and eq. (44) weights."""
    x, P, means, covs, lw, p_d, z, assoc, L = _hypotheses(seed, count)
    Lk = NB.association_log_likelihoods(x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
    np.testing.assert_array_equal(np.isfinite(Lk), np.isfinite(L))
    np.testing.assert_allclose(Lk[np.isfinite(L)], L[np.isfinite(L)], atol=1e-10, rtol=0)
    for ratio in (None, math.log(1e-3)):
        a_np, g_np = NP.rank_hypotheses(L, len(z), count, ratio)
        a_nb, g_nb = NB.rank_hypotheses(L, len(z), count, ratio)
        np.testing.assert_array_equal(a_nb, a_np)
        np.testing.assert_allclose(g_nb, g_np, atol=1e-10, rtol=0)
    for iters, tol in ((1, 0.0), (5, 0.0), (5, 1e-3)):
        ref = NP.ipl_moments(x, P, means, covs, z, assoc, R, iters, tol)
        got = NB.ipl_moments(x, P, means, covs, z, assoc, R, iters, tol)
        np.testing.assert_allclose(got[0], ref[0], atol=1e-10, rtol=0)
        np.testing.assert_allclose(got[1], ref[1], atol=1e-10, rtol=0)
        empty = ~(assoc >= 0).any(axis=1)
        assert (got[2][empty] == 0).all() and (ref[2][empty] == 0).all()
        if tol == 0.0:
            np.testing.assert_array_equal(got[2], ref[2])
        w_ref = NP.mixture_log_weights(ref[0], ref[1], means, covs, lw, p_d, z, assoc, R, LAMBDA_C)
        w_got = NB.mixture_log_weights(ref[0], ref[1], means, covs, lw, p_d, z, assoc, R, LAMBDA_C)
        np.testing.assert_allclose(w_got, w_ref, atol=1e-9, rtol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_importance_density_kernels_equal_numpy(seed):
    """The whole mixture (41), the all-missed component appended or not, and the degenerate all-zero weights."""
    from agents.phd.proposal import importance_density

    x, P, means, covs, lw, p_d, z = scene(seed)
    for append in (True, False):
        args = (x, P, means, covs, lw, p_d, z, R, LAMBDA_C)
        ref = importance_density(*args, max_hypotheses=8, min_log_ratio=None, append_all_missed=append)
        got = importance_density(*args, max_hypotheses=8, min_log_ratio=None, append_all_missed=append, kernels=NB)
        for f in ("mu", "Sigma", "log_weights"):
            np.testing.assert_allclose(getattr(got, f), getattr(ref, f), atol=1e-10, rtol=0)
        for f in ("assoc", "n_iter", "x_pred", "P_pred"):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f))
    none = np.full((4,), -np.inf)  # every weight zero: equal weights on both paths
    mu, Sig = np.zeros((3, 3)), np.tile(np.eye(3), (3, 1, 1))
    assoc, n_iter = np.full((3, 2), -1, dtype=np.int64), np.zeros(3, dtype=np.int64)
    for append in (True, False):
        a = NP.mixture_density(x, P, mu, Sig, none[:3], assoc, n_iter, none[:2], np.ones(2), append)
        b = NB.mixture_density(x, P, mu, Sig, none[:3], assoc, n_iter, none[:2], np.ones(2), append)
        np.testing.assert_allclose(b.log_weights, a.log_weights, rtol=1e-15)
        assert b.log_weights.size == (4 if append else 3)


def test_is_pd_kernel_equals_numpy():
    rng = np.random.default_rng(3)
    mats = [spd(rng) for _ in range(20)] + [np.diag([1.0, -1.0, 1.0]), np.zeros((3, 3)), np.full((3, 3), np.nan),
                                            np.diag([1.0, 1.0, np.inf]), np.diag([1e-18, 1.0, 1.0])]
    for M in mats:
        assert NB.is_pd(M) == NP.is_pd(M)
    assert sum(NB.is_pd(M) for M in mats) == 21


def test_ipl_component_at_the_pose_fails_like_numpy():
    """A component mean exactly at the pose: numpy's inf / nan fail the positive-definiteness check, and the
    kernel's the same way (the previous iterate, here the prior, is kept)."""
    x, P, means, covs, lw, p_d, z = scene(1)
    means = means.copy()
    means[0] = x[:2]
    assoc = np.array([[0, -1, -1, -1]])
    got = NB.ipl_moments(x, P, means, covs, z, assoc, R)
    with np.errstate(all="ignore"):
        ref = NP.ipl_moments(x, P, means, covs, z, assoc, R)
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
    assert got[2].tolist() == [0]


@pytest.mark.parametrize("seed", range(4))
def test_sampling_kernel_equals_numpy(seed):
    """Same generator state, same draws: pose, component and weight correction agree, and the generators end in
    the same state."""
    x, P, means, covs, lw, p_d, z = scene(seed)
    from agents.phd.proposal import importance_density

    for kern in (None, NB):
        dens = importance_density(x, P, means, covs, lw, p_d, z, R, LAMBDA_C, max_hypotheses=5, min_log_ratio=None,
                                  kernels=kern)
        assert dens.mu.shape[0] > 1
        for k in range(5):
            g_ref, g_got = np.random.default_rng([seed, k]), np.random.default_rng([seed, k])
            ref = NP.sample_importance(dens, g_ref)
            got = NB.sample_importance(dens, g_got)
            np.testing.assert_allclose(got[0], ref[0], atol=1e-12, rtol=0)
            assert got[1] == ref[1]
            assert math.isclose(got[2], ref[2], rel_tol=1e-10, abs_tol=1e-9)
            assert g_ref.random() == g_got.random()
    bad = dens.Sigma.copy()
    bad[:] = -np.eye(3)  # no component factorises: the pose is the prediction, no draw for it
    from dataclasses import replace

    degenerate = replace(dens, Sigma=bad)
    g_ref, g_got = np.random.default_rng(0), np.random.default_rng(0)
    ref, got = NP.sample_importance(degenerate, g_ref), NB.sample_importance(degenerate, g_got)
    np.testing.assert_array_equal(got[0], ref[0])
    assert got[1] == ref[1] and g_ref.random() == g_got.random()


@pytest.mark.parametrize("seed", range(3))
def test_velocity_prediction_kernel_equals_numpy(seed):
    """Straight, below the series threshold and turning; several controls a step."""
    s = PhdSettings()
    rng = np.random.default_rng(seed)
    for k in range(300):
        pose = rng.normal(size=3) * [10.0, 10.0, 3.0]
        A = rng.normal(size=(3, 3))
        P = A @ A.T * rng.uniform(0.0, 1.0)
        nc = int(rng.integers(1, 4))
        w = rng.normal(size=nc) * [0.5, 1e-4, 1.0][k % 3]
        if k % 5 == 0:
            w[:] = 0.0
        u = np.column_stack([rng.normal(size=nc) * 3.0, w])
        dt = rng.uniform(0.0, 0.5, size=nc)
        got = NB.predict_pose(pose, P, u, dt, s.Q_u, s.Q_n)
        ref = NP.predict_pose(pose, P, u, dt, s.Q_u, s.Q_n)
        np.testing.assert_allclose(got[0], ref[0], atol=1e-12, rtol=0)
        np.testing.assert_allclose(got[1], ref[1], atol=1e-12 * max(1.0, np.abs(ref[1]).max()), rtol=0)
        np.testing.assert_array_equal(got[1], got[1].T)
    other = NB.predict_pose(pose, P, u, dt, s.Q_u, s.Q_n, motion=lambda *a: velocity_motion(*a))
    np.testing.assert_allclose(other[1], ref[1], atol=1e-12 * max(1.0, np.abs(ref[1]).max()), rtol=0)
    x, Pn = NB.predict_pose(pose, P, np.empty((0, 2)), np.empty(0), s.Q_u, s.Q_n)  # no controls: nothing changes
    assert x is pose and Pn is P


def _random_map(rng, J, pose):
    ang = pose[2] + rng.uniform(-2.5, 2.5, J)
    r = rng.uniform(2.0, 180.0, J)
    means = pose[:2] + np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    means[: J // 4] = means[J // 4: 2 * (J // 4)] + rng.normal(size=(J // 4, 2)) * 0.3  # close pairs to merge
    B = rng.normal(size=(J, 2, 2)) * 0.5
    covs = B @ np.swapaxes(B, 1, 2) + 0.05 * np.eye(2)
    lw = np.log(rng.uniform(1e-8, 1.0, J))
    return GaussianMixtureMap(lw, means, covs, rng.random(J) < 0.8, np.arange(J, dtype=np.int64))


def _same_map(a, b, atol):
    np.testing.assert_array_equal(a.active, b.active)
    np.testing.assert_array_equal(a.ids, b.ids)
    for f in ("log_weights", "means", "covs"):
        x, y = getattr(a, f), getattr(b, f)
        np.testing.assert_array_equal(np.isfinite(x), np.isfinite(y))
        np.testing.assert_allclose(x[np.isfinite(x)], y[np.isfinite(y)], atol=atol, rtol=0)


@pytest.mark.parametrize("seed", range(8))
def test_map_kernels_equal_numpy(seed):
    """Births, detection probability, the GM-PHD update, pruning and merging, activity."""
    rng = np.random.default_rng(seed)
    s = PhdSettings()
    pose = rng.normal(size=3) * [10.0, 10.0, 3.0]
    gm = _random_map(rng, 40, pose)
    pd_ref = NP.detection_probability(pose, gm.means, s.p_detect, s.max_range, s.half_fov)
    np.testing.assert_array_equal(NB.detection_probability(pose, gm.means, s.p_detect, s.max_range, s.half_fov),
                                  pd_ref)
    # the linear model (Victoria Park's p_D (1 - r / r_max)): the same range, computed alike up to rounding
    lin_ref = NP.detection_probability(pose, gm.means, s.p_detect, s.max_range, s.half_fov, True)
    lin = NB.detection_probability(pose, gm.means, s.p_detect, s.max_range, s.half_fov, True)
    np.testing.assert_allclose(lin, lin_ref, rtol=1e-12, atol=1e-15)
    assert np.all(lin <= pd_ref) and np.array_equal(lin > 0, (pd_ref > 0) & (lin_ref > 0))
    true = gm.means[rng.random(40) < 0.5]
    d = true - pose[:2]
    z = np.column_stack([np.hypot(d[:, 0], d[:, 1]), wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])])
    z = np.vstack([z + rng.normal(size=z.shape) * [0.8, 0.005], [[50.0, 0.3], [120.0, -1.0]]])
    for zz in (z, np.empty((0, 2))):
        ref = NP.phd_update(gm, pose, zz, s.R, pd_ref, s.clutter_intensity, s.gate)
        got = NB.phd_update(gm, pose, zz, s.R, pd_ref, s.clutter_intensity, s.gate)
        _same_map(got.gm, ref.gm, 1e-10)
        assert math.isclose(got.log_likelihood, ref.log_likelihood, rel_tol=1e-12, abs_tol=1e-10)
        np.testing.assert_array_equal(got.unused, ref.unused)
        np.testing.assert_array_equal(got.active_index, ref.active_index)
        fin = np.isfinite(ref.log_assoc)
        np.testing.assert_array_equal(np.isfinite(got.log_assoc), fin)
        np.testing.assert_allclose(got.log_assoc[fin], ref.log_assoc[fin], atol=1e-10, rtol=0)
        np.testing.assert_allclose(got.log_clutter, ref.log_clutter, atol=1e-10, rtol=0)
    for merge in (0.0, s.merge_threshold, 1e4):
        _same_map(NB.prune_and_merge(ref.gm, math.log(1e-3), merge), NP.prune_and_merge(ref.gm, math.log(1e-3), merge),
                  1e-10)
    _same_map(NB.update_activity(gm, pose, 100.0, 1.0, math.log(1e-3)),
              NP.update_activity(gm, pose, 100.0, 1.0, math.log(1e-3)), 0.0)
    none_active = GaussianMixtureMap(gm.log_weights, gm.means, gm.covs, np.zeros(40, bool), gm.ids)
    assert NB.prune_and_merge(none_active, 0.0, 1.0) is none_active
    Rm = np.array([[0.64, 0.001], [0.002, 2.7e-5]])  # not symmetric: the products are taken as written
    for a, b in zip(NB.birth_components(pose, z, Rm, -3.0), NP.birth_components(pose, z, Rm, -3.0)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-12)


def _run(settings, kern, frames, start):
    f = PhdSlam(settings, kernels=kern)
    f.reset(start, np.random.default_rng(2))
    out = []
    for controls, dts, z in frames:
        o = f.step(controls, dts, z)
        out.append((f.poses, f.log_weights, f.maps, o))
    return out


@pytest.fixture(scope="module")
def synthetic_300():
    from slam_gym.reproduce.bench_phd import synthetic_frames

    frames, start, _ = synthetic_frames(300)
    return frames, start


@pytest.mark.parametrize("n_particles", [1, 10])
def test_whole_filter_kernels_equal_numpy_over_300_steps(synthetic_300, n_particles):
    """PHD-SLAM 3.0 on PhdSynthetic over 300 steps: poses and every map component within 1e-8, the particles' log
    weights within 1e-6; map sizes, activity, ids, associations, resampling and the heaviest particle identical.

    Why the weights get a wider tolerance: each step's weight correction evaluates log N(x; x_pred, P_pred) and the
    mixture at the sampled pose, under covariances whose smallest standard deviation is some 3e-5 (the heading
    variance of Q_n is 1e-18 rad^2, the lateral one 1e-9 m^2), so a pose that differs by rounding (1e-11 m after
    300 steps) moves a log weight by up to about 1e-8 in one step, and the differences add up over the steps
    (measured: 1.9e-8 at N = 10, as between the earlier float code and this one). 1e-6 keeps a factor of 50.
    """
    frames, start = synthetic_300
    s = PhdSettings(n_particles=n_particles)
    ref, got = _run(s, "numpy", frames, start), _run(s, "numba", frames, start)
    for (p0, w0, m0, o0), (p1, w1, m1, o1) in zip(ref, got):
        for k in ("association", "best_particle", "resampled", "map_ids", "component_ids", "born_ids"):
            assert np.array_equal(o0[k], o1[k]), k
        assert len(m0) == len(m1)
        for a, b in zip(m0, m1):
            _same_map(b, a, 1e-8)
        np.testing.assert_allclose(p1, p0, atol=1e-8, rtol=0)
        np.testing.assert_allclose(w1, w0, atol=1e-6, rtol=0)
