"""With ground-truth associations the EKF back-end is consistent (average pose NEES inside the 95% band)."""

import gymnasium as gym
import numpy as np
import pytest

import agents
import slam_gym  # noqa: F401
from slam_gym.evaluation import run_episode
from slam_gym.metrics import nees_band


def nees_runs(env_id, runs, **kwargs):
    env = gym.make(env_id, **kwargs).unwrapped
    oracle = agents.make("oracle")
    rows, per_step = [], []
    for seed in range(runs):
        rows.append(run_episode(env, oracle, seed))
        per_step.append(env.metrics.nees_values[1:])  # frame 0: the start pose is known exactly (P = 0)
    return rows, np.array(per_step)


@pytest.mark.expensive
@pytest.mark.parametrize("env_id, runs, kwargs", [
    ("SlamGym/MdaCircle-v0", 10, {}),
    ("SlamGym/PhdSynthetic-v0", 4, {"episode_steps": 1000}),
])
def test_oracle_filter_is_consistent(env_id, runs, kwargs, data_dir):
    rows, nees = nees_runs(env_id, runs, **kwargs)
    lo, hi = nees_band(3, runs)
    anees = nees.mean(axis=0)  # average over the Monte Carlo runs, per time step
    assert lo <= nees.mean() <= hi, f"average NEES {nees.mean():.2f} outside [{lo:.2f}, {hi:.2f}]"
    assert np.mean((anees >= lo) & (anees <= hi)) > 0.85
    assert all(r["assoc_tnr"] == 1.0 for r in rows)
    assert np.mean([r["pos_rmse"] for r in rows]) < (1.0 if "Circle" in env_id else 2.0)
