"""Milliseconds per PHD-SLAM filter step on the synthetic world, and what dominates the profile (a benchmark, not a
test).

The frames come from the env's own source (SlamGym/PhdSynthetic-v0, seed 1: the spec's generator), generated before
timing, so only the filter's ``step`` is timed (all particles, estimate, resampling): no env, no back-end. The filter
is the agent's own (``agent.filter`` of the ``--variant`` agent, with the paper's settings: ``env_models=False``),
restarted for each repeat. Each N is run ``--repeats`` times on the same frames and the best repeat is reported (the
least disturbed by whatever else runs on the machine), as wall and CPU milliseconds per step, with the mean over
repeats. One BLAS thread. Each phd3 figure is printed beside its target (:data:`TARGETS_MS`: CPU ms per step on the
2-core machine, issue 16; the authors' C code, compiled as a MEX file, on a machine of the same kind: 0.44 ms at
N = 1 and 3.86 ms at N = 10). Writes ``bench_phd.csv``, ``bench_phd.md`` and, unless ``--no-profile``,
``profile.txt``.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from pathlib import Path

import numpy as np

from . import Entry
from .common import ints_arg, markdown_table, one_blas_thread, positive_int, write_csv, write_markdown

__all__ = ["ENTRY", "run", "synthetic_frames", "phd_filter", "time_filter", "profile"]

ENV_ID = "SlamGym/PhdSynthetic-v0"
#: phd3's targets, CPU ms per step by N (best repeat, one BLAS thread, the 2-core machine)
TARGETS_MS = {1: 0.3, 10: 2.5, 100: 25.0}
FILTER_SEED = 2  #: seed of the filter's generator


def synthetic_frames(steps: int, seed: int = 1, **env_kwargs):
    """The first ``steps`` frames of SlamGym/PhdSynthetic-v0 for a seed, as (controls, dts, z) each, the start pose,
    and the env's first association problem (``env_kwargs``: scenario overrides for ``gym.make``, e.g.
    ``clutter_rate``)."""
    import gymnasium as gym

    env = gym.make(ENV_ID, episode_steps=steps, **env_kwargs).unwrapped
    env.reset(seed=seed)
    first_problem = env.problem  # a snapshot: the frames below restart the source
    src = env.source
    fr = src.reset(np.random.default_rng(seed))
    frames = [(np.empty((0, 2)), np.empty(0), fr.z)]
    while (fr := src.next()) is not None:
        frames.append((fr.controls, fr.control_dts, fr.z))
    return frames, src.initial_pose.copy(), first_problem


def phd_filter(variant: str, n_particles: int, problem):
    """The filter of the ``variant`` agent (by registered name) with N particles and the paper's settings, built by
    the agent at its first problem."""
    from .. import registry

    agent = registry.make(variant, n_particles=n_particles, env_models=False)
    agent.reset(seed=FILTER_SEED)
    agent.act(problem)
    return agent.filter


def time_filter(f, frames, start, seed: int = FILTER_SEED) -> tuple[float, float]:
    """Wall and CPU ms per step of one run of filter ``f`` (restarted at ``start``) over the frames."""
    f.reset(start, np.random.default_rng(seed))
    t0, c0 = time.perf_counter(), time.process_time()
    for controls, dts, z in frames:
        f.step(controls, dts, z)
    return 1e3 * (time.perf_counter() - t0) / len(frames), 1e3 * (time.process_time() - c0) / len(frames)


def profile(f, frames, start, top: int = 25) -> str:
    """cProfile of one run of filter ``f`` over the frames: the ``top`` entries by own time, then by cumulative."""
    f.reset(start, np.random.default_rng(FILTER_SEED))
    pr = cProfile.Profile()
    pr.enable()
    for controls, dts, z in frames:
        f.step(controls, dts, z)
    pr.disable()
    buf = io.StringIO()
    st = pstats.Stats(pr, stream=buf)
    st.sort_stats("tottime").print_stats(top)
    st.sort_stats("cumulative").print_stats(top)
    return buf.getvalue()



def _against(cpu_ms: float, target: float | None) -> str:
    """A figure beside its target: ``<= 0.3: met`` or ``<= 0.3: missed by 40%``; ``-`` without a target."""
    if target is None:
        return "-"
    return f"<= {target:g}: " + ("met" if cpu_ms <= target else f"missed by {100.0 * (cpu_ms / target - 1.0):.0f}%")


def add_options(p) -> None:
    p.add_argument("--steps", type=positive_int, default=None, help="frames to time")
    p.add_argument("--particles", type=ints_arg, default=None, help="comma-separated N values")
    p.add_argument("--repeats", type=positive_int, default=None, help="runs per N; the best is reported")
    p.add_argument("--variant", default="phd3", help="the PHD agent whose filter is timed (phd1, phd2b, phd3)")
    p.add_argument("--profile-particles", type=positive_int, default=1, help="N of the profiled run")
    p.add_argument("--no-profile", action="store_true", help="no cProfile run")
    p.add_argument("--clutter-rate", type=float, default=None, help="clutter per frame (default: the world's 5)")


def run(out_dir: Path, quick: bool, *, command: str | None = None, steps: int, particles, repeats: int, variant: str,
        profile_particles: int, no_profile: bool, clutter_rate) -> dict:
    env_kwargs = {} if clutter_rate is None else {"clutter_rate": clutter_rate}
    frames, start, problem = synthetic_frames(steps, **env_kwargs)
    n_meas = float(np.mean([z.shape[0] for _, _, z in frames]))
    rows = []
    prof = None
    with one_blas_thread():
        for N in particles:
            f = phd_filter(variant, N, problem)
            res = np.array([time_filter(f, frames, start) for _ in range(repeats)])
            best = res[np.argmin(res[:, 1])]
            mean = res.mean(axis=0)
            target = TARGETS_MS.get(N) if variant == "phd3" else None
            rows.append(dict(variant=variant, particles=N, steps=len(frames), measurements_per_step=n_meas,
                             repeats=repeats, wall_ms_best=best[0], cpu_ms_best=best[1], wall_ms_mean=mean[0],
                             cpu_ms_mean=mean[1], target_cpu_ms="" if target is None else target))
            print(f"{N:>5}{best[0]:>9.3f} ({mean[0]:.3f}){best[1]:>9.3f} ({mean[1]:.3f})  {_against(best[1], target)}",
                  flush=True)
        if not no_profile:
            prof = profile(phd_filter(variant, profile_particles, problem), frames, start)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "bench_phd.csv", rows)
    table = markdown_table(["N", "wall ms/step (mean)", "CPU ms/step (mean)", "CPU target"],
                           [[r["particles"], f"{r['wall_ms_best']:.3f} ({r['wall_ms_mean']:.3f})",
                             f"{r['cpu_ms_best']:.3f} ({r['cpu_ms_mean']:.3f})",
                             _against(r["cpu_ms_best"], r["target_cpu_ms"] or None)] for r in rows])
    body = (f"# PHD-SLAM filter step: {variant}\n\n{ENV_ID} seed 1, {len(frames)} steps ({n_meas:.1f} "
            f"measurements a step), the filter alone, best of {repeats} (mean in brackets), one BLAS thread "
            f"(bench_phd.csv).\n\n{table}\n")
    if prof is not None:
        (out / "profile.txt").write_text(prof)
        body += f"\ncProfile of one run with N = {profile_particles}: profile.txt\n"
    write_markdown(out / "bench_phd.md", body, command or "")
    print(body)
    return {"rows": rows, "profile": prof}


ENTRY = Entry(name="phd", kind="bench", run=run, add_options=add_options, has_plot=False,
              description="milliseconds per PHD-SLAM filter step on the synthetic world, and its profile",
              sizes={"steps": (300, 30), "particles": ([1, 10, 100], [1]), "repeats": (3, 1)})
