"""EKF back-end: exact deferral, the Joseph update against the dense formula, covariance health over long runs."""

import gymnasium as gym
import numpy as np
import pytest

import agents
import slam_gym  # noqa: F401  (registers the ids)
from slam_gym import models
from slam_gym.backend import BackendError, EkfSlamBackend
from slam_gym.evaluation import run_episode
from slam_gym.problem import CLUTTER, DEFER, NEW, Decisions, SensorGeometry


def linear_backend(max_deferral=2):
    b = EkfSlamBackend(
        motion_model=models.LinearMotion(), sensor_model=models.CartesianSensor(),
        R=np.diag([0.04, 0.09]), Q=np.diag([0.01, 0.02, 0.001]), pose_noise=np.diag([1e-4, 1e-4, 1e-5]),
        gate=1e9, max_deferral=max_deferral, confirm_after=0,
        sensor=SensorGeometry(max_range=1e6, half_fov=np.pi), p_detect=lambda r: np.full(np.shape(r), 0.9),
        clutter_density=1e-3, clutter_rate=1.0, dt=1.0,
    )
    return b


def linear_scene(seed=0):
    rng = np.random.default_rng(seed)
    lms = rng.uniform(-10, 10, (3, 2))
    poses = [np.zeros(3)]
    us = rng.normal(size=(3, 3))
    for u in us:
        poses.append(poses[-1] + u)
    R = np.diag([0.04, 0.09])
    z = [lms - p[:2] + rng.multivariate_normal(np.zeros(2), R, size=3) for p in poses]
    return us + rng.normal(scale=0.1, size=us.shape), z


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_deferred_update_equals_on_time_update_linear_gaussian(seed):
    controls, z = linear_scene(seed)
    on_time, late = linear_backend(), linear_backend()
    for b in (on_time, late):
        b.reset(np.zeros(3), cov=np.diag([0.1, 0.1, 0.01]), z=z[0])
        b.apply(np.array([NEW, NEW, NEW]))
        b.next_frame(1, 1.0, controls[0][None], [1.0], z[1])
    ids = on_time.lm_ids
    on_time.apply(ids.copy())  # measurement i is of landmark i
    late.apply(np.array([ids[0], DEFER, DEFER]))  # two measurements of frame 1 wait
    assert len(late.clones) == 0  # the clone is taken when the next frame arrives
    for b in (on_time, late):
        b.next_frame(2, 2.0, controls[1][None], [1.0], z[2])
    assert set(late.clones) == {1}
    on_time.apply(ids.copy())
    late.apply(np.array([ids[1], DEFER, ids[0], ids[1], ids[2]]))  # pending: frame-1 m1, m2, then frame 2
    for b in (on_time, late):
        b.next_frame(3, 3.0, controls[2][None], [1.0], z[3])
    on_time.apply(ids.copy())
    late.apply(np.array([ids[2], ids[0], ids[1], ids[2]]))  # the last frame-1 measurement, two frames late
    assert late.clones == {}
    assert late.x.shape == on_time.x.shape
    np.testing.assert_allclose(late.x, on_time.x, atol=1e-9, rtol=0)
    np.testing.assert_allclose(late.P, on_time.P, atol=1e-9, rtol=0)


def dense_joseph(x, P, H, R_blk, nu, keep_rows=None):
    S = H @ P @ H.T + R_blk
    K = P @ H.T @ np.linalg.inv(S)
    if keep_rows is not None:
        K[~keep_rows] = 0.0
    IKH = np.eye(P.shape[0]) - K @ H
    return x + K @ nu, IKH @ P @ IKH.T + K @ R_blk @ K.T


