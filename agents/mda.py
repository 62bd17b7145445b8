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
instead of eta in {0, 1} (eq. 15, in place of eq. 14). The ``solver`` setting picks how the linear program is
solved (:mod:`agents.mda_lp`): ``"decomposed"`` (default) takes each feature's cheapest sequence where these share no
measurement, which a dual point certifies as the unique optimum, and solves the components where they conflict by a
small simplex with its own certificate (HiGHS where no unique optimum is certified); ``"highs"`` gives the whole
program to HiGHS (``scipy.optimize.linprog(method="highs")``); ``"cvxpy"`` formulates it in cvxpy (the ``cvxpy``
extra). All three return the same optimum where it is unique.

The enumeration of the variables (their sequences and costs, with the EKF updates along them) is written once in
numpy (``_expand``, the reference, ``kernels="numpy"``) and once compiled by numba for the range-bearing sensor
(:mod:`agents.mda_kernel`; ``kernels="auto"``, the default, takes it where numba imports). The two give the same
variables and the costs to rounding (tested, with the decisions).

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

Tentative features (as the paper has them)
------------------------------------------
Every feature in view is explained by exactly one sequence (eq. 10), and a missed frame costs -ln(1 - p_d) whether
the feature is confirmed or a tentative one born from one clutter return (section III-B treats both alike). So the
program may give a mapped landmark's returns to a tentative feature beside it when that is cheaper than the mapped
landmark's own sequence plus the tentative feature's misses; the duplicate can then be confirmed. The measured
cases and their share of MDA's missed associations: ``docs/results/association-agents.md`` (``slam-gym reproduce
mda-fig7-diagnosis``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from slam_gym.kernels import KERNELS
from slam_gym.kernels import load as load_kernels
from slam_gym.models import RangeBearingSensor
from slam_gym.problem import CLUTTER, DEFER, NEW, AssociationProblem

