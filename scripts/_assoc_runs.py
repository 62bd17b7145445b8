"""Shared machinery of the association-agent reproductions (reproduce_mda_fig7.py, reproduce_mda_fig9.py,
bench_agents.py): a grid of (agent, parameter, seed) episodes run in one or a few processes, one BLAS thread each.

Seeds are shared across agents, so every agent sees the same worlds, paths, noise and clutter (the simulator's draws
do not depend on the decisions): differences between agents can be read per seed (paired).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS on small matrices only contends for the cores
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

def episode(task: dict) -> dict:
    """One episode; ``task`` = {env_id, agent, agent_kwargs, env_kwargs, seed, track_x, label...}."""
    import gymnasium as gym

    import agents
    import slam_gym  # noqa: F401
    from slam_gym.evaluation import run_episode

    env = gym.make(task["env_id"], **task["env_kwargs"])
    agent = agents.make(task["agent"], **task.get("agent_kwargs", {}))
    decided = {}
    if task.get("track_x"):
        _hook_decided_poses(env.unwrapped, decided)
    t0 = time.perf_counter()
    row = run_episode(env, agent, seed=task["seed"])
    row = {k: v for k, v in row.items() if not isinstance(v, (list, tuple, np.ndarray))}
    row["wall_s"] = time.perf_counter() - t0
    row.update({k: task[k] for k in task if k in ("label", "seed", "param", "param_name")})
    if task.get("track_x"):
        base = env.unwrapped
        true = np.asarray(base.true_path)
        est = np.asarray(base.est_path)
        k = min(len(est), len(true))
        row["x_err"] = (est[:k, 0] - true[:k, 0]).tolist()
        # error of the latest completed frame's posterior (for a deferring agent: the clone, updated when the
        # frame is decided; otherwise the current pose after its update)
        xd = np.full(k, np.nan)
        for f, x in decided.items():
            if f < k:
                xd[f] = x - true[f, 0]
        row["x_err_decided"] = xd.tolist()
    return row


def _hook_decided_poses(base, store: dict):
    """Record the posterior x of each frame when it is decided: for a pose clone, just before the back-end
    marginalises it out; for the current pose, right after ``apply`` when the frame defers nothing."""
    b = base.backend
    orig_remove = b._remove_indices
    orig_apply = b.apply

    def remove(idx):
        idx = set(int(i) for i in np.atleast_1d(idx))
        for f, ci in list(b.clones.items()):
            if int(ci[0]) in idx:
                store[int(f)] = float(b.x[ci[0]])
        return orig_remove(np.fromiter(idx, dtype=np.int64) if idx else np.zeros(0, np.int64))

    def apply(decisions):
        out = orig_apply(decisions)
        if not np.any(b.pframe == b.frame):
            store[int(b.frame)] = float(b.x[0])
        return out

    b._remove_indices = remove
    b.apply = apply


def run_grid(tasks: list[dict], jobs: int = 1, progress: bool = True) -> list[dict]:
    rows = []
    t0 = time.perf_counter()
    if jobs <= 1:
        for q, t in enumerate(tasks):
            rows.append(episode(t))
            if progress:
                _report(q + 1, len(tasks), t0, rows[-1])
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for q, r in enumerate(ex.map(episode, tasks)):
                rows.append(r)
                if progress:
                    _report(q + 1, len(tasks), t0, r)
    return rows


def _report(done, total, t0, r):
    el = time.perf_counter() - t0
    print(f"[{done}/{total} {el:7.1f}s] {r.get('label')} {r.get('param_name')}={r.get('param')} seed={r.get('seed')} "
          f"missed={r.get('missed_assoc_pct', float('nan')):.2f}% pos_rmse={r.get('pos_rmse', float('nan')):.3f} "
          f"ms/step={r.get('ms_per_step', float('nan')):.2f}", flush=True)
