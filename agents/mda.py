"""Multi-frame (multidimensional) assignment data association, MDA.

Wijesoma, Perera and Adams, "Toward multidimensional assignment data association in robot localization and
mapping", IEEE T-RO 22(2), 2006 (``../shared/papers/mda-wijesoma-2006.md``). Equation numbers below are the paper's.

The window and the env's deferral
---------------------------------
With window N (N = 2 as in the paper), a frame's measurements wait N - 1 frames (``DEFER``) and are decided with the
N - 1 frames after them: at frame k the agent decides frame k-N+1 from the assignment over frames k-N+1 .. k and
defers the rest. The env keeps a pose clone for every waiting frame, so the problem holds, for each pending
measurement, the pose of the frame it was taken in and the map *updated up to frame k-N* (what eq. 29-36 call the
features at time k-2 for N = 2). Measurements that cannot wait any more (``problem.can_defer`` False) are decided
with the frames available; with ``max_deferral = 0`` MDA is single-frame (N = 1).

Association variables, gating and costs
---------------------------------------
A variable eta(t, i_1, .., i_N) assigns the measurement sequence (one measurement or the dummy 0 per frame) to map
feature t. It exists only where every measurement is inside t's individual gate (validation matrices, eq. 33-36);
features with no gated measurement in the window only have the all-dummy variable and drop out (a constant).
Its cost is minus the log of the normalised likelihood (eq. 3-5, for N = 2 eq. 37-42, 60-63)::

    c = sum_l  [ -ln(1 - p_d)                                       if i_l = 0
               [ -ln(p_d V_s L(z_{i_l} | z_{i_1}, .., z_{i_{l-1}}, tau_t))  otherwise

L is the Gaussian likelihood of the measurement predicted from the feature and the pose of its frame, after EKF
updates with the earlier measurements of the sequence (eq. 43-53): the local joint Gaussian of (the poses of the
window frames, feature t) is conditioned on z_{i_1}, .., and the next frame's measurement is predicted by the
sensor model at the updated mean, with Jacobians there (eq. 49-52). Through the clone's cross-covariance this is
the paper's update-then-predict (eq. 43-48) of the vehicle and the feature without approximation of the motion
step. For N = 2: c(t,0,0) = -2 ln(1-p_d) (37), c(t,i,0) = -ln(p_d (1-p_d) V_s L(z_i|tau)) (38-39),
c(t,0,j) = -ln(p_d (1-p_d) V_s L(z_j|tau)) (40-41), c(t,i,j) = -ln((p_d V_s)^2 L(z_i|tau) L(z_j|z_i,tau)) (42;
the printed eq. 42 divides by L(z_j|z_i,tau) once more, which cancels the second-frame term and contradicts eq. 61-63,
so the product of eq. 61 is used). V_s is the inverse of the clutter intensity at the measurement (in range-bearing
space: 1 / (clutter_density * r)), the generalisation of a uniform clutter volume. p_d is the problem's detection
probability of the landmark at the current pose for the current frame, and otherwise the ``p_detect`` setting
(default: the largest of the problem's p_detect, or 0.9 if none is in view).

Constraints and the relaxation
------------------------------
Each measurement in at most one sequence (eq. 7-9 / 65-66; eq. 66 prints "= 1", which would make every measurement
a feature detection, so the "<= 1" of eq. 8 is used), each feature in exactly one (eq. 10 / 67), the dummy counts
at most T per frame (eq. 11-13 / 68-69, implied by the feature constraints, kept for fidelity), and eta >= 0
instead of eta in {0, 1} (eq. 15, in place of eq. 14). The linear program is solved by HiGHS
(``scipy.optimize.linprog(method="highs")``).

Fractional solutions (section V)
--------------------------------
The env takes hard decisions, so the JPDA-style weighted update of eq. 54-59 is not available. The variables are
read as association probabilities as in section V: a decided measurement i goes to feature t when its marginal
w(i, t) = sum of eta over the sequences of t that contain i exceeds 1/2 (with the constraints at most one feature
per measurement and one measurement per feature and frame can pass, so the rule is consistent), and is left
unassociated otherwise. With ``fractional="milp"`` a fractional LP optimum is replaced by the exact 0-1 optimum
(``scipy.optimize.milp``). Should the solver fail (it cannot be infeasible: the all-dummy point is feasible), the
step falls back to the single-frame assignment of the decided measurements and the agent counts it.

Unassociated measurements become NEW or CLUTTER by the rule of :mod:`agents._common` (every unassociated measurement
outside every gate starts a tentative feature, as in section III-B). With ``new_needs_second_frame`` a measurement
starts a feature only when an unassociated measurement of a later window frame is compatible with a landmark
initialised from it (eq. 26-28, gated at ``problem.gate``): an extension, off by default.

Tentative features take returns (measured, kept as the paper has it)
--------------------------------------------------------------------
Every feature in view must be explained by exactly one sequence (eq. 10), and a missed frame costs -ln(1 - p_d)
(2.30 at p_d = 0.9) whether the feature is confirmed or a tentative one born from one clutter return (section
III-B treats both alike). So a tentative feature next to a mapped one "wants" that feature's returns: on
``SlamGym/MdaDense-v0`` (clutter density 0.03 m^-2, seed 4, frame 128) a tentative feature born from clutter 0.64 m
from landmark 40 got both of its returns (d2 7.8 and 4.3 against the tentative one, 4.2 and 3.7 against the
mapped one), cost -5.81, and the mapped one a clutter return, -0.04: together -5.85, against -7.36 + 4.61 = -2.75
for the mapped landmark's own sequence and two misses of the tentative one. Confirmed after three frames, the
duplicate kept taking landmark 40's returns (2.3 percentage points of that run's missed associations; the run's
total 3.6 % against nn's 1.1 %). Such runs make MDA's spread over runs the largest of the three agents
(``slam-gym reproduce mda-fig7-diagnosis``; Fig. 7 reproduction at 0.03, 300 steps: sd 0.72 against 0.49 for nn
over 32 runs, 0.57 against 0.42 over 64).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, linprog, milp

from slam_gym.problem import CLUTTER, DEFER, NEW, AssociationProblem

from ._common import (UNDECIDED, check_problem, clutter_intensity, finish_decisions, is_int, is_number,
                      likelihood_assignment, make_settings, validate_fields)

__all__ = ["MDASettings", "MdaProgram", "MDAAgent", "mda", "mda_program", "solve_program"]

_FRACTIONAL = ("half", "milp")
_P_MIN = 1e-6  # detection probabilities are clipped to [_P_MIN, 1 - _P_MIN] inside logarithms
_INTEGRAL_TOL = 1e-6


@dataclass(frozen=True)
class MDASettings:
    """Settings of :class:`MDAAgent` / :func:`mda`.

    Attributes
    ----------
    window : N, frames in the assignment (>= 1; 2 as in the paper)
    fractional : "half" (marginal > 1/2 rule) or "milp" (exact 0-1 optimum when the LP is fractional)
    p_detect : detection probability for frames other than the current one (None: from the problem)
    new_needs_second_frame : a NEW needs a compatible unassociated measurement in a later window frame
    max_variables : refuse to build larger programs: the step falls back to single-frame assignment
    new_landmarks, birth_density : the NEW / CLUTTER rule of agents._common
    """

    window: int = 2
    fractional: str = "half"
    p_detect: float | None = None
    new_needs_second_frame: bool = False
    max_variables: int = 200_000
    new_landmarks: bool = True
    birth_density: float | None = None

    def __post_init__(self):
        validate_fields(self, [
            ("window", is_int(self.window, 1), "must be an integer >= 1"),
            ("fractional", self.fractional in _FRACTIONAL, f"must be one of {_FRACTIONAL}"),
            ("p_detect", self.p_detect is None or (is_number(self.p_detect) and 0.0 < self.p_detect < 1.0),
             "must be None or a number in (0, 1)"),
            ("new_needs_second_frame", isinstance(self.new_needs_second_frame, bool), "must be True or False"),
            ("max_variables", is_int(self.max_variables, 1), "must be an integer >= 1"),
            ("new_landmarks", isinstance(self.new_landmarks, bool), "must be True or False"),
            ("birth_density", self.birth_density is None or is_number(self.birth_density, 0.0),
             "must be None or a finite number >= 0"),
        ])


@dataclass(frozen=True, eq=False)
class MdaProgram:
    """The relaxed 0-1 program of one step (eq. 6-15): minimise cost @ eta subject to
    A_ub eta <= b_ub, A_eq eta = b_eq, eta >= 0.

    Attributes
    ----------
    frames : (N,) frame numbers of the window, oldest first
    decide : (n,) bool, the pending measurements decided at this step (the others are deferred)
    feature : (V,) landmark column of each variable
    sequence : (V, N) pending-measurement index per window frame, -1 for the dummy measurement
    cost : (V,) variable costs
    A_ub, b_ub, A_eq, b_eq : constraint matrices (sparse CSR) and right-hand sides
    """

    frames: np.ndarray
    decide: np.ndarray
    feature: np.ndarray
    sequence: np.ndarray
    cost: np.ndarray
    A_ub: sparse.csr_matrix
    b_ub: np.ndarray
    A_eq: sparse.csr_matrix
    b_eq: np.ndarray

    @property
    def n_variables(self) -> int:
        return int(self.cost.shape[0])


class _TooLarge(Exception):
    pass


def _nominal_pd(problem: AssociationProblem, s: MDASettings) -> float:
    if s.p_detect is not None:
        return float(s.p_detect)
    pd = problem.p_detect[problem.p_detect > 0]
    return float(pd.max()) if pd.size else 0.9


def _window(problem: AssociationProblem, s: MDASettings):
    """Frames in the window (oldest first) and the decided measurements."""
    frames = np.unique(problem.z_frame)
    decide = (problem.z_age >= s.window - 1) | ~problem.can_defer
    return frames, decide


def mda_program(problem: AssociationProblem, **settings) -> MdaProgram:
    """The step's relaxed assignment program (see the module docstring); settings as :class:`MDASettings`."""
    s = make_settings(MDASettings, "mda", settings)
    return _build(check_problem(problem, "mda"), s)


