"""The PHD-family agents (phd1, phd2b, phd3, oracle-rbpf) through the env: registry and settings, the decision rule,
short seeded SlamGym/PhdSynthetic-v0 episodes scored on the agents' own estimates, determinism, empty frames."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import agents
import slam_gym  # noqa: F401  (registers the env ids)
from agents.phd.agent import (
    OracleRbpfAgent,
    Phd1Agent,
    Phd2bAgent,
    Phd3Agent,
    PhdAgentSettings,
    env_decisions,
)
from agents.phd.filter import PhdSettings
from slam_gym.evaluation import run_episode
from slam_gym.models import CartesianSensor, RangeBearingSensor, VelocityMotion
from slam_gym.problem import CLUTTER, DEFER, NEW, AssociationProblem, Decisions, SensorGeometry

ENV_ID = "SlamGym/PhdSynthetic-v0"
STEPS = 100
CLASSES = {"phd1": Phd1Agent, "phd2b": Phd2bAgent, "phd3": Phd3Agent, "oracle-rbpf": OracleRbpfAgent}


@pytest.fixture(scope="module")
def synthetic(request):
    request.getfixturevalue("data_dir")  # skips without the data sets (fails under CI)


def _episode(name, seed=1, steps=STEPS, **settings):
    env = gym.make(ENV_ID, episode_steps=steps)
    return run_episode(env, agents.make(name, **settings), seed)


@pytest.fixture(scope="module")
def rows(synthetic):
    """One seeded 100-step episode per agent (shared by the tests below)."""
    return {name: _episode(name) for name in CLASSES}


# ---- registry and settings ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(CLASSES))
def test_registered_with_paper_defaults(name):
    a = agents.make(name)
    assert isinstance(a, CLASSES[name]) and a.name == name and isinstance(a, agents.Agent)
    variant = "phd3" if name == "oracle-rbpf" else name
    assert a.settings.filter == PhdSettings.variant(variant)
    assert a.settings.resample and a.settings.env_models and a.settings.filter.n_particles == 1
    assert getattr(a, "uses_truth", False) == (name == "oracle-rbpf")


def test_settings_overrides():
    a = agents.make("phd3", n_particles=10, resample=False, match_distance=5.0)
    assert a.settings.filter.n_particles == 10 and a.settings.filter.resample_ess_fraction == 0.0
    assert a.settings.match_distance == 5.0
    assert agents.make("phd2b", gate=20.0).settings.filter.max_hypotheses == 1


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"n_particle": 3}, "no field"),
        ({"n_particles": 0}, "PhdSettings.n_particles"),
        ({"resample": "yes"}, "PhdAgentSettings.resample"),
        ({"env_models": 1}, "PhdAgentSettings.env_models"),
        ({"match_distance": -1.0}, "PhdAgentSettings.match_distance"),
        ({"match_distance": math.inf}, "PhdAgentSettings.match_distance"),
        ({"resample": False, "resample_ess_fraction": 0.3}, "not both"),
    ],
)
def test_settings_refuse_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        agents.make("phd3", **kwargs)


def test_settings_without_resampling_never_resample():
    s = PhdAgentSettings(filter=PhdSettings(n_particles=4), resample=False)
    assert s.filter.resample_ess_fraction == 0.0 and s.filter.n_particles == 4


def test_settings_refuse_a_non_phd_filter():
    with pytest.raises(ValueError, match="PhdAgentSettings.filter"):
        PhdAgentSettings(filter={"n_particles": 1})


# ---- the decision rule on hand-built problems ----------------------------------------------------------------
def _problem(landmarks, gated, z_frame=None, frame=0, sensor_model=None) -> AssociationProblem:
    """A problem with landmark means (L, 2) and a gate pattern (n, L) (d2 = 1 where gated, 100 elsewhere)."""
    lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
    gated = np.asarray(gated, dtype=bool)
    n, L = gated.shape
    z_frame = np.full(n, frame) if z_frame is None else np.asarray(z_frame)
    zeros = np.zeros
    return AssociationProblem(
        frame=frame, time=float(frame), z=np.tile([10.0, 0.0], (n, 1)), z_frame=z_frame,
        can_defer=np.ones(n, dtype=bool), landmark_ids=100 + np.arange(L), landmark_confirmed=np.ones(L, dtype=bool),
        landmark_mean=lm, landmark_cov=np.tile(np.eye(2), (L, 1, 1)), state_mean=zeros(3 + 2 * L),
        state_cov=np.eye(3 + 2 * L), pose_index=np.arange(3), landmark_index=(3 + np.arange(2 * L)).reshape(L, 2),
        z_pose_index=np.tile(np.arange(3), (n, 1)), z_pred=zeros((n, L, 2)), innovation=zeros((n, L, 2)),
        S=np.tile(np.eye(2), (n, L, 1, 1)), H_pose=zeros((n, L, 2, 3)), H_landmark=zeros((n, L, 2, 2)),
        d2=np.where(gated, 1.0, 100.0), gate=9.21, R=np.diag([0.64, 2.7e-5]), Q=np.diag([0.64, 7.6e-5]),
        p_detect=np.full(L, 0.95), clutter_density=1e-4, clutter_rate=5.0,
        sensor=SensorGeometry(max_range=150.0, half_fov=math.pi / 2), motion_model=VelocityMotion(),
        sensor_model=sensor_model or RangeBearingSensor(), max_deferral=2, dt=1.0, controls=zeros((0, 2)),
        control_dts=zeros(0),
    )


def test_rule_clutter_birth_and_matched_update():
    p = _problem([[0.0, 0.0], [50.0, 0.0]], [[1, 1], [1, 0], [0, 0], [1, 1]])
    d = env_decisions(p, np.arange(4), np.array([CLUTTER, 7, NEW, 9]),
                      np.array([[np.nan, np.nan], [1.0, 1.0], [np.nan, np.nan], [49.0, 2.0]]))
    assert d.tolist() == [CLUTTER, 100, NEW, 101]


def test_rule_update_without_a_close_gated_env_landmark_is_new():
    p = _problem([[0.0, 0.0], [50.0, 0.0]], [[0, 1], [1, 1]])
    # measurement 0: its component is at env landmark 100, which is not gated with it; measurement 1: 15 m away
    d = env_decisions(p, np.arange(2), np.array([3, 4]), np.array([[0.5, 0.0], [15.0, 0.0]]))
    assert d.tolist() == [NEW, NEW]
    d = env_decisions(p, np.arange(2), np.array([3, 4]), np.array([[0.5, 0.0], [15.0, 0.0]]), match_distance=20.0)
    assert d.tolist() == [NEW, 100]


def test_rule_names_no_env_landmark_twice():
    p = _problem([[0.0, 0.0], [6.0, 0.0]], [[1, 1], [1, 1], [1, 0]])
    # all three components are nearest env landmark 100; nearest first keeps it, then the next nearest free one
    d = env_decisions(p, np.arange(3), np.array([1, 2, 3]), np.array([[1.0, 0.0], [0.5, 0.0], [2.0, 0.0]]))
    assert d.tolist() == [101, 100, NEW]
    ids = d[d >= 0]
    assert len(set(ids.tolist())) == ids.size


def test_rule_empty_map_and_measurements_of_other_frames():
    p = _problem(np.zeros((0, 2)), np.zeros((3, 0)), z_frame=[3, 4, 4], frame=4)
    d = env_decisions(p, np.array([1, 2]), np.array([5, NEW]), np.array([[1.0, 1.0], [np.nan, np.nan]]))
    assert d.tolist() == [CLUTTER, NEW, NEW]


def test_refuses_a_non_range_bearing_sensor():
    p = _problem([[0.0, 0.0]], [[1]], sensor_model=CartesianSensor())
    with pytest.raises(ValueError, match="range-bearing"):
        Phd3Agent().act(p)


def test_refuses_a_non_problem():
    with pytest.raises(ValueError, match="AssociationProblem"):
        Phd3Agent().act({"z": np.zeros((0, 2))})


def test_oracle_rbpf_needs_truth():
    with pytest.raises(ValueError, match="truth"):
        OracleRbpfAgent().act(_problem([[0.0, 0.0]], [[1]]))


# ---- short seeded episodes on the synthetic world -------------------------------------------------------------
#: bounds on the 100-step seed-1 episode (measured: phd1 6.84 m, phd2b 0.31 m, phd3 0.26 m, oracle-rbpf 0.25 m)
POS_RMSE_BOUND = {"phd1": 15.0, "phd2b": 0.6, "phd3": 0.5, "oracle-rbpf": 0.5}
#: heading RMSE bounds (measured: phd1 1.91 deg, phd2b 0.25 deg, phd3 0.22 deg, oracle-rbpf 0.17 deg)
HEADING_RMSE_BOUND = {"phd1": 4.0, "phd2b": 0.5, "phd3": 0.5, "oracle-rbpf": 0.4}


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_short_episode_scored_on_own_estimate(rows, name):
    r = rows[name]
    assert r["estimator"] == "agent" and r["steps"] == STEPS
    assert r["pos_rmse"] < POS_RMSE_BOUND[name]
    assert r["heading_rmse"] < math.radians(HEADING_RMSE_BOUND[name])
    assert np.isfinite(r["gospa"]) and math.isnan(r["nees"]) and np.isfinite(r["backend_pos_rmse"])
    assert r["n_gated_out"] == r["n_conflicts"] == r["n_deferred"] == r["n_forced"] == 0
    assert r["agent_steps"] == STEPS and r["agent_map_size"] > 5
    assert r["agent_ess_pct"] == 100.0 and r["agent_resampled_pct"] == 0.0  # N = 1


def test_short_episode_ordering(rows):
    # the multi-hypothesis proposal beats the motion-model proposal; the oracle is best; phd3's env decisions are good
    assert rows["oracle-rbpf"]["pos_rmse"] < rows["phd3"]["pos_rmse"] < rows["phd1"]["pos_rmse"]
    assert rows["phd3"]["assoc_tpr"] > 0.95 and rows["phd3"]["assoc_tnr"] > 0.95
    assert rows["oracle-rbpf"]["assoc_tpr"] == 1.0
    assert rows["phd1"]["agent_n_components"] == 1.0 < rows["phd3"]["agent_n_components"]


def test_same_seed_same_episode(synthetic):
    a = _episode("phd3", seed=3, steps=40, n_particles=3, resample_ess_fraction=0.9)
    b = _episode("phd3", seed=3, steps=40, n_particles=3, resample_ess_fraction=0.9)
    c = _episode("phd3", seed=4, steps=40, n_particles=3, resample_ess_fraction=0.9)
    for row in (a, b, c):
        row.pop("ms_per_step")
    np.testing.assert_equal(a, b)  # every figure, NaN (nees) included
    assert a["pos_rmse"] != c["pos_rmse"]
    assert a["agent_resampled_pct"] > 0.0 and a["agent_ess_pct"] < 100.0


def _check_decisions(problem, d):
    d = problem.validate(np.asarray(d))
    assert d.shape == (problem.n_measurements,) and not np.any(d == DEFER)
    lm = np.flatnonzero(d >= 0)
    cols = np.array([problem.column(j) for j in d[lm]], dtype=np.int64)
    assert np.all(problem.gated[lm, cols]), "a gated-out landmark was named"
    assert len(set(d[lm].tolist())) == lm.size, "a landmark was named twice in one frame"


@pytest.mark.parametrize("name,settings", [("phd3", {"n_particles": 2}), ("phd1", {}), ("oracle-rbpf", {})])
def test_decisions_valid_for_the_env(synthetic, name, settings):
    env = gym.make(ENV_ID, episode_steps=60)
    base = env.unwrapped
    agent = agents.make(name, **settings)
    agent.reset(seed=2)
    env.reset(seed=2)
    done, named = False, 0
    while not done:
        p = base.problem
        d = agent.act(p, truth=base.oracle_view()) if getattr(agent, "uses_truth", False) else agent.act(p)
        _check_decisions(p, d)
        named += int(np.sum(np.asarray(d) >= 0))
        out = agent.last_output
        assert name == "oracle-rbpf" or out["association"].shape == (p.n_measurements,)
        pose, lms = agent.estimate()
        assert pose.shape == (3,) and lms.shape[1] == 2 and np.all(np.isfinite(pose))
        _, _, done, _, info = env.step(Decisions(np.asarray(d)))
        assert info["gated_out"] == info["conflicts"] == 0
    assert named > 100


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_empty_frames(synthetic, name):
    # no landmark anywhere near the path and no clutter: every frame is empty
    env = gym.make(ENV_ID, episode_steps=30, clutter_rate=0.0)
    base = env.unwrapped
    agent = agents.make(name)
    agent.reset(seed=0)
    env.reset(seed=0, options={"landmarks": np.array([[-1e5, -1e5]])})
    done = False
    while not done:
        p = base.problem
        assert p.n_measurements == 0
        d = agent.act(p, truth=base.oracle_view()) if getattr(agent, "uses_truth", False) else agent.act(p)
        assert np.asarray(d).shape == (0,)
        _, _, done, _, _ = env.step(Decisions(np.asarray(d, dtype=np.int64)))
    pose, lms = agent.estimate()
    assert np.all(np.isfinite(pose)) and lms.shape == (0, 2)
    assert np.hypot(*(pose[:2] - base.true_pose()[:2])) < 50.0  # dead reckoning over 29 s