from . import mda_lp
from ._common import (UNDECIDED, check_problem, clutter_intensity, finish_decisions, is_int, is_number,
                      likelihood_assignment, log_gauss2, make_settings, validate_fields)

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
    solver : the LP solver, one of :data:`agents.mda_lp.SOLVERS`: "decomposed" (the per-feature minima with their
        certificate, HiGHS where it fails), "highs" (HiGHS on the whole program), "cvxpy" (needs the cvxpy extra)
    new_landmarks, birth_density : the NEW / CLUTTER rule of agents._common
    kernels : "auto" (default: the compiled enumeration of :mod:`agents.mda_kernel` where numba imports and the
        sensor is range-bearing), "numba" or "numpy" (the reference)
    """

    window: int = 2
    fractional: str = "half"
    p_detect: float | None = None
    new_needs_second_frame: bool = False
    max_variables: int = 200_000
    solver: str = "decomposed"
    new_landmarks: bool = True
    birth_density: float | None = None
    kernels: str = "auto"

    def __post_init__(self):
        validate_fields(self, [
            ("window", is_int(self.window, 1), "must be an integer >= 1"),
            ("kernels", self.kernels in KERNELS, f"must be one of {KERNELS}"),
            ("fractional", self.fractional in _FRACTIONAL, f"must be one of {_FRACTIONAL}"),
            ("p_detect", self.p_detect is None or (is_number(self.p_detect) and 0.0 < self.p_detect < 1.0),
             "must be None or a number in (0, 1)"),
            ("new_needs_second_frame", isinstance(self.new_needs_second_frame, bool), "must be True or False"),
            ("max_variables", is_int(self.max_variables, 1), "must be an integer >= 1"),
            ("solver", self.solver in mda_lp.SOLVERS, f"must be one of {mda_lp.SOLVERS}"),
            ("new_landmarks", isinstance(self.new_landmarks, bool), "must be True or False"),
            ("birth_density", self.birth_density is None or is_number(self.birth_density, 0.0),
             "must be None or a finite number >= 0"),
        ])
        if self.solver == "cvxpy" and not mda_lp.cvxpy_available():
            raise ImportError("MDASettings.solver='cvxpy' needs cvxpy: pip install 'slam-gym[cvxpy]'")


@dataclass(frozen=True, eq=False)
class MdaProgram:
    """The relaxed 0-1 program of one step (eq. 6-15): minimise cost @ eta subject to
    A_ub eta <= b_ub, A_eq eta = b_eq, eta >= 0 (the rows of :func:`agents.mda_lp.constraint_matrices`, built on
    first use).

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

    @property
    def n_variables(self) -> int:
        return int(self.cost.shape[0])

    @cached_property
    def _matrices(self):
        return mda_lp.constraint_matrices(self.feature, self.sequence)

    A_ub = property(lambda self: self._matrices[0], doc="(rows, V) CSR, the inequality rows")
    b_ub = property(lambda self: self._matrices[1], doc="their right-hand sides")
    A_eq = property(lambda self: self._matrices[2], doc="(features, V) CSR, the equality rows")
    b_eq = property(lambda self: self._matrices[3], doc="their right-hand sides (ones)")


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
    """The program, its variables enumerated frame by frame for all features at once. A node is a feature with a
    partial sequence and the local joint Gaussian conditioned on its measurements; at each frame every node gets its
    dummy child and a child conditioned on each measurement of that frame in the feature's gate. Variables are
    ordered by feature, then by sequence (frame by frame, the dummy before the measurements in index order)."""
    frames, decide = _window(problem, s)
    N = frames.size
    n, L = problem.n_measurements, problem.n_landmarks
    gated = problem.gated if L else np.zeros((n, 0), dtype=bool)
    feats = np.flatnonzero(gated.any(axis=0))  # features without a gated measurement: the all-dummy constant
    if feats.size == 0:
        return MdaProgram(frames=frames, decide=decide, feature=np.zeros(0, np.int64),
                          sequence=np.zeros((0, N), np.int64), cost=np.zeros(0))
    rows_of = [np.flatnonzero(problem.z_frame == f) for f in frames]
    lam = clutter_intensity(problem, problem.z)
    pdt = problem.p_detect[feats]
    pd = np.where((frames == problem.frame)[None, :] & (pdt[:, None] > 0), pdt[:, None], _nominal_pd(problem, s))
    pd = np.clip(pd, _P_MIN, 1.0 - _P_MIN)  # (features, N)
    # local joint Gaussian of (the pose of each window frame, landmark t), one per feature
    poses = np.concatenate([problem.z_pose_index[rows[0]] for rows in rows_of])
    idx = np.concatenate([np.broadcast_to(poses, (feats.size, 3 * N)), problem.landmark_index[feats]], axis=1)
    mean = problem.state_mean[idx]
    cov = problem.state_cov[idx[:, :, None], idx[:, None, :]]
    if _compiled(s, problem):
        node_f, seq, cost = _expand_compiled(problem, s, gated, feats, rows_of, lam, pd, mean, cov)
    else:
        node_f, seq, cost = _expand(problem, s, gated, feats, rows_of, lam, pd, mean, cov)
    order = np.lexsort(tuple(seq[:, l] for l in range(N - 1, -1, -1)) + (node_f,))
    return MdaProgram(frames=frames, decide=decide, feature=feats[node_f[order]], sequence=seq[order],
                      cost=cost[order])


def _compiled(s: MDASettings, problem: AssociationProblem) -> bool:
    """Whether the step takes :mod:`agents.mda_kernel`: compiled kernels chosen, the range-bearing sensor."""
    return type(problem.sensor_model) is RangeBearingSensor and load_kernels(s.kernels).name == "numba"