def _build(problem: AssociationProblem, s: MDASettings) -> MdaProgram:
    frames, decide = _window(problem, s)
    N = frames.size
    n, L = problem.n_measurements, problem.n_landmarks
    gated = problem.gated if L else np.zeros((n, 0), dtype=bool)
    rows_of = [np.flatnonzero(problem.z_frame == f) for f in frames]
    lam = clutter_intensity(problem, problem.z) if n else np.zeros(0)
    p_nom = _nominal_pd(problem, s)
    R = problem.R
    sm = problem.sensor_model
    feats, seqs, costs = [], [], []

    for t in range(L):
        G = [rows[gated[rows, t]] for rows in rows_of]
        if not any(g.size for g in G):
            continue
        pd = np.empty(N)
        for l, f in enumerate(frames):
            p = problem.p_detect[t] if (f == problem.frame and problem.p_detect[t] > 0) else p_nom
            pd[l] = min(max(p, _P_MIN), 1.0 - _P_MIN)
        # local joint Gaussian of (the pose of each window frame, landmark t)
        pose_idx = [problem.z_pose_index[rows[0]] for rows in rows_of]
        idx = np.concatenate(pose_idx + [problem.landmark_index[t]])
        mean0 = problem.state_mean[idx].copy()
        cov0 = problem.state_cov[np.ix_(idx, idx)].copy()
        D = idx.size
        lm = slice(3 * N, 3 * N + 2)

        def dfs(l, mean, cov, cost, seq, conditioned):
            if l == N:
                feats.append(t)
                seqs.append(tuple(seq))
                costs.append(cost)
                if len(costs) > s.max_variables:
                    raise _TooLarge
                return
            dfs(l + 1, mean, cov, cost - np.log1p(-pd[l]), seq + [-1], conditioned)  # dummy, eq. 37 / 38 / 40
            if G[l].size == 0:
                return
            ps = slice(3 * l, 3 * l + 3)
            if conditioned:  # eq. 49-52: predict at the updated estimate
                zp, Hx, Hm = sm.measure(mean[ps], mean[lm][None, :])
                zp, Hx, Hm = zp[0], Hx[0], Hm[0]
            else:  # eq. 29-32: the problem's own prediction from this frame's pose
                i0 = G[l][0]
                zp, Hx, Hm = problem.z_pred[i0, t], problem.H_pose[i0, t], problem.H_landmark[i0, t]
            H = np.zeros((2, D))
            H[:, ps] = Hx
            H[:, lm] = Hm
            PHt = cov @ H.T
            S = H @ PHt + R
            S = 0.5 * (S + S.T)
            nus = sm.residual(problem.z[G[l]], zp[None, :])  # (g, 2), eq. 31 / 51
            ll = _log_gauss(nus, S)  # eq. 39 / 41 / 53
            if l + 1 < N:
                try:
                    Sinv = np.linalg.inv(S)
                except np.linalg.LinAlgError:
                    return
                K = PHt @ Sinv
                IKH = np.eye(D) - K @ H
                cov_next = IKH @ cov @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric PSD
            for i, nu, lli in zip(G[l], nus, ll):
                if not np.isfinite(lli):
                    continue
                c = cost - np.log(pd[l]) + np.log(lam[i]) - lli  # -ln(p_d V_s L)
                if l + 1 < N:
                    dfs(l + 1, mean + K @ nu, cov_next, c, seq + [int(i)], True)
                else:
                    dfs(l + 1, mean, cov, c, seq + [int(i)], True)

        dfs(0, mean0, cov0, 0.0, [], False)

    V = len(costs)
    feature = np.asarray(feats, dtype=np.int64)
    sequence = np.asarray(seqs, dtype=np.int64).reshape(V, N)
    cost = np.asarray(costs, dtype=float)
    # constraints ------------------------------------------------------------------------------------------------
    ub_rows, ub_cols = [], []
    r = 0
    b_ub = []
    for l in range(N):  # each measurement in at most one sequence: eq. 7-9 (65-66)
        for i in rows_of[l]:
            v = np.flatnonzero(sequence[:, l] == i) if V else np.zeros(0, np.int64)
            if v.size:
                ub_rows.append(np.full(v.size, r))
                ub_cols.append(v)
                b_ub.append(1.0)
                r += 1
    uniq_t = np.unique(feature)
    T = uniq_t.size
    for l in range(N):  # dummy counts at most T per frame: eq. 11-13 (68-69)
        v = np.flatnonzero(sequence[:, l] < 0) if V else np.zeros(0, np.int64)
        if v.size:
            ub_rows.append(np.full(v.size, r))
            ub_cols.append(v)
            b_ub.append(float(T))
            r += 1
    A_ub = _csr(ub_rows, ub_cols, r, V)
    eq_rows, eq_cols = [], []
    for q, t in enumerate(uniq_t):  # each feature in exactly one sequence: eq. 10 (67)
        v = np.flatnonzero(feature == t)
        eq_rows.append(np.full(v.size, q))
        eq_cols.append(v)
    A_eq = _csr(eq_rows, eq_cols, T, V)
    return MdaProgram(frames=frames, decide=decide, feature=feature, sequence=sequence, cost=cost,
                      A_ub=A_ub, b_ub=np.asarray(b_ub, dtype=float), A_eq=A_eq, b_eq=np.ones(T))


