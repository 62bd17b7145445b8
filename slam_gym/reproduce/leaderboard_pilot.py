"""A pilot run that chooses a leaderboard preset's seed counts: ``slam-gym bench leaderboard-pilot``.

    SLAM_GYM_DATA=../shared/data slam-gym bench leaderboard-pilot --preset standard --seeds 4 --out results/pilot \\
        [--workers 2] [--target 0.1] [--budget-min 30] [--docs docs/leaderboard.md]

Plays every block of the preset on ``--seeds`` pilot seeds (0, 1, ...) into ``--out``/leaderboard (a leaderboard
folder: an interrupted pilot resumes), then, per block (one env and sweep value):

- orders the agents that are not references by their mean ``missed_assoc_pct`` and takes, for each adjacent pair,
  the standard deviation over seeds of the paired difference (``sd``, ddof 1); pairs that decide identically on
  every seed (difference 0 throughout) are counted apart: no seed count separates them;
- the seeds that make the paired 95 % interval of a typical adjacent pair (the median ``sd``) ``--target`` points
  wide on each side: ``n = ceil((1.96 sd / target)^2)``;
- the CPU time of one seed of the block (every agent's mean ``cpu_s``, the episode's process time, which other load
  on the machine does not inflate);
- the recommended seeds (:func:`recommend_seeds`: what the block needs, within the budget);
- with the preset's own seed counts: the half-width that the median ``sd`` gives, and the block's CPU time.

The total CPU time over the workers estimates the run's wall time on a machine with that many free cores. The page
(``leaderboard_pilot.md``) holds the section; ``--docs`` also writes it into a page between its pilot markers
(appended if it has none). ``--quick``: the preset's first block, 2 seeds, 10-step episodes, one worker.
"""

from __future__ import annotations

import copy
import json
import math
import statistics
import sys
import textwrap
from pathlib import Path

import numpy as np

from ..evaluation import canonical_json
from . import Entry
from .common import positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "pilot_figures", "recommend_seeds", "world_figures", "page_section", "write_section"]

Z95 = 1.96
#: the share of the time budget the episodes may take (the rest: tables, process start, a slower machine)
BUDGET_SHARE = 0.85
BEGIN = "<!-- pilot: begin (written by slam-gym bench leaderboard-pilot; do not edit by hand) -->"
END = "<!-- pilot: end -->"
_BEGIN_PREFIX = "<!-- pilot: begin"


def block_key(row: dict) -> tuple[str, str]:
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
    from scipy.spatial import cKDTree

    from ..oracle import oracle_decisions
    from ..problem import Decisions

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
        _, _, done, _, _ = env.step(Decisions(d))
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
              f"episodes with {workers} workers on {workers} free cores, if the pool scaled perfectly (its measured "
              f"scaling: slam-gym bench leaderboard); the budget is {budget_min:.0f} min.", "", END]
    # prose wrapped like the rest of the page, tables and markers as they are
    return "\n".join(line if line.startswith(("|", "<!--")) else textwrap.fill(line, 118, break_on_hyphens=False)
                     for line in lines)


def write_section(page: Path, section: str) -> None:
    text = page.read_text() if page.exists() else ""
    begin = text.find(_BEGIN_PREFIX)  # any begin marker: its wording names the command that wrote the section
    end = text.find(END, begin)
    if begin >= 0 and end >= 0:
        text = text[:begin] + section + text[end + len(END):]
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + section + "\n"
    page.write_text(text)



def add_options(p) -> None:
    p.add_argument("--preset", default="standard", help="the leaderboard preset to price")
    p.add_argument("--seeds", type=positive_int, default=4, help="pilot seeds a block (>= 2)")
    p.add_argument("--workers", type=positive_int, default=2)
    p.add_argument("--target", type=float, default=0.1, help="half-width [points of missed_assoc_pct]")
    p.add_argument("--budget-min", type=float, default=30.0, help="the preset's time budget [min]")
    p.add_argument("--docs", type=Path, default=None, help="a page to write the section into, between its markers")


def check(out_dir, quick, *, preset, seeds, workers, target, budget_min, docs) -> None:
    from ..leaderboard import PRESETS

    if seeds < 2:
        raise ValueError(f"--seeds: a standard deviation needs at least 2 seeds, got {seeds}")
    if not target > 0:
        raise ValueError(f"--target must be > 0, got {target}")
    if not budget_min > 0:
        raise ValueError(f"--budget-min must be > 0, got {budget_min}")
    if preset not in PRESETS:
        raise ValueError(f"--preset: unknown preset {preset!r}; known: {sorted(PRESETS)}")
    if quick and docs is not None:
        raise ValueError("--docs: a --quick pilot (2 seeds of 10 steps) prices nothing; write a page from a full one")


def run(out_dir: Path, quick: bool, *, command: str | None = None, preset: str, seeds: int, workers: int,
        target: float, budget_min: float, docs: Path | None) -> list[dict]:
    from ..leaderboard import PRESETS, read_results, run_leaderboard
    from ..leaderboard.grid import grid_from_spec
    from ..leaderboard.report import rows_in_grid_order

    spec = copy.deepcopy(PRESETS[preset])
    if quick:  # the first block, short episodes, the first value of each sweep
        block = spec["grid"][0]
        block["env_kwargs"] = {**block.get("env_kwargs", {}), "episode_steps": 10}
        block["sweep"] = {k: v[:1] for k, v in block.get("sweep", {}).items()}
        spec["grid"] = [block]
        seeds, workers = 2, 1
    for block in spec["grid"]:
        block["seeds"] = list(range(seeds))
    grid = grid_from_spec(spec)
    out = Path(out_dir)
    board = out / "leaderboard"  # the pilot's leaderboard folder: a rerun resumes it
    run_leaderboard(grid, board, workers=workers, progress=not quick)
    rows = rows_in_grid_order(grid, read_results(board / "results.jsonl"))
    figures = pilot_figures(rows, target)
    worlds = {}
    for f in figures:
        if f["env_id"].startswith("SlamGym/Mda"):  # the simulated worlds whose landmarks the source holds
            worlds[(f["env_id"], canonical_json(f["env_params"]))] = world_figures(f["env_id"], f["env_params"])
    section = page_section(preset, figures, _preset_seeds(spec if quick else PRESETS[preset]), target, workers,
                           budget_min, command or "", worlds)
    write_csv(out / "leaderboard_pilot.csv",
              [{"env_id": f["env_id"], "env_params": canonical_json(f["env_params"]), "order": " ".join(f["order"]),
                "sd_median": f["sd_median"], "seeds_needed": f["seeds_needed"], "cpu_per_seed": f["cpu_per_seed"]}
               for f in figures])
    write_markdown(out / "leaderboard_pilot.md", f"# Leaderboard pilot: preset {preset}\n\n{section}\n",
                   command or "")
    print(section)
    if docs is not None:
        write_section(Path(docs), section)
        print(f"wrote the pilot section of {docs}", file=sys.stderr)
    return figures


ENTRY = Entry(name="leaderboard-pilot", kind="bench", run=run, add_options=add_options, has_plot=False,
              check=check, description="prices a leaderboard preset's seed counts from a pilot run (paired sd, CPU)")
