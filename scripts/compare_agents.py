"""Score agents on the same held-out episodes and write one CSV row per (agent, seed) plus a summary.

Example (the issue-7 acceptance comparison)::

    python scripts/compare_agents.py --env SlamGym/MdaDense-v0 --agents nn jcbb learned-imitation learned-ppo \
        --seeds 10000:10050 --env-kwarg clutter_density=0.03 --env-kwarg episode_steps=300 \
        --out baselines/results/mda_dense_0.03.csv
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the leaderboard's workers: one BLAS thread per agent


def parse_seeds(text: str) -> list[int]:
    """``A:B`` (A..B-1) or a comma-separated list."""
    if ":" in text:
        a, b = text.split(":")
        return list(range(int(a), int(b)))
    return [int(s) for s in text.split(",")]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--agents", nargs="+", required=True)
    p.add_argument("--seeds", default="10000:10050", help="A:B or a,b,c (held-out: training uses seeds < 10000)")
    p.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--agent-kwarg", action="append", default=[], metavar="AGENT.KEY=VALUE",
                   help="setting of one agent, e.g. learned-ppo.checkpoint=MdaDynamic")
    p.add_argument("--out", required=True, help="CSV of the per-episode rows; a .summary.csv is written beside it")
    args = p.parse_args(argv)

    import pandas as pd

    import slam_gym
    from slam_gym.cli import parse_kv

    env_kwargs = parse_kv(args.env_kwarg, "--env-kwarg")
    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    import agents
    from tqdm import tqdm

    # episodes interleaved (seed by seed, every agent in turn) so that the agents' ms_per_step see the same load
    settings: dict[str, dict] = {name: {} for name in args.agents}
    for item in args.agent_kwarg:
        name, dot, rest = item.partition(".")
        if not dot or name not in settings:
            raise SystemExit(f"--agent-kwarg must look like AGENT.KEY=VALUE with AGENT in --agents, got {item!r}")
        settings[name].update(parse_kv([rest], "--agent-kwarg"))
    built = {name: agents.make(name, **settings[name]) for name in args.agents}
    frames = []
    for seed in tqdm(seeds, desc="seeds", file=sys.stderr):
        for name, agent in built.items():
            df = slam_gym.evaluate(agent, args.env, [seed], **env_kwargs)
            df["agent"] = name
            frames.append(df)
    rows = pd.concat(frames, ignore_index=True)
    for name in args.agents:
        df = rows[rows.agent == name]
        print(f"{name}: missed_assoc_pct {df.missed_assoc_pct.mean():.3f}  ms_per_step {df.ms_per_step.mean():.3f}",
              file=sys.stderr, flush=True)
    if out.exists():  # append other agents' rows of the same comparison
        old = pd.read_csv(out)
        old = old[~old.agent.isin(args.agents)]
        rows = pd.concat([old, rows], ignore_index=True)
    rows.to_csv(out, index=False)
    cols = ["missed_assoc_pct", "assoc_tpr", "assoc_tnr", "pos_rmse", "ms_per_step"]
    summary = rows.groupby("agent")[cols].agg(["mean", "sem", "median"])
    summary.columns = [f"{a}_{b}" for a, b in summary.columns]
    summary["episodes"] = rows.groupby("agent").size()
    summary.to_csv(out.with_suffix(".summary.csv"))
    print(json.dumps({"env": args.env, "env_kwargs": env_kwargs, "seeds": args.seeds, "agent_kwargs": settings}),
          file=sys.stderr)
    print(summary.to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
