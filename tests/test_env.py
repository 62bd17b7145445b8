"""The Gymnasium env: API conformance, determinism, decision rules, bad input, truth hygiene."""

import importlib.util
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agents
import slam_gym
import slam_gym.kernels
from slam_gym import CLUTTER, DEFER, NEW, Decisions
from slam_gym.datasets import DataNotFoundError

SIM_IDS = sorted(slam_gym.SIMULATED_ENVS)
SHORT = {"episode_steps": 30}
NEAR_START = {"landmarks": [[5.0, -18.0], [6.0, -16.5], [8.0, -22.0], [10.0, -19.0], [12.0, -17.0]]}


@pytest.mark.parametrize("env_id", slam_gym.env_ids())
def test_check_env_warnings_as_errors(env_id, data_dir):
    kwargs = {"episode_steps": 30} if env_id in SIM_IDS else {}
    if env_id in slam_gym.registration.LOG_ENVS:  # a log of one's own: a small one made here
        from recorded_logs import TOY_MODEL, toy_log

        kwargs = {"log": toy_log(), **TOY_MODEL}
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=False)


def rollout(env, seed, n=25):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    rewards = []
    for _ in range(n):
        obs, r, term, trunc, info = env.step(env.action_space.sample(mask=_mask_tuple(env)))
        out.append(obs)
        rewards.append(r)
        if term:
            break
    return out, rewards


def _mask_tuple(env):
    m = env.unwrapped.action_masks().reshape(env.unwrapped.M, -1)
    return tuple(row.astype(np.int8) for row in m)


@pytest.mark.parametrize("env_id", SIM_IDS)
def test_same_seed_same_episode_different_seed_different_world(env_id, data_dir):
    a, b = gym.make(env_id, **SHORT), gym.make(env_id, **SHORT)
    oa, ra = rollout(a, 7)
    ob, rb = rollout(b, 7)
    assert ra == rb
    for x, y in zip(oa, ob):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    oc, _ = rollout(gym.make(env_id, **SHORT), 8)
    assert any(not np.array_equal(x["meas"], y["meas"]) for x, y in zip(oa, oc))
    if env_id != "SlamGym/PhdSynthetic-v0":  # the PHD world is fixed; its noise and clutter change with the seed
        la, lc = a.unwrapped.source.landmarks.copy(), gym.make(env_id, **SHORT).unwrapped
        lc.reset(seed=8)
        assert not np.array_equal(la, lc.source.landmarks)


def test_observation_size_does_not_grow_with_the_map():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=80).unwrapped
    obs, _ = env.reset(seed=0)
    shapes = {k: v.shape for k, v in obs.items()}
    for _ in range(79):
        n = env.problem.n_measurements
        obs, *_ = env.step(Decisions(np.full(n, NEW)))
    assert env.problem.n_landmarks > 20
    assert {k: v.shape for k, v in obs.items()} == shapes


def test_codes_map_to_candidates_new_clutter_defer():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=40, clutter_density=0.0).unwrapped
    env.reset(seed=1, options=NEAR_START)
    oracle = agents.make("oracle")
    for _ in range(5):  # build a map
        env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
    p = env.problem
    d = oracle.act(p, truth=env.oracle_view())
    codes = env.encode(d)
    K = env.K
    for i, di in enumerate(d):
        if di >= 0:
            assert codes[i] < K and env._cand_cols[i, codes[i]] == p.column(di)
        else:
            assert codes[i] == {NEW: K, CLUTTER: K + 1, DEFER: K + 2}[int(di)]
    mask = env.action_masks().reshape(env.M, K + 3)
    assert mask[np.arange(env.M), codes].all()
    n_before = env.backend.lm_ids.size
    env.step(codes)  # the same decisions through the Gym action
    assert env.backend.lm_ids.size >= n_before


