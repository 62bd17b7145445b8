"""The leaderboard's report: per-block statistics, the Markdown tables and the plots."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..evaluation import canonical_json
from ..metrics import METRIC_COLUMNS
from .grid import Grid

__all__ = ["LOWER_IS_BETTER", "NEES_DOF", "bootstrap_ci", "rows_in_grid_order", "summarise", "markdown", "plots",
           "write_tables"]

LOWER_IS_BETTER = {"assoc_tpr": False, "assoc_tnr": False, "missed_assoc_pct": True, "pos_rmse": True,
                   "heading_rmse": True, "gospa": True, "nees": None, "ms_per_step": True}
#: degrees of freedom of the ``nees`` column (the mean pose NEES: x, y, heading); 2 where the truth has no heading
#: (VictoriaPark's GPS), which shows as a NaN ``heading_rmse``. ``nees`` ranks by closeness, |ln(nees / dof)|.
NEES_DOF = 3


def bootstrap_ci(values: np.ndarray, n_boot: int = 1000, level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean, from a fixed-seed generator (tables are reproducible)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (float("nan"), float("nan"))
    if v.size == 1:
        return (float(v[0]), float(v[0]))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, (n_boot, v.size))].mean(axis=1)
    a = (1 - level) / 2
    return (float(np.quantile(means, a)), float(np.quantile(means, 1 - a)))


def _iqm(values) -> float | None:
    try:
        from rliable import metrics as rl_metrics  # optional
    except ImportError:
        return None
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(rl_metrics.aggregate_iqm(v[:, None])) if v.size else float("nan")


def rows_in_grid_order(grid: Grid, rows: dict[str, dict]) -> list[dict]:
    """The records of the grid's tasks that are there, in grid order."""
    return [rows[t.key] for t in grid.tasks if t.key in rows]


def summarise(grid: Grid, rows: list[dict]):
    """(long DataFrame, summary DataFrame): the tidy table and per (env, sweep value, agent) statistics."""
    import pandas as pd

    id_cols = ["env_id", "env_params", "agent", "agent_params", "seed"]
    records = []
    for r in rows:
        base = {"env_id": r["env_id"], "env_params": canonical_json(r.get("env_params", {})), "agent": r["agent"],
                "agent_params": canonical_json(r.get("agent_params", {})), "seed": r["seed"]}
        for m in METRIC_COLUMNS:
            v = r.get(m)
            records.append({**base, "metric": m, "value": float("nan") if v is None else float(v),
                            "error": r.get("error")})
    long = pd.DataFrame(records, columns=id_cols + ["metric", "value", "error"])
    summary = []
    for (env_id, env_params, agent, metric), g in long.groupby(["env_id", "env_params", "agent", "metric"],
                                                              sort=False):
        vals = g["value"].to_numpy()
        lo, hi = bootstrap_ci(vals)
        finite = vals[np.isfinite(vals)]
        summary.append({"env_id": env_id, "env_params": env_params, "agent": agent, "metric": metric,
                        "mean": float(finite.mean()) if finite.size else float("nan"), "ci_low": lo, "ci_high": hi,
                        "iqm": _iqm(vals), "episodes": int(len(vals)),
                        "errors": int(g["error"].notna().sum())})
    return long, pd.DataFrame(summary)


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    a = abs(v)
    return f"{v:.3g}" if a < 1000 else f"{v:.0f}"


def _nees_dof(means) -> int:
    """Degrees of freedom of a table's ``nees``: 3 (x, y, heading), or 2 where no agent has a heading error (the
    truth has no heading, so :meth:`EpisodeMetrics.add_pose` scored the position only)."""
    heading = means["heading_rmse"] if "heading_rmse" in means else None
    nees_known = np.isfinite(means["nees"].to_numpy(dtype=float)).any()
    if nees_known and heading is not None and not np.isfinite(heading.to_numpy(dtype=float)).any():
        return 2
    return NEES_DOF


