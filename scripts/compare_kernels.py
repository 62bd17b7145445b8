"""How far ``kernels="numba"`` and the default numpy code agree over whole episodes (a check, not a test).

    python scripts/compare_kernels.py [--episodes N] [--steps S] [--agents oracle nn jcbb mda]

Runs each agent on each simulated MDA env for seeds 0..N-1 under both settings and prints, per (env, agent): the
episodes whose decisions are identical at every step, the largest difference of the final state mean, and the
largest difference of the metric columns. The kernels agree with numpy to rounding at each step
(``tests/test_kernels*.py``); this measures how often rounding tips a decision over a whole episode.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse

import gymnasium as gym
import numpy as np

import agents
import slam_gym  # noqa: F401
from slam_gym import Decisions
from slam_gym.kernels import load as load_kernels

ENVS = ("SlamGym/MdaCircle-v0", "SlamGym/MdaDense-v0", "SlamGym/MdaDynamic-v0")


def episode(env_id: str, agent: str, seed: int, steps: int | None, kernels: str):
    kwargs = {"kernels": kernels} | ({"episode_steps": steps} if steps else {})
    env = gym.make(env_id, **kwargs).unwrapped
    a = agents.make(agent)
    a.reset(seed=seed)
    env.reset(seed=seed)
    decisions, done = [], False
    while not done:
        d = a.act(env.problem, truth=env.oracle_view()) if agent == "oracle" else a.act(env.problem)
        decisions.append(np.asarray(d).copy())
        done = env.step(Decisions(d))[2]
    return decisions, env.backend.x.copy(), env.episode_metrics()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--steps", type=int, default=None, help="episode length (default: each env's own)")
    ap.add_argument("--agents", nargs="+", default=["oracle", "nn", "jcbb", "mda"])
    args = ap.parse_args(argv)
    if args.episodes < 1 or (args.steps is not None and args.steps < 2):
        ap.error("--episodes must be at least 1 and --steps at least 2")
    unknown = sorted(set(args.agents) - set(agents.names()))
    if unknown:
        ap.error(f"unknown agent(s) {unknown}; see `slam-gym list`")
    try:
        load_kernels("numba")
    except ImportError as e:
        ap.error(str(e))
    print(f"{'env':<24}{'agent':<8}{'identical':>10}{'max |dx|':>11}{'max metric diff':>17}")
    for env_id in ENVS:
        for agent in args.agents:
            same, dx, dm = 0, 0.0, 0.0
            for seed in range(args.episodes):
                da, xa, ma = episode(env_id, agent, seed, args.steps, "numpy")
                db, xb, mb = episode(env_id, agent, seed, args.steps, "numba")
                if len(da) == len(db) and all(np.array_equal(p, q) for p, q in zip(da, db)):
                    same += 1
                    dx = max(dx, float(np.max(np.abs(xa - xb))))
                for key, value in ma.items():
                    a, b = float(value), float(mb[key])
                    if np.isnan(a) != np.isnan(b) or (np.isinf(a) or np.isinf(b)) and a != b:
                        dm = np.inf  # one side has no value (or an infinite one) where the other has another
                    elif np.isfinite(a):
                        dm = max(dm, abs(a - b))
            name = env_id.removeprefix("SlamGym/").removesuffix("-v0")
            print(f"{name:<24}{agent:<8}{f'{same}/{args.episodes}':>10}{dx:>11.1e}{dm:>17.1e}", flush=True)


if __name__ == "__main__":
    main()
