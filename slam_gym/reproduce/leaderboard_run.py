"""One timed run of a leaderboard preset with local workers: the time a user waits for it, and its tables.

``slam-gym bench leaderboard-run --preset standard --workers 2 --out DIR [--docs PAGE]`` plays the whole preset into
``DIR/leaderboard`` (a fresh folder: a resumed run would time only its rest, so an existing results file is refused)
and measures:

- the wall time of the call, from the grid's pre-flight check to the last table written, against ``--budget-min``;
- the episodes' own CPU time (each record's ``cpu_s``, the episode's process time), summed, and its share of
  ``workers`` x wall: well under 1 says that the workers waited for the cores (other load) or for each other;
- the 1-minute load average, sampled every 30 s, which says how much else ran on the machine.

It writes ``leaderboard_run.csv`` (one row: the figures above) and ``leaderboard_run.md``: those figures, then the
run's ``leaderboard.md`` tables unchanged and its missed-association plot. ``--docs PAGE`` writes the same page there
too, with the plot beside it. ``--quick``: the quick preset's first 2 episodes, 10 steps, 1 worker, no budget.
"""

from __future__ import annotations

import os
import shutil
import statistics
import threading
import time
from dataclasses import replace
from pathlib import Path

from . import Entry
from .common import positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "LOAD_SAMPLE_S"]

#: seconds between two samples of the load average
LOAD_SAMPLE_S = 30.0


class _LoadSampler:
    """The 1-minute load average every ``period`` seconds, in a daemon thread, from start to stop."""

    def __init__(self, period: float = LOAD_SAMPLE_S):
        self.period, self.samples, self._stop = period, [], threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while True:
            self.samples.append(os.getloadavg()[0])
            if self._stop.wait(self.period):
                return

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.samples.append(os.getloadavg()[0])


def add_options(p) -> None:
    p.add_argument("--preset", default=None, help="the leaderboard preset (default: standard; with --quick: quick)")
    p.add_argument("--workers", type=positive_int, default=None, help="local worker processes (default: 2; with "
                   "--quick: 1)")
    p.add_argument("--budget-min", type=float, default=30.0, help="the wall time the run should stay within [min]")
    p.add_argument("--docs", type=Path, default=None, help="also write the page here, its plot beside it")


def check(out_dir, quick, *, preset, workers, budget_min, docs) -> None:
    from ..leaderboard import PRESETS
    from ..leaderboard.store import RESULTS_FILE

    if preset not in PRESETS:
        raise ValueError(f"--preset: unknown preset {preset!r}; known: {sorted(PRESETS)}")
    if not budget_min > 0:
        raise ValueError(f"--budget-min must be > 0, got {budget_min}")
    if (Path(out_dir) / "leaderboard" / RESULTS_FILE).exists():
        raise ValueError(f"{Path(out_dir) / 'leaderboard' / RESULTS_FILE} exists: a resumed run would time only the "
                         "episodes left; choose a fresh --out")
    if quick and docs is not None:
        raise ValueError("--docs: a --quick run (2 episodes of 10 steps) times nothing a page should show")


def run(out_dir: Path, quick: bool, *, command: str | None = None, preset: str, workers: int, budget_min: float,
        docs: Path | None) -> dict:
    from ..leaderboard import load_grid, run_leaderboard
    from ..leaderboard.store import RESULTS_FILE, read_results

    grid = load_grid(preset=preset)  # the options were checked by check(), through Entry.check
    if quick:
        grid = replace(grid, tasks=tuple(replace(t, env_kwargs={**t.env_kwargs, "episode_steps": 10})
                                         for t in grid.tasks[:2]))
    out = Path(out_dir)
    board = out / "leaderboard"
    t0 = time.perf_counter()
    with _LoadSampler() as load:
        result = run_leaderboard(grid, board, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    records = read_results(board / RESULTS_FILE).values()
    cpu = sum(float(r.get("cpu_s") or 0.0) for r in records)
    n, failed = len(grid.tasks), int(result["episodes_failed"])
    row = dict(preset=preset, workers=workers, episodes=n, failed=failed, wall_s=wall,
               episodes_s=result["timing"]["episodes_s"], episodes_cpu_s=cpu, cpu_share=cpu / (workers * wall),
               load_mean=statistics.fmean(load.samples), load_min=min(load.samples), load_max=max(load.samples),
               budget_min=budget_min, within_budget=wall <= 60 * budget_min)
    write_csv(out / "leaderboard_run.csv", [row])
    verdict = ("within" if row["within_budget"] else f"over it by {wall / 60 - budget_min:.1f} min")
    head = (f"# The {preset} leaderboard, timed\n\n"
            f"{n} episodes ({failed} failed), {workers} local "
            f"worker{'s' if workers > 1 else ''} on {os.cpu_count()} CPUs.\n\n"
            f"- **Wall time: {wall / 60:.1f} min** (the budget is {budget_min:g} min: {verdict}); playing the "
            f"episodes {row['episodes_s'] / 60:.1f} min, the rest the pre-flight check and the tables.\n"
            f"- The episodes' own CPU time: {cpu:.0f} s, {row['cpu_share']:.0%} of {workers} x the wall time.\n"
            f"- The 1-minute load average, sampled every {LOAD_SAMPLE_S:g} s: mean {row['load_mean']:.1f}, "
            f"{row['load_min']:.1f} to {row['load_max']:.1f} (the run itself accounts for about {workers}).\n"
            f"- Figures: leaderboard_run.csv; the run's folder: leaderboard/ (leaderboard.md, leaderboard.html, "
            "results.jsonl).\n")
    plot = next((p for p in result["plots"] if p.name.endswith("_missed_assoc_pct.png")), None)
    tables = result["markdown"].split("\n", 1)[1].lstrip("\n")  # without its title

    def body(plot_link: str | None) -> str:
        return f"{head}\n" + (f"![missed associations]({plot_link})\n\n" if plot_link else "") + f"{tables}\n"

    write_markdown(out / "leaderboard_run.md", body(plot and f"leaderboard/{plot.name}"), command or "")
    if docs is not None:  # the same page, its plot copied beside it
        docs = Path(docs)
        docs.parent.mkdir(parents=True, exist_ok=True)
        link = None
        if plot is not None:
            link = f"{docs.stem}-missed-assoc.png"
            shutil.copyfile(plot, docs.with_name(link))
        write_markdown(docs, body(link), command or "")
    print(head)
    return {"row": row, "markdown": result["markdown"]}


ENTRY = Entry(name="leaderboard-run", kind="bench", run=run, add_options=add_options, check=check, has_plot=False,
              sizes={"preset": ("standard", "quick"), "workers": (2, 1)},
              description="one timed run of a leaderboard preset (wall time against a budget, CPU, load) and its "
                          "tables")
