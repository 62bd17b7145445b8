"""Backends that play tasks: a local process pool, or Ray; each task through :func:`run_task`."""

from __future__ import annotations

import functools
import os
import sys
import time
import traceback

from .. import registry
from ..evaluation import canonical_json, episode_row, package_versions, run_episode, warm_up_kwargs
from ..metrics import METRIC_COLUMNS
from ..reproduce.common import pool_map
from .grid import Task, resolve_agent

__all__ = ["run_task", "warm_up", "run_local", "run_ray"]


#: the (agent, agent settings, env id) this process has warmed up (a process plays a grid's few agents and envs)
_WARMED: set[tuple[str, str, str]] = set()


def warm_up(task: Task, allow_import: bool = False) -> tuple[float, str | None]:
    """Play the task's agent on its env for :data:`slam_gym.evaluation.WARM_UP_STEPS` untimed steps, once per
    process and (agent, settings, env id); return the seconds it took (0.0 when this process had already done it)
    and the error that stopped it, if one did (then the next task of that key tries again).

    The agents' compiled kernels (numba) load, or compile, on their first call in a process: in a fresh worker that
    first episode's ``ms_per_step`` read the load, not the agent (up to 20x its median in the quick preset). The
    warm-up uses its own agent and env objects, so the timed episode plays as it would without it.
    """
    import gymnasium as gym

    key = (task.agent, canonical_json(task.agent_kwargs), task.env_id)
    if key in _WARMED:
        return 0.0, None
    t0 = time.perf_counter()
    try:
        env = gym.make(task.env_id, **warm_up_kwargs(task.env_kwargs))
        try:
            run_episode(env, resolve_agent(task.agent, allow_import, **task.agent_kwargs), task.seed)
        finally:
            env.close()
    except Exception as exc:  # recorded in the row; the timed episode meets the same error, or plays untouched
        return time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"
    _WARMED.add(key)
    return time.perf_counter() - t0, None


def run_task(task: Task, allow_import: bool = False, runtime_agents: dict | None = None) -> dict:
    """Play one task; an exception is recorded in the row (``error``), never raised.

    The row holds the episode record (:func:`slam_gym.evaluation.episode_row`), the task ``key``, ``wall_s`` (wall
    time [s]) and ``cpu_s`` (the CPU time of the process [s], which other load on the machine does not inflate), both
    of the episode alone, ``warm_up_s``: the untimed warm-up before it (:func:`warm_up`, 0.0 where this process had
    warmed the agent up on this env already) and ``warm_up_error`` (None, or what stopped the warm-up).

    ``runtime_agents``: agents registered at run time in the parent process (:func:`registry.runtime_entries`),
    installed here first, so that a worker process knows the names the grid was built with.
    """
    import gymnasium as gym

    import slam_gym.registration  # noqa: F401  (registers the env ids in a fresh worker process)

    if runtime_agents:
        registry.install_runtime_entries(runtime_agents)
    warm_s, warm_error = warm_up(task, allow_import)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        env = gym.make(task.env_id, **task.env_kwargs)
        agent = resolve_agent(task.agent, allow_import, **task.agent_kwargs)
        row = episode_row(agent, task.agent, task.agent_kwargs, task.env_id, task.env_kwargs, task.seed, env)
        env.close()
        row["error"] = None
    except Exception as exc:  # an episode that raises is recorded and does not stop the grid
        row = {"agent": task.agent, "agent_params": task.agent_kwargs, "env_id": task.env_id,
               "env_params": task.env_kwargs, "seed": task.seed, **{c: float("nan") for c in METRIC_COLUMNS},
               "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=5),
               "versions": package_versions()}
    row["key"] = task.key
    row["wall_s"] = time.perf_counter() - t0
    row["cpu_s"] = time.process_time() - c0  # this process's CPU time: the episode's cost, whatever else runs
    row["warm_up_s"] = warm_s
    row["warm_up_error"] = warm_error
    return row


def run_local(tasks: list[Task], workers: int, on_result, job: tuple = ()) -> None:
    """Play the tasks on ``workers`` local processes (:func:`slam_gym.reproduce.common.pool_map`: spawned workers
    with one BLAS thread each; ``workers=1``: in this process, under one BLAS thread), each result handed to
    ``on_result`` as it is done."""
    for row in pool_map(functools.partial(_run_task_with, job), tasks, workers, ordered=False):
        on_result(row)


def _run_task_with(job: tuple, task: Task) -> dict:
    return run_task(task, *job)


def run_ray(tasks: list[Task], workers: int, address: str | None, on_result, job: tuple = ()) -> None:
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("the ray backend needs Ray: pip install 'slam-gym[ray]'") from exc
    started = False
    if not ray.is_initialized():
        env_vars = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        if address:
            kwargs = {"address": address}  # a cluster's workers import agents from their own environment
        else:
            kwargs = {"num_cpus": workers, "include_dashboard": False}
            # a local Ray's workers see the driver's import path, so module:Class agents load as in the pool
            env_vars["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))
        ray.init(ignore_reinit_error=True, log_to_driver=False, runtime_env={"env_vars": env_vars}, **kwargs)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_task)
        pending = [remote.remote(t, *job) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                on_result(ray.get(ref))
    finally:
        if started:
            ray.shutdown()