def _csr(rows, cols, m, V):
    if rows:
        r = np.concatenate(rows)
        c = np.concatenate(cols)
    else:
        r = c = np.zeros(0, dtype=np.int64)
    return sparse.csr_matrix((np.ones(r.size), (r, c)), shape=(m, V))


def _log_gauss(nu: np.ndarray, S: np.ndarray) -> np.ndarray:
    """log N(nu_g; 0, S) for rows nu (g, 2) and one 2 x 2 S; -inf if S is not positive definite."""
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    if not (det > 0 and S[0, 0] > 0):
        return np.full(nu.shape[0], -np.inf)
    Sinv = np.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det
    m = np.einsum("ga,ab,gb->g", nu, Sinv, nu)
    return -0.5 * m - 0.5 * np.log(det) - np.log(2.0 * np.pi)


def solve_program(program: MdaProgram, integral: bool = False):
    """Solve the program: the LP relaxation (eq. 15) by HiGHS, or with ``integral`` the 0-1 program (eq. 14) by
    ``scipy.optimize.milp``. Returns (eta (V,), objective, ok)."""
    V = program.n_variables
    if V == 0:
        return np.zeros(0), 0.0, True
    if integral:
        cons = []
        if program.A_ub.shape[0]:
            cons.append(LinearConstraint(program.A_ub, -np.inf, program.b_ub))
        if program.A_eq.shape[0]:
            cons.append(LinearConstraint(program.A_eq, program.b_eq, program.b_eq))
        res = milp(program.cost, constraints=cons, integrality=np.ones(V), bounds=Bounds(0.0, 1.0))
        ok = res.status == 0 and res.x is not None
        return (np.round(res.x) if ok else np.zeros(V)), (float(res.fun) if ok else np.nan), ok
    res = linprog(program.cost,
                  A_ub=program.A_ub if program.A_ub.shape[0] else None,
                  b_ub=program.b_ub if program.A_ub.shape[0] else None,
                  A_eq=program.A_eq if program.A_eq.shape[0] else None,
                  b_eq=program.b_eq if program.A_eq.shape[0] else None,
                  bounds=(0.0, None), method="highs")
    ok = res.status == 0 and res.x is not None
    return (res.x if ok else np.zeros(V)), (float(res.fun) if ok else np.nan), ok


