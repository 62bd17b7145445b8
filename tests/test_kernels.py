"""The compiled kernels (``kernels="numba"``, what the default ``"auto"`` runs where numba imports) against the numpy
reference (``kernels="numpy"``): the association problem's pairs, the observation, the simulator, the action rules,
the scoring and whole episodes."""

from __future__ import annotations

import dataclasses
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agents
import slam_gym  # noqa: F401
import slam_gym.kernels
from slam_gym import Decisions
from slam_gym.observation import encode_observation
from slam_gym.oracle import oracle_decisions

numba = pytest.importorskip("numba")
KERN = slam_gym.kernels.load("numba")
REF = slam_gym.kernels.load("numpy")

FLOAT_FIELDS = ("z_pred", "innovation", "S", "H_pose", "H_landmark", "d2", "landmark_mean", "landmark_cov",
                "p_detect", "state_mean")
EXACT_FIELDS = ("z", "z_frame", "can_defer", "landmark_ids", "landmark_confirmed", "landmark_index",
                "z_pose_index", "pose_index", "controls", "control_dts")


@pytest.fixture
def calls(monkeypatch):
    """Counts of the kernels' calls, so that a comparison cannot pass by both sides taking the numpy path."""
    import slam_gym.kernels.pairs

    counts = {}
    for holder, name in ((slam_gym.kernels.pairs, "pairs_current"), (KERN, "encode"), (KERN, "common_frame"),
                         (KERN, "score"), (KERN, "resolve_codes")):
        def counted(*args, _fn=getattr(holder, name), _name=name):
            counts[_name] = counts.get(_name, 0) + 1
            return _fn(*args)

        monkeypatch.setattr(holder, name, counted)
    return counts


def both_problems(backend):
    """The back-end's current problem by the numpy reference and by the kernel (the back-end is left as it was)."""
    saved = backend.kernels, backend._problem
    try:
        backend.kernels, backend._problem = REF, None
        ref = backend.problem()
        backend.kernels, backend._problem = KERN, None
        fast = backend.problem()
    finally:
        backend.kernels, backend._problem = saved
    return ref, fast


def assert_same_problem(ref, fast):
    for name in EXACT_FIELDS:
        a, b = getattr(ref, name), getattr(fast, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    for name in FLOAT_FIELDS:
        a, b = getattr(ref, name), getattr(fast, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12, err_msg=name)
    assert fast.state_cov is ref.state_cov or np.array_equal(fast.state_cov, ref.state_cov)


def assert_same_observation(ref, fast):
    (obs_a, cols_a), (obs_b, cols_b) = ref, fast
    assert obs_a.keys() == obs_b.keys()
    for key in obs_a:
        assert obs_a[key].dtype == obs_b[key].dtype and obs_a[key].shape == obs_b[key].shape, key
        np.testing.assert_array_equal(obs_b[key], obs_a[key], err_msg=key)  # the same float32 values, NaN included
    np.testing.assert_array_equal(cols_b, cols_a)


def random_problems(env_id, seeds, steps, **kwargs):
    """The env at the problems met by nearest neighbour with a random action every third step (clutter as NEW,
    tentative landmarks, deferrals and so pose clones, between stretches of a real map). The env runs the reference,
    so that the kernels' call counts are the test's own."""
    env = gym.make(env_id, **{"kernels": "numpy", **kwargs}).unwrapped
    nn = agents.make("nn")
    for seed in seeds:
        env.reset(seed=seed)
        env.action_space.seed(seed)
        for k in range(steps):
            yield env
            if k % 3 == 2:
                mask = env.action_masks().reshape(env.M, env.K + 3)
                action = env.action_space.sample(mask=tuple(m.astype(np.int8) for m in mask))
            else:
                action = Decisions(nn.act(env.problem))
            if env.step(action)[2]:
                break


@pytest.mark.parametrize("env_id, kwargs", [("SlamGym/MdaCircle-v0", {}), ("SlamGym/MdaDense-v0", {}),
                                            ("SlamGym/MdaDynamic-v0", {}),
                                            ("SlamGym/MdaCircle-v0", {"p_detect_model": "linear"})])
def test_problem_kernel_equals_the_numpy_problem(env_id, kwargs, calls):
    compared = 0
    for env in random_problems(env_id, seeds=(0, 1), steps=120, **kwargs):
        b = env.backend
        if b.clones or not b.pz.shape[0] or not b.lm_ids.shape[0]:
            continue  # the kernel's preconditions; these take the numpy path under either setting
        ref, fast = both_problems(b)
        assert_same_problem(ref, fast)
        compared += 1
    assert compared > 100 and calls["pairs_current"] >= compared


def test_problem_kernel_gives_inf_where_s_is_not_positive_definite(calls):
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=40).unwrapped
    env.reset(seed=3)
    while not (env.backend.lm_ids.size and env.backend.pz.shape[0] and not env.backend.clones):
        env.step(Decisions(agents.make("oracle").act(env.problem, truth=env.oracle_view())))
    b = env.backend
    b.P = np.zeros_like(b.P)  # exact pose and map, and a noiseless sensor: S = 0
    b.R = np.zeros((2, 2))
    calls.clear()
    ref, fast = both_problems(b)
    assert np.all(np.isinf(ref.d2)) and calls == {"pairs_current": 1}
    assert_same_problem(ref, fast)


