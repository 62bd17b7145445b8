"""Test helper: the PHD-SLAM 3.0 synthetic world and its measurement generator (spec "Synthetic world").

Not part of ``slam_gym``: the env's own source is built elsewhere; this is the plain generator the spec describes,
used to run :class:`agents.phd.filter.PhdSlam` directly. Run as a script for RMSE and timing figures::

    .venv/bin/python tests/agents/phd/phd_synthetic_world.py --steps 300 --variant phd3 --seeds 3
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

from slam_gym.models import velocity_motion, wrap_angle

WORLD_FILE = Path("phd_synthetic") / "Environment_SLAM.mat"
R_STD = (0.8, math.radians(0.3))
Q_U_STD = (0.8, math.radians(0.5))


def find_world() -> Path | None:
    root = os.environ.get("SLAM_GYM_DATA")
    base = Path(root) if root else Path(__file__).resolve().parents[3].parent / "shared" / "data"
    path = base / WORLD_FILE
    return path if path.is_file() else None


@dataclass(frozen=True)
class World:
    landmarks: np.ndarray  # (160, 2) [m]
    controls: np.ndarray  # (4000, 2) true [v, w]
    x0: np.ndarray  # (3,)


def load_world(path: Path) -> World:
    mat = scipy.io.loadmat(str(path))
    lm = np.asarray(mat["Landmark_Groundtruth"], dtype=float)[:, 1:3]
    u = np.asarray(mat["Robot_Control"], dtype=float).T
    x0 = np.array([300.0, 400.0, math.radians(-5.0)])  # spec; equals Robot_Groundtruth[:, 0]
    return World(lm, u, x0)


@dataclass(frozen=True)
class Frame:
    odometry: np.ndarray  # (2,) noisy control taking the previous frame's pose to this one (zeros at k = 1)
    z: np.ndarray  # (n, 2) [range, bearing]
    origin: np.ndarray  # (n,) landmark index or -1 for clutter
    pose: np.ndarray  # (3,) true pose


def generate(world: World, n_steps: int, rng: np.random.Generator) -> list[Frame]:
    """Frames k = 1..n_steps by the spec's generator rules (dt = 1 s)."""
    x = world.x0.copy()
    frames = []
    for k in range(n_steps):
        if k > 0:
            x, _, _ = velocity_motion(x, world.controls[k - 1], 1.0)  # heading never wrapped
        d = world.landmarks - x[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - x[2])
        vis = np.flatnonzero((r <= 150.0) & (np.abs(b) <= math.pi / 2))
        n_c = rng.poisson(5.0)
        clutter = np.column_stack([150.0 * rng.random(n_c), math.pi * rng.random(n_c) - math.pi / 2])
        z = np.vstack([np.column_stack([r[vis], b[vis]]), clutter])
        origin = np.concatenate([vis, np.full(n_c, -1)])
        z = z + rng.standard_normal(z.shape) * np.array(R_STD)
        keep = rng.random(z.shape[0]) < 0.95
        z, origin = z[keep], origin[keep]
        z[:, 1] = wrap_angle(z[:, 1])
        odo = world.controls[k - 1] + np.array(Q_U_STD) * rng.standard_normal(2) if k > 0 else np.zeros(2)
        frames.append(Frame(odo, z, origin, x.copy()))
    return frames


def run(filt, world: World, frames: list[Frame], rng: np.random.Generator):
    """Run a PhdSlam over the frames; returns (position errors (K,), heading errors (K,), ms per step, outputs)."""
    filt.reset(world.x0, rng)
    pos_err, head_err, outs = [], [], []
    t0 = time.perf_counter()
    for k, fr in enumerate(frames):
        if k == 0:
            out = filt.step(np.empty((0, 2)), np.empty(0), fr.z)
        else:
            out = filt.step(fr.odometry[None], np.ones(1), fr.z)
        outs.append(out)
        pos_err.append(np.hypot(*(out["pose"][:2] - fr.pose[:2])))
        head_err.append(wrap_angle(out["pose"][2] - fr.pose[2]))
    ms = (time.perf_counter() - t0) / len(frames) * 1e3
    return np.array(pos_err), np.array(head_err), ms, outs


def main(argv=None):
    import argparse

    from agents.phd.filter import PhdSettings, PhdSlam

    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--variant", default="phd3")
    ap.add_argument("--particles", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    path = find_world()
    if path is None:
        raise SystemExit("synthetic world not found: set SLAM_GYM_DATA")
    world = load_world(path)
    for seed in range(1, args.seeds + 1):
        frames = generate(world, args.steps, np.random.default_rng(seed))
        filt = PhdSlam(PhdSettings.variant(args.variant, n_particles=args.particles))
        pe, he, ms, outs = run(filt, world, frames, np.random.default_rng(1000 + seed))
        print(
            f"seed {seed} {args.variant} N={args.particles}: pos RMSE {np.sqrt(np.mean(pe**2)):.3f} m, "
            f"heading RMSE {np.degrees(np.sqrt(np.mean(he**2))):.3f} deg, final pos err {pe[-1]:.2f} m, "
            f"map {len(outs[-1]['map'])}, {ms:.2f} ms/step"
        )


if __name__ == "__main__":
    main()
