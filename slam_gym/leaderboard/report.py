"""The leaderboard's report: per-block statistics, the paired ranking, the Markdown and HTML tables, the plots.

A *block* is one table: an env id with one set of env parameters (one sweep value). All agents of a block play the
same seeds, so they are compared seed by seed (the ranking rule, :func:`rank_block`; docs/leaderboard.md explains
how to read it).
"""

from __future__ import annotations

import base64
import html
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..evaluation import canonical_json
from .grid import REPORT_COLUMNS, Grid

__all__ = ["LOWER_IS_BETTER", "NEES_DOF", "MIN_PAIRED_SEEDS", "ORACLE", "REPORT_COLUMNS", "bootstrap_ci",
           "paired_difference", "rank_block", "rows_in_grid_order", "summarise", "markdown", "html_report", "plots",
           "write_tables"]

LOWER_IS_BETTER = {"assoc_tpr": False, "assoc_tnr": False, "missed_assoc_pct": True, "pos_rmse": True,
                   "heading_rmse": True, "gospa": True, "nees": None, "ms_per_step": True, "wrong_assoc_pct": True,
                   "unassoc_pct": True, "gospa_observed": True, "missed_above_oracle": True}
#: degrees of freedom of the ``nees`` column (the mean pose NEES: x, y, heading); 2 where the truth has no heading
#: (VictoriaPark's GPS), which shows as a NaN ``heading_rmse``. ``nees`` ranks by closeness, |ln(nees / dof)|.
NEES_DOF = 3
#: the fewest seeds two agents must share for the paired interval to separate them: a percentile bootstrap of fewer
#: seeds is far too narrow (with 3 seeds, two agents that do not differ "separate" one time in four)
MIN_PAIRED_SEEDS = 5
#: the agent whose ``missed_assoc_pct`` on the same seed is subtracted in ``missed_above_oracle``
ORACLE = "oracle"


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


def paired_difference(a: dict, b: dict, n_boot: int = 1000, level: float = 0.95,
                      seed: int = 0) -> tuple[float, float, float, int]:
    """Mean of ``a[s] - b[s]`` over the seeds ``s`` where both are finite, with a paired bootstrap interval.

    The paired bootstrap resamples seeds, each with both agents' values, which is the bootstrap of the per-seed
    differences: :func:`bootstrap_ci` of them (the same fixed-seed generator, so tables are reproducible).

    Parameters
    ----------
    a, b : seed -> value of two agents in one block
    n_boot, level, seed : as :func:`bootstrap_ci`

    Returns
    -------
    (mean difference, interval low, interval high, number of shared seeds); NaNs and 0 without a shared seed.
    """
    shared = [s for s in a if s in b and math.isfinite(a[s]) and math.isfinite(b[s])]
    if not shared:
        return (float("nan"), float("nan"), float("nan"), 0)
    d = np.array([a[s] - b[s] for s in sorted(shared)], dtype=float)
    lo, hi = bootstrap_ci(d, n_boot, level, seed)
    return (float(d.mean()), lo, hi, len(shared))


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


def _value(r: dict, m: str) -> float:
    v = r.get(m)
    return float("nan") if v is None else float(v)


