"""The small linear program of MDA (:mod:`agents.mda`) and its solvers.

A program is given by its variables: ``feature`` (V,), the feature of each variable, ``sequence`` (V, N), the
measurement index per window frame or -1 for the dummy measurement, and ``cost`` (V,). It reads

    minimise  sum_v cost_v eta_v   subject to
        sum_{v : feature_v = t} eta_v = 1           for every feature t                     (eq. 10 / 67)
        sum_{v : i in sequence_v} eta_v <= 1        for every measurement i                 (eq. 7-9 / 65-66)
        sum_{v : sequence_v[l] = -1} eta_v <= T     for every frame l, T features          (eq. 11-13 / 68-69)
        eta >= 0                                                                              (eq. 15)

The dummy rows are implied by the feature rows (their left side is at most sum_v eta_v = T).

Solvers
-------
- ``"highs"``: the whole program by HiGHS (``scipy.optimize.linprog(method="highs")``), rows in the order of
  :func:`constraint_matrices`.
- ``"decomposed"``: the dual certificate of the per-feature minima, a small simplex where it fails. Dropping the
  measurement rows leaves one simplex per feature, whose optimum puts eta = 1 on the cheapest sequence c*_t of each
  feature. When these sequences share no measurement, they are feasible for the whole program, and the dual point
  (u_t = c*_t for the feature rows, 0 for the measurement and dummy rows) is dual feasible with the same objective,
  so the point is optimal; when moreover each feature's cheapest sequence is cheaper than its next by more than
  ``TIE_TOL``, it is the only optimum (any other feasible point puts weight on a dearer sequence), so every exact
  solver returns it. Otherwise the connected components of the features that fail (features linked by a shared
  measurement) are solved together, and the other components keep their minima: the constraint matrix is block
  diagonal over components once the implied dummy rows are dropped, so the optimum is the union of the components'
  optima. The failing components go to a primal simplex (dense tableau, most negative reduced cost first, Bland's
  rule after 2 (m + n) pivots so that it cannot cycle), started from the feasible basis of the all-dummy variables
  and the measurement slacks, which is the identity. Its vertex is kept when a certificate computed afresh from the
  program's data holds: primal feasibility, the dual y of the final basis (B^T y = c_B) dual feasible, equal primal
  and dual objectives, all within 1e-9, and every nonbasic reduced cost above ``TIE_TOL`` (then the optimum is
  unique: complementary slackness puts any optimum on the basic columns, which fix it). Otherwise HiGHS solves
  those components.
- ``"cvxpy"``: the same program formulated in cvxpy (its own incidence matrices, built from the sequences here and
  not from :func:`constraint_matrices`) and solved by Clarabel, an interior-point solver; its point is rounded to
  0 or 1 where it lies within ``CVXPY_ROUND`` of either.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, linprog, milp
from scipy.sparse.csgraph import connected_components

__all__ = ["SOLVERS", "TIE_TOL", "CVXPY_ROUND", "constraint_matrices", "solve", "solve_highs", "solve_milp",
           "solve_decomposed", "solve_cvxpy", "cvxpy_available"]

SOLVERS = ("decomposed", "highs", "cvxpy")
#: a feature whose two cheapest sequences are closer than this is left to HiGHS: ten times HiGHS's dual feasibility
#: tolerance (1e-7), within which HiGHS may stop at either of them
TIE_TOL = 1e-6
#: the interior-point solution of the cvxpy path is snapped to 0 / 1 within this distance (Clarabel stops at
#: relative gap and residuals of 1e-8; the snap only cleans the last digits for the integrality check)
CVXPY_ROUND = 1e-5


def constraint_matrices(feature: np.ndarray, sequence: np.ndarray):
    """(A_ub, b_ub, A_eq, b_eq), CSR: one row per measurement used by some variable (frames oldest first, then
    measurement index), one dummy row per frame that has a dummy variable, one equality row per feature (ascending)."""
    V, N = sequence.shape
    ub_r, ub_c, b_ub = [], [], []
    if V:
        v_of, l_of = np.nonzero(sequence >= 0)  # (v, l) entries, v ascending
        if v_of.size:
            meas = sequence[v_of, l_of]
            key = l_of.astype(np.int64) * (int(meas.max()) + 1) + meas
            keys, row = np.unique(key, return_inverse=True)
            o = np.lexsort((v_of, row))
            ub_r.append(row[o])
            ub_c.append(v_of[o])
            b_ub.extend([1.0] * keys.size)
    uniq_t, q = np.unique(feature, return_inverse=True)
    T = uniq_t.size
    r = len(b_ub)
    for l in range(N):
        v = np.flatnonzero(sequence[:, l] < 0)
        if v.size:
            ub_r.append(np.full(v.size, r))
            ub_c.append(v)
            b_ub.append(float(T))
            r += 1
    A_ub = _csr(ub_r, ub_c, r, V)
    o = np.argsort(q, kind="stable")
    A_eq = _csr([q[o]], [o], T, V)
    return A_ub, np.asarray(b_ub, dtype=float), A_eq, np.ones(T)


def _csr(rows, cols, m, V):
    if rows:
        r = np.concatenate(rows)
        c = np.concatenate(cols)
    else:
        r = c = np.zeros(0, dtype=np.int64)
    return sparse.csr_matrix((np.ones(r.size), (r, c)), shape=(m, V))


def solve_highs(cost, A_ub, b_ub, A_eq, b_eq):
    """The LP by HiGHS: (eta, objective, ok)."""
    V = cost.shape[0]
    if V == 0:
        return np.zeros(0), 0.0, True
    res = linprog(cost,
                  A_ub=A_ub if A_ub.shape[0] else None,
                  b_ub=b_ub if A_ub.shape[0] else None,
                  A_eq=A_eq if A_eq.shape[0] else None,
                  b_eq=b_eq if A_eq.shape[0] else None,
                  bounds=(0.0, None), method="highs")
    ok = res.status == 0 and res.x is not None
    return (res.x if ok else np.zeros(V)), (float(res.fun) if ok else np.nan), ok


def solve_milp(cost, A_ub, b_ub, A_eq, b_eq):
    """The 0-1 program (eq. 14) by ``scipy.optimize.milp``: (eta, objective, ok)."""
    V = cost.shape[0]
    if V == 0:
        return np.zeros(0), 0.0, True
    cons = []
    if A_ub.shape[0]:
        cons.append(LinearConstraint(A_ub, -np.inf, b_ub))
    if A_eq.shape[0]:
        cons.append(LinearConstraint(A_eq, b_eq, b_eq))
    res = milp(cost, constraints=cons, integrality=np.ones(V), bounds=Bounds(0.0, 1.0))
    ok = res.status == 0 and res.x is not None
    return (np.round(res.x) if ok else np.zeros(V)), (float(res.fun) if ok else np.nan), ok


def solve_decomposed(feature: np.ndarray, sequence: np.ndarray, cost: np.ndarray):
    """The LP by the certificate of the module docstring; where it fails, the simplex on the failing components, and
    HiGHS where the simplex certifies no unique optimum. Returns (eta, objective, ok, n_highs), n_highs the number
    of features passed to HiGHS."""
    V = cost.shape[0]
    if V == 0:
        return np.zeros(0), 0.0, True, 0
    uniq_t, q = np.unique(feature, return_inverse=True)
    T = uniq_t.size
    order = np.lexsort((cost, q))  # by feature, then cost (stable: the lower index first among equal costs)
    qs = q[order]
    first = np.flatnonzero(np.concatenate([[True], qs[1:] != qs[:-1]]))
    best = order[first]  # each feature's cheapest sequence
    count = np.diff(np.append(first, V))
    tied = np.zeros(T, dtype=bool)
    two = count > 1
    tied[two] = cost[order[first[two] + 1]] - cost[best[two]] <= TIE_TOL
    used = sequence[best]  # (T, N)
    m = used[used >= 0]
    fail = tied
    if m.size:
        dup = np.flatnonzero(np.bincount(m) > 1)
        if dup.size:
            fail = tied | np.isin(used, dup).any(axis=1)
    eta = np.zeros(V)
    if not fail.any():
        eta[best] = 1.0
        return eta, float(cost[best].sum()), True, 0
    # components: features and measurements as the nodes of a bipartite graph, one edge per (variable, frame) entry
    v_of, l_of = np.nonzero(sequence >= 0)
    n_m = int(sequence.max()) + 1
    g = sparse.coo_matrix((np.ones(v_of.size), (q[v_of], T + sequence[v_of, l_of])), shape=(T + n_m, T + n_m))
    _, label = connected_components(g, directed=False)
    hard = np.isin(label[:T], label[:T][fail])  # features in a component that fails
    sub = np.flatnonzero(hard[q])
    keep = best[~hard]
    eta[keep] = 1.0
    x, n_highs = _simplex(cost[sub], q[sub], sequence[sub]), 0
    if x is None:  # no certified unique optimum: HiGHS
        x, _, ok = solve_highs(cost[sub], *constraint_matrices(feature[sub], sequence[sub]))
        if not ok:
            return np.zeros(V), np.nan, False, int(hard.sum())
        n_highs = int(hard.sum())
    eta[sub] = x
    return eta, float(cost @ eta), True, n_highs


def _simplex(cost: np.ndarray, q: np.ndarray, sequence: np.ndarray, eps: float = 1e-9):
    """Primal simplex (dense tableau; the most negative reduced cost enters, then Bland's rule) on the program
    without its implied dummy rows, started from the basis of the all-dummy variables and the measurement slacks
    (the identity). Returns the optimum when it is certified and unique (module docstring), else None."""
    V = cost.size
    _, f = np.unique(q, return_inverse=True)  # feature rows 0..T-1
    T = int(f.max()) + 1
    meas, mrow = np.unique(sequence[sequence >= 0], return_inverse=True)
    M = meas.size
    dummy = np.flatnonzero(np.all(sequence < 0, axis=1))
    if np.unique(f[dummy]).size != T or dummy.size != T:  # each feature needs exactly one all-dummy variable
        return None
    m, n = T + M, V + M
    A = np.zeros((m, n))
    A[f, np.arange(V)] = 1.0
    v_of, l_of = np.nonzero(sequence >= 0)
    A[T + mrow, v_of] = 1.0
    A[T + np.arange(M), V + np.arange(M)] = 1.0
    c = np.concatenate([cost, np.zeros(M)])
    b = np.ones(m)
    basis = np.concatenate([dummy[np.argsort(f[dummy])], V + np.arange(M)])
    tab = np.zeros((m + 1, n + 1))
    tab[:m, :n] = A
    tab[:m, n] = b
    tab[m, :n] = c - c[basis] @ A  # reduced costs (the basis matrix is the identity)
    tab[m, n] = -c[basis] @ b
    dantzig = 2 * (m + n)  # pivots by the most negative reduced cost, then by Bland's rule (no cycling)
    for it in range(50 * (m + n)):
        rc = tab[m, :n]
        if it < dantzig:
            j = int(np.argmin(rc))
            if rc[j] >= -eps:
                break
        else:
            neg = np.flatnonzero(rc < -eps)
            if neg.size == 0:
                break
            j = neg[0]  # Bland: the lowest index enters
        col = tab[:m, j]
        rows = np.flatnonzero(col > eps)
        if rows.size == 0:  # unbounded: impossible for a feasible bounded program, so numerical trouble
            return None
        ratio = tab[rows, n] / col[rows]
        tied = rows[ratio <= ratio.min() + eps]
        r = tied[np.argmin(basis[tied])]  # the lowest basic index leaves among ties (Bland)
        tab[r] /= tab[r, j]
        colj = tab[:, j].copy()
        colj[r] = 0.0
        tab -= colj[:, None] * tab[r]
        basis[r] = j
    else:
        return None
    x = np.zeros(n)
    x[basis] = tab[:m, n]
    # the certificate, from the original data: primal feasibility, the dual of the final basis, its feasibility,
    # equal objectives, and uniqueness (every nonbasic reduced cost clearly positive)
    try:
        y = np.linalg.solve(A[:, basis].T, c[basis])
    except np.linalg.LinAlgError:
        return None
    rc = c - A.T @ y
    nonbasic = np.ones(n, dtype=bool)
    nonbasic[basis] = False
    if (np.all(x >= -eps) and np.abs(A @ x - b).max() <= eps and np.all(rc >= -eps)
            and abs(c @ x - b @ y) <= eps * (1.0 + abs(c @ x)) and np.all(rc[nonbasic] > TIE_TOL)):
        return np.clip(x[:V], 0.0, None)
    return None


def cvxpy_available() -> bool:
    """Is cvxpy installed (the ``cvxpy`` extra)?"""
    import importlib.util

    return importlib.util.find_spec("cvxpy") is not None


def solve_cvxpy(feature: np.ndarray, sequence: np.ndarray, cost: np.ndarray):
    """The LP formulated in cvxpy and solved by Clarabel: (eta, objective, ok). Needs the ``cvxpy`` extra."""
    try:
        import cvxpy as cp
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ImportError("mda solver='cvxpy' needs cvxpy: pip install 'slam-gym[cvxpy]'") from e
    V = cost.shape[0]
    if V == 0:
        return np.zeros(0), 0.0, True
    feats = np.unique(feature)
    E = (feature[None, :] == feats[:, None]).astype(float)  # feature incidence (T, V)
    meas = np.unique(sequence[sequence >= 0])
    B = (sequence[None, :, :] == meas[:, None, None]).any(axis=2).astype(float)  # measurement incidence (M, V)
    x = cp.Variable(V)
    cons = [x >= 0, E @ x == 1]
    if meas.size:
        cons.append(B @ x <= 1)
    for l in range(sequence.shape[1]):
        cons.append(cp.sum(x[np.flatnonzero(sequence[:, l] < 0)]) <= feats.size)
    prob = cp.Problem(cp.Minimize(cost @ x), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        return np.zeros(V), np.nan, False
    if prob.status != cp.OPTIMAL or x.value is None:
        return np.zeros(V), np.nan, False
    eta = np.clip(np.asarray(x.value, dtype=float), 0.0, 1.0)
    r = np.round(eta)
    snap = np.abs(eta - r) <= CVXPY_ROUND
    eta[snap] = r[snap]
    return eta, float(prob.value), True


def solve(solver: str, feature, sequence, cost, A_ub=None, b_ub=None, A_eq=None, b_eq=None):
    """The LP by ``solver`` (one of :data:`SOLVERS`): (eta, objective, ok, n_highs)."""
    if solver == "decomposed":
        return solve_decomposed(feature, sequence, cost)
    if solver == "highs":
        if A_ub is None:
            A_ub, b_ub, A_eq, b_eq = constraint_matrices(feature, sequence)
        return (*solve_highs(cost, A_ub, b_ub, A_eq, b_eq), 0)
    if solver == "cvxpy":
        return (*solve_cvxpy(feature, sequence, cost), 0)
    raise ValueError(f"mda: solver must be one of {SOLVERS}, got {solver!r}")
