"""Leaderboard throughput: episodes per second of a preset with 1 and with 2 local workers.

Runs the same grid into fresh temporary folders, alternating workers=1 and workers=2 (``--repeats`` rounds), and
records, for each run, the episodes per second of the episode phase (playing the episodes, from the first task
submitted to the last result written) and of the whole call (with the tables and plots written at the end, a fixed
cost that does not shrink with workers). The ratio of the 2-worker to the 1-worker rate within a round is the
speed-up (target: at least 1.8 on a 2-core machine); the median over rounds is the figure. Other load on the
machine lowers it, and a shared virtual machine's speed drifts by tens of percent between minutes: run it on a quiet
one, with several rounds. A failed episode (a missing data set, for one) ends in milliseconds and would make the
rates meaningless, so a run with one stops with its error. Writes ``bench_leaderboard.csv`` and
``bench_leaderboard.md``. ``--quick`` times the first 2 episodes of the preset on MdaCircle-v0, 10 steps each.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from . import Entry
from .common import markdown_table, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run"]


def _one_run(grid, workers: int) -> tuple[float, float]:
    from ..leaderboard import run_leaderboard

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        result = run_leaderboard(grid, out, backend="local", workers=workers, progress=False)
        whole = time.perf_counter() - t0
    failed = int(result["episodes_failed"])
    if failed:
        raise ValueError(f"{failed} of {len(grid.tasks)} episodes failed (their errors are above); a missing data "
                         "set: set SLAM_GYM_DATA to the data folder")
    return result["timing"]["episodes_s"], whole


def add_options(p) -> None:
    p.add_argument("--preset", default="quick", help="the leaderboard preset")
    p.add_argument("--envs", nargs="*", default=None, help="restrict the preset to these env ids")
    p.add_argument("--tasks", type=positive_int, default=None, help="only the first N episodes of the grid")
    p.add_argument("--steps", type=positive_int, default=None, help="episode_steps of every episode (default: the "
                   "grid's own; with --quick: 10)")
    p.add_argument("--repeats", type=positive_int, default=1, help="rounds of (1 worker, 2 workers)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, preset: str, envs, tasks, steps,
        repeats: int) -> dict:
    from ..leaderboard import load_grid

    if quick and envs is None:
        envs = ["SlamGym/MdaCircle-v0"]
    if quick and tasks is None:
        tasks = 2
    if quick and steps is None:
        steps = 10
    grid = load_grid(preset=preset, env_ids=envs)
    if tasks is not None:
        grid = replace(grid, tasks=grid.tasks[:tasks])
    if steps is not None:
        grid = replace(grid, tasks=tuple(replace(t, env_kwargs={**t.env_kwargs, "episode_steps": steps})
                                         for t in grid.tasks))
    n = len(grid.tasks)
    rows = []
    for r in range(repeats):
        for workers in ((1, 2) if r % 2 == 0 else (2, 1)):  # alternate the order so drift in load evens out
            episodes_s, whole = _one_run(grid, workers)
            rows.append(dict(round=r + 1, workers=workers, episodes=n, episode_phase_s=episodes_s,
                             episodes_per_s=n / episodes_s, whole_call_s=whole, whole_per_s=n / whole))
            print(f"round {r + 1} workers={workers}: {n} episodes; episode phase {episodes_s:.1f} s "
                  f"= {n / episodes_s:.3f} episodes/s; whole call {whole:.1f} s = {n / whole:.3f} episodes/s",
                  file=sys.stderr, flush=True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "bench_leaderboard.csv", rows)
    speedups = []
    for key, label in (("episode_phase_s", "episode phase"), ("whole_call_s", "whole call")):
        # per round: the two runs closest in time
        ratios = [a[key] / b[key] for a, b in zip(*([x for x in rows if x["workers"] == w] for w in (1, 2)))]
        speedups.append([label] + [f"{q:.2f}x" for q in ratios] + [f"{statistics.median(ratios):.2f}x"])
    table = markdown_table(["speed-up with 2 workers"] + [f"round {r + 1}" for r in range(repeats)] + ["median"],
                           speedups)
    runs = markdown_table(["round", "workers", "episode phase [s]", "episodes/s", "whole call [s]"],
                          [[x["round"], x["workers"], f"{x['episode_phase_s']:.1f}", f"{x['episodes_per_s']:.3f}",
                            f"{x['whole_call_s']:.1f}"] for x in rows])
    body = (f"# Leaderboard throughput: preset {preset}, {n} episodes\n\nTarget: at least 1.8x with 2 workers on a "
            f"2-core machine (bench_leaderboard.csv).\n\n{table}\n\n{runs}\n")
    write_markdown(out / "bench_leaderboard.md", body, command or "")
    print(body)
    return {"rows": rows}


ENTRY = Entry(name="leaderboard", kind="bench", run=run, add_options=add_options, has_plot=False,
              description="leaderboard episodes per second with 1 and 2 local workers (the speed-up)")
