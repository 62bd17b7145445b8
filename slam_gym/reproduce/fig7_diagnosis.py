"""Why the Fig. 7 ordering comes out as it does: per-episode diagnostics of NN / JCBB / MDA / oracle on MdaDense.

    slam-gym reproduce mda-fig7-diagnosis [--densities 0.0025,0.03,0.1] [--runs 8] [--steps 300]
        [--agents 'nn,jcbb,mda,oracle,jcbb+tentative="after"'] [--env-kwarg dt=0.3 ...]

Per episode (seeds 0 .. runs-1, the same worlds for every agent) it plays the agent through the env with
:func:`slam_gym.evaluation.run_episode` and, after every step, compares its decisions with the truth the runner
hands the harness (``StepRecord.truth``; nothing of it reaches the agent). The instruments are agents too, by name:
the ``oracle`` gives the true decisions, a ``jcbb`` (with the agent's joint probability and node budget) the joint
test's thresholds and JCBB's own hypothesis (``search``):

- missed associations (the ``missed_assoc_pct`` of slam_gym.metrics: a decided return of a landmark already in the
  map that is not associated with it) split by cause: ``gated_out`` (the true map landmark is outside the
  measurement's gate), ``to_other`` (associated with another landmark), ``left`` (gated but left unassociated),
- gate occupancy: for every map landmark predicted in view, the gate's area in measurement space
  pi * gate * sqrt(det S) [m rad] times the clutter intensity there, density * r [1 / (m rad)] = the expected number
  of clutter returns per gate per frame; and the observed count of clutter returns inside some landmark's gate,
- back-end consistency: pose NEES (3 dof) and landmark NEES (2 dof, confirmed landmarks, against their true
  positions) averaged over steps, and the fraction above the 99 % chi-square quantile,
- for JCBB, every frame where the chosen hypothesis differs from the true one (the oracle's pairings of gated
  mapped returns), classified: ``truth_rejected`` (the true hypothesis fails the joint test, D2 > chi2_{2k, p}),
  ``more_pairings`` (a jointly compatible hypothesis with more pairings than the truth, so at least one false
  pairing), ``smaller_nis`` (as many pairings, smaller joint NIS), ``fewer_pairings`` (the tree did not reach the
  true hypothesis: a prefix fails its own, smaller threshold, or the budget), and the true hypothesis's NIS
  rejection rate over all frames (about 1 - p for a consistent filter); and each true return JCBB left unpaired
  although its landmark was gated and free, by why (``lf_*``, see ``_why_left``), with how many of those frames
  had a clutter return paired with a tentative landmark born from clutter in JCBB's hypothesis,
- every pairing an agent made, by landmark status (confirmed / tentative) and kind (``true``: the right landmark,
  ``false``: a clutter return, ``wrong``: a landmark return with another landmark) (``pairs_*``).

Writes ``diag_runs.csv`` (one row per episode), ``diag.csv`` (mean and sd over runs per agent and density) and
``diag.md``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from . import Entry
from .common import markdown_table, numbers_arg, parse_kv, pool_map, positive_int, write_markdown

__all__ = ["ENTRY", "run", "episode"]


def episode(job: tuple) -> dict:
    """One episode's row: ``job`` = (label, density, seed, steps, env_kwargs, agent_kwargs)."""
    import gymnasium as gym

    from .. import registry
    from ..evaluation import run_episode
    from ..metrics import nees
    from ..problem import DEFER

    label, density, seed, steps, env_kwargs, agent_kwargs = job
    env = gym.make("SlamGym/MdaDense-v0", clutter_density=density, episode_steps=steps, **env_kwargs)
    base = env.unwrapped
    agent_name = label.split("+")[0]
    agent = registry.make(agent_name, **agent_kwargs)
    truth_agent = registry.make("oracle")
    # JCBB's joint test and tree, with this agent's joint probability and node budget (no time budget)
    judge = registry.make("jcbb", **{k: agent_kwargs[k] for k in ("joint_probability", "max_nodes")
                                     if k in agent_kwargs})
    c = dict(mapped=0, missed=0, gated_out=0, to_other=0, left=0, gates=0, exp_clutter=0.0, clutter=0,
             clutter_in_gate=0, lm_in_view=0, frames=0, truth_frames=0, truth_rejected_nis=0, truth_pairs=0,
             truth_nis_sum=0.0, truth_dof_sum=0, j_diff=0, j_truth_rejected=0, j_more=0, j_smaller=0, j_fewer=0,
             m_truth_rejected=0, m_free=0, m_stolen_by_false=0,
             m_stolen_by_landmark_return=0, fp_confirmed_real=0, fp_tentative_real=0, fp_confirmed_clutter_born=0,
             fp_tentative_clutter_born=0, lf_truth_rejected=0, lf_prefix=0, lf_crowded=0, lf_other=0,
             lf_with_clutter_tentative=0)
    for a in ("confirmed", "tentative"):
        for b in ("true", "false", "wrong"):
            c[f"pairs_{a}_{b}"] = 0
    pose_nees, lm_nees, lm_out = [], [], []
    q99 = chi2.ppf(0.99, 2)

    def on_step(rec) -> None:
        p = rec.problem
        origin, lm_truth = rec.truth
        d = np.asarray(rec.decisions, dtype=np.int64)
        true_lm = base.source.landmarks
        c["frames"] += 1
        cur = np.flatnonzero(p.z_frame == p.frame)
        # ---- gate occupancy (current frame, every map landmark predicted in view) --------------------------
        inview = np.flatnonzero(p.p_detect > 0)
        if cur.size and inview.size:
            S = p.S[cur[0], inview]
            det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
            area = np.pi * p.gate * np.sqrt(np.maximum(det, 0.0))  # [m rad]
            r = p.z_pred[cur[0], inview, 0]
            c["gates"] += inview.size
            c["exp_clutter"] += float(np.sum(area * density * r))
        cl = cur[origin[cur] < 0]
        c["clutter"] += cl.size
        if cl.size and p.n_landmarks:
            c["clutter_in_gate"] += int(p.gated[cl].any(axis=1).sum())
        c["lm_in_view"] += int(inview.size)
        # ---- missed associations by cause -------------------------------------------------------------------
        oracle = truth_agent.act(p, truth=(origin, lm_truth))
        ids = p.landmark_ids
        truth_of = dict(zip(ids.tolist(), lm_truth.tolist()))
        decided = np.flatnonzero(d != DEFER)
        taken_by = {}  # (frame, landmark id) -> measurement that took it
        for i in decided:
            if d[i] >= 0:
                taken_by[(int(p.z_frame[i]), int(d[i]))] = int(i)
                col = p.column(d[i])
                kind = "false" if origin[i] < 0 else ("true" if lm_truth[col] == origin[i] else "wrong")
                c[f"pairs_{'confirmed' if p.landmark_confirmed[col] else 'tentative'}_{kind}"] += 1
            if d[i] >= 0 and origin[i] < 0:  # a false return associated with a map landmark
                conf = bool(p.landmark_confirmed[p.column(d[i])])
                born = "real" if truth_of[int(d[i])] >= 0 else "clutter_born"
                c[f"fp_{'confirmed' if conf else 'tentative'}_{born}"] += 1
        rej_frame = False
        tp_all = [(int(i), int(p.column(oracle[i]))) for i in cur if oracle[i] >= 0]
        if tp_all:
            nu, Sj = p.joint_innovation(tp_all)
            y = np.linalg.solve(np.linalg.cholesky(Sj), nu)
            rej_frame = float(y @ y) > judge.joint_thresholds(p, len(tp_all))[len(tp_all)]
        is_tree_all = agent_name == "jcbb" and agent_kwargs.get("tentative", "together") == "together"
        r_j = judge.search(p) if is_tree_all and tp_all else None
        for i in decided:
            t = origin[i]
            if t < 0 or not np.any(lm_truth == t):
                continue
            c["mapped"] += 1
            di = int(d[i])
            if di >= 0 and truth_of.get(di) == t:
                continue
            c["missed"] += 1
            if oracle[i] < 0:
                c["gated_out"] += 1
                continue
            if di >= 0:
                c["to_other"] += 1
            else:
                c["left"] += 1
            if rej_frame and p.z_frame[i] == p.frame:
                c["m_truth_rejected"] += 1
            thief = taken_by.get((int(p.z_frame[i]), int(oracle[i])))
            if thief is None:
                c["m_free"] += 1
                if di < 0 and r_j is not None and p.z_frame[i] == p.frame:
                    c["lf_" + _why_left(p, tp_all, r_j, rej_frame, judge)] += 1
                    c["lf_with_clutter_tentative"] += int(any(
                        origin[a] < 0 and lm_truth[b] < 0 and not p.landmark_confirmed[b] for a, b in r_j.pairs))
            elif origin[thief] < 0:
                c["m_stolen_by_false"] += 1
            else:
                c["m_stolen_by_landmark_return"] += 1
        # ---- the true hypothesis of the current frame and JCBB's -------------------------------------------
        tp = [(int(i), int(p.column(oracle[i]))) for i in cur if oracle[i] >= 0]
        if tp:
            nu, Sj = p.joint_innovation(tp)
            try:
                L = np.linalg.cholesky(Sj)
                y = np.linalg.solve(L, nu)
                nis_t = float(y @ y)
            except np.linalg.LinAlgError:
                nis_t = np.inf
            k = len(tp)
            thr = judge.joint_thresholds(p, k)
            c["truth_frames"] += 1
            c["truth_pairs"] += k
            c["truth_nis_sum"] += nis_t
            c["truth_dof_sum"] += 2 * k
            rejected = nis_t > thr[k]
            c["truth_rejected_nis"] += int(rejected)
            if r_j is not None:
                r = r_j
                got = set(map(tuple, r.pairs.tolist()))
                want = set(tp)
                if got != want:
                    c["j_diff"] += 1
                    if rejected:
                        key = "truth_rejected"
                    elif len(got) > len(want):
                        key = "more"
                    elif len(got) == len(want) and r.nis < nis_t:
                        key = "smaller"
                    else:
                        key = "fewer"
                    c[f"j_{key}"] += 1
        # ---- consistency of the back-end ---------------------------------------------------------------------
        # the back-end's pose and covariance this step's decisions were made on (the problem's snapshot of them)
        tpose = base.true_path[rec.step]
        e = p.state_mean[p.pose_index] - tpose
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
        pose_nees.append(nees(e, p.state_cov[np.ix_(p.pose_index, p.pose_index)]))
        conf = np.flatnonzero(p.landmark_confirmed & (lm_truth >= 0))
        if conf.size:
            err = p.landmark_mean[conf] - true_lm[lm_truth[conf]]
            Pl = p.landmark_cov[conf]
            det = Pl[:, 0, 0] * Pl[:, 1, 1] - Pl[:, 0, 1] ** 2
            m = (Pl[:, 1, 1] * err[:, 0] ** 2 - 2 * Pl[:, 0, 1] * err[:, 0] * err[:, 1]
                 + Pl[:, 0, 0] * err[:, 1] ** 2) / det
            lm_nees.append(float(m.mean()))
            lm_out.append(float(np.mean(m > q99)))

    run_episode(env, agent, seed, on_step=on_step)
    met = base.episode_metrics()
    env.close()
    n = max(c["mapped"], 1)
    row = dict(agent=label, clutter_density=density, seed=seed, steps=steps,
               missed_pct=100.0 * c["missed"] / n, env_missed_pct=met["missed_assoc_pct"],
               gated_out_pct=100.0 * c["gated_out"] / n, to_other_pct=100.0 * c["to_other"] / n,
               left_pct=100.0 * c["left"] / n, mapped_returns=c["mapped"],
               **{f"miss_{k[2:]}_pct": 100.0 * c[k] / n for k in ("m_truth_rejected", "m_free", "m_stolen_by_false",
                                                                  "m_stolen_by_landmark_return")},
               **{f"{k}_per_frame": c[k] / c["frames"] for k in ("fp_confirmed_real", "fp_tentative_real",
                                                                 "fp_confirmed_clutter_born",
                                                                 "fp_tentative_clutter_born")},
               exp_clutter_per_gate=c["exp_clutter"] / max(c["gates"], 1),
               clutter_per_frame=c["clutter"] / c["frames"],
               clutter_in_some_gate_frac=c["clutter_in_gate"] / max(c["clutter"], 1),
               landmarks_in_view=c["lm_in_view"] / c["frames"],
               truth_pairs_per_frame=c["truth_pairs"] / max(c["truth_frames"], 1),
               truth_nis_per_dof=c["truth_nis_sum"] / max(c["truth_dof_sum"], 1),
               truth_rejected_frac=c["truth_rejected_nis"] / max(c["truth_frames"], 1),
               pose_nees=float(np.nanmean(pose_nees)), landmark_nees=float(np.mean(lm_nees)) if lm_nees else np.nan,
               landmark_nees_out99=float(np.mean(lm_out)) if lm_out else np.nan, pos_rmse=met["pos_rmse"])
    row.update({k: v for k, v in c.items() if k.startswith("pairs_")})
    if agent_name == "jcbb" and agent_kwargs.get("tentative", "together") == "together":
        row.update({k: c[k] for k in ("lf_truth_rejected", "lf_prefix", "lf_crowded", "lf_other",
                                      "lf_with_clutter_tentative")})
        row.update(jcbb_diff_frames_frac=c["j_diff"] / max(c["truth_frames"], 1))
        for key in ("truth_rejected", "more", "smaller", "fewer"):
            row[f"jcbb_{key}_frames"] = c[f"j_{key}"]
    return row


