"""The numpy reference of the env's inner loops (``kernels="numpy"``): each equation once, in plain numpy.

These functions define what the compiled kernels (:mod:`slam_gym.kernels.compiled`) compute; the tests compare the
two. Shapes: n pending measurements, L map landmarks, d state entries, k measurements in an update (m = 2k rows).
An update's ``idx`` (k, 5) holds each measurement's state indices [pose 3 (the current pose or a clone), landmark 2]
and ``H`` (k, 2, 5) its Jacobian over those entries: the dense (m, d) Jacobian has row 2j+u equal to H[j, u] at the
columns idx[j] and zero elsewhere.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

__all__ = ["NOT_POSITIVE_DEFINITE", "pairs", "mahalanobis", "encode", "update_full", "update_schmidt", "predict_cov",
           "clutter_returns", "fold_and_shuffle", "common_frame", "resolve_codes", "deferral_limit",
           "one_landmark_per_frame", "score"]


#: status of an EKF update whose innovation covariance is not positive definite (nothing was changed)
NOT_POSITIVE_DEFINITE = 1


# ---- the association problem ---------------------------------------------------------------------------------
def pairs(sensor_model, x, P, lm_idx, pz, z_pose_index, R):
    """The per-pair arrays of the association problem: every pending measurement against every landmark, each from
    the pose of its frame.

    Parameters: the sensor model (:mod:`slam_gym.models`), x (d,) state mean, P (d, d) joint covariance, lm_idx (L, 2)
    state indices of the landmarks, pz (n, 2) pending measurements, z_pose_index (n, 3) state indices of the pose
    each was taken from, R (2, 2) measurement noise.

    Returns zp (L, 2) predicted from the current pose (state entries 0-2), Pmm (L, 2, 2) landmark blocks of P, and
    z_pred (n, L, 2), H_pose (n, L, 2, 3), H_lm (n, L, 2, 2), S (n, L, 2, 2), innov (n, L, 2), d2 (n, L) with

        S = H P_5 H^T + R     (H = [H_pose, H_lm], P_5 the (5, 5) block over the pose's and the landmark's entries)
        innov = residual(z, z_pred),  d2 = innov^T S^-1 innov  (inf where S is not positive definite)
    """
    n, L = pz.shape[0], lm_idx.shape[0]
    lm_mean = x[lm_idx].reshape(L, 2)
    zp = sensor_model.measure(x[:3], lm_mean)[0]
    Pmm = P[lm_idx[:, :, None], lm_idx[:, None, :]]
    z_pred, S = np.zeros((n, L, 2)), np.zeros((n, L, 2, 2))
    H_pose, H_lm = np.zeros((n, L, 2, 3)), np.zeros((n, L, 2, 2))
    for first in np.unique(z_pose_index[:, 0]):  # one group of rows per pose
        rows = z_pose_index[:, 0] == first
        pidx = z_pose_index[rows][0]
        zg, Hx, Hm = sensor_model.measure(x[pidx], lm_mean)
        H = np.concatenate([Hx, Hm], axis=2)  # (L, 2, 5)
        idx5 = np.concatenate([np.tile(pidx, (L, 1)), lm_idx], axis=1)  # (L, 5)
        P5 = P[idx5[:, :, None], idx5[:, None, :]]  # (L, 5, 5)
        z_pred[rows], H_pose[rows], H_lm[rows] = zg, Hx, Hm
        S[rows] = H @ P5 @ H.transpose(0, 2, 1) + R
    innov = sensor_model.residual(pz[:, None, :], z_pred)
    return zp, Pmm, z_pred, H_pose, H_lm, S, innov, mahalanobis(innov, S)


def mahalanobis(v, S):
    """Squared Mahalanobis distances v^T S^-1 v of innovations v (..., 2) with covariances S (..., 2, 2), through
    the closed-form inverse S^-1 = [[e, -b], [-c, a]] / det; inf where det = ae - bc <= 0 (not positive definite)."""
    a, b, c, e = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    det = a * e - b * c
    ok = det > 0
    inv_det = 1.0 / np.where(ok, det, 1.0)
    v0, v1 = v[..., 0], v[..., 1]
    d2 = v0 * (v0 * (e * inv_det) - v1 * ((b + c) * inv_det)) + v1 * v1 * (a * inv_det)
    return np.where(ok, d2, np.inf)


# ---- the observation -----------------------------------------------------------------------------------------
def encode(z, z_age, can_defer, d2, gate, innovation, S, confirmed, M, K, big):
    """The padded per-slot arrays of :func:`slam_gym.observation.encode_observation`: per slot (the first M pending
    measurements) its measurement, and the gated landmarks (d2 <= gate, finite where the gate is not) by increasing
    d2, ties by lower column, the first K kept. Values are clipped to +-big, bearings to +-pi.

    Returns meas (M, 3), meas_mask (M,), cand_cols (M, K) (-1 where empty), cand_innov (M, K, 2), cand_S (M, K, 3)
    (S11, S12, S22), cand_d2 (M, K), cand_confirmed (M, K), cand_mask (M, K), action_mask (M, K + 3).
    """
    n = min(z.shape[0], M)
    meas = np.zeros((M, 3), np.float32)
    meas[:n, :2] = z[:n]
    meas[:n, 2] = z_age[:n]
    meas[:n] = np.clip(meas[:n], np.float32([-big, -np.pi, -big]), np.float32([big, np.pi, big]))
    meas_mask = (np.arange(M) < n).astype(np.int8)
    action_mask = np.zeros((M, K + 3), np.int8)
    action_mask[:, K + 1] = 1  # CLUTTER is always allowed (and the only choice of an empty slot)
    action_mask[:n, K] = 1
    action_mask[:n, K + 2] = can_defer[:n]
    # the gated pairs, by row and then by d2 (a stable sort: ties keep the lower column first); rank within the row
    inside = d2[:n] <= gate
    if not np.isfinite(gate):
        inside &= np.isfinite(d2[:n])
    rows, cols = np.nonzero(inside)
    order = np.lexsort((d2[rows, cols], rows))
    rows, cols = rows[order], cols[order]
    rank = np.arange(rows.size) - np.searchsorted(rows, rows)
    rows, cols, rank = rows[rank < K], cols[rank < K], rank[rank < K]
    cand_cols = np.full((M, K), -1, np.int64)
    cand_innov = np.zeros((M, K, 2), np.float32)
    cand_S = np.zeros((M, K, 3), np.float32)
    cand_d2 = np.zeros((M, K), np.float32)
    cand_confirmed = np.zeros((M, K), np.int8)
    cand_mask = np.zeros((M, K), np.int8)
    cand_cols[rows, rank] = cols
    cand_innov[rows, rank] = np.clip(innovation[rows, cols], -big, big)
    cand_S[rows, rank] = np.clip(S[rows, cols][:, [0, 0, 1], [0, 1, 1]], -big, big)
    cand_d2[rows, rank] = np.clip(d2[rows, cols], -big, big)
    cand_confirmed[rows, rank] = confirmed[cols]
    cand_mask[rows, rank] = 1
    action_mask[rows, rank] = 1
    return (meas, meas_mask, cand_cols, cand_innov, cand_S, cand_d2, cand_confirmed, cand_mask, action_mask)


# ---- the EKF -------------------------------------------------------------------------------------------------
def _gain_terms(P, idx, H, R):
    """M^T = H P (m, d) and S = H P H^T + blockdiag(R, ..., R) (m, m), symmetrised, for an exactly symmetric P; and
    the Cholesky factor L of S (None where S is not positive definite, NaN included)."""
    k, d = idx.shape[0], P.shape[0]
    Mt = np.matmul(H, P[idx]).reshape(2 * k, d)  # the rows P[idx_j, :] are the columns P H_j^T needs
    S = np.einsum("ijb,jvb->ijv", Mt[:, idx], H).reshape(2 * k, 2 * k) + np.kron(np.eye(k), R)
    S = 0.5 * (S + S.T)
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return Mt, S, None
    if not np.all(np.diag(L) > 0.0):  # (a NaN in S can pass through the factorisation)
        return Mt, S, None
    return Mt, S, L


def update_full(x, P, idx, H, nu, R):
    """Full-gain EKF update in Joseph form, evaluated through H's sparsity and never forming I - K H.

    Parameters: x (d,) state mean, P (d, d) exactly symmetric covariance (only read), idx (k, 5), H (k, 2, 5),
    nu (m,) innovations (measurement j's two at 2j, 2j+1), R (2, 2) one measurement's noise.

    With M = P H^T, S = H P H^T + blockdiag(R) = L L^T and the gain K = M S^-1:

        x+ = x + K nu
        B  = P - K M^T                                  (= (I - K H) P)
        G  = B H^T - K blockdiag(R)                     (B H^T needs only the 5k columns idx of B)
        P+ = B - G K^T = P - [K, G] [M, K]^T            (= (I - K H) P (I - K H)^T + K blockdiag(R) K^T)
        P+ <- (P+ + P+^T) / 2 = P - (C + C^T) / 2       (C = [K, G] [M, K]^T; P is exactly symmetric)

    Unlike the short form P - K S K^T, every term is computed from the gain actually used, so rounding in K cannot
    make P+ indefinite (the reason for the Joseph form).

    Returns (x+, P+, status): new arrays, never the inputs (P may be held read-only elsewhere). Where status is
    :data:`NOT_POSITIVE_DEFINITE` the arrays are empty and nothing was computed past the factorisation.
    """
    k = idx.shape[0]
    Mt, S, L = _gain_terms(P, idx, H, R)
    if L is None:
        return np.empty(0), np.empty((0, 0)), NOT_POSITIVE_DEFINITE
    Kt = scipy.linalg.cho_solve((L, True), Mt)  # (m, d) = K^T = S^-1 M^T
    x_new = x + nu @ Kt
    B_idx = P[:, idx] - np.einsum("ir,ijb->rjb", Kt, Mt[:, idx])  # (d, k, 5): the columns idx of B
    G = np.einsum("rjb,jvb->rjv", B_idx, H).reshape(P.shape[0], 2 * k) - Kt.T @ np.kron(np.eye(k), R)
    C = np.hstack([Kt.T, G]) @ np.vstack([Mt, Kt])
    return x_new, P - 0.5 * (C + C.T), 0


def update_schmidt(x, P, idx, H, nu, R):
    """Schmidt ("consider") EKF update: the gain K = M S^-1 is kept only on the rows ``rows`` of the measured
    landmarks (the sorted distinct idx[:, 3:5]) and is zero elsewhere.

    The Joseph form holds for any gain and expands to P - K M^T - M K^T + K S K^T, which changes only those rows and
    columns. With K_r = (S^-1 M^T[:, rows])^T (r, m), T = K_r M^T (r, d) and W = K_r S K_r^T (r, r):

        x[rows] += K_r nu
        P[rows, :] -= T;  P[:, rows] -= T^T;  P[rows, rows] += W;  P[rows, rows] <- (P[rows, rows] + its transpose) / 2

    x and P (exactly symmetric, writeable) are changed in place, and only when the returned status is 0.
    """
    Mt, S, L = _gain_terms(P, idx, H, R)
    if L is None:
        return NOT_POSITIVE_DEFINITE
    rows = np.unique(idx[:, 3:])
    K_r = scipy.linalg.cho_solve((L, True), Mt[:, rows]).T  # (r, m)
    x[rows] += K_r @ nu
    T = K_r @ Mt
    P[rows] -= T
    P[:, rows] -= T.T
    block = np.ix_(rows, rows)
    P[block] += K_r @ S @ K_r.T
    P[block] = 0.5 * (P[block] + P[block].T)  # the only entries whose two updates above differ in rounding
    return 0


def predict_cov(P, F, Fu, Q):
    """The covariance part of the EKF prediction, in place on P (d, d), writeable: with the pose Jacobian F (3, 3),
    the control Jacobian Fu (3, c) and the control noise Q (c, c),

        P[:3, 3:] <- F P[:3, 3:],  P[3:, :3] <- its transpose,
        P[:3, :3] <- (A + A^T) / 2  with  A = F P[:3, :3] F^T + Fu Q Fu^T
    """
    P[:3, 3:] = F @ P[:3, 3:]
    P[3:, :3] = P[:3, 3:].T
    A = F @ P[:3, :3] @ F.T + Fu @ Q @ Fu.T
    P[:3, :3] = 0.5 * (A + A.T)


# ---- the simulator -------------------------------------------------------------------------------------------
def clutter_returns(u, max_range, half_fov, area):
    """(c, 2) clutter range-bearing from uniform draws u (c, 2): uniform in the footprint's area (range max_range
    sqrt(u0)) or in range (max_range u0), bearing uniform in [-half_fov, half_fov]."""
    z = np.empty(u.shape)
    z[:, 0] = max_range * (np.sqrt(u[:, 0]) if area else u[:, 0])
    z[:, 1] = half_fov * (2.0 * u[:, 1] - 1.0)
    return z


def fold_and_shuffle(z, origin, perm):
    """The frame's returns z (n, 2) and origins (n,) in the order perm, ranges folded positive and bearings wrapped
    to [-pi, pi)."""
    z = z[perm]
    z[:, 0] = np.abs(z[:, 0])
    z[:, 1] = np.remainder(z[:, 1] + np.pi, 2.0 * np.pi) - np.pi
    return z, origin[perm]


def common_frame(z_view, in_view, kept, noise, sigma, u, max_range, half_fov, area, perm, clutter_origin):
    """The simulator's frame in its common case (no moving object, noise added after the detection draw).

    z_view (v, 2) true range-bearing of the landmarks in view, in_view (v,) their indices, kept (v,) bool detected,
    noise (k, 2) standard normal draws for the k kept returns, sigma (2,) noise std, u (c, 2) uniform draws of the
    clutter, ``area``: clutter uniform in area (else in range), perm (k + c,) the shuffle, clutter_origin: the
    origin code of clutter. Returns z (k + c, 2) and origin (k + c,): the kept returns plus noise, then the clutter,
    shuffled by :func:`fold_and_shuffle`.
    """
    z = np.concatenate([z_view[kept] + sigma * noise, clutter_returns(u, max_range, half_fov, area)])
    origin = np.concatenate([in_view[kept], np.full(u.shape[0], clutter_origin)]).astype(np.int64)
    return fold_and_shuffle(z, origin, perm)


# ---- the env's action rules and scoring ----------------------------------------------------------------------
def resolve_codes(codes, n, cand_cols, landmark_ids, can_defer, z_frame, d2, new, clutter, defer):
    """Decisions (n,) from the action codes (m,) of the first m slots, and the counts (invalid, forced, conflicts).

    Code c < K picks the slot's candidate column cand_cols[i, c] (an empty one, -1, is ``invalid``: CLUTTER), K is
    NEW, K + 1 CLUTTER, K + 2 DEFER; rows past the slots are CLUTTER. Then :func:`deferral_limit` and
    :func:`one_landmark_per_frame`.
    """
    K, m = cand_cols.shape[1], codes.shape[0]
    col = np.where(codes < K, cand_cols[np.arange(m), np.minimum(codes, K - 1)], -1)
    invalid = np.count_nonzero((codes < K) & (col < 0))
    d = np.full(n, clutter, dtype=np.int64)
    d[:m][codes == K] = new
    d[:m][codes == K + 2] = defer
    rows = np.flatnonzero(col >= 0)
    d[rows] = landmark_ids[col[rows]]
    forced = deferral_limit(d, can_defer, clutter, defer)
    conflicts = one_landmark_per_frame(d, rows, col[rows], z_frame, d2, clutter)
    return d, np.array([invalid, forced, conflicts], dtype=np.int64)


def deferral_limit(d, can_defer, clutter, defer):
    """DEFER where it is not allowed (``can_defer`` False) -> CLUTTER, in place on d; returns how many."""
    forced = (d == defer) & ~can_defer
    d[forced] = clutter
    return int(np.count_nonzero(forced))


def one_landmark_per_frame(d, rows, cols, z_frame, d2, clutter):
    """Of the rows that name one landmark in one frame (d[rows] the landmark ids, cols their columns), the row of
    smallest d2 keeps it (the first on ties, NaN last) and the others -> CLUTTER, in place on d; returns how many."""
    frame, ids, dist = z_frame[rows], d[rows], d2[rows, cols]
    order = np.lexsort((dist, ids, frame))
    same = (frame[order][1:] == frame[order][:-1]) & (ids[order][1:] == ids[order][:-1])
    lose = rows[order][1:][same]
    d[lose] = clutter
    return int(lose.size)


def score(origin, d, table, truth_pad, defer, new):
    """Correctness of each decided measurement, and the counts the metrics take.

    origin (n,) truth of each pending measurement (>= 0 a landmark index); d (n,) decisions (landmark ids >= 0,
    ``new``, CLUTTER, ``defer``); table: True at the truth indices a live map landmark was started from, False at its
    last entry (looked up by false returns); truth_pad: the truth of each landmark id, then ORIGIN_CLUTTER at the two
    last entries (looked up by NEW and CLUTTER, which are -1 and -2).

    A decision is correct when it names the landmark started from the measurement's origin, when it is NEW for a
    landmark return whose landmark the map lacks, or when it is CLUTTER for a false return.

    Returns correct (k,) bool over the decided measurements (DEFER left out) and counts (7,): landmark returns,
    correct ones among them, correct decisions, NEW on false returns, mapped landmark returns, missed mapped ones,
    and the missed mapped ones associated with another landmark (a wrong association, not a NEW or CLUTTER).
    """
    decided = d != defer
    t, dd = origin[decided], d[decided]
    is_lm = t >= 0
    mapped = table[np.where(is_lm, t, -1)]
    assoc, is_new = dd >= 0, dd == new
    correct = np.where(assoc, is_lm & (truth_pad[dd] == t), np.where(is_new, is_lm & ~mapped, ~is_lm))
    counts = [is_lm, is_lm & correct, correct, is_new & ~is_lm, mapped, mapped & ~correct, mapped & ~correct & assoc]
    return correct, np.array([np.count_nonzero(c) for c in counts], dtype=np.int64)