def _marginals(program: MdaProgram, eta: np.ndarray, rows: np.ndarray) -> dict[int, tuple[int, float]]:
    """For each measurement in rows: (feature column, marginal weight) of its largest marginal."""
    out = {}
    for l in range(program.frames.size):
        col = program.sequence[:, l]
        for i in rows:
            v = np.flatnonzero(col == i)
            if v.size == 0:
                continue
            feats = program.feature[v]
            best_t, best_w = -1, 0.0
            for t in np.unique(feats):
                wt = float(eta[v[feats == t]].sum())
                if wt > best_w:
                    best_t, best_w = int(t), wt
            out[int(i)] = (best_t, best_w)
    return out


def _single_frame(problem: AssociationProblem, rows: np.ndarray, s: MDASettings) -> np.ndarray:
    """Fallback: the single-frame likelihood assignment of the decided measurements (agents._common)."""
    return likelihood_assignment(problem, rows, _nominal_pd(problem, s))


def _second_frame_support(problem: AssociationProblem, i: int, later: np.ndarray) -> bool:
    """Is some measurement in ``later`` compatible with a landmark initialised from measurement i (eq. 26-28)?"""
    if later.size == 0:
        return False
    sm = problem.sensor_model
    pi = problem.z_pose_index[i]
    x = problem.state_mean
    P = problem.state_cov
    m, Gx, Gz = sm.inverse(x[pi], problem.z[i][None, :])
    m, Gx, Gz = m[0], Gx[0], Gz[0]
    for j in later:
        pj = problem.z_pose_index[j]
        zp, Hx, Hm = sm.measure(x[pj], m[None, :])
        zp, Hx, Hm = zp[0], Hx[0], Hm[0]
        idx = np.concatenate([pi, pj])
        J = np.concatenate([Hm @ Gx, Hx], axis=1)  # d z_j / d (pose_i, pose_j)
        Jz = Hm @ Gz
        S = J @ P[np.ix_(idx, idx)] @ J.T + Jz @ problem.R @ Jz.T + problem.R
        nu = sm.residual(problem.z[j][None, :], zp[None, :])[0]
        try:
            d2 = float(nu @ np.linalg.solve(S, nu))
        except np.linalg.LinAlgError:
            continue
        if d2 <= problem.gate:
            return True
    return False