def _nis(p, pairs) -> float:
    nu, S = p.joint_innovation(pairs)
    y = np.linalg.solve(np.linalg.cholesky(S), nu)
    return float(y @ y)


def _why_left(p, truth_pairs, result, rejected, judge) -> str:
    """Why JCBB left a true return unpaired although its landmark was gated and free: ``truth_rejected`` (the true
    hypothesis fails the joint test), ``prefix`` (the true pairings plus JCBB's other ones pass the joint test at
    their size, but a prefix in the tree's order fails its own threshold), ``crowded`` (the true pairings plus
    JCBB's false ones are not jointly compatible, or conflict), ``other`` (a bug, were it ever counted)."""
    if rejected:
        return "truth_rejected"
    hj = [tuple(map(int, q)) for q in result.pairs]
    truth = set(truth_pairs)
    false = [q for q in hj if q not in truth]
    used_m = {a for a, _ in truth_pairs}
    used_l = {b for _, b in truth_pairs}
    extra = [(a, b) for a, b in false if a not in used_m and b not in used_l]
    union = sorted(truth_pairs + extra)
    thr = judge.joint_thresholds(p, len(union) + 1)
    if len(extra) == len(false) and len(union) > len(hj) and _nis(p, union) <= thr[len(union)]:
        ok = all(_nis(p, union[: k + 1]) <= thr[k + 1] for k in range(len(union)))
        return "other" if ok else "prefix"
    return "crowded"


