"""Grids: blocks of agents x an env id x parameter sweeps x seeds, from a preset or a TOML file, as tasks."""

from __future__ import annotations

import dataclasses
import hashlib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from .. import registration, registry
from ..evaluation import canonical_json, is_int
from ..metrics import EXTRA_COLUMNS, METRIC_COLUMNS

__all__ = ["Task", "Grid", "PRESETS", "REPORT_COLUMNS", "check_rank_by", "load_grid", "grid_from_spec",
           "resolve_agent", "agent_names"]

#: the columns of the leaderboard's tables, each of which a grid may rank by: the metric columns, the extra ones of
#: the episode records, and ``missed_above_oracle`` (an agent's ``missed_assoc_pct`` minus the ``oracle``'s on the
#: same seed, computed by the report where a block has the oracle)
REPORT_COLUMNS = (*METRIC_COLUMNS[:-1], *EXTRA_COLUMNS, "missed_above_oracle", METRIC_COLUMNS[-1])


def agent_names() -> list[str]:
    """Agent names known to the leaderboard: those of :mod:`slam_gym.registry` (entry points and run-time ones)."""
    return registry.names()


def resolve_agent(name: str, allow_import: bool = False, **kwargs):
    """A new agent from a registered name (or, with ``allow_import``, a ``module:Class`` reference), with keyword
    settings; see :func:`slam_gym.registry.make`."""
    return registry.make(name, allow_import=allow_import, **kwargs)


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
        return hashlib.sha256(canonical_json(dataclasses.asdict(self)).encode()).hexdigest()[:20]


@dataclass(frozen=True)
class Grid:
    """Blocks of tasks in a fixed order; ``rank_by`` orders the tables, and it and ``also_rank_by`` are ranked."""

    tasks: tuple[Task, ...]
    sweeps: dict  # env id -> names of its swept parameters
    rank_by: str = "missed_assoc_pct"
    skipped: dict = field(default_factory=dict)  # agent left out of "*" -> why (a missing optional extra)
    allow_import: bool = False  # the grid may name agents as module:Class (which imports and runs that module)
    also_rank_by: tuple[str, ...] = ()  # more columns ranked (each with its own rank and paired difference)
    #: env id -> a swept parameter whose values are pooled into one table, each (value, seed) a paired unit (a block's
    #: ``pair_over``: e.g. the robots of a recorded data set, each a fixed log)
    pair_over: dict = field(default_factory=dict)

    @property
    def ranked(self) -> tuple[str, ...]:
        """The ranked columns: ``rank_by`` first, then ``also_rank_by`` (each once)."""
        return tuple(dict.fromkeys((self.rank_by, *self.also_rank_by)))


_SIM_ENVS = ("SlamGym/MdaCircle-v0", "SlamGym/MdaDense-v0", "SlamGym/MdaDynamic-v0", "SlamGym/PhdSynthetic-v0")

#: the PHD-SLAM family, and the settings preset of theirs (``agents.phd.presets``) written for each recorded env, so
#: that their rows there measure the filter, not a mismatch of its settings with the sensor (the harness passes the
#: name; the agents own what it means)
PHD_FAMILY = ("phd1", "phd2b", "phd3", "oracle-rbpf")
PHD_SETTINGS = {"SlamGym/Mrclam-v0": "mrclam", "SlamGym/VictoriaPark-v0": "victoria-park"}


def phd_settings(env_id: str) -> dict:
    """``agent_kwargs`` of a grid block on ``env_id``: the PHD family's settings preset there (none elsewhere)."""
    preset = PHD_SETTINGS.get(env_id)
    return {name: {"settings": preset} for name in PHD_FAMILY} if preset else {}


#: agents the standard preset leaves out of "*": the PHD-SLAM family, which brings its own estimator (phd1 misses 20-50 %
#: of the associations on MdaDense; phd3 missed more than every classical agent in every block of the pilot, at a
#: fifth of its CPU time: docs/leaderboard.md), and oracle-rbpf (a second truth-fed reference beside the oracle)
_STANDARD_EXCLUDE = list(PHD_FAMILY)
#: JCBB's node budget a step in the standard preset: unbounded, its tree takes minutes a step at clutter 0.2; with
#: 20,000 nodes (docs/results/association-agents.md) a 150-step episode there still takes 200-280 s of CPU (the pilot),
#: with 2,000 about a tenth. At clutter 0.1 it needs about 100 nodes a step on average, so the budget binds on the
#: hardest steps only
_STANDARD_JCBB = {"jcbb": {"max_nodes": 2_000}}