@pytest.mark.parametrize("restrict", [False, True])
def test_sparse_joseph_update_equals_dense_formula(restrict):
    rng = np.random.default_rng(3)
    b = EkfSlamBackend(
        motion_model=models.VelocityMotion(), sensor_model=models.RangeBearingSensor(),
        R=np.diag([0.1**2, np.deg2rad(0.5) ** 2]), Q=np.eye(2) * 0.01, pose_noise=np.eye(3) * 1e-6, gate=9.21,
        max_deferral=1, confirm_after=3, sensor=SensorGeometry(20.0, np.pi / 2),
        p_detect=lambda r: np.full(np.shape(r), 0.9), clutter_density=0.01, clutter_rate=5.0, dt=0.1,
    )
    lms = rng.uniform(2, 15, (4, 2))
    z0, _, _ = models.range_bearing(np.zeros(3), lms)
    b.reset(np.zeros(3), cov=np.diag([0.05, 0.05, 0.01]), z=z0)
    b.apply(np.full(4, NEW))
    A = rng.normal(size=(b.x.size, b.x.size))
    b.P = b.P + 0.01 * A @ A.T  # a generic SPD joint covariance
    x0, P0 = b.x.copy(), b.P.copy()
    cols = np.array([0, 2, 3])
    z = z0[cols] + rng.normal(scale=[0.1, 0.01], size=(3, 2))
    pose_idx = np.tile(np.arange(3), (3, 1))
    b._update(z, pose_idx, cols, restrict=restrict)
    zp, Hx, Hm = models.range_bearing(x0[:3], x0[b.lm_idx[cols]])
    H = np.zeros((6, x0.size))
    for a, c in enumerate(cols):
        H[2 * a:2 * a + 2, :3] = Hx[a]
        H[2 * a:2 * a + 2, b.lm_idx[c]] = Hm[a]
    nu = models.RangeBearingSensor().residual(z, zp).reshape(-1)
    keep = None
    if restrict:
        keep = np.zeros(x0.size, dtype=bool)
        keep[b.lm_idx[cols].reshape(-1)] = True
    x_ref, P_ref = dense_joseph(x0, P0, H, np.kron(np.eye(3), b.R), nu, keep)
    np.testing.assert_allclose(b.x, x_ref, atol=1e-12)
    np.testing.assert_allclose(b.P, P_ref, atol=1e-12)
    if restrict:
        np.testing.assert_array_equal(b.x[~keep], x0[~keep])  # a Schmidt update leaves the other states alone


def assert_spd(P):
    np.testing.assert_array_equal(P, P.T)
    np.linalg.cholesky(P[3:, 3:] if P.shape[0] > 3 else P + 1e-300 * np.eye(3))


@pytest.mark.expensive
def test_covariance_stays_spd_over_10000_steps():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=10_000).unwrapped
    oracle = agents.make("oracle")
    env.reset(seed=5)
    steps, done = 0, False
    while not done:
        d = oracle.act(env.problem, truth=env.oracle_view())
        _, _, done, _, _ = env.step(Decisions(d))
        steps += 1
        if steps % 100 == 0 or done:
            P = env.backend.P
            np.testing.assert_array_equal(P, P.T)
            np.linalg.cholesky(P)
    assert steps == 10_000
    assert np.isfinite(env.episode_metrics()["pos_rmse"])


def test_covariance_spd_and_no_clone_leak_under_random_decisions():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=400).unwrapped
    agent = agents.make("random", seed=1)
    env.reset(seed=2)
    done = False
    n_deferred = 0
    while not done:
        d = agent.act(env.problem)
        n_deferred += int(np.sum(d == DEFER))
        _, _, done, _, _ = env.step(Decisions(d))
        P = env.backend.P
        np.testing.assert_array_equal(P, P.T)
        np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0]))
        assert len(env.backend.clones) <= env.scenario.max_deferral
        referenced = set(env.backend.pframe.tolist()) - {env.backend.frame}
        assert set(env.backend.clones) <= referenced | {env.backend.frame}
    assert n_deferred > 100  # the run exercised deferral


