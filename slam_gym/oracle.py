"""The truth oracle: what an agent that knows the origin of every measurement decides.

Its input is truth: the origin of each pending measurement and of each map landmark, as
:meth:`slam_gym.env.SlamGymEnv.oracle_view` returns them, which the harness hands only to an agent that declares
``uses_truth`` (the ``oracle`` agent). The env uses it for the training labels (``info["truth_action"]``).
"""

from __future__ import annotations

import numpy as np

from .problem import CLUTTER, NEW, AssociationProblem

__all__ = ["oracle_decisions"]


def oracle_decisions(problem: AssociationProblem, origin: np.ndarray, landmark_truth: np.ndarray) -> np.ndarray:
    """What an agent that knows the truth decides (the ``oracle`` agent and the training labels).

    A clutter or moving-object return is CLUTTER. A landmark return goes to the gated map landmark started from
    that same landmark (smallest d2 if there are several), to NEW when the map holds none, and to CLUTTER when the
    map holds one but it is outside the gate (an outlier the filter could not digest).

    Parameters
    ----------
    problem : the association problem
    origin : (n,) truth of each pending measurement (landmark index, or < 0 for false returns)
    landmark_truth : (L,) truth of each map landmark column (the origin of the measurement that started it)
    """
    n = problem.n_measurements
    out = np.empty(n, dtype=np.int64)
    out.fill(CLUTTER)
    origin = np.asarray(origin)
    real = origin >= 0
    if not np.count_nonzero(real):
        return out
    if problem.n_landmarks == 0:
        out[real] = NEW
        return out
    same = (origin[:, None] == np.asarray(landmark_truth)[None, :]) & real[:, None]  # (n, L) started from the same one
    ok = same & (problem.d2 <= problem.gate)
    # the first column of smallest d2 among the gated ones (as a loop over the columns in order would pick)
    best = np.argmin(np.where(ok, problem.d2, np.inf), axis=1)
    any_ = np.logical_or.reduce  # ndarray.any(axis=1) without its Python-level wrappers
    out[real & ~any_(same, axis=1)] = NEW
    has = any_(ok, axis=1)
    # with a finite gate the smallest masked d2 of a row with a gated pair is finite, so argmin found a gated one
    if not np.isfinite(problem.gate):
        for i in np.flatnonzero(has & ~ok[np.arange(n), best]):  # only with an infinite gate: d2 = inf inside it
            cols = np.flatnonzero(ok[i])
            best[i] = cols[np.argmin(problem.d2[i, cols])]
    out[has] = problem.landmark_ids[best[has]]
    return out
