"""The Gaussian-mixture PHD map filter of one PHD-SLAM particle, as arrays.

A map is a :class:`GaussianMixtureMap`: ``J`` components with log weights ``eta`` (J,), means (J, 2) [m],
covariances (J, 2, 2) [m^2], an *active* flag (J,) and a stable integer id (J,) per component (updated copies and
merges inherit the id of their parent / leading component, so an agent can name "the same landmark" across steps).
Passive components (outside the field of view plus a buffer) are frozen: the update and the reduction leave them as
they are. Every function here is pure: it returns new arrays and never writes into its inputs.

Equations (Kaltiokallio et al., "PHD-SLAM 3.0", IEEE T-RO 40, 2024), with ``../shared/specs/phd-slam-3.md`` steps:

- birth (step a, eq. 19): one component per unused measurement of the previous step, placed with the previous pose
  through the inverse sensor model, covariance ``G R G^T``, log weight ``log P_B``;
- update (step f, eq. 20-22 and 46): missed copies ``eta + log(1 - p_D)``; detected copies for every gated pair,
  ``l_ij - log D_j`` with ``l_ij = log p_D + eta_i + log N(z_j; h(m_i, x), S_i)``, ``S_i = H_m P_i H_m^T + R`` and
  ``D_j = lambda_c + sum_i exp(l_ij)``; the particle's log-weight increment ``sum_j log D_j``;
- reduction (step g, Vo and Ma 2006, Table II): prune, then greedy merge strongest first with moment matching;
- activity (step g): active = inside the field of view enlarged by a buffer; weak components outside are deleted;
- map estimate (step h): components with ``eta > eta_T``.

References
----------
- B.-N. Vo, W.-K. Ma, "The Gaussian mixture probability hypothesis density filter", IEEE T-SP 54(11), 2006.
- J. Mullane, B.-N. Vo, M. Adams, B.-T. Vo, "A random-finite-set approach to Bayesian SLAM", IEEE T-RO 27(2), 2011.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.phd._numerics import inv2, log0, log1m, quad, symmetrize
from slam_gym.models import inverse_range_bearing, range_bearing, wrap_angle

__all__ = [
    "GaussianMixtureMap",
    "PhdUpdate",
    "birth_components",
    "in_field_of_view",
    "detection_probability",
    "phd_update",
    "prune_and_merge",
    "update_activity",
    "map_estimate",
    "GATE_CHI2_2DOF",
]

LOG_2PI = float(np.log(2.0 * np.pi))
GATE_CHI2_2DOF = 41.4465  # chi2 inverse of 1 - 1e-9 with 2 degrees of freedom (spec); gating is strict <


@dataclass(frozen=True, eq=False)
class GaussianMixtureMap:
    """The GM-PHD of one particle's map. All arrays share the leading length J.

    Attributes
    ----------
    log_weights : (J,) float, log eta [log of expected landmark count]
    means : (J, 2) float, component means [m]
    covs : (J, 2, 2) float, component covariances [m^2]
    active : (J,) bool, True inside the field of view plus buffer (updated); False = passive (frozen)
    ids : (J,) int64, stable component ids
    """

    log_weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    active: np.ndarray
    ids: np.ndarray

    def __post_init__(self):
        J = np.shape(self.log_weights)[0] if np.ndim(self.log_weights) == 1 else -1
        shapes = {
            "log_weights": ((J,), np.shape(self.log_weights)),
            "means": ((J, 2), np.shape(self.means)),
            "covs": ((J, 2, 2), np.shape(self.covs)),
            "active": ((J,), np.shape(self.active)),
            "ids": ((J,), np.shape(self.ids)),
        }
        for name, (want, got) in shapes.items():
            if J < 0 or want != got:
                raise ValueError(f"GaussianMixtureMap.{name} must have shape {want} (J={J}), got {got}")

    def __len__(self) -> int:
        return int(self.log_weights.shape[0])

    @classmethod
    def trusted(cls, log_weights, means, covs, active, ids) -> GaussianMixtureMap:
        """A map from arrays as they are, with no validation: for callers that built the arrays themselves, of the
        shapes in the class docstring (the filter's hot paths); the shape checks of the constructor are skipped."""
        g = object.__new__(cls)
        object.__setattr__(g, "log_weights", log_weights)
        object.__setattr__(g, "means", means)
        object.__setattr__(g, "covs", covs)
        object.__setattr__(g, "active", active)
        object.__setattr__(g, "ids", ids)
        return g

    @classmethod
    def empty(cls) -> GaussianMixtureMap:
        return cls(
            np.empty(0), np.empty((0, 2)), np.empty((0, 2, 2)), np.empty(0, dtype=bool), np.empty(0, dtype=np.int64)
        )

    def take(self, index) -> GaussianMixtureMap:
        """The components selected by an integer index array or a boolean mask (J,)."""
        return GaussianMixtureMap.trusted(
            self.log_weights[index], self.means[index], self.covs[index], self.active[index], self.ids[index]
        )

    @staticmethod
    def concatenate(*maps: GaussianMixtureMap) -> GaussianMixtureMap:
        if not maps:
            return GaussianMixtureMap.empty()
        maps = [g for g in maps if len(g)] or maps[:1]
        if len(maps) == 1:
            return maps[0]  # arrays are never written in place, so sharing them is safe
        return GaussianMixtureMap.trusted(
            np.concatenate([g.log_weights for g in maps]),
            np.concatenate([g.means for g in maps]),
            np.concatenate([g.covs for g in maps]),
            np.concatenate([g.active for g in maps]),
            np.concatenate([g.ids for g in maps]),
        )


_EMPTY = GaussianMixtureMap.empty()  # shared: maps are never written in place


# --------------------------------------------------------------------------------------------------------------
# Field of view and detection probability.


def in_field_of_view(pose: np.ndarray, means: np.ndarray, max_range: float, half_fov: float) -> np.ndarray:
    """(J,) bool: which points (J, 2) lie within ``max_range`` [m] and ``|bearing| <= half_fov`` [rad] (inclusive)."""
    if len(means) == 0:
        return np.empty(0, dtype=bool)
    d = np.asarray(means, dtype=float) - np.asarray(pose, dtype=float)[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])
    return (r <= max_range) & (np.abs(b) <= half_fov)


