"""The back-end fed the true associations: is the EKF consistent, and how well does it map?

The ``oracle`` agent decides every measurement by its true origin, so what is left is the back-end alone: its pose
error, its pose NEES against the chi-square band, and its final map's GOSPA. Each env is played on the seeds
0 .. runs-1. Writes ``consistency_runs.csv`` (one row per episode) and ``consistency.md``: per env the mean over
runs of the position and heading RMSE, of the episode's average pose NEES (3 dof) beside the two-sided 95 % band
of the mean of ``runs`` NEES values (:func:`slam_gym.metrics.nees_band`), and of the final-map GOSPA.
"""

from __future__ import annotations

from pathlib import Path

from . import Entry
from .common import markdown_table, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "ENVS"]

#: the envs played: --circle-runs and --phd-runs set their numbers of runs, in this order
ENVS = ("SlamGym/MdaCircle-v0", "SlamGym/PhdSynthetic-v0")
COLUMNS = ("env_id", "seed", "steps", "pos_rmse", "heading_rmse", "nees", "gospa")


def add_options(p) -> None:
    p.add_argument("--circle-runs", type=positive_int, default=None, help="runs (seeds) on MdaCircle-v0")
    p.add_argument("--phd-runs", type=positive_int, default=None, help="runs (seeds) on PhdSynthetic-v0")
    p.add_argument("--steps", type=positive_int, default=None,
                   help="episode_steps (default: each env's whole episode; with --quick: 20)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, circle_runs: int, phd_runs: int,
        steps: int | None) -> list[dict]:
    import slam_gym
    from ..metrics import nees_band

    steps = 20 if quick and steps is None else steps
    env_kwargs = {} if steps is None else {"episode_steps": steps}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, table = [], []
    for env_id, n in zip(ENVS, (circle_runs, phd_runs)):
        df = slam_gym.evaluate("oracle", env_id, list(range(n)), **env_kwargs)
        rows += [{c: r[c] for c in COLUMNS} for r in df.to_dict("records")]
        lo, hi = nees_band(3, n)
        table.append([env_id.removeprefix("SlamGym/"), n, int(df.steps.iloc[0]), f"{df.pos_rmse.mean():.3f}",
                      f"{df.heading_rmse.mean():.4f}", f"{df.nees.mean():.2f} ({lo:.2f} - {hi:.2f})",
                      f"{df.gospa.mean():.2f}"])
    write_csv(out_dir / "consistency_runs.csv", rows, COLUMNS)
    body = ("# The back-end with true associations (the oracle agent)\n\n"
            "EKF back-end, seeds 0 .. runs-1, means over the runs (consistency_runs.csv: one row per episode). "
            "The NEES band is the two-sided 95 % chi-square band of the mean of `runs` NEES values of 3 dof.\n\n"
            + markdown_table(["env", "runs", "steps", "pos. RMSE [m]", "heading RMSE [rad]",
                              "average pose NEES (95 % band)", "final-map GOSPA [m]"], table) + "\n")
    write_markdown(out_dir / "consistency.md", body, command or "")
    print(body)
    return rows


ENTRY = Entry(name="oracle-consistency", kind="reproduce", run=run, add_options=add_options, has_plot=False,
              description="the back-end with true associations: pose RMSE, NEES against its band, map GOSPA",
              sizes={"circle_runs": (10, 2), "phd_runs": (3, 1)})