def test_encode_codes_and_errors():
    env = gym.make("SlamGym/MdaDense-v0", episode_steps=80, clutter_density=0.05, max_measurements=12).unwrapped
    env.reset(seed=2)
    oracle, seen_overflow, seen_outside = agents.make("oracle"), 0, 0
    for _ in range(60):
        p = env.problem
        d = oracle.act(p, truth=env.oracle_view())
        # the same codes as through the general look-up, also with more measurements than slots
        np.testing.assert_array_equal(env.encode(d), env._codes_for(p.validate(d)))
        seen_overflow += bool(np.count_nonzero(d[env.M:] >= 0))  # landmark decisions beyond the slots
        if p.n_landmarks and p.n_measurements:
            with pytest.raises(ValueError, match="unknown decisions"):
                env.encode(np.full(p.n_measurements, int(p.landmark_ids.max()) + 7))
            lm = (d[:env.M] >= 0).nonzero()[0]
            outside = [c for c in range(p.n_landmarks) if lm.size and c not in env._cand_cols[lm[0]]]
            if outside:
                seen_outside += 1
                bad = d.copy()
                bad[lm[0]] = p.landmark_ids[outside[0]]
                with pytest.raises(ValueError, match="is not among the"):
                    env.encode(bad)
        with pytest.raises(ValueError, match="decisions"):
            env.encode(np.full(p.n_measurements + 1, CLUTTER))
        env.step(Decisions(d))
    assert seen_overflow > 3 and seen_outside > 10


def test_contradictory_decisions_follow_the_documented_rules():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=40, clutter_density=0.0, max_deferral=1).unwrapped
    env.reset(seed=3, options=NEAR_START)
    oracle = agents.make("oracle")
    for _ in range(4):
        env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
    p = env.problem
    assert p.n_measurements >= 2 and p.n_landmarks >= 2
    # every measurement claims the same landmark: one keeps it, the others become CLUTTER (conflicts), except that
    # measurements outside that landmark's gate count as gated_out.
    lid = int(p.landmark_ids[0])
    _, _, _, _, info = env.step(Decisions(np.full(p.n_measurements, lid)))
    gated = p.gated[:, 0]
    assert info["gated_out"] == int((~gated).sum())
    assert info["conflicts"] == max(int(gated.sum()) - 1, 0)
    # an empty candidate slot is CLUTTER and counted
    p = env.problem
    act = np.full(env.M, env.K + 1)
    act[: p.n_measurements] = env.K - 1
    empty = (env._cand_cols[: p.n_measurements, env.K - 1] < 0).sum()
    _, _, _, _, info = env.step(act)
    assert info["invalid"] == empty
    # DEFER past the limit is forced to CLUTTER
    p = env.problem
    env.step(Decisions(np.full(p.n_measurements, DEFER)))
    p = env.problem
    old = int((~p.can_defer).sum())
    assert old > 0
    _, _, _, _, info = env.step(Decisions(np.full(p.n_measurements, DEFER)))
    assert info["forced"] == old


def test_bad_actions_raise_and_leave_the_env_usable():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=30).unwrapped
    env.reset(seed=0)
    state = (env.backend.x.copy(), env.backend.frame, env.problem.n_measurements)
    M, K = env.M, env.K
    bad = [
        (np.zeros(M - 1, dtype=np.int64), "shape"),
        (np.zeros(M, dtype=np.float64), "integer"),
        (np.full(M, K + 3), r"\[0, 7\)"),
        (np.full(M, -1), r"\[0, 7\)"),
        (Decisions(np.zeros(env.problem.n_measurements + 1, dtype=np.int64)), "one per pending"),
        (Decisions(np.full(env.problem.n_measurements, 999)), "unknown decisions"),
    ]
    for action, msg in bad:
        with pytest.raises(ValueError, match=msg):
            env.step(action)
        assert env.backend.frame == state[1] and env.problem.n_measurements == state[2]
        np.testing.assert_array_equal(env.backend.x, state[0])
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)


