"""Shared pieces of the classical association agents (nn, jcbb, mda, ip).

- checking an :class:`~slam_gym.problem.AssociationProblem` before an agent works on it (clear ``ValueError``\\ s
  instead of a crash deep in a solver),
- the gate probability behind ``problem.gate`` and chi-square thresholds of the joint tests,
- the rule that turns a measurement left without a landmark into ``NEW`` or ``CLUTTER`` (:func:`unassociated_codes`),
- Gaussian log-likelihoods of stacked 2 x 2 innovations and the clutter intensity in measurement space,
- a small helper for frozen, validated settings dataclasses.

The NEW / CLUTTER rule (every agent here uses it, so that their results differ by association only)
--------------------------------------------------------------------------------------------------
A pending measurement that an agent leaves without a landmark becomes

- ``CLUTTER`` when it lies inside the gate of some map landmark: a mapped landmark (which took another measurement or
  was judged missed) or clutter explains it better than an unmapped landmark a gate's width from a mapped one, and a
  new landmark there would duplicate a mapped one;
- ``NEW`` when it lies outside every gate, unless the clutter likelihood dominates: with ``birth_density`` (the
  intensity of unmapped landmarks [m^-2]) given, a measurement outside every gate is ``NEW`` only where
  ``birth_density >= clutter_density``. With ``birth_density=None`` (the default) every measurement outside every gate
  starts a tentative landmark, as in Wijesoma et al. 2006, section III-B: the back-end's confirmation rule
  (``confirm_after`` consecutive associated frames, deletion when missed) removes the spurious ones.
- ``CLUTTER`` always when ``new_landmarks=False``.

Tentative landmarks (the ``tentative`` setting of nn and jcbb)
--------------------------------------------------------------
``"together"`` (the default): tentative landmarks are candidates like confirmed ones. ``"after"``: the agent
associates with confirmed landmarks only, and the measurements it leaves unassociated then go to gated tentative
landmarks, nearest (smallest d2) first, one measurement per landmark and frame (:func:`pair_tentative`). A
tentative landmark born from a clutter return is broad, so its Mahalanobis distance to a mapped landmark's return
is often the smaller one; with ``"after"`` it cannot take that return (see :mod:`agents.jcbb` for the numbers).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from slam_gym.problem import CLUTTER, NEW, AssociationProblem

__all__ = [
    "UNDECIDED",
    "check_problem",
    "gate_probability",
    "joint_thresholds",
    "unassociated_codes",
    "finish_decisions",
    "frame_groups",
    "log_gauss2",
    "clutter_intensity",
    "validate_fields",
    "likelihood_assignment",
    "TENTATIVE_RULES",
    "pair_tentative",
]

#: values of the ``tentative`` setting (module docstring)
TENTATIVE_RULES = ("together", "after")

#: internal marker of a measurement that an agent has not associated (turned into NEW / CLUTTER at the end)
UNDECIDED = -99

#: floor on the clutter density used in likelihood ratios [m^-2], so that a clutter-free scenario keeps finite costs
MIN_CLUTTER_DENSITY = 1e-9

_FORBIDDEN = 1e12  # cost of a forbidden pair in assignment matrices (never chosen: every row has a finite miss)


def check_problem(problem: Any, who: str) -> AssociationProblem:
    """Refuse what an agent cannot work on, with a message that says what is wrong.

    ``who`` names the agent in the message. Non-finite measurements or Mahalanobis distances that are NaN are
    refused; an infinite distance (the back-end's mark of a singular innovation covariance) is fine: such pairs are
    outside every gate.
    """
    if not isinstance(problem, AssociationProblem):
        raise ValueError(f"{who}: expected an AssociationProblem, got {type(problem).__name__}")
    n, L = problem.n_measurements, problem.n_landmarks
    if problem.z.shape != (n, 2) or not np.all(np.isfinite(problem.z)):
        raise ValueError(f"{who}: problem.z must be a finite (n, 2) array")
    if problem.d2.shape != (n, L) or np.any(np.isnan(problem.d2)):
        raise ValueError(f"{who}: problem.d2 must be an (n, L) array without NaN, got shape {problem.d2.shape}")
    if not (np.isfinite(problem.gate) and problem.gate > 0):
        raise ValueError(f"{who}: problem.gate must be a finite number > 0, got {problem.gate!r}")
    if not is_number(problem.clutter_density, 0.0):
        raise ValueError(f"{who}: problem.clutter_density must be a finite number >= 0, got {problem.clutter_density!r}")
    pd = problem.p_detect
    if pd.shape != (L,) or not np.all((pd >= 0.0) & (pd <= 1.0)):  # (NaN fails both comparisons)
        raise ValueError(f"{who}: problem.p_detect must be an (L,) array of probabilities in [0, 1], "
                         f"got shape {pd.shape}")
    return problem


def gate_probability(problem: AssociationProblem) -> float:
    """The probability behind ``problem.gate`` (a 2-dof chi-square quantile)."""
    return _chi2_cdf_2dof(float(problem.gate))


@functools.lru_cache(maxsize=64)
def _chi2_cdf_2dof(gate: float) -> float:
    # a run uses one gate or a few: scipy's cdf (a tenth of a millisecond) once for each
    return float(chi2.cdf(gate, 2))


def joint_thresholds(problem: AssociationProblem, k_max: int, probability: float | None = None) -> np.ndarray:
    """(k_max + 1,) chi-square thresholds of a joint test on k pairings (2k dof), index k; entry 0 is 0."""
    p = gate_probability(problem) if probability is None else float(probability)
    key = (p, int(k_max))
    out = _THRESHOLDS.get(key)
    if out is None:
        out = np.zeros(k_max + 1)
        if k_max:
            out[1:] = chi2.ppf(p, 2 * np.arange(1, k_max + 1))
        out.flags.writeable = False
        if len(_THRESHOLDS) > 256:
            _THRESHOLDS.clear()
        _THRESHOLDS[key] = out
    return out


_THRESHOLDS: dict = {}  # (probability, k_max) -> thresholds: chi2.ppf is slow next to a small tree search


def frame_groups(problem: AssociationProblem) -> list[np.ndarray]:
    """Pending-measurement indices grouped by the frame they were taken in, oldest frame first."""
    f = problem.z_frame
    return [np.flatnonzero(f == v) for v in np.unique(f)]


def unassociated_codes(problem: AssociationProblem, rows: np.ndarray, new_landmarks: bool = True,
                       birth_density: float | None = None) -> np.ndarray:
    """NEW or CLUTTER for measurements ``rows`` left without a landmark (the rule of the module docstring)."""
    rows = np.asarray(rows, dtype=np.int64)
    out = np.full(rows.size, CLUTTER, dtype=np.int64)
    if not new_landmarks or rows.size == 0:
        return out
    if birth_density is not None and birth_density < problem.clutter_density:
        return out
    outside = ~problem.gated[rows].any(axis=1) if problem.n_landmarks else np.ones(rows.size, dtype=bool)
    out[outside] = NEW
    return out


def finish_decisions(problem: AssociationProblem, decisions: np.ndarray, new_landmarks: bool = True,
                     birth_density: float | None = None) -> np.ndarray:
    """Replace :data:`UNDECIDED` entries by NEW / CLUTTER; return int64 decisions."""
    d = np.asarray(decisions, dtype=np.int64).copy()
    rows = np.flatnonzero(d == UNDECIDED)
    d[rows] = unassociated_codes(problem, rows, new_landmarks, birth_density)
    return d


def pair_tentative(problem: AssociationProblem, decisions: np.ndarray) -> None:
    """Give measurements still :data:`UNDECIDED` in ``decisions`` (n,) to gated tentative landmarks, in place.

    Pairs are taken nearest (smallest d2) first, one measurement per tentative landmark and frame; ties by
    measurement, then landmark column. A landmark already named in ``decisions`` for a frame is not used again in it.
    """
    if problem.n_landmarks == 0:
        return
    tent = ~np.asarray(problem.landmark_confirmed, dtype=bool)
    free = decisions == UNDECIDED
    ii, cc = np.nonzero(problem.gated & tent[None, :] & free[:, None])
    if ii.size == 0:
        return
    used_fc = {(int(problem.z_frame[i]), int(problem.column(decisions[i]))) for i in np.flatnonzero(decisions >= 0)}
    used_i: set[int] = set()
    for q in np.lexsort((cc, ii, problem.d2[ii, cc])):
        i, c = int(ii[q]), int(cc[q])
        key = (int(problem.z_frame[i]), c)
        if i in used_i or key in used_fc:
            continue
        used_i.add(i)
        used_fc.add(key)
        decisions[i] = problem.landmark_ids[c]


def log_gauss2(nu: np.ndarray, S: np.ndarray) -> np.ndarray:
    """log N(nu; 0, S) for stacked 2-vectors nu (..., 2) and covariances S (..., 2, 2); -inf where S is not PD."""
    a, b, c, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    det = a * d - b * c
    ok = (det > 0) & (a > 0) & np.isfinite(det)
    safe = np.where(ok, det, 1.0)
    x, y = nu[..., 0], nu[..., 1]
    m = (d * x * x - (b + c) * x * y + a * y * y) / safe  # nu^T S^-1 nu
    out = -0.5 * m - 0.5 * np.log(safe) - np.log(2.0 * np.pi)
    return np.where(ok & np.isfinite(m), out, -np.inf)


def clutter_intensity(problem: AssociationProblem, z: np.ndarray, floor: float = MIN_CLUTTER_DENSITY) -> np.ndarray:
    """Clutter intensity in measurement space at measurements z (n, 2).

    The problem gives the clutter density per m^2 of footprint; a range-bearing sensor (bearing component angular)
    maps an area element to r dr db, so the intensity per (m rad) is density * r. A Cartesian sensor keeps the
    density. The density is floored at ``floor`` so that likelihood ratios stay finite without clutter.
    """
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    rho = max(float(problem.clutter_density), floor)
    angular = tuple(getattr(problem.sensor_model, "angular", (False, True)))
    if angular[1]:
        return rho * np.maximum(z[:, 0], 1e-6)
    return np.full(z.shape[0], rho)


def validate_fields(obj, checks) -> None:
    """Run ``(field, ok, why)`` checks on a settings dataclass; ValueError names the first failing field."""
    for name, ok, why in checks:
        if not ok:
            raise ValueError(f"{type(obj).__name__}.{name}: {why}, got {getattr(obj, name)!r}")


def is_number(v, low: float | None = None, high: float | None = None, strict_low: bool = False) -> bool:
    """A finite real number (not bool) within optional bounds."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
        return False
    if low is not None and (v <= low if strict_low else v < low):
        return False
    if high is not None and v > high:
        return False
    return True


def is_int(v, low: int = 0) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= low


def make_settings(cls, who: str, kwargs: dict):
    """Build a settings dataclass from keyword arguments; unknown keys refused with the valid ones listed."""
    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(kwargs) - valid)
    if unknown:
        raise ValueError(f"{who}: unknown setting(s) {unknown}; valid: {sorted(valid)}")
    return cls(**kwargs)


