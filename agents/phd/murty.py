"""Murty's ranked assignment: the k best assignments of a rectangular cost matrix.

Every row is given exactly one column and every column is used at most once; ``+inf`` marks a forbidden entry. In
PHD-SLAM 3.0 (Kaltiokallio et al., IEEE T-RO 40, 2024, eq. 28-33) the rows are the landmark components, the columns
the measurements followed by one misdetection column per row, and the cost is ``-log`` of the association
likelihoods, so the cost of an assignment is ``c = -log(gamma)`` with ``gamma`` the hypothesis likelihood of eq. (32).

Sign convention of the stop rule. Murty returns assignments in non-decreasing cost ``c_1 <= c_2 <= ...``, i.e. in
non-increasing likelihood ``gamma_1 >= gamma_2 >= ...``. The log likelihood ratio of the k-th to the best is
``log(gamma_k) - log(gamma_1) = c_1 - c_k <= 0``. Generation goes on while that ratio is ``>= min_log_ratio`` (a
non-positive number such as ``log(1e-3)``); the first assignment whose ratio falls below it is *not* kept, and since
later ones cost at least as much, generation stops there (spec step c).

References
----------
- K. G. Murty, "An algorithm for ranking all the assignments in order of increasing cost", Operations Research 16(3),
  1968.
- M. L. Miller, H. S. Stone, I. J. Cox, "Optimizing Murty's ranked assignment method", IEEE T-AES 33(3), 1997
  (the partition of the solution space used here).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["murty", "assignment_cost", "child_lower_bounds"]


@dataclass
class _Node:
    """One cell of Murty's partition: forbidden entries (inf in ``matrix``), rows already fixed (not in
    ``free_rows``) with their columns removed from ``free_cols``, and the best assignment inside the cell."""

    matrix: np.ndarray  # (n, m) costs with this cell's forbidden entries set to +inf
    free_rows: np.ndarray  # (q,) rows not fixed in this cell, in partition order
    free_cols: np.ndarray  # (p,) columns not used by the fixed rows
    assignment: np.ndarray  # (n,) column of every row in the cell's best assignment


def _solve(matrix: np.ndarray, rows: np.ndarray | None, cols: np.ndarray) -> np.ndarray | None:
    """Columns (len(rows),) of the optimal assignment of ``rows`` to ``cols``, or None when infeasible.

    ``rows=None`` means every row and column of ``matrix`` (no sub-matrix to gather).
    """
    if rows is None:
        sub = matrix
    elif rows.size == 0:
        return np.empty(0, dtype=np.int64)
    else:
        sub = matrix[np.ix_(rows, cols)]
    try:
        r, c = linear_sum_assignment(sub)
    except ValueError:  # scipy: "cost matrix is infeasible"
        return None
    if r.size != sub.shape[0] or not np.isfinite(sub[r, c]).all():
        return None
    return cols[c]  # r is 0..len(rows)-1 in order when every row is assigned


def assignment_cost(cost: np.ndarray, assignment: np.ndarray) -> float:
    """Total cost ``sum_i cost[i, assignment[i]]`` of one assignment (n,) of a cost matrix (n, m)."""
    cost = np.asarray(cost, dtype=float)
    return float(cost[np.arange(cost.shape[0]), assignment].sum())


def child_lower_bounds(matrix: np.ndarray, rows: np.ndarray, cols: np.ndarray, a: np.ndarray, cost: np.ndarray,
                       c: float) -> np.ndarray:
    """Lower bounds (q,) on the cost of each child of a cell whose best assignment a (n,) costs c.

    Child k forbids (r_k, a[r_k]) and fixes r_0..r_{k-1}: its cost is at least the cost of the cell's fixed rows,
    plus those of r_0..r_{k-1}, plus the cheapest other column of r_k, plus the row minima of r_{k+1}... (each row at
    its cheapest column, ignoring that columns are exclusive). ``matrix`` (n, m) holds the cell's forbidden entries,
    rows (q,) its free rows, cols (p,) its free columns (ascending), cost (n, m) the original costs.
    """
    sub = matrix[np.ix_(rows, cols)]
    row_min = sub.min(axis=1)
    sub[np.arange(rows.size), np.searchsorted(cols, a[rows])] = np.inf
    alt_min = sub.min(axis=1)
    row_cost = cost[rows, a[rows]]
    fixed = (c - row_cost.sum()) + np.concatenate([[0.0], np.cumsum(row_cost)[:-1]])
    rest = np.concatenate([np.cumsum(row_min[::-1])[::-1][1:], [0.0]])
    return fixed + alt_min + rest


def murty(
    cost: np.ndarray, max_count: int, min_log_ratio: float | None = None, lower_bounds=child_lower_bounds
) -> tuple[np.ndarray, np.ndarray]:
    """The ``max_count`` best assignments of a cost matrix, best first.

    Parameters
    ----------
    cost : (n, m) array with n <= m; ``+inf`` marks a forbidden entry. NaN and ``-inf`` are refused.
    max_count : int >= 0, at most this many assignments (Gamma).
    min_log_ratio : float <= 0 or None. Keep the k-th assignment only while ``cost_1 - cost_k >= min_log_ratio``
        (``log gamma_k - log gamma_1`` with ``gamma = exp(-cost)``); the first one below is not kept and ends the
        enumeration. None: no such limit.
    lower_bounds : the children's cost bounds that skip hopeless children under ``min_log_ratio``
        (:func:`child_lower_bounds` or a compiled function with its interface)

    Returns
    -------
    assignments : (K, n) int64, column of each row, K <= max_count. Every row gets one finite-cost column, no column
        twice, no assignment twice.
    costs : (K,) float, non-decreasing total costs. An infeasible matrix gives K = 0; n = 0 gives the single empty
        assignment with cost 0.
    """
    cost = np.asarray(cost, dtype=float)
    if cost.ndim != 2:
        raise ValueError(f"murty: cost must be a 2-D array, got shape {cost.shape}")
    n, m = cost.shape
    if n > m:
        raise ValueError(f"murty: cost must have no more rows than columns, got shape {cost.shape}")
    if not (cost > -np.inf).all():  # false for NaN and -inf alike
        raise ValueError("murty: cost must not contain NaN or -inf (use +inf for forbidden entries)")
    if int(max_count) != max_count or max_count < 0:
        raise ValueError(f"murty: max_count must be a non-negative integer, got {max_count!r}")
    if min_log_ratio is not None and not min_log_ratio <= 0.0:
        raise ValueError(f"murty: min_log_ratio must be <= 0 or None, got {min_log_ratio!r}")
    max_count = int(max_count)
    empty = np.empty((0, n), dtype=np.int64), np.empty(0)
    if max_count == 0:
        return empty
    rows_all = np.arange(n)
    first = _solve(cost, None, np.arange(m)) if n else np.empty(0, dtype=np.int64)
    if first is None:
        return empty

    counter = 0  # tie-breaker for the heap: first pushed, first popped among equal costs
    heap: list[tuple[float, int, _Node]] = [
        (assignment_cost(cost, first), counter, _Node(cost, rows_all, np.arange(m), first))
    ]
    out_assign: list[np.ndarray] = []
    out_cost: list[float] = []
    while heap and len(out_assign) < max_count:
        c, _, node = heapq.heappop(heap)
        if out_cost and min_log_ratio is not None and out_cost[0] - c < min_log_ratio:
            break  # the first hypothesis below the threshold is not kept; all later ones cost more
        out_assign.append(node.assignment)
        out_cost.append(c)
        if len(out_assign) == max_count:
            break
        # Partition the cell minus its best assignment a: child k forbids (r_k, a[r_k]) and fixes r_0..r_{k-1}.
        rows, cols, a = node.free_rows, node.free_cols, node.assignment
        if min_log_ratio is not None and rows.size:
            # Children that cannot reach the cutoff cost c_1 - min_log_ratio are never kept: skip them unsolved.
            cutoff = out_cost[0] - min_log_ratio
            bound = lower_bounds(node.matrix, rows, cols, a, cost, c)
            hopeless = bound > cutoff + 1e-9 * (1.0 + abs(cutoff))
        else:
            hopeless = np.zeros(rows.size, dtype=bool)
        todo = (~hopeless).nonzero()[0].tolist()
        if not todo:
            continue
        col_free = np.zeros(m, dtype=bool)
        col_free[cols] = True
        for k in todo:
            r = rows[k]
            col_free[a[rows[:k]]] = False  # r_0..r_{k-1} are fixed to their columns in child k
            child_cols = col_free.nonzero()[0]
            row_costs = node.matrix[r, child_cols]
            # Quick infeasibility check: row r needs some finite column other than a[r].
            if np.count_nonzero(np.isfinite(row_costs) & (child_cols != a[r])) == 0:
                continue
            matrix = node.matrix.copy()
            matrix[r, a[r]] = np.inf
            child_rows = rows[k:]
            sol = _solve(matrix, child_rows, child_cols)
            if sol is None:
                continue
            assignment = a.copy()
            assignment[child_rows] = sol
            counter += 1
            heapq.heappush(
                heap,
                (assignment_cost(cost, assignment), counter, _Node(matrix, child_rows, child_cols, assignment)),
            )
    assignments = np.stack(out_assign).astype(np.int64) if out_assign else empty[0]
    return assignments, np.array(out_cost, dtype=float)
