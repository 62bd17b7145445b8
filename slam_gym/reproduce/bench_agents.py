"""Decision time of agents on identical problems: the first agent plays seeded episodes through
:func:`slam_gym.evaluation.run_episode`, and after each of its steps every other agent decides the same problem in
turn (its decisions are timed and dropped), so that machine load hits all agents alike. Writes the mean, median and
90th percentile of the per-call time [ms] (wall clock) and the mean CPU time of a call (``time.process_time``, which
a loaded machine inflates less) to ``bench_agents.csv`` and ``bench_agents.md``, each mean CPU time beside its
target where :data:`TARGETS` has one for the env and its clutter density. The defaults are the published timing of
the learned policies (baselines/README.md): their default path (the compiled forward) against its target, beside
their numpy forward (``learned-imitation:kernels=numpy``); ``--agents mda`` gives mda's against its target at
clutter 0.03, and ``--env-kwarg clutter_density=0.2 --env-kwarg episode_steps=300`` at 0.2.

An agent is a registered name, or ``NAME:KEY=VALUE[:KEY=VALUE...]`` for that agent with those settings (values as
``--env-kwarg`` reads them), shown under that label. Before the timed episodes every agent decides the first problem
once, untimed: what loads on a first call (numba kernels from their cache) is no decision's time.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from . import Entry
from .common import FlattenLists, markdown_table, one_blas_thread, parse_kv, seeds_arg, write_markdown

__all__ = ["ENTRY", "run", "FULL", "QUICK", "TARGETS", "agent_specs_arg"]

#: (env id, env parameters, agents) of the full run and of --quick
FULL = ("SlamGym/MdaDense-v0", ["clutter_density=0.03", "episode_steps=300"],
        ["nn", "jcbb", "learned-imitation", "learned-ppo", "learned-imitation:kernels=numpy",
         "learned-ppo:kernels=numpy"])
#: (env id, clutter density [m^-2], agent) -> target mean decision time [ms] (issue 16: CPU time, one BLAS thread)
TARGETS = {("SlamGym/MdaDense-v0", 0.03, "mda"): 1.0, ("SlamGym/MdaDense-v0", 0.2, "mda"): 3.0,
           ("SlamGym/MdaDense-v0", 0.03, "learned-imitation"): 0.15,
           ("SlamGym/MdaDense-v0", 0.03, "learned-ppo"): 0.15}
#: agents whose time is compared with a target only when they play: they defer measurements, and a replayed problem
#: holds the deferrals of the agent that plays (``--agents mda nn`` times mda on its own problems)
PLAYS = {"mda"}
QUICK = ("SlamGym/MdaCircle-v0", ["episode_steps=20"], ["nn", "jcbb"])


def add_options(p) -> None:
    p.add_argument("--env", default=None, help=f"env id (default: {FULL[0]}; with --quick: {QUICK[0]})")
    p.add_argument("--agents", type=agent_specs_arg, nargs="+", action=FlattenLists, default=None,
                   help=f"agent names or NAME:KEY=VALUE (that agent with these settings), the first plays (default: "
                        f"{' '.join(FULL[2])}; with --quick: {' '.join(QUICK[2])})")
    p.add_argument("--seeds", type=seeds_arg, default=None, help="A:B or a,b,c")
    p.add_argument("--env-kwarg", action="append", default=None, metavar="KEY=VALUE",
                   help="scenario parameter (default with the default env: its published ones; with --env: none)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, env, agents, seeds, env_kwarg) -> dict:
    import gymnasium as gym
    import pandas as pd

    from .. import registry
    from ..evaluation import run_episode

    size = QUICK if quick else FULL
    if env is None:
        env, env_kwarg = size[0], size[1] if env_kwarg is None else env_kwarg
    env_kwargs = parse_kv(env_kwarg or [], "--env-kwarg")
    names = list(dict.fromkeys(agents or size[2]))
    the_env = gym.make(env, **env_kwargs)
    built = {}
    for n in names:
        name, settings = _split_spec(n)
        built[n] = registry.make(name, **settings)
    cpu: dict[str, list[float]] = {n: [] for n in names}
    first, others = _CpuTimed(built[names[0]], cpu[names[0]]), {n: a for n, a in built.items() if n != names[0]}
    times: dict[str, list[float]] = {n: [] for n in names}
    clutter: list[float] = []

    def others_decide(rec) -> None:
        if not clutter:
            clutter.append(float(rec.problem.clutter_density))
        times[names[0]].append(1000.0 * rec.agent_s)
        for name, a in others.items():
            t0, c0 = time.perf_counter(), time.process_time()
            if getattr(a, "uses_truth", False):
                a.act(rec.problem, truth=rec.truth)
            else:
                a.act(rec.problem)
            times[name].append(1000.0 * (time.perf_counter() - t0))
            cpu[name].append(1000.0 * (time.process_time() - c0))

    load0 = _load()
    with one_blas_thread():
        the_env.reset(seed=seeds[0])
        problem, truth = the_env.unwrapped.problem, the_env.unwrapped.oracle_view()
        for a in built.values():  # the first call of each, untimed (kernels load from their cache)
            a.reset(seed=seeds[0])
            if getattr(a, "uses_truth", False):
                a.act(problem, truth=truth)
            else:
                a.act(problem)
        for seed in seeds:
            for a in others.values():
                a.reset(seed=seed)
            run_episode(the_env, first, seed, on_step=others_decide)
    the_env.close()
    density = clutter[0] if clutter else float("nan")
    df = pd.DataFrame([{"agent": n, "calls": len(t), "mean_ms": np.mean(t), "median_ms": np.median(t),
                        "p90_ms": np.percentile(t, 90), "cpu_mean_ms": np.mean(cpu[n]),
                        "target_ms": _target(env, density, n) if (n == names[0] or n not in PLAYS) else np.nan}
                       for n, t in times.items()])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "bench_agents.csv", index=False)
    table = markdown_table(["agent", "calls", "median [ms]", "mean [ms]", "p90 [ms]", "mean CPU [ms]",
                            "target, mean CPU [ms]"],
                           [[r.agent, r.calls, f"{r.median_ms:.3g}", f"{r.mean_ms:.3g}", f"{r.p90_ms:.3g}",
                             f"{r.cpu_mean_ms:.3g}", _verdict(r.cpu_mean_ms, r.target_ms)] for r in df.itertuples()])
    body = (f"# Decision time on identical problems: {env}\n\nParameters {env_kwargs} (clutter density {density:g}), "
            f"seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}), {names[0]} playing, the agents in the order "
            f"{', '.join(names)} on every problem; one BLAS thread (bench_agents.csv); machine load (1-minute load "
            f"average, {os.cpu_count()} CPUs) {load0} at the start, {_load()} at the end.\n\n{table}\n")
    write_markdown(out / "bench_agents.md", body, command or "")
    print(body)
    return {"table": df}


def _load() -> str:
    """The 1-minute load average, as text ("n/a" where the platform has none)."""
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except (AttributeError, OSError):
        return "n/a"


def agent_specs_arg(text: str) -> list[str]:
    """Comma-separated agents, each a registered name or ``NAME:KEY=VALUE[:KEY=VALUE...]``; an unknown name or a
    setting without ``=`` is refused (argparse), naming the registered agents."""
    from .. import registry

    specs = [s for s in text.split(",") if s]
    if not specs:
        raise argparse.ArgumentTypeError(f"no agent in {text!r}; registered: {registry.names()}")
    for spec in specs:
        name, *items = spec.split(":")
        if not registry.is_registered(name):
            raise argparse.ArgumentTypeError(f"unknown agent {name!r} in {spec!r}; registered: {registry.names()}")
        bad = [it for it in items if not it.partition("=")[0] or not it.partition("=")[1]]
        if bad:
            raise argparse.ArgumentTypeError(f"agent {spec!r}: a setting must look like KEY=VALUE, got {bad[0]!r}")
    return specs


def _split_spec(spec: str) -> tuple[str, dict]:
    """``NAME:KEY=VALUE...`` -> (NAME, settings)."""
    name, *items = spec.split(":")
    return name, parse_kv(items, f"agent {spec!r}")


class _CpuTimed:
    """The playing agent, with the CPU time of each decision appended to ``out`` [ms]."""

    def __init__(self, agent, out: list):
        self._agent, self._out = agent, out

    def act(self, problem, **kwargs):
        c0 = time.process_time()
        d = self._agent.act(problem, **kwargs)
        self._out.append(1000.0 * (time.process_time() - c0))
        return d

    def __getattr__(self, name):
        return getattr(self._agent, name)


def _target(env: str, density: float, agent: str) -> float:
    for (e, d, a), ms in TARGETS.items():
        if e == env and a == agent and np.isclose(d, density, rtol=1e-9, atol=0.0):
            return ms
    return float("nan")


def _verdict(mean_ms: float, target_ms: float) -> str:
    if not np.isfinite(target_ms):
        return ""
    if mean_ms <= target_ms:
        return f"<= {target_ms:g}: met"
    return f"<= {target_ms:g}: missed by {mean_ms - target_ms:.3g} ({mean_ms / target_ms:.2f}x)"


ENTRY = Entry(name="agents", kind="bench", run=run, add_options=add_options, has_plot=False,
              description="agents' decision time on identical problems (replayed to each in turn)",
              sizes={"seeds": (list(range(10000, 10005)), [0])})