def add_options(p) -> None:
    p.add_argument("--densities", type=numbers_arg(0.0), default=None, help="clutter densities [m^-2], a,b,c")
    p.add_argument("--runs", type=positive_int, default=None, help="runs (seeds 0 .. runs-1) per agent and density")
    p.add_argument("--steps", type=positive_int, default=None, help="episode_steps")
    p.add_argument("--agents", default="nn,jcbb,mda,oracle",
                   help='comma-separated agents, each NAME or NAME+KEY=JSON+..., e.g. jcbb+tentative="after"')
    p.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario override (a sensitivity experiment), value parsed as JSON")
    p.add_argument("--jcbb-kwarg", action="append", default=[], metavar="KEY=VALUE", help="JCBB setting")
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")


def run(out_dir: Path, quick: bool, *, command: str | None = None, densities, runs: int, steps: int, agents: str,
        env_kwarg, jcbb_kwarg, jobs: int) -> dict:
    import pandas as pd

    from .. import registry

    env_kwargs = parse_kv(env_kwarg, "--env-kwarg")
    jk = {"max_nodes": 200_000, **parse_kv(jcbb_kwarg, "--jcbb-kwarg")}
    jobs_todo = []
    for dens in densities:
        for name in agents.split(","):
            base, *extra = name.split("+")  # e.g. jcbb+tentative="after": an agent with settings
            if not registry.is_registered(base):
                raise ValueError(f"--agents: unknown agent {base!r}; registered: {registry.names()}")
            kw = {**(jk if base == "jcbb" else {}), **parse_kv(extra, f"--agents {name}")}
            jobs_todo += [(name, dens, seed, steps, env_kwargs, kw) for seed in range(runs)]
    rows = []
    t0 = time.perf_counter()
    for r in pool_map(episode, jobs_todo, jobs):
        rows.append(r)
        print(f"[{time.perf_counter() - t0:7.1f}s] {r['agent']} d={r['clutter_density']} seed={r['seed']} "
              f"missed={r['missed_pct']:.2f}% (gated_out {r['gated_out_pct']:.2f} other {r['to_other_pct']:.2f} "
              f"left {r['left_pct']:.2f}) clutter/gate={r['exp_clutter_per_gate']:.4f} "
              f"truth_rej={r['truth_rejected_frac']:.3f} nis/dof={r['truth_nis_per_dof']:.2f} "
              f"poseNEES={r['pose_nees']:.2f} lmNEES={r['landmark_nees']:.2f}", file=sys.stderr, flush=True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    df = pd.DataFrame(rows)
    df.to_csv(out / "diag_runs.csv", index=False)
    num = df.drop(columns=["seed", "steps"]).groupby(["clutter_density", "agent"], sort=False)
    summ = pd.concat([num.mean().add_suffix(""), num.std(ddof=1).add_suffix("_sd")], axis=1).reset_index()
    summ.to_csv(out / "diag.csv", index=False)
    body = markdown(summ, runs, steps, env_kwargs, time.perf_counter() - t0)
    write_markdown(out / "diag.md", body, command or "")
    print(body)
    return {"runs": df, "summary": summ}


#: (column of diag.csv, what it is) shown on the page; every other column is in diag.csv
_SHOWN = (("missed_pct", "missed [%]"), ("gated_out_pct", "gated out [%]"), ("to_other_pct", "to another [%]"),
          ("left_pct", "left [%]"), ("exp_clutter_per_gate", "clutter per gate and frame"),
          ("truth_rejected_frac", "true hypothesis rejected"), ("pose_nees", "pose NEES"),
          ("landmark_nees", "landmark NEES"))


def markdown(summ, runs: int, steps: int, env_kwargs: dict, wall_s: float) -> str:
    rows = [[f"{r.clutter_density:g}", r.agent] + [_fmt(getattr(r, k)) for k, _ in _SHOWN]
            for r in summ.itertuples()]
    table = markdown_table(["clutter [m^-2]", "agent"] + [h for _, h in _SHOWN], rows)
    over = f", scenario overrides {env_kwargs}" if env_kwargs else ""
    return (f"# Fig. 7 diagnosis on SlamGym/MdaDense-v0\n\n{runs} runs x {steps} steps per row (seeds 0-{runs - 1})"
            f"{over}, means over the runs ({wall_s:.0f} s; sd and every other column in diag.csv, one row per "
            f"episode in diag_runs.csv).\n\n{table}\n")


def _fmt(v) -> str:
    return "-" if not np.isfinite(v) else f"{v:.4g}"


ENTRY = Entry(name="mda-fig7-diagnosis", kind="reproduce", run=run, add_options=add_options, has_plot=False,
              description="why Fig. 7 comes out as it does: missed associations by cause, gate occupancy, "
                          "NEES, JCBB's hypotheses against the truth",
              sizes={"runs": (8, 1), "steps": (300, 30), "densities": ([0.0025, 0.03, 0.1], [0.03])})
