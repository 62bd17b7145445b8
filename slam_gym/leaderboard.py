"""The leaderboard: a grid of agents x env ids x parameter sweeps x seeds, run durably, summarised.

- Each finished episode is appended to ``results.jsonl`` in the output folder as one line, flushed and fsynced, the
  moment it completes; a restarted run with the same folder skips finished episodes and retries failed ones (an
  episode's newest record is the one the tables use). The file starts with a header
  line; a file without it (foreign) or with a line that does not parse (corrupt) is refused and left untouched.
  Every line carries the sha256 of its own content (``checksum``), so a line edited into other valid JSON (a
  parameter renamed, a figure changed) is refused the same way instead of reaching the tables; a file of an older
  format (without checksums) is refused with what to do. The checksum catches edits and damage, not forgery.
- The tables are built from the records in grid order, so they are the same whichever backend ran the episodes and
  however often the run was interrupted (up to the measured time, ``ms_per_step``).
- Outputs: ``results.csv`` (tidy long table: one row per episode and metric), ``results.parquet`` (wide, when pyarrow
  is installed), ``leaderboard.md`` (one table per env and sweep value: mean and 95 % bootstrap interval, ranked),
  PNG plots of each metric against each swept parameter.
- Backends: ``local`` (a process pool, ``workers`` processes) and ``ray`` (an existing cluster by address, or a local
  Ray started for the run).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
import platform
import sys
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from . import registry
from .env import check_render_mode
from .metrics import METRIC_COLUMNS

__all__ = ["Task", "Grid", "PRESETS", "load_grid", "resolve_agent", "agent_names", "evaluate", "run_leaderboard",
           "ResultsFileError", "summarise"]
RESULTS_FILE = "results.jsonl"
_HEADER_KEY = "slam_gym_results"
_FORMAT = 2  #: 2: every line carries a checksum; 1 (before): none
_CHECKSUM_KEY = "checksum"
LOWER_IS_BETTER = {"assoc_tpr": False, "assoc_tnr": False, "missed_assoc_pct": True, "pos_rmse": True,
                   "heading_rmse": True, "gospa": True, "nees": None, "ms_per_step": True}
#: degrees of freedom of the ``nees`` column (the mean pose NEES: x, y, heading); 2 where the truth has no heading
#: (VictoriaPark's GPS), which shows as a NaN ``heading_rmse``. ``nees`` ranks by closeness, |ln(nees / dof)|.
NEES_DOF = 3


class ResultsFileError(RuntimeError):
    """A results file that is not ours, or is damaged: refused, never overwritten."""


# ---- agents ----------------------------------------------------------------------------------------------------
def agent_names() -> list[str]:
    """Agent names known to the leaderboard: those of :mod:`slam_gym.registry` (entry points and run-time ones)."""
    return registry.names()


def resolve_agent(name: str, allow_import: bool = False, **kwargs):
    """A new agent from a registered name (or, with ``allow_import``, a ``module:Class`` reference), with keyword
    settings; see :func:`slam_gym.registry.make`."""
    return registry.make(name, allow_import=allow_import, **kwargs)


# ---- the grid ------------------------------------------------------------------------------------------------------
def _canon(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=float)


@dataclass(frozen=True)
class Task:
    """One episode: an agent with settings on an env with parameters and a seed."""

    env_id: str
    agent: str
    seed: int
    env_kwargs: dict = field(default_factory=dict)
    agent_kwargs: dict = field(default_factory=dict)

    @property
    def key(self) -> str:
        """Stable identity of the episode (used to skip finished ones)."""
        return hashlib.sha256(_canon(dataclasses.asdict(self)).encode()).hexdigest()[:20]


@dataclass(frozen=True)
class Grid:
    """Blocks of tasks in a fixed order; ``rank_by`` orders the Markdown tables."""

    tasks: tuple[Task, ...]
    sweeps: dict  # env id -> names of its swept parameters
    rank_by: str = "missed_assoc_pct"
    skipped: dict = field(default_factory=dict)  # agent left out of "*" -> why (a missing optional extra)
    allow_import: bool = False  # the grid may name agents as module:Class (which imports and runs that module)


_SIM_ENVS = ("SlamGym/MdaCircle-v0", "SlamGym/MdaDense-v0", "SlamGym/MdaDynamic-v0", "SlamGym/PhdSynthetic-v0")

#: presets: lists of grid blocks in the TOML file's form
PRESETS: dict[str, dict] = {
    # every available agent on the simulated envs, short episodes: a few minutes on a 2-core machine
    "quick": {
        "rank_by": "missed_assoc_pct",
        "grid": [
            {"env": "SlamGym/MdaCircle-v0", "agents": "*", "seeds": 3, "env_kwargs": {"episode_steps": 300}},
            {"env": "SlamGym/MdaDense-v0", "agents": "*", "seeds": 2, "env_kwargs": {"episode_steps": 200},
             "sweep": {"clutter_density": [0.005, 0.02, 0.03]}},
            {"env": "SlamGym/MdaDynamic-v0", "agents": "*", "seeds": 3, "env_kwargs": {"episode_steps": 200}},
            {"env": "SlamGym/PhdSynthetic-v0", "agents": "*", "seeds": 2, "env_kwargs": {"episode_steps": 300}},
        ],
    },
    # the grids of the papers' figures and tables
    "paper": {
        "rank_by": "missed_assoc_pct",
        "grid": [
            {"env": "SlamGym/MdaDense-v0", "agents": ["nn", "jcbb", "mda"], "seeds": 20,
             "sweep": {"clutter_density": [0.0025, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03]}},
            {"env": "SlamGym/MdaDynamic-v0", "agents": ["nn", "jcbb", "mda"], "seeds": 20,
             "sweep": {"moving_object_density": [0.001, 0.005, 0.01, 0.015]}},
            {"env": "SlamGym/PhdSynthetic-v0", "agents": ["phd1", "phd2b", "phd3"], "seeds": 100},
        ],
    },
}

#: agents left out of ``"*"`` (the truth-fed ones stay in as references)
_EXCLUDE_FROM_STAR = ("random",)


def _missing_requirement(factory) -> str | None:
    """Why an agent cannot run here (a module it declares in ``requires`` is not installed), or None."""
    import importlib.util

    for module, extra in dict(getattr(factory, "requires", {}) or {}).items():
        if importlib.util.find_spec(module) is None:
            return f"needs {module}: pip install 'slam-gym[{extra}]'"
    return None


def _available_agents() -> tuple[list[str], dict[str, str]]:
    """The agents of ``"*"`` (every registered one but the excluded) and those left out for a missing extra."""
    out, skipped = [], {}
    for name in registry.names():
        if name in _EXCLUDE_FROM_STAR:
            continue
        try:
            factory = registry.factory(name)
        except ImportError as exc:  # an optional extra is missing at import time
            skipped[name] = f"cannot be imported: {exc}"
            continue
        why = _missing_requirement(factory)
        if why:
            skipped[name] = why
            continue
        out.append(name)
    return out, skipped


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _grid_seeds(seeds, b: int) -> list[int]:
    """A block's seeds: a count (int >= 0, seeds 0..n-1) or a list of ints >= 0."""
    if _is_int(seeds) and seeds >= 0:
        return list(range(int(seeds)))
    if isinstance(seeds, list) and all(_is_int(s) and s >= 0 for s in seeds):
        return [int(s) for s in seeds]
    raise ValueError(f"grid block {b}: seeds must be a count (an int >= 0) or a list of ints >= 0, got {seeds!r}")


