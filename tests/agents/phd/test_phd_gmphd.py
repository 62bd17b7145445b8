"""GM-PHD map filter against plain loop-by-loop reference computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.phd.gmphd import (
    GATE_CHI2_2DOF,
    GaussianMixtureMap,
    birth_components,
    detection_probability,
    in_field_of_view,
    map_estimate,
    phd_update,
    prune_and_merge,
    update_activity,
)

R = np.diag([0.8**2, np.radians(0.3) ** 2])
LAMBDA_C = 5.0 / (0.5 * np.pi * 150.0**2)


def make_map(rng, J, pose, spread=40.0, active=None):
    means = pose[:2] + rng.uniform(-spread, spread, size=(J, 2)) + np.array([spread + 5.0, 0.0])
    A = rng.normal(size=(J, 2, 2)) * 0.5
    covs = A @ np.swapaxes(A, 1, 2) + 0.05 * np.eye(2)
    lw = np.log(rng.uniform(0.01, 1.0, size=J))
    act = np.ones(J, dtype=bool) if active is None else active
    return GaussianMixtureMap(lw, means, covs, act, np.arange(J, dtype=np.int64) + 100)


def measure(pose, m):
    dx, dy = m[0] - pose[0], m[1] - pose[1]
    r = math.hypot(dx, dy)
    b = math.atan2(dy, dx) - pose[2]
    b = (b + math.pi) % (2 * math.pi) - math.pi
    H = np.array([[dx / r, dy / r], [-dy / r**2, dx / r**2]])
    return np.array([r, b]), H


def reference_update(gm, pose, z, p_d, lc, gate):
    """Eq. (20)-(22) written out with loops, standard covariance update P - K S K^T."""
    out_w, out_m, out_P, out_id = [], [], [], []
    for i in range(len(gm)):
        if not gm.active[i]:
            out_w.append(gm.log_weights[i]); out_m.append(gm.means[i]); out_P.append(gm.covs[i]); out_id.append(gm.ids[i])
    for i in range(len(gm)):
        if gm.active[i]:
            w = math.exp(gm.log_weights[i]) * (1 - p_d[i])
            out_w.append(math.log(w) if w > 0 else -math.inf)
            out_m.append(gm.means[i]); out_P.append(gm.covs[i]); out_id.append(gm.ids[i])
    n = len(z)
    lik = {}
    for i in range(len(gm)):
        if not gm.active[i] or p_d[i] == 0:
            continue
        zh, H = measure(pose, gm.means[i])
        S = H @ gm.covs[i] @ H.T + R
        for j in range(n):
            nu = z[j] - zh
            nu[1] = (nu[1] + math.pi) % (2 * math.pi) - math.pi
            d = float(nu @ np.linalg.solve(S, nu))
            if d < gate:
                g = math.exp(-0.5 * d) / (2 * math.pi * math.sqrt(np.linalg.det(S)))
                K = gm.covs[i] @ H.T @ np.linalg.inv(S)
                lik[i, j] = (p_d[i] * math.exp(gm.log_weights[i]) * g, gm.means[i] + K @ nu, gm.covs[i] - K @ S @ K.T)
    D = [lc + sum(v[0] for (i, jj), v in lik.items() if jj == j) for j in range(n)]
    for i in range(len(gm)):
        for j in range(n):
            if (i, j) in lik:
                w, m, P = lik[i, j]
                out_w.append(math.log(w / D[j])); out_m.append(m); out_P.append(P); out_id.append(gm.ids[i])
    unused = [not any((i, j) in lik for i in range(len(gm))) for j in range(n)]
    return np.array(out_w), np.array(out_m).reshape(-1, 2), np.array(out_P).reshape(-1, 2, 2), out_id, sum(map(math.log, D)), unused


@pytest.mark.parametrize("seed", range(12))
def test_update_matches_loop_reference(seed):
    """Seeds 8-11 pack the components within a few metres, so measurements are gated to several of them."""
    rng = np.random.default_rng(seed)
    pose = np.array([10.0, -5.0, rng.uniform(-3, 3)])
    J = int(rng.integers(1, 7)) if seed < 8 else 6
    active = rng.random(J) < 0.8
    gm = make_map(rng, J, pose, spread=40.0 if seed < 8 else 1.5, active=active)
    # measurements: noisy returns of some components plus clutter, bearing relative to the pose
    zs = []
    for i in range(J):
        if rng.random() < 0.7:
            zh, _ = measure(pose, gm.means[i])
            zs.append(zh + rng.normal(size=2) * [1.0, 0.02])
    zs += [[rng.uniform(1, 100), rng.uniform(-np.pi, np.pi)] for _ in range(int(rng.integers(0, 4)))]
    z = np.array(zs).reshape(-1, 2)
    p_d = np.where(rng.random(J) < 0.8, 0.9, 0.0)
    gate = 9.0 if seed % 2 else GATE_CHI2_2DOF  # a tight gate exercises partial gating
    up = phd_update(gm, pose, z, R, p_d, LAMBDA_C, gate)
    if seed >= 8:
        assert (np.isfinite(up.log_assoc).sum(axis=0) >= 2).any()
    w, m, P, ids, ll, unused = reference_update(gm, pose, z, p_d, LAMBDA_C, gate)
    assert len(up.gm) == len(w)
    np.testing.assert_allclose(up.gm.log_weights, w, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(up.gm.means, m, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(up.gm.covs, P, rtol=1e-8, atol=1e-10)
    assert up.gm.ids.tolist() == list(ids)
    assert up.log_likelihood == pytest.approx(ll, rel=1e-12, abs=1e-10)
    assert up.unused.tolist() == unused
    # association posteriors: each measurement's weights (components + clutter) sum to one
    tot = np.exp(up.log_assoc).sum(axis=0) + np.exp(up.log_clutter)
    np.testing.assert_allclose(tot, 1.0, rtol=1e-12)


def test_update_no_measurements():
    rng = np.random.default_rng(1)
    pose = np.zeros(3)
    gm = make_map(rng, 3, pose)
    up = phd_update(gm, pose, np.empty((0, 2)), R, np.full(3, 0.95), LAMBDA_C)
    assert len(up.gm) == 3 and up.log_likelihood == 0.0 and up.unused.shape == (0,)
    np.testing.assert_allclose(up.gm.log_weights, gm.log_weights + math.log(0.05))


def test_update_no_components():
    z = np.array([[10.0, 0.1], [20.0, -0.3]])
    up = phd_update(GaussianMixtureMap.empty(), np.zeros(3), z, R, np.empty(0), LAMBDA_C)
    assert len(up.gm) == 0
    assert up.unused.tolist() == [True, True]
    assert up.log_likelihood == pytest.approx(2 * math.log(LAMBDA_C))
    assert up.log_assoc.shape == (0, 2)


def test_update_everything_gated_out():
    rng = np.random.default_rng(2)
    pose = np.zeros(3)
    gm = make_map(rng, 4, pose)
    z = np.array([[500.0, 0.0], [400.0, 3.0]])  # far from every component
    up = phd_update(gm, pose, z, R, np.full(4, 0.95), LAMBDA_C)
    assert len(up.gm) == 4 and up.unused.all()
    assert up.log_likelihood == pytest.approx(2 * math.log(LAMBDA_C))
    np.testing.assert_allclose(up.gm.log_weights, gm.log_weights + math.log(0.05))


def test_gate_is_strict():
    pose = np.zeros(3)
    gm = GaussianMixtureMap(np.zeros(1), np.array([[50.0, 0.0]]), np.zeros((1, 2, 2)), np.ones(1, bool), np.zeros(1, np.int64))
    # S = R exactly (zero landmark covariance); place z at Mahalanobis distance exactly 4 in range.
    z = np.array([[50.0 + 2 * 0.8, 0.0]])
    d = (2 * 0.8) ** 2 / 0.8**2
    assert phd_update(gm, pose, z, R, np.ones(1) * 0.9, LAMBDA_C, gate=d + 1e-9).unused.tolist() == [False]
    assert phd_update(gm, pose, z, R, np.ones(1) * 0.9, LAMBDA_C, gate=d - 1e-9).unused.tolist() == [True]


def test_birth_matches_inverse_model():
    pose = np.array([1.0, 2.0, 0.3])
    z = np.array([[10.0, 0.2], [50.0, -1.0]])
    m, P, lw = birth_components(pose, z, R, math.log(1e-6))
    for k in range(2):
        r, b = z[k]
        a = pose[2] + b
        np.testing.assert_allclose(m[k], [pose[0] + r * math.cos(a), pose[1] + r * math.sin(a)])
        G = np.array([[math.cos(a), -r * math.sin(a)], [math.sin(a), r * math.cos(a)]])
        np.testing.assert_allclose(P[k], G @ R @ G.T, rtol=1e-12)
    np.testing.assert_allclose(lw, math.log(1e-6))


def test_merge_hand_computed():
    """Two close components merge by moment matching; a far one stays."""
    lw = np.log([0.6, 0.2, 0.5])
    means = np.array([[0.0, 0.0], [1.0, 0.0], [100.0, 100.0]])
    covs = np.array([np.eye(2), 2 * np.eye(2), np.eye(2)])
    gm = GaussianMixtureMap(lw, means, covs, np.ones(3, bool), np.array([7, 8, 9]))
    out = prune_and_merge(gm, math.log(1e-6), 50.0)
    assert len(out) == 2
    W = 0.8
    mbar = (0.6 * means[0] + 0.2 * means[1]) / W  # [0.25, 0]
    P = (0.6 * (covs[0] + np.outer(mbar - means[0], mbar - means[0])) + 0.2 * (covs[1] + np.outer(mbar - means[1], mbar - means[1]))) / W
    np.testing.assert_allclose(out.log_weights, np.log([0.8, 0.5]))
    np.testing.assert_allclose(out.means[0], mbar)
    np.testing.assert_allclose(out.covs[0], P)
    np.testing.assert_allclose(out.covs[0], [[1.25 + 0.1875, 0.0], [0.0, 1.25]])
    assert out.ids.tolist() == [7, 9]


def test_merge_uses_candidate_covariance_and_threshold():
    # d(i=1 -> leader 0) = 1^2 / P_1 = 1/0.02 = 50: on the threshold, merged (<=); with P_1 = 0.019 it is not.
    for p1, n_out in [(0.02, 1), (0.019, 2)]:
        gm = GaussianMixtureMap(
            np.log([0.9, 0.1]), np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([np.eye(2) * 1e-6, np.eye(2) * p1]),
            np.ones(2, bool), np.array([0, 1]),
        )
        assert len(prune_and_merge(gm, math.log(1e-6), 50.0 * (1 + 1e-12))) == n_out


def test_prune_keeps_strongest_and_passive():
    lw = np.log([1e-8, 1e-7, 1e-9, 1e-9])
    means = np.array([[0.0, 0], [100, 0], [200, 0], [300, 0]])
    active = np.array([True, True, True, False])
    gm = GaussianMixtureMap(lw, means, np.tile(np.eye(2), (4, 1, 1)), active, np.arange(4))
    out = prune_and_merge(gm, math.log(1e-6), 50.0)
    assert out.ids.tolist() == [3, 1]  # the passive one untouched, the strongest active one kept
    assert out.active.tolist() == [False, True]


def test_merge_many_against_loop():
    """Greedy merging, vectorised, against a plain loop transcription of Vo and Ma Table II."""
    rng = np.random.default_rng(5)
    J = 40
    means = rng.uniform(0, 6, size=(J, 2))
    A = rng.normal(size=(J, 2, 2)) * 0.3
    covs = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(2)
    lw = np.log(rng.uniform(1e-7, 1, size=J))
    gm = GaussianMixtureMap(lw, means, covs, np.ones(J, bool), np.arange(J))
    out = prune_and_merge(gm, math.log(1e-6), 4.0)
    I = [i for i in range(J) if lw[i] >= math.log(1e-6)]
    ref = []
    while I:
        j = max(I, key=lambda i: lw[i])
        L = [i for i in I if (means[i] - means[j]) @ np.linalg.inv(covs[i]) @ (means[i] - means[j]) <= 4.0]
        w = np.exp(lw[L])
        m = (w[:, None] * means[L]).sum(0) / w.sum()
        P = sum(w[k] * (covs[i] + np.outer(m - means[i], m - means[i])) for k, i in enumerate(L)) / w.sum()
        ref.append((math.log(w.sum()), m, P, j))
        I = [i for i in I if i not in L]
    assert len(out) == len(ref)
    for k, (w, m, P, j) in enumerate(ref):
        assert out.log_weights[k] == pytest.approx(w, abs=1e-12)
        np.testing.assert_allclose(out.means[k], m, atol=1e-12)
        np.testing.assert_allclose(out.covs[k], P, atol=1e-12)
        assert out.ids[k] == j


def test_field_of_view_activity_and_estimate():
    pose = np.array([0.0, 0.0, np.pi / 2])
    means = np.array([[0.0, 150.0], [0.0, 155.0], [0.0, 165.0], [-150.0, 0.0], [150.0 * math.cos(-0.1), 150 * math.sin(-0.1)], [0.0, -10.0]])
    fov = in_field_of_view(pose, means, 150.0, np.pi / 2)
    assert fov.tolist() == [True, False, False, True, False, False]
    pd = detection_probability(pose, means, 0.95, 150.0, np.pi / 2)
    np.testing.assert_allclose(pd, np.where(fov, 0.95, 0.0))
    lw = np.log([0.9, 0.9, 0.9, 1e-3, 0.9, 1e-3])
    gm = GaussianMixtureMap(lw, means, np.tile(np.eye(2), (6, 1, 1)), np.ones(6, bool), np.arange(6))
    out = update_activity(gm, pose, 160.0, np.pi / 2 + np.radians(10), math.log(0.05**2))
    # 2: outside the buffer, strong -> passive; 5: behind, weak -> deleted; 4: in the angle buffer -> active
    assert out.ids.tolist() == [0, 1, 2, 3, 4]
    assert out.active.tolist() == [True, True, False, True, True]
    m, ids = map_estimate(out, math.log(0.05**2))
    assert ids.tolist() == [0, 1, 2, 4] and m.shape == (4, 2)


def test_map_shape_validation():
    with pytest.raises(ValueError, match="means"):
        GaussianMixtureMap(np.zeros(2), np.zeros((3, 2)), np.zeros((2, 2, 2)), np.ones(2, bool), np.arange(2))


def test_trusted_holds_the_arrays_given_without_the_checks():
    arrays = (np.zeros(2), np.zeros((2, 2)), np.zeros((2, 2, 2)), np.ones(2, bool), np.arange(2))
    gm = GaussianMixtureMap.trusted(*arrays)
    assert len(gm) == 2 and all(getattr(gm, f) is a for f, a in
                                zip(("log_weights", "means", "covs", "active", "ids"), arrays))
    # what the constructor refuses, trusted takes as it is (its callers built the arrays themselves)
    assert len(GaussianMixtureMap.trusted(np.zeros(2), np.zeros((3, 2)), *arrays[2:])) == 2
