"""The fixed-shape observation of an association problem: its space and its encoder.

:func:`encode_observation` turns an :class:`~slam_gym.problem.AssociationProblem` into the padded arrays with masks
that :class:`~slam_gym.env.SlamGymEnv` documents (Observation Space), through the env's kernels
(:mod:`slam_gym.kernels`: the numpy reference or the compiled kernel, the same values); :func:`observation_space` is
the ``Dict`` space they belong to.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from .kernels import select as select_kernels
from .problem import AssociationProblem

__all__ = ["encode_observation", "observation_space"]

_BIG = 1e6  # bound of the observation's unbounded quantities (values are clipped to it)


def observation_space(max_measurements: int, n_candidates: int, max_deferral: int) -> spaces.Dict:
    """The ``Dict`` space of the observation: M = ``max_measurements`` slots, K = ``n_candidates`` candidates per
    slot, ages up to ``max_deferral`` frames (the keys, shapes and units of :class:`~slam_gym.env.SlamGymEnv`)."""
    M, K = max_measurements, n_candidates
    f32 = np.float32
    big = _BIG
    meas_low = np.tile(np.array([0.0, -np.pi, 0.0], f32), (M, 1))
    meas_high = np.tile(np.array([big, np.pi, max_deferral], f32), (M, 1))
    return spaces.Dict({
        "meas": spaces.Box(meas_low, meas_high, (M, 3), f32),
        "meas_mask": spaces.Box(0, 1, (M,), np.int8),
        "cand_innov": spaces.Box(-big, big, (M, K, 2), f32),
        "cand_S": spaces.Box(-big, big, (M, K, 3), f32),
        "cand_d2": spaces.Box(0.0, big, (M, K), f32),
        "cand_confirmed": spaces.Box(0, 1, (M, K), np.int8),
        "cand_mask": spaces.Box(0, 1, (M, K), np.int8),
        "action_mask": spaces.Box(0, 1, (M, K + 3), np.int8),
        "pose_std": spaces.Box(0.0, big, (3,), f32),
        "map_size": spaces.Box(0.0, big, (2,), f32),
    })


def encode_observation(problem: AssociationProblem, max_measurements: int, n_candidates: int, kernels=None):
    """The fixed-shape observation of a problem, and the landmark column behind each candidate slot.

    Parameters
    ----------
    problem : the association problem
    max_measurements, n_candidates : M slots (the first M pending measurements) and K candidates per slot (the gated
        landmarks of smallest d2, nearest first)
    kernels : the implementation of the per-slot arrays (:func:`slam_gym.kernels.select`: None for the default,
        ``"numpy"``, ``"numba"``); the same values either way

    Returns
    -------
    obs : dict of arrays (see :class:`~slam_gym.env.SlamGymEnv`)
    cand_cols : (M, K) int, the landmark column of each candidate (-1 where empty)
    """
    meas, meas_mask, cand_cols, innov, Sflat, d2, conf, cmask, amask = select_kernels(kernels).encode(
        problem.z, problem.z_age, problem.can_defer, problem.d2, float(problem.gate), problem.innovation, problem.S,
        problem.landmark_confirmed, max_measurements, n_candidates, _BIG)
    pose_var = problem.state_cov.diagonal()[problem.pose_index]
    n_conf = int(np.count_nonzero(problem.landmark_confirmed))
    obs = {
        "meas": meas,
        "meas_mask": meas_mask,
        "cand_innov": innov,
        "cand_S": Sflat,
        "cand_d2": d2,
        "cand_confirmed": conf,
        "cand_mask": cmask,
        "action_mask": amask,
        "pose_std": np.minimum(np.sqrt(np.maximum(pose_var, 0.0)), _BIG).astype(np.float32),  # NaN kept
        "map_size": np.array([n_conf, problem.n_landmarks - n_conf], np.float32),
    }
    return obs, cand_cols