def _check_block(b: int, block) -> None:
    """Refuse a grid block whose keys have the wrong types (one-line ValueError naming the block and key)."""
    if not isinstance(block, dict):
        raise ValueError(f"grid block {b}: must be a table ([[grid]] with env, agents, seeds, ...), got {block!r}")
    extra = set(block) - {"env", "agents", "seeds", "env_kwargs", "agent_kwargs", "sweep"}
    if extra:
        raise ValueError(f"grid block {b}: unknown key(s) {sorted(extra)}; valid: env, agents, seeds, "
                         "env_kwargs, agent_kwargs, sweep")
    agents = block.get("agents", "*")
    if agents != "*" and not (isinstance(agents, list) and all(isinstance(a, str) for a in agents)):
        raise ValueError(f"grid block {b}: agents must be \"*\" or a list of agent names, got {agents!r}")
    for key in ("env_kwargs", "agent_kwargs", "sweep"):
        if not isinstance(block.get(key, {}), dict):
            raise ValueError(f"grid block {b}: {key} must be a table, got {block[key]!r}")
    for name, values in block.get("sweep", {}).items():
        if not isinstance(values, list):
            raise ValueError(f"grid block {b}: sweep.{name} must be a list of values, got {values!r}")


def load_grid(preset: str | None = None, config: str | Path | None = None, env_ids: Iterable[str] | None = None,
              allow_import: bool = False) -> Grid:
    """A grid from a preset name or a TOML file (same keys as :data:`PRESETS`); unknown names are refused.

    Agents are registered names (:mod:`slam_gym.registry`). A ``module:Class`` agent imports that module and so runs
    its code: a grid file is something people share, so that needs ``allow_import=True`` (``--allow-import``).
    """
    import slam_gym

    if (preset is None) == (config is None):
        raise ValueError("give exactly one of a preset or a config file")
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; known: {sorted(PRESETS)}")
        spec = PRESETS[preset]
    else:
        path = Path(config)
        try:
            spec = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"cannot read the grid file {path}: {exc}") from exc
    unknown = set(spec) - {"grid", "rank_by"}
    if unknown:
        raise ValueError(f"unknown grid key(s) {sorted(unknown)}; valid: ['grid', 'rank_by']")
    rank_by = spec.get("rank_by", "missed_assoc_pct")
    if rank_by not in METRIC_COLUMNS:
        raise ValueError(f"unknown metric {rank_by!r}; valid: {list(METRIC_COLUMNS)}")
    known_envs = slam_gym.env_ids()
    tasks: list[Task] = []
    sweeps: dict[str, list] = {}
    skipped: dict[str, str] = {}
    first_block: dict[str, int] = {}  # task key -> the block it first appears in
    blocks = spec.get("grid", [])
    if isinstance(blocks, dict):
        raise ValueError("grid must be a list of tables: write each block as [[grid]], not [grid]")
    if not isinstance(blocks, list):
        raise ValueError(f"grid must be a list of tables ([[grid]] blocks), got {blocks!r}")
    for b, block in enumerate(blocks):
        _check_block(b, block)
        env_id = block.get("env")
        if env_id not in known_envs:
            raise ValueError(f"grid block {b}: unknown env id {env_id!r}; registered: {known_envs}")
        seeds = _grid_seeds(block.get("seeds", 1), b)
        if env_ids is not None and env_id not in env_ids:
            continue
        agents = block.get("agents", "*")
        left_out: dict[str, str] = {}
        if agents == "*":
            agents, left_out = _available_agents()
            skipped.update(left_out)
        else:
            agents = list(agents)
        known = agent_names()
        for a in agents:
            if a in known:
                continue
            if ":" not in a:
                raise ValueError(f"grid block {b}: unknown agent {a!r}; known: {known}")
            if not allow_import:
                raise ValueError(f"grid block {b}: agent {a!r} is not a registered name; as 'module:Class' it would "
                                 "import that module and run its code, which needs an explicit opt-in "
                                 "(--allow-import, or load_grid(..., allow_import=True))")
        agent_kwargs = block.get("agent_kwargs", {})
        for a, settings in agent_kwargs.items():
            # keyed by an agent of the block (or one "*" left out here for a missing extra), each a table
            if a not in agents and a not in left_out:
                raise ValueError(f"grid block {b}: agent_kwargs key {a!r} is not an agent of the block {agents}; "
                                 "write the settings per agent, e.g. agent_kwargs = {jcbb = {max_nodes = 100}}")
            if not isinstance(settings, dict):
                raise ValueError(f"grid block {b}: agent_kwargs.{a} must be a table of settings, got {settings!r}")
        sweep = block.get("sweep", {})
        names = sorted(sweep)
        sweeps.setdefault(env_id, [])
        sweeps[env_id] = sorted(set(sweeps[env_id]) | set(names))
        combos = [{}]
        for n in names:
            combos = [{**c, n: v} for c in combos for v in sweep[n]]
        for combo in combos:
            env_kwargs = {**block.get("env_kwargs", {}), **combo}
            for a in agents:
                for s in seeds:
                    task = Task(env_id, a, s, env_kwargs, dict(agent_kwargs.get(a, {})))
                    if task.key in first_block:  # a repeated agent or seed, or blocks that overlap
                        where = "" if first_block[task.key] == b else f" (already in block {first_block[task.key]})"
                        raise ValueError(f"grid block {b}: duplicate task: agent {a!r}, seed {s} on {env_id}"
                                         + (f" with {_canon(env_kwargs)}" if env_kwargs else "") + f"{where}; "
                                         "each episode may appear once in a grid")
                    first_block[task.key] = b
                    tasks.append(task)
    if not tasks:
        raise ValueError("the grid has no episodes")
    return Grid(tuple(tasks), sweeps, rank_by, skipped, bool(allow_import))


