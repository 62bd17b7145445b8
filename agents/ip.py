"""Data association by Kalman-filter innovation projections (IP), with its integrity bounds.

Joerger and Hassani, "A New Data Association Method Using Kalman Filter Innovation Vector Projections"
(``../shared/papers/innovation-projections-joerger-hassani.md``). Equation numbers below are the paper's.

The criterion (eq. 9-10)
------------------------
For k landmarks with predicted measurements h(x_bar) and a measurement vector z_hat, a candidate association i
orders the measurements by a permutation A_i; its innovation is gamma_i = W (A_i z_hat - h(x_bar)) with
W^T W = Y^-1 (eq. 1). The best guess of the mean innovation of a wrong association j, were the reference ordering
correct, is gamma_bar_j = W (A_j - I) h(x_bar) (eq. 9), and the association chosen is
i* = argmin_i beta^T gamma_i with beta = sum_j gamma_bar_j (eq. 10). Any W with W^T W = Y^-1 gives the same
projections (beta^T gamma_i = u^T Y^-1 (A_i z_hat - h) with u = sum_j (A_j - I) h), so no matrix square root is
taken. Here Y_i = A_i V A_i^T + H P H^T is the same for every i because every measurement has the same noise V
(R per measurement), as in the paper's examples.

The integrity bounds
--------------------
IP bound (eq. 17-20): with the chosen association as the correct one (A_0), a wrong association i wins when
zeta_i <= T_i, zeta_i ~ N(0, sigma_i^2), so P(CA) >= 1 - sum_i Phi(T_i / sigma_i). :func:`ip_bound` evaluates
T_i = -beta^T W (A_i A_0^T - I) h and sigma_i^2 = beta^T W D_i C D_i^T W^T beta for a given mean h and noise
covariance C: eq. 17 is h = h(x) (truth) and C = V; eq. 19 (what an agent can evaluate: no truth) is
h = h(x_bar) and C = V + H P H^T = Y. (The paper writes the last line of eq. 20 as Q{T_i / sigma_i} with
"zeta_i >= T_i"; with T_i < 0 for a separable wrong association the probability of zeta_i <= T_i is
Phi(T_i / sigma_i) = Q(|T_i| / sigma_i), which is what is computed.)
NIS bound (eq. 4-5): P(CA) >= P_chi2(n + m, y_min^2 / 4), with y_i the mean of the whitened innovation of wrong
association i, n measurements and m states.

The agent: clusters, clutter and new landmarks (the paper assumes neither)
--------------------------------------------------------------------------
Per frame, the pending measurements and landmarks are split into gated clusters (connected components of the
gate graph). Which measurements are landmark returns, and which are clutter or new, is decided first and
explicitly, by the single-frame likelihood assignment of :func:`agents._common.likelihood_assignment` (pairing
against miss + clutter, with the problem's p_D and clutter density). Within each cluster the IP criterion then
chooses among the candidate joint associations of those k returns to those k landmarks: every one-to-one pairing
that respects the gate (the reference being the likelihood assignment). The bounds are computed over the same
candidates with eq. 19 (no truth) and are conditional on the set of landmark returns being right; a step's figure
is the product over its clusters (1 where no cluster is ambiguous). A cluster whose candidate set exceeds
``max_hypotheses`` keeps the reference association and reports NaN. Measurements left without a landmark become
NEW or CLUTTER by the rule of :mod:`agents._common`. IP never defers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, LinAlgError
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.stats import chi2, norm

from slam_gym.problem import AssociationProblem

from ._common import (UNDECIDED, check_problem, finish_decisions, frame_groups, is_int, is_number,
                      likelihood_assignment, make_settings, validate_fields)

__all__ = ["IPSettings", "IPAgent", "ip", "ip_direction", "ip_select", "ip_bound", "nis_bound", "wa_means",
           "permutation_operator"]


# ---- the kernel: linear-Gaussian quantities ----------------------------------------------------------------------
def _res(residual, a, b):
    return a - b if residual is None else residual(a, b)


def wa_means(perms: np.ndarray, h: np.ndarray, residual=None) -> np.ndarray:
    """Mean innovations (A_j A_0^T - I) h of wrong associations, stacked (len(perms), k * b).

    perms : (q, k) int, slot permutations relative to the association taken as correct: under hypothesis j, slot l
        receives the measurement that the correct association gives slot ``perms[j, l]``
    h : (k, b) predicted measurement of each slot's landmark
    residual : optional ``residual(a, b)`` (e.g. bearing wrapping); plain difference by default
    """
    perms = np.asarray(perms, dtype=np.int64).reshape(-1, np.shape(h)[0])
    h = np.asarray(h, dtype=float)
    return np.stack([_res(residual, h[p], h).reshape(-1) for p in perms]) if perms.shape[0] else np.zeros((0, h.size))


def permutation_operator(perm: np.ndarray, b: int) -> np.ndarray:
    """D = A - I as a (k b, k b) matrix for a slot permutation: (D x)[l] = x[perm[l]] - x[l] (blocks of size b)."""
    perm = np.asarray(perm, dtype=np.int64)
    k = perm.size
    A = np.zeros((k, k))
    A[np.arange(k), perm] = 1.0
    return np.kron(A - np.eye(k), np.eye(b))


def ip_direction(perms: np.ndarray, h_pred: np.ndarray, Y: np.ndarray, residual=None) -> np.ndarray:
    """g = Y^-1 sum_j (A_j - I) h(x_bar): the projection direction of eq. 10 in innovation (unwhitened) space.

    ``perms`` are the wrong associations relative to the reference ordering (eq. 9). beta^T gamma_i = g^T (A_i z - h).
    """
    u = wa_means(perms, h_pred, residual).sum(axis=0)
    return cho_solve(cho_factor(Y, lower=True), u)


def ip_select(gammas: np.ndarray, g: np.ndarray) -> int:
    """Index of the association minimising the projection g^T gamma_i (eq. 10); gammas (q, k b) unwhitened."""
    return int(np.argmin(np.asarray(gammas) @ g))


def ip_bound(perms: np.ndarray, g: np.ndarray, h: np.ndarray, C: np.ndarray, residual=None):
    """Lower bound on P(CA) of the IP criterion (eq. 17-20).

    Parameters
    ----------
    perms : (q, k) wrong associations relative to the one taken as correct (A_0)
    g : (k b,) the direction of :func:`ip_direction`
    h : (k, b) mean measurement: h(x) for eq. 17, h(x_bar) for eq. 19
    C : (k b, k b) covariance of the error the permutations act on: V for eq. 17, Y = V + H P H^T for eq. 19

    Returns
    -------
    bound : 1 - sum_i Phi(T_i / sigma_i) (may be negative when the union bound is loose)
    risks : (q,) Phi(T_i / sigma_i), the bound on each wrong association's probability
    """
    perms = np.asarray(perms, dtype=np.int64).reshape(-1, np.shape(h)[0])
    b = np.shape(h)[1]
    y = wa_means(perms, h, residual)
    risks = np.empty(perms.shape[0])
    for q, p in enumerate(perms):
        T = -g @ y[q]
        Dg = permutation_operator(p, b).T @ g
        var = float(Dg @ C @ Dg)
        if var > 0:
            risks[q] = norm.cdf(T / np.sqrt(var))
        else:
            risks[q] = 1.0 if T >= 0 else 0.0
    return 1.0 - float(risks.sum()), risks


def nis_bound(perms: np.ndarray, h_pred: np.ndarray, Y: np.ndarray, n_states: int, residual=None) -> float:
    """The NIS lower bound on P(CA) (eq. 4-5): P_chi2(n + m, y_min^2 / 4), y_i^2 = |W (A_i - I) h|^2."""
    y = wa_means(perms, h_pred, residual)
    if y.shape[0] == 0:
        return 1.0
    F = cho_factor(Y, lower=True)
    y2 = np.einsum("qa,qa->q", y, cho_solve(F, y.T).T)
    return float(chi2.cdf(y2.min() / 4.0, y.shape[1] + n_states))


# ---- the agent ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IPSettings:
    """Settings of :class:`IPAgent` / :func:`ip`.

    Attributes
    ----------
    max_hypotheses : most candidate joint associations enumerated per cluster
    p_detect : detection probability used where the problem's is 0 (None: from the problem)
    new_landmarks, birth_density : the NEW / CLUTTER rule of agents._common
    """

    max_hypotheses: int = 5000
    p_detect: float | None = None
    new_landmarks: bool = True
    birth_density: float | None = None

    def __post_init__(self):
        validate_fields(self, [
            ("max_hypotheses", is_int(self.max_hypotheses, 1), "must be an integer >= 1"),
            ("p_detect", self.p_detect is None or (is_number(self.p_detect) and 0.0 < self.p_detect < 1.0),
             "must be None or a number in (0, 1)"),
            ("new_landmarks", isinstance(self.new_landmarks, bool), "must be True or False"),
            ("birth_density", self.birth_density is None or is_number(self.birth_density, 0.0),
             "must be None or a finite number >= 0"),
        ])


@dataclass
class IPStep:
    """What one IP step found: the decisions and the integrity figures (products over the clusters)."""

    decisions: np.ndarray
    ip_bound: float
    nis_bound: float
    clusters: int
    ambiguous: int
    truncated: int


def _bijections(gate: np.ndarray, limit: int):
    """Slot permutations p (k,) with gate[p[l], l] True for all l (gate[a, l]: reference measurement of slot a may
    go to slot l), identity first; None if more than ``limit``."""
    k = gate.shape[0]
    out = []
    cur = np.empty(k, dtype=np.int64)
    used = np.zeros(k, dtype=bool)

    def rec(l):
        if len(out) > limit:
            return
        if l == k:
            out.append(cur.copy())
            return
        opts = [l] + [a for a in range(k) if a != l]  # identity first
        for a in opts:
            if not used[a] and gate[a, l]:
                used[a] = True
                cur[l] = a
                rec(l + 1)
                used[a] = False

    rec(0)
    return None if len(out) > limit else np.array(out, dtype=np.int64).reshape(-1, k)


def ip_step(problem: AssociationProblem, settings: IPSettings | None = None) -> IPStep:
    """One IP step on a problem: decisions and integrity figures (see the module docstring)."""
    s = settings if settings is not None else IPSettings()
    check_problem(problem, "ip")
    n, L = problem.n_measurements, problem.n_landmarks
    out = np.full(n, UNDECIDED, dtype=np.int64)
    ipb, nisb = 1.0, 1.0
    n_clusters = n_amb = n_trunc = 0
    sm = problem.sensor_model
    if n and L:
        gated = problem.gated
        ref = likelihood_assignment(problem, np.arange(n), s.p_detect)
        for rows in frame_groups(problem):
            g = gated[rows]
            if not g.any():
                continue
            ii, cc = np.nonzero(g)
            m = rows.size
            graph = coo_matrix((np.ones(ii.size), (ii, m + cc)), shape=(m + L, m + L))
            nc, label = connected_components(graph, directed=False)
            for comp in np.unique(label[:m][g.any(axis=1)]):
                n_clusters += 1
                mrows = rows[(label[:m] == comp)]
                meas = mrows[ref[mrows] >= 0]
                if meas.size == 0:
                    continue
                cols = np.array([problem.column(int(j)) for j in ref[meas]], dtype=np.int64)
                k = meas.size
                out[meas] = ref[meas]
                if k < 2:
                    continue
                G = gated[meas[:, None], cols[None, :]]  # G[a, l]: measurement of slot a gated with slot l
                perms = _bijections(G, s.max_hypotheses)
                if perms is None:
                    n_trunc += 1
                    ipb = nisb = float("nan")
                    continue
                if perms.shape[0] < 2:
                    continue
                n_amb += 1
                _, Y = problem.joint_innovation(np.column_stack([meas, cols]))
                h = problem.z_pred[meas[0], cols]  # (k, 2): same pose for the frame
                try:
                    gdir = ip_direction(perms[1:], h, Y, sm.residual)
                except LinAlgError:
                    continue  # singular joint covariance: keep the likelihood assignment
                gam = np.stack([problem.innovation[meas[p], cols].reshape(-1) for p in perms])
                best = ip_select(gam, gdir)
                chosen = perms[best]
                for l in range(k):
                    out[meas[chosen[l]]] = problem.landmark_ids[cols[l]]
                # bounds relative to the chosen association: rho = chosen^-1 o perm
                inv = np.empty(k, dtype=np.int64)
                inv[chosen] = np.arange(k)
                rel = np.array([inv[p] for q, p in enumerate(perms) if q != best])
                b_ip, _ = ip_bound(rel, gdir, h, Y, sm.residual)  # eq. 19-20, the criterion's own direction
                b_nis = nis_bound(rel, h, Y, n_states=3 + 2 * k, residual=sm.residual)
                ipb *= min(max(b_ip, 0.0), 1.0)
                nisb *= b_nis
    d = finish_decisions(problem, out, s.new_landmarks, s.birth_density)
    return IPStep(d, ipb, nisb, n_clusters, n_amb, n_trunc)


def ip(problem: AssociationProblem, **settings) -> np.ndarray:
    """IP decisions (n,) for a problem: landmark ids, NEW or CLUTTER. Settings: :class:`IPSettings`."""
    return ip_step(problem, make_settings(IPSettings, "ip", settings)).decisions


class IPAgent:
    """Innovation-projection data association (``ip``); see the module docstring.

    Statistics: ``steps``, ``clusters``, ``ambiguous_clusters``, ``truncated_clusters``; the per-step integrity
    figures ``ip_bound_per_step`` and ``nis_bound_per_step`` (lists), their means and minima, and
    ``ip_bound_cumulative`` / ``nis_bound_cumulative`` (products over the steps, as eq. 8 accumulates P(CA_k)).
    """

    name = "ip"
    # the linear-Gaussian kernel, reachable from the agent object (the harness has agents by name only): the
    # reproduction of the paper's 1-D examples evaluates them outside any association problem
    ip_direction = staticmethod(ip_direction)
    ip_select = staticmethod(ip_select)
    ip_bound = staticmethod(ip_bound)
    nis_bound = staticmethod(nis_bound)

    def __init__(self, **settings):
        self.settings = make_settings(IPSettings, "ip", settings)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._ip: list[float] = []
        self._nis: list[float] = []
        self._clusters = self._amb = self._trunc = 0

    def act(self, problem: AssociationProblem) -> np.ndarray:
        r = ip_step(problem, self.settings)
        self._ip.append(r.ip_bound)
        self._nis.append(r.nis_bound)
        self._clusters += r.clusters
        self._amb += r.ambiguous
        self._trunc += r.truncated
        return r.decisions

    def stats(self) -> dict:
        ipb = np.asarray(self._ip, dtype=float)
        nisb = np.asarray(self._nis, dtype=float)

        def agg(f, a):
            return float(f(a)) if a.size and np.isfinite(a).any() else float("nan")

        return {
            "steps": len(self._ip),
            "clusters": self._clusters,
            "ambiguous_clusters": self._amb,
            "truncated_clusters": self._trunc,
            "ip_bound_mean": agg(np.nanmean, ipb),
            "nis_bound_mean": agg(np.nanmean, nisb),
            "ip_bound_min": agg(np.nanmin, ipb),
            "nis_bound_min": agg(np.nanmin, nisb),
            "ip_bound_cumulative": agg(np.nanprod, ipb),
            "nis_bound_cumulative": agg(np.nanprod, nisb),
            "ip_bound_per_step": ipb.tolist(),
            "nis_bound_per_step": nisb.tolist(),
        }