def test_observation_kernel_equals_the_numpy_observation(calls):
    seen = 0
    for env in random_problems("SlamGym/MdaCircle-v0", seeds=(0,), steps=200):
        p = env.problem
        assert_same_observation(encode_observation(p, env.M, env.K, REF), encode_observation(p, env.M, env.K, KERN))
        seen += p.n_measurements > 0 and p.n_landmarks > 0
    assert seen > 100 and calls["encode"] == 200


def test_observation_kernel_on_ties_unbounded_gates_overflow_and_nan(calls):
    env = gym.make("SlamGym/MdaDense-v0", episode_steps=60, kernels="numpy").unwrapped
    env.reset(seed=5)
    oracle = agents.make("oracle")
    for _ in range(50):
        env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
    p = env.problem
    n, L = p.d2.shape
    assert n > 4 and L > 6
    cases = {
        "all tied": dataclasses.replace(p, d2=np.full((n, L), 1.5), gate=2.0),  # ties: lower column first
        "more gated than K": dataclasses.replace(p, d2=np.tile(np.arange(L, 0, -1.0), (n, 1)), gate=np.inf),
        "inf and nan with an unbounded gate": dataclasses.replace(
            p, d2=np.broadcast_to(np.array([np.inf, np.nan, 0.5])[np.arange(L) % 3], (n, L)).copy(), gate=np.inf),
        "nothing gated": dataclasses.replace(p, gate=0.0),
        "huge values clipped": dataclasses.replace(p, d2=p.d2 * 1e12, S=p.S * 1e12, gate=np.inf),
    }
    for name, q in cases.items():
        for M, K in ((env.M, env.K), (3, 2), (n + 4, 1)):  # (3, 2): more measurements than slots
            assert_same_observation(encode_observation(q, M, K, REF), encode_observation(q, M, K, KERN))
    assert calls["encode"] == 3 * len(cases)
    ties = encode_observation(cases["all tied"], env.M, env.K, KERN)[1]
    np.testing.assert_array_equal(ties[0, :env.K], np.arange(env.K))


def oracle_episode(env, seed):
    oracle = agents.make("oracle")
    env.reset(seed=seed)
    decisions, rewards, done = [], [], False
    while not done:
        d = oracle.act(env.problem, truth=env.oracle_view())
        decisions.append(np.asarray(d).copy())
        _, r, done, _, _ = env.step(Decisions(d))
        rewards.append(r)
    return decisions, rewards, env.backend.x.copy(), env.backend.P.copy(), env.episode_metrics()