# ---- running one episode ----------------------------------------------------------------------------------------
def _versions() -> dict:
    out = {"python": platform.python_version()}
    for dist in ("slam-gym", "numpy", "scipy", "gymnasium"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def _agent_params(agent, kwargs: dict) -> dict:
    settings = getattr(agent, "settings", None)
    if dataclasses.is_dataclass(settings):
        return json.loads(_canon(dataclasses.asdict(settings)))
    return json.loads(_canon(kwargs))


def _episode_row(agent, agent_name: str, agent_kwargs: dict, env_id: str, env_kwargs: dict, seed: int, env,
                 on_step=None) -> dict:
    from .evaluation import run_episode

    row = run_episode(env, agent, seed, on_step=on_step)
    return {"agent": agent_name, "agent_params": _agent_params(agent, agent_kwargs), "env_id": env_id,
            "env_params": env_kwargs, "seed": seed, **row, "versions": _versions()}


def run_task(task: Task, allow_import: bool = False, runtime_agents: dict | None = None) -> dict:
    """Play one task; an exception is recorded in the row (``error``), never raised.

    ``runtime_agents``: agents registered at run time in the parent process (:func:`registry.runtime_entries`),
    installed here first, so that a worker process knows the names the grid was built with.
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import gymnasium as gym

    import slam_gym  # noqa: F401  (registers the ids in a fresh worker)

    if runtime_agents:
        registry.install_runtime_entries(runtime_agents)
    t0 = time.perf_counter()
    try:
        env = gym.make(task.env_id, **task.env_kwargs)
        agent = resolve_agent(task.agent, allow_import, **task.agent_kwargs)
        row = _episode_row(agent, task.agent, task.agent_kwargs, task.env_id, task.env_kwargs, task.seed, env)
        env.close()
        row["error"] = None
    except Exception as exc:  # an episode that raises is recorded and does not stop the grid
        row = {"agent": task.agent, "agent_params": task.agent_kwargs, "env_id": task.env_id,
               "env_params": task.env_kwargs, "seed": task.seed, **{c: float("nan") for c in METRIC_COLUMNS},
               "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=5),
               "versions": _versions()}
    row["key"] = task.key
    row["wall_s"] = time.perf_counter() - t0
    return row


def _evaluate_seeds(seeds) -> list[int]:
    """``evaluate``'s seeds: a count (int >= 1, seeds 0..n-1) or a non-empty iterable of ints >= 0."""
    if _is_int(seeds):
        if seeds >= 1:
            return list(range(int(seeds)))
    elif not isinstance(seeds, (str, bytes, dict)):
        try:
            out = list(seeds)
        except TypeError:
            out = []
        if out and all(_is_int(s) and s >= 0 for s in out):
            return [int(s) for s in out]
    raise ValueError(f"seeds must be an int >= 1 or a non-empty iterable of ints >= 0, got {seeds!r}")


def _step_bar(bar, n_episodes: int):
    """``on_step`` callbacks that advance ``bar`` by one per step, episode by episode.

    The total is the steps so far plus this episode's length (when the source knows it) times the episodes left,
    this one included: exact where the episodes are equally long.

    Parameters
    ----------
    bar : a tqdm bar
    n_episodes : how many episodes the bar spans
    """
    def for_episode(k: int):
        before = bar.n

        def on_step(record) -> None:
            if record.step == 0 and record.n_steps is not None:
                bar.total = before + record.n_steps * (n_episodes - k)
            bar.update(1)

        return on_step

    return for_episode


def evaluate(agent_or_name, env_id: str, seeds, agent_kwargs: dict | None = None, *, progress: bool = False,
             allow_import: bool = False, **env_kwargs):
    """Play ``agent_or_name`` on ``env_id`` for each seed; one DataFrame row per episode.

    Parameters
    ----------
    agent_or_name : an agent object (the :class:`slam_gym.registry.Agent` protocol) or a registered name (a
        ``module:Class`` reference with ``allow_import=True``, which imports that module)
    env_id : a registered id, e.g. ``"SlamGym/MdaDense-v0"``
    seeds : an int n >= 1 (seeds 0..n-1) or a non-empty iterable of ints >= 0
    agent_kwargs : settings when the agent is given by name
    progress : show a progress bar over the episodes' steps on standard error (the results are the same)
    env_kwargs : scenario parameters (e.g. ``clutter_density=0.01``)

    Returns
    -------
    pandas.DataFrame with agent, agent_params, env_id, env_params, seed, the metric columns, the agent's statistics
    (``agent_*``), ``steps``, ``estimator`` and package versions.
    """
    import gymnasium as gym
    import pandas as pd

    import slam_gym

    if env_id not in slam_gym.env_ids():
        raise ValueError(f"unknown env id {env_id!r}; registered: {slam_gym.env_ids()}")
    seeds = _evaluate_seeds(seeds)
    agent_kwargs = dict(agent_kwargs or {})
    if isinstance(agent_or_name, str):
        name, agent = agent_or_name, resolve_agent(agent_or_name, allow_import, **agent_kwargs)
    else:
        agent = agent_or_name
        name = getattr(agent, "name", type(agent).__name__)
    check_render_mode(env_kwargs.get("render_mode"))
    env = gym.make(env_id, **env_kwargs)
    rows = []
    if progress:
        from tqdm import tqdm

        with tqdm(desc=f"{name} on {env_id}", unit="step", file=sys.stderr) as bar:
            on_step = _step_bar(bar, len(seeds))
            for k, s in enumerate(seeds):
                bar.set_postfix_str(f"episode {k + 1}/{len(seeds)}, seed {s}", refresh=False)
                rows.append(_episode_row(agent, name, agent_kwargs, env_id, env_kwargs, s, env, on_step(k)))
            bar.total = bar.n  # the steps played, where an episode ended sooner or its length was not known
    else:
        rows = [_episode_row(agent, name, agent_kwargs, env_id, env_kwargs, s, env) for s in seeds]
    env.close()
    df = pd.DataFrame(rows)
    for col in ("agent_params", "env_params", "versions"):
        df[col] = df[col].map(_canon)
    return df


# ---- the durable results file -------------------------------------------------------------------------------------
def _checksum(record: dict) -> str:
    """sha256 of the canonical JSON of ``record`` without its checksum field (hex).

    Parameters
    ----------
    record : a line's content as JSON reads it back (plain dicts, lists, str, numbers, None)
    """
    content = {k: v for k, v in record.items() if k != _CHECKSUM_KEY}
    return hashlib.sha256(_canon(content).encode()).hexdigest()


def _damaged(path: Path, n: int, what: str) -> ResultsFileError:
    return ResultsFileError(f"{path}: line {n} {what}; the file is damaged and was left untouched. Remove that line "
                            "(its episode is played again), move the file away, or choose another --out")


def _check_record(path: Path, n: int, record) -> None:
    """Refuse line ``n``, a record, that is not a JSON object or whose checksum is missing or does not match."""
    if not isinstance(record, dict):
        raise _damaged(path, n, "is not a results record (not a JSON object)")
    if _CHECKSUM_KEY not in record:
        raise _damaged(path, n, "has no checksum")
    if record[_CHECKSUM_KEY] != _checksum(record):
        raise _damaged(path, n, "does not match its checksum (it was edited or damaged)")


def _read_results(path: Path) -> dict[str, dict]:
    """The records of a results file by task key, a key's newest record winning.

    Parameters
    ----------
    path : the ``results.jsonl`` file; absent: no records

    Returns
    -------
    dict of task key -> record (without its checksum)

    Raises
    ------
    ResultsFileError
        for a file that is not ours (no header), of another format, or damaged: an incomplete last line, a line that
        does not parse or is not a record, a checksum that is missing or does not match. The message names the file
        and the line; the file is never changed.
    """
    if not path.exists():
        return {}
    rows: dict[str, dict] = {}
    with path.open("rb") as fh:
        data = fh.read()
    if not data:
        raise ResultsFileError(f"{path} is empty: not a slam-gym results file; move it away or choose another --out")
    lines = data.split(b"\n")
    if lines[-1] == b"":
        lines.pop()
    else:
        raise ResultsFileError(f"{path}: the last line is incomplete (line {len(lines)}); the file is damaged. "
                               "It was left untouched; repair or remove it, or choose another --out")
    try:
        header = json.loads(lines[0])
    except (json.JSONDecodeError, UnicodeDecodeError):
        header = None
    version = header.get(_HEADER_KEY) if isinstance(header, dict) else None
    if not _is_int(version):
        raise ResultsFileError(f"{path} is not a slam-gym results file (no header line); it was left untouched. "
                               "Choose another --out or move the file away")
    if version < _FORMAT:
        raise ResultsFileError(f"{path} is a results file of format {version}, written by an older slam-gym: this one "
                               f"reads format {_FORMAT} (a checksum on every record) and cannot resume it. It was left "
                               "untouched: move it away or choose another --out")
    if version > _FORMAT:
        raise ResultsFileError(f"{path} is a results file of format {version}, written by a newer slam-gym: this one "
                               f"reads format {_FORMAT}. It was left untouched: upgrade slam-gym, move it away or "
                               "choose another --out")
    if header.get(_CHECKSUM_KEY) != _checksum(header):
        raise ResultsFileError(f"{path}: line 1, the header, has no checksum or does not match it (it was edited or "
                               "damaged); the file was left untouched. Move it away or choose another --out")
    for n, line in enumerate(lines[1:], start=2):
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise _damaged(path, n, "is not a results record (not JSON)") from None
        _check_record(path, n, row)
        if not isinstance(row.get("key"), str):
            raise _damaged(path, n, "is not a results record (no task key)")
        del row[_CHECKSUM_KEY]
        rows[row["key"]] = row
    return rows


class _Appender:
    """Appends one JSON line per record with a single write, flushed and fsynced (durable as it completes).

    Each line carries the checksum of its content as it reads back (:func:`_checksum`); the caller's record is not
    changed.
    """

    def __init__(self, path: Path):
        new = not path.exists()
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if new:
            self.write({_HEADER_KEY: _FORMAT, "created": time.strftime("%Y-%m-%dT%H:%M:%S")})

    def write(self, record: dict) -> None:
        # the checksum is of what JSON reads back (numpy values become plain ones), the content a reader checks
        content = json.loads(json.dumps(record, default=_json_default, allow_nan=True))
        content[_CHECKSUM_KEY] = _checksum(content)
        line = (json.dumps(content, allow_nan=True) + "\n").encode()
        os.write(self.fd, line)
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return str(o)


# ---- backends -----------------------------------------------------------------------------------------------------
def _run_local(tasks: list[Task], workers: int, on_result, job: tuple = ()) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing as mp

    old = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    os.environ.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")  # inherited by the spawned workers
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(run_task, t, *job) for t in tasks]
            for fut in as_completed(futures):
                on_result(fut.result())
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_ray(tasks: list[Task], workers: int, address: str | None, on_result, job: tuple = ()) -> None:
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


