"""The compiled EKF kernels (slam_gym.kernels.ekf) against the numpy reference (slam_gym.kernels.reference): the update
(full gain and Schmidt), its errors, the prediction's covariance, and whole episodes with kernels="numba"."""

import numpy as np
import pytest

pytest.importorskip("numba")

import gymnasium as gym  # noqa: E402

import agents  # noqa: E402
import slam_gym  # noqa: E402, F401  (registers the ids)
from slam_gym import Decisions, models  # noqa: E402
from slam_gym.backend import BackendError, EkfSlamBackend  # noqa: E402
from slam_gym.kernels import ekf, load  # noqa: E402
from slam_gym.problem import NEW, SensorGeometry  # noqa: E402

TOL = dict(rtol=1e-12, atol=1e-12)  # the states below are unit-scale: relative, or absolute near zero


@pytest.fixture
def calls(monkeypatch):
    """Counts of the kernels' calls, so that a comparison cannot pass by both sides taking the numpy path."""
    kern = load("numba")
    counts = {}
    for name in ("update_full", "update_schmidt", "predict_cov"):
        fn = getattr(kern, name)

        def counted(*args, _fn=fn, _name=name):
            counts[_name] = counts.get(_name, 0) + 1
            if _name != "predict_cov" and np.count_nonzero(args[2][:, 0]):  # idx: some measurement from a clone
                counts["from_clone"] = counts.get("from_clone", 0) + 1
            return _fn(*args)

        monkeypatch.setattr(kern, name, counted)
    return counts


def kernel_calls(calls):
    """The calls of each kernel (without the from_clone tally)."""
    return {k: v for k, v in calls.items() if k != "from_clone"}


def make_backend(kernels, n_lm, n_clones=0, seed=0, linear=False):
    """A back-end with n_lm landmarks and n_clones pose clones, a perturbed mean and a generic SPD covariance."""
    rng = np.random.default_rng(seed)
    if linear:
        motion, sensor, Q = models.LinearMotion(), models.CartesianSensor(), np.diag([0.01, 0.02, 0.001])
    else:
        motion, sensor, Q = models.VelocityMotion(), models.RangeBearingSensor(), np.diag([0.01, 0.004])
    b = EkfSlamBackend(
        motion_model=motion, sensor_model=sensor, R=np.diag([0.1**2, np.deg2rad(0.5) ** 2]), Q=Q,
        pose_noise=np.eye(3) * 1e-6, gate=9.21, max_deferral=3, confirm_after=3,
        sensor=SensorGeometry(20.0, np.pi / 2), p_detect=0.9, clutter_density=0.01, clutter_rate=5.0, dt=0.1,
        kernels=load(kernels),
    )
    lms = rng.uniform(2, 15, (n_lm, 2))
    b.reset(np.zeros(3), cov=np.diag([0.05, 0.05, 0.01]), z=models.range_bearing(np.zeros(3), lms)[0])
    b.apply(np.full(n_lm, NEW))
    for f in range(n_clones):
        b._add_clone(f + 1)
    d = b.x.size
    b.x = b.x + rng.normal(scale=0.2, size=d)  # clones and pose apart
    A = rng.normal(size=(d, d))
    P = 0.01 * (A @ A.T) + 0.01 * np.eye(d)
    b.P = 0.5 * (P + P.T)  # exactly symmetric
    return b


def measurements(b, k, rng, with_clones):
    """k measurements of landmarks, each from the current pose or (with_clones) a random clone, with noise."""
    poses = [np.arange(3)] + (list(b.clones.values()) if with_clones else [])
    pose_idx = np.array([poses[i] for i in rng.integers(0, len(poses), k)], dtype=np.int64)
    if with_clones:  # a landmark may be measured from several poses at one update
        cols = rng.integers(0, b.lm_idx.shape[0], k)
    else:
        cols = rng.choice(b.lm_idx.shape[0], k, replace=False)
    z = np.empty((k, 2))
    for j in range(k):
        z[j] = b.sensor_model.measure(b.x[pose_idx[j]], b.x[b.lm_idx[cols[j]]][None])[0][0]
    return z + rng.normal(scale=[0.1, 0.01], size=(k, 2)), pose_idx, cols


def both(n_lm, n_clones, seed, linear=False):
    return make_backend("numpy", n_lm, n_clones, seed, linear), make_backend("numba", n_lm, n_clones, seed, linear)


UPDATE_CASES = [(1, 1, 0), (4, 3, 0), (12, 8, 0), (30, 20, 0), (6, 5, 2), (10, 7, 1), (3, 6, 3)]


