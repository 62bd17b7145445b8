"""Recorded data sets as envs (slam_gym.recorded): registration without data, Gym conformance, determinism, the replay
(zero-order hold, interpolation, truth labels) and the conventions (the oracle's pose error stays small).

The readers' row counts are tested in test_datasets.py; here only what the replay adds.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agents
import slam_gym
from slam_gym import Decisions
from slam_gym.datasets import DATASETS, DataNotFoundError, load_mrclam, load_victoria_park
from slam_gym.evaluation import run_episode
from slam_gym.models import wrap_angle
from slam_gym.recorded import (
    GPS_MATCH_WINDOW,
    MrclamSource,
    MRCLAM_SCENARIO,
    VictoriaParkSource,
    VICTORIA_PARK_SCENARIO,
    interpolate_poses,
    zero_order_hold,
)
from slam_gym.reproduce.real_data import known_map_localisation
from slam_gym.sources import ORIGIN_CLUTTER, ORIGIN_MOVING

IDS = ["SlamGym/Mrclam-v0", "SlamGym/VictoriaPark-v0"]
SHORT = {"episode_steps": 25}


# ---------------------------------------------------------------------------------------------------------------------
# Without data
# ---------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id, dataset", [(IDS[0], "mrclam7"), (IDS[1], "victoria_park")])
def test_ids_register_without_data_and_make_says_where_to_download(env_id, dataset, monkeypatch, tmp_path):
    monkeypatch.setenv("SLAM_GYM_DATA", str(tmp_path))
    assert env_id in slam_gym.env_ids()
    with pytest.raises(DataNotFoundError) as err:
        gym.make(env_id)
    msg = str(err.value)
    assert DATASETS[dataset].url in msg
    assert str(tmp_path) in msg  # where to put the files


# ---------------------------------------------------------------------------------------------------------------------
# Gym conformance and determinism
# ---------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_warnings_as_errors(env_id, data_dir):
    env = gym.make(env_id, **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def _rollout(env, seed, n=20):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out, rewards = [obs], []
    for _ in range(n):
        mask = env.unwrapped.action_masks().reshape(env.unwrapped.M, -1)
        obs, r, term, trunc, _ = env.step(env.action_space.sample(mask=tuple(m.astype(np.int8) for m in mask)))
        out.append(obs)
        rewards.append(r)
        if term:
            break
    return out, rewards


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode(env_id, data_dir):
    kw = dict(SHORT, clutter_rate=2.0)  # MRCLAM adds no clutter by default
    (oa, ra), (ob, rb) = _rollout(gym.make(env_id, **kw), 3), _rollout(gym.make(env_id, **kw), 3)
    assert ra == rb
    for x, y in zip(oa, ob):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    oc, _ = _rollout(gym.make(env_id, **kw), 4)
    assert any(not np.array_equal(x["meas"], y["meas"]) for x, y in zip(oa, oc))  # clutter and order follow the seed


@pytest.mark.parametrize("env_id", IDS)
def test_episode_steps_limits_the_episode_and_bad_values_are_refused(env_id, data_dir):
    env = gym.make(env_id, episode_steps=5).unwrapped
    env.reset(seed=0)
    steps, term = 0, False
    while not term:
        _, _, term, _, _ = env.step(Decisions(np.full(env.problem.n_measurements, slam_gym.CLUTTER)))
        steps += 1
    assert steps == 5 == env.scenario.episode_steps
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="episode_steps"):
            gym.make(env_id, episode_steps=bad)
    with pytest.raises(ValueError, match=r"episode_steps=100000: the log has only \d+ frames"):
        gym.make(env_id, episode_steps=100_000)  # more than the log has: refused, not played as the whole log
    with pytest.raises(ValueError, match="unknown scenario parameter"):
        gym.make(env_id, no_such_field=1)
    with pytest.raises(ValueError, match="landmarks are fixed"):
        env.reset(seed=0, options={"landmarks": [[0.0, 0.0]]})


@pytest.mark.parametrize("env_id", IDS)
def test_the_filters_keywords_reach_the_problem(env_id, data_dir):
    """false_return_rate, the p_D model (a Scenario field and a callable) and gospa_c on the data-set envs; the
    same keywords on a simulated env and on a log of one's own: test_recorded_log.py."""
    env = gym.make(env_id, false_return_rate=0.4, p_detect=0.3, p_detect_model="constant", gospa_c=0.5,
                   **SHORT).unwrapped
    env.reset(seed=0)
    for _ in range(5):
        env.step(Decisions(np.full(env.problem.n_measurements, slam_gym.NEW)))
    p = env.problem
    assert p.clutter_rate == 0.4 and p.clutter_density == pytest.approx(0.4 / env.scenario.footprint_area)
    assert env.gospa_c == 0.5
    seen = p.p_detect > 0
    assert seen.any() and np.all(p.p_detect[seen] == 0.3)
    env = gym.make(env_id, p_detect_fn=lambda r: np.exp(-r / 10.0), **SHORT).unwrapped
    env.reset(seed=0)
    for _ in range(5):
        env.step(Decisions(np.full(env.problem.n_measurements, slam_gym.NEW)))
    p = env.problem
    seen = p.p_detect > 0
    np.testing.assert_allclose(p.p_detect[seen], np.exp(-p.z_pred[0, seen, 0] / 10.0), rtol=1e-12)
    with pytest.raises(ValueError, match="gospa_c"):
        gym.make(env_id, gospa_c=-1.0)


