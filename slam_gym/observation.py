"""The fixed-shape observation of an association problem: its space and its encoder.

:func:`encode_observation` turns an :class:`~slam_gym.problem.AssociationProblem` into the padded arrays with masks
that :class:`~slam_gym.env.SlamGymEnv` documents (Observation Space), in numpy or through the compiled kernel
(:mod:`slam_gym.kernels`, the same values); :func:`observation_space` is the ``Dict`` space they belong to.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

from .kernels import select as select_kernels
from .problem import AssociationProblem

__all__ = ["encode_observation", "observation_space"]

_BIG = 1e6  # bound of the observation's unbounded quantities (values are clipped to it)
_MEAS_LOW = np.array([-_BIG, -np.pi, -_BIG], np.float32)  # meas clip bounds: range, bearing, age
_MEAS_HIGH = np.array([_BIG, np.pi, _BIG], np.float32)
_S_FLAT = np.array([0, 1, 3])  # S11, S12, S22 in a flattened 2x2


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


_EMPTY_SLOTS: dict = {}


def _empty_slots(M: int, K: int):
    """Read-only templates of an empty observation's candidate columns (-1) and action mask (CLUTTER only)."""
    t = _EMPTY_SLOTS.get((M, K))
    if t is None:
        cols = np.full((M, K), -1, dtype=np.int64)
        amask = np.zeros((M, K + 3), dtype=np.int8)
        amask[:, K + 1] = 1
        cols.flags.writeable = amask.flags.writeable = False
        t = _EMPTY_SLOTS[(M, K)] = (cols, amask)
    return t


def encode_observation(problem: AssociationProblem, max_measurements: int, n_candidates: int, kernels=None):
    """The fixed-shape observation of a problem, and the landmark column behind each candidate slot.

    Parameters
    ----------
    problem : the association problem
    max_measurements, n_candidates : M slots (the first M pending measurements) and K candidates per slot (the gated
        landmarks of smallest d2, nearest first)
    kernels : None or ``"numpy"``, or ``"numba"`` (:mod:`slam_gym.kernels`); the same values either way

    Returns
    -------
    obs : dict of arrays (see :class:`~slam_gym.env.SlamGymEnv`)
    cand_cols : (M, K) int, the landmark column of each candidate (-1 where empty)
    """
    M, K = max_measurements, n_candidates
    if kernels is not None and (kernels := select_kernels(kernels)) is not None:
        return _encode_compiled(problem, M, K, kernels)
    n = min(problem.n_measurements, M)
    L = problem.n_landmarks
    meas = np.zeros((M, 3), dtype=np.float32)
    meas_mask = np.zeros(M, dtype=np.int8)
    cols_empty, amask_empty = _empty_slots(M, K)
    cand_cols = cols_empty.copy()
    innov = np.zeros((M, K, 2), dtype=np.float32)
    Sflat = np.zeros((M, K, 3), dtype=np.float32)
    d2 = np.zeros((M, K), dtype=np.float32)
    conf = np.zeros((M, K), dtype=np.int8)
    cmask = np.zeros((M, K), dtype=np.int8)
    amask = amask_empty.copy()  # CLUTTER is always allowed (and the only choice of an empty slot)
    if n:
        m = meas[:n]
        m[:, :2] = problem.z[:n]
        m[:, 2] = problem.z_age[:n]
        np.maximum(m, _MEAS_LOW, out=m)  # np.clip without its Python-level wrappers (same values, NaN kept)
        np.minimum(m, _MEAS_HIGH, out=m)
        meas_mask[:n] = 1
        amask[:n, K] = 1
        amask[:n, K + 2] = problem.can_defer[:n]
        if L:
            # the gated pairs, by row and then by d2 (ties: lower column first); the first K of each row are kept
            dd = problem.d2[:n]
            inside = dd <= problem.gate
            if not np.isfinite(problem.gate):
                inside &= np.isfinite(dd)
            rows, cols = np.nonzero(inside)
            if rows.size:
                dv = dd[rows, cols]
                if K < 1 or rows.size > 1 and np.count_nonzero(rows[1:] == rows[:-1]):  # a row with several gated pairs
                    order = np.lexsort((dv, rows))
                    rows, cols, dv = rows[order], cols[order], dv[order]
                    rank = np.arange(rows.size) - np.searchsorted(rows, rows)
                    keep = rank < K
                    if np.count_nonzero(keep) != keep.size:
                        rows, cols, dv, rank = rows[keep], cols[keep], dv[keep], rank[keep]
                else:  # one gated pair per row at most (the common case): already in order, every rank 0
                    rank = np.zeros(rows.size, dtype=np.int64)
                vals = np.empty((rows.size, 6))
                vals[:, :2] = problem.innovation[rows, cols]
                vals[:, 2:5] = problem.S[rows, cols].reshape(-1, 4)[:, _S_FLAT]
                vals[:, 5] = dv
                np.maximum(vals, -_BIG, out=vals)
                np.minimum(vals, _BIG, out=vals)
                cand_cols[rows, rank] = cols
                innov[rows, rank] = vals[:, :2]
                Sflat[rows, rank] = vals[:, 2:5]
                d2[rows, rank] = vals[:, 5]
                conf[rows, rank] = problem.landmark_confirmed[cols]
                cmask[rows, rank] = 1
                amask[rows, rank] = 1
    return _observation(problem, meas, meas_mask, innov, Sflat, d2, conf, cmask, amask), cand_cols


def _encode_compiled(problem: AssociationProblem, M: int, K: int, kernels):
    """:func:`encode_observation` through the compiled kernel."""
    meas, meas_mask, cand_cols, innov, Sflat, d2, conf, cmask, amask = kernels.pairs.encode(
        problem.z, problem.z_age, problem.can_defer, problem.d2, float(problem.gate), problem.innovation, problem.S,
        problem.landmark_confirmed, M, K, _BIG)
    return _observation(problem, meas, meas_mask, innov, Sflat, d2, conf, cmask, amask), cand_cols


def _observation(problem, meas, meas_mask, innov, Sflat, d2, conf, cmask, amask) -> dict:
    """The observation dict from its per-slot arrays, with the pose's standard deviations and the map's size."""
    # pose_std in scalar arithmetic: min(sqrt(max(var, 0)), _BIG), NaN kept (as the numpy form)
    var = problem.state_cov.diagonal()[problem.pose_index].tolist()
    pose_std = np.array([min(math.sqrt(v), _BIG) if v > 0.0 else (0.0 if v <= 0.0 else v) for v in var], np.float32)
    n_conf = int(np.count_nonzero(problem.landmark_confirmed))
    L = problem.n_landmarks
    return {
        "meas": meas,
        "meas_mask": meas_mask,
        "cand_innov": innov,
        "cand_S": Sflat,
        "cand_d2": d2,
        "cand_confirmed": conf,
        "cand_mask": cmask,
        "action_mask": amask,
        "pose_std": pose_std,
        "map_size": np.array([n_conf, L - n_conf], np.float32),
    }
