"""The oracle RBPF (FastSLAM 2.0 with known associations and the IPL proposal): one step against dense formulas,
the synthetic world run directly, resampling, input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from agents.phd.filter import PhdSettings
from agents.phd.oracle import OracleRbpf, _Landmarks
from agents.phd.proposal import ipl_moments
from slam_gym.models import range_bearing, velocity_motion, wrap_angle

from phd_synthetic_world import WORLD_FILE, generate, load_world


def test_one_step_against_dense_formulas():
    s = PhdSettings()
    f = OracleRbpf(s)
    f.reset(np.array([0.0, 0.0, 0.1]), np.random.default_rng(4))
    p = f._particles[0]
    p.lm = _Landmarks(
        np.array([2, 7]),
        np.array([[40.0, 10.0], [30.0, -20.0]]),
        np.array([[[2.0, 0.3], [0.3, 1.0]], [[1.5, -0.2], [-0.2, 0.8]]]),
    )
    u, dt = np.array([1.0, 0.01]), 1.0
    x_true = velocity_motion(p.pose, u, dt)[0]
    rng = np.random.default_rng(0)
    z_lm = range_bearing(x_true, np.array([[40.0, 10.0], [30.0, -20.0], [60.0, 5.0]]))[0]
    z_lm += rng.normal(0.0, [0.8, 0.005], z_lm.shape)
    z = np.vstack([z_lm[[1]], [[80.0, 0.3]], z_lm[[0, 2]]])  # landmark 7, clutter, landmark 2, new landmark 11
    labels = np.array([7, -1, 2, 11])
    lm_before = p.lm
    inc = f._step_particle(p, u[None], np.array([dt]), z, np.array([2, 7, 11]), np.array([2, 0, 3]))

    # prior: P = F_x Q_n F_x^T + F_u Q_u F_u^T from a zero covariance
    x_pred, F_x, F_u = velocity_motion(np.array([0.0, 0.0, 0.1]), u, dt)
    P_pred = F_x @ s.Q_n @ F_x.T + F_u @ s.Q_u @ F_u.T
    mu, Sig, _ = ipl_moments(x_pred, P_pred, lm_before.means, lm_before.covs, z[[2, 0]], np.array([[0, 1]]), s.R,
                             s.ipl_iterations, s.ipl_tolerance)
    x = p.pose
    want = multivariate_normal(x_pred, P_pred).logpdf(x) - multivariate_normal(mu[0], Sig[0]).logpdf(x)
    for k, j in enumerate([2, 0]):  # landmarks 2 and 7 with their measurements
        z_hat, _, H = range_bearing(x, lm_before.means[[k]])
        S = H[0] @ lm_before.covs[k] @ H[0].T + s.R
        nu = z[j] - z_hat[0]
        nu[1] = wrap_angle(nu[1])
        want += multivariate_normal(np.zeros(2), S).logpdf(nu)
        K = lm_before.covs[k] @ H[0].T @ np.linalg.inv(S)  # the standard form of the EKF update
        np.testing.assert_allclose(p.lm.means[k], lm_before.means[k] + K @ nu, rtol=0, atol=1e-10)
        np.testing.assert_allclose(p.lm.covs[k], (np.eye(2) - K @ H[0]) @ lm_before.covs[k], rtol=0, atol=1e-10)
    assert inc == pytest.approx(want, abs=1e-8)
    # the new landmark through the inverse model at the sampled pose; clutter ignored
    assert p.lm.ids.tolist() == [2, 7, 11]
    r, b = z[3]
    np.testing.assert_allclose(p.lm.means[2], x[:2] + r * np.array([math.cos(x[2] + b), math.sin(x[2] + b)]))
    assert np.all(p.cov == 0.0)
    assert labels.size == z.shape[0]


@pytest.fixture(scope="module")
def world(request):
    path = request.getfixturevalue("data_dir") / WORLD_FILE
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return load_world(path)


def _run(filt, world, frames, rng):
    filt.reset(world.x0, rng)
    err, outs = [], []
    for k, fr in enumerate(frames):
        controls = np.empty((0, 2)) if k == 0 else fr.odometry[None]
        out = filt.step(controls, np.ones(controls.shape[0]), fr.z, fr.origin)
        err.append(np.hypot(*(out["pose"][:2] - fr.pose[:2])))
        outs.append(out)
    return np.array(err), outs


def test_tracks_the_synthetic_world(world):
    frames = generate(world, 200, np.random.default_rng(1))
    err, outs = _run(OracleRbpf(PhdSettings()), world, frames, np.random.default_rng(2))
    assert np.sqrt(np.mean(err**2)) < 1.0
    seen = np.unique(np.concatenate([f.origin[f.origin >= 0] for f in frames]))
    assert outs[-1]["map_ids"].tolist() == seen.tolist()  # known associations: no false or missed landmark
    d = np.linalg.norm(outs[-1]["map"] - world.landmarks[seen], axis=1)
    assert np.median(d) < 1.5


def test_resamples_and_is_deterministic(world):
    frames = generate(world, 50, np.random.default_rng(3))
    s = PhdSettings(n_particles=4, resample_ess_fraction=0.9)
    _, a = _run(OracleRbpf(s), world, frames, np.random.default_rng(5))
    _, b = _run(OracleRbpf(s), world, frames, np.random.default_rng(5))
    assert any(o["resampled"] for o in a)
    assert all(1.0 - 1e-9 <= o["ess"] <= 4.0 + 1e-9 and o["log_weights"].shape == (4,) for o in a)
    for oa, ob in zip(a, b):
        np.testing.assert_array_equal(oa["pose"], ob["pose"])
        np.testing.assert_array_equal(oa["map"], ob["map"])


def test_input_checks():
    f = OracleRbpf()
    with pytest.raises(ValueError, match="before reset"):
        f.step(np.empty((0, 2)), np.empty(0), np.empty((0, 2)), np.empty(0, dtype=int))
    f.reset(np.zeros(3), np.random.default_rng(0))
    with pytest.raises(ValueError, match="labels"):
        f.step(np.empty((0, 2)), np.empty(0), np.zeros((2, 2)), np.array([1]))
    with pytest.raises(ValueError, match="labels"):
        f.step(np.empty((0, 2)), np.empty(0), np.zeros((1, 2)), np.array([1.5]))
    with pytest.raises(ValueError, match="z must have shape"):
        f.step(np.empty((0, 2)), np.empty(0), np.zeros((1, 3)), np.array([1]))
    with pytest.raises(ValueError, match="motion"):
        OracleRbpf(motion=3)
    out = f.step(np.empty((0, 2)), np.empty(0), np.empty((0, 2)), np.empty(0, dtype=int))
    assert out["map"].shape == (0, 2) and out["pose"].tolist() == [0.0, 0.0, 0.0]
