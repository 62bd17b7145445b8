"""Table III of the PHD-SLAM 3.0 paper: PHD 1.0, 2.0b and 3.0 on Victoria Park with added clutter.

Kaltiokallio et al., "A Multihypotheses Importance Density for SLAM in Cluttered Scenarios", IEEE T-RO 40, 2024,
Sec. VI-B and Table III. Every run plays ``SlamGym/VictoriaPark-v0`` (the whole log unless ``--steps``) through
:func:`slam_gym.evaluation.run_episode`, with the agent made as ``registry.make(filter, settings="victoria-park",
n_particles=N)`` (the preset of ``agents.phd.presets``: the paper's R, Q_u, lambda_c, p_D model, eta_T, merge
threshold, buffer and resampling at ESS <= 1). Run ``i`` uses seed ``i`` for the env (its added clutter) and the
agent. The env adds the paper's clutter, Poisson(5) per kept scan uniform in range and bearing over the 50 m, +-85 deg
field of view, and keeps only the detections inside it.

Figures per row (filter, N) over its runs:

- ``pos_rmse`` [m]: the agent's own position against GPS at the scans with a fix within 25 ms (run_episode's
  ``pos_rmse``: the laser's position, no heading in the data), root of the mean over runs and scored scans of the
  squared error; ``pos_std``: standard deviation over runs of the per-run RMSE; ``pos_median``: median per-run RMSE;
  ``diverged``: runs whose RMSE exceeds ``DIVERGED`` m;
- ``resampled_pct``: the steps that resampled [%], mean over runs;
- ``cpu_ms_per_step``: the agent's CPU time per step (``time.process_time`` around its ``act``: the filter step,
  estimate, resampling and the mapping to env decisions), mean over runs; ``ms_per_step`` the wall-clock figure of
  run_episode. The paper's column is MATLAB + C on a 2019 laptop.

``--backend-decisions clutter`` (the default) hands the env's EKF back-end CLUTTER for every measurement instead of the
agent's decisions: the agent's figures do not change (it is scored on its own estimate, and the frames do not depend
on the decisions), but the back-end stays at dead reckoning instead of carrying a growing map. ``agent`` plays the
decisions as any agent would.

Output in ``--out``: ``runs.csv`` (one row per run, with the commit that made it; a rerun resumes from it, skipping
runs already there; ``--rows`` and ``--seeds`` pick a subset; ``--merge DIR ...`` adds the runs of other output
folders, e.g. made on another machine, without repeating any), ``table3.csv``, ``table3.md`` (with the paper's
figures beside ours, each row saying how many runs it holds; then the runs each row still lacks of ``--seeds``, with
their CPU hours priced by :func:`cpu_price`, and the commits the runs were made at), ``table3.png`` (the paths of run
``--plot-seed`` over GPS, and the per-run RMSE of every row) and ``path_<filter>_N<N>.csv`` (the path of that run,
written when it ends). The published page is ``docs/results/phd-table3/``, its runs.csv committed beside it, so that
a later run resumes from it.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from . import Entry
from .common import (git_commit, markdown_table, positive_int, pyplot, save_figure, seeds_arg, write_csv,
                     write_markdown)
from .phd_tables import TimedAgent

__all__ = ["ENTRY", "run", "run_one", "parse_rows", "summarise", "write_table", "PAPER_TABLE_III", "DEFAULT_ROWS",
           "RUN_FIELDS", "PRESET", "DIVERGED"]

ENV_ID = "SlamGym/VictoriaPark-v0"
PRESET = "victoria-park"  #: the agents' settings preset (agents.phd.presets)
DIVERGED = 20.0  #: [m] a run whose position RMSE exceeds this has lost the vehicle
#: the paper's Table III: (filter, N) -> pos. RMSE [m], resampled [%], ms per filter recursion (MATLAB + C)
PAPER_TABLE_III = {
    ("phd1", 1): (154.49, 0.00, 0.23), ("phd2b", 1): (5.90, 0.00, 0.54), ("phd3", 1): (3.57, 0.00, 0.40),
    ("phd1", 5): (6.06, 40.54, 0.67), ("phd2b", 5): (3.68, 0.52, 2.11), ("phd3", 5): (3.38, 0.49, 1.79),
    ("phd1", 10): (5.41, 25.18, 1.17), ("phd2b", 10): (3.61, 0.41, 4.06), ("phd3", 10): (3.36, 0.39, 3.41),
}
#: the rows of the reproduction, in the order they are run (PHD 3.0 first)
DEFAULT_ROWS = (("phd3", 1), ("phd3", 10), ("phd3", 5), ("phd2b", 1), ("phd1", 1))
FILTERS = ("phd1", "phd2b", "phd3")
RUN_FIELDS = ["filter", "particles", "seed", "steps", "scored", "pos_ms", "pos_rmse", "resampled_pct", "ess_pct",
              "n_components", "map_size", "cpu_ms_per_step", "ms_per_step", "wall_s", "cpu_s", "backend_decisions",
              "commit"]
#: columns a runs.csv of an earlier version may lack (read as empty)
OPTIONAL_FIELDS = ("commit",)


def run_one(job: dict) -> tuple[dict, np.ndarray | None]:
    """Play one seeded episode; return its row of RUN_FIELDS and, if ``job["path"]``, the agent's (K, 2) positions."""
    import gymnasium as gym

    from .. import registry
    from ..evaluation import run_episode

    name, N, seed, steps = job["filter"], job["particles"], job["seed"], job["steps"]
    env = gym.make(ENV_ID, **({} if steps is None else {"episode_steps": steps}))
    base = env.unwrapped
    agent = registry.make(name, settings=PRESET, n_particles=N)
    played = TimedAgent(agent, clutter=job["backend"] != "agent")
    path: list[np.ndarray] = []

    def on_step(rec) -> None:
        path.append(np.asarray(agent.estimate()[0][:2], dtype=float).copy())

    t_run, c_run = time.perf_counter(), time.process_time()
    result = run_episode(env, played, seed, on_step=on_step if job.get("path") else None)
    wall, cpu = time.perf_counter() - t_run, time.process_time() - c_run
    k = result["steps"]
    truth = base.source.true_poses[:k]
    scored = int(np.isfinite(truth[:, 0]).sum())
    st = agent.stats()
    row = {
        "filter": name, "particles": N, "seed": seed, "steps": k, "scored": scored,
        "pos_ms": float(result["pos_rmse"]) ** 2, "pos_rmse": float(result["pos_rmse"]),
        "resampled_pct": st["resampled_pct"], "ess_pct": st["ess_pct"], "n_components": st["n_components"],
        "map_size": st["map_size"], "cpu_ms_per_step": 1e3 * played.cpu_s / k, "ms_per_step": result["ms_per_step"],
        "wall_s": wall, "cpu_s": cpu, "backend_decisions": job["backend"], "commit": job.get("commit", ""),
    }
    env.close()
    return row, (np.array(path) if job.get("path") else None)


