"""Tables I and II and a Fig. 2-like plot of the PHD-SLAM 3.0 paper on SlamGym/PhdSynthetic-v0.

Kaltiokallio et al., "A Multihypotheses Importance Density for SLAM in Cluttered Scenarios", IEEE T-RO 40, 2024:
Table I (positioning and mapping accuracy without resampling), Table II (performance summary with resampling),
Fig. 2 (metrics against time for one run). Run ``i`` uses seed ``i`` (1, 2, ...) for the env and the agent; every
agent plays the env through :func:`slam_gym.evaluation.run_episode` like any other (its own estimate scored, its
decisions applied by the env's back-end). With N = 1 resampling never happens, so N = 1 is run once and reported in
both tables.

``--backend-decisions clutter`` hands the env's EKF back-end CLUTTER for every measurement instead of the agent's
decisions. Nothing in the tables changes (they score the agent's own estimate and its own associations, and the
env's frames do not depend on the decisions; the agent's figures are bit-identical in both modes), but the back-end
stays at dead reckoning instead of carrying a growing map, which saves most of the run time; only the ``backend_*``
and ``env_assoc_*`` columns of ``runs.csv`` lose their meaning.

Figures, per configuration (filter, N, resampling) over its runs, as in ``specs/phd-slam-3.md``:

- ``pos_rmse`` [m], ``heading_rmse`` [deg]: root of the mean over runs and steps of the squared error of the agent's
  own estimate (heading error wrapped to (-pi, pi]); ``*_std``: standard deviation over runs of the per-run RMSE;
- ``gospa`` [m]: final-map GOSPA (all 160 landmarks, c = 20 m, p = 2, alpha = 2), mean and std over runs;
- ``tpr``, ``tnr``: the data association of the hypothesis each step's heaviest particle used (the agent's
  ``last_output["association"]``), pooled over steps and runs, read literally from the paper ("assigning
  measurements to correct landmarks", "assigning measurements to clutter"): ``tpr`` = landmark measurements
  assigned to a component of their own landmark / all landmark measurements; ``tnr`` = clutter measurements
  assigned to no component / all clutter measurements. A component belongs to the landmark whose measurement
  started it (component ids are traced through ``born_ids`` / ``born_from`` to the origin of that measurement, from
  the env's truth; merged components keep the leader's id). Two other readings, in ``runs.csv`` and the CSV
  tables: ``tpr_env`` also counts as correct a landmark measurement left unassigned while the particle holds no
  component of that landmark (its first sighting, which starts one; the ``assoc_tpr`` rule of
  :mod:`slam_gym.metrics`), and ``tnr_lm`` counts a clutter measurement as correct unless it is assigned to a
  component of a true landmark (assignments to components born from clutter are not errors). Not for the oracle
  (its associations are the truth);
- ``ess_pct``: mean over steps of ESS / N [%]; ``resampled_pct``: steps that resampled [%];
- ``ms_per_step``: the agent's whole step (filter, estimate, resampling, the mapping to env decisions), mean over
  runs (single-threaded BLAS, on whatever else the machine is running; CPU ms in ``cpu_ms_per_step``);
- ``wall_s``: wall time of a whole run (env and back-end included).

Output in ``--out``: ``runs.csv`` (one row per run; a rerun resumes from it, skipping runs already there),
``table_I.csv``, ``table_II.csv`` and ``tables.md`` (with the paper's figures beside ours), ``fig2.png`` and
``fig2_trace_<filter>.csv`` (position and heading error, GOSPA against the landmarks seen so far, and mixture
components, per step of run ``--plot-seed`` with N = 1; each written as soon as its run ends; ``--fig2-only`` runs
just those runs, for the filters of the plan, without adding them to ``runs.csv``).
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from . import Entry
from .common import ints_arg, parse_kv, pool_map, positive_int, pyplot, save_figure, write_csv, write_markdown

__all__ = ["ENTRY", "run", "run_one", "TimedAgent", "default_plan", "parse_plan", "summarise", "write_tables",
           "plot_fig2",
           "PAPER_TABLE_I", "PAPER_TABLE_II", "PAPER_DA", "RUN_FIELDS"]

#: the paper's Table II (with resampling): (filter, N) -> pos [m], heading [deg], GOSPA [m], ESS %, resampled %, ms
PAPER_TABLE_II = {
    ("phd1", 1): (254.21, 30.62, 229.48, None, 0.00, 0.07),
    ("phd2b", 1): (29.69, 3.49, 189.41, None, 0.00, 0.26),
    ("phd3", 1): (3.45, 0.42, 46.84, None, 0.00, 0.14),
    ("oracle-rbpf", 1): (2.59, 0.33, 29.36, None, 0.00, None),
    ("phd1", 10): (21.51, 2.62, 169.62, 13.65, 99.92, 0.59),
    ("phd2b", 10): (3.61, 0.43, 41.97, 52.14, 7.43, 2.28),
    ("phd3", 10): (2.66, 0.34, 38.27, 49.34, 5.14, 1.17),
    ("oracle-rbpf", 10): (2.18, 0.29, 24.41, 47.72, 2.43, None),
    ("phd1", 100): (3.09, 0.36, 39.50, 5.25, 99.95, 5.45),
    ("phd2b", 100): (2.31, 0.30, 32.44, 50.94, 11.59, 22.16),
    ("phd3", 100): (2.18, 0.29, 32.12, 49.21, 9.42, 10.94),
    ("oracle-rbpf", 100): (2.17, 0.29, 23.52, 46.66, 5.26, None),
}
#: the paper's Table I (without resampling): (filter, N) -> pos [m], map GOSPA [m]
PAPER_TABLE_I = {
    ("phd1", 1): (254.2, 229.5), ("phd1", 10): (258.7, 230.1), ("phd1", 100): (237.8, 230.4),
    ("phd2b", 1): (29.7, 189.4), ("phd2b", 10): (26.7, 185.9), ("phd2b", 100): (23.3, 175.3),
    ("phd3", 1): (3.5, 46.8), ("phd3", 10): (2.4, 38.7), ("phd3", 100): (2.5, 38.4),
}
#: the paper's association figures (Sec. VI-A1): filter -> TPR, TNR
PAPER_DA = {"phd2b": (0.9223, 0.9980), "phd3": (0.9829, 0.9984)}

ENV_ID = "SlamGym/PhdSynthetic-v0"
RUN_FIELDS = [
    "filter", "particles", "resample", "seed", "steps", "pos_ms", "heading_ms", "pos_rmse", "heading_rmse_deg",
    "gospa", "map_size", "tp", "tp_first", "tp_total", "tn", "tn_lm", "tn_total", "ess_pct", "resampled_pct",
    "n_components",
    "ms_per_step", "cpu_ms_per_step", "wall_s", "cpu_s", "backend_decisions", "backend_pos_rmse", "env_assoc_tpr",
    "env_assoc_tnr",
]
TRACE_EVERY = 10  # steps between the GOSPA points of the Fig. 2 trace
FILTERS = ("phd1", "phd2b", "phd3", "oracle-rbpf")


# ---------------------------------------------------------------------------------------------------------------
# One run (in a worker process).


class TimedAgent:
    """Forwards to an agent for :func:`~slam_gym.evaluation.run_episode`, adding up the CPU time of its ``act``;
    with ``clutter`` the env's back-end is handed CLUTTER for every measurement instead of the agent's decisions."""

    def __init__(self, agent, clutter: bool):
        self.agent = agent
        self.name = agent.name
        self.uses_truth = bool(getattr(agent, "uses_truth", False))
        self.clutter = clutter
        self.cpu_s = 0.0

    def reset(self, seed: int | None = None) -> None:
        self.agent.reset(seed=seed)
        self.cpu_s = 0.0

    def act(self, problem, truth=None) -> np.ndarray:
        from ..problem import CLUTTER

        c0 = time.process_time()
        decisions = self.agent.act(problem, truth=truth) if self.uses_truth else self.agent.act(problem)
        self.cpu_s += time.process_time() - c0
        return np.full(problem.n_measurements, CLUTTER) if self.clutter else decisions

    def estimate(self):
        return self.agent.estimate()

    def stats(self) -> dict:
        return self.agent.stats()


def run_one(job: dict) -> tuple[dict, list | None]:
    """Play one seeded episode; return its row of RUN_FIELDS and, if ``job["trace"]``, the per-step trace."""
    import gymnasium as gym

    from .. import registry
    from ..evaluation import run_episode
    from ..metrics import gospa
    from ..models import wrap_angle

    name, N, resample, seed, steps = job["filter"], job["particles"], job["resample"], job["seed"], job["steps"]
    registry.install_runtime_entries(job.get("runtime_agents", {}))
    env = gym.make(ENV_ID, episode_steps=steps)
    base = env.unwrapped
    agent = registry.make(name, n_particles=N, resample=resample, **job.get("agent_kwargs", {}))
    played = TimedAgent(agent, clutter=job.get("backend", "agent") != "agent")
    uses_truth = played.uses_truth
    sc = base.scenario

    comp_truth: dict[int, int] = {}  # component id -> origin of the measurement it was born from
    acc = dict(tp=0, tp_first=0, tp_total=0, tn=0, tn_lm=0, tn_total=0)
    pos_sq, head_sq = [], []
    trace = [] if job.get("trace") else None
    seen = {}  # "prev_origin": origins of the last frame's measurements; "in_view": landmarks in view so far

    def on_step(rec) -> None:
        problem, (origin, _) = rec.problem, rec.truth
        out = agent.last_output
        pose, landmarks = agent.estimate()
        true_pose = base.true_path[rec.step]  # the true pose of the frame the agent just decided
        e_pos = float(np.hypot(*(pose[:2] - true_pose[:2])))
        e_head = float(wrap_angle(pose[2] - true_pose[2]))
        pos_sq.append(e_pos**2)
        head_sq.append(e_head**2)
        if not uses_truth:
            # association accuracy of the hypothesis the heaviest particle used (module docstring)
            born = out["born_ids"]
            if born.size:
                comp_truth.update(zip(born.tolist(), seen["prev_origin"][out["born_from"]].tolist()))
            cur = np.flatnonzero(problem.z_frame == problem.frame)
            o = origin[cur]
            a = out["association"]
            a_truth = np.array([comp_truth.get(int(c), -99) if c >= 0 else -99 for c in a], dtype=np.int64)
            held = {comp_truth.get(int(c), -99) for c in out["component_ids"].tolist()}
            lm = o >= 0
            first = np.array([int(t) not in held for t in o], dtype=bool)
            acc["tp"] += int(np.sum(lm & (a >= 0) & (a_truth == o)))
            acc["tp_first"] += int(np.sum(lm & (a < 0) & first))
            acc["tp_total"] += int(lm.sum())
            acc["tn"] += int(np.sum(~lm & (a < 0)))
            acc["tn_lm"] += int(np.sum(~lm & ((a < 0) | (a_truth < 0))))  # -99 (unknown) counts as not a landmark
            acc["tn_total"] += int((~lm).sum())
            seen["prev_origin"] = o
        if trace is not None:
            world = base.source.landmarks
            in_view = seen.setdefault("in_view", np.zeros(world.shape[0], dtype=bool))
            rel = world - true_pose[:2]
            b = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - true_pose[2])
            in_view |= (np.hypot(rel[:, 0], rel[:, 1]) <= sc.max_range) & (np.abs(b) <= sc.half_fov)
            g = float("nan")
            k = rec.step
            if k % TRACE_EVERY == 0 or k == steps - 1:
                g = gospa(world[in_view], np.asarray(landmarks).reshape(-1, 2), c=20.0)["gospa"]
            trace.append({
                "filter": name, "step": k + 1, "pos_err": e_pos, "heading_err_deg": math.degrees(e_head),
                "gospa_seen": g, "n_components": out.get("n_components", 1),
            })

    seen["prev_origin"] = np.empty(0, dtype=np.int64)
    t_run, c_run = time.perf_counter(), time.process_time()
    result = run_episode(env, played, seed, on_step=on_step)
    wall, cpu = time.perf_counter() - t_run, time.process_time() - c_run
    k = result["steps"]
    metrics = base.episode_metrics()
    st = agent.stats()
    final_map = np.asarray(agent.estimate()[1]).reshape(-1, 2)
    row = {
        "filter": name, "particles": N, "resample": "on" if resample else "off", "seed": seed, "steps": k,
        "pos_ms": float(np.mean(pos_sq)), "heading_ms": float(np.mean(head_sq)),
        "pos_rmse": math.sqrt(np.mean(pos_sq)), "heading_rmse_deg": math.degrees(math.sqrt(np.mean(head_sq))),
        "gospa": gospa(base.map_truth(), final_map, c=20.0)["gospa"], "map_size": final_map.shape[0],
        **acc,
        "ess_pct": st["ess_pct"], "resampled_pct": st["resampled_pct"], "n_components": st["n_components"],
        "ms_per_step": result["ms_per_step"], "cpu_ms_per_step": 1e3 * played.cpu_s / k, "wall_s": wall,
        "cpu_s": cpu, "backend_decisions": job.get("backend", "agent"),
        "backend_pos_rmse": metrics["pos_rmse"], "env_assoc_tpr": metrics["assoc_tpr"],
        "env_assoc_tnr": metrics["assoc_tnr"],
    }
    env.close()
    return row, trace


# ---------------------------------------------------------------------------------------------------------------
# Plan, resume, summarise.


def parse_plan(items, default_runs) -> list[tuple[str, int, bool, int]]:
    out = []
    for item in items:
        parts = item.split(":")
        if len(parts) not in (3, 4) or parts[2] not in ("on", "off"):
            raise ValueError(f"--plan must look like FILTER:N:on|off[:RUNS], got {item!r}")
        try:
            n, runs = int(parts[1]), int(parts[3]) if len(parts) == 4 else default_runs
        except ValueError:
            raise ValueError(f"--plan: N and RUNS must be integers, got {item!r}") from None
        if n < 1 or runs < 1:
            raise ValueError(f"--plan: N and RUNS must be at least 1, got {item!r}")
        out.append((parts[0], n, parts[2] == "on", runs))
    return out


def default_plan(filters, particles, tables, runs) -> list[tuple[str, int, bool, int]]:
    """(filter, N, resample, runs), N = 1 once (it never resamples); no oracle without resampling (not in Table I)."""
    plan = []
    for N in particles:
        for name in filters:
            for resample in ([True] if N == 1 else [r for r in (True, False) if ("II" if r else "I") in tables]):
                if name == "oracle-rbpf" and not resample:
                    continue
                plan.append((name, N, resample, runs))
    return plan


def _read_runs(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k in RUN_FIELDS:
            if k not in ("filter", "resample", "backend_decisions"):
                r[k] = float(r[k]) if r[k] not in ("", "nan") else float("nan")
        r["particles"], r["seed"], r["steps"] = int(r["particles"]), int(r["seed"]), int(r["steps"])
    return rows


def _key(filter_, N, resample, seed, steps):
    return (filter_, int(N), "on" if resample in (True, "on") else "off", int(seed), int(steps))


def summarise(rows: list[dict], name: str, N: int, resample: str) -> dict | None:
    sel = [r for r in rows if r["filter"] == name and r["particles"] == N and (r["resample"] == resample or N == 1)]
    if not sel:
        return None
    a = lambda k: np.array([r[k] for r in sel], dtype=float)  # noqa: E731
    tpt, tnt = a("tp_total").sum(), a("tn_total").sum()
    return {
        "filter": name, "particles": N, "resample": resample, "runs": len(sel), "steps": int(a("steps").mean()),
        "pos_rmse": math.sqrt(a("pos_ms").mean()), "pos_std": float(a("pos_rmse").std()),
        "heading_rmse_deg": math.degrees(math.sqrt(a("heading_ms").mean())),
        "heading_std_deg": float(a("heading_rmse_deg").std()),
        "gospa": float(a("gospa").mean()), "gospa_std": float(a("gospa").std()),
        "tpr": a("tp").sum() / tpt if tpt else float("nan"), "tnr": a("tn").sum() / tnt if tnt else float("nan"),
        "tpr_env": (a("tp").sum() + a("tp_first").sum()) / tpt if tpt else float("nan"),
        "tnr_lm": a("tn_lm").sum() / tnt if tnt else float("nan"),
        "ess_pct": float(a("ess_pct").mean()), "resampled_pct": float(a("resampled_pct").mean()),
        "ms_per_step": float(a("ms_per_step").mean()), "ms_std": float(a("ms_per_step").std()),
        "cpu_ms_per_step": float(a("cpu_ms_per_step").mean()),
        "diverged_runs": int(np.sum(a("pos_rmse") > 20.0)), "wall_s_per_run": float(a("wall_s").mean()),
        "cpu_s_per_run": float(a("cpu_s").mean()), "cpu_h_total": float(a("cpu_s").sum()) / 3600.0,
    }


def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def write_tables(rows: list[dict], out: Path, filters, particles, command: str = "") -> str:
    order = [f for f in ("phd1", "phd2b", "phd3", "oracle-rbpf") if f in filters] + [
        f for f in filters if f not in ("phd1", "phd2b", "phd3", "oracle-rbpf")]
    Ns = sorted(set(particles) | {r["particles"] for r in rows})
    md = []
    for table, resample in (("II", "on"), ("I", "off")):
        summ = [s for N in Ns for f in order if (s := summarise(rows, f, N, resample)) is not None]
        if not summ:
            continue
        for s in summ:
            if table == "II":
                p = PAPER_TABLE_II.get((s["filter"], s["particles"]), (None,) * 6)
                s.update(paper_pos=p[0], paper_heading_deg=p[1], paper_gospa=p[2], paper_ess_pct=p[3],
                         paper_resampled_pct=p[4], paper_ms=p[5])
            else:
                p = PAPER_TABLE_I.get((s["filter"], s["particles"]), (None, None))
                s.update(paper_pos=p[0], paper_gospa=p[1])
            da = PAPER_DA.get(s["filter"], (None, None)) if s["particles"] == 1 else (None, None)
            s.update(paper_tpr=da[0], paper_tnr=da[1])
        write_csv(out / f"table_{table}.csv", summ)
        title = ("Table II: with resampling (ESS <= 0.2 N)" if table == "II"
                 else "Table I: without resampling (N = 1 never resamples: the same runs as Table II)")
        md.append(f"### {title}\n")
        md.append("| filter | N | runs | pos. RMSE [m] (paper) | heading RMSE [deg] (paper) | GOSPA [m] (paper) | TPR "
                  "(paper) | TNR (paper) | ESS [%] (paper) | resampled [%] (paper) | ms/step (paper, C) | diverged |")
        md.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for s in summ:
            pe = lambda k: _fmt(s.get(k))  # noqa: E731
            md.append(
                f"| {s['filter']} | {s['particles']} | {s['runs']} | {_fmt(s['pos_rmse'])} ± {_fmt(s['pos_std'])} "
                f"({pe('paper_pos')}) | {_fmt(s['heading_rmse_deg'])} ({pe('paper_heading_deg')}) | "
                f"{_fmt(s['gospa'])} ± {_fmt(s['gospa_std'])} ({pe('paper_gospa')}) | {_fmt(s['tpr'], 4)} "
                f"({_fmt(s.get('paper_tpr'), 4)}) | {_fmt(s['tnr'], 4)} ({_fmt(s.get('paper_tnr'), 4)}) | "
                f"{_fmt(s['ess_pct'])} ({pe('paper_ess_pct')}) | {_fmt(s['resampled_pct'])} "
                f"({pe('paper_resampled_pct')}) | {_fmt(s['ms_per_step'])} ({pe('paper_ms')}) | "
                f"{s['diverged_runs']}/{s['runs']} |"
            )
        md.append("")
    text = "\n".join(md)
    write_markdown(out / "tables.md", "# PHD-SLAM 3.0 paper, Tables I and II, on SlamGym/PhdSynthetic-v0\n\n" + text,
                   command)
    return text


def write_trace(trace: list[dict], out: Path) -> None:
    write_csv(out / f"fig2_trace_{trace[0]['filter']}.csv", trace)


def plot_fig2(out: Path) -> None:
    """fig2.png from the ``fig2_trace_<filter>.csv`` files in ``out``."""
    plt = pyplot()

    trace = []
    for name in ("phd1", "phd2b", "phd3", "oracle-rbpf"):
        path = out / f"fig2_trace_{name}.csv"
        if path.is_file():
            with path.open() as fh:
                for r in csv.DictReader(fh):
                    trace.append({k: (v if k == "filter" else float(v)) for k, v in r.items()})
    if not trace:
        return
    names = list(dict.fromkeys(t["filter"] for t in trace))
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for name in names:
        tr = [t for t in trace if t["filter"] == name]
        k = np.array([t["step"] for t in tr])
        axes[0].plot(k, [t["pos_err"] for t in tr], lw=0.8, label=name)
        axes[1].plot(k, np.abs([t["heading_err_deg"] for t in tr]), lw=0.8, label=name)
        g = np.array([t["gospa_seen"] for t in tr], dtype=float)
        ok = np.isfinite(g)
        axes[2].plot(k[ok], g[ok], lw=0.8, label=name)
        if name == "phd3":
            axes[3].plot(k, [t["n_components"] for t in tr], lw=0.6, color="C2")
    axes[0].set_ylabel("position error [m]")
    axes[0].set_yscale("log")
    axes[1].set_ylabel("|heading error| [deg]")
    axes[1].set_yscale("log")
    axes[2].set_ylabel("GOSPA, landmarks seen [m]")
    axes[3].set_ylabel("phd3 GM-ID components")
    axes[3].set_xlabel("time step k")
    axes[0].legend(loc="upper left", ncol=len(names), fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("PhdSynthetic-v0, one run, N = 1 (cf. Fig. 2 of Kaltiokallio et al. 2024)")
    save_figure(fig, out / "fig2.png")


# ---------------------------------------------------------------------------------------------------------------


def add_options(p) -> None:
    p.add_argument("--runs", type=positive_int, default=None, help="Monte Carlo runs per configuration (seeds 1..runs)")
    p.add_argument("--particles", type=ints_arg, default=None, help="comma-separated N values")
    p.add_argument("--filters", type=_names, default=list(FILTERS), help="comma-separated agent names")
    p.add_argument("--tables", type=_names, default=["I", "II"], help="I: without resampling, II: with")
    p.add_argument("--steps", type=positive_int, default=None, help="episode_steps (4000: the whole run)")
    p.add_argument("--jobs", "--workers", dest="jobs", type=positive_int, default=None, help="worker processes")
    p.add_argument("--plan", nargs="*", default=None, metavar="FILTER:N:on|off[:RUNS]",
                   help="explicit configurations in priority order (replaces --filters/--particles/--tables)")
    p.add_argument("--plot-seed", type=int, default=1, help="seed of the Fig. 2 run (N = 1, every filter)")
    p.add_argument("--backend-decisions", choices=("agent", "clutter"), default="agent",
                   help="what the env's back-end is handed (module docstring); the tables do not change")
    p.add_argument("--agent-kwarg", action="append", default=[], metavar="KEY=VALUE",
                   help="an agent setting for every run (ablations; use its own --out), value parsed as JSON")
    p.add_argument("--summarise-only", action="store_true", help="only rewrite the tables from runs.csv")
    p.add_argument("--fig2-only", action="store_true", help="only the Fig. 2 runs (seed --plot-seed, N = 1)")



def _names(text: str) -> list[str]:
    return [n for n in text.split(",") if n]


def check(out_dir: Path, quick: bool, *, plan, filters, runs: int, **_) -> None:
    """Refuses a malformed ``--plan`` and filters that are not registered agents, before anything runs."""
    from .. import registry

    names = {p[0] for p in parse_plan(plan, runs)} if plan is not None else set(filters)
    unknown = sorted(names - set(registry.names()))
    if unknown:
        raise ValueError(f"unknown filter(s) {unknown}; registered agents: {registry.names()}")


def run(out_dir: Path, quick: bool, *, command: str | None = None, runs: int, particles, filters, tables, steps: int,
        jobs: int, plan, plot_seed: int, backend_decisions: str, agent_kwarg, summarise_only: bool,
        fig2_only: bool) -> dict:
    import gymnasium as gym

    from .. import registry

    out = Path(out_dir)
    agent_kwargs = parse_kv(agent_kwarg, "--agent-kwarg")
    filters, particles, tables = list(filters), list(particles), set(tables)
    if plan is not None:  # the plan replaces --filters, --particles and --tables
        plan = parse_plan(plan, runs)
        filters = list(dict.fromkeys(p[0] for p in plan))
        particles = sorted({p[1] for p in plan})
    else:
        plan = default_plan(filters, particles, tables, runs)
    gym.make(ENV_ID).close()  # a missing data set is said here, before any run (DataNotFoundError)
    out.mkdir(parents=True, exist_ok=True)
    runs_path = out / "runs.csv"
    rows = _read_runs(runs_path)
    done = {_key(r["filter"], r["particles"], r["resample"], r["seed"], r["steps"]) for r in rows}

    jobs_todo = []
    extra = registry.runtime_entries({p[0] for p in plan}) if jobs > 1 else {}
    for name, N, resample, n_runs in plan:
        trace_needed = N == 1 and not (out / f"fig2_trace_{name}.csv").is_file()
        for seed in range(1, n_runs + 1):
            trace = trace_needed and seed == plot_seed
            if fig2_only and not trace:
                continue
            if _key(name, N, resample, seed, steps) in done and not fig2_only:
                continue
            jobs_todo.append({"filter": name, "particles": N, "resample": resample, "seed": seed, "steps": steps,
                              "trace": trace, "backend": backend_decisions, "agent_kwargs": agent_kwargs,
                              "runtime_agents": extra})
    if summarise_only:
        jobs_todo = []
    print(f"{len(jobs_todo)} runs to do ({len(rows)} already in {runs_path}), {jobs} workers", file=sys.stderr)
    t0 = time.perf_counter()
    if jobs_todo:
        new_file = not runs_path.is_file()
        with runs_path.open("a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=RUN_FIELDS)
            if new_file:
                w.writeheader()
            for i, (row, trace) in enumerate(pool_map(run_one, jobs_todo, jobs, ordered=False)):
                if trace:
                    write_trace(trace, out)
                if not fig2_only:
                    w.writerow(row)
                    fh.flush()
                    rows.append(row)
                print(f"[{i + 1}/{len(jobs_todo)} {time.perf_counter() - t0:7.0f} s] {row['filter']} "
                      f"N={row['particles']} {row['resample']} seed {row['seed']}: pos {row['pos_rmse']:.2f} m, "
                      f"gospa {row['gospa']:.1f} m, {row['ms_per_step']:.2f} ms/step, run {row['wall_s']:.0f} s",
                      file=sys.stderr)
    plot_fig2(out)
    text = write_tables(rows, out, filters, particles, command or "")
    print(text)
    print(f"took {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return {"rows": rows}


ENTRY = Entry(name="phd-table2", kind="reproduce", run=run, add_options=add_options, check=check,
              description="PHD-SLAM 3.0 paper Tables I-II and Fig. 2: phd1 / phd2b / phd3 / oracle-rbpf "
                          "(PhdSynthetic-v0)",
              sizes={"runs": (100, 1), "steps": (4000, 40), "particles": ([1, 10], [1]), "jobs": (2, 1)})
