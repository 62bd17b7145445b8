"""Leaderboard throughput: episodes per second of the quick preset with 1 and with 2 local workers.

    python scripts/bench_leaderboard.py [--preset quick] [--envs SlamGym/MdaCircle-v0 ...]

Runs the same grid twice into fresh temporary folders (workers=1, then workers=2) and prints episodes/s and the
ratio (target: at least 1.8 on a 2-core machine). Other load on the machine lowers the ratio: run it on a quiet one.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from slam_gym.leaderboard import load_grid, run_leaderboard


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--envs", nargs="*", default=None, help="restrict the preset to these env ids")
    args = ap.parse_args()
    grid = load_grid(preset=args.preset, env_ids=args.envs)
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            run_leaderboard(grid, out, backend="local", workers=workers, progress=False)
            dt = time.perf_counter() - t0
        rates[workers] = len(grid.tasks) / dt
        print(f"workers={workers}: {len(grid.tasks)} episodes in {dt:.1f} s = {rates[workers]:.3f} episodes/s")
    print(f"speed-up with 2 workers: {rates[2] / rates[1]:.2f}x (target >= 1.8)")


if __name__ == "__main__":
    main()
