"""Milliseconds per step of each association agent against clutter density (the MDA paper's Fig. 10 / 16).

On SlamGym/MdaDense-v0, one process, one BLAS thread; ``ms_per_step`` is the agent's own decision time (the episode
runner times ``act``). Also recorded: JCBB's tree nodes per step (mean and largest) and the steps its node budget
cut short, and MDA's LP variables per step: the search-space growth behind the times. Before the timed grid each
agent plays one untimed episode of ``slam_gym.evaluation.WARM_UP_STEPS`` steps at the densest clutter, so that the
first call's loading (or, in a fresh install, compiling) of numba kernels is not charged to the first point. Writes ``fig10.csv``,
``fig10.png`` (log scale) and ``fig10.md``. Timings depend on the machine and on what else runs on it.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..evaluation import WARM_UP_STEPS, warm_up_kwargs
from . import Entry
from .association import run_grid, task
from .common import (FlattenLists, agents_arg, markdown_table, numbers_arg, positive_int, pyplot, save_figure,
                     write_markdown)

__all__ = ["ENTRY", "run", "table", "DENSITIES"]

DENSITIES = (0.0025, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2)
AGENTS = ("nn", "jcbb", "mda", "ip")


def add_options(p) -> None:
    p.add_argument("--runs", type=positive_int, default=None, help="runs (seeds 0 .. runs-1) per agent and density")
    p.add_argument("--steps", type=positive_int, default=None, help="episode_steps")
    p.add_argument("--densities", type=numbers_arg(0.0), default=None, help="clutter densities [m^-2], a,b,c")
    p.add_argument("--agents", type=agents_arg, nargs="+", action=FlattenLists, default=list(AGENTS),
                   help="agent names, a,b or a b (default: nn,jcbb,mda,ip)")
    p.add_argument("--jcbb-max-nodes", type=positive_int, default=20_000,
                   help="JCBB node budget per step (its statistics count the hits)")
    p.add_argument("--env", default="SlamGym/MdaDense-v0", help="env id (with a clutter_density parameter)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, runs: int, steps: int, densities, agents,
        jcbb_max_nodes: int, env: str) -> dict:
    import pandas as pd

    out_dir = Path(out_dir)
    names = list(agents)
    tasks = [task(env, n, s, d, "clutter_density", dict(clutter_density=d, episode_steps=steps),
                  {"max_nodes": jcbb_max_nodes} if n == "jcbb" else {})
             for d in densities for n in names for s in range(runs)]
    out_dir.mkdir(parents=True, exist_ok=True)
    run_grid([dict(t, env_kwargs=warm_up_kwargs(dict(t["env_kwargs"], clutter_density=max(densities))))
              for t in tasks if t["seed"] == 0 and t["param"] == densities[0]], progress=False)  # untimed warm-up
    t0 = time.perf_counter()
    result = table(pd.DataFrame(run_grid(tasks, jobs=1)), names)  # one process: the timings are the figure
    result.to_csv(out_dir / "fig10.csv", index=False)
    plot(result, names, out_dir / "fig10.png", runs, steps, env)
    body = markdown(result, names, runs, steps, env, len(tasks), time.perf_counter() - t0)
    write_markdown(out_dir / "fig10.md", body, command or "")
    print(body)
    return {"table": result}


def table(rows, names):
    """Per agent and density: mean ms per step (and the slowest run's), missed associations, and the search
    statistics of jcbb (tree nodes) and mda (LP variables)."""
    import pandas as pd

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
    t = pd.DataFrame(out)
    order = {n: i for i, n in enumerate(names)}
    return t.sort_values(["agent", "clutter_density"], key=lambda c: c.map(order) if c.name == "agent" else c)


def markdown(t, names, runs: int, steps: int, env: str, episodes: int, wall_s: float) -> str:
    dens = sorted(t.clutter_density.unique())
    rows = []
    for name in names:
        g = t[t.agent == name].set_index("clutter_density")
        cells = []
        for d in dens:
            cell = f"{g.ms_per_step[d]:.3g}"
            if name == "jcbb" and g.truncated_steps[d]:
                cell += f" ({int(g.truncated_steps[d])} of {runs * steps} steps cut by the budget)"
            cells.append(cell)
        rows.append([name.upper()] + cells)
    search = []
    if "jcbb" in names:
        g = t[t.agent == "jcbb"].set_index("clutter_density")
        search.append(["JCBB tree nodes a step"] + [f"{g.nodes_per_step[d]:.0f}" for d in dens])
    if "mda" in names:
        g = t[t.agent == "mda"].set_index("clutter_density")
        search.append(["MDA LP variables a step"] + [f"{g.lp_variables_per_step[d]:.0f}" for d in dens])
    head = ["clutter [m^-2]"] + [f"{d:g}" for d in dens]
    page = (f"# Agent time per step [ms] against clutter on {env} (MDA paper Fig. 10 / 16)\n\n"
            f"{runs} runs x {steps} steps per point, one process, one BLAS thread, after an untimed "
            f"{WARM_UP_STEPS}-step episode per agent; {episodes} episodes in {wall_s:.0f} s (fig10.csv, fig10.png)."
            f"\n\n{markdown_table(head, rows)}\n")
    if search:
        page += f"\n{markdown_table(['search space'] + head[1:], search)}\n"
    return page + "\n![agent time per step against clutter](fig10.png)\n"


def plot(t, names, path, runs, steps, env) -> None:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 4))
    for name in names:
        g = t[t.agent == name]
        ax.plot(g.clutter_density, g.ms_per_step, "o-", label=name.upper() if name != "ip" else "IP")
    ax.set_yscale("log")
    ax.set_xlabel("density of spurious measurements [m$^{-2}$]")
    ax.set_ylabel("agent time per step [ms]")
    ax.set_title(f"{env.split('/')[1]}: {runs} runs x {steps} steps, 1 process")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    save_figure(fig, path)


ENTRY = Entry(name="mda-fig10", kind="reproduce", run=run, add_options=add_options,
              description="MDA paper Fig. 10 / 16: agent time per step against clutter, NN / JCBB / MDA / IP",
              sizes={"runs": (2, 1), "steps": (150, 15), "densities": (list(DENSITIES), [0.0025, 0.1])})
