"""Score agents on the same held-out episodes: one CSV row per (agent, seed) plus a summary (the learned policies'
comparison with nn and jcbb, baselines/README.md).

Episodes are interleaved, seed by seed and every agent in turn, so that the agents' ms_per_step see the same load;
each agent first plays an untimed 5-step episode, so that its first timed one does not pay for compiling its
kernels.
Writes ``comparison.csv`` (one row per episode; a rerun with other ``--agents`` and the same env, parameters and
seeds keeps the other agents' rows, and refuses a file of another comparison), ``comparison_summary.csv`` (mean,
standard error and median per agent, and deferrals per episode), ``comparison_paired.csv`` (for each pair of agents,
the paired difference of missed_assoc_pct over the shared seeds, its standard error and the seeds each wins) and
``comparison.md``. With ``--deferral-profile K``, what each agent that defers defers, by the truth of the deferred
measurement, on the first K seeds, counted during their timed episodes (:class:`slam_gym.evaluation.DeferralCounter`,
harness side):
``comparison_deferrals.csv``. The defaults are the published comparison: MdaDense-v0
at clutter 0.03, 300 steps, held-out seeds 10000-10049 (training uses seeds < 10000).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from . import Entry
from .common import (FlattenLists, agents_arg, int_at_least, markdown_table, paired_pairs, parse_kv, seeds_arg,
                     write_markdown)

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ENTRY", "run", "FULL", "QUICK"]

#: (env id, env parameters, agents) of the full run and of --quick
FULL = ("SlamGym/MdaDense-v0", ["clutter_density=0.03", "episode_steps=300"],
        ["nn", "jcbb", "learned-imitation", "learned-ppo"])
QUICK = ("SlamGym/MdaCircle-v0", ["episode_steps=10"], ["nn", "jcbb"])
COLUMNS = ["missed_assoc_pct", "assoc_tpr", "assoc_tnr", "pos_rmse", "ms_per_step"]


def _mismatch(old, env_id: str, env_kwargs: dict, seeds: list[int]) -> str | None:
    """Why the rows ``old`` (of a --out file) are not of this comparison (env id, env parameters, seeds); None if
    they are."""
    missing = [c for c in ("agent", "env_id", "env_params", "seed") if c not in old.columns]
    if missing:
        return f"it has no {missing} column(s)"
    if old.empty:  # every agent of the file is rerun: nothing old is kept, so nothing can mix
        return None
    if set(old.env_id) != {env_id}:
        return f"its rows are of env {sorted(map(str, set(old.env_id)))}, this run is of {env_id!r}"
    want = json.loads(json.dumps(env_kwargs))
    for params in set(old.env_params):
        try:
            got = json.loads(params)
        except (TypeError, ValueError):
            return f"its env_params {params!r} are not JSON"
        if got != want:
            return f"its rows have env parameters {params}, this run has {json.dumps(want, sort_keys=True)}"
    for name, g in old.groupby("agent"):
        if sorted(g.seed.tolist()) != sorted(seeds):
            return f"its {name} rows have other seeds than this run's"
    return None


def _resolve(quick: bool, env, agents, env_kwarg) -> tuple[str, dict, list[str]]:
    size = QUICK if quick else FULL
    if env is None:
        env, env_kwarg = size[0], size[1] if env_kwarg is None else env_kwarg
    return env, parse_kv(env_kwarg or [], "--env-kwarg"), list(agents or size[2])


def _kept_rows(out: Path, env: str, env_kwargs: dict, seeds, names):
    """The rows of ``out`` that a run of ``names`` keeps (other agents' rows of the same comparison), None without
    a file; ValueError when ``out`` is not a comparison CSV or holds another comparison."""
    import pandas as pd

    if not out.exists():
        return None
    try:
        old = pd.read_csv(out)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, IsADirectoryError) as exc:
        raise ValueError(f"--out: {out} exists and is not a comparison CSV ({type(exc).__name__}); use another "
                         "--out") from exc
    why = _mismatch(old[~old.agent.isin(names)] if "agent" in old.columns else old, env, env_kwargs, seeds)
    if why:
        raise ValueError(f"--out: {out} holds another comparison ({why}); use another --out, so that its rows are "
                         "not mixed with this run's")
    return old


def check(out_dir: Path, quick: bool, *, env, agents, seeds, env_kwarg, agent_kwarg, deferral_profile=0) -> None:
    """Refuses, before anything runs, an --out whose comparison.csv is of another comparison."""
    env, env_kwargs, names = _resolve(quick, env, agents, env_kwarg)
    _kept_rows(Path(out_dir) / "comparison.csv", env, env_kwargs, seeds, names)
    for item in agent_kwarg:
        name, dot, _ = item.partition(".")
        if not dot or name not in names:
            raise ValueError(f"--agent-kwarg must look like AGENT.KEY=VALUE with AGENT in --agents, got {item!r}")


def add_options(p) -> None:
    p.add_argument("--env", default=None, help=f"env id (default: {FULL[0]}; with --quick: {QUICK[0]})")
    p.add_argument("--agents", type=agents_arg, nargs="+", action=FlattenLists, default=None,
                   help=f"agent names (default: {' '.join(FULL[2])}; with --quick: {' '.join(QUICK[2])})")
    p.add_argument("--seeds", type=seeds_arg, default=None, help="A:B or a,b,c (held-out: training uses seeds < 10000)")
    p.add_argument("--env-kwarg", action="append", default=None, metavar="KEY=VALUE",
                   help="scenario parameter (default with the default env: its published ones; with --env: none)")
    p.add_argument("--agent-kwarg", action="append", default=[], metavar="AGENT.KEY=VALUE",
                   help="setting of one agent, e.g. learned-ppo.checkpoint=MdaDynamic")
    p.add_argument("--deferral-profile", type=int_at_least(0), default=0, metavar="K",
                   help="count, during the first K seeds' episodes, what each agent that defers defers, by the truth "
                        "of the deferred measurement (default 0: off)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, env, agents, seeds, env_kwarg, agent_kwarg,
        deferral_profile: int = 0) -> dict:
    import gymnasium as gym
    import pandas as pd

    import slam_gym
    from .. import registry
    from ..evaluation import DeferralCounter, play_warm_up

    env, env_kwargs, names = _resolve(quick, env, agents, env_kwarg)
    out_dir = Path(out_dir)
    out = out_dir / "comparison.csv"
    old = _kept_rows(out, env, env_kwargs, seeds, names)
    settings: dict[str, dict] = {name: {} for name in names}
    for item in agent_kwarg:
        name, dot, rest = item.partition(".")
        if not dot or name not in settings:
            raise ValueError(f"--agent-kwarg must look like AGENT.KEY=VALUE with AGENT in --agents, got {item!r}")
        settings[name].update(parse_kv([rest], "--agent-kwarg"))
    built = {name: registry.make(name, **settings[name]) for name in names}
    out_dir.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    # untimed: the first steps of an episode per agent first, so that no agent's first timed episode pays for
    # compiling (or loading) its kernels; the timed episodes below then need no warm-up of their own
    warm_env = gym.make(env, **env_kwargs)
    for agent in built.values():
        play_warm_up(warm_env, agent, seeds[0])
    warm_env.close()

    # the deferral profile counts during the timed episodes of its first K seeds (outside the agents' timed calls)
    counters = {name: DeferralCounter() for name in names}
    profiled = set(list(seeds)[:deferral_profile])
    frames = []
    for seed in tqdm(seeds, desc="seeds", file=sys.stderr):
        for name, agent in built.items():
            df = slam_gym.evaluate(agent, env, [seed], on_step=counters[name] if seed in profiled else None,
                                   warm_up=False, **env_kwargs)
            df["agent"] = name
            frames.append(df)
    rows = pd.concat(frames, ignore_index=True)
    for name in names:
        df = rows[rows.agent == name]
        print(f"{name}: missed_assoc_pct {df.missed_assoc_pct.mean():.3f}  ms_per_step {df.ms_per_step.mean():.3f}",
              file=sys.stderr, flush=True)
    if old is not None:  # append other agents' rows of the same comparison (checked above)
        old = old[~old.agent.isin(names)]
        rows = pd.concat([old, rows], ignore_index=True)
    rows.to_csv(out, index=False)
    summary = rows.groupby("agent")[COLUMNS].agg(["mean", "sem", "median"])
    summary.columns = [f"{a}_{b}" for a, b in summary.columns]
    summary["episodes"] = rows.groupby("agent").size()
    summary["deferrals_per_episode"] = rows.groupby("agent")["n_deferred"].mean()
    summary.to_csv(out_dir / "comparison_summary.csv")
    ranked = names + sorted(set(rows.agent) - set(names))
    paired = paired_differences(rows, ranked)
    paired.to_csv(out_dir / "comparison_paired.csv", index=False)
    profiles = None
    if deferral_profile > 0:
        profiles = _deferral_profiles(counters, summary, len(profiled))
        profiles.to_csv(out_dir / "comparison_deferrals.csv", index=False)
    body = markdown(summary, env, env_kwargs, seeds, settings, paired, profiles)
    write_markdown(out_dir / "comparison.md", body, command or "")
    print(body)
    return {"rows": rows, "summary": summary}


def paired_differences(rows, ranked) -> "pd.DataFrame":
    """For each pair (a, b) of agents, a before b in ``ranked``: over the seeds both played, the mean and standard
    error of missed_assoc_pct(a) - missed_assoc_pct(b), the seeds where a misses fewer (``a_wins``) and more
    (``b_wins``), and ``a_below`` (a below b by more than two standard errors); :func:`.common.paired_pairs`."""
    import pandas as pd

    table = rows.pivot_table(index="seed", columns="agent", values="missed_assoc_pct", aggfunc="first")
    out = [dict(r, a_below=r.pop("below")) for r in paired_pairs(table, ranked)]
    return pd.DataFrame(out, columns=["a", "b", "seeds", "a_minus_b_mean", "a_minus_b_se", "a_wins", "b_wins",
                                      "a_below"])


def _deferral_profiles(counters: dict, summary, n_seeds: int) -> "pd.DataFrame":
    """One row per agent that deferred in the comparison, from its :class:`~slam_gym.evaluation.DeferralCounter` over
    the first ``n_seeds`` seeds (decisions at age 0, the deferred ones, and those by truth class and by one-frame
    ambiguity)."""
    import pandas as pd

    from ..evaluation import DEFER_KINDS, DEFER_TRUTH_CLASSES as TRUTH_CLASSES

    out = []
    for name, counter in counters.items():
        if not summary.loc[name, "deferrals_per_episode"] > 0:
            continue
        prof = counter.profile()
        out.append(dict(agent=name, seeds=n_seeds, decisions=prof["decisions"], deferred=prof["deferred"],
                        **{f"truth_{k}": prof["by_truth"][k] for k in TRUTH_CLASSES},
                        **{f"kind_{k}": prof["by_kind"][k] for k in (*DEFER_KINDS, "clear")}))
    cols = ["agent", "seeds", "decisions", "deferred", *(f"truth_{k}" for k in TRUTH_CLASSES),
            *(f"kind_{k}" for k in (*DEFER_KINDS, "clear"))]
    return pd.DataFrame(out, columns=cols)


def markdown(summary, env: str, env_kwargs: dict, seeds, settings: dict, paired=None, profiles=None) -> str:
    table = markdown_table(["agent", "episodes"] + [f"{c} mean (sem)" for c in COLUMNS]
                           + ["ms_per_step median", "deferrals per episode"], [
        [name, int(r["episodes"])] + [f"{r[c + '_mean']:.4g} ({r[c + '_sem']:.2g})" for c in COLUMNS]
        + [f"{r['ms_per_step_median']:.3g}", f"{r['deferrals_per_episode']:,.0f}"] for name, r in summary.iterrows()])
    contiguous = list(seeds) == list(range(seeds[0], seeds[-1] + 1))
    span = f"{seeds[0]}-{seeds[-1]}" if contiguous else ",".join(map(str, seeds))
    body = (f"# Agents on the same episodes: {env}\n\nParameters {json.dumps(env_kwargs, sort_keys=True)}, seeds "
            f"{span}, agent settings {json.dumps({k: v for k, v in settings.items() if v}, sort_keys=True)} "
            f"(comparison.csv: one row per episode).\n\n{table}\n")
    if paired is not None and len(paired):
        ptable = markdown_table(["a", "b", "seeds", "a - b mean (se)", "seeds a misses fewer / more",
                                 "a below b by > 2 se"], [
            [r.a, r.b, r.seeds, f"{r.a_minus_b_mean:+.3f} ({r.a_minus_b_se:.3f})", f"{r.a_wins} / {r.b_wins}",
             "yes" if r.a_below else "no"] for r in paired.itertuples()])
        body += ("\n## Paired differences of missed_assoc_pct (comparison_paired.csv)\n\nOver the seeds both agents "
                 f"played; a negative mean: a misses fewer.\n\n{ptable}\n")
    if profiles is not None and len(profiles):
        from ..evaluation import DEFER_KINDS, DEFER_TRUTH_CLASSES as TRUTH_CLASSES

        def pct(r, k):
            return f"{100.0 * getattr(r, k) / max(r.deferred, 1):.1f} %"

        dtable = markdown_table(
            ["agent", "seeds", "decisions at age 0", "deferred"] + [f"of them {k}" for k in TRUTH_CLASSES]
            + [f"of them {k}" for k in (*DEFER_KINDS, "clear")],
            [[r.agent, r.seeds, f"{r.decisions:,}",
              f"{r.deferred:,} ({100.0 * r.deferred / max(r.decisions, 1):.1f} %)"]
             + [pct(r, f"truth_{k}") for k in TRUTH_CLASSES] + [pct(r, f"kind_{k}") for k in (*DEFER_KINDS, "clear")]
             for r in profiles.itertuples()])
        body += ("\n## What each agent defers (comparison_deferrals.csv)\n\nCounted during the first seeds' episodes, "
                 "harness side (the agents never see the truth): each measurement deferred at its own frame, by its "
                 "truth (a landmark already in the map, one not yet in it, clutter, a moving object) and by its "
                 "one-frame ambiguity (inside two or more gates, inside none, a moving object in a gate, or clear)."
                 "\n\n"
                 f"{dtable}\n")
    return body


ENTRY = Entry(name="agent-comparison", kind="reproduce", run=run, add_options=add_options, check=check,
              has_plot=False,
              description="agents on the same held-out episodes (the learned policies against nn and jcbb)",
              sizes={"seeds": (list(range(10000, 10050)), [0, 1])})
