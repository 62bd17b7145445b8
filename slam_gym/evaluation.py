"""Running agents through the env: one episode (:func:`run_episode`, timed around the agent's own call), its record
(:func:`episode_row`), and a few seeded episodes of one agent as a table (:func:`evaluate`)."""

from __future__ import annotations

import dataclasses
import json
import numbers
import platform
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from . import registry
from .env import check_render_mode
from .metrics import EpisodeMetrics
from .problem import Decisions
from .registration import env_ids

__all__ = ["run_episode", "StepRecord", "OWN_ESTIMATE_COLUMNS", "evaluate", "episode_row", "agent_params",
           "package_versions", "canonical_json", "is_int", "deferral_profile", "DeferralCounter", "one_frame_ambiguity",
           "DEFER_KINDS", "DEFER_TRUTH_CLASSES", "WARM_UP_STEPS", "warm_up_kwargs", "play_warm_up"]

#: the columns an agent's own estimate replaces (the back-end's values are kept as ``backend_<column>``)
OWN_ESTIMATE_COLUMNS = ("pos_rmse", "heading_rmse", "gospa", "nees", "gospa_observed")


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


#: steps of an untimed warm-up episode (:func:`warm_up_kwargs`): enough to call every kernel of an agent once
WARM_UP_STEPS = 5


def warm_up_kwargs(env_kwargs: dict, steps: int = WARM_UP_STEPS) -> dict:
    """The env parameters of an untimed warm-up episode: ``env_kwargs`` with ``episode_steps`` at most ``steps``
    (``steps`` where it is not given or None). An agent's compiled kernels load, or compile, on its first call in a
    process; a short episode first keeps that out of the timed ones."""
    n = env_kwargs.get("episode_steps")
    return {**env_kwargs, "episode_steps": steps if n is None else min(steps, int(n))}


def _act(agent, problem, truth, uses_truth: bool):
    """The agent's decisions for a problem: only an agent with ``uses_truth`` (the oracle) is handed the truth."""
    return agent.act(problem, truth=truth) if uses_truth else agent.act(problem)


def play_warm_up(env: gym.Env, agent, seed: int, steps: int = WARM_UP_STEPS) -> int:
    """Play the first ``steps`` steps of a seeded episode of ``env``, untimed and unscored, and return how many were
    played (fewer where the episode ends sooner).

    The agent's compiled kernels (numba) load, or compile, on its first call in a process; this keeps that out of
    the timed episodes that follow. Those start with ``env.reset(seed=...)`` and ``agent.reset(seed=...)``: the env's
    reset rebuilds the episode, and an agent whose ``reset`` restores its state (the registered ones: tested) then
    plays them as it would have without the warm-up. An agent that keeps state across ``reset`` should be warmed up
    as a separate object (what :func:`evaluate` does for an agent given by name).
    """
    base = env.unwrapped
    agent.reset(seed=seed)
    env.reset(seed=seed)
    uses_truth = bool(getattr(agent, "uses_truth", False))
    for k in range(steps):
        decisions = _act(agent, base.problem, base.oracle_view() if uses_truth else None, uses_truth)
        _, _, terminated, truncated, _ = env.step(Decisions(np.asarray(decisions)))
        if terminated or truncated:
            return k + 1
    return steps


def _episode_length(base) -> int | None:
    n = getattr(getattr(base, "source", None), "n_frames", None)
    return int(n) if isinstance(n, (int, np.integer)) else None


def run_episode(env: gym.Env, agent, seed: int, on_step: Callable[[StepRecord], None] | None = None) -> dict:
    """Play one seeded episode; return the metric columns plus the agent's statistics and the step count.

    The agent is handed only ``env.unwrapped.problem`` (no truth), except an agent with ``uses_truth`` (the
    oracle), which also gets ``env.unwrapped.oracle_view()``. ``ms_per_step`` is the agent's own decision time.

    An agent that keeps its own estimate (``estimate() -> (pose (3,), landmarks (k, 2))``, e.g. PHD-SLAM) is scored
    on it: after each of its decisions its pose is compared with the true pose of that frame, and its final map
    with the map truth; those figures fill ``pos_rmse``, ``heading_rmse``, ``gospa``, ``gospa_observed`` (``nees`` is
    NaN: no covariance)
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
        decisions = _act(agent, problem, truth, uses_truth)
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
        observed = base.observed_truth() if hasattr(base, "observed_truth") else None
        mine = own.result(map_truth, None if map_truth is None else np.asarray(landmarks).reshape(-1, 2),
                          gospa_c=getattr(base, "gospa_c", 20.0), observed_landmarks=observed)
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


def canonical_json(obj) -> str:
    """JSON with sorted keys and no spaces: the one text of a value (task keys, checksums, table groups)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=float)


