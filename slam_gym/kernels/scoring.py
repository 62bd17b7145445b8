"""numba kernel of the env's scoring of decisions against truth (``kernels="numba"``).

:func:`score` is :func:`slam_gym.kernels.reference.score`: integer logic only, so its results are exactly the
reference's (tested).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def score(origin, d, table, truth_pad, defer, new):
    """Correctness of each decided measurement (DEFER left out) and the counts (7,) the metrics take, as
    :func:`slam_gym.kernels.reference.score` (its docstring states the rules)."""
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