# ---------------------------------------------------------------------------------------------------------------
# Rows, resume and merge, summary.


def parse_rows(text: str) -> list[tuple[str, int]]:
    """``FILTER:N,FILTER:N,...`` -> [(filter, N)]; raises ValueError saying what is wrong."""
    out = []
    for item in (t for t in str(text).split(",") if t):
        name, sep, n = item.partition(":")
        if not sep or name not in FILTERS or not n.isdigit() or int(n) < 1:
            raise ValueError(f"rows must look like FILTER:N with FILTER one of {', '.join(FILTERS)} and N >= 1, "
                             f"got {item!r}")
        out.append((name, int(n)))
    if not out:
        raise ValueError("give at least one row FILTER:N")
    return out


def _rows_arg(text: str) -> list[tuple[str, int]]:
    import argparse

    try:
        return parse_rows(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _read_runs(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    lacking = set(RUN_FIELDS) - set(OPTIONAL_FIELDS) - set(rows[0]) if rows else set()
    if lacking:
        raise ValueError(f"{path} is not a runs.csv of phd-table3 (missing {sorted(lacking)})")
    for r in rows:
        for k in OPTIONAL_FIELDS:
            r[k] = r.get(k) or ""
        for k in RUN_FIELDS:
            if k not in ("filter", "backend_decisions", *OPTIONAL_FIELDS):
                r[k] = float(r[k]) if r[k] not in ("", "nan") else float("nan")
        for k in ("particles", "seed", "steps", "scored"):
            r[k] = int(r[k])
    return rows


def _header(path: Path) -> list[str]:
    with path.open() as fh:
        return next(csv.reader(fh), [])


def _rewrite(path: Path, rows: list[dict]) -> None:
    """Write ``rows`` to ``path`` with RUN_FIELDS as its header, through a temporary file (nothing half-written)."""
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=RUN_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in RUN_FIELDS})
    tmp.replace(path)