def detection_probability(
    pose: np.ndarray, means: np.ndarray, p_detect: float, max_range: float, half_fov: float, linear: bool = False
) -> np.ndarray:
    """(J,) p_D of each component, evaluated at its mean: ``p_detect`` inside the field of view, 0 outside; with
    ``linear``, ``p_detect (1 - r / max_range)`` inside it (r the component mean's range from the pose)."""
    inside = in_field_of_view(pose, means, max_range, half_fov)
    if not linear:
        return np.where(inside, float(p_detect), 0.0)
    d = np.asarray(means, dtype=float).reshape(-1, 2) - np.asarray(pose, dtype=float)[:2]
    return np.where(inside, float(p_detect) * (1.0 - np.hypot(d[:, 0], d[:, 1]) / max_range), 0.0)


# --------------------------------------------------------------------------------------------------------------
# Step a: birth.


def birth_components(
    pose: np.ndarray, z: np.ndarray, R: np.ndarray, log_weight: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Birth components from measurements (n, 2) taken at ``pose`` (3,) (eq. 19, spec step a).

    Returns means (n, 2) = p + r [cos(theta + b), sin(theta + b)], covariances (n, 2, 2) = G R G^T with G the Jacobian
    of the inverse sensor model with respect to the measurement, and log weights (n,) all equal to ``log_weight``.
    """
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    n = z.shape[0]
    m, _, G = inverse_range_bearing(np.asarray(pose, dtype=float), z)
    P = symmetrize(G @ R @ G.swapaxes(1, 2))
    return m, P, np.full(n, float(log_weight))


# --------------------------------------------------------------------------------------------------------------
# Step f: update.


@dataclass(frozen=True, eq=False)
class PhdUpdate:
    """Result of :func:`phd_update`.

    Attributes
    ----------
    gm : the updated map: passive components (unchanged), then the missed copies of the active ones, then the
        detected copies (component-major, measurements ascending)
    log_likelihood : float, sum_j log D_j, the particle's log-weight increment (eq. 46)
    unused : (n,) bool, measurements with no gated component: next step's births
    active_index : (Ja,) indices (into the input map) of the active components, the rows of ``log_assoc``
    log_assoc : (Ja, n) log posterior weight l_ij - log D_j of "component i made z_j" (-inf where not gated)
    log_clutter : (n,) log lambda_c - log D_j, log posterior weight of "z_j is clutter or a new landmark"
    """

    gm: GaussianMixtureMap
    log_likelihood: float
    unused: np.ndarray
    active_index: np.ndarray
    log_assoc: np.ndarray
    log_clutter: np.ndarray


def _innovations(pose, means, covs, z, R):
    """Predicted measurements and the quantities of eq. (22) for every (component, measurement) pair.

    Returns z_hat (J, 2), H_m (J, 2, 2), S (J, 2, 2), S^-1 (J, 2, 2), log|S| (J,), nu (J, n, 2) with wrapped bearing,
    d (J, n) squared Mahalanobis distances.
    """
    z_hat, _, H_m = range_bearing(pose, means)
    S = H_m @ covs @ H_m.swapaxes(1, 2) + R  # S_i = H_m P_i H_m^T + R
    S_inv, S_det = inv2(S)
    nu = z[None, :, :] - z_hat[:, None, :]
    nu[..., 1] = wrap_angle(nu[..., 1])
    d = quad(nu, S_inv)  # eq. (22)
    return z_hat, H_m, S, S_inv, np.log(S_det), nu, d


def phd_update(
    gm: GaussianMixtureMap,
    pose: np.ndarray,
    z: np.ndarray,
    R: np.ndarray,
    p_d: np.ndarray,
    clutter_intensity: float,
    gate: float = GATE_CHI2_2DOF,
) -> PhdUpdate:
    """GM-PHD update of the active components at a known pose (eq. 20-22, spec step f).

    Parameters
    ----------
    gm : the predicted map (J components)
    pose : (3,) the particle's (sampled) pose
    z : (n, 2) measurements [range m, bearing rad]
    R : (2, 2) measurement noise covariance
    p_d : (J,) detection probability of each component (ignored for passive ones)
    clutter_intensity : lambda_c > 0, clutter density used as a constant in the likelihoods
    gate : squared-Mahalanobis gate; a pair is used only if d_ij < gate (strict) and p_D > 0

    Returns
    -------
    :class:`PhdUpdate`
    """
    pose = np.asarray(pose, dtype=float)
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    n = z.shape[0]
    p_d = np.asarray(p_d, dtype=float)
    log_lc = math.log(clutter_intensity)
    a_idx = gm.active.nonzero()[0]
    Ja = a_idx.size
    if Ja == len(gm):  # every component active (no passive part to split off)
        passive, act, pd = _EMPTY, gm, p_d
    else:
        passive, act, pd = gm.take(~gm.active), gm.take(a_idx), p_d[a_idx]
    log_pd = log0(pd)
    log_miss = log1m(pd)

    missed = GaussianMixtureMap.trusted(act.log_weights + log_miss, act.means, act.covs, act.active, act.ids)
    if Ja == 0 or n == 0:
        log_assoc = np.full((Ja, n), -np.inf)
        return PhdUpdate(
            GaussianMixtureMap.concatenate(passive, missed),
            n * log_lc,
            np.ones(n, dtype=bool),
            a_idx,
            log_assoc,
            np.zeros(n),
        )

    _, H_m, S, S_inv, log_det_S, nu, d = _innovations(pose, act.means, act.covs, z, R)
    gated = (d < gate) & (pd > 0.0)[:, None]
    # l_ij = log p_D + eta_i + log N(z_j; z_hat_i, S_i)   (eq. 20-21, Gaussian integral of eq. 21)
    l = np.where(gated, (log_pd + act.log_weights - 0.5 * (2.0 * LOG_2PI + log_det_S))[:, None] - 0.5 * d, -np.inf)
    # log D_j, D_j = lambda_c + sum_i exp(l_ij), shifted by max(log lambda_c, max_i l_ij) (finite)
    top = np.maximum(l.max(axis=0), log_lc)
    log_D = top + np.log(np.exp(log_lc - top) + np.exp(l - top).sum(axis=0))
    log_assoc = l - log_D[None, :]

    # Kalman gain and covariance per component (the same for every measurement): K = P H^T S^-1,
    # Joseph form P+ = (I - K H) P (I - K H)^T + K R K^T, which stays symmetric positive definite under rounding.
    Ht = H_m.swapaxes(1, 2)
    K = act.covs @ Ht @ S_inv
    Kt = K.swapaxes(1, 2)
    IKH = np.eye(2) - K @ H_m
    P_upd = symmetrize(IKH @ act.covs @ IKH.swapaxes(1, 2) + K @ R @ Kt)

    ii, jj = np.nonzero(gated)  # component-major, measurements ascending
    detected = GaussianMixtureMap.trusted(
        log_assoc[ii, jj],
        (act.means[:, None, :] + nu @ Kt)[ii, jj],  # m_i + K_i nu_ij
        P_upd[ii],
        np.ones(ii.size, dtype=bool),
        act.ids[ii],
    )
    return PhdUpdate(
        GaussianMixtureMap.concatenate(passive, missed, detected),
        float(log_D.sum()),  # eq. (46)
        ~gated.any(axis=0),
        a_idx,
        log_assoc,
        log_lc - log_D,
    )


# --------------------------------------------------------------------------------------------------------------
# Step g: reduction and activity.


def prune_and_merge(
    gm: GaussianMixtureMap, prune_log_threshold: float, merge_threshold: float
) -> GaussianMixtureMap:
    """Prune and greedily merge the active components (Vo and Ma 2006, Table II; spec step g).

    Pruning drops active components with ``eta < prune_log_threshold`` but always keeps the strongest. Merging takes
    the strongest remaining component j and merges every remaining i with ``(m_i - m_j)^T P_i^-1 (m_i - m_j) <=
    merge_threshold`` into one component: log weight = log-sum-exp, mean and covariance by moment matching
    ``m = sum w_i m_i / W``, ``P = sum w_i (P_i + (m - m_i)(m - m_i)^T) / W``; the merged component keeps the id of j.
    Passive components pass through unchanged (first, in their order); merged ones follow, strongest first.
    """
    act_mask = gm.active
    all_active = act_mask.all()
    a_idx = None if all_active else act_mask.nonzero()[0]
    lw = gm.log_weights if all_active else gm.log_weights[a_idx]
    if lw.size == 0:
        return gm
    keep = lw >= prune_log_threshold
    keep[lw.argmax()] = True
    # one gather for the active components that survive pruning
    passive = _EMPTY if all_active else gm.take(~act_mask)
    if keep.all():
        act = gm if all_active else gm.take(a_idx)
    else:
        act = gm.take(keep.nonzero()[0] if all_active else a_idx[keep])
    K = len(act)
    order = np.argsort(-act.log_weights, kind="stable")
    P_inv, _ = inv2(act.covs)
    diff = act.means[:, None, :] - act.means[None, :, :]  # diff[i, j] = m_i - m_j
    dist = quad(diff, P_inv)  # uses P_i of the candidate i

    # Greedy clustering in Python on the few close pairs: near[j] lists every i within the merge distance of j
    # (ascending); a component joins the first (strongest) unclustered leader it is close to.
    jj, ii = np.nonzero(dist.T <= merge_threshold)
    near: list[list[int]] = [[] for _ in range(K)]
    for j, i in zip(jj.tolist(), ii.tolist()):
        near[j].append(i)
    label_list = [-1] * K
    leader_list: list[int] = []
    for j in order.tolist():
        if label_list[j] >= 0:
            continue
        c = len(leader_list)
        label_list[j] = c
        for i in near[j]:
            if label_list[i] < 0:
                label_list[i] = c
        leader_list.append(j)
    labels = np.array(label_list)
    leaders = np.array(leader_list)
    C = leaders.size
    E = (labels[None, :] == np.arange(C)[:, None]).astype(float)  # (C, K) one-hot membership
    lw_max = act.log_weights[leaders]  # the leader is the strongest member of its cluster
    w = np.exp(act.log_weights - lw_max[labels])  # relative weights, <= 1
    sums = E @ np.column_stack([w, w[:, None] * act.means])  # per cluster: sum w_i, sum w_i m_i
    W = sums[:, 0]
    log_W = lw_max + np.log(W)
    mean = sums[:, 1:] / W[:, None]
    dm = mean[labels] - act.means
    spread = act.covs + dm[:, :, None] * dm[:, None, :]
    cov = (E @ (w[:, None] * spread.reshape(K, 4))).reshape(C, 2, 2) / W[:, None, None]
    merged = GaussianMixtureMap.trusted(log_W, mean, symmetrize(cov), np.ones(C, dtype=bool), act.ids[leaders])
    return GaussianMixtureMap.concatenate(passive, merged)


def update_activity(
    gm: GaussianMixtureMap,
    pose: np.ndarray,
    max_range: float,
    half_fov: float,
    delete_log_threshold: float,
) -> GaussianMixtureMap:
    """Re-mark active / passive components at ``pose`` and delete weak passive ones (spec step g).

    ``max_range`` [m] and ``half_fov`` [rad] are those of the field of view *plus its buffer*. A component is active
    iff its mean lies inside; a component outside with ``eta <= delete_log_threshold`` is deleted (with the map
    estimate threshold eta_T here, deleting them never changes the map estimate).
    """
    inside = in_field_of_view(pose, gm.means, max_range, half_fov)
    keep = inside | (gm.log_weights > delete_log_threshold)
    return GaussianMixtureMap.trusted(
        gm.log_weights[keep], gm.means[keep], gm.covs[keep], inside[keep], gm.ids[keep]
    )


# --------------------------------------------------------------------------------------------------------------
# Step h: the map estimate.


def map_estimate(gm: GaussianMixtureMap, log_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Means (K, 2) and ids (K,) of the components with ``eta > log_threshold`` (eta_T), active or passive."""
    sel = gm.log_weights > log_threshold
    return gm.means[sel], gm.ids[sel]
