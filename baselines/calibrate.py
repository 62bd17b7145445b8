"""Sweep a learned agent's ``assoc_bias`` on validation seeds and store the chosen value in the checkpoint
(``python scripts/calibrate_bias.py``, ``python -m baselines.calibrate``).

The bias is added to the candidate-landmark logits before the argmax (a cost-sensitive decision rule: the policy is
trained on a balanced cross-entropy, but a missed association of a mapped landmark and a clutter return taken for a
landmark cost differently). Validation seeds (20000+) are disjoint from the training seeds (< 10000) and from the
test seeds of the reported comparison (10000-10049). Example::

    python -m baselines.calibrate --checkpoint baselines/checkpoints/imitation_MdaDense.pt \
        --env SlamGym/MdaDense-v0 --env-kwarg clutter_density=0.03 --env-kwarg episode_steps=300 \
        --seeds 20000:20006 --biases 0,1,2,3 --reference nn jcbb --set 2.0
"""

from __future__ import annotations

import argparse
import sys

from slam_gym.reproduce.common import one_blas_thread, parse_kv, parse_seeds


def main(argv=None, prog: str | None = None) -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--env", required=True)
    p.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--seeds", default="20000:20006", help="A:B or a,b,c (validation seeds: 20000+)")
    p.add_argument("--biases", default="0,1,2,3")
    p.add_argument("--reference", nargs="*", default=[], help="agents to show on the same seeds (e.g. nn jcbb)")
    p.add_argument("--set", type=float, default=None, help="store this bias in the checkpoint's metadata")
    args = p.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        p.error(f"--seeds: {exc}")

    import torch

    import slam_gym

    from .agent import LearnedAgent

    env_kwargs = parse_kv(args.env_kwarg, "--env-kwarg")
    sweep = {}
    with one_blas_thread():  # as the leaderboard's workers: one BLAS thread per agent
        for name in args.reference:
            df = slam_gym.evaluate(name, args.env, seeds, **env_kwargs)
            print(f"{name:>12}: missed_assoc_pct {df.missed_assoc_pct.mean():.3f}  "
                  f"assoc_tnr {df.assoc_tnr.mean():.4f}", flush=True)
        for b in [float(x) for x in args.biases.split(",")]:
            df = slam_gym.evaluate(LearnedAgent(checkpoint=args.checkpoint, assoc_bias=b), args.env, seeds,
                                   **env_kwargs)
            sweep[b] = (float(df.missed_assoc_pct.mean()), float(df.assoc_tnr.mean()))
            print(f"  bias {b:>5.2f}: missed_assoc_pct {sweep[b][0]:.3f}  assoc_tnr {sweep[b][1]:.4f}", flush=True)
    if args.set is not None:
        ck = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
        ck.setdefault("meta", {})
        ck["meta"]["assoc_bias"] = float(args.set)
        found = "; ".join(f"{b:g}: missed {m:.3f} tnr {t:.4f}" for b, (m, t) in sweep.items())
        ck["meta"]["assoc_bias_sweep"] = f"validation seeds {args.seeds}, {env_kwargs}: {found}"
        torch.save(ck, args.checkpoint)
        print(f"stored assoc_bias={args.set} in {args.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
