"""Env steps per second with the oracle agent, single process (a benchmark, not a test), each figure beside its target.

1. Steps/s of SlamGym/MdaCircle-v0 and SlamGym/PhdSynthetic-v0, the oracle played by
   :func:`slam_gym.evaluation.run_episode` on the unwrapped env, through the ``Decisions`` path and through the Gym
   action path (each decision turned into its action code by ``env.encode``, as a policy emitting codes would send
   it), for each ``kernels`` setting (default: ``auto``, the default path, and ``numpy``, the reference;
   :mod:`slam_gym.kernels`).
2. Large maps: SlamGym/MdaDense-v0 with ``--sizes`` landmarks in its 100 x 100 m box (default 100, 300, 1,000), one
   episode of ``--dense-steps`` steps (default 300) on the Decisions path per size and setting; steps/s, the state
   size at the end, the default's speed over the reference's, and the exponent b of a least-squares fit
   time per step ~ a n^b over the sizes n.

The oracle's own decision time and the observation encoding are included; one untimed episode first compiles (or
loads) the compiled kernels. Each figure of part 1 is the best of ``--repeat`` rounds of ``--episodes``
episodes, by wall clock and by the process's CPU time (on a machine shared with other work the CPU figure is the
steadier one; the targets are read against it). Writes ``bench_env.csv``, ``bench_env_dense.csv`` and
``bench_env.md``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from . import Entry
from .common import markdown_table, one_blas_thread, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "bench", "ENVS", "TARGETS", "DENSE_TARGET", "fitted_exponent"]

ENVS = ("SlamGym/MdaCircle-v0", "SlamGym/PhdSynthetic-v0")
#: steps per CPU second of the default path (kernels="auto") with the oracle, issue 16
TARGETS = {"SlamGym/MdaCircle-v0": 10_000, "SlamGym/PhdSynthetic-v0": 5_000}
#: (landmarks, steps per CPU second) of MdaDense on the default path, issue 16
DENSE_TARGET = (1000, 400)
DENSE_ENV = "SlamGym/MdaDense-v0"


class CodesPath(gym.ActionWrapper):
    """Steps the env with the Gym action (one code per measurement slot) for the agent's ``Decisions``."""

    def action(self, action):
        return self.env.unwrapped.encode(action.values)