def test_bad_reset_options_and_scenario_parameters():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=30).unwrapped
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"landmark": []})
    with pytest.raises(ValueError, match="landmarks"):
        env.reset(seed=0, options={"landmarks": np.zeros((3, 3))})
    obs, _ = env.reset(seed=0, options={"landmarks": [[5.0, -15.0], [0.0, 0.0]]})  # still usable
    np.testing.assert_array_equal(env.source.landmarks, [[5.0, -15.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match="unknown scenario parameter.*clutter_densty"):
        gym.make("SlamGym/MdaCircle-v0", clutter_densty=0.1)
    with pytest.raises(ValueError, match="Scenario.p_detect"):
        gym.make("SlamGym/MdaCircle-v0", p_detect=1.5)
    with pytest.raises(ValueError, match="Scenario.max_deferral"):
        gym.make("SlamGym/MdaCircle-v0", max_deferral=-1)


def test_missing_data_file_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("SLAM_GYM_DATA", str(tmp_path))
    with pytest.raises(DataNotFoundError, match="Environment_SLAM.mat") as exc:
        gym.make("SlamGym/PhdSynthetic-v0")
    assert "PHD-SLAM-3.0" in str(exc.value)  # says where to download it


def test_info_is_truth_free_unless_asked():
    plain = gym.make("SlamGym/MdaCircle-v0", episode_steps=5)
    _, info = plain.reset(seed=0)
    assert not {"origin", "truth_action", "correct", "episode_metrics"} & set(info)
    for _ in range(5):
        _, _, term, _, info = plain.step(plain.action_space.sample())
    assert term and info["episode_metrics"] is None
    truthful = gym.make("SlamGym/MdaCircle-v0", episode_steps=5, expose_truth=True)
    _, info = truthful.reset(seed=0)
    assert info["origin"].shape == (truthful.unwrapped.problem.n_measurements,)
    assert info["truth_action"].shape == (truthful.unwrapped.M,)
    obs, r, *_ = truthful.step(info["truth_action"])
    assert r > 0


def test_oracle_codes_score_full_reward():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=50, expose_truth=True)
    _, info = env.reset(seed=4)
    done = False
    correct = []
    while not done:
        _, r, done, _, info = env.step(info["truth_action"])
        correct.extend(info["correct"])
    # the oracle misses only landmark returns that fall outside their landmark's gate (or beyond K candidates)
    assert np.mean(correct) > 0.97
    m = info["episode_metrics"]
    assert m["assoc_tnr"] == 1.0 and m["assoc_tpr"] > 0.95


def test_reward_scores_decisions_against_truth():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=10, expose_truth=True).unwrapped
    _, info = env.reset(seed=0)
    origin = info["origin"]
    n = origin.size
    d = np.where(origin >= 0, NEW, CLUTTER)  # the correct first-frame decisions
    _, r, *_ = env.step(Decisions(d))
    assert r == pytest.approx(n)
    origin = env.oracle_view()[0]
    d = np.full(origin.size, DEFER)
    _, r, _, _, info = env.step(Decisions(d))
    assert r == pytest.approx(-env.scenario.defer_cost * origin.size)
    origin = env.oracle_view()[0]
    wrong = np.where(origin >= 0, CLUTTER, NEW)
    _, r, *_ = env.step(Decisions(wrong))
    n_lm, n_false = int((origin >= 0).sum()), int((origin < 0).sum())
    assert r == pytest.approx(-n_lm - 0.5 * n_false)


def test_render_rgb_array():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=10, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 5  # something is drawn


def test_vector_env_rollout_with_masks():
    envs = gym.make_vec("SlamGym/MdaCircle-v0", num_envs=2, vectorization_mode="sync", episode_steps=15)
    obs, _ = envs.reset(seed=[0, 1])
    assert obs["meas"].shape == (2, envs.single_observation_space["meas"].shape[0], 3)
    for _ in range(20):  # runs through the automatic reset at the end of an episode
        masks = obs["action_mask"].astype(bool)
        act = np.where(masks[..., -2], masks.shape[-1] - 2, 0)  # CLUTTER everywhere: always allowed
        obs, rew, term, trunc, info = envs.step(act)
        assert rew.shape == (2,)
    envs.close()


def _loop_oracle(p, origin, lm_truth):
    out = np.full(p.n_measurements, CLUTTER)
    for i, t in enumerate(origin):
        if t < 0:
            continue
        cols = np.flatnonzero(lm_truth == t)
        if cols.size == 0:
            out[i] = NEW
            continue
        ok = cols[p.gated[i, cols]]
        if ok.size:
            out[i] = p.landmark_ids[ok[np.argmin(p.d2[i, ok])]]
    return out