@pytest.mark.parametrize("restrict", [False, True])
@pytest.mark.parametrize("n_lm,k,n_clones", UPDATE_CASES)
def test_update_kernel_equals_numpy_update(n_lm, k, n_clones, restrict, calls):
    rng = np.random.default_rng(100 * n_lm + k)
    bn, bk = both(n_lm, n_clones, seed=n_lm + k)
    z, pose_idx, cols = measurements(bn, k, rng, with_clones=n_clones > 0)
    x0, P0 = bn.x.copy(), bn.P.copy()
    for b in (bn, bk):
        b._update(z, pose_idx, cols, restrict=restrict)
    assert kernel_calls(calls) == {"update_schmidt" if restrict else "update_full": 1}
    assert ("from_clone" in calls) == (n_clones > 0)
    np.testing.assert_allclose(bk.x, bn.x, **TOL)
    np.testing.assert_allclose(bk.P, bn.P, **TOL)
    np.testing.assert_array_equal(bk.P, bk.P.T)
    assert np.abs(bn.P - P0).max() > 1e-6 and np.abs(bn.x - x0).max() > 1e-6  # the update did something
    if restrict:  # the Schmidt gain leaves every other entry exactly alone
        keep = np.ones(x0.size, dtype=bool)
        keep[bk.lm_idx[cols].reshape(-1)] = False
        np.testing.assert_array_equal(bk.x[keep], x0[keep])
        np.testing.assert_array_equal(bk.P[np.ix_(keep, keep)], P0[np.ix_(keep, keep)])


@pytest.mark.parametrize("restrict", [False, True])
@pytest.mark.parametrize("n_lm,k,n_clones", [(5, 4, 0), (8, 6, 2)])
def test_update_kernel_equals_numpy_with_arbitrary_jacobians(n_lm, k, n_clones, restrict, calls):
    """Dense random H (k, 2, 5) and innovations handed in as the problem's linearisation, and the linear sensor."""
    rng = np.random.default_rng(7 * k)
    bn, bk = both(n_lm, n_clones, seed=k, linear=True)
    _, pose_idx, cols = measurements(bn, k, rng, with_clones=n_clones > 0)
    lin = rng.normal(size=(k, 2)), rng.normal(size=(k, 2, 5))
    for b in (bn, bk):
        b._update(np.zeros((k, 2)), pose_idx, cols, restrict=restrict, linearised=lin)
    assert sum(kernel_calls(calls).values()) == 1
    np.testing.assert_allclose(bk.x, bn.x, **TOL)
    np.testing.assert_allclose(bk.P, bn.P, **TOL)


@pytest.mark.parametrize("restrict", [False, True])
def test_update_kernel_never_writes_a_held_covariance(restrict, calls):
    """An association problem holds P read-only: the kernel path leaves that array as it was."""
    b = make_backend("numba", 5)
    rng = np.random.default_rng(1)
    z, pose_idx, cols = measurements(b, 3, rng, with_clones=False)
    held = b.P
    held.flags.writeable = False
    before = held.copy()
    b._update(z, pose_idx, cols, restrict=restrict)
    assert sum(kernel_calls(calls).values()) == 1
    assert b.P is not held and b.P.flags.writeable
    np.testing.assert_array_equal(held, before)
    assert np.abs(b.P - before).max() > 1e-6


@pytest.mark.parametrize("restrict", [False, True])
@pytest.mark.parametrize("n_clones", [0, 2])
def test_non_positive_definite_innovation_covariance_raises_the_same_error(restrict, n_clones, calls):
    messages = []
    for kernels in ("numpy", "numba"):
        b = make_backend(kernels, 4, n_clones)
        rng = np.random.default_rng(2)
        z, pose_idx, cols = measurements(b, 3, rng, with_clones=n_clones > 0)
        b.R = -10.0 * np.eye(2)  # S = H P H^T + R is then negative definite
        x0, P0, P_obj = b.x.copy(), b.P.copy(), b.P
        with pytest.raises(BackendError, match="not positive definite") as exc:
            b._update(z, pose_idx, cols, restrict=restrict)
        messages.append(str(exc.value))
        np.testing.assert_array_equal(b.x, x0)  # nothing half-applied
        np.testing.assert_array_equal(b.P, P0)
        if not restrict:
            assert b.P is P_obj
    assert messages[0] == messages[1]
    assert sum(kernel_calls(calls).values()) == 1


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
@pytest.mark.parametrize("restrict", [False, True])
def test_nan_innovation_covariance_raises_on_both_paths(kernels, restrict, calls):
    """A NaN in S is 'not positive definite' on both paths (OpenBLAS's potrf passes NaN through; the numpy path
    checks L's diagonal) and nothing is changed."""
    b = make_backend(kernels, 4)
    H = np.ones((2, 2, 5))
    H[1, 1, 4] = np.nan
    x0, P0 = b.x.copy(), b.P.copy()
    with pytest.raises(BackendError, match="not positive definite"):
        b._update(np.zeros((2, 2)), np.tile(np.arange(3), (2, 1)), np.array([0, 2]), restrict=restrict,
                  linearised=(np.ones((2, 2)), H))
    assert sum(kernel_calls(calls).values()) == (kernels == "numba")
    np.testing.assert_array_equal(b.x, x0)
    np.testing.assert_array_equal(b.P, P0)