def markdown(grid: Grid, summary, timing: bool = True) -> str:
    """One table per env and sweep value: mean [95 % CI] per metric, ranked by ``grid.rank_by``."""
    lines = ["# slam-gym leaderboard", ""]
    if grid.rank_by == "nees":
        better = (f"closest to {NEES_DOF}, its degrees of freedom, is best: |ln(nees / {NEES_DOF})| ascending; "
                  "2 degrees of freedom where the truth has no heading")
    else:
        better = f"{'lower' if LOWER_IS_BETTER[grid.rank_by] else 'higher'} is better"
    lines.append(f"Mean over seeds with a 95 % bootstrap interval; ranked by `{grid.rank_by}` ({better}). "
                 "`oracle` is fed ground truth: a reference, not a competitor.")
    lines.append("")
    metrics = [m for m in METRIC_COLUMNS if timing or m != "ms_per_step"]
    for (env_id, env_params), g in summary.groupby(["env_id", "env_params"], sort=False):
        lines.append(f"## {env_id}")
        params = json.loads(env_params)
        if params:
            lines.append("")
            lines.append("parameters: " + ", ".join(f"`{k}={v}`" for k, v in params.items()))
        lines.append("")
        table = g.pivot_table(index="agent", columns="metric", values=["mean", "ci_low", "ci_high"], sort=False,
                              dropna=False)
        means = table["mean"]
        key = means[grid.rank_by] if grid.rank_by in means else means.iloc[:, 0]
        if grid.rank_by == "nees" and "nees" in means:
            dof = _nees_dof(means)
            if dof != NEES_DOF:
                lines.append(f"`nees` has {dof} degrees of freedom here (the truth has no heading): closest to "
                             f"{dof} is best.")
                lines.append("")
            with np.errstate(divide="ignore", invalid="ignore"):
                key = np.abs(np.log(key.astype(float) / dof))  # a NaN NEES stays NaN and ranks last
            order = key.sort_values(ascending=True, na_position="last").index
        else:
            order = key.sort_values(ascending=bool(LOWER_IS_BETTER[grid.rank_by]), na_position="last").index
        eps = g.groupby("agent")["episodes"].max()
        errs = g.groupby("agent")["errors"].max()
        lines.append("| rank | agent | episodes | " + " | ".join(metrics) + " |")
        lines.append("|---|---|---|" + "---|" * len(metrics))
        for rank, agent in enumerate(order, start=1):
            cells = []
            for m in metrics:
                mean = table["mean"].get(m, {}).get(agent, float("nan"))
                lo = table["ci_low"].get(m, {}).get(agent, float("nan"))
                hi = table["ci_high"].get(m, {}).get(agent, float("nan"))
                cells.append(f"{_fmt(mean)} [{_fmt(lo)}, {_fmt(hi)}]" if np.isfinite(mean) else "-")
            note = f" ({int(errs[agent])} failed)" if errs[agent] else ""
            lines.append(f"| {rank} | {agent} | {int(eps[agent])}{note} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plots(grid: Grid, summary, out: Path) -> list[Path]:
    """PNG per (env, swept parameter, metric): the metric against the parameter, one line per agent."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    written = []
    for env_id, names in grid.sweeps.items():
        s = summary[summary["env_id"] == env_id]
        if s.empty:
            continue
        for name in names:
            vals = s["env_params"].map(lambda p: json.loads(p).get(name))
            for metric in ("missed_assoc_pct", "pos_rmse", "ms_per_step"):
                sm = s[(s["metric"] == metric) & vals.notna()].assign(x=vals)
                if sm.empty:
                    continue
                fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
                colours = plt.get_cmap("tab20").colors
                for k, (agent, g) in enumerate(sm.groupby("agent", sort=False)):
                    g = g.sort_values("x")
                    ax.errorbar(g["x"], g["mean"], yerr=[g["mean"] - g["ci_low"], g["ci_high"] - g["mean"]],
                                marker="osD^v<>ph*"[k % 10], capsize=3, label=agent, color=colours[k % 20])
                if metric != "missed_assoc_pct" or sm["mean"].max() > 10 * max(sm["mean"].median(), 1e-9):
                    ax.set_yscale("log")  # agents differ by orders of magnitude (time, a diverging filter)
                ax.set_xlabel(name)
                ax.set_ylabel(metric)
                ax.set_title(env_id, fontsize=9)
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7)
                fig.tight_layout()
                path = out / f"{env_id.split('/')[-1]}_{name}_{metric}.png"
                fig.savefig(path)
                plt.close(fig)
                written.append(path)
    return written


def write_tables(grid: Grid, rows: list[dict], out: Path) -> dict:
    long, summary = summarise(grid, rows)
    long.to_csv(out / "results.csv", index=False)
    try:
        import pandas as pd

        wide = pd.DataFrame([{k: (canonical_json(v) if isinstance(v, dict) else v) for k, v in r.items()} for r in rows])
        wide.to_parquet(out / "results.parquet", index=False)
    except ImportError:
        pass
    md = markdown(grid, summary)
    (out / "leaderboard.md").write_text(md + "\n")
    pngs = plots(grid, summary, out)
    return {"markdown": md, "summary": summary, "long": long, "plots": pngs}
