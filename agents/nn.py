"""Mahalanobis nearest neighbour with chi-square gating and a new-landmark option, and its global variant.

Local (greedy) nearest neighbour
    Within each frame, the gated pairs (``d2 <= gate``) are taken in increasing order of their cost (the squared
    Mahalanobis distance d2, or ``d2 + ln det S`` with ``metric="likelihood"``); a pair is accepted when neither
    its measurement nor its landmark is taken yet. So each measurement gets its nearest free gated landmark and no
    landmark is taken twice in a frame (the classical NN of Bar-Shalom and Fortmann 1988, with conflicts resolved
    nearest first).

Global nearest neighbour (``global_assignment=True``)
    Within each frame, the optimal 2-D assignment of measurements to landmarks (one measurement per landmark)
    minimising the summed cost, where leaving a measurement unassociated costs ``miss_cost`` as CLUTTER (default:
    the gate, so a gated pair is never worse than a miss on its own) and ``new_cost`` as NEW (default: the same),
    solved with ``scipy.optimize.linear_sum_assignment`` on the n x (L + n) matrix [pair costs | diagonal of
    min(miss_cost, new_cost)]; ungated pairs are forbidden. An unassociated measurement takes the cheaper label.

Measurements left without a landmark become NEW or CLUTTER by the rule of :mod:`agents._common` (in the global
variant: when ``miss_cost`` and ``new_cost`` are equal). NN never defers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from slam_gym.problem import CLUTTER, NEW, AssociationProblem

from ._common import (TENTATIVE_RULES, UNDECIDED, check_problem, finish_decisions, frame_groups, is_number,
                      make_settings, pair_tentative, validate_fields)

__all__ = ["NNSettings", "NearestNeighbourAgent", "nn"]

_METRICS = ("mahalanobis", "likelihood")
_FORBIDDEN = 1e12  # cost of an ungated pair in the assignment matrix (never chosen: every row has a finite miss)


@dataclass(frozen=True)
class NNSettings:
    """Settings of :class:`NearestNeighbourAgent` / :func:`nn`.

    Attributes
    ----------
    global_assignment : optimal 2-D assignment per frame instead of greedy nearest-first
    metric : "mahalanobis" (d2) or "likelihood" (d2 + ln det S, the normalised distance)
    miss_cost : cost of leaving a measurement unassociated (CLUTTER) in the global assignment (None: the gate)
    new_cost : cost of starting a landmark from it (NEW) in the global assignment (None: equal to miss_cost)
    new_landmarks : start a tentative landmark from a measurement outside every gate (see agents._common)
    birth_density : intensity of unmapped landmarks [m^-2]; None: no clutter check on NEW
    tentative : "together" (tentative landmarks are candidates like confirmed ones) or "after" (confirmed landmarks
        first; what they leave goes to gated tentative landmarks, nearest first): see agents._common
    """

    global_assignment: bool = False
    metric: str = "mahalanobis"
    miss_cost: float | None = None
    new_cost: float | None = None
    new_landmarks: bool = True
    birth_density: float | None = None
    tentative: str = "together"

    def __post_init__(self):
        validate_fields(self, [
            ("tentative", self.tentative in TENTATIVE_RULES, f"must be one of {TENTATIVE_RULES}"),
            ("global_assignment", isinstance(self.global_assignment, bool), "must be True or False"),
            ("metric", self.metric in _METRICS, f"must be one of {_METRICS}"),
            ("miss_cost", self.miss_cost is None or is_number(self.miss_cost), "must be None or a finite number"),
            ("new_cost", self.new_cost is None or is_number(self.new_cost), "must be None or a finite number"),
            ("new_landmarks", isinstance(self.new_landmarks, bool), "must be True or False"),
            ("birth_density", self.birth_density is None or is_number(self.birth_density, 0.0),
             "must be None or a finite number >= 0"),
        ])


def _pair_costs(problem: AssociationProblem, rows: np.ndarray, metric: str, confirmed_only: bool = False) -> np.ndarray:
    """(len(rows), L) cost of each pair, inf outside the gate (and, with ``confirmed_only``, for tentative ones)."""
    d2 = problem.d2[rows]
    cost = d2.copy()
    if metric == "likelihood":
        S = problem.S[rows]
        det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
        cost = np.where(det > 0, d2 + np.log(np.where(det > 0, det, 1.0)), np.inf)
    ok = d2 <= problem.gate
    if confirmed_only:
        ok = ok & np.asarray(problem.landmark_confirmed, dtype=bool)[None, :]
    return np.where(ok, cost, np.inf)


def _decide(problem: AssociationProblem, s: NNSettings) -> np.ndarray:
    n, L = problem.n_measurements, problem.n_landmarks
    out = np.full(n, UNDECIDED, dtype=np.int64)
    if n and L:
        for rows in frame_groups(problem):
            cost = _pair_costs(problem, rows, s.metric, s.tentative == "after")
            if not np.isfinite(cost).any():
                continue
            if s.global_assignment:
                miss = problem.gate if s.miss_cost is None else s.miss_cost
                new = miss if s.new_cost is None else s.new_cost
                m = rows.size
                big = np.full((m, m), _FORBIDDEN)
                np.fill_diagonal(big, min(miss, new))
                C = np.concatenate([np.where(np.isfinite(cost), cost, _FORBIDDEN), big], axis=1)
                r, c = linear_sum_assignment(C)
                keep = (c < L) & np.isfinite(cost[r, np.minimum(c, L - 1)])
                out[rows[r[keep]]] = problem.landmark_ids[c[keep]]
                if new != miss:
                    left = rows[np.setdiff1d(np.arange(m), r[keep])]
                    out[left] = NEW if (new < miss and s.new_landmarks) else CLUTTER
            else:
                ii, cc = np.nonzero(np.isfinite(cost))
                order = np.lexsort((cc, ii, cost[ii, cc]))  # nearest first; ties by measurement, then landmark
                used_i = np.zeros(rows.size, dtype=bool)
                used_c = np.zeros(L, dtype=bool)
                for k in order:
                    i, c = ii[k], cc[k]
                    if not (used_i[i] or used_c[c]):
                        used_i[i] = used_c[c] = True
                        out[rows[i]] = problem.landmark_ids[c]
        if s.tentative == "after":
            pair_tentative(problem, out)
    return finish_decisions(problem, out, s.new_landmarks, s.birth_density)


def nn(problem: AssociationProblem, **settings) -> np.ndarray:
    """Nearest-neighbour decisions (n,) for a problem: landmark ids, NEW or CLUTTER. Settings: :class:`NNSettings`."""
    s = make_settings(NNSettings, "nn", settings)
    return _decide(check_problem(problem, "nn"), s)


class NearestNeighbourAgent:
    """Mahalanobis nearest neighbour (``nn``), local or global; see the module docstring.

    References: Bar-Shalom and Fortmann, *Tracking and Data Association*, 1988; the NN baseline of Wijesoma et al.,
    IEEE T-RO 22(2), 2006.
    """

    name = "nn"

    def __init__(self, **settings):
        self.settings = make_settings(NNSettings, "nn", settings)
        self._steps = 0
        self._assoc = 0

    def reset(self, seed: int | None = None) -> None:
        self._steps = 0
        self._assoc = 0

    def act(self, problem: AssociationProblem) -> np.ndarray:
        d = _decide(check_problem(problem, "nn"), self.settings)
        self._steps += 1
        self._assoc += int(np.sum(d >= 0))
        return d

    def stats(self) -> dict:
        return {"steps": self._steps, "associations": self._assoc}
