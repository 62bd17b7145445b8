"""Metrics: association confusion, pose error, NEES and GOSPA.

The metric columns of every result table (DESIGN.md): ``assoc_tpr``, ``assoc_tnr``, ``missed_assoc_pct``,
``pos_rmse``, ``heading_rmse``, ``gospa``, ``nees``, ``ms_per_step``.

Association outcomes are counted per final decision (a deferral is not a decision; the measurement is counted when
it is decided):

- ``assoc_tpr``: of the measurements that came from a landmark, the fraction decided correctly: associated with a map
  landmark started from that same landmark, or NEW when the map has none (the PHD-SLAM 3.0 paper's TPR).
- ``assoc_tnr``: of the false measurements (clutter, moving objects), the fraction not associated with a map landmark
  (CLUTTER, or NEW: a tentative landmark that is never confirmed does not corrupt the map).
- ``missed_assoc_pct``: of the measurements of landmarks already in the map, the percentage not associated with
  their landmark (left unassociated or associated with another one): Wijesoma et al. 2006, Fig. 7.

Columns beside them (:data:`EXTRA_COLUMNS`, in the episode records and the leaderboard's tables):

- ``wrong_assoc_pct`` and ``unassoc_pct``: ``missed_assoc_pct`` split by what became of the missed measurement:
  associated with another map landmark (wrong), or left unassociated (NEW or CLUTTER); the two add up to it.
- ``gospa_observed``: the final map's GOSPA against the true landmarks detected at least once in the episode, where
  ``gospa`` may be against every landmark of the world (``gospa_truth="all"``: on an episode that does not cover the
  world, the landmarks never seen dominate ``gospa`` and it is the same for every agent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from .models import wrap_angle

__all__ = ["METRIC_COLUMNS", "EXTRA_COLUMNS", "gospa", "nees", "nees_band", "EpisodeMetrics"]

METRIC_COLUMNS = ("assoc_tpr", "assoc_tnr", "missed_assoc_pct", "pos_rmse", "heading_rmse", "gospa", "nees",
                  "ms_per_step")
#: columns beside the metric columns: the missed associations split into wrong and unassociated ones, and GOSPA
#: against the observed landmarks (see the module docstring)
EXTRA_COLUMNS = ("wrong_assoc_pct", "unassoc_pct", "gospa_observed")


def gospa(truth: np.ndarray, estimate: np.ndarray, c: float = 20.0, p: float = 2.0, alpha: float = 2.0) -> dict:
    """Generalised optimal sub-pattern assignment metric between two point sets.

    ``d = [min_pi sum_i min(||x_i - y_pi(i)||, c)^p + c^p / alpha * | |X| - |Y| |]^(1/p)`` (Rahmathullah et al. 2017).
    With alpha = 2 it splits into localisation, missed and false parts (an assigned pair at distance >= c costs as
    much as one missed plus one false target), which are returned as well.

    Parameters
    ----------
    truth : (m, 2) true positions; estimate : (n, 2) estimated positions
    c : cut-off [m] (> 0); p : exponent (>= 1); alpha : in (0, 2]

    Returns
    -------
    dict with ``gospa`` and, for alpha = 2, ``localisation``, ``missed``, ``false`` (the p-th-power parts).
    """
    if not c > 0:
        raise ValueError(f"gospa: c must be > 0, got {c!r}")
    if not p >= 1:
        raise ValueError(f"gospa: p must be >= 1, got {p!r}")
    if not 0 < alpha <= 2:
        raise ValueError(f"gospa: alpha must be in (0, 2], got {alpha!r}")
    X = np.asarray(truth, dtype=float).reshape(-1, 2)
    Y = np.asarray(estimate, dtype=float).reshape(-1, 2)
    m, n = X.shape[0], Y.shape[0]
    loc = 0.0
    n_assigned = 0
    if m and n:
        D = np.minimum(np.linalg.norm(X[:, None, :] - Y[None, :, :], axis=2), c) ** p
        r, cidx = linear_sum_assignment(D)
        pair = D[r, cidx]
        real = pair < c**p  # pairs at the cut-off count as one missed + one false (alpha = 2)
        loc = float(pair[real].sum())
        n_assigned = int(real.sum())
        total = float(pair.sum()) + c**p / alpha * abs(m - n)
    else:
        total = c**p / alpha * abs(m - n)
    out = {"gospa": total ** (1.0 / p)}
    if alpha == 2:
        out.update(localisation=loc, missed=c**p / 2 * (m - n_assigned), false=c**p / 2 * (n - n_assigned))
    return out


def nees(error: np.ndarray, cov: np.ndarray) -> float:
    """Normalised estimation error squared e^T P^-1 e (Cholesky solve); NaN when P is not positive definite."""
    error = np.asarray(error, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if error.ndim == 1 and error.shape[0] <= 3 and cov.shape == (error.shape[0],) * 2:
        return _nees_small(error.tolist(), cov.tolist())
    try:
        L = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return float("nan")
    y = np.linalg.solve(L, error)
    return float(y @ y)


def _nees_small(e: list, P: list) -> float:
    """:func:`nees` of a 1-3 dimensional error in scalar arithmetic (the per-frame pose NEES; numpy's per-call cost
    dominates at this size): Cholesky P = L L^T from the lower triangle, then forward substitution L y = e."""
    n = len(e)
    nan = float("nan")
    p = P[0][0]
    if not p > 0.0:  # not positive definite (also NaN)
        return nan
    l00 = math.sqrt(p)
    y0 = e[0] / l00
    if n == 1:
        return y0 * y0
    l10 = P[1][0] / l00
    p = P[1][1] - l10 * l10
    if not p > 0.0:
        return nan
    l11 = math.sqrt(p)
    y1 = (e[1] - l10 * y0) / l11
    if n == 2:
        return y0 * y0 + y1 * y1
    l20 = P[2][0] / l00
    l21 = (P[2][1] - l20 * l10) / l11
    p = P[2][2] - l20 * l20 - l21 * l21
    if not p > 0.0:
        return nan
    y2 = (e[2] - l20 * y0 - l21 * y1) / math.sqrt(p)
    return y0 * y0 + y1 * y1 + y2 * y2


def nees_band(dof: int, n_samples: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square band for the mean of ``n_samples`` independent NEES values of ``dof`` degrees of freedom."""
    a = (1.0 - confidence) / 2.0
    return (chi2.ppf(a, dof * n_samples) / n_samples, chi2.ppf(1.0 - a, dof * n_samples) / n_samples)


