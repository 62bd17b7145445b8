"""Env steps per second with the oracle agent, single process (a benchmark, not a test).

Steps/s of SlamGym/MdaCircle-v0 and SlamGym/PhdSynthetic-v0 (targets on a 2-core machine: 5,000 and 500), the
oracle played by :func:`slam_gym.evaluation.run_episode` on the unwrapped env, through the ``Decisions`` path and
through the Gym action path (each decision turned into its action code by ``env.encode``, as a policy emitting codes
would send it), for each ``kernels`` setting (default: numpy, and numba where it is installed; :mod:`slam_gym.kernels`).
The oracle's own decision time is included; one untimed episode first compiles the kernels. Each figure is the best
of ``--repeat`` rounds of ``--episodes`` episodes, by wall clock and by the process's CPU time (on a machine shared
with other work the CPU figure is the steadier one). Writes ``bench_env.csv`` and ``bench_env.md``.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import gymnasium as gym

from . import Entry
from .common import markdown_table, one_blas_thread, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "bench", "ENVS"]

ENVS = ("SlamGym/MdaCircle-v0", "SlamGym/PhdSynthetic-v0")


class CodesPath(gym.ActionWrapper):
    """Steps the env with the Gym action (one code per measurement slot) for the agent's ``Decisions``."""

    def action(self, action):
        return self.env.unwrapped.encode(action.values)


def bench(env_id: str, episodes: int, kwargs: dict, gym_actions: bool, warm_up: bool = False):
    """(steps per wall-clock second, steps per CPU second, steps) of ``episodes`` oracle episodes (seeds 0 ..
    episodes-1), after one untimed episode if ``warm_up``."""
    from .. import registry
    from ..evaluation import run_episode

    env = gym.make(env_id, **kwargs).unwrapped
    played = CodesPath(env) if gym_actions else env
    oracle = registry.make("oracle")
    if warm_up:  # through the path that is timed, so that each of its kernels is compiled (or loaded) first
        run_episode(played, oracle, seed=episodes)
    steps = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for seed in range(episodes):
        steps += run_episode(played, oracle, seed)["steps"]
    return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0), steps


def _kernels(text: str) -> str:
    import argparse

    from ..kernels import KERNELS

    if text not in KERNELS:
        raise argparse.ArgumentTypeError(f"must be one of {list(KERNELS)}, got {text!r}")
    return text


def add_options(p) -> None:
    p.add_argument("--episodes", type=positive_int, default=None, help="episodes per round")
    p.add_argument("--repeat", type=positive_int, default=None, help="rounds per figure; the best round is kept")
    p.add_argument("--kernels", type=_kernels, nargs="+", default=None,
                   help="the env's kernels settings to time (default: numpy, and numba where installed; with "
                        "--quick: numpy)")
    p.add_argument("--steps", type=positive_int, default=None,
                   help="episode_steps (default: each env's own; with --quick: 30)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, episodes: int, repeat: int, kernels,
        steps) -> dict:
    from ..datasets import DataNotFoundError
    from ..kernels import load as load_kernels

    settings = kernels
    if settings is None:
        settings = ["numpy"] + (["numba"] if not quick and importlib.util.find_spec("numba") is not None else [])
    for k in settings:
        load_kernels(k)  # an ImportError says which extra installs it
    if steps is None and quick:
        steps = 30
    rows, skipped = [], []
    with one_blas_thread():
        for env_id in ENVS:
            kw = {} if steps is None else {"episode_steps": steps}
            try:
                gym.make(env_id, **kw).close()
            except DataNotFoundError as e:  # the PHD world is read from the data directory
                print(f"{env_id} skipped: {e}", file=sys.stderr)
                skipped.append(f"{env_id}: {e}")
                continue
            for k in settings:
                for gym_actions in (False, True):
                    runs = [bench(env_id, episodes, {**kw, "kernels": k}, gym_actions,
                                  warm_up=(i == 0 and k != "numpy")) for i in range(repeat)]
                    row = dict(env=env_id, kernels=k, path="codes" if gym_actions else "Decisions",
                               steps=runs[0][2], steps_per_s=max(r[0] for r in runs),
                               cpu_steps_per_s=max(r[1] for r in runs), rounds=repeat)
                    rows.append(row)
                    print(f"{env_id:<28}{k:<9}{row['path']:<12}{row['steps']:>8}{row['steps_per_s']:>10.0f}"
                          f"{row['cpu_steps_per_s']:>13.0f}", file=sys.stderr, flush=True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "bench_env.csv", rows, ["env", "kernels", "path", "steps", "steps_per_s", "cpu_steps_per_s",
                                            "rounds"])
    table = markdown_table(["env", "kernels", "path", "steps", "steps/s", "CPU steps/s"],
                           [[r["env"], r["kernels"], r["path"], r["steps"], f"{r['steps_per_s']:,.0f}",
                             f"{r['cpu_steps_per_s']:,.0f}"] for r in rows])
    body = (f"# Env speed with the oracle agent\n\nOne process, one BLAS thread; best of {repeat} round(s) of "
            f"{episodes} episode(s) each, after one untimed episode through the timed path for compiled kernels "
            f"(bench_env.csv).\n\n{table}\n")
    if skipped:
        body += "\nSkipped: " + "; ".join(skipped) + "\n"
    write_markdown(out / "bench_env.md", body, command or "")
    print(body)
    return {"rows": rows, "skipped": skipped}


ENTRY = Entry(name="env", kind="bench", run=run, add_options=add_options, has_plot=False,
              description="env steps per second with the oracle, numpy and numba kernels, Decisions and Gym codes",
              sizes={"episodes": (3, 1), "repeat": (1, 1)})