def summarise(grid: Grid, rows: list[dict]):
    """(long DataFrame, summary DataFrame): the tidy table and per (env, sweep value, agent, column) statistics.

    The columns are :data:`REPORT_COLUMNS`; a record without one (an older record) has NaN there, and a record
    without ``reference`` counts as not a reference. ``missed_above_oracle`` is the record's ``missed_assoc_pct``
    minus that of :data:`ORACLE` on the same env, env parameters and seed (NaN where the block has no oracle).

    The summary has, per row: ``mean``, ``ci_low``, ``ci_high`` (95 % bootstrap interval of the mean), ``iqm``,
    ``episodes``, ``errors``, ``reference`` (the agent is fed truth) and ``seeds`` (a dict seed -> value, which the
    paired ranking, :func:`rank_block`, reads).
    """
    import pandas as pd

    id_cols = ["env_id", "env_params", "agent", "agent_params", "seed", "reference"]
    oracle_missed = {(r["env_id"], canonical_json(r.get("env_params", {})), r["seed"]): _value(r, "missed_assoc_pct")
                     for r in rows if r["agent"] == ORACLE}
    records = []
    for r in rows:
        params = canonical_json(r.get("env_params", {}))
        floor = oracle_missed.get((r["env_id"], params, r["seed"]), float("nan"))
        table_params, unit = pooled_unit(grid, r)
        base = {"env_id": r["env_id"], "env_params": table_params, "agent": r["agent"],
                "agent_params": canonical_json(r.get("agent_params", {})), "seed": unit,
                "reference": bool(r.get("reference", False))}
        for m in REPORT_COLUMNS:
            v = _value(r, "missed_assoc_pct") - floor if m == "missed_above_oracle" else _value(r, m)
            records.append({**base, "metric": m, "value": v, "error": r.get("error")})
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
                        "errors": int(g["error"].notna().sum()), "reference": bool(g["reference"].any()),
                        "seeds": dict(zip(g["seed"].tolist(), vals.tolist()))})
    return long, pd.DataFrame(summary)


def pooled_unit(grid: Grid, row: dict) -> tuple[str, int | str]:
    """(the canonical env parameters of the record's table, its paired unit): the seed, or, where the grid pools a
    swept parameter of the env (``Grid.pair_over``), the parameters without it and ``"name=value seed s"``."""
    params = dict(row.get("env_params", {}))
    name = grid.pair_over.get(row["env_id"])
    if name is None or name not in params:
        return canonical_json(params), int(row["seed"])
    value = params.pop(name)
    return canonical_json(params), f"{name}={value} seed {int(row['seed'])}"


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    a = abs(v)
    return f"{v:.3g}" if a < 1000 else f"{v:.0f}"


def _fmt_signed(v: float) -> str:
    s = _fmt(v)
    return s if s == "-" or s.startswith("-") or v == 0 else "+" + s


def _block_nees_dof(g) -> int:
    """Degrees of freedom of a block's ``nees``: 3 (x, y, heading), or 2 where no agent has a heading error (the
    truth has no heading, so :meth:`EpisodeMetrics.add_pose` scored the position only)."""
    means = {m: g.loc[g["metric"] == m, "mean"].to_numpy(dtype=float) for m in ("heading_rmse", "nees")}
    if np.isfinite(means["nees"]).any() and means["heading_rmse"].size \
            and not np.isfinite(means["heading_rmse"]).any():
        return 2
    return NEES_DOF


def _rank_key(metric: str, v: float, dof: int) -> float:
    """A value on the ranked scale, where lower is better: the value, its negative, or |ln(nees / dof)|."""
    if not math.isfinite(v):
        return float("nan")
    if metric == "nees":
        return abs(math.log(v / dof)) if v > 0 else float("nan")
    return v if LOWER_IS_BETTER[metric] else -v


def _same_for_all(per_agent: dict[str, dict]) -> bool:
    """True where at least two agents have values and, on every seed, all agents' finite values are equal."""
    with_values = [s for s in per_agent.values() if any(math.isfinite(v) for v in s.values())]
    if len(with_values) < 2:
        return False
    seeds = set().union(*with_values)
    for s in seeds:
        vals = [a[s] for a in with_values if s in a and math.isfinite(a[s])]
        if vals and max(vals) - min(vals) > 1e-9 * max(1.0, max(abs(v) for v in vals)):
            return False
    return True


@dataclass
class BlockRanking:
    """The paired ranking of one block on one column (see :func:`rank_block`)."""

    metric: str
    best: str | None  #: the non-reference agent with the best mean on the ranked scale
    constant: bool  #: the column is the same for all agents: flagged, not ranked
    rank: dict = field(default_factory=dict)  #: agent -> rank (int), for the ranked agents only
    label: dict = field(default_factory=dict)  #: agent -> "1", "=2", "ref" or "-"
    delta: dict = field(default_factory=dict)  #: agent -> (mean, low, high, shared seeds) of agent - best
    left_out: dict = field(default_factory=dict)  #: agent -> the block's seeds it has no value on
    order: list = field(default_factory=list)  #: the agents in table order
    scale: str = ""  #: what the differences are of ("" for the column itself)