@dataclass
class EpisodeMetrics:
    """Accumulates one episode's metric columns."""

    landmark_total: int = 0  # decided measurements that came from a landmark
    landmark_correct: int = 0
    false_total: int = 0  # decided clutter / moving-object measurements
    false_negative_ok: int = 0  # ... of which not associated with a map landmark
    mapped_total: int = 0  # decided measurements of landmarks already in the map
    mapped_missed: int = 0
    pos_sq: list = field(default_factory=list)
    heading_sq: list = field(default_factory=list)
    nees_values: list = field(default_factory=list)
    mapped_wrong: int = 0  # ... of the missed mapped ones, those associated with another map landmark

    def add_decisions(self, is_landmark, correct, mapped, associated):
        """Count decided measurements: arrays (k,) of bools (from a landmark, decided correctly, its landmark is in
        the map, associated with a map landmark)."""
        is_landmark = np.asarray(is_landmark, dtype=bool)
        correct = np.asarray(correct, dtype=bool)
        mapped = np.asarray(mapped, dtype=bool)
        associated = np.asarray(associated, dtype=bool)
        count = np.count_nonzero
        n_landmark = int(count(is_landmark))
        self.landmark_total += n_landmark
        self.landmark_correct += int(count(is_landmark & correct))
        self.false_total += is_landmark.shape[0] - n_landmark
        self.false_negative_ok += int(count(~(is_landmark | associated)))
        m = is_landmark & mapped
        self.add_wrong(int(count(m & ~correct & associated)))
        self.mapped_total += int(count(m))
        self.mapped_missed += int(count(m & ~correct))

    def add_counts(self, n_landmark, n_landmark_correct, n_false, n_false_ok, n_mapped, n_mapped_missed):
        """:meth:`add_decisions` from counts the caller already has (the env's scoring counts as it scores).

        Parameters
        ----------
        n_landmark, n_landmark_correct : decided measurements from a landmark, and those decided correctly
        n_false, n_false_ok : decided clutter / moving-object measurements, and those not associated with a map
            landmark
        n_mapped, n_mapped_missed : decided measurements of landmarks already in the map, and those decided wrongly
        """
        self.landmark_total += n_landmark
        self.landmark_correct += n_landmark_correct
        self.false_total += n_false
        self.false_negative_ok += n_false_ok
        self.mapped_total += n_mapped
        self.mapped_missed += n_mapped_missed

    def add_pose(self, true_pose, est_pose, est_cov):
        """One frame's pose error (skipped where the truth is NaN, e.g. no GPS fix)."""
        tx, ty, th = np.asarray(true_pose, dtype=float).tolist()
        if not (math.isfinite(tx) and math.isfinite(ty)):
            return
        ex, ey, eh = np.asarray(est_pose, dtype=float).tolist()
        ex, ey = ex - tx, ey - ty
        self.pos_sq.append(ex**2 + ey**2)
        if math.isfinite(th):
            eh = (eh - th + math.pi) % (2.0 * math.pi) - math.pi  # wrap_angle, in scalar arithmetic
            self.heading_sq.append(eh**2)
            if est_cov is not None:
                cov = np.asarray(est_cov, dtype=float)
                self.nees_values.append(_nees_small([ex, ey, eh], cov.tolist()) if cov.shape == (3, 3)
                                        else nees(np.array([ex, ey, eh]), cov))
        elif est_cov is not None:
            self.nees_values.append(nees(np.array([ex, ey]), np.asarray(est_cov)[:2, :2]))

    def add_wrong(self, n_mapped_wrong: int) -> None:
        """Count ``n_mapped_wrong`` decided measurements of mapped landmarks that were associated with another map
        landmark (counted among the missed ones too, by :meth:`add_decisions` or the caller's counts)."""
        self.mapped_wrong += int(n_mapped_wrong)

    def result(self, true_landmarks=None, est_landmarks=None, gospa_c: float = 20.0,
               observed_landmarks=None) -> dict:
        """The metric columns (``ms_per_step`` NaN: the harness times the agent) and the :data:`EXTRA_COLUMNS`.

        Parameters
        ----------
        true_landmarks : (m, 2) the map truth of ``gospa``, or None (``gospa`` NaN)
        est_landmarks : (n, 2) the final map, or None
        gospa_c : GOSPA's cut-off [m]
        observed_landmarks : (o, 2) the true landmarks detected at least once, for ``gospa_observed`` (NaN without)
        """
        def ratio(a, b):
            return a / b if b else float("nan")

        out = {
            "assoc_tpr": ratio(self.landmark_correct, self.landmark_total),
            "assoc_tnr": ratio(self.false_negative_ok, self.false_total),
            "missed_assoc_pct": 100.0 * ratio(self.mapped_missed, self.mapped_total),
            "pos_rmse": float(np.sqrt(np.mean(self.pos_sq))) if self.pos_sq else float("nan"),
            "heading_rmse": float(np.sqrt(np.mean(self.heading_sq))) if self.heading_sq else float("nan"),
            "gospa": float("nan"),
            "nees": float(np.nanmean(self.nees_values)) if self.nees_values else float("nan"),
            "ms_per_step": float("nan"),
        }
        if true_landmarks is not None and est_landmarks is not None:
            out["gospa"] = gospa(true_landmarks, est_landmarks, c=gospa_c)["gospa"]
        # the missed mapped returns, split: associated with another landmark, or left unassociated
        out["wrong_assoc_pct"] = 100.0 * ratio(self.mapped_wrong, self.mapped_total)
        out["unassoc_pct"] = 100.0 * ratio(self.mapped_missed - self.mapped_wrong, self.mapped_total)
        out["gospa_observed"] = float("nan")
        if observed_landmarks is not None and est_landmarks is not None:
            out["gospa_observed"] = gospa(observed_landmarks, est_landmarks, c=gospa_c)["gospa"]
        return out