def test_tentative_landmarks_confirm_or_die():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=200, confirm_after=3).unwrapped
    oracle = agents.make("oracle")
    env.reset(seed=0)
    done = False
    while not done:
        d = oracle.act(env.problem, truth=env.oracle_view())
        _, _, done, _, info = env.step(Decisions(d))
    b = env.backend
    assert b.lm_confirmed.sum() >= 5  # real landmarks seen repeatedly get confirmed
    assert np.all(b.lm_hits[b.lm_confirmed] >= 3)


def test_clutter_as_new_gets_deleted():
    """NEW on everything: clutter-born tentative landmarks are never re-associated and are deleted."""
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=60).unwrapped
    env.reset(seed=0)
    created = 0
    for _ in range(60):
        n = env.problem.n_measurements
        created += n
        _, _, done, _, info = env.step(Decisions(np.full(n, NEW)))
        if done:
            break
    assert env.backend.lm_ids.size < created / 4


def dense_problem_reference(p):
    """Per-pair z_pred, S and d2 of a problem straight from its joint state (pose or clone of each measurement)."""
    n, L = p.n_measurements, p.n_landmarks
    S = np.empty((n, L, 2, 2))
    d2 = np.empty((n, L))
    for i in range(n):
        pidx = p.z_pose_index[i]
        zp, Hx, Hm = p.sensor_model.measure(p.state_mean[pidx], p.landmark_mean)
        for c in range(L):
            idx = np.concatenate([pidx, p.landmark_index[c]])
            H = np.concatenate([Hx[c], Hm[c]], axis=1)
            S[i, c] = H @ p.state_cov[np.ix_(idx, idx)] @ H.T + p.R
            nu = p.sensor_model.residual(p.z[i], zp[c])
            d2[i, c] = nu @ np.linalg.solve(S[i, c], nu)
    return S, d2


def test_problem_pairs_with_pose_clones_match_the_dense_formulas():
    """The batched problem build (one S per landmark and pose, closed-form d2) against a per-pair computation, on
    steps where deferred measurements refer to pose clones."""
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=120).unwrapped
    agent = agents.make("random", seed=4)
    env.reset(seed=4)
    checked = 0
    done = False
    while not done:
        p = env.problem
        if env.backend.clones and p.n_landmarks and checked < 5:
            S, d2 = dense_problem_reference(p)
            np.testing.assert_allclose(p.S, S, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(p.d2, d2, rtol=1e-9, atol=1e-9)
            np.testing.assert_array_equal(p.landmark_cov, p.state_cov[p.landmark_index[:, :, None],
                                                                      p.landmark_index[:, None, :]])
            assert len(set(map(tuple, p.z_pose_index.tolist()))) > 1  # measurements from more than one pose
            checked += 1
        _, _, done, _, _ = env.step(Decisions(agent.act(p)))
    assert checked == 5


def test_non_positive_definite_innovation_covariance_raises_backend_error():
    b = linear_backend()
    b.reset(np.zeros(3), cov=np.diag([0.1, 0.1, 0.01]), z=[[1.0, 2.0]])
    b.apply(np.array([NEW]))
    b.next_frame(1, 1.0, np.zeros((1, 3)), [1.0], [[1.0, 2.0]])
    b.R = -10.0 * np.eye(2)  # makes S = H P H^T + R negative definite
    with pytest.raises(BackendError, match="not positive definite"):
        b._update(np.array([[1.0, 2.0]]), np.arange(3)[None, :], np.array([0]))


def test_problem_snapshots_stay_unchanged_by_later_steps():
    """The problem holds read-only views of the state; the back-end copies before it writes (copy on write)."""
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=60).unwrapped
    agent = agents.make("random", seed=2)
    env.reset(seed=2)
    kept = []
    done = False
    while not done:
        p = env.problem
        kept.append((p, p.state_cov.copy(), p.state_mean.copy(), p.landmark_cov.copy()))
        assert not p.state_cov.flags.writeable
        _, _, done, _, _ = env.step(Decisions(agent.act(p)))
    for p, P, x, lc in kept:
        np.testing.assert_array_equal(p.state_cov, P)
        np.testing.assert_array_equal(p.state_mean, x)
        np.testing.assert_array_equal(p.landmark_cov, lc)