def test_episodes_agree_with_numpy_and_repeat_exactly(calls):
    fast_env = gym.make("SlamGym/MdaCircle-v0").unwrapped  # the default: the compiled kernels here
    ref_env = gym.make("SlamGym/MdaCircle-v0", kernels="numpy").unwrapped
    for seed in (0, 1):
        ref = oracle_episode(ref_env, seed)
        fast = oracle_episode(fast_env, seed)
        again = oracle_episode(fast_env, seed)
        assert len(ref[0]) == len(fast[0]) == fast_env.scenario.episode_steps
        assert all(np.array_equal(a, b) for a, b in zip(ref[0], fast[0]))
        assert ref[1] == fast[1]
        np.testing.assert_allclose(fast[2], ref[2], rtol=0, atol=1e-8)
        np.testing.assert_allclose(fast[3], ref[3], rtol=0, atol=1e-8)
        for key, value in ref[4].items():
            np.testing.assert_allclose(fast[4][key], value, rtol=1e-8, err_msg=key)
        # the same seed, the same episode, exactly
        assert all(np.array_equal(a, b) for a, b in zip(fast[0], again[0]))
        assert np.array_equal(fast[2], again[2]) and np.array_equal(fast[3], again[3])
    steps = 4 * fast_env.scenario.episode_steps  # two seeds, twice each
    assert {k: calls.get(k, 0) for k in ("encode", "common_frame", "score")} == {
        "encode": steps + 4, "common_frame": steps, "score": steps}  # (an observation at each reset too)
    assert calls["pairs_current"] > steps // 2


def test_check_env_with_kernels_warnings_as_errors():
    env = gym.make("SlamGym/MdaDynamic-v0", episode_steps=30, kernels="numba")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=False)


@pytest.mark.parametrize("overrides", [{}, {"clutter_model": "range_bearing"}, {"p_detect_model": "linear"},
                                       {"clutter_density": 0.0}])
def test_simulated_frames_are_identical_under_either_setting(overrides, calls):
    from slam_gym.scenarios import get_preset
    from slam_gym.sources import SimulatedSource

    sc = get_preset("MdaDense").replace(episode_steps=150, **overrides)
    ref, fast = SimulatedSource(sc, kernels=REF), SimulatedSource(sc, kernels=KERN)
    frames = 0
    for seed in (0, 1):
        rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
        a, b = ref.reset(rng_a), fast.reset(rng_b)
        while a is not None:
            assert b is not None and a.index == b.index
            for name in ("z", "origin", "detectable", "controls", "control_dts", "true_pose"):
                x, y = getattr(a, name), getattr(b, name)
                assert x.dtype == y.dtype and np.array_equal(x, y), name  # bit for bit
            frames += a.z.shape[0] > 0
            a, b = ref.next(), fast.next()
        assert b is None
        assert rng_a.bit_generator.state == rng_b.bit_generator.state  # the same draws
    assert frames > 250 and calls["common_frame"] == 2 * sc.episode_steps


def test_scoring_kernel_equals_the_numpy_scoring():
    """The compiled scoring against the reference's, and the reference against a loop over the rules by hand."""
    from slam_gym import CLUTTER, DEFER, NEW

    rng = np.random.default_rng(7)
    kinds = set()
    for env in random_problems("SlamGym/MdaDynamic-v0", seeds=(0,), steps=150):
        p, origin = env.problem, env._origin
        if not p.n_measurements:
            continue
        choices = np.concatenate([p.landmark_ids, [NEW, CLUTTER, DEFER]])
        d = rng.choice(choices, size=p.n_measurements)
        # and the truthful decision half the time, so that correct landmark associations occur too
        good = oracle_decisions(p, *env.oracle_view())
        d = np.where(rng.random(d.shape) < 0.5, good, d).astype(np.int64)
        table, truth_pad = env._truth_tables(int(origin.max()))
        ref = REF.score(origin, d, table, truth_pad, DEFER, NEW)
        correct, counts = KERN.score(origin, d, table, truth_pad, DEFER, NEW)
        assert np.array_equal(correct, ref[0]) and correct.dtype == ref[0].dtype
        assert counts.dtype == ref[1].dtype and counts.tolist() == ref[1].tolist()
        # the rules, one decision at a time: the truth of each decision's landmark, and whether a map landmark was
        # started from the measurement's own
        truth_of = dict(zip(p.landmark_ids.tolist(), env.oracle_view()[1].tolist()))
        decided = [(int(t), int(x)) for t, x in zip(origin, d) if x != DEFER]
        mapped = [t >= 0 and t in truth_of.values() for t, _ in decided]
        hand = [t >= 0 and truth_of[x] == t if x >= 0 else (t >= 0 and not m if x == NEW else t < 0)
                for (t, x), m in zip(decided, mapped)]
        assert correct.tolist() == hand
        kinds.update(zip((d[d != DEFER] >= 0).tolist(), correct.tolist()))  # (names a landmark, correct)
    assert kinds == {(True, True), (True, False), (False, True), (False, False)}