# ---------------------------------------------------------------------------------------------------------------------
# Replay helpers
# ---------------------------------------------------------------------------------------------------------------------


def test_zero_order_hold_segments_by_hand():
    ti = np.array([0.5, 1.0, 1.0, 2.5])  # the second sample at 1.0 wins
    u = np.array([[1.0, 0.1], [9.0, 9.0], [2.0, 0.2], [3.0, 0.3]])
    tf = np.array([0.0, 1.2, 3.0])
    seg, c, dt = zero_order_hold(ti, u, tf)
    np.testing.assert_array_equal(seg, [0, 0, 3, 5])
    np.testing.assert_allclose(dt, [0.5, 0.5, 0.2, 1.3, 0.5])
    np.testing.assert_array_equal(c, [[0, 0], [1, 0.1], [2, 0.2], [2, 0.2], [3, 0.3]])  # 0 before the first sample
    seg, c, dt = zero_order_hold(ti, u, tf, max_dt=0.5)
    np.testing.assert_array_equal(seg, [0, 0, 3, 7])
    np.testing.assert_allclose(dt, [0.5, 0.5, 0.2, 1.3 / 3, 1.3 / 3, 1.3 / 3, 0.5])
    np.testing.assert_array_equal(c[3:6], [[2, 0.2]] * 3)
    with pytest.raises(ValueError, match="strictly increasing"):
        zero_order_hold(ti, u, np.array([0.0, 0.0]))


def test_interpolate_poses_wraps_heading_and_leaves_gaps_empty():
    t = np.array([0.0, 1.0, 2.0, 10.0])
    p = np.array([[0.0, 0.0, 3.0], [1.0, 2.0, -3.0], [2.0, 2.0, -3.0], [3.0, 2.0, -3.0]])
    q = interpolate_poses(t, p, np.array([0.5, 1.5, 5.0, -1.0, 11.0]), max_gap=1.0)
    np.testing.assert_allclose(q[0, :2], [0.5, 1.0])
    assert abs(wrap_angle(q[0, 2] - np.pi)) < 1e-12  # across +-pi, not through 0
    np.testing.assert_allclose(q[1], [1.5, 2.0, -3.0])
    assert np.isnan(q[2:]).all()
    # a query at a sample is that sample, even beside a long gap
    np.testing.assert_allclose(interpolate_poses(t, p, np.array([2.0, 10.0]), max_gap=1.0)[:, :2], [[2, 2], [3, 2]])


# ---------------------------------------------------------------------------------------------------------------------
# MRCLAM
# ---------------------------------------------------------------------------------------------------------------------


