"""Env steps per second with the oracle agent, single process (a benchmark, not a test).

    python scripts/bench_env.py [--episodes N] [--repeat R]

Prints steps/s for SlamGym/MdaCircle-v0 and SlamGym/PhdSynthetic-v0 (targets on a 2-core machine: 5,000 and 500),
measured on the unwrapped env stepping with the oracle's Decisions, and with the Gym action path for comparison.
The oracle's own decision time is included. Each figure is the best of R rounds of N episodes, by wall clock and by
the process's CPU time (on a machine shared with other work the CPU figure is the steadier one).
"""

from __future__ import annotations

import os

# One BLAS thread: the target is single-process speed, and threaded BLAS on small matrices only contends for the
# two cores (measured here: 8x slower on PhdSynthetic while other processes run).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time

import gymnasium as gym

import agents
import slam_gym  # noqa: F401
from slam_gym import Decisions


def bench(env_id: str, episodes: int, kwargs: dict, gym_actions: bool) -> tuple[float, float, int]:
    """(steps per wall-clock second, steps per CPU second, steps) of ``episodes`` oracle episodes."""
    env = gym.make(env_id, **kwargs).unwrapped
    oracle = agents.make("oracle")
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=1, help="rounds per figure; the best round is printed")
    args = ap.parse_args()
    if args.episodes < 1 or args.repeat < 1:
        ap.error("--episodes and --repeat must be at least 1")
    print(f"{'env':<28}{'path':<12}{'steps':>8}{'steps/s':>10}{'CPU steps/s':>13}")
    for env_id, kwargs in (("SlamGym/MdaCircle-v0", {}), ("SlamGym/PhdSynthetic-v0", {})):
        for gym_actions in (False, True):
            runs = [bench(env_id, args.episodes, kwargs, gym_actions) for _ in range(args.repeat)]
            wall, cpu, steps = max(r[0] for r in runs), max(r[1] for r in runs), runs[0][2]
            print(f"{env_id:<28}{'codes' if gym_actions else 'Decisions':<12}{steps:>8}{wall:>10.0f}{cpu:>13.0f}")


if __name__ == "__main__":
    main()