@pytest.mark.parametrize("kernels", ["numpy", "numba", "auto"])
def test_an_env_pickles_and_deep_copies_mid_episode(kernels):
    import copy
    import pickle

    oracle = agents.make("oracle")

    def started():
        env = gym.make("SlamGym/MdaCircle-v0", kernels=kernels, episode_steps=20).unwrapped
        env.reset(seed=4)
        for _ in range(5):
            env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
        return env

    for clone in (lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy):
        env = started()
        other = clone(env)
        assert other.kernels == kernels and other.backend.kernels is env.backend.kernels
        assert other.source.kernels is env.source.kernels
        steps = 0
        while True:  # the copy goes on exactly as the original
            a = env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
            b = other.step(Decisions(oracle.act(other.problem, truth=other.oracle_view())))
            assert a[1] == b[1] and np.array_equal(env.backend.x, other.backend.x)
            steps += 1
            if a[2]:
                break
        assert b[2] and steps == 15


@pytest.mark.parametrize("env_id, kwargs", [("SlamGym/Mrclam-v0", {"robot": 2, "episode_steps": 400}),
                                            ("SlamGym/VictoriaPark-v0", {"episode_steps": 300})])
def test_recorded_data_with_kernels_agree_with_numpy(env_id, kwargs, data_dir):
    nn = agents.make("nn")
    runs = []
    for kernels in ("numpy", "auto"):
        env = gym.make(env_id, kernels=kernels, data_dir=data_dir, **kwargs).unwrapped
        env.reset(seed=0)
        decisions, done = [], False
        while not done:
            d = nn.act(env.problem)
            decisions.append(np.asarray(d).copy())
            done = env.step(Decisions(d))[2]
        runs.append((decisions, env.backend.x.copy(), env.episode_metrics()))
    (da, xa, ma), (db, xb, mb) = runs
    assert len(da) == len(db) and all(np.array_equal(a, b) for a, b in zip(da, db))
    np.testing.assert_allclose(xb, xa, rtol=0, atol=1e-7)
    for key, value in ma.items():
        np.testing.assert_allclose(mb[key], value, rtol=1e-8, err_msg=key)


def test_action_rules_kernel_equals_the_numpy_rules(calls):
    rng = np.random.default_rng(11)
    seen = {"invalid": 0, "forced": 0, "conflicts": 0, "overflow": 0}
    for env in random_problems("SlamGym/MdaDense-v0", seeds=(0, 1), steps=120, clutter_density=0.05,
                               max_measurements=16, max_deferral=1):
        p = env.problem
        mask = env.action_masks().reshape(env.M, env.K + 3)
        actions = [rng.integers(0, env.K + 3, env.M),  # anything in the space: empty slots, DEFER at the limit
                   env.action_space.sample(mask=tuple(m.astype(np.int8) for m in mask)),
                   np.full(env.M, 0, dtype=np.uint8)]  # every slot its nearest candidate: conflicts
        for a in actions:
            env._kern = REF
            ref = env._resolve(p, a)
            env._kern = KERN
            fast = env._resolve(p, a)
            env._kern = REF
            assert fast[0].dtype == ref[0].dtype and np.array_equal(fast[0], ref[0])
            assert fast[1] == ref[1]
            for key in seen:
                seen[key] += ref[1][key] > 0
    assert all(v > 5 for v in seen.values()), seen
    assert calls["resolve_codes"] == 3 * 2 * 120