def rank_block(g, metric: str) -> BlockRanking:
    """The paired ranking of one block's agents on ``metric``.

    Every agent's per-seed values are put on a scale where lower is better (the value; its negative where higher is
    better; |ln(nees / dof)| for ``nees``). The *best* is the agent, not a reference, with the lowest mean there. An
    agent's *delta* is its paired difference to the best (:func:`paired_difference`, in the column's own units, or
    in |ln(nees / dof)| for ``nees``). Agent b is *better* than agent a where they share at least
    :data:`MIN_PAIRED_SEEDS` seeds and the paired 95 % interval of a - b on the ranked scale lies above 0. An agent's
    rank is 1 + the number of agents better than it; agents with the same rank are ties ("=2"). Reference agents
    (fed truth) are shown with their delta but not ranked ("ref") and are never the best; an agent without a value
    is not ranked ("-"). Where the column is the same for all agents (``constant``) there is no best, no delta and
    no rank.

    Parameters
    ----------
    g : the summary rows (:func:`summarise`) of one block
    metric : the ranked column
    """
    sub = g[g["metric"] == metric]
    agents = sub["agent"].tolist()
    reference = dict(zip(agents, sub["reference"].astype(bool).tolist()))
    values = dict(zip(agents, sub["seeds"].tolist()))
    dof = _block_nees_dof(g) if metric == "nees" else NEES_DOF
    keys = {a: {s: _rank_key(metric, v, dof) for s, v in values[a].items()} for a in agents}
    mean_key = {}
    for a in agents:
        finite = [k for k in keys[a].values() if math.isfinite(k)]
        mean_key[a] = float(np.mean(finite)) if finite else float("nan")
    out = BlockRanking(metric, None, _same_for_all(values),
                       scale=f"|ln(nees / {dof})|" if metric == "nees" else "")
    competitors = [a for a in agents if not reference[a] and math.isfinite(mean_key[a])]
    if competitors and not out.constant:
        out.best = min(competitors, key=lambda a: mean_key[a])  # the first of equal means, in grid order
    all_seeds = sorted(set().union(*(values[a].keys() for a in agents))) if agents else []
    for a in agents:
        out.left_out[a] = [s for s in all_seeds if not math.isfinite(values[a].get(s, float("nan")))]
    sign = 1.0 if metric == "nees" or LOWER_IS_BETTER[metric] else -1.0  # back from the ranked scale
    for a in agents:
        if out.best is None or a == out.best:
            continue
        mean, lo, hi, n = paired_difference(keys[a], keys[out.best])
        lo, hi = (lo, hi) if sign > 0 else (-hi, -lo)
        out.delta[a] = (sign * mean, lo, hi, n)
    ranked = [] if out.constant else competitors
    for a in ranked:
        better = 0
        for b in ranked:
            if b == a:
                continue
            _, lo, _, n = paired_difference(keys[a], keys[b])
            better += int(n >= MIN_PAIRED_SEEDS and lo > 0)
        out.rank[a] = 1 + better
    counts: dict[int, int] = {}
    for r in out.rank.values():
        counts[r] = counts.get(r, 0) + 1
    for a in agents:
        if reference[a]:
            out.label[a] = "ref"
        elif a in out.rank:
            r = out.rank[a]
            out.label[a] = f"={r}" if counts[r] > 1 else str(r)
        else:
            out.label[a] = "-"
    inf = float("inf")

    def order_key(a):  # references first (the floor), then by rank, then by the mean; no value last
        m = mean_key[a] if math.isfinite(mean_key[a]) else inf
        return (0 if reference[a] and m < inf else 1, out.rank.get(a, inf) if m < inf else inf, m)

    out.order = sorted(agents, key=order_key)
    return out