@pytest.mark.parametrize("n_candidates", [1, 2])
def test_vectorised_observation_and_oracle_match_per_measurement_loops(n_candidates):
    """Candidate slots (the K nearest gated landmarks, nearest first) and oracle decisions against plain loops,
    along a rollout in the dense world (many candidates per measurement)."""
    from slam_gym.observation import encode_observation
    from slam_gym.oracle import oracle_decisions

    env = gym.make("SlamGym/MdaDense-v0", episode_steps=80, n_candidates=n_candidates, max_range=40.0,
                   max_measurements=128).unwrapped
    agent = agents.make("nn")
    env.reset(seed=3)
    M, K = env.M, env.K
    many = 0
    done = False
    while not done:
        p = env.problem
        obs, cand_cols = encode_observation(p, M, K)
        for i in range(min(p.n_measurements, M)):
            ref = p.candidates(i)
            many += ref.size >= 2  # the order of the candidates, or which are left out, matters
            ref = ref[:K]
            np.testing.assert_array_equal(cand_cols[i, : ref.size], ref)
            assert np.all(cand_cols[i, ref.size:] == -1)
            np.testing.assert_allclose(obs["cand_d2"][i, : ref.size], p.d2[i, ref].astype(np.float32))
            np.testing.assert_array_equal(obs["action_mask"][i, :K], cand_cols[i] >= 0)
        origin, lm_truth = env.oracle_view()
        np.testing.assert_array_equal(oracle_decisions(p, origin, lm_truth), _loop_oracle(p, origin, lm_truth))
        _, _, done, _, _ = env.step(Decisions(agent.act(p)))
    assert many > 50


def test_scenario_values_that_would_poison_a_run_are_refused():
    for kw, field in [(dict(initial_pose=(np.nan, -20.0, 0.0)), "initial_pose"),
                      (dict(control_noise=(np.inf, 0.05)), "control_noise"),
                      (dict(pose_noise=(np.nan, 1e-3, 1e-4)), "pose_noise"),
                      (dict(world_box=(-np.inf, np.inf, -25.0, 25.0)), "world_box"),
                      (dict(path="waypoints", waypoints=((0.0, 0.0), (np.nan, 1.0))), "waypoints"),
                      (dict(p_detect="0.9"), "p_detect"), (dict(clutter_rate="5"), "clutter_rate"),
                      (dict(dt=True), "dt")]:
        with pytest.raises(ValueError, match=f"Scenario.{field}"):
            gym.make("SlamGym/MdaCircle-v0", **kw)
    env = gym.make("SlamGym/MdaCircle-v0", initial_pose=np.array([0.0, -20.0, 0.0]))  # arrays become tuples
    assert env.unwrapped.scenario.initial_pose == (0.0, -20.0, 0.0)


def test_a_world_of_moving_objects_only_is_scored():
    """Every return from a moving object and no landmark or clutter in the map: the scoring tables still work."""
    env = gym.make("SlamGym/MdaDynamic-v0", n_landmarks=0, clutter_density=0.0, episode_steps=20,
                   expose_truth=True).unwrapped
    env.reset(seed=3)
    for _ in range(20):  # frames 0-19
        n = env.problem.n_measurements
        _, r, term, _, info = env.step(Decisions(np.full(n, NEW, dtype=np.int64)))
        assert r == -0.5 * len(info["correct"])  # every decided return is a moving object's: NEW is spurious
    assert term and env.metrics.false_total > 0 and env.metrics.landmark_total == 0


def test_nothing_is_left_undecided_at_the_end_of_an_episode():
    """On the last frame nothing may be deferred: an agent that defers whatever it can still has every measurement
    of the episode decided and scored."""
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=4, expose_truth=True).unwrapped
    obs, info = env.reset(seed=0)
    generated = info["n_pending"]
    done, last_mask = False, None
    while not done:
        p = env.problem
        if p.frame == 3:
            assert not p.can_defer.any()
            last_mask = env.action_masks().reshape(env.M, env.K + 3)[:, env.K + 2]
        d = np.where(p.can_defer, DEFER, CLUTTER).astype(np.int64)
        _, _, done, _, info = env.step(Decisions(d))
        generated += 0 if done else int(np.count_nonzero(env.problem.z_frame == env.problem.frame))
    assert last_mask is not None and not last_mask.any()
    m = env.metrics
    assert m.landmark_total + m.false_total == generated > 0
    assert env.backend.n_pending == 0 and info["forced"] == 0


def test_a_step_that_fails_part_way_ends_the_episode(monkeypatch):
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=30).unwrapped
    env.reset(seed=0)
    from slam_gym.backend import BackendError

    def fail(decisions):
        raise BackendError("innovation covariance of 1 measurement(s) is not positive definite")

    monkeypatch.setattr(env.backend, "apply", fail)
    clutter = lambda: Decisions(np.full(env.problem.n_measurements, CLUTTER, dtype=np.int64))  # noqa: E731
    with pytest.raises(BackendError):
        env.step(clutter())
    monkeypatch.undo()
    with pytest.raises(RuntimeError, match="failed part-way.*BackendError.*call reset"):
        env.step(clutter())
    env.reset(seed=0)  # a reset starts over
    env.step(clutter())


