"""A pilot run that chooses a preset's seed counts, and the page section that shows the measurement.

    SLAM_GYM_DATA=../shared/data python scripts/pilot_leaderboard.py --preset standard --seeds 4 --out pilot \\
        [--workers 2] [--target 0.1] [--budget-min 30] [--docs docs/leaderboard.md]

Plays every block of the preset on ``--seeds`` pilot seeds (0, 1, ...) into ``--out`` (a leaderboard folder: an
interrupted pilot resumes), then, per block (one env and sweep value):

- orders the agents that are not references by their mean ``missed_assoc_pct`` and takes, for each adjacent pair,
  the standard deviation over seeds of the paired difference (``sd``, ddof 1); pairs that decide identically on
  every seed (difference 0 throughout) are counted apart: no seed count separates them;
- the seeds that make the paired 95 % interval of a typical adjacent pair (the median ``sd``) ``--target`` points
  wide on each side: ``n = ceil((1.96 sd / target)^2)``;
- the CPU time of one seed of the block (every agent's mean ``cpu_s``, the episode's process time, which other load
  on the machine does not inflate);
- the recommended seeds (:func:`recommend_seeds`: what the block needs, within the budget);
- with the preset's own seed counts: the half-width that the median ``sd`` gives, and the block's CPU time.

The total CPU time over the workers estimates the run's wall time on a machine with that many free cores.
``--docs`` writes the figures and that reasoning into the page between its pilot markers (appended if it has none).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import statistics
import sys
import textwrap
from pathlib import Path

Z95 = 1.96
#: the share of the time budget the episodes may take (the rest: tables, process start, a slower machine)
BUDGET_SHARE = 0.85
BEGIN = "<!-- pilot: begin (written by scripts/pilot_leaderboard.py; do not edit by hand) -->"
END = "<!-- pilot: end -->"


def block_key(row: dict) -> tuple[str, str]:
    from slam_gym.evaluation import canonical_json

    return row["env_id"], canonical_json(row.get("env_params", {}))


def pilot_figures(rows: list[dict], target: float = 0.1, metric: str = "missed_assoc_pct") -> list[dict]:
    """Per block, in the rows' order: the adjacent pairs' paired standard deviations and what follows from them.

    Parameters
    ----------
    rows : episode records (as the results file holds them, with ``cpu_s`` or ``wall_s``)
    target : the half-width [points of ``metric``] that the paired 95 % interval of a typical adjacent pair should
        have
    metric : the column ranked

    Returns
    -------
    list of dict with ``env_id``, ``env_params``, ``order`` (agents, best mean first), ``means``, ``pairs``
    ((better, worse, mean difference, sd) of adjacent agents), ``identical`` (adjacent pairs equal on every seed),
    ``sd_median`` (over the other pairs; NaN without one), ``seeds_needed``, ``cpu_per_seed`` [s] and ``seeds``
    (the pilot's seeds).
    """
    blocks: dict[tuple, list[dict]] = {}
    for r in rows:
        blocks.setdefault(block_key(r), []).append(r)
    out = []
    for (env_id, params), rs in blocks.items():
        values: dict[str, dict[int, float]] = {}
        cpu: dict[str, list[float]] = {}
        for r in rs:
            cost = r.get("cpu_s", r.get("wall_s"))
            if cost is not None:
                cpu.setdefault(r["agent"], []).append(float(cost))
            v = r.get(metric)
            if r.get("reference") or r.get("error") or v is None or not math.isfinite(float(v)):
                continue
            values.setdefault(r["agent"], {})[int(r["seed"])] = float(v)
        means = {a: statistics.fmean(v.values()) for a, v in values.items()}
        order = sorted(means, key=lambda a: means[a])
        pairs, identical = [], []
        for better, worse in zip(order, order[1:]):
            shared = sorted(set(values[better]) & set(values[worse]))
            d = [values[worse][s] - values[better][s] for s in shared]
            if len(d) < 2:
                continue
            if all(x == 0 for x in d):
                identical.append((better, worse))
                continue
            pairs.append((better, worse, statistics.fmean(d), statistics.stdev(d)))
        sds = [p[3] for p in pairs]
        sd_median = statistics.median(sds) if sds else float("nan")
        needed = math.ceil((Z95 * sd_median / target) ** 2) if sds else 0
        seeds = sorted({int(r["seed"]) for r in rs})
        out.append({"env_id": env_id, "env_params": json.loads(params), "order": order, "means": means,
                    "pairs": pairs, "identical": identical, "sd_median": sd_median, "seeds_needed": needed,
                    "cpu_per_seed": sum(statistics.fmean(c) for c in cpu.values()), "seeds": seeds})
    return out


def world_figures(env_id: str, env_kwargs: dict, seed: int = 0) -> dict:
    """How crowded a block's world is for association, from one episode of truthful decisions (harness-level).

    Returns
    -------
    dict with ``gate_m``: the median gate radius [m] of the landmark returns (sqrt(gate x the largest eigenvalue of
    the innovation covariance, the bearing scaled by the range)); ``spacing_m``: the median distance from a landmark
    to its nearest neighbour [m]; ``ambiguous``: the fraction of landmark returns with another landmark in the gate.
    """
    import gymnasium as gym
    import numpy as np
    from scipy.spatial import cKDTree

    import slam_gym
    from slam_gym.env import oracle_decisions

    env = gym.make(env_id, **env_kwargs).unwrapped
    env.reset(seed=seed)
    radii, ambiguous = [], []
    done = False
    while not done:
        p = env.problem
        origin, lm_truth = env.oracle_view()
        d = oracle_decisions(p, origin, lm_truth)
        for i in np.flatnonzero(d >= 0):
            c = p.columns(d[i:i + 1])[0]
            scale = np.diag([1.0, p.z_pred[i, c, 0]])  # bearing [rad] -> across-range distance [m]
            radii.append(float(np.sqrt(p.gate * np.linalg.eigvalsh(scale @ p.S[i, c] @ scale.T)[-1])))
            ambiguous.append(np.count_nonzero(p.d2[i] <= p.gate) > 1)
        _, _, done, _, _ = env.step(slam_gym.Decisions(d))
    lm = env.source.landmarks
    spacing = cKDTree(lm).query(lm, k=2)[0][:, 1]
    env.close()
    return {"gate_m": float(np.median(radii)), "spacing_m": float(np.median(spacing)),
            "ambiguous": float(np.mean(ambiguous))}


def recommend_seeds(figures: list[dict], budget_cpu_s: float, floor: int = 10) -> dict[int, int]:
    """Seed counts a block (index into ``figures``) within a CPU-time budget.

    Every block gets the seeds its median pair needs for the target (:func:`pilot_figures`), at least ``floor``
    (well above the report's 5 shared seeds to separate, so that the bootstrap interval is near its level), and at
    most a cap common to all blocks: the largest cap whose total CPU time fits ``budget_cpu_s``. Where even
    ``floor`` does not fit, every block gets ``floor``.
    """
    def counts(cap):
        return {k: max(floor, min(f["seeds_needed"], cap)) for k, f in enumerate(figures)}

    def cost(c):
        return sum(figures[k]["cpu_per_seed"] * n for k, n in c.items())

    cap = floor
    top = max([f["seeds_needed"] for f in figures] + [floor])
    while cap < top and cost(counts(cap + 1)) <= budget_cpu_s:
        cap += 1
    return counts(cap)


def _preset_seeds(spec: dict) -> dict[tuple, int]:
    """(env id, canonical env params) -> the preset's seed count, per block and sweep value."""
    from slam_gym.evaluation import canonical_json

    out = {}
    for block in spec["grid"]:
        combos = [{}]
        for name in sorted(block.get("sweep", {})):
            combos = [{**c, name: v} for c in combos for v in block["sweep"][name]]
        seeds = block.get("seeds", 1)
        n = seeds if isinstance(seeds, int) else len(seeds)
        for c in combos:
            out[(block["env"], canonical_json({**block.get("env_kwargs", {}), **c}))] = n
    return out


def _params(p: dict) -> str:
    return ", ".join(f"`{k}={v}`" for k, v in p.items()) or "-"


def page_section(preset: str, figures: list[dict], preset_seeds: dict, target: float, workers: int,
                 budget_min: float, command: str, worlds: dict | None = None) -> str:
    """The Markdown that the docs page shows between its pilot markers (``worlds``: block -> :func:`world_figures`)."""
    from slam_gym.evaluation import canonical_json

    budget_cpu_s = BUDGET_SHARE * budget_min * 60 * workers
    recommended = recommend_seeds(figures, budget_cpu_s)
    lines = [BEGIN, "", f"Pilot of the `{preset}` preset, {len(figures[0]['seeds']) if figures else 0} seeds a "
             f"block, measured by `{command}`.", "",
             "| env | parameters | agents, best mean first | adjacent pairs: sd of the paired difference [points] | "
             f"identical pairs | seeds for ±{target} (median sd) | CPU per seed [s] | recommended seeds | preset seeds "
             "| ± at the preset's seeds | CPU at the preset's seeds [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    total_cpu = 0.0
    for k, f in enumerate(figures):
        n = preset_seeds.get((f["env_id"], canonical_json(f["env_params"])), 0)
        half = Z95 * f["sd_median"] / math.sqrt(n) if n and math.isfinite(f["sd_median"]) else float("nan")
        cpu = f["cpu_per_seed"] * n
        total_cpu += cpu
        order = ", ".join(f"{a} {f['means'][a]:.2f}" for a in f["order"])
        pairs = ", ".join(f"{b}-{a} {sd:.2f}" for a, b, _, sd in f["pairs"]) or "-"
        ident = ", ".join(f"{a}={b}" for a, b in f["identical"]) or "-"
        lines.append(f"| {f['env_id'].split('/')[-1]} | {_params(f['env_params'])} | {order} | {pairs} | {ident} | "
                     f"{f['seeds_needed']} | {f['cpu_per_seed']:.1f} | {recommended[k]} | {n} | "
                     f"{'-' if math.isnan(half) else f'{half:.2f}'} | {cpu:.0f} |")
    wall_min = total_cpu / workers / 60
    if worlds:
        lines += ["", "The worlds (one episode of truthful decisions, seed 0): the median gate radius of a landmark "
                  "return, the median distance between neighbouring landmarks, and the share of landmark returns with "
                  "another landmark in their gate.", "",
                  "| env | parameters | gate radius [m] | landmark spacing [m] | returns with another landmark gated |",
                  "|---|---|---|---|---|"]
        for f in figures:
            w = worlds.get((f["env_id"], canonical_json(f["env_params"])))
            if w:
                lines.append(f"| {f['env_id'].split('/')[-1]} | {_params(f['env_params'])} | {w['gate_m']:.2f} | "
                             f"{w['spacing_m']:.2f} | {100 * w['ambiguous']:.1f} % |")
    lines += ["", f"Recommended seeds: each block gets what its median pair needs for ±{target}, at least 10 and at "
              "most a cap common to all blocks, the largest cap that keeps the CPU time within "
              f"{BUDGET_SHARE:.0%} of {workers} workers x {budget_min:.0f} min ({budget_cpu_s:.0f} s; the rest "
              "leaves room for the tables, the process start and a machine slower than the pilot's).", "",
              f"CPU time of the preset at its seed counts: {total_cpu:.0f} s, so about {wall_min:.1f} min of "
              f"episodes with {workers} workers on {workers} free cores (the process pool scales 1.95x from 1 to 2 "
              f"workers: docs/results/leaderboard-speed.md); the budget is {budget_min:.0f} min.", "", END]
    # prose wrapped like the rest of the page, tables and markers as they are
    return "\n".join(line if line.startswith(("|", "<!--")) else textwrap.fill(line, 118, break_on_hyphens=False)
                     for line in lines)


def write_section(page: Path, section: str) -> None:
    text = page.read_text() if page.exists() else ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + section + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + section + "\n"
    page.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="standard")
    ap.add_argument("--seeds", type=int, default=4, help="pilot seeds a block (>= 2)")
    ap.add_argument("--out", type=Path, required=True, help="the pilot's leaderboard folder (resumed)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--target", type=float, default=0.1, help="half-width [points of missed_assoc_pct]")
    ap.add_argument("--budget-min", type=float, default=30.0, help="the preset's time budget [min]")
    ap.add_argument("--docs", type=Path, default=None, help="the page to write the section into")
    args = ap.parse_args(argv)
    if args.seeds < 2:
        ap.error(f"--seeds: a standard deviation needs at least 2 seeds, got {args.seeds}")
    if not args.target > 0:
        ap.error(f"--target must be > 0, got {args.target}")
    from slam_gym.leaderboard import PRESETS, read_results, run_leaderboard
    from slam_gym.leaderboard.grid import grid_from_spec
    from slam_gym.leaderboard.report import rows_in_grid_order

    if args.preset not in PRESETS:
        ap.error(f"--preset: unknown preset {args.preset!r}; known: {sorted(PRESETS)}")
    spec = copy.deepcopy(PRESETS[args.preset])
    for block in spec["grid"]:
        block["seeds"] = list(range(args.seeds))
    grid = grid_from_spec(spec)
    run_leaderboard(grid, args.out, workers=args.workers, progress=True)
    rows = rows_in_grid_order(grid, read_results(args.out / "results.jsonl"))
    figures = pilot_figures(rows, args.target)
    command = (f"python scripts/pilot_leaderboard.py --preset {args.preset} --seeds {args.seeds} --workers "
               f"{args.workers} --target {args.target}")
    worlds = {}
    for f in figures:
        if not f["env_id"].startswith("SlamGym/Mda"):  # the simulated worlds whose landmarks the source holds
            continue
        from slam_gym.evaluation import canonical_json

        worlds[(f["env_id"], canonical_json(f["env_params"]))] = world_figures(f["env_id"], f["env_params"])
    section = page_section(args.preset, figures, _preset_seeds(PRESETS[args.preset]), args.target, args.workers,
                           args.budget_min, command, worlds)
    print(section)
    if args.docs:
        write_section(args.docs, section)
        print(f"wrote the pilot section of {args.docs}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