def _expand(problem, s, gated, feats, rows_of, lam, pd, mean, cov):
    """The numpy reference of the enumeration: (node_f, seq, cost), the feature row, sequence and cost of each
    variable, in the order they are made (:func:`_build` sorts them)."""
    N = len(rows_of)
    D = mean.shape[1]
    lm = slice(3 * N, 3 * N + 2)
    R = problem.R
    sm = problem.sensor_model
    # nodes: feature (row of feats), mean, covariance, cost, sequence so far, conditioned on some measurement
    node_f = np.arange(feats.size)
    cost = np.zeros(feats.size)
    seq = np.zeros((feats.size, 0), dtype=np.int64)
    cond = np.zeros(feats.size, dtype=bool)
    for l in range(N):
        Gl = gated[np.ix_(rows_of[l], feats)]  # (measurements of frame l, features)
        parts = [(node_f, mean, cov, cost - np.log1p(-pd[node_f, l]),  # the dummy, eq. 37 / 38 / 40
                  np.concatenate([seq, np.full((seq.shape[0], 1), -1)], axis=1), cond)]
        act = np.flatnonzero(Gl[:, node_f].any(axis=0))
        if act.size:
            ps = slice(3 * l, 3 * l + 3)
            a_f = node_f[act]
            zp, Hx, Hm = np.empty((act.size, 2)), np.empty((act.size, 2, 3)), np.empty((act.size, 2, 2))
            c1 = cond[act]
            if c1.any():  # eq. 49-52: predict at the updated estimate
                m1 = mean[act[c1]]
                zp[c1], Hx[c1], Hm[c1] = sm.measure(m1[:, ps], m1[:, lm])
            if not c1.all():  # eq. 29-32: the problem's own prediction from this frame's pose
                f0 = a_f[~c1]
                i0 = rows_of[l][np.argmax(Gl[:, f0], axis=0)]
                t0 = feats[f0]
                zp[~c1], Hx[~c1], Hm[~c1] = problem.z_pred[i0, t0], problem.H_pose[i0, t0], problem.H_landmark[i0, t0]
            H = np.zeros((act.size, 2, D))
            H[:, :, ps] = Hx
            H[:, :, lm] = Hm
            PHt = cov[act] @ H.transpose(0, 2, 1)
            S = H @ PHt + R
            S = 0.5 * (S + S.transpose(0, 2, 1))
            pa, pr = np.nonzero(Gl[:, a_f].T)  # (node among act, measurement of frame l), by node then measurement
            zi = rows_of[l][pr]
            nus = sm.residual(problem.z[zi], zp[pa])  # eq. 31 / 51
            ll = log_gauss2(nus, S[pa])  # eq. 39 / 41 / 53; -inf where S is not positive definite
            ok = np.isfinite(ll)
            pa, zi, nus, ll = pa[ok], zi[ok], nus[ok], ll[ok]
            nd = act[pa]
            c_cost = cost[nd] - np.log(pd[node_f[nd], l]) + np.log(lam[zi]) - ll  # -ln(p_d V_s L)
            c_seq = np.concatenate([seq[nd], zi[:, None]], axis=1)
            if l + 1 == N:
                c_mean, c_cov = mean[nd], cov[nd]
            else:  # the EKF update with the measurement (eq. 43-48), Joseph form: stays symmetric PSD
                K = PHt[pa] @ np.linalg.inv(S[pa])
                IKH = np.eye(D) - K @ H[pa]
                c_cov = IKH @ cov[nd] @ IKH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
                c_mean = mean[nd] + (K @ nus[:, :, None])[:, :, 0]
            parts.append((node_f[nd], c_mean, c_cov, c_cost, c_seq, np.ones(nd.size, dtype=bool)))
        node_f, mean, cov, cost, seq, cond = (np.concatenate(x) for x in zip(*parts))
        if cost.size > s.max_variables:
            raise _TooLarge
    return node_f, seq, cost


def _expand_compiled(problem, s, gated, feats, rows_of, lam, pd, mean, cov):
    """:func:`_expand` through :func:`agents.mda_kernel.expand`, with the problem's predictions of each feature
    from each window frame's pose gathered (the first gated measurement of the frame, as the reference takes)."""
    from .mda_kernel import expand

    N, F = len(rows_of), feats.size
    gated_w = np.ascontiguousarray(gated[:, feats])  # (n, F), gathered once for the predictions and the kernel
    zp0, Hx0, Hm0 = np.zeros((N, F, 2)), np.zeros((N, F, 2, 3)), np.zeros((N, F, 2, 2))
    for l, rows in enumerate(rows_of):
        i0 = rows[np.argmax(gated_w[rows], axis=0)]  # features without a gated one: unused
        zp0[l], Hx0[l], Hm0[l] = problem.z_pred[i0, feats], problem.H_pose[i0, feats], problem.H_landmark[i0, feats]
    rows_ptr = np.zeros(N + 1, dtype=np.int64)
    np.cumsum([r.size for r in rows_of], out=rows_ptr[1:])
    node_f, seq, cost, too_large = expand(
        np.ascontiguousarray(mean, dtype=np.float64), np.ascontiguousarray(cov, dtype=np.float64), pd, rows_ptr,
        np.concatenate(rows_of).astype(np.int64), gated_w,
        np.ascontiguousarray(problem.z, dtype=np.float64), np.asarray(lam, dtype=np.float64), zp0, Hx0, Hm0,
        np.ascontiguousarray(problem.R, dtype=np.float64), s.max_variables)
    if too_large:
        raise _TooLarge
    return node_f, seq, cost


