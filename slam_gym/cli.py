"""The ``slam-gym`` command line: ``list``, ``run``, ``leaderboard``, ``reproduce`` and ``bench``.

Subcommands that live outside the env package (``train``) join through the ``slam_gym.commands`` entry-point group,
``name = "module:function"`` with ``function(argv: list[str], prog: str) -> int``: every argument after the name
passes through, and the module is imported only when its subcommand runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from importlib import metadata

from . import registry
from .env import check_render_mode
from .metrics import METRIC_COLUMNS
from .registration import env_ids
from .reproduce.common import parse_kv

COMMANDS_GROUP = "slam_gym.commands"
_ALLOW_IMPORT_HELP = ("accept agents given as module:Class, which imports that module and runs its code (off by "
                      "default: only registered names)")


def cmd_list(args) -> int:
    print("environments:")
    for env_id in env_ids():
        print(f"  {env_id}")
    print("agents:")
    for name in registry.names():
        print(f"  {name}")
    from .datasets import DataNotFoundError
    from .recorded.manifest import MANIFEST, registered_logs

    try:
        logs = registered_logs()
    except (DataNotFoundError, ValueError) as exc:  # no data directory, or a manifest that does not parse
        logs, why = {}, str(exc)
    else:
        why = None
    if logs:
        print(f"recorded logs (SlamGym/RecordedLog-v0 --env-kwarg log=NAME; {MANIFEST} in the data directory):")
        for name in sorted(logs):
            print(f"  {name}")
    elif why and MANIFEST in why:
        print(f"slam-gym: {why}", file=sys.stderr)
    return 0


def cmd_run(args) -> int:
    import gymnasium as gym
    from tqdm import tqdm

    from .evaluation import play_warm_up, run_episode

    if args.env not in env_ids():
        raise SystemExit(f"slam-gym: unknown env id {args.env!r}; registered: {env_ids()}")
    if args.episodes < 1:
        raise SystemExit("slam-gym: --episodes must be at least 1")
    if args.seed < 0:  # gymnasium refuses it in reset, with a traceback
        raise SystemExit("slam-gym: --seed must be >= 0")
    env_kwargs = parse_kv(args.env_kwarg, "--env-kwarg")
    agent_kwargs = parse_kv(args.agent_kwarg, "--agent-kwarg")
    # ValueError: a bad setting, a render mode the env cannot honour here (e.g. "human" without pygame, which
    # gymnasium would only report once it wraps the env); ImportError: a learned agent without torch (the message
    # names the extra); TypeError: a factory whose result is not an agent; gymnasium's own errors
    try:
        check_render_mode(env_kwargs.get("render_mode"))
        env = gym.make(args.env, **env_kwargs)
        agent = registry.make(args.agent, allow_import=args.allow_import, **agent_kwargs)
    except (ValueError, TypeError, FileNotFoundError, ImportError, gym.error.Error) as exc:
        raise SystemExit(f"slam-gym: {exc}") from exc
    try:  # untimed, a separate instance: the agent's kernels load (or compile) here, not in the first episode's time
        play_warm_up(env, registry.make(args.agent, allow_import=args.allow_import, **agent_kwargs), args.seed)
    except gym.error.Error as exc:
        raise SystemExit(f"slam-gym: {exc}") from exc
    rows = []
    # one bar over the steps of all episodes (an mda episode of a few thousand steps takes a minute)
    n_steps = getattr(getattr(env.unwrapped, "source", None), "n_frames", None)
    bar = tqdm(total=None if n_steps is None else args.episodes * int(n_steps), desc=f"{args.agent} on {args.env}",
               unit="step", file=sys.stderr, disable=args.quiet)
    for k in range(args.episodes):
        seed = args.seed + k
        bar.set_description(f"{args.agent} on {args.env}, episode {k + 1}/{args.episodes}")
        try:
            row = run_episode(env, agent, seed, on_step=lambda rec: bar.update(1))
        except gym.error.Error as exc:  # raised by the wrappers' reset/step/render, before or after the env's own
            bar.close()
            raise SystemExit(f"slam-gym: {exc}") from exc
        rows.append({"env_id": args.env, "agent": args.agent, "seed": seed, **row})
        bar.set_postfix(pos_rmse=f"{row['pos_rmse']:.3g}", tpr=f"{row['assoc_tpr']:.3g}")
    bar.close()
    env.close()
    if args.json:
        json.dump([{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
                   for r in rows], sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    cols = ["seed", "steps", *METRIC_COLUMNS]
    print("  ".join(f"{c:>16}" for c in cols))
    for r in rows:
        print("  ".join(f"{_fmt(r[c]):>16}" for c in cols))
    return 0


def cmd_leaderboard(args) -> int:
    from .leaderboard import ResultsFileError, load_grid, run_leaderboard

    try:
        grid = load_grid(preset=None if args.config else args.preset, config=args.config,
                         allow_import=args.allow_import)
        if args.rank_by:
            from dataclasses import replace

            from .leaderboard.grid import check_rank_by

            names = [n.strip() for arg in args.rank_by for n in arg.split(",") if n.strip()]
            rank_by, also = check_rank_by(names)
            grid = replace(grid, rank_by=rank_by, also_rank_by=also)
        for name, why in sorted(grid.skipped.items()):
            what = name if name.startswith("block ") else f"agent {name}"
            print(f"slam-gym: {what} left out of the grid ({why})", file=sys.stderr)
        result = run_leaderboard(grid, args.out, backend=args.backend, workers=args.workers, address=args.address,
                                 progress=not args.quiet)
    except KeyboardInterrupt:
        # finished episodes are in the results file already (one whole line each): a rerun plays only the rest
        print("slam-gym: interrupted; rerun with the same --out to resume", file=sys.stderr)
        return 130
    # ValueError: a bad grid or option; ResultsFileError (a RuntimeError): a foreign or damaged results file;
    # RuntimeError: a backend that is not installed (ray); OSError: an --out that cannot be created or written
    except (ValueError, ResultsFileError, RuntimeError, OSError) as exc:
        raise SystemExit(f"slam-gym: {exc}") from exc
    print(result["markdown"])
    print(f"\nwritten to {args.out}: results.jsonl, results.csv, leaderboard.md, leaderboard.html"
          + (f", {len(result['plots'])} plots" if result["plots"] else ""), file=sys.stderr)
    n_failed = int(result["episodes_failed"])  # episodes whose latest record holds an error
    if n_failed:
        print(f"slam-gym: {n_failed} episode(s) failed (see the errors above); fix the cause and rerun with the same "
              "--out to retry them", file=sys.stderr)
        return 1
    return 0


def cmd_entry(args) -> int:
    """``reproduce`` and ``bench``: the entry's own parser reads the options after its name
    (:mod:`slam_gym.reproduce`)."""
    from . import reproduce

    return reproduce.main(args.command, args.name, list(args.options), list_only=args.list)


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="slam-gym", description="SLAM data association as a Gymnasium environment")
    sub = p.add_subparsers(dest="command", required=True)
    sp = sub.add_parser("list", help="list env ids and agent names")
    sp.set_defaults(func=cmd_list)
    sp = sub.add_parser("run", help="run an agent on an env for some seeded episodes")
    sp.add_argument("--env", required=True, help="env id, e.g. SlamGym/MdaCircle-v0")
    sp.add_argument("--agent", required=True,
                    help="agent name (see `slam-gym list`), or module:Class with --allow-import")
    sp.add_argument("--seed", type=int, default=0, help="seed of the first episode (episode k uses seed + k)")
    sp.add_argument("--episodes", type=int, default=1)
    sp.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario parameter, e.g. clutter_density=0.01 (repeatable)")
    sp.add_argument("--agent-kwarg", action="append", default=[], metavar="KEY=VALUE",
                    help="agent setting (repeatable)")
    sp.add_argument("--json", action="store_true", help="print one JSON list with one object per episode")
    sp.add_argument("--allow-import", action="store_true", help=_ALLOW_IMPORT_HELP)
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=cmd_run)
    sp = sub.add_parser("leaderboard", help="run a grid of agents x envs x seeds and write the leaderboard")
    which = sp.add_mutually_exclusive_group()
    which.add_argument("--preset", default="quick", help="quick (default), standard, real (the recorded data sets) or paper")
    which.add_argument("--config", help="a TOML grid file instead of a preset")
    sp.add_argument("--out", default="results", help="output folder (resumed if it holds a results file)")
    sp.add_argument("--backend", default="local", choices=["local", "ray"])
    sp.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    sp.add_argument("--address", default=None, help="address of an existing Ray cluster (ray backend)")
    sp.add_argument("--rank-by", action="append", default=None, metavar="METRIC[,METRIC...]",
                    help="metric(s) to rank by, each with its own rank and paired difference; the first orders the "
                         "tables (default: missed_assoc_pct; repeatable)")
    sp.add_argument("--allow-import", action="store_true", help=_ALLOW_IMPORT_HELP)
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=cmd_leaderboard)
    for kind, what in (("reproduce", "a paper's table or figure"), ("bench", "a benchmark")):
        sp = sub.add_parser(kind, help=f"run {what}: CSV, Markdown and PNG in --out (slam-gym {kind} --list)",
                            description=f"slam-gym {kind} NAME [--quick] [--out DIR] [options]: run {what}; "
                            f"`slam-gym {kind} NAME --help` gives its options")
        sp.add_argument("--list", action="store_true", help="list the names, each with what it does")
        sp.add_argument("name", nargs="?", help="which one (see --list)")
        sp.add_argument("options", nargs=argparse.REMAINDER, help="--quick, --out DIR and the entry's own options")
        sp.set_defaults(func=cmd_entry)
    for ep in sorted(metadata.entry_points(group=COMMANDS_GROUP), key=lambda e: e.name):
        if ep.name in sub.choices:
            continue  # a built-in command keeps its name
        sp = sub.add_parser(ep.name, help=f"{ep.value} (slam-gym {ep.name} --help for its options)", add_help=False,
                            prefix_chars="\x00")  # no option of its own: everything passes through
        sp.add_argument("args", nargs=argparse.REMAINDER)
        sp.set_defaults(func=_entry_point_command(ep))
    return p


def _entry_point_command(ep):
    def run(args) -> int:
        return ep.load()(list(args.args), prog=f"slam-gym {ep.name}")

    return run


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