def bench(env_id: str, episodes: int, kwargs: dict, gym_actions: bool, warm_up: bool = False, seeds=None):
    """(steps per wall-clock second, steps per CPU second, steps, the env) of ``episodes`` oracle episodes (seeds 0 ..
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
    return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0), steps, env


def fitted_exponent(sizes, steps_per_s) -> float:
    """b of the least-squares fit log(time per step) = log a + b log(n) over map sizes n (nan for fewer than 2)."""
    if len(sizes) < 2:
        return float("nan")
    return float(np.polyfit(np.log(sizes), -np.log(steps_per_s), 1)[0])


def _against(value: float, target: float) -> str:
    """'met (+12 %)' or 'missed by 34 %' of a figure against a lower bound."""
    rel = value / target - 1.0
    return f"met (+{100 * rel:.0f} %)" if rel >= 0 else f"missed by {-100 * rel:.0f} %"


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
                   help="the env's kernels settings to time (default: auto, the default path, and numpy, the "
                        "reference)")
    p.add_argument("--steps", type=positive_int, default=None,
                   help="episode_steps (default: each env's own; with --quick: 30)")
    p.add_argument("--sizes", type=positive_int, nargs="+", default=None,
                   help="MdaDense landmark counts of the large-map part (default: 100 300 1000; with --quick: 100 "
                        "300)")
    p.add_argument("--dense-steps", type=positive_int, default=None,
                   help="episode_steps of the large-map part (default: 300; with --quick: 30)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, episodes: int, repeat: int, kernels,
        steps, sizes, dense_steps) -> dict:
    from ..datasets import DataNotFoundError
    from ..kernels import load as load_kernels

    settings = list(kernels or ["auto", "numpy"])
    for k in settings:
        load_kernels(k)  # an ImportError says what to install
    if steps is None and quick:
        steps = 30
    sizes = list(sizes or ([100, 300] if quick else [100, 300, 1000]))
    dense_steps = dense_steps or (30 if quick else 300)
    rows, dense, skipped = [], [], []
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
                    compiled = load_kernels(k).name != "numpy"  # (only compiled kernels need a warm-up)
                    runs = [bench(env_id, episodes, {**kw, "kernels": k}, gym_actions, warm_up=(i == 0 and compiled))
                            for i in range(repeat)]
                    row = dict(env=env_id, kernels=k, path="codes" if gym_actions else "Decisions",
                               steps=runs[0][2], steps_per_s=max(r[0] for r in runs),
                               cpu_steps_per_s=max(r[1] for r in runs), rounds=repeat,
                               target=TARGETS[env_id] if k == "auto" else "")
                    rows.append(row)
                    print(f"{env_id:<28}{k:<7}{row['path']:<11}{row['steps']:>7}{row['steps_per_s']:>9.0f}"
                          f"{row['cpu_steps_per_s']:>9.0f}  {row['target']}", file=sys.stderr, flush=True)
        for n in sizes:
            for k in settings:
                _, cpu, n_steps, env = bench(DENSE_ENV, 1, {"kernels": k, "n_landmarks": n,
                                                            "episode_steps": dense_steps}, False, warm_up=False)
                dense.append(dict(landmarks=n, kernels=k, steps=n_steps, cpu_steps_per_s=cpu,
                                  mapped=int(env.backend.lm_ids.shape[0]), state=int(env.backend.x.shape[0])))
                print(f"{DENSE_ENV} n_landmarks={n:<6}{k:<7}{cpu:>9.0f} steps/s, state {dense[-1]['state']}",
                      file=sys.stderr, flush=True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "bench_env.csv", rows, ["env", "kernels", "path", "steps", "steps_per_s", "cpu_steps_per_s",
                                            "rounds", "target"])
    write_csv(out / "bench_env_dense.csv", dense, ["landmarks", "kernels", "steps", "cpu_steps_per_s", "mapped",
                                                   "state"])
    table = markdown_table(
        ["env", "kernels", "path", "steps", "steps/s", "CPU steps/s", "target (CPU steps/s)"],
        [[r["env"], r["kernels"], r["path"], r["steps"], f"{r['steps_per_s']:,.0f}", f"{r['cpu_steps_per_s']:,.0f}",
          f">= {r['target']:,}: {_against(r['cpu_steps_per_s'], r['target'])}" if r["target"] else ""]
         for r in rows])
    body = (f"# Env speed with the oracle agent\n\nOne process, one BLAS thread; best of {repeat} round(s) of "
            f"{episodes} episode(s) each, after one untimed episode through the timed path for compiled kernels "
            "(bench_env.csv). The targets hold for the default path (kernels='auto').\n\n" + table + "\n")
    if skipped:
        body += "\nSkipped: " + "; ".join(skipped) + "\n"
    if dense:
        by = {(r["landmarks"], r["kernels"]): r for r in dense}
        head = ["landmarks", "mapped at the end", "state size"] + [f"{k} CPU steps/s" for k in settings]
        if "auto" in settings and "numpy" in settings:
            head.append("auto / numpy")
        head.append(f"target (auto, {DENSE_TARGET[0]:,} landmarks)")
        lines = []
        for n in sizes:
            first = by[(n, settings[0])]
            line = [f"{n:,}", first["mapped"], first["state"]] + [f"{by[(n, k)]['cpu_steps_per_s']:,.0f}"
                                                                  for k in settings]
            if "auto" in settings and "numpy" in settings:
                line.append(f"{by[(n, 'auto')]['cpu_steps_per_s'] / by[(n, 'numpy')]['cpu_steps_per_s']:.2f}")
            line.append(f">= {DENSE_TARGET[1]}: {_against(by[(n, 'auto')]['cpu_steps_per_s'], DENSE_TARGET[1])}"
                        if n == DENSE_TARGET[0] and "auto" in settings else "")
            lines.append(line)
        exps = ", ".join(f"{k} n^{fitted_exponent(sizes, [by[(n, k)]['cpu_steps_per_s'] for n in sizes]):.2f}"
                         for k in settings)
        body += (f"\n## Large maps\n\n{DENSE_ENV} with n landmarks in its 100 x 100 m box, seed 0, {dense_steps} "
                 "steps on the Decisions path, one episode per figure (bench_env_dense.csv). The default should "
                 "never be slower than the reference (auto / numpy >= 1).\n\n" + markdown_table(head, lines)
                 + f"\n\nTime per step, least-squares fit over n = {', '.join(map(str, sizes))}: {exps}.\n")
    write_markdown(out / "bench_env.md", body, command or "")
    print(body)
    return {"rows": rows, "dense": dense, "skipped": skipped}


ENTRY = Entry(name="env", kind="bench", run=run, add_options=add_options, has_plot=False,
              description="env steps per second with the oracle (default path and numpy reference, Decisions and "
                          "Gym codes, large maps), each beside its target",
              sizes={"episodes": (3, 1), "repeat": (1, 1)})
