"""Every registered agent on the recorded data sets: UTIAS MRCLAM 7 (all five robots) and Victoria Park.

Writes, in ``--out`` (default ``results/real_data``):

- ``results.csv``: one row per (data set, robot, agent): pose RMSE (MRCLAM against Vicon, Victoria Park against the
  GPS fixes within 25 ms of a scan, position only), association TPR / TNR / missed (MRCLAM: against the barcodes;
  Victoria Park: TNR against the added clutter, TPR against the reference identities, see
  ``slam_gym.recorded.ReferenceAssociations``), final-map GOSPA (MRCLAM, c = 1 m; none on Victoria Park), NEES,
  the agent's own ms per step and the whole step's wall time (Victoria Park: the first agent's also computes the
  reference identities);
- ``mrclam_paths.png`` and ``victoria_park_paths.png``: the estimated paths over the truth (``paths.npz``: the
  paths themselves, keyed ``"<data set>|<robot>|<agent>"``).

Two rows per data set are not agents but checks of the models and conventions: ``dead-reckoning`` (the inputs alone,
through the env's motion model and zero-order hold) and, on MRCLAM, ``known-map-ekf`` (EKF localisation against the
Vicon landmark map with the barcode associations: what the motion and sensor models reach when the map is known).

Usage::

    python scripts/evaluate_real_data.py [--agents oracle nn ...] [--episode-steps N] [--out DIR] [--data-dir DIR]

Without ``--agents``: every registered agent but ``random``. An agent that fails is reported in the ``error`` column
and the run goes on.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
import traceback
from pathlib import Path

import gymnasium as gym
import numpy as np

import agents
import slam_gym  # noqa: F401  (registers the env ids)
from slam_gym import datasets
from slam_gym.evaluation import run_episode
from slam_gym.models import wrap_angle
from slam_gym.recorded import known_map_localisation

COLUMNS = ("dataset", "robot", "agent", "seed", "steps", "pos_rmse", "heading_rmse", "assoc_tpr", "assoc_tnr",
           "missed_assoc_pct", "gospa", "nees", "ms_per_step", "wall_ms_per_step", "estimator", "note", "error")


class _Recorder:
    """Forwards to an agent and records the poses of its own estimate (agents with ``estimate()``)."""

    def __init__(self, agent):
        self._agent = agent
        self.poses: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self._agent, name)

    def estimate(self):
        pose, landmarks = self._agent.estimate()
        self.poses.append(np.asarray(pose, dtype=float).copy())
        return pose, landmarks


def _wrap_agent(agent):
    return _Recorder(agent) if callable(getattr(agent, "estimate", None)) else agent


def _rmse(est: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    ok = np.isfinite(truth[:, 0])
    pos = float(np.sqrt(np.mean(np.sum((est[ok, :2] - truth[ok, :2]) ** 2, axis=1)))) if ok.any() else math.nan
    okh = np.isfinite(truth[:, 2])
    head = float(np.sqrt(np.mean(wrap_angle(est[okh, 2] - truth[okh, 2]) ** 2))) if okh.any() else math.nan
    return pos, head


def dead_reckoning(source) -> np.ndarray:
    """(K, 3) poses from the inputs alone (the source's segments through its motion model)."""
    x = source.initial_pose.copy()
    out = [x.copy()]
    for k in range(1, source.n_frames):
        for u, dt in zip(source.controls[source.seg_start[k]:source.seg_start[k + 1]],
                         source.dts[source.seg_start[k]:source.seg_start[k + 1]]):
            x = source.motion_model.predict(x, u, dt)[0]
        out.append(x.copy())
    return np.array(out)


def _check_rows(dataset, robot, env) -> list[dict]:
    src, sc = env.source, env.scenario
    truth = src.true_poses
    rows = []
    t0 = time.perf_counter()
    pos, head = _rmse(dead_reckoning(src), truth)
    rows.append(dict(dataset=dataset, robot=robot, agent="dead-reckoning", steps=src.n_frames, pos_rmse=pos,
                     heading_rmse=head, wall_ms_per_step=1000 * (time.perf_counter() - t0) / src.n_frames))
    if src.landmarks is not None:
        t0 = time.perf_counter()
        poses, rej = known_map_localisation(src)
        pos, head = _rmse(poses, truth)
        rows.append(dict(dataset=dataset, robot=robot, agent="known-map-ekf", steps=src.n_frames, pos_rmse=pos,
                         heading_rmse=head, note=f"{100 * rej:.2f}% of landmark detections outside the gate",
                         wall_ms_per_step=1000 * (time.perf_counter() - t0) / src.n_frames))
    return rows, {"dead-reckoning": dead_reckoning(src)}


def evaluate(env_id: str, dataset: str, robot, agent_names, seed, env_kwargs, writer, paths):
    env = gym.make(env_id, **env_kwargs)
    base = env.unwrapped
    rows, extra = _check_rows(dataset, robot, base)
    for row in rows:
        writer(row)
    paths[(dataset, robot)] = {"truth": base.source.true_poses.copy(), "landmarks": base.source.landmarks, **extra}
    for name in agent_names:
        row = dict(dataset=dataset, robot=robot, agent=name, seed=seed)
        t0 = time.perf_counter()
        try:
            agent = _wrap_agent(agents.make(name))
            result = run_episode(env, agent, seed)
            wall = time.perf_counter() - t0
            row.update({k: result.get(k) for k in COLUMNS if k in result})
            row["wall_ms_per_step"] = 1000 * wall / max(result["steps"], 1)
            own = isinstance(agent, _Recorder) and agent.poses
            path = np.array(agent.poses) if own else np.array(base.est_path)
            paths[(dataset, robot)][name] = path
        except Exception as exc:  # an agent in progress elsewhere must not stop the evaluation
            row["error"] = f"{type(exc).__name__}: {exc}"
            traceback.print_exc(file=sys.stderr)
        writer(row)
    env.close()


def _plot(paths, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def draw(ax, entry, title, limits=None):
        truth = entry["truth"]
        ok = np.isfinite(truth[:, 0])
        style = "k." if np.isnan(truth[:, 2]).all() else "k-"
        ax.plot(truth[ok, 0], truth[ok, 1], style, ms=1.5, lw=1.0, label="truth (GPS)" if style == "k." else
                "truth (Vicon)")
        if entry.get("landmarks") is not None:
            lm = entry["landmarks"]
            ax.plot(lm[:, 0], lm[:, 1], "x", color="0.4", ms=5, label="true landmarks")
        colours = iter([c for i, c in enumerate(plt.cm.tab10.colors) if i != 7] + list(plt.cm.Dark2.colors) * 4)
        for name, path in entry.items():
            if name in ("truth", "landmarks") or path is None or len(path) == 0:
                continue
            if name == "dead-reckoning":
                ax.plot(path[:, 0], path[:, 1], ":", lw=0.8, color="0.6", label=name)
            else:
                ax.plot(path[:, 0], path[:, 1], "-", lw=0.8, alpha=0.85, label=name, color=next(colours))
        ax.set_aspect("equal", adjustable="box" if limits else "datalim")
        if limits:
            ax.set_xlim(*limits[0])
            ax.set_ylim(*limits[1])
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")

    mr = sorted(k for k in paths if k[0] == "mrclam7")
    if mr:
        fig, axes = plt.subplots(1, len(mr), figsize=(3.6 * len(mr), 6.0), squeeze=False)
        for ax, key in zip(axes[0], mr):
            draw(ax, paths[key], f"MRCLAM 7, robot {key[1]}", limits=((-2.5, 6.5), (-6.5, 6.5)))
        axes[0][-1].legend(fontsize=6, loc="lower right")
        fig.tight_layout()
        fig.savefig(out / "mrclam_paths.png", dpi=130)
        plt.close(fig)
    if ("victoria_park", "") in paths:
        fig, ax = plt.subplots(figsize=(8, 8))
        draw(ax, paths[("victoria_park", "")], "Victoria Park: estimated laser paths over GPS")
        ax.legend(fontsize=7, loc="upper left")
        fig.tight_layout()
        fig.savefig(out / "victoria_park_paths.png", dpi=130)
        plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="*", default=None, help="agent names (default: all registered but random)")
    parser.add_argument("--robots", nargs="*", type=int, default=list(datasets.MRCLAM_ROBOTS),
                        choices=list(datasets.MRCLAM_ROBOTS), metavar="ROBOT",
                        help=f"MRCLAM robots, {datasets.MRCLAM_ROBOTS.start}..{datasets.MRCLAM_ROBOTS.stop - 1}")
    parser.add_argument("--datasets", nargs="*", default=["mrclam", "victoria_park"],
                        choices=["mrclam", "victoria_park"])
    parser.add_argument("--episode-steps", type=int, default=None, help="limit each episode (default: whole logs)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", default=None, help="data directory (default: SLAM_GYM_DATA)")
    parser.add_argument("--out", default="results/real_data")
    args = parser.parse_args(argv)
    names = args.agents if args.agents is not None else [n for n in agents.names() if n != "random"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    common = {"data_dir": args.data_dir}
    if args.episode_steps is not None:
        common["episode_steps"] = args.episode_steps
    rows: list[dict] = []
    csv_path = out / "results.csv"

    def write(row):
        full = {c: row.get(c, "") for c in COLUMNS}
        rows.append(full)
        with open(csv_path, "w", newline="") as f:  # rewritten after every row: a crash keeps what is done
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            w.writerows(rows)
        shown = {k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in full.items() if v not in ("", None)}
        print(shown, flush=True)

    paths: dict = {}
    if "mrclam" in args.datasets:
        for robot in args.robots:
            evaluate("SlamGym/Mrclam-v0", "mrclam7", robot, names, args.seed, dict(common, robot=robot), write, paths)
    if "victoria_park" in args.datasets:
        evaluate("SlamGym/VictoriaPark-v0", "victoria_park", "", names, args.seed, common, write, paths)
    np.savez_compressed(out / "paths.npz", **{f"{d}|{r}|{name}": np.asarray(v, dtype=float)
                                              for (d, r), entry in paths.items() for name, v in entry.items()
                                              if v is not None})
    _plot(paths, out)
    print(f"wrote {csv_path}, paths.npz and the path figures in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