def _key(r: dict) -> tuple:
    return (r["filter"], int(r["particles"]), int(r["seed"]), int(r["steps"]))


def summarise(rows: list[dict], name: str, N: int) -> dict | None:
    """The figures of one row (module docstring) over its runs, None without runs. Runs of different lengths are
    not pooled: the row takes the runs of its most common length."""
    sel = [r for r in rows if r["filter"] == name and r["particles"] == N]
    if not sel:
        return None
    lengths = [r["steps"] for r in sel]
    steps = max(set(lengths), key=lambda s: (lengths.count(s), s))
    sel = [r for r in sel if r["steps"] == steps]
    a = lambda k: np.array([r[k] for r in sel], dtype=float)  # noqa: E731
    rmse = a("pos_rmse")
    paper = PAPER_TABLE_III.get((name, N), (None, None, None))
    return {
        "filter": name, "particles": N, "runs": len(sel), "seeds": _seed_ranges(sorted(int(r["seed"]) for r in sel)),
        "steps": steps, "scored": int(a("scored").mean()),
        "pos_rmse": math.sqrt(a("pos_ms").mean()), "pos_std": float(rmse.std()), "pos_median": float(np.median(rmse)),
        "diverged": int(np.sum(rmse > DIVERGED)), "resampled_pct": float(a("resampled_pct").mean()),
        "ess_pct": float(a("ess_pct").mean()), "n_components": float(a("n_components").mean()),
        "cpu_ms_per_step": float(a("cpu_ms_per_step").mean()), "ms_per_step": float(a("ms_per_step").mean()),
        "cpu_s_per_run": float(a("cpu_s").mean()), "paper_pos": paper[0], "paper_resampled_pct": paper[1],
        "paper_ms": paper[2],
    }


def _seed_ranges(seeds: list[int]) -> str:
    parts, start = [], None
    for i, s in enumerate(seeds):
        if start is None:
            start = s
        if i + 1 == len(seeds) or seeds[i + 1] != s + 1:
            parts.append(str(start) if start == s else f"{start}-{s}")
            start = None
    return " ".join(parts)


def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def _order(rows: list[dict], wanted) -> list[tuple[str, int]]:
    have = {(r["filter"], r["particles"]) for r in rows}
    rank = {f: i for i, f in enumerate(FILTERS)}
    return sorted(have | set(wanted), key=lambda fn: (fn[1], rank.get(fn[0], 99)))


def missing_runs(rows: list[dict], wanted, seeds, steps: int) -> dict[tuple[str, int], list[int]]:
    """(filter, N) -> the seeds of ``seeds`` that ``rows`` holds no run of ``steps`` steps for, for each wanted row."""
    have = {(r["filter"], r["particles"], r["seed"]) for r in rows if r["steps"] == steps}
    return {(f, n): [s for s in seeds if (f, n, s) not in have] for f, n in wanted}


def cpu_price(summ: list[dict], name: str, N: int, steps: int) -> float | None:
    """CPU seconds one run of (name, N) of ``steps`` steps takes: the row's own mean where its summary is of runs of
    that length, else interpolated linearly in N between the nearest rows of the same filter that are (the filter's
    cost grows with its particles); None where neither exists."""
    known = {s["particles"]: s["cpu_s_per_run"] for s in summ if s["filter"] == name and s["steps"] == steps}
    if N in known:
        return known[N]
    lo, hi = [n for n in known if n < N], [n for n in known if n > N]
    if not lo or not hi:
        return None
    a, b = max(lo), min(hi)
    return known[a] + (known[b] - known[a]) * (N - a) / (b - a)


def _still_missing(rows: list[dict], wanted, seeds, summ: list[dict], steps: int) -> list[str]:
    gaps = {fn: m for fn, m in missing_runs(rows, wanted, seeds, steps).items() if m}
    if not gaps:
        return [f"Every row holds its {len(seeds)} runs (seeds {_seed_ranges(sorted(seeds))})."]
    out, total, unpriced = ["Still to run, of seeds " + _seed_ranges(sorted(seeds)) + ":", ""], 0.0, []
    for (f, n), m in gaps.items():
        price = cpu_price(summ, f, n, steps)
        cost = "unpriced" if price is None else f"about {len(m) * price / 3600:.1f} CPU hours at {price:.0f} s a run"
        out.append(f"- {f} N = {n}: {_runs(len(m))} of {steps} steps (seeds {_seed_ranges(sorted(m))}), {cost}")
        if price is None:
            unpriced.append(f"{f} N = {n}")
        else:
            total += len(m) * price
    out += ["", f"In all about {total / 3600:.1f} CPU hours on the machine of the CPU columns"
            + (f", besides {', '.join(unpriced)}" if unpriced else "") + ". A rerun of the command resumes from "
            "runs.csv; runs made elsewhere join with `--merge DIR`."]
    return out


