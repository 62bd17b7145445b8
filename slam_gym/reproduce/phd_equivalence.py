"""Record, or compare against a recording, everything a PHD-SLAM filter computes on seeded synthetic frames (a check
for speed work: an optimisation must leave the filter's numbers unchanged up to float rounding).

    slam-gym bench phd-equivalence --record REF.npz [--steps 300]
    slam-gym bench phd-equivalence --compare REF.npz [--steps 300] [--clutter-rate R]

Runs phd3 with N = 1 and N = 10 and phd1, phd2b with N = 1 over the first ``--steps`` frames of
SlamGym/PhdSynthetic-v0 (seed 1, the frames of ``slam-gym bench phd``; filter seed 2) and keeps, every step, the
particle poses and log weights and every particle's map (log weights, means, covariances, active flags, ids), plus
the step's association output. ``--record`` writes them to an ``.npz``; ``--compare`` reruns the code that is
importable and reports, per run, the max abs difference of each float quantity over all steps (with the quantity's
largest magnitude) and whether every integer / bool / shape agrees exactly. Record with the reference version's code
importable and compare with the new, e.g. from two git worktrees (``PYTHONPATH=OLD_TREE slam-gym bench
phd-equivalence --record /tmp/ref.npz``, then the same with ``--compare`` from the new tree). Writes
``phd_equivalence.csv`` and ``phd_equivalence.md`` into ``--out``. More clutter (``--clutter-rate``) means more
hypotheses per step, through both the float and the vectorised paths.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import Entry
from .bench_phd import FILTER_SEED, phd_filter, synthetic_frames
from .common import markdown_table, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "trace", "RUNS"]

RUNS = (("phd3", 1), ("phd3", 10), ("phd1", 1), ("phd2b", 1))
FLOAT_KEYS = ("pose", "log_weight", "map_lw", "map_mean", "map_cov")
EXACT_KEYS = ("map_active", "map_ids", "sizes", "association")


def trace(f, frames, start) -> dict[str, np.ndarray]:
    """Per-step records of one run of filter ``f`` (restarted at ``start``), concatenated over steps (``sizes``
    holds the map size of every particle)."""
    f.reset(start, np.random.default_rng(FILTER_SEED))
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


def add_options(p) -> None:
    which = p.add_mutually_exclusive_group()  # one of them: see check
    which.add_argument("--record", type=Path, metavar="FILE", help="write the traces to this .npz")
    which.add_argument("--compare", type=Path, metavar="FILE", help="compare the traces with this recording")
    p.add_argument("--steps", type=positive_int, default=None, help="frames per run")
    p.add_argument("--clutter-rate", type=float, default=None, help="clutter per frame (more hypotheses per step)")


def _compare(traces: dict, ref) -> tuple[list[dict], float, float, bool]:
    rows, worst, worst_rel, all_exact = [], 0.0, 0.0, True
    for run_name, t in traces.items():
        for k in EXACT_KEYS:
            key = f"{run_name}.{k}"
            same = key in ref and t[k].shape == ref[key].shape and np.array_equal(t[k], ref[key])
            all_exact &= same
            rows.append(dict(run=run_name, quantity=k, kind="exact", same=same, max_abs_diff="", scale=""))
        for k in FLOAT_KEYS:
            key = f"{run_name}.{k}"
            a = t[k]
            b = ref[key] if key in ref else None
            if b is None or a.shape != b.shape:
                rows.append(dict(run=run_name, quantity=k, kind="float", same=False, max_abs_diff="shape",
                                 scale=""))
                all_exact = False
                continue
            fin = np.isfinite(b)
            if not np.array_equal(fin, np.isfinite(a)) or not np.array_equal(a[~fin], b[~fin]):
                rows.append(dict(run=run_name, quantity=k, kind="float", same=False, max_abs_diff="non-finite",
                                 scale=""))
                all_exact = False
                continue
            d = float(np.max(np.abs(a[fin] - b[fin]), initial=0.0))
            scale = float(np.max(np.abs(b[fin]), initial=0.0))
            worst = max(worst, d)
            worst_rel = max(worst_rel, d / scale if scale > 0 else 0.0)
            rows.append(dict(run=run_name, quantity=k, kind="float", same=d == 0.0, max_abs_diff=d, scale=scale))
    return rows, worst, worst_rel, all_exact


def check(out_dir: Path, quick: bool, *, record, compare, **_) -> None:
    """One of --record and --compare, and a recording that exists."""
    if (record is None) == (compare is None):
        raise ValueError("give --record FILE or --compare FILE")
    if compare is not None and not Path(compare).is_file():
        raise ValueError(f"--compare: no recording at {compare}")


def run(out_dir: Path, quick: bool, *, command: str | None = None, record, compare, steps: int,
        clutter_rate) -> dict:
    env_kwargs = {} if clutter_rate is None else {"clutter_rate": clutter_rate}
    frames, start, problem = synthetic_frames(steps, **env_kwargs)
    traces = {f"{v}_N{N}": trace(phd_filter(v, N, problem), frames, start) for v, N in RUNS}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if record is not None:
        np.savez_compressed(record, **{f"{r}.{k}": a for r, t in traces.items() for k, a in t.items()})
        body = f"# PHD-SLAM equivalence: recorded\n\n{len(traces)} runs of {len(frames)} steps to `{record}`.\n"
        rows = [dict(run=r, quantity=k, kind="recorded", same="", max_abs_diff="", scale="")
                for r, t in traces.items() for k in t]
        result = {"recorded": str(record)}
    else:
        with np.load(compare) as ref:
            rows, worst, worst_rel, all_exact = _compare(traces, ref)
        body = (f"# PHD-SLAM equivalence against `{compare}`\n\n{len(frames)} steps per run. Max abs float "
                f"difference {worst:.3e} (max relative to the quantity's largest magnitude {worst_rel:.1e}); "
                f"discrete outputs {'identical' if all_exact else 'DIFFER'}.\n\n"
                + markdown_table(["run", "quantity", "same", "max abs difference (largest magnitude)"],
                                 [[r["run"], r["quantity"], r["same"],
                                   f"{r['max_abs_diff']:.1e} ({r['scale']:.0e})"
                                   if isinstance(r["max_abs_diff"], float) else r["max_abs_diff"] or "-"]
                                  for r in rows]) + "\n")
        result = {"max_abs_diff": worst, "max_rel_diff": worst_rel, "discrete_identical": all_exact}
    write_csv(out / "phd_equivalence.csv", rows, ["run", "quantity", "kind", "same", "max_abs_diff", "scale"])
    write_markdown(out / "phd_equivalence.md", body, command or "")
    print(body)
    return result


ENTRY = Entry(name="phd-equivalence", kind="bench", run=run, add_options=add_options, check=check, has_plot=False,
              description="record / compare every number a PHD-SLAM filter computes (a check for speed work)",
              sizes={"steps": (300, 20)})