def is_int(v) -> bool:
    """An integer (Python or numpy), not a bool."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def package_versions() -> dict:
    """The versions of Python and of the packages that make a result, for the record of each episode."""
    out = {"python": platform.python_version()}
    for dist in ("slam-gym", "numpy", "scipy", "gymnasium"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def agent_params(agent, kwargs: dict) -> dict:
    """An agent's settings as plain JSON values: its ``settings`` dataclass where it has one, else ``kwargs``."""
    settings = getattr(agent, "settings", None)
    if dataclasses.is_dataclass(settings):
        return json.loads(canonical_json(dataclasses.asdict(settings)))
    return json.loads(canonical_json(kwargs))


def episode_row(agent, agent_name: str, agent_kwargs: dict, env_id: str, env_kwargs: dict, seed: int, env,
                 on_step=None) -> dict:
    """One episode through :func:`run_episode`, as a record: the agent and env with their parameters, the seed,
    the metric columns, ``reference`` (the agent is fed ground truth, ``uses_truth``: a reference the leaderboard
    shows but does not rank) and the package versions."""
    row = run_episode(env, agent, seed, on_step=on_step)
    return {"agent": agent_name, "agent_params": agent_params(agent, agent_kwargs), "env_id": env_id,
            "env_params": env_kwargs, "seed": seed, "reference": bool(getattr(agent, "uses_truth", False)), **row,
            "versions": package_versions()}


def _evaluate_seeds(seeds) -> list[int]:
    """``evaluate``'s seeds: a count (int >= 1, seeds 0..n-1) or a non-empty iterable of ints >= 0."""
    if is_int(seeds):
        if seeds >= 1:
            return list(range(int(seeds)))
    elif not isinstance(seeds, (str, bytes, dict)):
        try:
            out = list(seeds)
        except TypeError:
            out = []
        if out and all(is_int(s) and s >= 0 for s in out):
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


def _both(first: Callable, second: Callable | None) -> Callable:
    if second is None:
        return first

    def call(rec: StepRecord) -> None:
        first(rec)
        second(rec)

    return call


def evaluate(agent_or_name, env_id: str, seeds, agent_kwargs: dict | None = None, *, progress: bool = False,
             allow_import: bool = False, on_step: Callable[[StepRecord], None] | None = None,
             warm_up: bool = True, **env_kwargs):
    """Play ``agent_or_name`` on ``env_id`` for each seed; one DataFrame row per episode.

    Parameters
    ----------
    agent_or_name : an agent object (the :class:`slam_gym.registry.Agent` protocol) or a registered name (a
        ``module:Class`` reference with ``allow_import=True``, which imports that module)
    env_id : a registered id, e.g. ``"SlamGym/MdaDense-v0"``
    seeds : an int n >= 1 (seeds 0..n-1) or a non-empty iterable of ints >= 0
    agent_kwargs : settings when the agent is given by name
    progress : show a progress bar over the episodes' steps on standard error (the results are the same)
    on_step : called after every step of every episode with its :class:`StepRecord` (:func:`run_episode`), e.g. a
        :class:`DeferralCounter`; outside the agent's timed call, so ``ms_per_step`` does not include it
    warm_up : first play :data:`WARM_UP_STEPS` untimed steps of the first seed's episode (:func:`play_warm_up`), so that
        the first episode's ``ms_per_step`` does not include loading the agent's compiled kernels. An agent given by
        name is warmed up as a separate instance, so its episodes are the same either way; an agent object is warmed
        up itself, so they are the same where its ``reset(seed)`` restores its state (the registered agents' do)
    env_kwargs : scenario parameters (e.g. ``clutter_density=0.01``)

    Returns
    -------
    pandas.DataFrame with agent, agent_params, env_id, env_params, seed, the metric columns, the agent's statistics
    (``agent_*``), ``steps``, ``estimator`` and package versions.
    """
    import gymnasium as gym
    import pandas as pd

    if env_id not in env_ids():
        raise ValueError(f"unknown env id {env_id!r}; registered: {env_ids()}")
    seeds = _evaluate_seeds(seeds)
    agent_kwargs = dict(agent_kwargs or {})
    if isinstance(agent_or_name, str):
        name = agent_or_name
        agent = registry.make(agent_or_name, allow_import=allow_import, **agent_kwargs)
    else:
        agent = agent_or_name
        name = getattr(agent, "name", type(agent).__name__)
    check_render_mode(env_kwargs.get("render_mode"))
    env = gym.make(env_id, **env_kwargs)
    if warm_up:
        own = isinstance(agent_or_name, str)
        play_warm_up(env, registry.make(name, allow_import=allow_import, **agent_kwargs) if own else agent, seeds[0])
    rows = []
    if progress:
        from tqdm import tqdm

        with tqdm(desc=f"{name} on {env_id}", unit="step", file=sys.stderr) as bar:
            bar_step = _step_bar(bar, len(seeds))
            for k, s in enumerate(seeds):
                bar.set_postfix_str(f"episode {k + 1}/{len(seeds)}, seed {s}", refresh=False)
                rows.append(episode_row(agent, name, agent_kwargs, env_id, env_kwargs, s, env,
                                        _both(bar_step(k), on_step)))
            bar.total = bar.n  # the steps played, where an episode ended sooner or its length was not known
    else:
        rows = [episode_row(agent, name, agent_kwargs, env_id, env_kwargs, s, env, on_step) for s in seeds]
    env.close()
    df = pd.DataFrame(rows)
    for col in ("agent_params", "env_params", "versions"):
        df[col] = df[col].map(canonical_json)
    return df