def _made_at(rows: list[dict], summ: list[dict]) -> str:
    """Which commits made the runs the table holds (each row's runs of its length)."""
    shown = {(s["filter"], s["particles"], s["steps"]) for s in summ}
    counts: dict[str, int] = {}
    for r in (r for r in rows if (r["filter"], r["particles"], r["steps"]) in shown):
        c = r.get("commit") or "not recorded"
        counts[c] = counts.get(c, 0) + 1
    return "The runs were made at: " + "; ".join(f"{c} ({_runs(k)})" for c, k in sorted(counts.items())) + "."


def _runs(k: int) -> str:
    return f"{k} run" + ("" if k == 1 else "s")


def settings_section(scenario) -> list[str]:
    """The page's account of the settings: each filter setting of ``settings="victoria-park"`` that differs from the
    synthetic-world one, read from the agents as the registry makes them, and what the env does, read from its
    ``scenario`` (the env's, as :func:`run` made it)."""
    import dataclasses

    from .. import registry

    def values(**kw) -> dict:
        return dataclasses.asdict(registry.make("phd3", **kw).settings)["filter"]

    base, vp = values(), values(settings=PRESET)
    fmt = lambda v: ", ".join(f"{x:.4g}" for x in v) if isinstance(v, (tuple, list)) else (  # noqa: E731
        f"{v:.4g}" if isinstance(v, float) else str(v))
    changed = [[k, fmt(base[k]), fmt(vp[k])] for k in base if k != "n_particles" and base[k] != vp[k]]
    return [
        "## Settings",
        "",
        f"Each filter is made as `registry.make(filter, settings=\"{PRESET}\", n_particles=N)` (`agents.phd.presets`). "
        "The filter settings this changes from the synthetic world's, as the agent reports them (SI units, angles in "
        "rad; noise as standard deviations):",
        "",
        markdown_table(["setting", "synthetic world", PRESET], changed),
        "",
        f"The env (its scenario, as `gym.make(\"{ENV_ID}\")` makes it) keeps the detections within the field of "
        f"view ({scenario.max_range:g} m, +-{math.degrees(scenario.half_fov):g} deg), skips scans with no tree left "
        f"and adds Poisson({scenario.clutter_rate:g}) clutter per kept scan, uniform in range and bearing over the "
        f"field of view (lambda_c = {scenario.filter_clutter_density:.4g} m^-2 declared to the filter); the R, Q_u, "
        "lambda_c and field of view it declares reach the filter through the problem. The p_D model, the "
        "map-management thresholds and "
        "the resampling rule belong to the filter.",
    ]


