"""Joint compatibility branch and bound (JCBB).

Neira and Tardos, "Data association in stochastic mapping using the joint compatibility test", IEEE T-RA 17(6),
2001. The interpretation tree runs over the pending measurements that have at least one gated candidate (in the
problem's order); at each level a measurement is paired with one of its gated landmarks (nearest first) or with
nobody (the "star" branch). A node is kept only when its whole hypothesis H is *jointly compatible*::

    D2_H = nu_H^T S_H^-1 nu_H <= chi2_{2k, p}          (k pairings, 2k dof)

with the stacked innovation nu_H and its full covariance S_H = H P H^T + blockdiag(R), including every
cross-correlation between the poses (current pose or the clones of deferred frames) and the landmarks involved
(the same quantity as :meth:`AssociationProblem.joint_innovation`). D2_H is computed incrementally: with the lower
Cholesky factor L of S_H and w = L^-1 nu_H, a new pairing q with cross-covariance C = cov(nu_H, nu_q) gives::

    L21 = (L^-1 C)^T,  L22 = chol(S_q - L21 L21^T),  w_q = L22^-1 (nu_q - L21 w),  D2_{H+q} = D2_H + |w_q|^2

(The agent keeps L^-1 rather than L, extended block by block, so that each step is a small matrix product.)
The search keeps the hypothesis with the most pairings, ties broken by the smaller joint NIS (as in the paper). The
bound prunes a branch that cannot reach more pairings than the best so far, or the same number with a smaller NIS
(D2 never decreases along a branch). How many pairings a branch can still add is bounded in one of two ways
(``bound``):

- ``"count"``, the paper's: every measurement still to place could be paired.
- ``"matching"`` (the default): the measurements still to place can add at most a maximum matching of them to
  their gated landmarks, a landmark at most once per frame. In clutter several returns share one landmark's gate,
  and this bound counts that landmark once where the paper's counts every return. The bound for each suffix of
  the measurement order is computed once per problem, by adding the measurements from the last one and searching
  one augmenting path for each (Kuhn's algorithm: adding one vertex raises a maximum matching by at most one, and
  only along a path from it). Both bounds are admissible, so a search that no budget cuts returns the same
  hypothesis under either, the matching bound through fewer nodes (tested against each other and against brute
  force); where a budget cuts the search, the two may stop at different hypotheses.

Each node's hypothesis is jointly compatible, so the result is the best among hypotheses whose every prefix (in
measurement order) is jointly compatible: the hypotheses the tree can reach.

The search is written once in numpy here (the reference, ``kernels="numpy"``) and once compiled by numba in
:mod:`agents.jcbb_kernel` (``"numba"``; ``"auto"``, the default, takes it where numba imports). The joint NIS agrees
to rounding, so the two visit the same nodes and find the same hypothesis unless a joint test or a tie falls within
that rounding (tested).

p is the probability behind the individual gate (``problem.gate``) unless ``joint_probability`` is given. An
optional node or time budget stops the search early with the best hypothesis found so far; the agent counts such
steps in its statistics. Within one frame a landmark is paired at most once. Unpaired measurements become NEW or
CLUTTER by the rule of :mod:`agents._common`. JCBB never defers.

Tentative landmarks (``tentative``) and what limits JCBB on MdaDense
-------------------------------------------------------------------
Neira and Tardos maximise the number of pairings with the features of the stochastic map: a spurious pairing is
unlikely to be jointly compatible, so "more pairings" means "more of the truth". That premise fails for the
back-end's *tentative* landmarks: every clutter return outside every gate starts one (Wijesoma et al., section
III-B), it is broad (initialised from one return) and so it is jointly compatible with the next frame's clutter
at almost no cost in joint NIS. With ``tentative="together"`` (the default, the published algorithm on this
back-end's map) tentative landmarks are candidates of the tree like confirmed ones. With ``tentative="after"`` the
tree runs over the *confirmed* landmarks only (the map the pose is estimated from: a tentative landmark's update
touches that landmark alone), and the measurements it leaves unpaired then go to gated tentative landmarks, nearest
first (:func:`agents._common.pair_tentative`; nn has the same setting).

What these rules do on MdaDense (how often tentative pairings are with clutter, why JCBB does not beat nn
there) is measured in docs/results/association-agents.md (``slam-gym reproduce mda-fig7-diagnosis``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from slam_gym.kernels import KERNELS
from slam_gym.kernels import load as load_kernels
from slam_gym.problem import AssociationProblem

from ._common import (TENTATIVE_RULES, UNDECIDED, check_problem, finish_decisions, is_int, is_number,
                      joint_thresholds, make_settings, pair_tentative, validate_fields)

# joint_thresholds: the chi-square thresholds of the joint compatibility test, public here for diagnostics
__all__ = ["JCBBSettings", "JcbbResult", "JCBBAgent", "jcbb", "jcbb_search", "joint_thresholds", "BOUNDS"]

#: how the search bounds the pairings a branch can still add (module docstring)
BOUNDS = ("matching", "count")


@dataclass(frozen=True)
class JCBBSettings:
    """Settings of :class:`JCBBAgent` / :func:`jcbb`.

    Attributes
    ----------
    joint_probability : probability of the joint chi-square test (None: the gate's probability)
    max_nodes : stop after this many tree nodes (None: no limit), keeping the best hypothesis so far
    max_time_ms : stop after this much search time [ms] (None: no limit)
    new_landmarks, birth_density : the NEW / CLUTTER rule of agents._common
    tentative : "together" (tentative landmarks are candidates of the tree like confirmed ones) or "after" (the tree
        pairs confirmed landmarks only; measurements it leaves unpaired then go to gated tentative landmarks,
        nearest first)
    bound : "matching" (default) or "count" (the paper's): how the search bounds the pairings a branch can still
        add (module docstring); without a budget cut the hypothesis is the same, the number of nodes is not
    kernels : "auto" (default: the compiled search where numba imports), "numba" or "numpy" (the reference); a
        search with ``max_time_ms`` runs the reference, which reads the clock
    """

    joint_probability: float | None = None
    max_nodes: int | None = None
    max_time_ms: float | None = None
    new_landmarks: bool = True
    birth_density: float | None = None
    tentative: str = "together"
    bound: str = "matching"
    kernels: str = "auto"

    def __post_init__(self):
        validate_fields(self, [
            ("tentative", self.tentative in TENTATIVE_RULES, f"must be one of {TENTATIVE_RULES}"),
            ("bound", self.bound in BOUNDS, f"must be one of {BOUNDS}"),
            ("kernels", self.kernels in KERNELS, f"must be one of {KERNELS}"),
            ("joint_probability", self.joint_probability is None
             or (is_number(self.joint_probability) and 0.0 < self.joint_probability < 1.0),
             "must be None or a number in (0, 1)"),
            ("max_nodes", self.max_nodes is None or is_int(self.max_nodes, 1), "must be None or an integer >= 1"),
            ("max_time_ms", self.max_time_ms is None or is_number(self.max_time_ms, 0.0, strict_low=True),
             "must be None or a number > 0"),
            ("new_landmarks", isinstance(self.new_landmarks, bool), "must be True or False"),
            ("birth_density", self.birth_density is None or is_number(self.birth_density, 0.0),
             "must be None or a finite number >= 0"),
        ])


@dataclass(frozen=True)
class JcbbResult:
    """The hypothesis JCBB found.

    pairs : (k, 2) int, (measurement index, landmark column) of each pairing, in measurement order
    nis : joint NIS of the hypothesis (0 for the empty one)
    nodes : interpretation-tree nodes visited
    truncated : True when the node or time budget stopped the search
    """

    pairs: np.ndarray
    nis: float
    nodes: int
    truncated: bool


class _Stop(Exception):
    pass


def _suffix_matching(keys: list[list[tuple[int, int]]]) -> list[int]:
    """(M + 1,) the size of a maximum matching of measurements pos .. M-1 to their keys (each key once), for
    every pos; keys[pos] lists the (frame, landmark) keys measurement pos may take. The measurements are added from
    the last one, each with one augmenting-path search (Kuhn's algorithm), depth first with an explicit stack: an
    augmenting path may pass through every measurement already matched, deeper than Python's recursion limit."""
    owner: dict[tuple[int, int], int] = {}

    def augment(p: int) -> bool:
        seen: set = set()
        stack = [(p, iter(keys[p]))]  # the measurements along the path, each with the keys it has still to try
        path: list[tuple[int, int]] = []  # path[i]: the key stack[i] tries, held by stack[i + 1]
        while stack:
            for key in stack[-1][1]:
                if key in seen:
                    continue
                seen.add(key)
                path.append(key)
                q = owner.get(key)
                if q is None:  # a free key: each measurement on the path takes the key it tried
                    for (m, _), k in zip(stack, path):
                        owner[k] = m
                    return True
                stack.append((q, iter(keys[q])))
                break
            else:  # every key of the top measurement tried: back to the one that led to it
                stack.pop()
                if path:
                    path.pop()
        return False

    out = [0] * (len(keys) + 1)
    for p in range(len(keys) - 1, -1, -1):
        out[p] = out[p + 1] + int(augment(p))
    return out


def jcbb_search(problem: AssociationProblem, joint_probability: float | None = None, max_nodes: int | None = None,
                max_time_ms: float | None = None, columns: np.ndarray | None = None,
                bound: str = "matching", kernels: str = "auto") -> JcbbResult:
    """Run the branch and bound on a problem; see the module docstring.

    ``columns`` : optional (L,) bool, the landmark columns the tree may pair (None: all).
    ``bound`` : "matching" or "count" (:data:`BOUNDS`).
    ``kernels`` : "auto", "numba" or "numpy" (:class:`JCBBSettings`).
    """
    check_problem(problem, "jcbb")
    if bound not in BOUNDS:
        raise ValueError(f"jcbb: bound must be one of {BOUNDS}, got {bound!r}")
    if max_nodes is not None and not is_int(max_nodes, 1):
        raise ValueError(f"jcbb: max_nodes must be None or an integer >= 1, got {max_nodes!r}")
    compiled = load_kernels(kernels).name == "numba" and max_time_ms is None
    n = problem.n_measurements
    gated = problem.gated if problem.n_landmarks else np.zeros((n, 0), dtype=bool)
    if columns is not None:
        columns = np.asarray(columns, dtype=bool)
        if columns.shape != (problem.n_landmarks,):
            raise ValueError(f"jcbb: columns must be an (L,) bool array, L = {problem.n_landmarks}, "
                             f"got shape {columns.shape}")
        gated = gated & columns[None, :]
    meas = np.flatnonzero(gated.any(axis=1)).tolist()
    M = len(meas)
    if M == 0:
        return JcbbResult(np.zeros((0, 2), dtype=np.int64), 0.0, 0, False)
    cands = [problem.candidates(i) for i in meas]
    if columns is not None:
        cands = [c[columns[c]] for c in cands]
    thr = joint_thresholds(problem, M, joint_probability)
    P = problem.state_cov
    R = problem.R
    frames = problem.z_frame
    if bound == "matching":  # reach[pos]: the most pairings measurements pos .. M-1 can still add
        reach_from = _suffix_matching([[(int(frames[i]), int(c)) for c in cs] for i, cs in zip(meas, cands)])
    else:
        reach_from = list(range(M, -1, -1))
    if compiled:
        return _compiled_search(problem, meas, cands, thr, reach_from, max_nodes)

    # per-level storage (a DFS touches one level at a time)
    Linv = np.zeros((2 * M, 2 * M))  # inverse of the lower Cholesky factor of S_H (lower triangular)
    w = np.zeros(2 * M)
    idx_stack = np.zeros((M, 5), dtype=np.int64)
    H_stack = np.zeros((M, 2, 5))
    pair_stack = np.zeros((M, 2), dtype=np.int64)
    used: set[tuple[int, int]] = set()

    best = {"k": 0, "nis": 0.0, "pairs": np.zeros((0, 2), dtype=np.int64)}
    count = {"nodes": 0}
    t0 = time.perf_counter()
    limit_s = None if max_time_ms is None else max_time_ms / 1000.0

    def extend(k, i, c):
        """Joint NIS increment of pairing (i, c) given the k pairings on the stack; None if S is not PD."""
        idx_q = np.concatenate([problem.z_pose_index[i], problem.landmark_index[c]])
        H_q = np.concatenate([problem.H_pose[i, c], problem.H_landmark[i, c]], axis=1)  # (2, 5)
        S_q = H_q @ P[np.ix_(idx_q, idx_q)] @ H_q.T + R
        nu_q = problem.innovation[i, c]
        if k:
            Pc = P[idx_stack[:k, :, None], idx_q[None, None, :]]  # (k, 5, 5)
            C = np.einsum("kab,kbc,dc->kad", H_stack[:k], Pc, H_q).reshape(2 * k, 2)
            L21 = (Linv[: 2 * k, : 2 * k] @ C).T  # (2, 2k) = (L^-1 C)^T
            M22 = S_q - L21 @ L21.T
            r = nu_q - L21 @ w[: 2 * k]
        else:
            L21 = np.zeros((2, 0))
            M22 = S_q
            r = nu_q
        a = M22[0, 0]
        if not a > 0:
            return None
        l11 = np.sqrt(a)
        l21 = M22[1, 0] / l11
        b = M22[1, 1] - l21 * l21
        if not b > 0:
            return None
        l22 = np.sqrt(b)
        w0 = r[0] / l11
        w1 = (r[1] - l21 * w0) / l22
        L22inv = np.array([[1.0 / l11, 0.0], [-l21 / (l11 * l22), 1.0 / l22]])
        return idx_q, H_q, L21, L22inv, np.array([w0, w1]), w0 * w0 + w1 * w1

    def rec(pos, k, nis):
        if max_nodes is not None and count["nodes"] >= max_nodes:
            raise _Stop  # the budget is spent: this node is not visited
        count["nodes"] += 1
        if limit_s is not None and (count["nodes"] & 63) == 0 and time.perf_counter() - t0 > limit_s:
            raise _Stop
        if pos == M:
            if k > best["k"] or (k == best["k"] and nis < best["nis"]):
                best.update(k=k, nis=nis, pairs=pair_stack[:k].copy())
            return
        i = meas[pos]
        f = int(frames[i])
        reach = k + reach_from[pos]  # most pairings a branch of this node can reach
        if reach >= best["k"]:
            for c in cands[pos]:
                c = int(c)
                if (f, c) in used:
                    continue
                ext = extend(k, i, c)
                if ext is None:
                    continue
                idx_q, H_q, L21, L22inv, wq, dn = ext
                nis_q = nis + dn
                if nis_q > thr[k + 1]:
                    continue
                if reach < best["k"] or (reach == best["k"] and nis_q >= best["nis"]):
                    continue
                s = 2 * k
                # inverse of [[L, 0], [L21, L22]] is [[L^-1, 0], [-L22^-1 L21 L^-1, L22^-1]]
                Linv[s:s + 2, :s] = -L22inv @ (L21 @ Linv[:s, :s])
                Linv[s:s + 2, s:s + 2] = L22inv
                w[s:s + 2] = wq
                idx_stack[k] = idx_q
                H_stack[k] = H_q
                pair_stack[k] = (i, c)
                used.add((f, c))
                rec(pos + 1, k + 1, nis_q)
                used.discard((f, c))
        reach = k + reach_from[pos + 1]  # the star branch: this measurement unpaired
        if reach > best["k"] or (reach == best["k"] and nis < best["nis"]):
            rec(pos + 1, k, nis)

    truncated = False
    try:
        rec(0, 0, 0.0)
    except _Stop:
        truncated = True
    return JcbbResult(best["pairs"], float(best["nis"]), count["nodes"], truncated)


def _compiled_search(problem, meas, cands, thr, reach_from, max_nodes) -> JcbbResult:
    """The search of :mod:`agents.jcbb_kernel` on the levels the reference built, each candidate pair's state
    indices, Jacobian and innovation gathered into one row."""
    from .jcbb_kernel import search

    frame_of_level, level_frame = np.unique(problem.z_frame[meas], return_inverse=True)
    counts = np.array([c.size for c in cands], dtype=np.int64)
    cand_ptr = np.zeros(len(cands) + 1, dtype=np.int64)
    np.cumsum(counts, out=cand_ptr[1:])
    cols = np.concatenate(cands).astype(np.int64)
    rows = np.repeat(np.asarray(meas, dtype=np.int64), counts)
    idx_all = np.concatenate([problem.z_pose_index[rows], problem.landmark_index[cols]], axis=1).astype(np.int64)
    H_all = np.concatenate([problem.H_pose[rows, cols], problem.H_landmark[rows, cols]], axis=2).astype(np.float64)
    nu_all = np.ascontiguousarray(problem.innovation[rows, cols], dtype=np.float64)
    pairs, nis, nodes, truncated = search(
        np.asarray(meas, dtype=np.int64), cand_ptr, cols, idx_all, H_all, nu_all, level_frame.astype(np.int64),
        frame_of_level.size, problem.n_landmarks, np.ascontiguousarray(problem.state_cov, dtype=np.float64),
        np.ascontiguousarray(problem.R, dtype=np.float64), np.asarray(thr, dtype=np.float64),
        np.asarray(reach_from, dtype=np.int64), -1 if max_nodes is None else max_nodes)
    return JcbbResult(pairs, float(nis), int(nodes), bool(truncated))


def _search(problem: AssociationProblem, s: JCBBSettings) -> JcbbResult:
    check_problem(problem, "jcbb")
    cols = None if s.tentative == "together" else np.asarray(problem.landmark_confirmed, dtype=bool)
    return jcbb_search(problem, s.joint_probability, s.max_nodes, s.max_time_ms, cols, s.bound, s.kernels)


def _decisions(problem: AssociationProblem, result: JcbbResult, s: JCBBSettings) -> np.ndarray:
    out = np.full(problem.n_measurements, UNDECIDED, dtype=np.int64)
    if result.pairs.size:
        out[result.pairs[:, 0]] = problem.landmark_ids[result.pairs[:, 1]]
    if s.tentative == "after" and problem.n_landmarks and not np.all(problem.landmark_confirmed):
        pair_tentative(problem, out)
    return finish_decisions(problem, out, s.new_landmarks, s.birth_density)


def jcbb(problem: AssociationProblem, **settings) -> np.ndarray:
    """JCBB decisions (n,) for a problem: landmark ids, NEW or CLUTTER. Settings: :class:`JCBBSettings`."""
    s = make_settings(JCBBSettings, "jcbb", settings)
    return _decisions(problem, _search(problem, s), s)


class JCBBAgent:
    """Joint compatibility branch and bound (``jcbb``); see the module docstring.

    Reference: J. Neira and J. D. Tardos, IEEE Trans. Robot. Autom. 17(6):890-897, 2001.
    Statistics: ``steps``, ``nodes`` (total tree nodes), ``max_nodes_step``, ``truncated_steps`` (budget hits).
    """

    name = "jcbb"

    def __init__(self, **settings):
        self.settings = make_settings(JCBBSettings, "jcbb", settings)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._steps = 0
        self._nodes = 0
        self._max_nodes = 0
        self._truncated = 0

    def act(self, problem: AssociationProblem) -> np.ndarray:
        s = self.settings
        r = _search(problem, s)
        self._steps += 1
        self._nodes += r.nodes
        self._max_nodes = max(self._max_nodes, r.nodes)
        self._truncated += int(r.truncated)
        return _decisions(problem, r, s)

    def stats(self) -> dict:
        return {"steps": self._steps, "nodes": self._nodes, "max_nodes_step": self._max_nodes,
                "truncated_steps": self._truncated}

    def search(self, problem: AssociationProblem) -> JcbbResult:
        """The hypothesis this agent's tree finds for a problem (before the NEW / CLUTTER rule), without counting it
        in the statistics: what a diagnosis compares with the truth."""
        return _search(problem, self.settings)

    def joint_thresholds(self, problem: AssociationProblem, k_max: int) -> np.ndarray:
        """(k_max + 1,) thresholds of this agent's joint chi-square test on k = 0 .. k_max pairings (index k)."""
        return joint_thresholds(problem, k_max, self.settings.joint_probability)