def likelihood_assignment(problem: AssociationProblem, rows: np.ndarray, p_detect: float | None = None) -> np.ndarray:
    """Single-frame maximum-likelihood assignment with clutter and missed detections explicit.

    Per frame, the 2-D assignment (``linear_sum_assignment``) of the measurements ``rows`` to gated landmarks
    minimising the summed cost of a pairing, ``-ln(p_d N(nu; 0, S) / ((1 - p_d) lambda_c(z)))`` (detection against
    a miss of that landmark and clutter for that measurement), where leaving a measurement unassociated costs 0:
    the one-frame MDA cost (Wijesoma et al. 2006, eq. 38-39) and the global-nearest-neighbour likelihood ratio.
    p_d is the problem's detection probability at the current pose where positive, else ``p_detect`` (default:
    the largest positive one in the problem, or 0.9).

    Returns (n,) decisions with landmark ids for the paired rows and :data:`UNDECIDED` elsewhere.
    """
    rows = np.asarray(rows, dtype=np.int64)
    out = np.full(problem.n_measurements, UNDECIDED, dtype=np.int64)
    L = problem.n_landmarks
    if rows.size == 0 or L == 0:
        return out
    if p_detect is None:
        pos = problem.p_detect[problem.p_detect > 0]
        p_detect = float(pos.max()) if pos.size else 0.9
    pd = np.where(problem.p_detect > 0, problem.p_detect, p_detect)
    pd = np.clip(pd, 1e-6, 1.0 - 1e-6)
    for f in np.unique(problem.z_frame[rows]):
        rr = rows[problem.z_frame[rows] == f]
        ll = log_gauss2(problem.innovation[rr], problem.S[rr])  # (m, L)
        lam = clutter_intensity(problem, problem.z[rr])
        cost = -(np.log(pd) - np.log1p(-pd))[None, :] - ll + np.log(lam)[:, None]
        cost = np.where(problem.gated[rr] & np.isfinite(ll), cost, np.inf)
        if not np.isfinite(cost).any():
            continue
        m = rr.size
        C = np.concatenate([np.where(np.isfinite(cost), cost, _FORBIDDEN),
                            np.where(np.eye(m, dtype=bool), 0.0, _FORBIDDEN)], axis=1)
        r, c = linear_sum_assignment(C)
        keep = c < L
        keep[keep] = np.isfinite(cost[r[keep], c[keep]])
        out[rr[r[keep]]] = problem.landmark_ids[c[keep]]
    return out