@dataclass
class _Table:
    """One block's table, as both the Markdown and the HTML render it: cells are (text, sort key)."""

    env_id: str
    params: dict
    header: list
    rows: list
    notes: list
    constant: list


def _better_text(grid: Grid) -> str:
    if grid.rank_by == "nees":
        return (f"closest to {NEES_DOF}, its degrees of freedom, is best: |ln(nees / {NEES_DOF})| ascending; "
                "2 degrees of freedom where the truth has no heading")
    return f"{'lower' if LOWER_IS_BETTER[grid.rank_by] else 'higher'} is better"


def _intro(grid: Grid) -> str:
    also = "".join(f", then `{m}`" for m in grid.ranked[1:])
    return (f"Mean over seeds with a 95 % bootstrap interval; ranked by `{grid.rank_by}` ({_better_text(grid)}){also}. "
            "All agents of a table play the same seeds. Δ is an agent's mean paired difference to the table's best "
            "agent over the seeds they share, with a paired bootstrap 95 % interval; rank = 1 + the number of agents "
            f"better by a paired interval that excludes 0 (at least {MIN_PAIRED_SEEDS} shared seeds), and `=k` is a "
            "tie. `ref`: fed ground truth (`oracle`, `oracle-rbpf`), a reference shown but not ranked. "
            "`missed_above_oracle`: `missed_assoc_pct` minus the oracle's on the same seed. "
            "The ranking rule: docs/leaderboard.md.")


def _tables(grid: Grid, summary, timing: bool = True) -> list[_Table]:
    """The blocks' tables, in grid order."""
    metrics = [m for m in REPORT_COLUMNS if timing or m != "ms_per_step"]
    tables = []
    for (env_id, env_params), g in summary.groupby(["env_id", "env_params"], sort=False):
        rankings = [rank_block(g, m) for m in grid.ranked]
        first = rankings[0]
        notes = []
        if grid.rank_by == "nees" and _block_nees_dof(g) != NEES_DOF:
            notes.append(f"`nees` has {_block_nees_dof(g)} degrees of freedom here (the truth has no heading): "
                         f"closest to {_block_nees_dof(g)} is best.")
        by_agent = {(a, m): row for a, m, row in zip(g["agent"], g["metric"], g.itertuples(index=False))}
        eps = g.groupby("agent", sort=False)["episodes"].max()
        errs = g.groupby("agent", sort=False)["errors"].max()
        constant = [m for m in metrics if _same_for_all(dict(zip(g.loc[g["metric"] == m, "agent"],
                                                                  g.loc[g["metric"] == m, "seeds"])))]
        header = ["rank", "agent", "episodes"]
        for k, rk in enumerate(rankings):
            if k:
                header.append(f"rank ({rk.metric})")
            header.append(f"Δ {rk.metric}" + (f" in {rk.scale}" if rk.scale else ""))
        header += metrics
        rows = []
        for agent in first.order:
            note = f" ({int(errs[agent])} failed)" if errs[agent] else ""
            cells = []
            for k, rk in enumerate(rankings):
                label = rk.label.get(agent, "-")
                num = {"ref": 0.0, "-": float("nan")}.get(label, rk.rank.get(agent, float("nan")))
                if k:
                    cells.append((label, num))
                else:
                    cells = [(label, num), (agent, agent), (f"{int(eps[agent])}{note}", float(eps[agent]))]
                if agent == rk.best:
                    cells.append(("best", 0.0))
                elif agent in rk.delta and math.isfinite(rk.delta[agent][0]):
                    mean, lo, hi, n = rk.delta[agent]
                    every = max(len(v) for v in g.loc[g["metric"] == rk.metric, "seeds"])
                    seeds = f" ({n} seeds)" if n < every else ""
                    cells.append((f"{_fmt_signed(mean)} [{_fmt(lo)}, {_fmt(hi)}]{seeds}", mean))
                else:
                    cells.append(("-", float("nan")))
            for m in metrics:
                r = by_agent.get((agent, m))
                if r is None or not np.isfinite(r.mean):
                    cells.append(("-", float("nan")))
                else:
                    cells.append((f"{_fmt(r.mean)} [{_fmt(r.ci_low)}, {_fmt(r.ci_high)}]", float(r.mean)))
            rows.append(cells)
        for rk in rankings:
            if rk.constant:
                notes.append(f"`{rk.metric}` is the same for all agents: not ranked.")
            for agent in first.order:
                missing = rk.left_out.get(agent, [])
                if missing and rk.label.get(agent) != "-":
                    notes.append(f"`{agent}` has no `{rk.metric}` on seed{'s' if len(missing) > 1 else ''} "
                                 f"{', '.join(map(str, missing))} (a failed episode, or nothing to score): left "
                                 "out of its pairs.")
        if constant:
            notes.append("Same for all agents (flagged, not ranked): " + ", ".join(f"`{m}`" for m in constant) + ".")
        if env_id in grid.pair_over:
            units = sorted(set().union(*g["seeds"].tolist()), key=str)
            notes.append(f"Pooled over `{grid.pair_over[env_id]}`: the pairs are its values and seeds "
                         f"({', '.join(map(str, units))}).")
        tables.append(_Table(env_id, json.loads(env_params), header, rows, notes, constant))
    return tables


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")  # a pipe inside a cell (|ln(nees / 3)|) would end it


