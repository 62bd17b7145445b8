"""Running agents through the env: one episode, timed around the agent's own call."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from .problem import Decisions

__all__ = ["run_episode"]


def run_episode(env: gym.Env, agent, seed: int) -> dict:
    """Play one seeded episode; return the metric columns plus the agent's statistics and the step count.

    The agent is handed only ``env.unwrapped.problem`` (no truth), except an agent with ``uses_truth`` (the
    oracle), which also gets ``env.unwrapped.oracle_view()``. ``ms_per_step`` is the agent's own decision time.
    """
    base = env.unwrapped
    agent.reset(seed=seed)
    env.reset(seed=seed)
    uses_truth = bool(getattr(agent, "uses_truth", False))
    agent_time = 0.0
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated):
        problem = base.problem
        t0 = time.perf_counter()
        if uses_truth:
            decisions = agent.act(problem, truth=base.oracle_view())
        else:
            decisions = agent.act(problem)
        agent_time += time.perf_counter() - t0
        _, _, terminated, truncated, _ = env.step(Decisions(np.asarray(decisions)))
        steps += 1
    row = dict(base.episode_metrics())
    row["ms_per_step"] = 1000.0 * agent_time / max(steps, 1)
    row["steps"] = steps
    stats = getattr(agent, "stats", None)
    if callable(stats):
        row.update({f"agent_{k}": v for k, v in stats().items()})
    return row
