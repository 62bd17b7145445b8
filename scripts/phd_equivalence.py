"""Record, or compare against a recording, everything a PHD-SLAM filter computes on seeded synthetic frames (a check
for speed work: an optimisation must leave the filter's numbers unchanged up to float rounding).

    SLAM_GYM_DATA=../shared/data python scripts/phd_equivalence.py record REF.npz [--steps 300]
    SLAM_GYM_DATA=../shared/data python scripts/phd_equivalence.py compare REF.npz [--steps 300]
        [--clutter-rate R]  (more clutter: more hypotheses per step, both the float and the vectorised paths)

Runs phd3 with N = 1 and N = 10 and phd1, phd2b with N = 1 over the first ``--steps`` frames of
SlamGym/PhdSynthetic-v0 (seed 1, the frames of ``scripts/bench_phd.py``; filter seed 2) and keeps, every step, the
particle poses and log weights and every particle's map (log weights, means, covariances, active flags, ids), plus
the step's association output. ``record`` writes them to an ``.npz``; ``compare`` reruns the code on PYTHONPATH and
prints, per run, the max abs difference of each float quantity over all steps (with the quantity's largest magnitude)
and whether every integer / bool / shape agrees exactly. Record with the reference version's code importable and
compare with the new, e.g. from two git worktrees (the reference may predate this script: run a copy of it and of
``bench_phd.py`` placed outside both trees)::

    cd OLD_TREE && SLAM_GYM_DATA=../shared/data PYTHONPATH=$PWD python /tmp/phd_equivalence.py record /tmp/ref.npz
    cd NEW_TREE && SLAM_GYM_DATA=../shared/data PYTHONPATH=$PWD python scripts/phd_equivalence.py compare /tmp/ref.npz
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_phd import synthetic_frames  # noqa: E402

from agents.phd.filter import PhdSettings, PhdSlam  # noqa: E402

RUNS = (("phd3", 1), ("phd3", 10), ("phd1", 1), ("phd2b", 1))
FLOAT_KEYS = ("pose", "log_weight", "map_lw", "map_mean", "map_cov")
EXACT_KEYS = ("map_active", "map_ids", "sizes", "association")


def trace(variant: str, N: int, frames, start) -> dict[str, np.ndarray]:
    """Per-step records of one run, concatenated over steps (``sizes`` holds the map size of every particle)."""
    f = PhdSlam(PhdSettings.variant(variant, n_particles=N))
    f.reset(start, np.random.default_rng(2))
    rec: dict[str, list] = {k: [] for k in FLOAT_KEYS + EXACT_KEYS}
    for controls, dts, z in frames:
        out = f.step(controls, dts, z)
        rec["pose"].append(f.poses)
        rec["log_weight"].append(f.log_weights)
        rec["association"].append(out["association"])
        for gm in f.maps:
            rec["map_lw"].append(gm.log_weights)
            rec["map_mean"].append(gm.means)
            rec["map_cov"].append(gm.covs)
            rec["map_active"].append(gm.active)
            rec["map_ids"].append(gm.ids)
            rec["sizes"].append(np.array([len(gm)]))
    return {k: np.concatenate(v) for k, v in rec.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("record", "compare"))
    ap.add_argument("file")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--clutter-rate", type=float, default=None, help="clutter per frame (more hypotheses per step)")
    args = ap.parse_args()
    env_kwargs = {} if args.clutter_rate is None else {"clutter_rate": args.clutter_rate}
    frames, start = synthetic_frames(args.steps, **env_kwargs)
    traces = {f"{v}_N{N}": trace(v, N, frames, start) for v, N in RUNS}
    if args.mode == "record":
        np.savez_compressed(args.file, **{f"{run}.{k}": a for run, t in traces.items() for k, a in t.items()})
        print(f"recorded {len(traces)} runs of {len(frames)} steps to {args.file}")
        return
    ref = np.load(args.file)
    worst = worst_rel = 0.0
    all_exact = True
    for run, t in traces.items():
        parts = []
        for k in EXACT_KEYS:
            same = t[k].shape == ref[f"{run}.{k}"].shape and np.array_equal(t[k], ref[f"{run}.{k}"])
            all_exact &= same
            parts.append(f"{k} {'same' if same else 'DIFFERENT'}")
        for k in FLOAT_KEYS:
            a, b = t[k], ref[f"{run}.{k}"]
            if a.shape != b.shape:
                parts.append(f"{k} SHAPE {a.shape} vs {b.shape}")
                all_exact = False
                continue
            fin = np.isfinite(b)
            if not np.array_equal(fin, np.isfinite(a)) or not np.array_equal(a[~fin], b[~fin]):
                parts.append(f"{k} NONFINITE DIFFER")
                all_exact = False
                continue
            d = float(np.max(np.abs(a[fin] - b[fin]), initial=0.0))
            scale = float(np.max(np.abs(b[fin]), initial=0.0))
            worst = max(worst, d)
            worst_rel = max(worst_rel, d / scale if scale > 0 else 0.0)
            parts.append(f"{k} {d:.1e} (of {scale:.0e})")
        print(f"{run}: " + ", ".join(parts))
    print(
        f"max abs float difference {worst:.3e} (max relative to the quantity's largest magnitude {worst_rel:.1e}); "
        f"discrete outputs {'identical' if all_exact else 'DIFFER'}"
    )


if __name__ == "__main__":
    main()