def test_caller_arrays_are_not_aliased():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=30).unwrapped
    lms = np.array([[5.0, -15.0], [0.0, 0.0]])
    env.reset(seed=0, options={"landmarks": lms})
    lms[:] = 1000.0
    np.testing.assert_array_equal(env.map_truth() if env.map_truth().size else env.source.landmarks,
                                  env.source.landmarks)
    np.testing.assert_array_equal(env.source.landmarks, [[5.0, -15.0], [0.0, 0.0]])


def test_unsigned_decisions_beyond_int64_are_refused():
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=30).unwrapped
    env.reset(seed=0)
    n = env.problem.n_measurements
    with pytest.raises(ValueError, match="not a landmark id or a decision code"):
        Decisions(np.full(n, 2**64 - 2, dtype=np.uint64))
    with pytest.raises(ValueError, match="unknown decision"):
        env.problem.validate(np.full(n, 2**64 - 1, dtype=np.uint64))


def test_a_hand_built_problem_with_inconsistent_shapes_is_refused():
    import dataclasses

    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=20).unwrapped
    env.reset(seed=0, options=NEAR_START)
    oracle = agents.make("oracle")
    for _ in range(5):
        env.step(Decisions(oracle.act(env.problem, truth=env.oracle_view())))
    p = env.problem
    assert p.n_landmarks > 1 and p.n_measurements > 1
    for name in ("landmark_confirmed", "d2", "S", "z_pose_index", "state_cov", "p_detect"):
        a = getattr(p, name)
        with pytest.raises(ValueError, match=rf"AssociationProblem\.{name} must have shape"):
            dataclasses.replace(p, **{name: a[:-1]})
    with pytest.raises(ValueError, match=r"AssociationProblem\.z must have shape \(n, 2\)"):
        dataclasses.replace(p, z=p.z[:, 0])
    assert dataclasses.replace(p, d2=p.d2 + 1.0).n_landmarks == p.n_landmarks  # right shapes pass


@pytest.mark.parametrize("bad", ["fortran", "NUMBA", None, 1])
def test_unknown_kernels_value_is_a_clear_error(bad):
    with pytest.raises(ValueError, match=r"kernels must be one of \['auto', 'numpy', 'numba'\]"):
        gym.make("SlamGym/MdaCircle-v0", kernels=bad)


def test_missing_numba_says_what_to_install_and_auto_falls_back_with_one_warning(monkeypatch):
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba now raises ImportError
    monkeypatch.setattr(slam_gym.kernels, "_loaded", {})
    monkeypatch.setattr(slam_gym.kernels, "_warned", False)
    with pytest.raises(ImportError, match=r"pip install numba"):
        gym.make("SlamGym/MdaCircle-v0", kernels="numba")
    with pytest.warns(RuntimeWarning, match="numba does not import") as caught:
        env = gym.make("SlamGym/MdaCircle-v0").unwrapped  # the default, "auto"
    assert len(caught) == 1 and env.backend.kernels.name == "numpy" and env.kernels == "auto"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per process: a second env warns no more
        assert gym.make("SlamGym/MdaCircle-v0").unwrapped.backend.kernels.name == "numpy"


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba is a core dependency")
def test_the_default_is_the_compiled_kernels_where_numba_imports():
    env = gym.make("SlamGym/MdaCircle-v0").unwrapped
    assert env.kernels == "auto"
    assert env.backend.kernels is env.source.kernels is slam_gym.kernels.load("numba")
    assert slam_gym.kernels.select(None) is slam_gym.kernels.load("numba")
    assert gym.make("SlamGym/MdaCircle-v0", kernels="numpy").unwrapped.backend.kernels.name == "numpy"


def test_the_encoder_and_the_oracle_are_still_importable_from_env():
    """They moved to slam_gym.observation and slam_gym.oracle; users' ``from slam_gym.env import ...`` keeps working."""
    import slam_gym.env
    import slam_gym.observation
    import slam_gym.oracle

    assert slam_gym.env.encode_observation is slam_gym.observation.encode_observation
    assert slam_gym.env.oracle_decisions is slam_gym.oracle.oracle_decisions
    assert {"encode_observation", "oracle_decisions"} <= set(slam_gym.env.__all__)
    env = gym.make("SlamGym/MdaCircle-v0", max_measurements=7, n_candidates=3, max_deferral=2).unwrapped
    assert env.observation_space == slam_gym.observation.observation_space(7, 3, 2)
    assert env.observation_space["action_mask"].shape == (7, 6) and env.observation_space["meas"].high[0, 2] == 2