def write_table(rows: list[dict], out: Path, wanted, command: str = "", seeds=None,
                steps: int | None = None, *, scenario) -> tuple[str, list[dict]]:
    """``table3.csv`` and ``table3.md`` from the runs; returns the page's body and the summaries. With ``seeds`` and
    ``steps`` (a run's length), the page says which runs of that length each wanted row still lacks and about how
    many CPU hours they take (:func:`cpu_price`). ``scenario``: the env's, for the settings section."""
    summ = [s for fn in _order(rows, wanted) if (s := summarise(rows, *fn)) is not None]
    write_csv(out / "table3.csv", summ)
    lines = [
        "# PHD-SLAM 3.0 paper, Table III: Victoria Park with added clutter",
        "",
        f"`{ENV_ID}`, the agents with `settings=\"{PRESET}\"`; run i uses seed i. Position RMSE against GPS at the "
        "scans with a fix within 25 ms, pooled over runs (± the standard deviation of the per-run RMSE; median "
        f"per run; runs above {DIVERGED:g} m counted as diverged). CPU ms/step: the agent's whole step, one BLAS "
        "thread, on whatever else the machine runs; the paper's is MATLAB + C on a 2019 laptop.",
        "",
        "| filter | N | runs (seeds) | steps (scored) | pos. RMSE [m] (paper) | median [m] | diverged | "
        "resampled [%] (paper) | CPU ms/step (paper) | CPU s/run |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in summ:
        lines.append(
            f"| {s['filter']} | {s['particles']} | {s['runs']} ({s['seeds']}) | {s['steps']} ({s['scored']}) | "
            f"{_fmt(s['pos_rmse'])} ± {_fmt(s['pos_std'])} ({_fmt(s['paper_pos'])}) | {_fmt(s['pos_median'])} | "
            f"{s['diverged']}/{s['runs']} | {_fmt(s['resampled_pct'])} ({_fmt(s['paper_resampled_pct'])}) | "
            f"{_fmt(s['cpu_ms_per_step'])} ({_fmt(s['paper_ms'])}) | {_fmt(s['cpu_s_per_run'], 1)} |")
    missing = [fn for fn in _order(rows, wanted) if summarise(rows, *fn) is None]
    if missing:
        lines += ["", "Not run yet: " + ", ".join(f"{f} N = {n}" for f, n in missing) + "."]
    if seeds is not None and steps is not None:
        lines += ["", *_still_missing(rows, wanted, seeds, summ, steps)]
    lines += ["", _made_at(rows, summ), "", *settings_section(scenario)]
    body = "\n".join(lines) + "\n"
    write_markdown(out / "table3.md", body, command)
    return body, summ


def plot(out: Path, rows: list[dict], summ: list[dict], plot_seed: int) -> None:
    """``table3.png``: the ``path_*.csv`` paths over GPS, and the per-run RMSE of every row with the paper's mark."""
    import gymnasium as gym

    plt = pyplot()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(14, 6.5), gridspec_kw={"width_ratios": [1.1, 1]})
    env = gym.make(ENV_ID, episode_steps=1)
    gps = env.unwrapped.source.gps
    env.close()
    ax0.plot(gps[:, 0], gps[:, 1], "k.", ms=1.0, label="GPS")
    for name, N in DEFAULT_ROWS + tuple((s["filter"], s["particles"]) for s in summ):
        p = out / f"path_{name}_N{N}.csv"
        if p.is_file() and not any(line.get_label().startswith(f"{name} N = {N}") for line in ax0.lines):
            xy = np.loadtxt(p, delimiter=",", skiprows=1).reshape(-1, 2)
            ax0.plot(xy[:, 0], xy[:, 1], "-", lw=0.7, alpha=0.85, label=f"{name} N = {N}")
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.set_title(f"estimated laser paths, seed {plot_seed}", fontsize=9)
    ax0.set_xlabel("x [m]")
    ax0.set_ylabel("y [m]")
    ax0.legend(fontsize=7, loc="upper left")
    for i, s in enumerate(summ):
        v = np.array([r["pos_rmse"] for r in rows if r["filter"] == s["filter"] and r["particles"] == s["particles"]
                      and r["steps"] == s["steps"]])
        jitter = np.random.default_rng(0).uniform(-0.15, 0.15, v.size)  # fixed: the plot does not change on rerun
        ax1.plot(i + jitter, v, ".", ms=3, alpha=0.6, color=f"C{i}")
        ax1.plot([i - 0.3, i + 0.3], [s["pos_rmse"]] * 2, "-", color=f"C{i}", lw=2)
        if s["paper_pos"] is not None:
            ax1.plot(i, s["paper_pos"], "k*", ms=10, label="paper" if i == 0 else None)
    ax1.set_xticks(range(len(summ)))
    ax1.set_xticklabels([f"{s['filter']}\nN = {s['particles']}\n({s['runs']} runs)" for s in summ], fontsize=8)
    ax1.set_yscale("log")
    ax1.set_ylabel("position RMSE against GPS [m] (dots: runs, bar: pooled)")
    ax1.grid(alpha=0.3, which="both")
    if any(s["paper_pos"] is not None for s in summ):
        ax1.legend(fontsize=8)
    fig.suptitle("Victoria Park with added clutter (cf. Table III of Kaltiokallio et al. 2024)")
    save_figure(fig, out / "table3.png")


# ---------------------------------------------------------------------------------------------------------------


