"""Running a grid durably: the pre-flight check, the results file, a backend, the tables."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Iterable

from .. import registry
from ..env import check_render_mode
from ..evaluation import canonical_json, is_int
from .backends import run_local, run_ray
from .grid import Grid, Task, resolve_agent
from .report import rows_in_grid_order, write_tables
from .store import RESULTS_FILE, ResultsAppender, ResultsFileError, read_results

__all__ = ["run_leaderboard"]


def _remove_empty(dirs: list[Path]) -> None:
    """Remove the folders a failed start created (deepest first), while they are empty."""
    for d in dirs:
        try:
            d.rmdir()
        except OSError:
            return


def _settings(kwargs: dict) -> str:
    """Keyword settings for a message: ``{robot: 1, dataset: 7}`` (empty: nothing)."""
    if not kwargs:
        return ""
    return " {" + ", ".join(f"{k}: {canonical_json(v)}" for k, v in kwargs.items()) + "}"


def _preflight(tasks: Iterable[Task], allow_import: bool = False) -> None:
    """Construct every distinct env and agent of ``tasks`` once, and close the envs, before any episode is played.

    An env is checked with :func:`slam_gym.env.check_render_mode` and ``gym.make`` (which loads a recorded data
    set), an agent with :func:`resolve_agent`; every distinct (env id, env kwargs) and (agent, agent kwargs) once.

    Parameters
    ----------
    tasks : the episodes about to be played
    allow_import : the grid's opt-in to ``module:Class`` agents

    Raises
    ------
    ValueError
        naming every problem once, one line each, with what has it (``N problems in the grid, nothing was
        played:`` and ``- SlamGym/Mrclam-v0 {robot: 1}: <message>``); settings sharing one message share its line.
    """
    import warnings

    import gymnasium as gym

    tasks = list(tasks)
    problems: dict[str, list[str]] = {}  # message -> what has it: the envs first, then the agents, in grid order

    def note(exc: Exception, who: str) -> None:
        problems.setdefault(str(exc) or type(exc).__name__, []).append(who)

    envs = {(t.env_id, canonical_json(t.env_kwargs)): t.env_kwargs for t in tasks}
    for (env_id, _), env_kwargs in envs.items():
        try:
            check_render_mode(env_kwargs.get("render_mode"))
            with warnings.catch_warnings():  # the episodes' own envs say the same where they should
                warnings.simplefilter("ignore")
                gym.make(env_id, **env_kwargs).close()
        except Exception as exc:  # whatever stops the env would fail every one of its episodes
            note(exc, env_id + _settings(env_kwargs))
    agents = {(t.agent, canonical_json(t.agent_kwargs)): t.agent_kwargs for t in tasks}
    for (name, _), agent_kwargs in agents.items():
        try:
            resolve_agent(name, allow_import, **agent_kwargs)
        except Exception as exc:
            note(exc, f"agent {name!r}" + _settings(agent_kwargs))
    if problems:
        n = len(problems)
        raise ValueError(f"{n} problem{'s' if n > 1 else ''} in the grid, nothing was played:\n"
                         + "\n".join(f"- {', '.join(who)}: {msg}" for msg, who in problems.items()))


def run_leaderboard(grid: Grid, out: str | Path, backend: str = "local", workers: int | None = None,
                    address: str | None = None, progress: bool = True) -> dict:
    """Run (or resume) a grid into ``out``; write the tables; return them.

    The returned dict holds ``markdown``, ``summary``, ``long``, ``plots``, ``timing``: ``episodes_run`` (the
    episodes this call played; a resumed run skips finished ones and retries failed ones), ``episodes_s`` (wall
    time of playing them, without the tables and plots) and ``preflight_s`` (the check below), and
    ``episodes_failed``: how many episodes of the grid have failed (their latest record holds an ``error``; 0 when
    all succeeded).

    Before the folder or the results file is made, every env and agent of the episodes to play is constructed once
    (the pre-flight check): a missing data set, a render mode that cannot be honoured or an agent's bad setting is one
    ValueError naming each problem, instead of the same error recorded for each of its episodes. Not with a Ray
    cluster (``address``), whose workers have their own environment and data.
    """
    from tqdm import tqdm

    # everything that can be checked is checked before the folder or the results file is made
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; valid: ['local', 'ray']")
    if workers is not None and not (is_int(workers) and workers >= 1):
        raise ValueError(f"workers (--workers) must be an int >= 1, got {workers!r}")
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise ValueError(f"the ray backend (--backend ray) needs Ray: pip install 'slam-gym[ray]' ({exc})") from exc
    # run_task's arguments after the task: the import opt-in, and the run-time registrations the workers need
    job = (grid.allow_import, registry.runtime_entries({t.agent for t in grid.tasks}))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    path = out / RESULTS_FILE
    if path.exists() and not path.is_file():
        raise ResultsFileError(f"{path} is not a file; move it away or choose another --out")
    done = read_results(path)  # refuses foreign or damaged files before anything is written
    # a failed episode is not done: a resumed run retries it (its newer record wins when the file is read back)
    todo = [t for t in grid.tasks if t.key not in done or done[t.key].get("error")]
    t_check = time.perf_counter()
    if todo and not (backend == "ray" and address):
        _preflight(todo, grid.allow_import)
    preflight_s = time.perf_counter() - t_check
    made_dirs = []  # the folders this call creates (removed again if the start fails), deepest first
    for d in (out, *out.parents):
        if d.exists():
            break
        made_dirs.append(d)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create the --out folder {out}: {exc}") from exc
    workers = workers or max(1, os.cpu_count() or 1)
    bar = tqdm(total=len(grid.tasks), initial=len(grid.tasks) - len(todo), unit="episode", desc="leaderboard",
               file=sys.stderr, disable=not progress, smoothing=0.1)
    made_file = not path.exists()
    try:
        appender = ResultsAppender(path)
    except OSError as exc:
        bar.close()
        _remove_empty(made_dirs)
        raise ValueError(f"cannot write the results file {path} (--out): {exc}") from exc
    written = 0

    def on_result(row: dict) -> None:
        nonlocal written
        appender.write(row)
        written += 1
        done[row["key"]] = row
        bar.update(1)
        if row.get("error"):
            bar.write(f"episode failed: {row['agent']} on {row['env_id']} seed {row['seed']}: {row['error']}")

    t0 = time.perf_counter()
    try:
        if todo:
            if backend == "local":
                run_local(todo, workers, on_result, job)
            else:
                run_ray(todo, workers, address, on_result, job)
    except BaseException:
        if made_file and not written:  # a start that failed before any episode leaves nothing behind
            appender.close()
            appender = None
            path.unlink(missing_ok=True)
            _remove_empty(made_dirs)
        raise
    finally:
        if appender is not None:
            appender.close()
        bar.close()
    episodes_s = time.perf_counter() - t0
    rows = rows_in_grid_order(grid, done)
    result = write_tables(grid, rows, out)
    result["timing"] = {"episodes_run": len(todo), "episodes_s": episodes_s, "preflight_s": preflight_s}
    result["episodes_failed"] = sum(1 for r in rows if r.get("error"))
    return result
