"""Reproduce Fig. 9 of Wijesoma et al. 2006: X-position RMS error with moving objects (scenario III), NN / JCBB / MDA,
on SlamGym/MdaDynamic-v0.

    python scripts/reproduce_mda_fig9.py --out results/fig9 [--runs 8] [--steps 900] [--densities 0.001,0.005,...]
        [--jobs 1]

For each moving-object density (the paper varies it from 0.001 to 0.015 m^-2; the preset is 0.005) and agent, the
same ``--runs`` seeds are played. Two X errors are recorded per frame:

- ``x_err``: the env's pose estimate after the step (what the metrics' pos_rmse uses). For MDA, which decides a frame
  one frame later, this pose is a one-step prediction from the previous frame's update;
- ``x_err_decided``: the posterior of each frame once its measurements are decided (for MDA, the frame's pose clone
  just before the back-end marginalises it; for NN and JCBB, the same as ``x_err``), which compares the three at the
  same information.

Writes ``fig9_time.csv`` (per agent, density and frame: RMS over the runs of both errors), ``fig9_density.csv``
(per agent and density: the RMS over frames and runs, mean and standard deviation over runs, pos_rmse, assoc_tnr)
and ``fig9.png`` (RMS X error over time at the preset density; RMS against density).
"""

from __future__ import annotations

import _assoc_runs  # noqa: F401  (sets one BLAS thread before numpy loads)

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from _assoc_runs import run_grid

AGENTS = ("nn", "jcbb", "mda")
PRESET_DENSITY = 0.005


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=900)
    ap.add_argument("--densities", default="0.001,0.005,0.01,0.015", help="moving_object_density values [m^-2]")
    ap.add_argument("--agents", default=",".join(AGENTS))
    ap.add_argument("--jcbb-max-nodes", type=int, default=20_000, help="JCBB node budget per step (hits are counted)")
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args(argv)
    dens = [float(x) for x in a.densities.split(",")]
    names = a.agents.split(",")
    tasks = [dict(env_id="SlamGym/MdaDynamic-v0", agent=n, label=n, seed=s, param=d, param_name="moving_object_density",
                  agent_kwargs={"max_nodes": a.jcbb_max_nodes} if n == "jcbb" else {}, track_x=True,
                  env_kwargs=dict(moving_object_density=d, episode_steps=a.steps))
             for d in dens for n in names for s in range(a.runs)]
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = run_grid(tasks, jobs=a.jobs)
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
        dens_rows.append(dict(moving_object_density=d, agent=name, runs=len(rs), x_rmse=float(np.sqrt(np.mean(e**2))),
                              x_rmse_run_mean=per_run.mean(), x_rmse_run_std=per_run.std(ddof=1) if len(rs) > 1
                              else np.nan, x_rmse_decided=float(np.sqrt(np.nanmean(ed**2))),
                              x_rmse_decided_run_mean=per_run_d.mean(), x_rmse_decided_run_std=per_run_d.std(ddof=1) if len(rs) > 1 else np.nan,
                              pos_rmse_mean=np.mean([r["pos_rmse"] for r in rs]),
                              assoc_tnr_mean=np.mean([r["assoc_tnr"] for r in rs]),
                              missed_assoc_pct_mean=np.mean([r["missed_assoc_pct"] for r in rs]),
                              gospa_mean=np.mean([r["gospa"] for r in rs]),
                              ms_per_step_mean=np.mean([r["ms_per_step"] for r in rs])))
    tdf, ddf = pd.DataFrame(time_rows), pd.DataFrame(dens_rows)
    tdf.to_csv(a.out / "fig9_time.csv", index=False)
    ddf.to_csv(a.out / "fig9_density.csv", index=False)
    plot(tdf, ddf, names, a.out / "fig9.png", a.runs, a.steps, dens)
    print(ddf.to_string(index=False))
    print(f"{len(tasks)} episodes ({a.runs} runs x {len(dens)} densities x {len(names)} agents, {a.steps} steps) "
          f"in {time.perf_counter() - t0:.0f} s; wrote {a.out}/fig9_time.csv, fig9_density.csv, fig9.png")
    return 0


def plot(tdf, ddf, names, path, runs, steps, dens):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    d0 = PRESET_DENSITY if PRESET_DENSITY in dens else dens[0]
    labels = {"nn": "NN", "jcbb": "JCBB", "mda": "MDA (N=2)"}
    for name in names:
        g = tdf[(tdf.agent == name) & (tdf.moving_object_density == d0)]
        ax1.plot(g.time_s, g.x_rms_decided, label=labels.get(name, name))
        h = ddf[ddf.agent == name]
        ax2.errorbar(h.moving_object_density, h.x_rmse_decided_run_mean, yerr=h.x_rmse_decided_run_std, fmt="o-",
                     capsize=3,
                     label=labels.get(name, name))
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("RMS error in X [m] (frame posterior)")
    ax1.set_title(f"MdaDynamic-v0, {d0} objects m$^{{-2}}$, {runs} runs")
    ax2.set_xlabel("moving-object density [m$^{-2}$]")
    ax2.set_ylabel("RMS error in X over the episode [m] (frame posterior)")
    ax2.set_title(f"{runs} runs x {steps} steps (mean, +-1 sd over runs)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
