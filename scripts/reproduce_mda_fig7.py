"""Reproduce Fig. 7 of Wijesoma et al. 2006: percentage of missed associations against clutter density, NN / JCBB /
MDA, on SlamGym/MdaDense-v0 (scenario II: 100 landmarks in 100 x 100 m, the paper's noise).

    python scripts/reproduce_mda_fig7.py --out results/fig7 [--runs 10] [--steps 900] [--densities 0.0025,...]
        [--extended] [--jobs 1] [--tentative together|after]

Each (agent, density) is run on the same ``--runs`` seeds (0 .. runs-1: the same worlds and noise for every agent).
Writes ``fig7_runs.csv`` (one row per episode), ``fig7.csv`` (per agent and density: mean, standard deviation and
standard error of missed_assoc_pct over the runs, and the mean paired difference to MDA with its standard error),
``fig7_paired.csv`` (per density and pair of agents a, b in the paper's order MDA < JCBB < NN: the mean over seeds of
a - b, its standard error, and whether a is below b by more than two standard errors) and ``fig7.png`` (mean with
+-1 standard deviation bars). ``--extended`` adds densities 0.05 and 0.1 [m^-2] beyond the paper's range. The metric
is ``missed_assoc_pct``: of the returns of landmarks already in the map, the percentage not associated with their
landmark (slam_gym.metrics).

``--tentative after`` is a sensitivity experiment, not the paper's setting: nn and jcbb associate with confirmed
landmarks first and give tentative ones only what those leave (``tentative`` in agents._common; mda has no such
setting and runs as always). The default ``together`` is the agents' default.

What the figures show and why (``scripts/diagnose_fig7.py``; details in the agents.jcbb docstring): about 1 % of the
returns of mapped landmarks fall outside the 99 % gate for every agent (the oracle's own missed associations), and
at the paper's densities clutter seldom lands in a landmark's gate (0.016 expected returns per gate per frame at
0.03 m^-2), so the agents differ by a few tenths of a percentage point, less than the spread of single runs.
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
EXTENDED = (0.05, 0.1)


def main(argv=None) -> int:
    from slam_gym.scenarios import MDA_FIG7_DENSITIES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--runs", type=int, default=10, help="Monte Carlo runs (seeds) per agent and density")
    ap.add_argument("--steps", type=int, default=900, help="episode_steps (the preset's 900: the whole path)")
    ap.add_argument("--densities", default=",".join(str(d) for d in MDA_FIG7_DENSITIES))
    ap.add_argument("--extended", action="store_true", help=f"also densities {EXTENDED}")
    ap.add_argument("--agents", default=",".join(AGENTS))
    ap.add_argument("--jcbb-max-nodes", type=int, default=200_000, help="JCBB node budget per step (stats count hits)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--tentative", choices=("together", "after"), default="together",
                    help="nn / jcbb: tentative landmarks as candidates with confirmed ones, or after them")
    a = ap.parse_args(argv)
    # checked before anything is written (--runs 0 left an empty fig7_runs.csv and a KeyError)
    if a.runs < 1 or a.steps < 1:
        ap.error("--runs and --steps must be at least 1")
    try:
        dens = [float(x) for x in a.densities.split(",")]
    except ValueError:
        ap.error(f"--densities must be comma-separated numbers, got {a.densities!r}")
    if not all(np.isfinite(d) and d >= 0 for d in dens):
        ap.error(f"--densities must be finite and >= 0 [m^-2], got {a.densities!r}")
    dens += list(EXTENDED) if a.extended else []
    names = a.agents.split(",")
    import agents

    unknown = [n for n in names if n not in agents.names() and ":" not in n]
    if unknown:
        ap.error(f"--agents: unknown agent(s) {unknown}; registered: {agents.names()} (or module:Class)")
    tasks = []
    for d in dens:
        for name in names:
            kw = {"max_nodes": a.jcbb_max_nodes} if name == "jcbb" else {}
            if name in ("nn", "jcbb") and a.tentative != "together":
                kw["tentative"] = a.tentative
            for seed in range(a.runs):
                tasks.append(dict(env_id="SlamGym/MdaDense-v0", agent=name, agent_kwargs=kw, label=name,
                                  env_kwargs=dict(clutter_density=d, episode_steps=a.steps), seed=seed,
                                  param=d, param_name="clutter_density"))
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = run_grid(tasks, jobs=a.jobs)
    runs = pd.DataFrame(rows)
    runs.to_csv(a.out / "fig7_runs.csv", index=False)
    summary = summarise(runs, names)
    summary.to_csv(a.out / "fig7.csv", index=False)
    paired = paired_differences(runs, names)
    paired.to_csv(a.out / "fig7_paired.csv", index=False)
    plot(summary, names, a.out / "fig7.png", a.runs, a.steps)
    print(summary.to_string(index=False))
    if len(paired):
        print("\npaired differences over seeds (a - b; below: a < b by more than two standard errors)")
        print(paired.to_string(index=False))
    print(f"{len(tasks)} episodes ({a.runs} runs x {len(dens)} densities x {len(names)} agents, {a.steps} steps) "
          f"in {time.perf_counter() - t0:.0f} s; wrote {a.out}/fig7.csv, fig7_runs.csv, fig7_paired.csv, fig7.png")
    return 0


def summarise(runs: pd.DataFrame, names) -> pd.DataFrame:
    out = []
    for (d, name), g in runs.groupby(["param", "label"]):
        g = g.sort_values("seed")
        m = g["missed_assoc_pct"].to_numpy()
        row = dict(clutter_density=d, agent=name, runs=m.size, missed_mean=m.mean(), missed_std=m.std(ddof=1)
                   if m.size > 1 else np.nan, missed_se=m.std(ddof=1) / np.sqrt(m.size) if m.size > 1 else np.nan,
                   pos_rmse_mean=g["pos_rmse"].mean(), assoc_tpr_mean=g["assoc_tpr"].mean(),
                   assoc_tnr_mean=g["assoc_tnr"].mean(), ms_per_step_mean=g["ms_per_step"].mean())
        ref = runs[(runs.param == d) & (runs.label == "mda")].sort_values("seed")
        if name != "mda" and len(ref) == len(g):
            diff = m - ref["missed_assoc_pct"].to_numpy()
            row["minus_mda_mean"] = diff.mean()
            row["minus_mda_se"] = diff.std(ddof=1) / np.sqrt(diff.size) if diff.size > 1 else np.nan
        if name == "jcbb" and "agent_truncated_steps" in g:
            row["jcbb_truncated_steps"] = g["agent_truncated_steps"].sum()
        out.append(row)
    s = pd.DataFrame(out)
    order = {n: i for i, n in enumerate(names)}
    return s.sort_values(["clutter_density", "agent"], key=lambda c: c.map(order) if c.name == "agent" else c)


#: the paper's ordering, best first: the pairs (a, b) of paired_differences are taken in this order
PAPER_ORDER = ("mda", "jcbb", "nn")


def paired_differences(runs: pd.DataFrame, names) -> pd.DataFrame:
    """Per density and pair (a, b) of the agents run, a before b in :data:`PAPER_ORDER` (agents outside it after,
    in ``names`` order): mean over the shared seeds of missed_assoc_pct(a) - missed_assoc_pct(b), its standard error
    and ``below`` (a < b by more than two standard errors). Pairs with fewer than two shared seeds are left out."""
    ranked = [n for n in PAPER_ORDER if n in names] + [n for n in names if n not in PAPER_ORDER]
    out = []
    for d, g in runs.groupby("param"):
        table = g.pivot_table(index="seed", columns="label", values="missed_assoc_pct", aggfunc="first")
        for i, a in enumerate(ranked):
            for b in ranked[i + 1:]:
                if a not in table or b not in table:
                    continue
                diff = (table[a] - table[b]).dropna().to_numpy()
                if diff.size < 2:
                    continue
                mean, se = diff.mean(), diff.std(ddof=1) / np.sqrt(diff.size)
                out.append(dict(clutter_density=d, a=a, b=b, seeds=diff.size, a_minus_b_mean=mean,
                                a_minus_b_se=se, below=bool(mean < -2.0 * se)))
    return pd.DataFrame(out, columns=["clutter_density", "a", "b", "seeds", "a_minus_b_mean", "a_minus_b_se",
                                      "below"])


def plot(summary: pd.DataFrame, names, path: Path, runs: int, steps: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    styles = {"nn": ("o-", "NN"), "jcbb": ("s--", "JCBB"), "mda": ("^-", "MDA (N=2)")}
    for name in names:
        g = summary[summary.agent == name]
        st, lab = styles.get(name, (".-", name))
        ax.errorbar(g.clutter_density, g.missed_mean, yerr=g.missed_std, fmt=st, capsize=3, label=lab)
    ax.set_xlabel("density of spurious measurements [m$^{-2}$]")
    ax.set_ylabel("missed associations [%]")
    ax.set_title(f"MdaDense-v0: {runs} runs x {steps} steps (mean, +-1 sd)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
