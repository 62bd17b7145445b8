"""numba kernel of the env's rules for Gym actions (``kernels="numba"``).

:func:`resolve_codes` is :func:`slam_gym.kernels.reference.resolve_codes` for an action array that has passed the
env's checks (shape, integer dtype, codes in range): codes to decisions, then the deferral limit and one landmark per
frame. Integer logic and comparisons only, so its results are exactly the reference's (tested).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def _before(a, ia, b, ib):
    """(d2 a, position ia) sorts before (d2 b, position ib): by d2, NaN last, then by position (a stable sort)."""
    if a == b or (a != a and b != b):
        return ia < ib
    if a != a:
        return False
    if b != b:
        return True
    return a < b


@njit(cache=True, error_model="numpy")
def resolve_codes(codes, n, cand_cols, landmark_ids, can_defer, z_frame, d2, new, clutter, defer):
    """Decisions (n,) from the codes (m,) of the first m = len(codes) slots, and the counts (invalid, forced,
    conflicts).

    Code c < K picks the slot's candidate column cand_cols[i, c] (an empty one, -1, is ``invalid``: CLUTTER),
    K is NEW, K + 1 CLUTTER, K + 2 DEFER; rows past the slots are CLUTTER. DEFER where ``can_defer`` is False ->
    CLUTTER (``forced``). Of the rows naming one landmark in one frame, the one of smallest d2 keeps it, the first on
    ties, and the others -> CLUTTER (``conflicts``). As :func:`slam_gym.kernels.reference.resolve_codes`.
    """
    K = cand_cols.shape[1]
    m = codes.shape[0]
    d = np.empty(n, np.int64)
    d[:] = clutter
    counts = np.zeros(3, np.int64)
    lm = np.empty(m, np.int64)
    cols = np.empty(m, np.int64)
    k = 0
    for i in range(m):
        c = codes[i]
        if c < K:
            col = cand_cols[i, c]
            if col < 0:
                counts[0] += 1
            else:
                d[i] = landmark_ids[col]
                lm[k] = i
                cols[k] = col
                k += 1
        elif c == K:
            d[i] = new
        elif c == K + 2:
            d[i] = defer
    for i in range(n):
        if d[i] == defer and not can_defer[i]:
            d[i] = clutter
            counts[1] += 1
    if k > 1:
        lose = np.zeros(k, np.bool_)  # a row loses its landmark when another row of its key sorts before it
        for a in range(k):
            va = d2[lm[a], cols[a]]
            for b in range(k):
                if (b != a and d[lm[b]] == d[lm[a]] and z_frame[lm[b]] == z_frame[lm[a]]
                        and _before(d2[lm[b], cols[b]], b, va, a)):
                    lose[a] = True
                    break
        for a in range(k):
            if lose[a]:
                d[lm[a]] = clutter
                counts[2] += 1
    return d, counts
