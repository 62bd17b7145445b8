"""Decision time of agents on identical problems: the problems of seeded episodes (played by the first agent) are
replayed to every agent in turn, problem by problem, so that machine load hits all agents alike. Prints the mean,
median and 90th percentile of the per-call time [ms]. Example::

    python scripts/time_agents.py --env SlamGym/MdaDense-v0 --agents nn jcbb learned-imitation learned-ppo \
        --seeds 10000:10005 --env-kwarg clutter_density=0.03 --env-kwarg episode_steps=300
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--agents", nargs="+", required=True)
    p.add_argument("--seeds", default="10000:10005")
    p.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=None, help="CSV of the summary")
    args = p.parse_args(argv)
    sys.path.insert(0, os.path.dirname(__file__))
    from compare_agents import parse_seeds

    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        p.error(f"--seeds: {exc}")

    import gymnasium as gym
    import numpy as np
    import pandas as pd

    import agents
    import slam_gym
    from slam_gym.cli import parse_kv

    env = gym.make(args.env, **parse_kv(args.env_kwarg, "--env-kwarg"))
    built = {n: agents.make(n) for n in args.agents}
    times = {n: [] for n in args.agents}
    first = built[args.agents[0]]
    for seed in seeds:
        for a in built.values():
            a.reset(seed=seed)
        env.reset(seed=seed)
        done = False
        while not done:
            problem = env.unwrapped.problem
            decisions = None
            for name, a in built.items():
                t0 = time.perf_counter()
                d = a.act(problem)
                times[name].append(1000.0 * (time.perf_counter() - t0))
                if a is first:
                    decisions = d
            _, _, done, _, _ = env.step(slam_gym.Decisions(np.asarray(decisions)))
    rows = [{"agent": n, "calls": len(t), "mean_ms": np.mean(t), "median_ms": np.median(t),
             "p90_ms": np.percentile(t, 90)} for n, t in times.items()]
    df = pd.DataFrame(rows)
    print(df.to_string(index=False))
    if args.out:
        df.to_csv(args.out, index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
