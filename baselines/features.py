"""Numpy side of the learned policies (no torch): the rival feature and the observation wrapper that adds it.

The env's observation names no landmark, so a measurement cannot see that another measurement of its frame wants
the same landmark. The *rival* feature says so without naming landmarks (it is unchanged by any relabelling or
reordering of the map): for candidate k of measurement i, how many other measurements of the same frame have that
same landmark among their candidates, and how many of those are closer to it (smaller d2). It is computed from the
``cand_cols`` that :func:`slam_gym.observation.encode_observation` returns next to the observation.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from slam_gym.observation import encode_observation

__all__ = ["rival_features", "echo_features", "echo_points", "echo_pairs", "RivalFeatureWrapper", "RIVAL_KEY",
           "ECHO_KEY", "CLAMP"]

RIVAL_KEY = "cand_rival"
ECHO_KEY = "meas_echo"
CLAMP = 3  # rival counts are clipped to this and divided by it


def rival_features(obs: dict, cand_cols: np.ndarray) -> np.ndarray:
    """(M, K, 2) float32: [other same-frame measurements sharing the candidate, of those the closer ones] / CLAMP.

    Parameters
    ----------
    obs : the observation dict of :func:`slam_gym.observation.encode_observation` (uses ``meas`` age and ``cand_d2``)
    cand_cols : (M, K) landmark column of each candidate slot, -1 where empty
    """
    M, K = cand_cols.shape
    out = np.zeros((M, K, 2), dtype=np.float32)
    i, k = np.nonzero(cand_cols >= 0)
    if i.size < 2:
        return out
    col = cand_cols[i, k]
    age = obs["meas"][i, 2]
    d2 = obs["cand_d2"][i, k]
    same = (col[:, None] == col[None, :]) & (age[:, None] == age[None, :]) & (i[:, None] != i[None, :])
    closer = same & (d2[None, :] < d2[:, None])
    out[i, k, 0] = np.minimum(same.sum(1), CLAMP) / CLAMP
    out[i, k, 1] = np.minimum(closer.sum(1), CLAMP) / CLAMP
    return out


def echo_features(problem, max_measurements: int, pairs=None) -> np.ndarray:
    """(M, 2) float32: does a pending measurement of another frame land where this one does?

    The two-frame compatibility test of MDA's track initiation (Wijesoma, Perera and Adams 2006, eq. 26-28; the
    ``new_needs_second_frame`` option of :mod:`agents.mda`), for every pair of pending measurements of different
    frames, label-free: each measurement i is turned into a point ``m_i = g(x_i, z_i)`` by the sensor's inverse model
    from the pose mean of its own frame, with covariance ``C_i = G_x P_i G_x^T + G_z R G_z^T`` (``P_i`` its frame's
    pose covariance), and the pair's distance is ``d2_ij = (m_i - m_j)^T (C_i + C_j)^-1 (m_i - m_j)`` (the poses'
    cross-covariance is left out). Columns: the number of other-frame measurements with ``d2_ij <= gate`` (clipped
    to CLAMP, over CLAMP) and the smallest ``d2_ij / gate`` (clipped to 2; 2 when there is none). A landmark's
    first return has such an echo in the next frame; clutter does not.

    ``pairs``: the function that fills the rows of the pending measurements from their points, ``pairs(m, C, frames,
    gate, clamp, out)``; None: :func:`echo_pairs`, the numpy reference. :func:`baselines.compiled.echo_features`
    passes its compiled loop (the default path of the learned agents).
    """
    out = np.zeros((max_measurements, 2), dtype=np.float32)
    out[:, 1] = 2.0
    points = echo_points(problem, max_measurements)
    if points is not None:
        m, C, frames = points
        (pairs or echo_pairs)(m, C, frames, float(problem.gate), CLAMP, out)
    return out


def echo_pairs(m, C, frames, gate: float, clamp: int, out) -> None:
    """Rows 0..n-1 of ``out`` (:func:`echo_features`'s columns) from the points m (n, 2), their covariances C
    (n, 2, 2) and their frames (n,), for a finite gate; a pair whose S = C_i + C_j has det S <= 0 is left out."""
    n = frames.shape[0]
    other = frames[:, None] != frames[None, :]
    dm = m[:, None, :] - m[None, :, :]
    S = C[:, None] + C[None, :]
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    d2 = (S[..., 1, 1] * dm[..., 0] ** 2 - 2 * S[..., 0, 1] * dm[..., 0] * dm[..., 1]
          + S[..., 0, 0] * dm[..., 1] ** 2) / np.where(det > 0, det, np.inf)
    d2 = np.where(other & (det > 0), d2, np.inf)
    out[:n, 0] = np.minimum(np.count_nonzero(d2 <= gate, axis=1), clamp) / clamp
    out[:n, 1] = np.minimum(d2.min(axis=1) / gate, 2.0)


def echo_points(problem, max_measurements: int):
    """The inverse-sensor points of :func:`echo_features` for the first min(n, M) pending measurements: (m (n, 2),
    C (n, 2, 2), frames (n,)), or None where fewer than two measurements or a single frame leave no pair to test."""
    n = min(problem.n_measurements, max_measurements)
    if n < 2:
        return None
    frames = problem.z_frame[:n]
    if np.all(frames == frames[0]):
        return None
    sm = problem.sensor_model
    x, P, R = problem.state_mean, problem.state_cov, problem.R
    m = np.empty((n, 2))
    C = np.empty((n, 2, 2))
    for f in np.unique(frames):
        rows = np.flatnonzero(frames == f)
        pi = problem.z_pose_index[rows[0]]
        mf, Gx, Gz = sm.inverse(x[pi], problem.z[rows])
        m[rows] = mf
        C[rows] = Gx @ P[np.ix_(pi, pi)] @ np.swapaxes(Gx, 1, 2) + Gz @ R @ np.swapaxes(Gz, 1, 2)
    return m, C, frames


class RivalFeatureWrapper(gym.ObservationWrapper):
    """Adds ``cand_rival`` (M, K, 2) to a slam-gym observation (see :func:`rival_features`), and with ``echo``
    ``meas_echo`` (M, 2) (see :func:`echo_features`)."""

    def __init__(self, env: gym.Env, echo: bool = False):
        super().__init__(env)
        base = env.unwrapped
        self._M, self._K = base.M, base.K
        self.echo = bool(echo)
        space = dict(env.observation_space.spaces)
        space[RIVAL_KEY] = spaces.Box(0.0, 1.0, (self._M, self._K, 2), np.float32)
        if self.echo:
            space[ECHO_KEY] = spaces.Box(0.0, 2.0, (self._M, 2), np.float32)
        self.observation_space = spaces.Dict(space)

    def observation(self, observation):
        problem = self.env.unwrapped.problem
        _, cols = encode_observation(problem, self._M, self._K)
        out = dict(observation)
        out[RIVAL_KEY] = rival_features(observation, cols)
        if self.echo:
            out[ECHO_KEY] = echo_features(problem, self._M)
        return out

    def action_masks(self) -> np.ndarray:
        return self.env.unwrapped.action_masks()