def test_mrclam_truth_comes_from_the_barcodes_and_never_reaches_the_agent(data_dir):
    data = load_mrclam(3, path=data_dir)
    src = MrclamSource(data, MRCLAM_SCENARIO)
    origin = np.concatenate([src.frame_origins(k) for k in range(src.n_frames)])
    kept = np.isin(data.meas_times, src.times)
    subj = data.meas_subjects[kept]
    assert origin.size == subj.size
    lm = np.flatnonzero(origin >= 0)
    np.testing.assert_array_equal(data.landmark_subjects[origin[lm]], subj[lm])
    np.testing.assert_array_equal(origin == ORIGIN_MOVING, np.isin(subj, data.robot_subjects))
    np.testing.assert_array_equal(origin == ORIGIN_CLUTTER, subj == 0)
    assert (subj == 0).sum() == 9  # robot 3 has the data set's nine misread barcodes
    # the first pose is Vicon at the first image; inputs cover the time between images
    np.testing.assert_allclose(src.initial_pose, interpolate_poses(data.gt_times, data.gt_poses, src.times[:1])[0])
    for k in (1, 100, src.n_frames - 1):
        s0, s1 = src.seg_start[k], src.seg_start[k + 1]
        assert src.dts[s0:s1].sum() == pytest.approx(src.times[k] - src.times[k - 1], abs=1e-9)
        assert src.dts[s0:s1].max() <= 0.01 + 1e-12
    env = gym.make("SlamGym/Mrclam-v0", robot=3, **SHORT).unwrapped
    obs, info = env.reset(seed=0)
    p = env.problem
    assert p.z.shape[1] == 2 and obs["meas"].shape[1] == 3  # range, bearing (and age): no barcode column
    assert "origin" not in info
    assert p.clutter_rate == pytest.approx(env.source.recorded_false_rate)  # the data's own false returns
    assert p.clutter_rate > 0
    # a model fact of the whole log: the frames an episode replays do not change it (it must not tell their truth)
    whole = gym.make("SlamGym/Mrclam-v0", robot=3).unwrapped
    one = gym.make("SlamGym/Mrclam-v0", robot=3, episode_steps=1).unwrapped
    assert one.backend.clutter_rate == whole.backend.clutter_rate == p.clutter_rate
    with pytest.raises(ValueError, match=r"MRCLAM data set must be an integer in 1\.\.9"):
        gym.make("SlamGym/Mrclam-v0", dataset=[7])
    assert gym.make("SlamGym/Mrclam-v0", robot=3, gospa_c=np.float32(1.0), **SHORT).unwrapped.gospa_c == 1.0


def test_an_agents_own_map_is_scored_with_the_envs_gospa_cut_off(data_dir):
    """run_episode scores a PHD agent's own map with the env's c (MRCLAM: 1 m), as the env scores the back-end's."""
    from slam_gym.evaluation import run_episode
    from slam_gym.metrics import gospa

    import agents

    env = gym.make("SlamGym/Mrclam-v0", robot=2, episode_steps=150)
    agent = agents.make("phd3")
    row = run_episode(env, agent, seed=0)
    assert row["estimator"] == "agent"
    base = env.unwrapped
    own_map = np.asarray(agent.estimate()[1]).reshape(-1, 2)
    assert row["gospa"] == pytest.approx(gospa(base.map_truth(), own_map, c=1.0)["gospa"])
    assert row["gospa"] < gospa(base.map_truth(), own_map, c=20.0)["gospa"]


@pytest.mark.parametrize("robot", [1, 4])
def test_mrclam_models_and_conventions_track_vicon_on_the_known_map(robot, data_dir):
    """With the true map and the barcode associations the models follow Vicon to the sensor's accuracy; a wrong
    bearing sign, heading convention, time base or input hold would put this far off."""
    src = MrclamSource(load_mrclam(robot, path=data_dir), MRCLAM_SCENARIO, max_frames=800)
    poses, rejected = known_map_localisation(src)
    err = poses[:, :2] - src.true_poses[:, :2]
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.25
    assert np.sqrt(np.mean(wrap_angle(poses[:, 2] - src.true_poses[:, 2]) ** 2)) < 0.1
    assert rejected < 0.02
    # the command delay is part of that fit: without it the turn residuals double and more detections fail the gate
    late = MrclamSource(load_mrclam(robot, path=data_dir), MRCLAM_SCENARIO, max_frames=800, command_delay=0.0)
    assert known_map_localisation(late)[1] >= rejected


