"""Fig. 9 of Wijesoma et al. 2006: X-position RMS error with moving objects (scenario III), NN / JCBB / MDA, on
SlamGym/MdaDynamic-v0.

For each moving-object density (the paper varies it from 0.001 to 0.015 m^-2; the preset is 0.005) and agent, the
same ``--runs`` seeds are played. Two X errors are recorded per frame:

- ``x_err``: the env's pose estimate after the step (what the metrics' pos_rmse uses). For MDA, which decides a frame
  one frame later, this pose is a one-step prediction from the previous frame's update;
- ``x_err_decided``: the posterior of each frame once its measurements are decided, as the back-end reports it
  (``EkfSlamBackend.record_decided_poses``: for MDA the frame's pose clone just before it is marginalised; for NN and
  JCBB the same as ``x_err``), which compares the three at the same information.

Writes ``fig9_time.csv`` (per agent, density and frame: RMS over the runs of both errors), ``fig9_density.csv``
(per agent and density: the RMS over frames and runs, mean and standard deviation over runs, pos_rmse, assoc_tnr),
``fig9.png`` (RMS X error over time at the preset density; RMS against density) and ``fig9.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import Entry
from .association import run_grid, task
from .common import (FlattenLists, agents_arg, markdown_table, numbers_arg, positive_int, pyplot, save_figure,
                     write_markdown)

__all__ = ["ENTRY", "run", "tables", "AGENTS", "PRESET_DENSITY"]

AGENTS = ("nn", "jcbb", "mda")
PRESET_DENSITY = 0.005
ENV_ID = "SlamGym/MdaDynamic-v0"


def add_options(p) -> None:
    p.add_argument("--runs", type=positive_int, default=None, help="runs (seeds 0 .. runs-1) per agent and density")
    p.add_argument("--steps", type=positive_int, default=None, help="episode_steps (900: the whole path)")
    p.add_argument("--densities", type=numbers_arg(0.0), default=None, help="moving_object_density values [m^-2]")
    p.add_argument("--agents", type=agents_arg, nargs="+", action=FlattenLists, default=list(AGENTS),
                   help="agent names, a,b or a b (default: nn,jcbb,mda)")
    p.add_argument("--jcbb-max-nodes", type=positive_int, default=20_000,
                   help="JCBB node budget per step (its statistics count the hits)")
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")


def run(out_dir: Path, quick: bool, *, command: str | None = None, runs: int, steps: int, densities, agents,
        jcbb_max_nodes: int, jobs: int) -> dict:
    out_dir = Path(out_dir)
    dens, names = list(densities), list(agents)
    tasks = [task(ENV_ID, n, s, d, "moving_object_density", dict(moving_object_density=d, episode_steps=steps),
                  {"max_nodes": jcbb_max_nodes} if n == "jcbb" else {}, track_x=True)
             for d in dens for n in names for s in range(runs)]
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = run_grid(tasks, jobs=jobs)
    tdf, ddf = tables(rows)
    tdf.to_csv(out_dir / "fig9_time.csv", index=False)
    ddf.to_csv(out_dir / "fig9_density.csv", index=False)
    plot(tdf, ddf, names, out_dir / "fig9.png", runs, steps, dens)
    body = markdown(ddf, names, runs, steps, len(tasks), time.perf_counter() - t0)
    write_markdown(out_dir / "fig9.md", body, command or "")
    print(body)
    return {"time": tdf, "density": ddf}


def tables(rows: list[dict]):
    """(per-frame table, per-density table) of the episode rows (see the module docstring)."""
    import pandas as pd

    time_rows, dens_rows = [], []
    for (d, name) in sorted({(r["param"], r["label"]) for r in rows}):
        rs = sorted((r for r in rows if r["param"] == d and r["label"] == name), key=lambda r: r["seed"])
        k = min(len(r["x_err"]) for r in rs)
        e = np.array([r["x_err"][:k] for r in rs])
        ed = np.array([r["x_err_decided"][:k] for r in rs])
        rms_t = np.sqrt(np.mean(e**2, axis=0))
        rms_dt = np.sqrt(np.nanmean(ed**2, axis=0))
        for f in range(k):
            time_rows.append(dict(moving_object_density=d, agent=name, frame=f, time_s=0.1 * f, x_rms=rms_t[f],
                                  x_rms_decided=rms_dt[f]))
        per_run = np.sqrt(np.mean(e**2, axis=1))
        per_run_d = np.sqrt(np.nanmean(ed**2, axis=1))
        several = len(rs) > 1
        dens_rows.append(dict(
            moving_object_density=d, agent=name, runs=len(rs), x_rmse=float(np.sqrt(np.mean(e**2))),
            x_rmse_run_mean=per_run.mean(), x_rmse_run_std=per_run.std(ddof=1) if several else np.nan,
            x_rmse_decided=float(np.sqrt(np.nanmean(ed**2))), x_rmse_decided_run_mean=per_run_d.mean(),
            x_rmse_decided_run_std=per_run_d.std(ddof=1) if several else np.nan,
            pos_rmse_mean=np.mean([r["pos_rmse"] for r in rs]), assoc_tnr_mean=np.mean([r["assoc_tnr"] for r in rs]),
            missed_assoc_pct_mean=np.mean([r["missed_assoc_pct"] for r in rs]),
            gospa_mean=np.mean([r["gospa"] for r in rs]), ms_per_step_mean=np.mean([r["ms_per_step"] for r in rs])))
    return pd.DataFrame(time_rows), pd.DataFrame(dens_rows)


def markdown(ddf, names, runs: int, steps: int, episodes: int, wall_s: float) -> str:
    dens = sorted(ddf.moving_object_density.unique())
    label = {d: f"{d:g}" + (" (preset)" if d == PRESET_DENSITY else "") for d in dens}
    rows, spread = [], []
    for name in names:
        g = ddf[ddf.agent == name].set_index("moving_object_density")
        rows.append([name.upper()] + [f"{g.x_rmse_decided[d]:.2f}" for d in dens])
        spread.append([name.upper()] + [f"{g.x_rmse_decided_run_mean[d]:.2f} ({_fmt(g.x_rmse_decided_run_std[d])})"
                                         for d in dens])
    head = ["moving objects [m^-2]"] + [label[d] for d in dens]
    return (f"# MDA paper Fig. 9: RMS X error [m] on {ENV_ID}\n\n"
            f"{runs} runs x {steps} steps per point, the posterior of each frame's pose once decided; RMS over frames "
            f"and runs ({episodes} episodes in {wall_s:.0f} s; fig9_density.csv, fig9_time.csv, fig9.png):\n\n"
            f"{markdown_table(head, rows)}\n\nPer-run RMS, mean (sd over runs):\n\n{markdown_table(head, spread)}\n\n"
            "![RMS X error over time and against density](fig9.png)\n")


def _fmt(v) -> str:
    return "-" if not np.isfinite(v) else f"{v:.2f}"


def plot(tdf, ddf, names, path, runs, steps, dens) -> None:
    plt = pyplot()

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    d0 = PRESET_DENSITY if PRESET_DENSITY in dens else dens[0]
    labels = {"nn": "NN", "jcbb": "JCBB", "mda": "MDA (N=2)"}
    for name in names:
        g = tdf[(tdf.agent == name) & (tdf.moving_object_density == d0)]
        ax1.plot(g.time_s, g.x_rms_decided, label=labels.get(name, name))
        h = ddf[ddf.agent == name]
        ax2.errorbar(h.moving_object_density, h.x_rmse_decided_run_mean, yerr=h.x_rmse_decided_run_std, fmt="o-",
                     capsize=3, label=labels.get(name, name))
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("RMS error in X [m] (frame posterior)")
    ax1.set_title(f"MdaDynamic-v0, {d0} objects m$^{{-2}}$, {runs} runs")
    ax2.set_xlabel("moving-object density [m$^{-2}$]")
    ax2.set_ylabel("RMS error in X over the episode [m] (frame posterior)")
    ax2.set_title(f"{runs} runs x {steps} steps (mean, +-1 sd over runs)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    save_figure(fig, path)


ENTRY = Entry(name="mda-fig9", kind="reproduce", run=run, add_options=add_options,
              description="MDA paper Fig. 9: RMS X error with moving objects, NN / JCBB / MDA (MdaDynamic-v0)",
              sizes={"runs": (8, 2), "steps": (900, 15), "densities": ([0.001, 0.005, 0.01, 0.015], [0.005, 0.01])})