def solve_program(program: MdaProgram, integral: bool = False, solver: str = "decomposed"):
    """Solve the program: the LP relaxation (eq. 15) by ``solver`` (:data:`agents.mda_lp.SOLVERS`), or with
    ``integral`` the 0-1 program (eq. 14) by ``scipy.optimize.milp``. Returns (eta (V,), objective, ok)."""
    if integral:
        return mda_lp.solve_milp(program.cost, program.A_ub, program.b_ub, program.A_eq, program.b_eq)
    if solver == "highs":
        return mda_lp.solve_highs(program.cost, program.A_ub, program.b_ub, program.A_eq, program.b_eq)
    return mda_lp.solve(solver, program.feature, program.sequence, program.cost)[:3]


def _pair_weights(program: MdaProgram, eta: np.ndarray, rows: np.ndarray):
    """The marginals w(i, t) > 0 of measurements in ``rows``: arrays (i, t, w), sorted by i then t."""
    v_of, l_of = np.nonzero(program.sequence >= 0)
    i_of = program.sequence[v_of, l_of]
    keep = np.isin(i_of, rows) & (eta[v_of] > 0)
    v_of, i_of = v_of[keep], i_of[keep]
    if v_of.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    t_of = program.feature[v_of]
    key = i_of * (int(t_of.max()) + 1) + t_of
    uniq, inv = np.unique(key, return_inverse=True)
    w = np.bincount(inv, weights=eta[v_of], minlength=uniq.size)
    return uniq // (int(t_of.max()) + 1), uniq % (int(t_of.max()) + 1), w


def _marginals(program: MdaProgram, eta: np.ndarray, rows: np.ndarray) -> dict[int, tuple[int, float]]:
    """For each measurement in rows that some variable holds: (feature column, marginal weight) of its largest
    marginal (the lowest column among equal ones), (-1, 0.0) where every marginal is 0."""
    held = np.unique(program.sequence[np.isin(program.sequence, rows)])
    out = {int(i): (-1, 0.0) for i in held}
    i, t, w = _pair_weights(program, eta, rows)
    for k in np.lexsort((t, -w, i))[::-1]:  # per i, the largest w (lowest t) is written last
        out[int(i[k])] = (int(t[k]), float(w[k]))
    return out


def _taken(program: MdaProgram, eta: np.ndarray, rows: np.ndarray):
    """Measurements of ``rows`` whose marginal for some feature exceeds 1/2, and those features (the constraints let
    at most one feature pass)."""
    i, t, w = _pair_weights(program, eta, rows)
    big = w > 0.5
    return i[big], t[big]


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
    __slots__ = ("variables", "highs_features", "fractional", "milp", "failed", "fallback")

    def __init__(self):
        self.variables = 0
        self.highs_features = 0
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
            eta, _, ok, info.highs_features = mda_lp.solve(s.solver, prog.feature, prog.sequence, prog.cost)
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
                i, t = _taken(prog, eta, rows)
                assoc[i] = problem.landmark_ids[t]
                if s.new_needs_second_frame:
                    later_taken = set(_taken(prog, eta, np.flatnonzero(~decide))[0].tolist())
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
    ``milp_steps``, ``solver_failures``, ``fallback_steps``, ``highs_steps`` (solver "decomposed": steps where
    the certificate failed for some component, which HiGHS then solved).
    """

    name = "mda"

    def __init__(self, **settings):
        self.settings = make_settings(MDASettings, "mda", settings)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._c = dict(steps=0, lp_solves=0, variables=0, max_variables_step=0, fractional_steps=0, milp_steps=0,
                       solver_failures=0, fallback_steps=0, highs_steps=0)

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
        c["highs_steps"] += int(info.highs_features > 0)
        return d

    def stats(self) -> dict:
        return dict(self._c)