def test_kernels_arguments_of_the_lower_level_pieces():
    from slam_gym.backend import EkfSlamBackend
    from slam_gym.observation import encode_observation
    from slam_gym.scenarios import get_preset
    from slam_gym.sources import SimulatedSource

    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=20).unwrapped
    env.reset(seed=0)
    p = env.problem
    ref = encode_observation(p, env.M, env.K)
    for k in (None, "numpy"):
        obs, cols = encode_observation(p, env.M, env.K, k)
        assert all(np.array_equal(obs[key], ref[0][key]) for key in obs) and np.array_equal(cols, ref[1])
    for bad in ("fortran", 3, object()):
        with pytest.raises(ValueError, match="kernels must be one of"):
            encode_observation(p, env.M, env.K, bad)
        with pytest.raises(ValueError, match="kernels must be one of"):
            SimulatedSource(get_preset("MdaCircle"), kernels=bad)
        with pytest.raises(ValueError, match="kernels must be one of"):
            EkfSlamBackend(motion_model=env.backend.motion_model, sensor_model=env.backend.sensor_model,
                           R=np.eye(2), Q=np.eye(2), pose_noise=np.eye(3), gate=9.0, max_deferral=2,
                           confirm_after=3, sensor=env.sensor, p_detect=0.9, clutter_density=0.0, clutter_rate=0.0,
                           dt=0.1, kernels=bad)


@pytest.mark.parametrize("kernels", ["numpy", "auto"])
def test_wrong_and_unassociated_returns_add_up_to_the_missed_ones(kernels):
    """A scripted episode that associates some mapped landmarks' returns with another landmark and leaves others
    unassociated: the env's wrong_assoc_pct and unassoc_pct equal a count by hand and add up to missed_assoc_pct."""
    # landmarks dense enough (200 on the circle's 50 x 50 m) that a return's next-best landmark is sometimes gated
    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=80, n_landmarks=200, kernels=kernels).unwrapped
    env.reset(seed=3)
    n_mapped = n_wrong = n_unassoc = k = 0
    done = False
    while not done:
        p = env.problem
        origin, lm_truth = env.oracle_view()
        d = slam_gym.env.oracle_decisions(p, origin, lm_truth).copy()
        for i in np.flatnonzero(d >= 0):  # of the truthful associations, one in three goes to the next-best landmark,
            k += 1  # one in six to CLUTTER and one in six to NEW
            if k % 3 == 0:
                d2 = p.d2[i].copy()
                d2[p.columns(d[i:i + 1])[0]] = np.inf
                if d2.min() <= p.gate:
                    d[i] = p.landmark_ids[int(np.argmin(d2))]
            elif k % 3 == 1:
                d[i] = CLUTTER if k % 2 else NEW
        _, _, done, _, _ = env.step(Decisions(d))
        _, decided, _, _ = env._last_decided  # as the env resolved them (conflicts, gates)
        mapped = (origin >= 0) & np.isin(origin, lm_truth)
        named = decided >= 0
        truth_of = np.full(decided.shape, -9)
        truth_of[named] = lm_truth[p.columns(decided[named])]
        n_mapped += int(np.count_nonzero(mapped & (decided != DEFER)))
        n_wrong += int(np.count_nonzero(mapped & named & (truth_of != origin)))
        n_unassoc += int(np.count_nonzero(mapped & (decided < 0) & (decided != DEFER)))
    m = env.episode_metrics()
    assert n_wrong > 5 and n_unassoc > 5
    assert m["wrong_assoc_pct"] == pytest.approx(100 * n_wrong / n_mapped, rel=1e-12)
    assert m["unassoc_pct"] == pytest.approx(100 * n_unassoc / n_mapped, rel=1e-12)
    assert m["wrong_assoc_pct"] + m["unassoc_pct"] == pytest.approx(m["missed_assoc_pct"], rel=1e-12)
    assert m["gospa_observed"] == m["gospa"]  # MdaCircle scores GOSPA against the observed landmarks already