def test_mrclam_oracle_slam_tracks_vicon(data_dir):
    env = gym.make("SlamGym/Mrclam-v0", robot=3, episode_steps=300)
    row = run_episode(env, agents.make("oracle"), seed=0)
    assert row["pos_rmse"] < 0.3 and row["heading_rmse"] < 0.1
    assert row["assoc_tpr"] > 0.95 and row["assoc_tnr"] == 1.0
    assert np.isfinite(row["gospa"]) and row["gospa"] <= 2.0  # c = 1 m: at most 8 of the seen landmarks missing


# ---------------------------------------------------------------------------------------------------------------------
# Victoria Park
# ---------------------------------------------------------------------------------------------------------------------


def test_victoria_park_frames_truth_and_reference_labels(data_dir):
    data = load_victoria_park(data_dir)
    sc = VICTORIA_PARK_SCENARIO
    a = VictoriaParkSource(data, sc, max_frames=40)
    b = VictoriaParkSource(data, sc, max_frames=80)
    assert a.n_frames == 40 and b.n_frames == 80
    z = a.detections
    assert (z[:, 0] <= 50).all() and (np.abs(z[:, 1]) <= np.deg2rad(85)).all()
    # labels are causal: a longer replay starts with the shorter one's labels
    for k in range(40):
        np.testing.assert_array_equal(a.frame_origins(k), b.frame_origins(k))
        assert (a.frame_origins(k) >= 0).all()
    # pose truth: GPS within 25 ms, position only
    fix = np.isfinite(b.true_poses[:, 0])
    assert fix.any() and np.isnan(b.true_poses[:, 2]).all()
    for k in np.flatnonzero(fix):
        j = np.argmin(np.abs(data.gps_times - b.times[k]))
        assert abs(data.gps_times[j] - b.times[k]) <= GPS_MATCH_WINDOW
        np.testing.assert_array_equal(b.true_poses[k, :2], data.gps[j])
    assert b.landmarks is None


def test_victoria_park_reference_labels_belong_to_the_source(data_dir):
    """Each source computes its own reference (no module-level cache): two sources of one replay agree label for
    label, and a longer one starts with the shorter one's labels (the labels are causal)."""
    data = load_victoria_park(data_dir)
    short = VictoriaParkSource(data, VICTORIA_PARK_SCENARIO, max_frames=30)
    again = VictoriaParkSource(data, VICTORIA_PARK_SCENARIO, max_frames=30)
    long = VictoriaParkSource(data, VICTORIA_PARK_SCENARIO, max_frames=60)
    assert short.reference is not again.reference
    for k in range(30):
        np.testing.assert_array_equal(short.frame_origins(k), again.frame_origins(k))
        np.testing.assert_array_equal(short.frame_origins(k), long.frame_origins(k))
    starts = long.reference.det_start
    assert starts.shape == (61,) and not starts.flags.writeable


def test_victoria_park_clutter_is_known_and_no_map_truth(data_dir):
    env = gym.make("SlamGym/VictoriaPark-v0", episode_steps=200, clutter_rate=5.0)
    row = run_episode(env, agents.make("oracle"), seed=1)
    assert np.isnan(row["gospa"]) and np.isnan(row["heading_rmse"])
    assert row["assoc_tnr"] == 1.0  # the added clutter is labelled exactly
    assert row["assoc_tpr"] > 0.97  # the oracle replays the reference (less what the reference left unresolved)
    assert row["pos_rmse"] < 3.0  # against GPS: a few metres at most
    p = env.unwrapped.problem
    assert p.clutter_rate == 5.0
    assert p.clutter_density == pytest.approx(5.0 / (np.deg2rad(85.0) * 50.0**2))  # lambda_c of the PHD paper
