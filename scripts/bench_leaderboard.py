"""Leaderboard throughput: episodes per second of the quick preset with 1 and with 2 local workers.

    SLAM_GYM_DATA=../shared/data python scripts/bench_leaderboard.py [--preset quick] [--repeats 2]

Runs the same grid into fresh temporary folders, alternating workers=1 and workers=2 (``--repeats`` rounds), and
prints, for each run, the episodes per second of the episode phase (playing the episodes, from the first task
submitted to the last result written) and of the whole call (with the tables and plots written at the end, a fixed
cost that does not shrink with workers). The ratio of the 2-worker to the 1-worker rate within a round is the
speed-up (target: at least 1.8 on a 2-core machine); the median over rounds is printed last. Other load on the
machine lowers it, and a shared virtual machine's speed drifts by tens of percent between minutes: run it on a quiet
one, with several rounds. A failed episode (a missing data set, for one) ends in milliseconds and would make the
rates meaningless, so the script stops on one.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from slam_gym.leaderboard import RESULTS_FILE, load_grid, run_leaderboard


def _one_run(grid, workers: int) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        result = run_leaderboard(grid, out, backend="local", workers=workers, progress=False)
        whole = time.perf_counter() - t0
        rows = [json.loads(line) for line in (Path(out) / RESULTS_FILE).read_text().splitlines()[1:]]
    failed = [r for r in rows if r.get("error")]
    if failed:
        sys.exit(f"{len(failed)} of {len(rows)} episodes failed (first: {failed[0]['error']}); "
                 "set SLAM_GYM_DATA to the data folder")
    return result["timing"]["episodes_s"], whole


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--envs", nargs="*", default=None, help="restrict the preset to these env ids")
    ap.add_argument("--repeats", type=int, default=1, help="rounds of (1 worker, 2 workers)")
    args = ap.parse_args()
    grid = load_grid(preset=args.preset, env_ids=args.envs)
    n = len(grid.tasks)
    times: dict[int, list[tuple[float, float]]] = {1: [], 2: []}
    for r in range(args.repeats):
        for workers in ((1, 2) if r % 2 == 0 else (2, 1)):  # alternate the order so drift in load evens out
            episodes_s, whole = _one_run(grid, workers)
            times[workers].append((episodes_s, whole))
            print(f"round {r + 1} workers={workers}: {n} episodes; episode phase {episodes_s:.1f} s "
                  f"= {n / episodes_s:.3f} episodes/s; whole call {whole:.1f} s = {n / whole:.3f} episodes/s",
                  flush=True)
    for i, label in ((0, "episode phase"), (1, "whole call")):
        ratios = [a[i] / b[i] for a, b in zip(times[1], times[2])]  # per round: the two runs closest in time
        print(f"speed-up with 2 workers, {label}: per round {', '.join(f'{r:.2f}x' for r in ratios)}; "
              f"median {statistics.median(ratios):.2f}x (target >= 1.8)")

if __name__ == "__main__":
    main()
