"""Env steps per second with the oracle agent, single process (a benchmark, not a test).

    python scripts/bench_env.py [--episodes N] [--repeat R] [--kernels numpy numba]

Prints steps/s for SlamGym/MdaCircle-v0 and SlamGym/PhdSynthetic-v0 (targets on a 2-core machine: 5,000 and 500),
measured on the unwrapped env stepping with the oracle's Decisions, and with the Gym action path for comparison,
for each ``kernels`` setting (default: numpy, and numba where it is installed; :mod:`slam_gym.kernels`). The
oracle's own decision time is included; one untimed episode first compiles the kernels. Each figure is the best of
R rounds of N episodes, by wall clock and by the process's CPU time (on a machine shared with other work the CPU
figure is the steadier one).
"""

from __future__ import annotations

import os

# One BLAS thread: the target is single-process speed, and threaded BLAS on small matrices only contends for the
# two cores (measured here: 8x slower on PhdSynthetic while other processes run).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import importlib.util
import sys
import time

import gymnasium as gym

import agents
import slam_gym  # noqa: F401
from slam_gym import Decisions
from slam_gym.datasets import DataNotFoundError
from slam_gym.kernels import KERNELS
from slam_gym.kernels import load as load_kernels


def bench(env_id: str, episodes: int, kwargs: dict, gym_actions: bool, warm_up: bool = False):
    """(steps per wall-clock second, steps per CPU second, steps) of ``episodes`` oracle episodes, after one untimed
    episode if ``warm_up``."""
    env = gym.make(env_id, **kwargs).unwrapped
    oracle = agents.make("oracle")
    if warm_up:  # through the path that is timed, so that each of its kernels is compiled (or loaded) first
        env.reset(seed=episodes)
        done = False
        while not done:
            d = oracle.act(env.problem, truth=env.oracle_view())
            done = env.step(env.encode(d) if gym_actions else Decisions(d))[2]
    steps = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for seed in range(episodes):
        env.reset(seed=seed)
        done = False
        while not done:
            d = oracle.act(env.problem, truth=env.oracle_view())
            action = env.encode(d) if gym_actions else Decisions(d)
            _, _, done, _, _ = env.step(action)
            steps += 1
    return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0), steps


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=1, help="rounds per figure; the best round is printed")
    ap.add_argument("--kernels", nargs="+", choices=KERNELS, default=None,
                    help="the env's kernels settings to time (default: numpy, and numba where installed)")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.repeat < 1:
        ap.error("--episodes and --repeat must be at least 1")
    settings = args.kernels
    if settings is None:
        settings = ["numpy"] + (["numba"] if importlib.util.find_spec("numba") is not None else [])
    try:
        for k in settings:
            load_kernels(k)
    except ImportError as e:
        ap.error(str(e))
    print(f"{'env':<28}{'kernels':<9}{'path':<12}{'steps':>8}{'steps/s':>10}{'CPU steps/s':>13}")
    skipped = False
    for env_id in ("SlamGym/MdaCircle-v0", "SlamGym/PhdSynthetic-v0"):
        try:
            gym.make(env_id)
        except DataNotFoundError as e:  # the PHD world is read from the data directory
            print(f"{env_id} skipped: {e}", file=sys.stderr)
            skipped = True
            continue
        for k in settings:
            for gym_actions in (False, True):
                runs = [bench(env_id, args.episodes, {"kernels": k}, gym_actions, warm_up=(i == 0 and k != "numpy"))
                        for i in range(args.repeat)]
                wall, cpu, steps = max(r[0] for r in runs), max(r[1] for r in runs), runs[0][2]
                path = "codes" if gym_actions else "Decisions"
                print(f"{env_id:<28}{k:<9}{path:<12}{steps:>8}{wall:>10.0f}{cpu:>13.0f}", flush=True)
    if skipped:
        sys.exit(1)


if __name__ == "__main__":
    main()
