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
    """``A:B`` (A..B-1, 0 <= A < B) or a comma-separated list of distinct seeds >= 0; ValueError otherwise."""
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 2:
            raise ValueError(f"must be A:B or a,b,c, got {text!r}")
        try:
            a, b = (int(x) for x in parts)
        except ValueError:
            raise ValueError(f"A:B must be two integers, got {text!r}") from None
        if a < 0 or a >= b:
            raise ValueError(f"A:B must have 0 <= A < B (the seeds A..B-1), got {text!r}")
        return list(range(a, b))
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"must be A:B or a comma-separated list of integers, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise ValueError(f"seeds must be >= 0, got {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed is listed twice (it would be counted twice), got {text!r}")
    return seeds


def _mismatch(old, env_id: str, env_kwargs: dict, seeds: list[int]) -> str | None:
    """Why the rows ``old`` (of a --out file) are not of this comparison (env id, env parameters, seeds); None if
    they are."""
    import json

    missing = [c for c in ("agent", "env_id", "env_params", "seed") if c not in old.columns]
    if missing:
        return f"it has no {missing} column(s)"
    if old.empty:  # every agent of the file is rerun: nothing old is kept, so nothing can mix
        return None
    if set(old.env_id) != {env_id}:
        return f"its rows are of env {sorted(map(str, set(old.env_id)))}, this run is of {env_id!r}"
    want = json.loads(json.dumps(env_kwargs))
    for params in set(old.env_params):
        try:
            got = json.loads(params)
        except (TypeError, ValueError):
            return f"its env_params {params!r} are not JSON"
        if got != want:
            return f"its rows have env parameters {params}, this run has {json.dumps(want, sort_keys=True)}"
    for name, g in old.groupby("agent"):
        if sorted(g.seed.tolist()) != sorted(seeds):
            return f"its {name} rows have other seeds than this run's"
    return None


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
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        p.error(f"--seeds: {exc}")
    out = Path(args.out)
    old = None
    if out.exists():  # other agents' rows of the same comparison are kept; checked before anything runs
        try:
            old = pd.read_csv(out)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, IsADirectoryError) as exc:
            p.error(f"--out {out} exists and is not a comparison CSV ({type(exc).__name__}); use another --out")
        why = _mismatch(old[~old.agent.isin(args.agents)] if "agent" in old.columns else old, args.env, env_kwargs,
                        seeds)
        if why:
            p.error(f"--out {out} holds another comparison ({why}); use another --out, so that its rows are not "
                    "mixed with this run's")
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
    if old is not None:  # append other agents' rows of the same comparison (checked above)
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