def test_cholesky_and_solve_of_the_kernel():
    rng = np.random.default_rng(4)
    for m in (1, 2, 7, 40):
        A = rng.normal(size=(m, m))
        S = A @ A.T + 0.1 * np.eye(m)
        L, ok = ekf._cholesky(S)
        assert ok
        np.testing.assert_allclose(L, np.linalg.cholesky(S), rtol=1e-10, atol=1e-12)
        B = rng.normal(size=(m, 5))
        np.testing.assert_allclose(ekf._solve_spd(L, B), np.linalg.solve(S, B), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ekf._lower_inverse(L) @ L, np.eye(m), rtol=0, atol=1e-9)
        S[m - 1, m - 1] = -1.0
        assert not ekf._cholesky(S)[1]


@pytest.mark.parametrize("linear", [False, True])
@pytest.mark.parametrize("n_lm,n_clones", [(0, 0), (1, 0), (9, 2), (40, 0)])
def test_predict_covariance_kernel_equals_numpy(n_lm, n_clones, linear, calls):
    bn, bk = both(n_lm, n_clones, seed=3 + n_lm, linear=linear)
    u = np.array([1.3, -0.2, 0.4]) if linear else np.array([1.3, 0.45])
    held = bk.P
    held.flags.writeable = False  # as held by a problem: the kernel must work on the copy
    before = held.copy()
    for b in (bn, bk):
        b._predict(u, 0.3)
        b._predict(u, 0.1)
    assert calls == {"predict_cov": 2}
    np.testing.assert_array_equal(held, before)
    np.testing.assert_array_equal(bk.x, bn.x)  # the motion model itself stays numpy
    np.testing.assert_allclose(bk.P, bn.P, **TOL)
    np.testing.assert_array_equal(bk.P, bk.P.T)
    assert np.abs(bn.P[:3] - before[:3]).max() > 1e-3


def run(env_id, kernels, agent, seed, **kw):
    """Decisions of every step and the final state of one episode, on the unwrapped env."""
    env = gym.make(env_id, kernels=kernels, **kw).unwrapped
    a = agents.make(agent, seed=1) if agent == "random" else agents.make(agent)
    env.reset(seed=seed)
    decisions, done = [], False
    while not done:
        d = a.act(env.problem, truth=env.oracle_view()) if agent == "oracle" else a.act(env.problem)
        decisions.append(np.array(d))
        _, _, done, _, _ = env.step(Decisions(d))
    return decisions, env.backend.x.copy(), env.backend.P.copy()


EPISODES = [("SlamGym/MdaCircle-v0", "oracle", 0, {}), ("SlamGym/MdaCircle-v0", "oracle", 1, {}),
            ("SlamGym/MdaDense-v0", "nn", 0, {"episode_steps": 200}),
            ("SlamGym/MdaCircle-v0", "random", 2, {"episode_steps": 300})]  # random: deferral, pose clones


@pytest.mark.parametrize("env_id,agent,seed,kw", EPISODES)
def test_episodes_with_numba_kernels_equal_numpy(env_id, agent, seed, kw, calls):
    dn, xn, Pn = run(env_id, "numpy", agent, seed, **kw)
    assert calls == {}
    dk, xk, Pk = run(env_id, "numba", agent, seed, **kw)
    assert calls["update_full"] > 20 and calls["predict_cov"] > 100
    if agent != "nn":  # (nn never associates with a tentative landmark, so it never makes a Schmidt update)
        assert calls["update_schmidt"] > 5
    if agent == "random":
        assert calls["from_clone"] > 5  # deferred measurements applied at their pose clones
    assert len(dk) == len(dn)
    for a, b in zip(dn, dk):
        np.testing.assert_array_equal(a, b)
    assert xk.shape == xn.shape
    np.testing.assert_allclose(xk, xn, rtol=0, atol=1e-8)
    np.testing.assert_allclose(Pk, Pn, rtol=0, atol=1e-8)


def test_same_seed_with_numba_kernels_is_reproducible():
    d1, x1, P1 = run("SlamGym/MdaCircle-v0", "numba", "oracle", 3)
    d2, x2, P2 = run("SlamGym/MdaCircle-v0", "numba", "oracle", 3)
    assert len(d1) == len(d2)
    for a, b in zip(d1, d2):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(P1, P2)