def test_constant_detection_probability_equals_the_same_callable():
    """p_detect as a float (the env's constant model) gives the problem a callable of that constant gives, and a
    probability outside [0, 1] is refused when the back-end is made."""
    def make(p_detect):
        return EkfSlamBackend(
            motion_model=models.VelocityMotion(), sensor_model=models.RangeBearingSensor(),
            R=np.diag([0.01, 1e-4]), Q=np.diag([0.01, 1e-3]), pose_noise=np.diag([1e-4, 1e-4, 1e-5]),
            gate=9.21, max_deferral=1, confirm_after=0,
            sensor=SensorGeometry(max_range=10.0, half_fov=np.pi / 2, min_range=1.0), p_detect=p_detect,
            clutter_density=1e-3, clutter_rate=1.0, dt=1.0,
        )
    # landmarks in view, beyond the range, behind the sensor and inside the minimum range
    z0 = np.array([[5.0, 0.3], [12.0, 0.0], [4.0, 2.5], [0.5, 0.0]])
    problems = []
    for p_detect in (0.8, lambda r: np.full(np.shape(r), 0.8)):
        b = make(p_detect)
        b.reset(np.zeros(3), cov=np.diag([0.01, 0.01, 1e-3]), z=z0)
        b.apply(np.full(4, NEW))
        b.next_frame(1, 1.0, [[0.0, 0.0]], [1.0], z0[:1])
        problems.append(b.problem())
    np.testing.assert_array_equal(problems[0].p_detect, [0.8, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(problems[0].p_detect, problems[1].p_detect)
    with pytest.raises(ValueError, match="p_detect must be a probability"):
        make(1.5)


def test_confirmation_counts_frames_also_under_deferral():
    """A tentative landmark associated in frames 1 and 2 is confirmed (confirm_after=2) whether frame 1's return is
    associated on time or deferred and associated together with frame 2's; the caller's arrays stay its own."""
    R = np.diag([0.04, 0.09])

    def make():
        return EkfSlamBackend(
            motion_model=models.LinearMotion(), sensor_model=models.CartesianSensor(), R=R,
            Q=np.diag([0.01, 0.02, 0.001]), pose_noise=np.diag([1e-4, 1e-4, 1e-5]), gate=1e9, max_deferral=2,
            confirm_after=2, sensor=SensorGeometry(max_range=1e6, half_fov=np.pi), p_detect=0.9,
            clutter_density=1e-3, clutter_rate=1.0, dt=1.0)

    lm, u = np.array([5.0, 3.0]), np.array([[1.0, 0.0, 0.0]])
    on_time, late = make(), make()
    for b in (on_time, late):
        b.reset(np.zeros(3), cov=np.diag([0.1, 0.1, 0.01]), z=(lm - [0.0, 0.0])[None])
        b.apply(np.array([NEW]))
        b.next_frame(1, 1.0, u, [1.0], (lm - [1.0, 0.0])[None])
    on_time.apply(np.array([0]))
    late.apply(np.array([DEFER]))
    for b in (on_time, late):
        b.next_frame(2, 2.0, u, [1.0], (lm - [2.0, 0.0])[None])
    on_time.apply(np.array([0]))
    late.apply(np.array([0, 0]))
    for b in (on_time, late):
        assert b.lm_hits.tolist() == [2] and b.lm_confirmed.tolist() == [True]
    # the back-end copies what it keeps
    assert R.flags.writeable
    buf = np.array([[4.0, 3.0]])
    late.next_frame(3, 3.0, u, [1.0], buf)
    held = late.problem()
    buf[0] = [99.0, 99.0]
    np.testing.assert_array_equal(held.z, [[4.0, 3.0]])
    np.testing.assert_array_equal(late.pz, [[4.0, 3.0]])