class _StepInfo:
    __slots__ = ("variables", "fractional", "milp", "failed", "fallback")

    def __init__(self):
        self.variables = 0
        self.fractional = False
        self.milp = False
        self.failed = False
        self.fallback = False


def _decide(problem: AssociationProblem, s: MDASettings, info: _StepInfo | None = None) -> np.ndarray:
    info = info if info is not None else _StepInfo()
    n = problem.n_measurements
    out = np.full(n, UNDECIDED, dtype=np.int64)
    frames, decide = _window(problem, s)
    out[~decide] = DEFER
    rows = np.flatnonzero(decide)
    if rows.size == 0:
        return out
    assoc = np.full(n, UNDECIDED, dtype=np.int64)
    later_taken: set[int] = set()  # deferred measurements the program gives to a feature (marginal > 1/2)
    if problem.n_landmarks:
        try:
            prog = _build(problem, s)
        except _TooLarge:
            prog = None
        if prog is None:
            info.fallback = True
            assoc = _single_frame(problem, rows, s)
        else:
            info.variables = prog.n_variables
            eta, _, ok = solve_program(prog)
            if ok and np.any(np.abs(eta - np.round(eta)) > _INTEGRAL_TOL):
                info.fractional = True
                if s.fractional == "milp":
                    eta_i, _, ok_i = solve_program(prog, integral=True)
                    if ok_i:
                        eta, info.milp = eta_i, True
            if not ok:
                info.failed = True
                assoc = _single_frame(problem, rows, s)
            else:
                for i, (t, wt) in _marginals(prog, eta, rows).items():
                    if wt > 0.5 and t >= 0:
                        assoc[i] = problem.landmark_ids[t]
                if s.new_needs_second_frame:
                    later_taken = {i for i, (t, wt) in _marginals(prog, eta, np.flatnonzero(~decide)).items()
                                   if wt > 0.5 and t >= 0}
    out[rows] = assoc[rows]
    out = finish_decisions(problem, out, s.new_landmarks, s.birth_density)  # DEFER entries stay
    if s.new_needs_second_frame:
        # support must come from a later measurement left unassociated (not one the program gives to a feature)
        later_all = np.array([j for j in np.flatnonzero(~decide).tolist() if j not in later_taken], dtype=np.int64)
        for i in np.flatnonzero(out == NEW):
            later = later_all[problem.z_frame[later_all] > problem.z_frame[i]]
            if later.size and not _second_frame_support(problem, int(i), later):
                out[i] = CLUTTER
    return out