#: the recorded-data track: every available agent on MRCLAM data set 7 (whole logs of robots 1-5, no added clutter)
#: and on Victoria Park with the PHD-SLAM 3.0 paper's added clutter (Poisson(5) a scan, the env's default); JCBB with
#: the standard preset's node budget, the PHD family with its settings for the env. In the real and paper presets.
#: The five robots' logs are one table, each robot and seed a paired unit (``pair_over``): a log is fixed, and a seed
#: draws only the order of the returns in a frame (and the PHD family's samples), so the logs are what differs most
_REAL_BLOCKS = [
    {"env": "SlamGym/Mrclam-v0", "agents": "*", "seeds": 3, "env_kwargs": {"dataset": 7},
     "sweep": {"robot": [1, 2, 3, 4, 5]}, "pair_over": "robot",
     "agent_kwargs": {**_STANDARD_JCBB, **phd_settings("SlamGym/Mrclam-v0")}, "requires_data": "mrclam7"},
    {"env": "SlamGym/VictoriaPark-v0", "agents": "*", "seeds": 3, "env_kwargs": {"clutter_rate": 5.0},
     "agent_kwargs": {**_STANDARD_JCBB, **phd_settings("SlamGym/VictoriaPark-v0")}, "requires_data": "victoria_park"},
]