# ---- what an agent defers (harness side) ---------------------------------------------------------------------
#: the kinds of one-frame ambiguity of a measurement (:func:`one_frame_ambiguity` codes 1, 2, 3; 0: clear)
DEFER_KINDS = ("two_gates", "no_gate", "moving_in_gate")
#: the truth classes of a deferred measurement in :func:`deferral_profile`
DEFER_TRUTH_CLASSES = ("mapped_landmark", "new_landmark", "clutter", "moving")


def one_frame_ambiguity(problem, origin: np.ndarray, kinds=DEFER_KINDS) -> np.ndarray:
    """(n,) int8 per pending measurement: 1 + the index in :data:`DEFER_KINDS` of the first of ``kinds`` that holds,
    0 where none does (one frame is not ambiguous). The kinds, in this order: inside two or more landmark gates
    (where an MHT branches), inside none (a first return of a landmark, clutter or a moving object look alike), a
    moving object's return inside a gate (``origin``: the truth of each pending measurement; harness side)."""
    from .sources import ORIGIN_MOVING

    n = problem.n_measurements
    n_gated = np.count_nonzero(problem.gated, axis=1) if problem.n_landmarks else np.zeros(n, dtype=np.int64)
    holds = {"two_gates": n_gated >= 2, "no_gate": n_gated == 0,
             "moving_in_gate": (np.asarray(origin) == ORIGIN_MOVING) & (n_gated >= 1)}
    kind = np.zeros(n, dtype=np.int8)
    for code, name in enumerate(DEFER_KINDS, start=1):
        if name in kinds:
            kind[(kind == 0) & holds[name]] = code
    return kind


class DeferralCounter:
    """An ``on_step`` callback (:func:`run_episode`, :func:`evaluate`) that counts what an agent defers, by the truth
    of each deferred measurement and by its one-frame ambiguity, from the step records (harness side: the truth is the
    record's, the agent never sees it). It adds up over every step it is handed, episode after episode;
    :meth:`profile` gives the counts as :func:`deferral_profile` returns them."""

    def __init__(self):
        self.decisions = 0
        self.deferred = 0
        self.by_truth = dict.fromkeys(DEFER_TRUTH_CLASSES, 0)
        self.by_kind = dict.fromkeys((*DEFER_KINDS, "clear"), 0)

    def __call__(self, rec: StepRecord) -> None:
        from .problem import DEFER
        from .sources import ORIGIN_CLUTTER

        problem, d = rec.problem, rec.decisions
        origin, lm_truth = rec.truth
        fresh = problem.z_age == 0
        self.decisions += int(np.count_nonzero(fresh))
        rows = np.flatnonzero(fresh & (d == DEFER))
        if not rows.size:
            return
        self.deferred += int(rows.size)
        kind = one_frame_ambiguity(problem, origin)
        mapped = np.isin(origin[rows], lm_truth)
        for i, m in zip(rows, mapped):
            o = origin[i]
            cls = ("mapped_landmark" if m else "new_landmark") if o >= 0 else (
                "clutter" if o == ORIGIN_CLUTTER else "moving")
            self.by_truth[cls] += 1
            self.by_kind[DEFER_KINDS[kind[i] - 1] if kind[i] else "clear"] += 1

    def profile(self) -> dict:
        return {"decisions": self.decisions, "deferred": self.deferred, "by_truth": dict(self.by_truth),
                "by_kind": dict(self.by_kind)}


def deferral_profile(agent, env_id: str, seeds, env_kwargs: dict | None = None) -> dict:
    """What an agent defers, by the truth of each deferred measurement and by its one-frame ambiguity.

    Plays ``agent`` (any slam-gym agent without truth: ``act(problem)``) on each seed through :func:`run_episode`
    with a :class:`DeferralCounter`, which at every step reads the truth of the measurements it defers. Returns
    counts: ``decisions`` (pending measurements at age 0, each decided or deferred once there), ``deferred``
    (deferrals of age-0 measurements), ``by_truth`` {class: deferred} over :data:`DEFER_TRUTH_CLASSES` (a landmark
    already in the map, one not yet in it, clutter, a moving object) and ``by_kind`` {kind: deferred} over
    :data:`DEFER_KINDS` and ``"clear"`` (:func:`one_frame_ambiguity`). To count during episodes played anyway, hand a
    :class:`DeferralCounter` to :func:`evaluate` as ``on_step``."""
    env = gym.make(env_id, **(env_kwargs or {}))
    counter = DeferralCounter()
    for seed in seeds:
        run_episode(env, agent, int(seed), on_step=counter)
    env.close()
    return counter.profile()