def mda(problem: AssociationProblem, **settings) -> np.ndarray:
    """MDA decisions (n,) for one step: landmark ids, NEW or CLUTTER for the decided measurements and DEFER for
    the rest (see the module docstring). Settings: :class:`MDASettings`."""
    s = make_settings(MDASettings, "mda", settings)
    return _decide(check_problem(problem, "mda"), s)


class MDAAgent:
    """Two-frame (N-frame) multidimensional assignment data association (``mda``); see the module docstring.

    Reference: W. S. Wijesoma, L. D. L. Perera, M. D. Adams, IEEE Trans. Robot. 22(2):350-365, 2006.
    Statistics: ``steps``, ``lp_solves``, ``variables`` (total), ``max_variables_step``, ``fractional_steps``,
    ``milp_steps``, ``solver_failures``, ``fallback_steps``.
    """

    name = "mda"

    def __init__(self, **settings):
        self.settings = make_settings(MDASettings, "mda", settings)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._c = dict(steps=0, lp_solves=0, variables=0, max_variables_step=0, fractional_steps=0, milp_steps=0,
                       solver_failures=0, fallback_steps=0)

    def act(self, problem: AssociationProblem) -> np.ndarray:
        info = _StepInfo()
        d = _decide(check_problem(problem, "mda"), self.settings, info)
        c = self._c
        c["steps"] += 1
        c["lp_solves"] += int(info.variables > 0)
        c["variables"] += info.variables
        c["max_variables_step"] = max(c["max_variables_step"], info.variables)
        c["fractional_steps"] += int(info.fractional)
        c["milp_steps"] += int(info.milp)
        c["solver_failures"] += int(info.failed)
        c["fallback_steps"] += int(info.fallback)
        return d

    def stats(self) -> dict:
        return dict(self._c)
