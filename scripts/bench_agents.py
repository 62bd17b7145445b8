"""Milliseconds per step of each association agent against clutter density (the MDA paper's Fig. 10 / 16), a
benchmark, not a test.

    python scripts/bench_agents.py --out results/bench_agents [--runs 2] [--steps 150]
        [--densities 0.0025,...,0.2] [--agents nn,jcbb,mda,ip] [--jcbb-max-nodes 20000]

On SlamGym/MdaDense-v0, single process, one BLAS thread; ``ms_per_step`` is the agent's own decision time (the
harness times ``act``). Also recorded: JCBB's tree nodes per step (mean and largest) and the steps its node budget
cut short, and MDA's LP variables per step: the search-space growth behind the times. Writes
``bench_agents.csv`` and ``bench_agents.png`` (log scale) and prints the table. Timings depend on the machine and on
what else runs on it.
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

DENSITIES = (0.0025, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--densities", default=",".join(str(d) for d in DENSITIES))
    ap.add_argument("--agents", default="nn,jcbb,mda,ip")
    ap.add_argument("--jcbb-max-nodes", type=int, default=20_000, help="JCBB node budget per step (hits are counted)")
    ap.add_argument("--env", default="SlamGym/MdaDense-v0")
    a = ap.parse_args(argv)
    dens = [float(x) for x in a.densities.split(",")]
    names = a.agents.split(",")
    tasks = [dict(env_id=a.env, agent=n, label=n, seed=s, param=d, param_name="clutter_density",
                  agent_kwargs={"max_nodes": a.jcbb_max_nodes} if n == "jcbb" else {},
                  env_kwargs=dict(clutter_density=d, episode_steps=a.steps))
             for d in dens for n in names for s in range(a.runs)]
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = pd.DataFrame(run_grid(tasks, jobs=1))
    out = []
    for (d, name), g in rows.groupby(["param", "label"]):
        steps = g["steps"].sum()
        r = dict(clutter_density=d, agent=name, runs=len(g), ms_per_step=g["ms_per_step"].mean(),
                 ms_per_step_max_run=g["ms_per_step"].max(), missed_assoc_pct=g["missed_assoc_pct"].mean())
        if name == "jcbb":
            r.update(nodes_per_step=g["agent_nodes"].sum() / steps, max_nodes_step=g["agent_max_nodes_step"].max(),
                     truncated_steps=int(g["agent_truncated_steps"].sum()))
        if name == "mda":
            r.update(lp_variables_per_step=g["agent_variables"].sum() / steps,
                     max_lp_variables=g["agent_max_variables_step"].max(),
                     fractional_steps=int(g["agent_fractional_steps"].sum()))
        out.append(r)
    table = pd.DataFrame(out)
    order = {n: i for i, n in enumerate(names)}
    table = table.sort_values(["agent", "clutter_density"], key=lambda c: c.map(order) if c.name == "agent" else c)
    table.to_csv(a.out / "bench_agents.csv", index=False)
    plot(table, names, a.out / "bench_agents.png", a.runs, a.steps, a.env)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(table.to_string(index=False))
    print(f"{len(tasks)} episodes in {time.perf_counter() - t0:.0f} s; wrote {a.out}/bench_agents.csv, .png")
    return 0


def plot(table, names, path, runs, steps, env):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name in names:
        g = table[table.agent == name]
        ax.plot(g.clutter_density, g.ms_per_step, "o-", label=name.upper() if name != "ip" else "IP")
    ax.set_yscale("log")
    ax.set_xlabel("density of spurious measurements [m$^{-2}$]")
    ax.set_ylabel("agent time per step [ms]")
    ax.set_title(f"{env.split('/')[1]}: {runs} runs x {steps} steps, 1 process")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
