"""Training entry point: ``slam-gym train`` and ``scripts/train.py``.

Hyperparameters come from ``baselines/hyperparams/<algo>.yml`` (or ``--hyperparams FILE``), keyed by env id as in
rl-baselines3-zoo; ``--set KEY=VALUE`` overrides single keys (JSON values). The run writes, in ``--out`` (default
``runs/``): ``<name>.pt`` (a plain torch checkpoint, rewritten at every evaluation and at the end), ``<name>.csv``
(the training log) and ``<name>.cmd.txt`` (the exact command, the resolved hyperparameters and the wall time).

Examples::

    slam-gym train --algo imitation --env SlamGym/MdaDense-v0 --seed 0 --out baselines/checkpoints
    slam-gym train --algo ppo --env SlamGym/MdaDense-v0 --seed 0 --init baselines/checkpoints/imitation_MdaDense.pt
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
ALGOS = ("imitation", "ppo")


def load_hyperparams(algo: str, env_id: str, path: str | None = None) -> dict:
    """The hyperparameter dict of ``env_id`` in the algo's YAML file (or ``path``)."""
    import yaml

    file = Path(path) if path else HYPERPARAMS_DIR / f"{algo}.yml"
    with open(file) as f:
        table = yaml.safe_load(f) or {}
    if env_id not in table:
        raise ValueError(f"no {algo} hyperparameters for {env_id!r} in {file}; keys: {sorted(table)}")
    return dict(table[env_id])


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", required=True, choices=ALGOS)
    p.add_argument("--env", required=True, help="env id, e.g. SlamGym/MdaDense-v0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hyperparams", default=None, help="YAML file keyed by env id (default: baselines/hyperparams)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one hyperparameter")
    p.add_argument("--out", default="runs", help="output folder")
    p.add_argument("--name", default=None, help="file stem (default: <algo>_<preset>)")
    p.add_argument("--init", default=None, help="start from this checkpoint (e.g. PPO from the imitation policy)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: shared machines)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args, argv_for_record: list[str] | None = None, prog: str = "slam-gym train") -> int:
    import torch

    from slam_gym.reproduce.common import parse_kv

    torch.set_num_threads(args.threads)
    hp = load_hyperparams(args.algo, args.env, args.hyperparams)
    for k, v in parse_kv(args.set, "--set").items():
        hp[k] = v
    preset = args.env.split("/")[-1].split("-")[0]
    name = args.name or f"{args.algo}_{preset}"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / f"{name}.pt"
    command = prog + " " + " ".join(shlex.quote(a) for a in (argv_for_record or sys.argv[1:]))
    meta = {"command": command, "seed": args.seed, "hyperparams": json.dumps(hp, sort_keys=True)}
    t0 = time.perf_counter()
    if args.algo == "imitation":
        from .imitation import ImitationConfig, train_imitation

        cfg = ImitationConfig.from_dict(hp)
        train_imitation(args.env, cfg, ckpt, seed=args.seed, init=args.init, progress=not args.quiet, meta=meta)
    else:
        from .ppo import PPOConfig, train_ppo

        cfg = PPOConfig.from_dict(hp)
        train_ppo(args.env, cfg, ckpt, seed=args.seed, init=args.init, progress=not args.quiet, meta=meta)
    wall = time.perf_counter() - t0
    (out / f"{name}.cmd.txt").write_text(
        f"{command}\n\n# hyperparameters (resolved)\n{json.dumps(hp, indent=1, sort_keys=True)}\n\n"
        f"# wall time: {wall / 60:.1f} min, torch threads: {args.threads}\n")
    print(f"wrote {ckpt} ({ckpt.stat().st_size / 1e6:.2f} MB) in {wall / 60:.1f} min", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None, prog: str = "python scripts/train.py") -> int:
    """Parse ``argv`` (default: the command line) and train; ``prog`` names the command in the record."""
    p = argparse.ArgumentParser(prog=prog, description="train a learned association policy")
    add_arguments(p)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    return run(args, argv_for_record=argv, prog=prog)


def cli(argv: list[str], prog: str = "slam-gym train") -> int:
    """``slam-gym train ...``, the ``slam_gym.commands`` entry point: :func:`main`, with a missing torch or SB3
    (imported once the arguments are parsed, so that ``--help`` works without them) said in one line."""
    try:
        return main(argv, prog=prog)
    except ImportError as exc:
        raise SystemExit(f"slam-gym train needs the learn extra (pip install 'slam-gym[learn]'): {exc}") from exc


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