# ---- summaries ------------------------------------------------------------------------------------------------------
def bootstrap_ci(values: np.ndarray, n_boot: int = 1000, level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean, from a fixed-seed generator (tables are reproducible)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (float("nan"), float("nan"))
    if v.size == 1:
        return (float(v[0]), float(v[0]))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, (n_boot, v.size))].mean(axis=1)
    a = (1 - level) / 2
    return (float(np.quantile(means, a)), float(np.quantile(means, 1 - a)))


def _iqm(values) -> float | None:
    try:
        from rliable import metrics as rl_metrics  # optional
    except ImportError:
        return None
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(rl_metrics.aggregate_iqm(v[:, None])) if v.size else float("nan")


def _rows_in_grid_order(grid: Grid, rows: dict[str, dict]) -> list[dict]:
    return [rows[t.key] for t in grid.tasks if t.key in rows]


def summarise(grid: Grid, rows: list[dict]):
    """(long DataFrame, summary DataFrame): the tidy table and per (env, sweep value, agent) statistics."""
    import pandas as pd

    id_cols = ["env_id", "env_params", "agent", "agent_params", "seed"]
    records = []
    for r in rows:
        base = {"env_id": r["env_id"], "env_params": _canon(r.get("env_params", {})), "agent": r["agent"],
                "agent_params": _canon(r.get("agent_params", {})), "seed": r["seed"]}
        for m in METRIC_COLUMNS:
            v = r.get(m)
            records.append({**base, "metric": m, "value": float("nan") if v is None else float(v),
                            "error": r.get("error")})
    long = pd.DataFrame(records, columns=id_cols + ["metric", "value", "error"])
    summary = []
    for (env_id, env_params, agent, metric), g in long.groupby(["env_id", "env_params", "agent", "metric"],
                                                              sort=False):
        vals = g["value"].to_numpy()
        lo, hi = bootstrap_ci(vals)
        finite = vals[np.isfinite(vals)]
        summary.append({"env_id": env_id, "env_params": env_params, "agent": agent, "metric": metric,
                        "mean": float(finite.mean()) if finite.size else float("nan"), "ci_low": lo, "ci_high": hi,
                        "iqm": _iqm(vals), "episodes": int(len(vals)),
                        "errors": int(g["error"].notna().sum())})
    return long, pd.DataFrame(summary)


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    a = abs(v)
    return f"{v:.3g}" if a < 1000 else f"{v:.0f}"


