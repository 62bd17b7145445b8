"""The agent contract, for every registered agent but the oracle, on short episodes of every simulated env; and
bad input for the classical agents (empty map, no measurements, singular covariances, not a problem)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import agents
import slam_gym
from scenes import make_problem, single_frame_problem
from slam_gym.models import CartesianSensor
from slam_gym.problem import DEFER, Decisions

AGENTS = [a for a in agents.names() if a not in ("oracle", "oracle-rbpf")]  # the oracles need truth
CLASSICAL = ["nn", "jcbb", "mda", "ip"]
ENVS = sorted(slam_gym.SIMULATED_ENVS)
STEPS = 40


def check_decisions(problem, d):
    """One decision per pending measurement, valid codes, gate respected, one landmark per frame, DEFER allowed."""
    d = np.asarray(d)
    assert d.shape == (problem.n_measurements,)
    d = problem.validate(d)
    lm = np.flatnonzero(d >= 0)
    cols = np.array([problem.column(j) for j in d[lm]], dtype=np.int64)
    assert np.all(problem.gated[lm, cols]), "a gated-out pair was chosen"
    keys = list(zip(problem.z_frame[lm].tolist(), d[lm].tolist()))
    assert len(keys) == len(set(keys)), "a landmark was taken twice in one frame"
    assert not np.any((d == DEFER) & ~problem.can_defer), "DEFER past the limit"


def play(env_id, name, seed):
    env = gym.make(env_id, episode_steps=STEPS)
    base = env.unwrapped
    agent = agents.make(name)
    agent.reset(seed=seed)
    env.reset(seed=seed)
    out = []
    done = False
    while not done:
        p = base.problem
        d = np.asarray(agent.act(p))
        check_decisions(p, d)
        out.append(d.copy())
        _, _, term, trunc, info = env.step(Decisions(d))
        assert info["conflicts"] == info["gated_out"] == info["forced"] == 0
        done = term or trunc
    return out


@pytest.mark.parametrize("env_id", ENVS)
@pytest.mark.parametrize("name", AGENTS)
def test_contract(name, env_id, request):
    if "PhdSynthetic" in env_id:
        request.getfixturevalue("data_dir")  # skips without the data sets (fails under CI)
    first = play(env_id, name, seed=5)
    again = play(env_id, name, seed=5)
    assert len(first) == len(again) == STEPS
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)  # same seed, same decisions
    assert sum(int(np.sum(d >= 0)) for d in first) > 0 or name == "random"


def test_the_four_are_registered():
    assert set(CLASSICAL) <= set(agents.names())
    for name in CLASSICAL:
        a = agents.make(name)
        assert a.name == name and isinstance(a, agents.Agent)


# ---- bad input -----------------------------------------------------------------------------------------------
def _rb_problem(z, landmarks, pose_cov, R, landmark_cov=1e-3, **kw):
    return single_frame_problem(np.zeros(3), pose_cov, np.asarray(landmarks, dtype=float).reshape(-1, 2),
                                np.eye(2) * landmark_cov, z, R, **kw)


@pytest.mark.parametrize("name", CLASSICAL)
def test_empty_map(name):
    p = _rb_problem([[5.0, 0.1], [7.0, -0.2]], np.zeros((0, 2)), np.eye(3) * 1e-3, np.diag([0.01, 1e-4]))
    d = agents.make(name).act(p)
    check_decisions(p, d)
    assert np.all(d < 0)


@pytest.mark.parametrize("name", CLASSICAL)
def test_no_measurements(name):
    p = _rb_problem(np.zeros((0, 2)), [[5.0, 0.0]], np.eye(3) * 1e-3, np.diag([0.01, 1e-4]))
    d = agents.make(name).act(p)
    assert np.asarray(d).shape == (0,)


@pytest.mark.parametrize("name", CLASSICAL)
def test_no_measurements_no_map(name):
    p = _rb_problem(np.zeros((0, 2)), np.zeros((0, 2)), np.eye(3) * 1e-3, np.diag([0.01, 1e-4]))
    assert np.asarray(agents.make(name).act(p)).shape == (0,)


@pytest.mark.parametrize("name", CLASSICAL)
def test_singular_innovation_covariance(name):
    # an exactly known pose and map with noise-free measurements: S = 0; d2 is infinite (no pair is gated)
    lms = [[10.0, 0.0], [10.0, 1.0]]
    z = CartesianSensor().measure(np.zeros(3), np.asarray(lms))[0]
    p = _rb_problem(z, lms, np.zeros((3, 3)), np.zeros((2, 2)), landmark_cov=0.0, sensor_model=CartesianSensor())
    assert np.all(np.isinf(p.d2))
    check_decisions(p, agents.make(name).act(p))
    # and a problem that claims the pairs are gated although S is singular: valid decisions, no solver crash
    p2 = _rb_problem(z, lms, np.zeros((3, 3)), np.zeros((2, 2)), landmark_cov=0.0, sensor_model=CartesianSensor(),
                     d2_override=np.zeros((2, 2)))
    check_decisions(p2, agents.make(name).act(p2))


@pytest.mark.parametrize("name", CLASSICAL)
def test_singular_with_deferred_frame(name):
    # two frames, a clone, and a rank-deficient joint covariance (the clone equals the pose exactly)
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0, 0.0])
    P = np.zeros((8, 8))
    z = np.array([[10.0, 0.0], [10.0, 0.0]])
    p = make_problem(x, P, {1: np.arange(3), 0: np.arange(3, 6)}, [[6, 7]], z, [0, 1], 1, np.zeros((2, 2)),
                     sensor_model=CartesianSensor(), d2_override=np.zeros((2, 1)))
    check_decisions(p, agents.make(name).act(p))


@pytest.mark.parametrize("name", CLASSICAL)
def test_not_a_problem(name):
    with pytest.raises(ValueError, match="AssociationProblem"):
        agents.make(name).act({"z": np.zeros((1, 2))})


@pytest.mark.parametrize("name", CLASSICAL)
def test_unknown_setting(name):
    with pytest.raises(ValueError, match="unknown setting"):
        agents.make(name, not_a_setting=1)


@pytest.mark.parametrize("name", CLASSICAL)
@pytest.mark.parametrize("field, value, match", [
    ("clutter_density", float("nan"), "clutter_density"), ("clutter_density", -1.0, "clutter_density"),
    ("p_detect", np.array([np.nan]), "p_detect"), ("p_detect", np.array([1.5]), "p_detect"),
    ("p_detect", np.array([0.9, 0.9]), "p_detect"),
])
def test_bad_model_facts_are_refused(name, field, value, match):
    """A problem whose clutter density or detection probabilities are not what they claim gets a clear error, not a
    solver's (MDA's linprog) or a silent change of decisions (IP turned every pairing into CLUTTER with NaN)."""
    import dataclasses

    p = single_frame_problem(np.zeros(3), np.eye(3) * 0.01, np.array([[10.0, 0.0]]), np.eye(2) * 1e-3,
                             np.array([[10.0, 0.05]]), np.eye(2) * 0.01, sensor_model=CartesianSensor())
    with pytest.raises(ValueError, match=match):  # (a wrong shape is refused by the problem itself)
        agents.make(name).act(dataclasses.replace(p, **{field: value}, _column={}))
