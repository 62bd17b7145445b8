"""The episode grid behind the association-agent reproductions (mda-fig7, mda-fig9, mda-fig10): (agent, parameter,
seed) episodes, each a task dict, played through :func:`slam_gym.evaluation.run_episode` by the common pool.

Seeds are shared across agents, so every agent sees the same worlds, paths, noise and clutter (the simulator's
draws do not depend on the decisions): differences between agents can be read per seed (paired).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from .common import pool_map

__all__ = ["task", "episode", "run_grid"]


def task(env_id: str, agent: str, seed: int, param: float, param_name: str, env_kwargs: dict,
         agent_kwargs: dict | None = None, track_x: bool = False) -> dict:
    """One episode of a grid: ``agent`` (with settings) on ``env_id`` (with ``env_kwargs``) for ``seed``; ``param``
    is the swept parameter's value, named ``param_name``. ``track_x``: also record the per-frame X errors (Fig. 9)."""
    return dict(env_id=env_id, agent=agent, agent_kwargs=dict(agent_kwargs or {}), label=agent,
                env_kwargs=dict(env_kwargs), seed=seed, param=param, param_name=param_name, track_x=track_x)


def episode(task: dict) -> dict:
    """Play one task; return its row: run_episode's scalar columns, ``wall_s`` and the task's label, seed, param
    and param_name; with ``track_x`` also ``x_err`` (the env's pose estimate after each step minus the truth, in X)
    and ``x_err_decided`` (each frame's posterior once decided, as the back-end reports it, minus the truth)."""
    import gymnasium as gym

    from .. import registry
    from ..evaluation import run_episode

    registry.install_runtime_entries(task.get("runtime_agents", {}))  # names registered in the parent process
    env = gym.make(task["env_id"], **task["env_kwargs"])
    agent = registry.make(task["agent"], **task.get("agent_kwargs", {}))
    base = env.unwrapped
    if task.get("track_x"):
        base.backend.record_decided_poses = True
    t0 = time.perf_counter()
    row = run_episode(env, agent, seed=task["seed"])
    row = {k: v for k, v in row.items() if not isinstance(v, (list, tuple, np.ndarray))}
    row["wall_s"] = time.perf_counter() - t0
    row.update({k: task[k] for k in ("label", "seed", "param", "param_name")})
    if task.get("track_x"):
        true = np.asarray(base.true_path)
        est = np.asarray(base.est_path)
        k = min(len(est), len(true))
        row["x_err"] = (est[:k, 0] - true[:k, 0]).tolist()
        # the latest completed frame's posterior: for a deferring agent its pose clone, updated when the frame is
        # decided; otherwise the current pose after its update (EkfSlamBackend.record_decided_poses)
        xd = np.full(k, np.nan)
        for f, pose in base.backend.decided_poses.items():
            if f < k:
                xd[f] = pose[0] - true[f, 0]
        row["x_err_decided"] = xd.tolist()
    env.close()
    return row


def run_grid(tasks: list[dict], jobs: int = 1, progress: bool = True) -> list[dict]:
    """Every task's row, in task order, with ``jobs`` worker processes; a progress line per episode on stderr."""
    if jobs > 1:  # agent names registered at run time reach the workers by reference (a lambda is refused here)
        from .. import registry

        extra = registry.runtime_entries({t["agent"] for t in tasks})
        tasks = [dict(t, runtime_agents=extra) for t in tasks]
    rows = []
    t0 = time.perf_counter()
    for q, r in enumerate(pool_map(episode, tasks, jobs)):
        rows.append(r)
        if progress:
            print(f"[{q + 1}/{len(tasks)} {time.perf_counter() - t0:7.1f}s] {r.get('label')} "
                  f"{r.get('param_name')}={r.get('param')} seed={r.get('seed')} "
                  f"missed={r.get('missed_assoc_pct', float('nan')):.2f}% "
                  f"pos_rmse={r.get('pos_rmse', float('nan')):.3f} ms/step={r.get('ms_per_step', float('nan')):.2f}",
                  file=sys.stderr, flush=True)
    return rows