def markdown(grid: Grid, summary, timing: bool = True) -> str:
    """One table per env and sweep value: the paired ranking on ``grid.ranked`` and mean [95 % CI] per column."""
    lines = ["# slam-gym leaderboard", "", _intro(grid), ""]
    for t in _tables(grid, summary, timing):
        lines.append(f"## {t.env_id}")
        if t.params:
            lines.append("")
            lines.append("parameters: " + ", ".join(f"`{k}={v}`" for k, v in t.params.items()))
        lines.append("")
        head = [h + (" (same for all agents)" if h in t.constant else "") for h in t.header]
        lines.append("| " + " | ".join(_md_cell(h) for h in head) + " |")
        lines.append("|" + "---|" * len(head))
        for cells in t.rows:
            lines.append("| " + " | ".join(_md_cell(text) for text, _ in cells) + " |")
        lines.append("")
        for n in t.notes:
            lines.append(f"- {n}")
        if t.notes:
            lines.append("")
    return "\n".join(lines)


_SCRIPT = """
// click a column header to sort its table by it (numbers by the mean, text by name); click again to reverse
document.querySelectorAll("table.board").forEach(function (table) {
  table.querySelectorAll("thead th").forEach(function (th, col) {
    th.addEventListener("click", function () {
      var ascending = th.getAttribute("aria-sort") !== "ascending";
      table.querySelectorAll("thead th").forEach(function (other) { other.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      function key(row) {
        var cell = row.cells[col];
        var k = cell.getAttribute("data-sort");
        return k === null || k === "" ? null : (cell.hasAttribute("data-text") ? k : parseFloat(k));
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === null || y === null) { return (x === null) - (y === null); }  // no value: last either way
        var c = typeof x === "string" ? x.localeCompare(y) : x - y;
        return ascending ? c : -c;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
table.board { border-collapse: collapse; font-size: 12px; margin-bottom: 0.5em; }
table.board th, table.board td { border: 1px solid #ccc; padding: 2px 6px; white-space: nowrap; }
table.board th { background: #f0f0f0; cursor: pointer; user-select: none; }
table.board th[aria-sort="ascending"]::after { content: " \\25B2"; }
table.board th[aria-sort="descending"]::after { content: " \\25BC"; }
table.board th.constant { color: #888; font-style: italic; }
table.board tr.reference td { color: #666; background: #fafafa; }
td.rank { font-weight: bold; text-align: center; }
.params code { background: #f4f4f4; padding: 0 3px; }
img.plot { max-width: 600px; margin: 0.5em 1em 0.5em 0; }
"""


