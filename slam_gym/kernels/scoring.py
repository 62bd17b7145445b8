"""numba kernel of the env's scoring of decisions against truth (``kernels="numba"``).

:func:`score` is the per-decision part of :meth:`slam_gym.env.SlamGymEnv._score`: integer logic only, so its
results are exactly the numpy code's (tested).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def score(origin, d, table, truth_pad, defer, new):
    """Correctness of each decided measurement, and the counts the metrics take.

    origin (n,) truth of each pending measurement (>= 0 a landmark index); d (n,) decisions (landmark ids >= 0,
    ``new``, CLUTTER, ``defer``); table: True at the truth indices a live map landmark was started from, False at its
    last entry (looked up by false returns); truth_pad: the truth of each landmark id, then ORIGIN_CLUTTER at the two
    last entries (looked up by NEW and CLUTTER, which are -1 and -2).

    A decision is correct when it names the landmark started from the measurement's origin, when it is NEW for a
    landmark return whose landmark the map lacks, or when it is CLUTTER for a false return.

    Returns correct (k,) bool over the decided measurements (DEFER left out) and counts (7,): landmark returns,
    correct ones among them, correct decisions, NEW on false returns, mapped landmark returns, missed mapped ones,
    and the missed mapped ones associated with another landmark (a wrong association, not a NEW or CLUTTER).
    """
    n = d.shape[0]
    k = 0
    for i in range(n):
        if d[i] != defer:
            k += 1
    correct = np.empty(k, np.bool_)
    counts = np.zeros(7, np.int64)
    j = 0
    for i in range(n):
        di = d[i]
        if di == defer:
            continue
        t = origin[i]
        is_lm = t >= 0
        mapped = table[t] if is_lm else table[-1]
        if di >= 0:
            ok = is_lm and truth_pad[di] == t
        elif di == new:
            ok = is_lm and not mapped
            if not is_lm:
                counts[3] += 1
        else:
            ok = not is_lm
        correct[j] = ok
        j += 1
        if is_lm:
            counts[0] += 1
            if ok:
                counts[1] += 1
        if ok:
            counts[2] += 1
        if mapped:
            counts[4] += 1
            if not ok:
                counts[5] += 1
                if di >= 0:
                    counts[6] += 1
    return correct, counts
