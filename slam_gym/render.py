"""Headless rendering (matplotlib, Agg) of the env: truth, estimate, map with covariance ellipses, current frame."""

from __future__ import annotations

import numpy as np


def _ellipse(mean, cov, n_std=2.0, n=40):
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.sqrt(np.maximum(vals, 0.0)) * n_std
    t = np.linspace(0, 2 * np.pi, n)
    pts = (vecs @ (vals[:, None] * np.vstack([np.cos(t), np.sin(t)]))).T
    return pts + mean


def render_frame(env, size=(6.0, 6.0), dpi=80) -> np.ndarray:
    """An (H, W, 3) uint8 picture of the env's current state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    b = env.backend
    lm = env.source.landmarks
    if lm is not None and len(lm):
        ax.plot(lm[:, 0], lm[:, 1], "x", color="0.5", ms=5, label="true landmarks")
    tp = np.array(env.true_path)
    if np.isfinite(tp[:, :2]).any():
        ax.plot(tp[:, 0], tp[:, 1], "k-", lw=1, label="true path")
    if env.est_path:
        ep = np.array(env.est_path)
        ax.plot(ep[:, 0], ep[:, 1], "b-", lw=1, label="estimate")
    means = b.landmark_means
    for c in range(means.shape[0]):
        idx = b.lm_idx[c]
        cov = b.P[np.ix_(idx, idx)]
        e = _ellipse(means[c], cov)
        colour = "r" if b.lm_confirmed[c] else "orange"
        ax.plot(e[:, 0], e[:, 1], "-", color=colour, lw=0.7)
        ax.plot(*means[c], ".", color=colour, ms=4)
    pose = b.pose
    z = b.pz
    if z.shape[0]:
        ang = pose[2] + z[:, 1]
        pts = pose[:2] + z[:, :1] * np.column_stack([np.cos(ang), np.sin(ang)])
        ax.plot(pts[:, 0], pts[:, 1], "g.", ms=4, label="pending measurements")
    e = _ellipse(pose[:2], b.P[:2, :2])
    ax.plot(e[:, 0], e[:, 1], "b-", lw=0.7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{env.scenario.name}  frame {b.frame}")
    ax.legend(loc="upper right", fontsize=6)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img