def _sort_attr(key) -> str:
    """The ``data-sort`` attribute of a cell: its text (``data-text`` marks it), its number, or empty (no value: the
    script puts it last)."""
    if isinstance(key, str):
        return f' data-sort="{html.escape(key)}" data-text=""'
    key = float(key)
    return f' data-sort="{key!r}"' if math.isfinite(key) else ' data-sort=""'


def html_report(grid: Grid, summary, plot_files=(), timing: bool = True) -> str:
    """The leaderboard as one self-contained HTML page: the same tables as :func:`markdown` (sortable by any column:
    click its header), one section per env and sweep value, and the plots embedded as PNG data."""
    tables = _tables(grid, summary, timing)
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           '<link rel="icon" href="data:,">',  # no favicon request (nothing outside the file)
           "<title>slam-gym leaderboard</title>", f"<style>{_STYLE}</style></head><body>",
           "<h1>slam-gym leaderboard</h1>", f"<p>{_inline_code(_intro(grid))}</p>"]
    by_env: dict[str, list[Path]] = {}
    for p in plot_files:
        by_env.setdefault(Path(p).name.split("_")[0], []).append(Path(p))
    last_of_env = {t.env_id: k for k, t in enumerate(tables)}
    for k, t in enumerate(tables):
        title = t.env_id + ("" if not t.params else " · " + ", ".join(f"{a}={v}" for a, v in t.params.items()))
        out.append(f'<section class="block" id="{_anchor(t)}"><h2>{html.escape(title)}</h2>')
        if t.params:
            out.append('<p class="params">parameters: '
                       + ", ".join(f"<code>{html.escape(f'{a}={v}')}</code>" for a, v in t.params.items()) + "</p>")
        out.append('<table class="board"><thead><tr>')
        for h in t.header:
            cls = ' class="constant" title="same for all agents: not ranked"' if h in t.constant else ""
            label = h + (" (same for all agents)" if h in t.constant else "")
            out.append(f"<th{cls}>{html.escape(label)}</th>")
        out.append("</tr></thead><tbody>")
        for cells in t.rows:
            out.append('<tr class="reference">' if cells[0][0] == "ref" else "<tr>")
            for j, (text, key) in enumerate(cells):
                cls = ' class="rank"' if t.header[j].startswith("rank") else ""
                out.append(f"<td{cls}{_sort_attr(key)}>{html.escape(text)}</td>")
            out.append("</tr>")
        out.append("</tbody></table>")
        if t.notes:
            out.append("<ul>" + "".join(f"<li>{_inline_code(n)}</li>" for n in t.notes) + "</ul>")
        if last_of_env[t.env_id] == k:
            for p in by_env.get(t.env_id.split("/")[-1], []):
                data = base64.b64encode(p.read_bytes()).decode()
                out.append(f'<img class="plot" alt="{html.escape(p.stem)}" src="data:image/png;base64,{data}">')
        out.append("</section>")
    out.append(f"<script>{_SCRIPT}</script></body></html>")
    return "\n".join(out) + "\n"


def _anchor(t: _Table) -> str:
    """A section's id: the env's short name and its parameters, e.g. ``MdaDense-v0-clutter_density-0.1``."""
    parts = [t.env_id.split("/")[-1]] + [f"{k}-{v}" for k, v in t.params.items()]
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in "-".join(parts))


def _inline_code(text: str) -> str:
    """Markdown's `code` spans as HTML <code>, the rest escaped."""
    parts = text.split("`")
    return "".join(html.escape(p) if k % 2 == 0 else f"<code>{html.escape(p)}</code>" for k, p in enumerate(parts))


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
            if grid.pair_over.get(env_id) == name:  # pooled into one table: no axis to plot against
                continue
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
    """Write ``results.csv``, ``results.parquet`` (with pyarrow), ``leaderboard.md``, the plots and
    ``leaderboard.html`` into ``out``; return the Markdown, the HTML, the summary, the long table and the plots."""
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
    page = html_report(grid, summary, pngs)
    (out / "leaderboard.html").write_text(page)
    return {"markdown": md, "html": page, "summary": summary, "long": long, "plots": pngs}
