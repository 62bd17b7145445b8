"""Running agents through the env: one episode, timed around the agent's own call."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from .metrics import EpisodeMetrics
from .problem import Decisions

__all__ = ["run_episode", "StepRecord", "OWN_ESTIMATE_COLUMNS"]

#: the columns an agent's own estimate replaces (the back-end's values are kept as ``backend_<column>``)
OWN_ESTIMATE_COLUMNS = ("pos_rmse", "heading_rmse", "gospa", "nees")


@dataclass(frozen=True)
class StepRecord:
    """What one step of :func:`run_episode` handed the agent and what came of it (for ``on_step`` callbacks).

    ``truth`` is the env's ``oracle_view()`` of the frame: the harness may read it, an agent never gets it (except
    an agent with ``uses_truth``). ``agent_s`` is the agent's decision time [s], ``env_s`` the env's step [s].
    """

    step: int  #: 0-based index of the step in the episode
    problem: Any  #: the AssociationProblem the agent answered
    decisions: np.ndarray  #: the agent's decisions, one per pending measurement
    truth: Any  #: (origin, landmark_truth) of the pending measurements, as ``oracle_view()`` returns
    info: dict  #: the env's step info
    agent_s: float
    env_s: float
    n_steps: int | None  #: the episode's length in steps where the source knows it up front, else None


def _episode_length(base) -> int | None:
    n = getattr(getattr(base, "source", None), "n_frames", None)
    return int(n) if isinstance(n, (int, np.integer)) else None


def run_episode(env: gym.Env, agent, seed: int, on_step: Callable[[StepRecord], None] | None = None) -> dict:
    """Play one seeded episode; return the metric columns plus the agent's statistics and the step count.

    The agent is handed only ``env.unwrapped.problem`` (no truth), except an agent with ``uses_truth`` (the
    oracle), which also gets ``env.unwrapped.oracle_view()``. ``ms_per_step`` is the agent's own decision time.

    An agent that keeps its own estimate (``estimate() -> (pose (3,), landmarks (k, 2))``, e.g. PHD-SLAM) is scored
    on it: after each of its decisions its pose is compared with the true pose of that frame, and its final map
    with the map truth; those figures fill ``pos_rmse``, ``heading_rmse``, ``gospa`` (``nees`` is NaN: no covariance)
    and the env back-end's figures are kept as ``backend_pos_rmse`` etc. ``estimator`` says which is reported.

    ``on_step``, if given, is called after every step with a :class:`StepRecord` (progress bars, diagnostics).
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
    n_steps = _episode_length(base) if on_step is not None else None
    while not (terminated or truncated):
        problem = base.problem
        truth = base.oracle_view() if (uses_truth or on_step is not None) else None
        t0 = time.perf_counter()
        if uses_truth:
            decisions = agent.act(problem, truth=truth)
        else:
            decisions = agent.act(problem)
        dt_agent = time.perf_counter() - t0
        agent_time += dt_agent
        if own is not None:
            pose, landmarks = estimate()
            own.add_pose(base.true_pose(), pose, None)
        t1 = time.perf_counter()
        _, _, terminated, truncated, info = env.step(Decisions(np.asarray(decisions)))
        if on_step is not None:
            on_step(StepRecord(steps, problem, np.asarray(decisions), truth, info, dt_agent,
                               time.perf_counter() - t1, n_steps))
        steps += 1
    row = dict(base.episode_metrics())
    row["estimator"] = "backend"
    if own is not None:
        map_truth = base.map_truth()
        # the env's GOSPA cut-off where it has its own (MRCLAM: 1 m), as its episode_metrics uses for the back-end's map
        mine = own.result(map_truth, None if map_truth is None else np.asarray(landmarks).reshape(-1, 2),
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
