"""Milliseconds per PHD-SLAM 3.0 filter step on the synthetic world, and what dominates the profile (a benchmark, not
a test).

    SLAM_GYM_DATA=../shared/data python scripts/bench_phd.py [--steps 300] [--particles 1,10,100] [--repeats 3]
        [--variant phd3] [--profile-particles 1] [--no-profile] [--clutter-rate R]

The frames come from the env's own source (SlamGym/PhdSynthetic-v0, seed 1: the spec's generator), generated before
timing, so only :meth:`agents.phd.filter.PhdSlam.step` is timed (all particles, estimate, resampling): no env, no
back-end. Each N is run ``--repeats`` times on the same frames and the best repeat is reported (the least disturbed by
whatever else runs on the machine), as wall and CPU milliseconds per step, with the mean over repeats. One BLAS
thread. The issue's target: N = 1 at most 1 ms per step on the 2-core machine (the authors' C code: 0.14 ms).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import cProfile
import io
import pstats
import time

import gymnasium as gym
import numpy as np

import slam_gym  # noqa: F401  (registers the env ids)
from agents.phd.filter import PhdSettings, PhdSlam


def synthetic_frames(steps: int, seed: int = 1, **env_kwargs):
    """(controls, dts, z) of the first ``steps`` frames of SlamGym/PhdSynthetic-v0 for a seed, and the start pose
    (``env_kwargs``: scenario overrides for ``gym.make``, e.g. ``clutter_rate``)."""
    env = gym.make("SlamGym/PhdSynthetic-v0", episode_steps=steps, **env_kwargs).unwrapped
    src = env.source
    fr = src.reset(np.random.default_rng(seed))
    frames = [(np.empty((0, 2)), np.empty(0), fr.z)]
    while (fr := src.next()) is not None:
        frames.append((fr.controls, fr.control_dts, fr.z))
    return frames, src.initial_pose.copy()


def time_filter(settings: PhdSettings, frames, start, seed: int = 2) -> tuple[float, float]:
    """Wall and CPU ms per step of one run over the frames."""
    f = PhdSlam(settings)
    f.reset(start, np.random.default_rng(seed))
    t0, c0 = time.perf_counter(), time.process_time()
    for controls, dts, z in frames:
        f.step(controls, dts, z)
    return 1e3 * (time.perf_counter() - t0) / len(frames), 1e3 * (time.process_time() - c0) / len(frames)


def profile(settings: PhdSettings, frames, start, top: int = 25) -> str:
    f = PhdSlam(settings)
    f.reset(start, np.random.default_rng(2))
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--particles", default="1,10,100")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--variant", default="phd3")
    ap.add_argument("--profile-particles", type=int, default=1)
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--clutter-rate", type=float, default=None, help="clutter per frame (default: the world's 5)")
    args = ap.parse_args()
    env_kwargs = {} if args.clutter_rate is None else {"clutter_rate": args.clutter_rate}
    frames, start = synthetic_frames(args.steps, **env_kwargs)
    n_meas = np.mean([z.shape[0] for _, _, z in frames])
    print(f"{args.variant} on SlamGym/PhdSynthetic-v0 seed 1, {len(frames)} steps ({n_meas:.1f} measurements/step), "
          f"best of {args.repeats} (mean in brackets)")
    print(f"{'N':>5}{'wall ms/step':>16}{'CPU ms/step':>16}")
    for N in (int(n) for n in args.particles.split(",")):
        s = PhdSettings.variant(args.variant, n_particles=N)
        res = np.array([time_filter(s, frames, start) for _ in range(args.repeats)])
        best = res[np.argmin(res[:, 1])]
        mean = res.mean(axis=0)
        print(f"{N:>5}{best[0]:>9.3f} ({mean[0]:.3f}){best[1]:>9.3f} ({mean[1]:.3f})", flush=True)
    if not args.no_profile:
        s = PhdSettings.variant(args.variant, n_particles=args.profile_particles)
        print(f"\ncProfile, N = {args.profile_particles}, {len(frames)} steps")
        print(profile(s, frames, start))


if __name__ == "__main__":
    main()