#: presets: lists of grid blocks in the TOML file's form
PRESETS: dict[str, dict] = {
    # every available agent on the simulated envs, short episodes, and the classical association agents at clutter 0.1
    # on enough seeds to be told apart: a few minutes on a 2-core machine
    "quick": {
        "rank_by": "missed_assoc_pct",
        "grid": [
            {"env": "SlamGym/MdaCircle-v0", "agents": "*", "seeds": 3, "env_kwargs": {"episode_steps": 300}},
            {"env": "SlamGym/MdaDense-v0", "agents": "*", "seeds": 2, "env_kwargs": {"episode_steps": 200},
             "sweep": {"clutter_density": [0.005, 0.02, 0.03]}},
            # a regime where the association agents separate (JCBB from NN: docs/results/leaderboard-quick.md)
            {"env": "SlamGym/MdaDense-v0", "agents": ["oracle", "nn", "jcbb", "mda", "ip"], "seeds": 6,
             "env_kwargs": {"episode_steps": 200, "clutter_density": 0.1}},
            {"env": "SlamGym/MdaDynamic-v0", "agents": "*", "seeds": 3, "env_kwargs": {"episode_steps": 200}},
            {"env": "SlamGym/PhdSynthetic-v0", "agents": "*", "seeds": 2, "env_kwargs": {"episode_steps": 300}},
        ],
    },
    # the regimes where the agents separate (docs/leaderboard.md); the seed counts are a first choice, to be priced
    # by a pilot
    "standard": {
        "rank_by": "missed_assoc_pct",
        "grid": [
            {"env": "SlamGym/MdaDense-v0", "agents": "*", "exclude": _STANDARD_EXCLUDE, "seeds": 10,
             "env_kwargs": {"episode_steps": 300}, "sweep": {"clutter_density": [0.05, 0.1]},
             "agent_kwargs": _STANDARD_JCBB},
            # JCBB's tree grows exponentially with clutter: at 0.2 it spends its budget on about two steps in three
            # (the pilot), so the episodes are shorter
            {"env": "SlamGym/MdaDense-v0", "agents": "*", "exclude": _STANDARD_EXCLUDE, "seeds": 10,
             "env_kwargs": {"episode_steps": 150, "clutter_density": 0.2}, "agent_kwargs": _STANDARD_JCBB},
            {"env": "SlamGym/MdaDense-v0", "agents": "*", "exclude": _STANDARD_EXCLUDE, "seeds": 10,
             "env_kwargs": {"episode_steps": 300, "dt": 0.3}, "agent_kwargs": _STANDARD_JCBB},
            {"env": "SlamGym/MdaDynamic-v0", "agents": "*", "exclude": _STANDARD_EXCLUDE, "seeds": 10,
             "env_kwargs": {"episode_steps": 300}, "sweep": {"moving_object_density": [0.005, 0.01, 0.02]},
             "agent_kwargs": _STANDARD_JCBB},
            {"env": "SlamGym/MdaCircle-v0", "agents": "*", "exclude": _STANDARD_EXCLUDE, "seeds": 10,
             "env_kwargs": {"episode_steps": 200, "n_landmarks": 150, "range_noise": 0.3, "bearing_noise": 0.0262},
             "agent_kwargs": _STANDARD_JCBB},
            # the real logs: MRCLAM data set 7's five robots, whole logs, one table paired over the robots, one seed
            # each (a seed draws only the order of the returns in a frame; the block is left out where the data are
            # not in SLAM_GYM_DATA; Victoria Park, where one nn episode took over 400 s of CPU, is in the real preset)
            {"env": "SlamGym/Mrclam-v0", "agents": "*", "exclude": _STANDARD_EXCLUDE, "seeds": 1,
             "env_kwargs": {"dataset": 7}, "sweep": {"robot": [1, 2, 3, 4, 5]}, "pair_over": "robot",
             "agent_kwargs": _STANDARD_JCBB, "requires_data": "mrclam7"},
        ],
    },
    # the recorded data sets (needs them in SLAM_GYM_DATA)
    "real": {"rank_by": "missed_assoc_pct", "grid": _REAL_BLOCKS},
    # the grids of the papers' figures and tables, and the recorded-data track
    "paper": {
        "rank_by": "missed_assoc_pct",
        "grid": [
            {"env": "SlamGym/MdaDense-v0", "agents": ["nn", "jcbb", "mda"], "seeds": 20,
             "sweep": {"clutter_density": [0.0025, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03]}},
            {"env": "SlamGym/MdaDynamic-v0", "agents": ["nn", "jcbb", "mda"], "seeds": 20,
             "sweep": {"moving_object_density": [0.001, 0.005, 0.01, 0.015]}},
            {"env": "SlamGym/PhdSynthetic-v0", "agents": ["phd1", "phd2b", "phd3"], "seeds": 100},
            *_REAL_BLOCKS,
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


def _grid_seeds(seeds, b: int) -> list[int]:
    """A block's seeds: a count (int >= 0, seeds 0..n-1) or a list of ints >= 0."""
    if is_int(seeds) and seeds >= 0:
        return list(range(int(seeds)))
    if isinstance(seeds, list) and all(is_int(s) and s >= 0 for s in seeds):
        return [int(s) for s in seeds]
    raise ValueError(f"grid block {b}: seeds must be a count (an int >= 0) or a list of ints >= 0, got {seeds!r}")


#: the keys of a grid block: ``pair_over`` pools a swept parameter's values into one table (each value and seed a
#: paired unit); ``requires_data`` names a data set the block reads, and the block is left out, with the reason in
#: the report, where that data set is not in ``SLAM_GYM_DATA``
_BLOCK_KEYS = ("env", "agents", "exclude", "seeds", "env_kwargs", "agent_kwargs", "sweep", "pair_over",
               "requires_data")


def _check_block(b: int, block) -> None:
    """Refuse a grid block whose keys have the wrong types (one-line ValueError naming the block and key)."""
    if not isinstance(block, dict):
        raise ValueError(f"grid block {b}: must be a table ([[grid]] with env, agents, seeds, ...), got {block!r}")
    extra = set(block) - set(_BLOCK_KEYS)
    if extra:
        raise ValueError(f"grid block {b}: unknown key(s) {sorted(extra)}; valid: {', '.join(_BLOCK_KEYS)}")
    agents = block.get("agents", "*")
    if agents != "*" and not (isinstance(agents, list) and all(isinstance(a, str) for a in agents)):
        raise ValueError(f"grid block {b}: agents must be \"*\" or a list of agent names, got {agents!r}")
    if "exclude" in block:
        exclude = block["exclude"]
        if agents != "*":
            raise ValueError(f"grid block {b}: exclude leaves agents out of agents = \"*\"; this block lists its "
                             f"agents ({agents!r}): leave the names out of the list instead")
        if not (isinstance(exclude, list) and all(isinstance(a, str) for a in exclude)):
            raise ValueError(f"grid block {b}: exclude must be a list of agent names, got {exclude!r}")
    for key in ("env_kwargs", "agent_kwargs", "sweep"):
        if not isinstance(block.get(key, {}), dict):
            raise ValueError(f"grid block {b}: {key} must be a table, got {block[key]!r}")
    for name, values in block.get("sweep", {}).items():
        if not isinstance(values, list):
            raise ValueError(f"grid block {b}: sweep.{name} must be a list of values, got {values!r}")
    if "pair_over" in block and block["pair_over"] not in block.get("sweep", {}):
        raise ValueError(f"grid block {b}: pair_over must name one of the block's swept parameters "
                         f"{sorted(block.get('sweep', {}))}, got {block['pair_over']!r}")
    if "requires_data" in block and not isinstance(block["requires_data"], str):
        raise ValueError(f"grid block {b}: requires_data must be a data set's name (e.g. \"mrclam7\"), "
                         f"got {block['requires_data']!r}")


def _data_missing(name: str) -> str | None:
    """Why the data set ``name`` cannot be read from ``SLAM_GYM_DATA`` (its files are looked for, not hashed); None
    when it can."""
    from .. import datasets

    try:
        datasets.require(name, verify=False, allow_unpinned=True)
    except datasets.DataNotFoundError as exc:
        return str(exc).splitlines()[0]
    return None


def check_rank_by(rank_by) -> tuple[str, tuple[str, ...]]:
    """(the column that orders the tables, the others ranked) from a column name or a non-empty list of them.

    Raises
    ------
    ValueError
        for a name that is not one of :data:`REPORT_COLUMNS`, or a value that is neither a name nor a list of names
    """
    names = [rank_by] if isinstance(rank_by, str) else rank_by
    if not (isinstance(names, (list, tuple)) and names and all(isinstance(n, str) for n in names)):
        raise ValueError(f"rank_by must be a column name or a list of them, got {rank_by!r}")
    for n in names:
        if n not in REPORT_COLUMNS:
            raise ValueError(f"unknown metric {n!r}; valid: {list(REPORT_COLUMNS)}")
    return names[0], tuple(n for n in dict.fromkeys(names[1:]) if n != names[0])


def load_grid(preset: str | None = None, config: str | Path | None = None, env_ids: Iterable[str] | None = None,
              allow_import: bool = False) -> Grid:
    """A grid from a preset name or a TOML file (same keys as :data:`PRESETS`); unknown names are refused.

    Agents are registered names (:mod:`slam_gym.registry`). A ``module:Class`` agent imports that module and so runs
    its code: a grid file is something people share, so that needs ``allow_import=True`` (``--allow-import``).
    """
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
    return grid_from_spec(spec, env_ids, allow_import)


def grid_from_spec(spec: dict, env_ids: Iterable[str] | None = None, allow_import: bool = False) -> Grid:
    """A grid from a spec in the TOML file's form (``{"rank_by": ..., "grid": [block, ...]}``, as :data:`PRESETS`);
    see :func:`load_grid`, which reads a preset's or a file's spec and makes it here."""
    if not isinstance(spec, dict):
        raise ValueError(f"a grid spec must be a table with grid and rank_by, got {spec!r}")
    unknown = set(spec) - {"grid", "rank_by"}
    if unknown:
        raise ValueError(f"unknown grid key(s) {sorted(unknown)}; valid: ['grid', 'rank_by']")
    rank_by, also_rank_by = check_rank_by(spec.get("rank_by", "missed_assoc_pct"))
    known_envs = registration.env_ids()
    tasks: list[Task] = []
    sweeps: dict[str, list] = {}
    skipped: dict[str, str] = {}
    pair_over: dict[str, str] = {}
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
        if "requires_data" in block:
            why = _data_missing(block["requires_data"])
            if why is not None:
                skipped[f"block {b} ({env_id})"] = f"left out: data set {block['requires_data']!r} not found ({why})"
                continue
        if "pair_over" in block:
            if pair_over.get(env_id, block["pair_over"]) != block["pair_over"]:
                raise ValueError(f"grid block {b}: pair_over {block['pair_over']!r} differs from an earlier block's "
                                 f"{pair_over[env_id]!r} on {env_id}; the blocks of one env pool the same parameter")
            pair_over[env_id] = block["pair_over"]
        agents = block.get("agents", "*")
        left_out: dict[str, str] = {}
        known = agent_names()
        if agents == "*":
            exclude = block.get("exclude", [])
            unknown = [a for a in exclude if a not in known]
            if unknown:
                raise ValueError(f"grid block {b}: exclude names unknown agent(s) {unknown}; known: {known}")
            agents, left_out = _available_agents()
            agents = [a for a in agents if a not in exclude]
            left_out = {a: why for a, why in left_out.items() if a not in exclude}
            skipped.update(left_out)
        else:
            agents = list(agents)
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
                                         + (f" with {canonical_json(env_kwargs)}" if env_kwargs else "") + f"{where}; "
                                         "each episode may appear once in a grid")
                    first_block[task.key] = b
                    tasks.append(task)
    if not tasks:
        raise ValueError("the grid has no episodes" + "".join(f"; {k}: {v}" for k, v in skipped.items()))
    return Grid(tuple(tasks), sweeps, rank_by, skipped, bool(allow_import), also_rank_by, pair_over)
