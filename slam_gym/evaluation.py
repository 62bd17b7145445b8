"""Running agents through the env: one episode, timed around the agent's own call."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from .metrics import EpisodeMetrics
from .problem import Decisions

__all__ = ["run_episode", "OWN_ESTIMATE_COLUMNS"]

#: the columns an agent's own estimate replaces (the back-end's values are kept as ``backend_<column>``)
OWN_ESTIMATE_COLUMNS = ("pos_rmse", "heading_rmse", "gospa", "nees")


def run_episode(env: gym.Env, agent, seed: int) -> dict:
    """Play one seeded episode; return the metric columns plus the agent's statistics and the step count.

    The agent is handed only ``env.unwrapped.problem`` (no truth), except an agent with ``uses_truth`` (the
    oracle), which also gets ``env.unwrapped.oracle_view()``. ``ms_per_step`` is the agent's own decision time.

    An agent that keeps its own estimate (``estimate() -> (pose (3,), landmarks (k, 2))``, e.g. PHD-SLAM) is scored
    on it: after each of its decisions its pose is compared with the true pose of that frame, and its final map
    with the map truth; those figures fill ``pos_rmse``, ``heading_rmse``, ``gospa`` (``nees`` is NaN: no covariance)
    and the env back-end's figures are kept as ``backend_pos_rmse`` etc. ``estimator`` says which is reported.
    """
    base = env.unwrapped
    agent.reset(seed=seed)
    env.reset(seed=seed)
    uses_truth = bool(getattr(agent, "uses_truth", False))
    estimate = getattr(agent, "estimate", None)
    own = EpisodeMetrics() if callable(estimate) else None
    agent_time = 0.0
    steps = 0
    landmarks = None
    terminated = truncated = False
    while not (terminated or truncated):
        problem = base.problem
        t0 = time.perf_counter()
        if uses_truth:
            decisions = agent.act(problem, truth=base.oracle_view())
        else:
            decisions = agent.act(problem)
        agent_time += time.perf_counter() - t0
        if own is not None:
            pose, landmarks = estimate()
            own.add_pose(base.true_pose(), pose, None)
        _, _, terminated, truncated, _ = env.step(Decisions(np.asarray(decisions)))
        steps += 1
    row = dict(base.episode_metrics())
    row["estimator"] = "backend"
    if own is not None:
        truth = base.map_truth()
        # the env's GOSPA cut-off where it has its own (MRCLAM: 1 m), as its episode_metrics uses for the back-end's map
        mine = own.result(truth, None if truth is None else np.asarray(landmarks).reshape(-1, 2),
                          gospa_c=getattr(base, "gospa_c", 20.0))
        for c in OWN_ESTIMATE_COLUMNS:
            row[f"backend_{c}"] = row[c]
            row[c] = mine[c]
        row["estimator"] = "agent"
    row["ms_per_step"] = 1000.0 * agent_time / max(steps, 1)
    row["steps"] = steps
    stats = getattr(agent, "stats", None)
    if callable(stats):
        row.update({f"agent_{k}": v for k, v in stats().items()})
    return row
