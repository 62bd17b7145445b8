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

__all__ = ["rival_features", "RivalFeatureWrapper", "RIVAL_KEY", "CLAMP"]

RIVAL_KEY = "cand_rival"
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


class RivalFeatureWrapper(gym.ObservationWrapper):
    """Adds ``cand_rival`` (M, K, 2) to a slam-gym observation (see :func:`rival_features`)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        self._M, self._K = base.M, base.K
        space = dict(env.observation_space.spaces)
        space[RIVAL_KEY] = spaces.Box(0.0, 1.0, (self._M, self._K, 2), np.float32)
        self.observation_space = spaces.Dict(space)

    def observation(self, observation):
        _, cols = encode_observation(self.env.unwrapped.problem, self._M, self._K)
        out = dict(observation)
        out[RIVAL_KEY] = rival_features(observation, cols)
        return out

    def action_masks(self) -> np.ndarray:
        return self.env.unwrapped.action_masks()