def add_options(p) -> None:
    p.add_argument("--rows", type=_rows_arg, default=None, metavar="FILTER:N,...",
                   help="the rows to run, in order (default: phd3:1,phd3:10,phd3:5,phd2b:1,phd1:1)")
    p.add_argument("--seeds", type=seeds_arg, default=None, help="A:B (seeds A..B-1) or a,b,c")
    p.add_argument("--steps", type=positive_int, default=None,
                   help="episode_steps (default: the whole log; with --quick: 30)")
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")
    p.add_argument("--plot-seed", type=int, default=1, help="the seed whose paths table3.png shows")
    p.add_argument("--backend-decisions", choices=("agent", "clutter"), default="clutter",
                   help="what the env's back-end is handed (module docstring); the table does not change")
    p.add_argument("--merge", type=Path, nargs="+", default=[], metavar="DIR",
                   help="add the runs.csv of other output folders (runs already here are kept, not repeated)")
    p.add_argument("--summarise-only", action="store_true", help="only rewrite the table and plot from runs.csv")


def check(out_dir: Path, quick: bool, *, merge, **_) -> None:
    """Refuses ``--merge`` folders without a runs.csv, and a ``runs.csv`` in ``--out`` of another format."""
    for d in [Path(out_dir), *merge]:
        if Path(d) != Path(out_dir) and not (Path(d) / "runs.csv").is_file():
            raise ValueError(f"--merge: {d} holds no runs.csv")
        _read_runs(Path(d) / "runs.csv")


def run(out_dir: Path, quick: bool, *, command: str | None = None, rows, seeds, steps, jobs: int, plot_seed: int,
        backend_decisions: str, merge, summarise_only: bool) -> dict:
    import gymnasium as gym

    from .common import pool_map

    out = Path(out_dir)
    wanted = list(rows) if rows else list(DEFAULT_ROWS)
    seeds = list(seeds) if seeds else ([1] if quick else list(range(1, 101)))
    if steps is None and quick:
        steps = 30
    out.mkdir(parents=True, exist_ok=True)
    runs_path = out / "runs.csv"
    done_rows = _read_runs(runs_path)
    done = {_key(r) for r in done_rows}
    merged = []
    for d in merge:
        for r in _read_runs(Path(d) / "runs.csv"):
            if _key(r) not in done:
                done.add(_key(r))
                merged.append(r)
    env = gym.make(ENV_ID)
    frames, scenario = env.unwrapped.source.n_frames, env.unwrapped.scenario
    env.close()
    n_steps = frames if steps is None else min(steps, frames)  # a run's length, as runs.csv records it
    todo = []
    if not summarise_only:
        for name, N in wanted:
            for seed in seeds:
                if (name, N, seed, n_steps) not in done:
                    todo.append({"filter": name, "particles": N, "seed": seed, "steps": steps,
                                 "backend": backend_decisions, "path": seed == plot_seed})
    print(f"{len(todo)} runs to do ({len(done_rows)} in {runs_path}, {len(merged)} merged), {jobs} workers",
          file=sys.stderr)
    all_rows = done_rows + merged
    if runs_path.is_file() and any(k not in _header(runs_path) for k in OPTIONAL_FIELDS):
        _rewrite(runs_path, done_rows)  # an earlier version's runs.csv: give it the new columns before appending
    new_file = not runs_path.is_file()
    commit = git_commit()
    for job in todo:
        job["commit"] = commit
    t0 = time.perf_counter()
    with runs_path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=RUN_FIELDS)
        if new_file:
            w.writeheader()
        for r in merged:
            w.writerow({k: r[k] for k in RUN_FIELDS})
        fh.flush()
        for i, (row, path) in enumerate(pool_map(run_one, todo, jobs, ordered=False)):
            if path is not None:
                write_csv(out / f"path_{row['filter']}_N{row['particles']}.csv",
                          [{"x": float(x), "y": float(y)} for x, y in path])
            w.writerow(row)
            fh.flush()
            all_rows.append(row)
            print(f"[{i + 1}/{len(todo)} {time.perf_counter() - t0:7.0f} s] {row['filter']} N={row['particles']} "
                  f"seed {row['seed']}: pos {row['pos_rmse']:.2f} m, resampled {row['resampled_pct']:.2f} %, "
                  f"{row['cpu_ms_per_step']:.2f} CPU ms/step, {row['cpu_s']:.0f} CPU s", file=sys.stderr)
    body, summ = write_table(all_rows, out, wanted, command or "", seeds, n_steps, scenario=scenario)
    plot(out, all_rows, summ, plot_seed)
    print(body)
    return {"rows": all_rows, "summary": summ}


ENTRY = Entry(name="phd-table3", kind="reproduce", run=run, add_options=add_options, check=check,
              description="PHD-SLAM 3.0 paper Table III: phd3 (N = 1, 5, 10), phd2b and phd1 on Victoria Park "
                          "with added clutter")
