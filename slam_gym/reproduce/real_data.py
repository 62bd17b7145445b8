"""Every registered agent on the recorded data sets: UTIAS MRCLAM (data set 7 unless another is named; all five
robots), Victoria Park, and any log registered in the data directory.

``slam-gym reproduce real-data [DATASET ...]`` with DATASET one of ``mrclam`` (data set 7), ``mrclam1`` ..
``mrclam9`` (an MRCLAM data set by number, in the layout of data set 7; one without pinned digests needs
``--allow-unpinned``, which the episodes' ``data_pinned`` = 0 records), ``victoria_park``, or the name of a log
registered in the data directory (:func:`slam_gym.recorded.register_log`); no data set named: ``mrclam`` and
``victoria_park``. Writes, in ``--out``:

- ``results.csv``: one row per (data set, robot, agent): pose RMSE (MRCLAM against Vicon, Victoria Park against the
  GPS fixes within 25 ms of a scan, position only), association TPR / TNR / missed (MRCLAM: against the barcodes;
  Victoria Park: TNR against the added clutter, TPR against the reference identities, see
  ``slam_gym.recorded.ReferenceAssociations``), final-map GOSPA (MRCLAM, c = 1 m; none on Victoria Park), NEES,
  the agent's own ms per step and the whole step's wall time (Victoria Park: the first agent's also computes the
  reference identities);
- ``mrclam_paths.png`` and ``victoria_park_paths.png``: the estimated paths over the truth (``paths.npz``: the
  paths themselves, keyed ``"<data set>|<robot>|<agent>"``);
- ``real_data.md``: the pose RMSE table, agents by data set and robot.

Two rows per data set are not agents but checks of the models and conventions: ``dead-reckoning`` (the inputs alone,
through the env's motion model and zero-order hold) and, on MRCLAM, ``known-map-ekf`` (EKF localisation against the
Vicon landmark map with the barcode associations: what the motion and sensor models reach when the map is known).

Without ``--agents``: every registered agent but ``random``. The PHD-SLAM family runs with its settings preset for the
env (``settings="mrclam"`` on MRCLAM, ``"victoria-park"`` on Victoria Park; :data:`slam_gym.leaderboard.grid.PHD_SETTINGS`,
the ``agent_settings`` column). An agent that fails is reported in the ``error`` column and the run goes on.
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from ..models import wrap_angle
from . import Entry
from .common import (FlattenLists, agents_arg, markdown_table, positive_int, pyplot, save_figure, write_csv,
                     write_markdown)

__all__ = ["ENTRY", "run", "evaluate", "dead_reckoning", "known_map_localisation", "COLUMNS", "DATASETS"]

COLUMNS = ("dataset", "robot", "agent", "agent_settings", "seed", "steps", "pos_rmse", "heading_rmse", "assoc_tpr",
           "assoc_tnr", "missed_assoc_pct", "gospa", "nees", "ms_per_step", "wall_ms_per_step", "estimator",
           "data_pinned", "note", "error")
DATASETS = ("mrclam", "victoria_park")  #: the data sets played when none is named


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


def known_map_localisation(source, gate_probability: float = 0.9999):
    """EKF localisation against the source's true landmark map with the truth associations: a check of the models.

    What the motion and sensor models reach on the data when association and map are known (MRCLAM): the source's
    inputs through its motion model, each landmark detection (truth origin >= 0) as a range-bearing update with the
    scenario's R, Q and pose noise (Joseph form); a detection outside the chi-square gate is rejected (the data's
    gross outliers). No clutter is used and nothing random is drawn.

    Parameters
    ----------
    source : a recorded source with map truth (:class:`slam_gym.recorded.RecordedSource` with ``landmarks``)
    gate_probability : the chi-square gate's probability (2 dof)

    Returns
    -------
    poses : (K, 3) the pose after each frame's update
    rejected : float, the fraction of landmark detections outside the gate
    """
    if source.landmarks is None:
        raise ValueError("known_map_localisation needs a source with map truth (landmarks)")
    sc = source.scenario
    R, Q, Qn = sc.R, sc.Q, np.diag(np.square(sc.pose_noise))
    gate = chi2.ppf(gate_probability, 2)
    x, P = source.initial_pose.copy(), np.zeros((3, 3))
    poses, rejected, used = np.empty((source.n_frames, 3)), 0, 0
    for k in range(source.n_frames):
        s0, s1 = source.seg_start[k], source.seg_start[k + 1]
        for u, dt in zip(source.controls[s0:s1], source.dts[s0:s1]):
            x, F, Fu = source.motion_model.predict(x, u, dt)
            P = F @ P @ F.T + Fu @ Q @ Fu.T
        if s1 > s0:
            P = P + Qn
        z = source.detections[source.det_start[k]:source.det_start[k + 1]]
        for zi, oi in zip(z, source.frame_origins(k)):
            if oi < 0:
                continue
            zp, Hx, _ = source.sensor_model.measure(x, source.landmarks[oi][None])
            H = Hx[0]
            nu = source.sensor_model.residual(zi[None], zp)[0]
            S = H @ P @ H.T + R
            used += 1
            if nu @ np.linalg.solve(S, nu) > gate:
                rejected += 1
                continue
            K = np.linalg.solve(S, H @ P).T  # P H^T S^-1 (S and P symmetric)
            x = x + K @ nu
            IKH = np.eye(3) - K @ H
            P = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form
        poses[k] = x
    return poses, rejected / max(used, 1)


def _check_rows(dataset, robot, env) -> list[dict]:
    src = env.source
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


#: the agents this process has warmed up (:func:`slam_gym.evaluation.play_warm_up`)
_WARMED: set[str] = set()


def evaluate(env_id: str, dataset: str, robot, agent_names, seed, env_kwargs, writer, paths) -> None:
    """The check rows and one row per agent on one recorded env; each row goes to ``writer``, the paths to
    ``paths[(dataset, robot)]`` (an agent with its own estimate: its poses, else the back-end's). The first time this
    process meets an agent, a separate instance of it plays the first steps untimed first
    (:func:`slam_gym.evaluation.play_warm_up`), so that its first log's ms_per_step does not include loading its
    compiled kernels."""
    import gymnasium as gym

    from .. import registry
    from ..evaluation import play_warm_up, run_episode
    from ..leaderboard.grid import phd_settings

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
            settings = phd_settings(env_id).get(name, {})
            agent = registry.make(name, **settings)
            if name not in _WARMED:  # untimed, its own instance: the kernels load here, not in the first log's time
                try:
                    play_warm_up(env, registry.make(name, **settings), seed)
                    _WARMED.add(name)
                except Exception:  # noqa: BLE001  (the timed episode below meets the same error, or plays untouched)
                    pass
            row["agent_settings"] = ", ".join(f"{k}={v}" for k, v in settings.items())
            own = callable(getattr(agent, "estimate", None))
            poses: list[np.ndarray] = []

            def record(rec, agent=agent, poses=poses):  # the agent's own pose after each of its decisions
                poses.append(np.asarray(agent.estimate()[0], dtype=float).copy())

            result = run_episode(env, agent, seed, on_step=record if own else None)
            wall = time.perf_counter() - t0
            row.update({k: result.get(k) for k in COLUMNS if k in result})
            row["wall_ms_per_step"] = 1000 * wall / max(result["steps"], 1)
            paths[(dataset, robot)][name] = np.array(poses) if own and poses else np.array(base.est_path)
        except Exception as exc:  # an agent in progress elsewhere must not stop the evaluation
            row["error"] = f"{type(exc).__name__}: {exc}"
            traceback.print_exc(file=sys.stderr)
        writer(row)
    env.close()


def _plot(paths, out: Path) -> list[str]:
    """One figure per data set of ``paths``; returns the file names written."""
    plt = pyplot()
    written = []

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

    for dataset in dict.fromkeys(k[0] for k in paths):
        if dataset.startswith("mrclam"):
            mr = sorted(k for k in paths if k[0] == dataset)
            fig, axes = plt.subplots(1, len(mr), figsize=(3.6 * len(mr), 6.0), squeeze=False)
            for ax, key in zip(axes[0], mr):
                draw(ax, paths[key], f"MRCLAM {dataset[len('mrclam'):]}, robot {key[1]}",
                     limits=((-2.5, 6.5), (-6.5, 6.5)))
            axes[0][-1].legend(fontsize=6, loc="lower right")
            written.append("mrclam_paths.png" if dataset == "mrclam7" else f"{dataset}_paths.png")
            save_figure(fig, out / written[-1], dpi=130)
        else:
            fig, ax = plt.subplots(figsize=(8, 8))
            title = ("Victoria Park: estimated laser paths over GPS" if dataset == "victoria_park"
                     else f"{dataset}: estimated paths over the truth")
            draw(ax, paths[(dataset, "")], title)
            ax.legend(fontsize=7, loc="upper left")
            written.append(f"{dataset}_paths.png")
            save_figure(fig, out / written[-1], dpi=130)
    return written


def add_options(p) -> None:
    p.add_argument("datasets", nargs="*", type=_dataset, default=None, metavar="DATASET",
                   help="mrclam (data set 7), mrclam1..mrclam9, victoria_park, or a registered log's name "
                        f"(default: {' and '.join(DATASETS)}; with --quick: mrclam)")
    p.add_argument("--allow-unpinned", action="store_true",
                   help="read an MRCLAM data set without pinned digests (unverified; recorded as data_pinned = 0)")
    p.add_argument("--agents", type=agents_arg, nargs="+", action=FlattenLists, default=None,
                   help="agent names (default: all registered but random; with --quick: nn, oracle)")
    p.add_argument("--robots", type=_robot, nargs="+", default=None, metavar="ROBOT",
                   help="MRCLAM robots, 1..5 (default: all; with --quick: 1)")
    p.add_argument("--episode-steps", type=positive_int, default=None,
                   help="limit each episode (default: whole logs; with --quick: 40)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data-dir", default=None, help="data directory (default: SLAM_GYM_DATA)")


def _dataset(text: str) -> str:
    """A DATASET argument: ``mrclam`` (data set 7), ``mrclam<N>`` (N in 1..9), ``victoria_park``, or a name that is
    looked up among the registered logs when the run starts."""
    import argparse
    import re

    from ..datasets import MRCLAM_NUMBERS

    m = re.fullmatch(r"mrclam(\d*)", text)
    if m:
        if m.group(1) and int(m.group(1)) not in MRCLAM_NUMBERS:
            raise argparse.ArgumentTypeError(f"MRCLAM data sets are mrclam{MRCLAM_NUMBERS.start}.."
                                             f"mrclam{MRCLAM_NUMBERS.stop - 1}, got {text!r}")
        return f"mrclam{m.group(1) or 7}"
    if text == "victoria_park" or re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", text):
        return text
    raise argparse.ArgumentTypeError(f"the data sets are mrclam, mrclam1..mrclam9, victoria_park or a registered "
                                     f"log's name, got {text!r}")


def _robot(text: str) -> int:
    import argparse

    from ..datasets import MRCLAM_ROBOTS

    if not text.isdigit() or int(text) not in MRCLAM_ROBOTS:
        raise argparse.ArgumentTypeError(f"MRCLAM robots are {MRCLAM_ROBOTS.start}..{MRCLAM_ROBOTS.stop - 1}, "
                                         f"got {text!r}")
    return int(text)


def run(out_dir: Path, quick: bool, *, command: str | None = None, datasets, agents, robots, episode_steps, seed: int,
        data_dir, allow_unpinned: bool = False) -> dict:
    from .. import registry
    from ..datasets import MRCLAM_ROBOTS
    from ..recorded import registered_logs

    # --quick: one robot, two agents, 40 steps; anything named explicitly is kept
    datasets = [_dataset(d) for d in (datasets or (["mrclam"] if quick else DATASETS))]
    logs = [d for d in datasets if not d.startswith("mrclam") and d != "victoria_park"]
    if logs:
        known = registered_logs(data_dir)
        unknown = [d for d in logs if d not in known]
        if unknown:
            raise ValueError(f"no data set or registered log {unknown}; the data sets are mrclam, mrclam1..mrclam9 "
                             f"and victoria_park, the registered logs {sorted(known)}")
    names = list(agents) if agents else (["nn", "oracle"] if quick else [n for n in registry.names() if n != "random"])
    robots = list(robots) if robots else ([1] if quick else list(MRCLAM_ROBOTS))
    if episode_steps is None and quick:
        episode_steps = 40
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    common = {"data_dir": data_dir}
    if episode_steps is not None:
        common["episode_steps"] = episode_steps
    rows: list[dict] = []
    csv_path = out / "results.csv"

    def write(row):
        full = {c: row.get(c, "") for c in COLUMNS}
        rows.append(full)
        write_csv(csv_path, rows, COLUMNS)  # rewritten after every row: a crash keeps what is done
        shown = {k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in full.items() if v not in ("", None)}
        print(shown, file=sys.stderr, flush=True)

    paths: dict = {}
    for dataset in dict.fromkeys(datasets):
        if dataset.startswith("mrclam"):
            number = int(dataset[len("mrclam"):])
            mrclam = dict(common, dataset=number) | ({"allow_unpinned": True} if allow_unpinned else {})
            for robot in robots:
                evaluate("SlamGym/Mrclam-v0", dataset, robot, names, seed, dict(mrclam, robot=robot), write, paths)
        elif dataset == "victoria_park":
            evaluate("SlamGym/VictoriaPark-v0", "victoria_park", "", names, seed, common, write, paths)
        else:
            evaluate("SlamGym/RecordedLog-v0", dataset, "", names, seed, dict(common, log=dataset), write, paths)
    np.savez_compressed(out / "paths.npz", **{f"{d}|{r}|{name}": np.asarray(v, dtype=float)
                                              for (d, r), entry in paths.items() for name, v in entry.items()
                                              if v is not None})
    figures = _plot(paths, out)
    body = markdown(rows, episode_steps, seed, figures)
    write_markdown(out / "real_data.md", body, command or "")
    print(body)
    return {"rows": rows}


def markdown(rows: list[dict], episode_steps, seed: int, figures: list[str]) -> str:
    """Pose RMSE [m], one row per agent (the checks first), one column per data set and robot; ``figures``: the
    plots' file names."""
    cols = list(dict.fromkeys((r["dataset"], r["robot"]) for r in rows))
    agents = list(dict.fromkeys(r["agent"] for r in rows))
    cell = {(r["dataset"], r["robot"], r["agent"]): r for r in rows}

    def fmt(r):
        if r is None:
            return "-"
        if r.get("error"):
            return "failed"
        v = r.get("pos_rmse")
        return "-" if v in ("", None) or (isinstance(v, float) and math.isnan(v)) else f"{v:.3g}"

    def title(d, rb):
        if d.startswith("mrclam"):
            return ("MRCLAM r" if d == "mrclam7" else f"MRCLAM {d[len('mrclam'):]} r") + str(rb)
        return "Victoria Park" if d == "victoria_park" else d

    head = ["agent"] + [title(d, rb) for d, rb in cols]
    table = markdown_table(head, [[a] + [fmt(cell.get((d, rb, a))) for d, rb in cols] for a in agents])
    length = "whole logs" if episode_steps is None else f"the first {episode_steps} steps"
    return (f"# Recorded data: pose RMSE [m]\n\nMRCLAM against Vicon, Victoria Park against the GPS fixes within "
            f"25 ms of a scan (the laser's position); {length}, seed {seed}. Every column of every row: "
            f"results.csv; the paths: {', '.join(figures) or 'none'}.\n\n" + table + "\n")


ENTRY = Entry(name="real-data", kind="reproduce", run=run, add_options=add_options,
              description="every agent on the recorded data sets, MRCLAM 7 (robots 1-5; another by number) and "
                          "Victoria Park, or a registered log")