def _nees_dof(means) -> int:
    """Degrees of freedom of a table's ``nees``: 3 (x, y, heading), or 2 where no agent has a heading error (the
    truth has no heading, so :meth:`EpisodeMetrics.add_pose` scored the position only)."""
    heading = means["heading_rmse"] if "heading_rmse" in means else None
    nees_known = np.isfinite(means["nees"].to_numpy(dtype=float)).any()
    if nees_known and heading is not None and not np.isfinite(heading.to_numpy(dtype=float)).any():
        return 2
    return NEES_DOF


def markdown(grid: Grid, summary, timing: bool = True) -> str:
    """One table per env and sweep value: mean [95 % CI] per metric, ranked by ``grid.rank_by``."""
    lines = ["# slam-gym leaderboard", ""]
    if grid.rank_by == "nees":
        better = (f"closest to {NEES_DOF}, its degrees of freedom, is best: |ln(nees / {NEES_DOF})| ascending; "
                  "2 degrees of freedom where the truth has no heading")
    else:
        better = f"{'lower' if LOWER_IS_BETTER[grid.rank_by] else 'higher'} is better"
    lines.append(f"Mean over seeds with a 95 % bootstrap interval; ranked by `{grid.rank_by}` ({better}). "
                 "`oracle` is fed ground truth: a reference, not a competitor.")
    lines.append("")
    metrics = [m for m in METRIC_COLUMNS if timing or m != "ms_per_step"]
    for (env_id, env_params), g in summary.groupby(["env_id", "env_params"], sort=False):
        lines.append(f"## {env_id}")
        params = json.loads(env_params)
        if params:
            lines.append("")
            lines.append("parameters: " + ", ".join(f"`{k}={v}`" for k, v in params.items()))
        lines.append("")
        table = g.pivot_table(index="agent", columns="metric", values=["mean", "ci_low", "ci_high"], sort=False,
                              dropna=False)
        means = table["mean"]
        key = means[grid.rank_by] if grid.rank_by in means else means.iloc[:, 0]
        if grid.rank_by == "nees" and "nees" in means:
            dof = _nees_dof(means)
            if dof != NEES_DOF:
                lines.append(f"`nees` has {dof} degrees of freedom here (the truth has no heading): closest to "
                             f"{dof} is best.")
                lines.append("")
            with np.errstate(divide="ignore", invalid="ignore"):
                key = np.abs(np.log(key.astype(float) / dof))  # a NaN NEES stays NaN and ranks last
            order = key.sort_values(ascending=True, na_position="last").index
        else:
            order = key.sort_values(ascending=bool(LOWER_IS_BETTER[grid.rank_by]), na_position="last").index
        eps = g.groupby("agent")["episodes"].max()
        errs = g.groupby("agent")["errors"].max()
        lines.append("| rank | agent | episodes | " + " | ".join(metrics) + " |")
        lines.append("|---|---|---|" + "---|" * len(metrics))
        for rank, agent in enumerate(order, start=1):
            cells = []
            for m in metrics:
                mean = table["mean"].get(m, {}).get(agent, float("nan"))
                lo = table["ci_low"].get(m, {}).get(agent, float("nan"))
                hi = table["ci_high"].get(m, {}).get(agent, float("nan"))
                cells.append(f"{_fmt(mean)} [{_fmt(lo)}, {_fmt(hi)}]" if np.isfinite(mean) else "-")
            note = f" ({int(errs[agent])} failed)" if errs[agent] else ""
            lines.append(f"| {rank} | {agent} | {int(eps[agent])}{note} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plots(grid: Grid, summary, out: Path) -> list[Path]:
    """PNG per (env, swept parameter, metric): the metric against the parameter, one line per agent."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    written = []
    for env_id, names in grid.sweeps.items():
        s = summary[summary["env_id"] == env_id]
        if s.empty:
            continue
        for name in names:
            vals = s["env_params"].map(lambda p: json.loads(p).get(name))
            for metric in ("missed_assoc_pct", "pos_rmse", "ms_per_step"):
                sm = s[(s["metric"] == metric) & vals.notna()].assign(x=vals)
                if sm.empty:
                    continue
                fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
                colours = plt.get_cmap("tab20").colors
                for k, (agent, g) in enumerate(sm.groupby("agent", sort=False)):
                    g = g.sort_values("x")
                    ax.errorbar(g["x"], g["mean"], yerr=[g["mean"] - g["ci_low"], g["ci_high"] - g["mean"]],
                                marker="osD^v<>ph*"[k % 10], capsize=3, label=agent, color=colours[k % 20])
                if metric != "missed_assoc_pct" or sm["mean"].max() > 10 * max(sm["mean"].median(), 1e-9):
                    ax.set_yscale("log")  # agents differ by orders of magnitude (time, a diverging filter)
                ax.set_xlabel(name)
                ax.set_ylabel(metric)
                ax.set_title(env_id, fontsize=9)
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7)
                fig.tight_layout()
                path = out / f"{env_id.split('/')[-1]}_{name}_{metric}.png"
                fig.savefig(path)
                plt.close(fig)
                written.append(path)
    return written


def write_tables(grid: Grid, rows: list[dict], out: Path) -> dict:
    long, summary = summarise(grid, rows)
    long.to_csv(out / "results.csv", index=False)
    try:
        import pandas as pd

        wide = pd.DataFrame([{k: (_canon(v) if isinstance(v, dict) else v) for k, v in r.items()} for r in rows])
        wide.to_parquet(out / "results.parquet", index=False)
    except ImportError:
        pass
    md = markdown(grid, summary)
    (out / "leaderboard.md").write_text(md + "\n")
    pngs = plots(grid, summary, out)
    return {"markdown": md, "summary": summary, "long": long, "plots": pngs}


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
    return " {" + ", ".join(f"{k}: {_canon(v)}" for k, v in kwargs.items()) + "}"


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

    envs = {(t.env_id, _canon(t.env_kwargs)): t.env_kwargs for t in tasks}
    for (env_id, _), env_kwargs in envs.items():
        try:
            check_render_mode(env_kwargs.get("render_mode"))
            with warnings.catch_warnings():  # the episodes' own envs say the same where they should
                warnings.simplefilter("ignore")
                gym.make(env_id, **env_kwargs).close()
        except Exception as exc:  # whatever stops the env would fail every one of its episodes
            note(exc, env_id + _settings(env_kwargs))
    agents = {(t.agent, _canon(t.agent_kwargs)): t.agent_kwargs for t in tasks}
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
    (:func:`_preflight`): a missing data set, a render mode that cannot be honoured or an agent's bad setting is one
    ValueError naming each problem, instead of the same error recorded for each of its episodes. Not with a Ray
    cluster (``address``), whose workers have their own environment and data.
    """
    from tqdm import tqdm

    # everything that can be checked is checked before the folder or the results file is made
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; valid: ['local', 'ray']")
    if workers is not None and not (_is_int(workers) and workers >= 1):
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
    done = _read_results(path)  # refuses foreign or damaged files before anything is written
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
        appender = _Appender(path)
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
                _run_local(todo, workers, on_result, job)
            else:
                _run_ray(todo, workers, address, on_result, job)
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
    rows = _rows_in_grid_order(grid, done)
    result = write_tables(grid, rows, out)
    result["timing"] = {"episodes_run": len(todo), "episodes_s": episodes_s, "preflight_s": preflight_s}
    result["episodes_failed"] = sum(1 for r in rows if r.get("error"))
    return result
