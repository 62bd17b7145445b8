"""Fig. 7 of Wijesoma et al. 2006: the percentage of missed associations against clutter density, NN / JCBB / MDA,
on SlamGym/MdaDense-v0 (scenario II: 100 landmarks in 100 x 100 m, the paper's noise).

Each (agent, density) is run on the same ``--runs`` seeds (0 .. runs-1: the same worlds and noise for every agent).
Writes ``fig7_runs.csv`` (one row per episode), ``fig7.csv`` (per agent and density: mean, standard deviation and
standard error of missed_assoc_pct over the runs, and the mean paired difference to MDA with its standard error),
``fig7_paired.csv`` (per density and pair of agents a, b in the paper's order MDA < JCBB < NN: the mean over seeds of
a - b, its standard error, and whether a is below b by more than two standard errors), ``fig7.png`` (mean with
+-1 standard deviation bars) and ``fig7.md``. ``--extended`` adds densities 0.05 and 0.1 [m^-2] beyond the paper's
range. The metric is ``missed_assoc_pct``: of the returns of landmarks already in the map, the percentage not
associated with their landmark (slam_gym.metrics).

``--tentative after`` is a sensitivity experiment, not the paper's setting: nn and jcbb associate with confirmed
landmarks first and give tentative ones only what those leave (mda has no such setting and runs as always). The
default ``together`` is the agents' default. Why the figures come out as they do: ``slam-gym reproduce
mda-fig7-diagnosis``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import Entry
from .association import run_grid, task
from .common import (FlattenLists, agents_arg, markdown_table, numbers_arg, paired_pairs, positive_int, pyplot,
                     save_figure, write_markdown)

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ENTRY", "run", "summarise", "paired_differences", "PAPER_ORDER", "AGENTS", "EXTENDED"]

AGENTS = ("nn", "jcbb", "mda")
EXTENDED = (0.05, 0.1)
#: the paper's ordering, best first: the pairs (a, b) of paired_differences are taken in this order
PAPER_ORDER = ("mda", "jcbb", "nn")
ENV_ID = "SlamGym/MdaDense-v0"


def _paper_densities() -> list[float]:
    from ..scenarios import MDA_FIG7_DENSITIES

    return list(MDA_FIG7_DENSITIES)


def add_options(p) -> None:
    p.add_argument("--runs", type=positive_int, default=None, help="Monte Carlo runs (seeds) per agent and density")
    p.add_argument("--steps", type=positive_int, default=None, help="episode_steps (900: the whole path)")
    p.add_argument("--densities", type=numbers_arg(0.0), default=None, help="clutter densities [m^-2], a,b,c")
    p.add_argument("--extended", action="store_true", help=f"also densities {EXTENDED}")
    p.add_argument("--agents", type=agents_arg, nargs="+", action=FlattenLists, default=list(AGENTS),
                   help="agent names, a,b or a b (default: nn,jcbb,mda)")
    p.add_argument("--jcbb-max-nodes", type=positive_int, default=200_000,
                   help="JCBB node budget per step (its statistics count the hits)")
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")
    p.add_argument("--tentative", choices=("together", "after"), default="together",
                   help="nn / jcbb: tentative landmarks as candidates with confirmed ones, or after them")


def run(out_dir: Path, quick: bool, *, command: str | None = None, runs: int, steps: int, densities, extended: bool,
        agents, jcbb_max_nodes: int, jobs: int, tentative: str, progress: bool = True) -> dict:
    import pandas as pd

    out_dir = Path(out_dir)
    dens = list(densities) + (list(EXTENDED) if extended else [])
    names = list(agents)
    tasks = []
    for d in dens:
        for name in names:
            kw = {"max_nodes": jcbb_max_nodes} if name == "jcbb" else {}
            if name in ("nn", "jcbb") and tentative != "together":
                kw["tentative"] = tentative
            for seed in range(runs):
                tasks.append(task(ENV_ID, name, seed, d, "clutter_density",
                                  dict(clutter_density=d, episode_steps=steps), kw))
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs_df = pd.DataFrame(run_grid(tasks, jobs=jobs, progress=progress))
    runs_df.to_csv(out_dir / "fig7_runs.csv", index=False)
    summary = summarise(runs_df, names)
    summary.to_csv(out_dir / "fig7.csv", index=False)
    paired = paired_differences(runs_df, names)
    paired.to_csv(out_dir / "fig7_paired.csv", index=False)
    plot(summary, names, out_dir / "fig7.png", runs, steps)
    wall = time.perf_counter() - t0
    body = markdown(summary, paired, names, runs, steps, len(tasks), wall)
    write_markdown(out_dir / "fig7.md", body, command or "")
    print(body)
    return {"summary": summary, "paired": paired, "runs": runs_df}


def summarise(runs: "pd.DataFrame", names) -> "pd.DataFrame":
    """Per density and agent: missed_assoc_pct's mean, sd and standard error over the runs, other means, and the
    mean paired difference to mda (with its standard error) where mda ran on the same seeds."""
    import pandas as pd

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


def paired_differences(runs: "pd.DataFrame", names) -> "pd.DataFrame":
    """Per density and pair (a, b) of the agents run, a before b in :data:`PAPER_ORDER` (agents outside it after,
    in ``names`` order): mean over the shared seeds of missed_assoc_pct(a) - missed_assoc_pct(b), its standard error
    and ``below`` (a < b by more than two standard errors). Pairs with fewer than two shared seeds are left out."""
    import pandas as pd

    ranked = [n for n in PAPER_ORDER if n in names] + [n for n in names if n not in PAPER_ORDER]
    out = []
    for d, g in runs.groupby("param"):
        table = g.pivot_table(index="seed", columns="label", values="missed_assoc_pct", aggfunc="first")
        out += [dict(clutter_density=d, **r) for r in paired_pairs(table, ranked)]
    return pd.DataFrame(out, columns=["clutter_density", "a", "b", "seeds", "a_minus_b_mean", "a_minus_b_se",
                                      "below"])


def markdown(summary, paired, names, runs: int, steps: int, episodes: int, wall_s: float) -> str:
    """The page: mean (sd over runs) per agent and density, then the paired differences, mean (standard error)."""
    dens = sorted(summary.clutter_density.unique())
    rows = []
    for name in names:
        g = summary[summary.agent == name].set_index("clutter_density")
        rows.append([name.upper()] + [f"{g.missed_mean[d]:.2f} ({_fmt(g.missed_std[d])})" for d in dens])
    for (a, b), g in paired.groupby(["a", "b"], sort=False):
        g = g.set_index("clutter_density")
        rows.append([f"{a.upper()} - {b.upper()}"] + [
            f"{g.a_minus_b_mean[d]:+.2f} ({g.a_minus_b_se[d]:.2f})" if d in g.index else "-" for d in dens])
    table = markdown_table(["clutter [m^-2]"] + [f"{d:g}" for d in dens], rows)
    return (f"# MDA paper Fig. 7: missed associations [%] on {ENV_ID}\n\n"
            f"{runs} runs x {steps} steps per point (seeds 0-{runs - 1}, shared by the agents), mean (sd over runs), "
            f"then the paired differences over the seeds, mean (standard error); {episodes} episodes in "
            f"{wall_s:.0f} s. Files: fig7_runs.csv, fig7.csv, fig7_paired.csv, fig7.png.\n\n{table}\n\n"
            "![missed associations against clutter density](fig7.png)\n")


def _fmt(v) -> str:
    return "-" if not np.isfinite(v) else f"{v:.2f}"


def plot(summary, names, path: Path, runs: int, steps: int) -> None:
    plt = pyplot()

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
    save_figure(fig, path)


ENTRY = Entry(name="mda-fig7", kind="reproduce", run=run, add_options=add_options,
              description="MDA paper Fig. 7: missed associations against clutter, NN / JCBB / MDA (MdaDense-v0)",
              sizes={"runs": (10, 2), "steps": (900, 15), "densities": (_paper_densities(), [0.0025, 0.03])})
