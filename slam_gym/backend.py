"""EKF-SLAM back-end with deferred decisions.

The joint state is ``[pose (3), pose clones (3 each), landmarks (2 each)]`` in the order they were added, with one
covariance matrix over all of it. Index bookkeeping lives here only; agents get index arrays in the
:class:`~slam_gym.problem.AssociationProblem`.

Deferral is exact through *stochastic cloning*: when a frame ends with deferred measurements, a copy of that frame's
pose is appended to the state before the next prediction (the copy is perfectly correlated with the pose at that
instant and stays fixed while the pose moves on). A deferred measurement is later applied with the sensor model at
its clone, and the clone is marginalised out (rows and columns deleted) once no pending measurement refers to it.
For linear-Gaussian models the result equals updating on time (tests check it to 1e-9).

Landmark maintenance follows Wijesoma et al. 2006, section III-B: a NEW decision appends a *tentative* landmark
(inverse sensor model, MDA eq. 26-28); a tentative landmark associated in ``confirm_after`` consecutive frames is
confirmed, and one that is predicted in view but not associated in a frame is deleted. Only measurements associated
with confirmed landmarks update the pose and the rest of the map: an association with a tentative landmark updates
that landmark alone (a Schmidt "consider" update: the gain is zero outside the landmark's rows, and the Joseph form
keeps the covariance right for that sub-optimal gain). Confirmation counts associated frames, so a landmark
associated in two frames at one step (one of them deferred) gets both. A consider update is not invariant to how
measurements are batched, so the exactness of deferral holds for confirmed landmarks; a tentative landmark updated
late by several frames at once ends close to, not equal to, its on-time estimate.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np

from .kernels import NOT_POSITIVE_DEFINITE
from .kernels import select as select_kernels
from .problem import CLUTTER, DEFER, NEW, AssociationProblem, SensorGeometry

if TYPE_CHECKING:
    from .scenarios import Scenario

__all__ = ["EkfSlamBackend", "BackendError", "backend_from_scenario", "scenario_p_detect", "linear_p_detect"]


_POSE = np.arange(3)  # state indices of the current pose
_POSE.flags.writeable = False
_NO_IDS = np.zeros(0, dtype=np.int64)
_NO_IDS.flags.writeable = False


class BackendError(RuntimeError):
    """The filter cannot proceed (e.g. a non-positive-definite innovation covariance)."""


def _constant_p_detect(p: float, r) -> np.ndarray:
    """p_D = p at every range r (a module-level function, so that a back-end pickles)."""
    return np.full(np.shape(r), p)


def _pairs_of(problem: AssociationProblem, rows: np.ndarray, cols: np.ndarray):
    """Innovations (k, 2) and Jacobians H = [H_pose, H_landmark] (k, 2, 5) of k (measurement, landmark) pairs."""
    H = np.empty((rows.shape[0], 2, 5))
    H[:, :, :3] = problem.H_pose[rows, cols]
    H[:, :, 3:] = problem.H_landmark[rows, cols]
    return problem.innovation[rows, cols], H


class EkfSlamBackend:
    """Joint pose + landmark EKF with pose clones for deferred measurements.

    Parameters
    ----------
    motion_model, sensor_model : objects of :mod:`slam_gym.models`
    R : (2, 2) measurement noise covariance
    Q : (2, 2) control (odometry) noise covariance, added through F_u for every input segment
    pose_noise : (3, 3) small additive pose noise, added once per frame prediction
    gate : chi-square gate on the squared Mahalanobis distance
    max_deferral : frames a measurement may wait
    confirm_after : consecutive associated frames that confirm a tentative landmark (0: new landmarks start confirmed)
    sensor : SensorGeometry (field of view used for "predicted in view")
    p_detect : float, the detection probability everywhere inside the field of view, or a callable, (L,) predicted
        ranges [m] -> (L,) detection probabilities inside the field of view
    clutter_density, clutter_rate, dt : model facts passed through to the association problem

    Attributes
    ----------
    record_decided_poses : bool, default False. When True, :meth:`apply` records in ``decided_poses`` (frame ->
        (3,) pose, kept until the next :meth:`reset`) the posterior pose of each frame once all its measurements are
        decided: for a frame that deferred some, its pose clone just before the clone is marginalised out; for a
        frame that defers nothing, the current pose right after the update. (What a deferring agent's estimate of
        a frame is once it has decided it, e.g. the MDA paper's Fig. 9.) Off, it costs nothing.
    """

    def __init__(self, motion_model, sensor_model, R, Q, pose_noise, gate, max_deferral, confirm_after,
                 sensor: SensorGeometry, p_detect, clutter_density, clutter_rate, dt, kernels=None):
        self.kernels = select_kernels(kernels)  # the numpy reference or the compiled kernels (slam_gym.kernels)
        self.motion_model = motion_model
        self.sensor_model = sensor_model
        # copies: the problems hand R and Q to agents read-only, which must not freeze the caller's arrays
        self.R = np.array(R, dtype=float)
        self.Q = np.array(Q, dtype=float)
        self.pose_noise = np.array(pose_noise, dtype=float)
        self.gate = float(gate)
        self.max_deferral = int(max_deferral)
        self.confirm_after = int(confirm_after)
        self.sensor = sensor
        if callable(p_detect):
            self.p_detect_fn, self._p_detect_const = p_detect, None
        else:
            const = float(p_detect)
            if not 0.0 <= const <= 1.0:
                raise ValueError(f"p_detect must be a probability in [0, 1] or a callable, got {p_detect!r}")
            self.p_detect_fn, self._p_detect_const = functools.partial(_constant_p_detect, const), const
        self.clutter_density = float(clutter_density)
        self.clutter_rate = float(clutter_rate)
        self.dt = float(dt)
        self.record_decided_poses = False
        self.decided_poses: dict[int, np.ndarray] = {}

    # ---- life cycle ------------------------------------------------------------------------------------------
    def reset(self, pose, cov=None, *, frame: int = 0, time: float = 0.0, z=None, last: bool = False):
        """Start at a pose (known exactly unless ``cov`` is given) with the first frame's measurements.

        ``last``: no frame follows this one, so nothing may be deferred (see :meth:`next_frame`).
        """
        self.last = bool(last)
        self.x = np.asarray(pose, dtype=float).copy()
        self.P = np.zeros((3, 3)) if cov is None else np.asarray(cov, dtype=float).copy()
        self.lm_ids = np.zeros(0, dtype=np.int64)
        self.lm_idx = np.zeros((0, 2), dtype=np.int64)
        self.lm_confirmed = np.zeros(0, dtype=bool)
        self.lm_hits = np.zeros(0, dtype=np.int64)
        self.lm_born = np.zeros(0, dtype=np.int64)  # frame of the measurement that started each landmark
        self._frame_hits: dict[int, set] = {}  # landmark ids hit so far by each frame that still has pending rows
        self.clones: dict[int, np.ndarray] = {}
        self.decided_poses = {}
        self.next_id = 0
        self.pz = np.zeros((0, 2))
        self.pframe = np.zeros(0, dtype=np.int64)
        self.frame = frame
        self.time = time
        self._controls = np.zeros((0, self.Q.shape[0]))
        self._dts = np.zeros(0)
        self._problem = None
        self._add_pending(np.zeros((0, 2)) if z is None else z)

    def next_frame(self, frame: int, time: float, controls, dts, z, last: bool = False):
        """Clone the pose if measurements wait, predict through the inputs, and add the new frame's measurements.

        ``last``: no frame follows this one. Nothing pending may then be deferred (``can_defer`` is False for every
        measurement), so every measurement of an episode is decided, and scored, before it ends.
        """
        if self.pframe.size and np.count_nonzero(self.pframe == self.frame) and self.frame not in self.clones:
            self._add_clone(self.frame)
        controls = np.array(controls, dtype=float).reshape(-1, self.Q.shape[0])  # copies: the problem holds them
        dts = np.array(dts, dtype=float).reshape(-1)
        for u, dt in zip(controls, dts):
            self._predict(u, dt)
        if controls.shape[0]:
            self._own_P()[:3, :3] += self.pose_noise
        self.frame, self.time = frame, time
        self.last = bool(last)
        self._controls, self._dts = controls, dts
        self._add_pending(z)

    # ---- state views ------------------------------------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        return self.P[:3, :3].copy()

    @property
    def landmark_means(self) -> np.ndarray:
        return self.x[self.lm_idx].reshape(-1, 2)

    @property
    def n_pending(self) -> int:
        return int(self.pz.shape[0])

    def _pose_index_of(self, frames: np.ndarray) -> np.ndarray:
        """(n, 3) state indices of the pose each frame's measurements were taken from (current pose or clone)."""
        out = np.empty((frames.shape[0], 3), dtype=np.int64)
        out[:] = _POSE
        for f, idx in self.clones.items():
            out[frames == f] = idx
        return out

    def _p_detect_at(self, zp):
        """(L,) detection probability of landmarks predicted at range-bearing zp (L, 2): 0 outside the field of view."""
        sensor, r = self.sensor, zp[:, 0]
        # SensorGeometry.contains, inline; the minimum range only where it can matter (r = sqrt(q) is >= 0 or NaN,
        # and a NaN range already fails r <= max_range)
        in_view = (r <= sensor.max_range) & (np.abs(zp[:, 1]) <= sensor.half_fov)
        if sensor.min_range > 0.0:
            in_view &= r >= sensor.min_range
        if self._p_detect_const is not None:
            return in_view * self._p_detect_const  # (p where in view, 0.0 elsewhere: np.where's values exactly)
        return np.where(in_view, self.p_detect_fn(r), 0.0)

    # ---- the association problem -------------------------------------------------------------------------------
    def problem(self) -> AssociationProblem:
        """The association problem of the current frame (read-only snapshots of the state; no ground truth)."""
        if self._problem is not None:
            return self._problem
        z_pose_index = self._pose_index_of(self.pframe)
        zp, Pmm, z_pred, H_pose, H_lm, S, innov, d2 = self.kernels.pairs(
            self.sensor_model, self.x, self.P, self.lm_idx, self.pz, z_pose_index, self.R)
        return self._make_problem(self.pz.shape[0], self.landmark_means, Pmm, z_pose_index, z_pred, innov, S, H_pose,
                                  H_lm, d2, self._p_detect_at(zp))

    def _make_problem(self, n, lm_mean, Pmm, z_pose_index, z_pred, innov, S, H_pose, H_lm, d2, p_detect):
        # pz, pframe, lm_ids, lm_confirmed, lm_idx, _controls and _dts are replaced, never written in place, so the
        # problem holds them themselves (made read-only: an in-place write would raise) rather than copies
        self._problem = AssociationProblem.trusted(dict(
            frame=self.frame, time=self.time, z=self.pz, z_frame=self.pframe,
            can_defer=(self.frame - self.pframe) < self.max_deferral if not self.last else np.zeros(n, dtype=bool),
            landmark_ids=self.lm_ids, landmark_confirmed=self.lm_confirmed,
            landmark_mean=lm_mean, landmark_cov=Pmm, state_mean=self.x.copy(),
            state_cov=self.P,  # read-only, see _own_P
            pose_index=_POSE, landmark_index=self.lm_idx, z_pose_index=z_pose_index,
            z_pred=z_pred, innovation=innov, S=S, H_pose=H_pose, H_landmark=H_lm, d2=d2, gate=self.gate,
            R=self.R, Q=self.Q, p_detect=p_detect, clutter_density=self.clutter_density,
            clutter_rate=self.clutter_rate, sensor=self.sensor, motion_model=self.motion_model,
            sensor_model=self.sensor_model, max_deferral=self.max_deferral, dt=self.dt,
            controls=self._controls, control_dts=self._dts,
        ))
        return self._problem

    # ---- applying decisions ------------------------------------------------------------------------------------
    def apply(self, decisions: np.ndarray) -> dict:
        """Apply one decision per pending measurement; the env has already resolved contradictions.

        ``decisions`` must be consistent: known landmark ids, no landmark twice among measurements of one frame, DEFER
        only where allowed. Returns ``{"created": (k,) new landmark ids in the order of the NEW measurements,
        "new_rows": (k,) their pending indices, "deleted": ids, "confirmed": ids}``.
        """
        d = np.asarray(decisions, dtype=np.int64)
        if d.shape != (self.n_pending,):
            raise ValueError(f"expected {self.n_pending} decisions, got shape {d.shape}")
        lm_ids = self.lm_ids
        assoc = (d >= 0).nonzero()[0]
        d_assoc = d[assoc]
        cols = np.searchsorted(lm_ids, d_assoc)  # ids are kept in increasing order
        if cols.size and (np.count_nonzero(cols >= lm_ids.size) or np.count_nonzero(lm_ids[cols] != d_assoc)):
            raise ValueError(f"decisions name landmark ids not in the map: {sorted(set(d[assoc]) - set(lm_ids))}")
        defer = d == DEFER
        any_defer = np.count_nonzero(defer) > 0  # (count_nonzero: a fraction of .any()'s cost)
        if any_defer and self.last:
            raise ValueError("DEFER given on the last frame (no frame follows to decide it in)")
        if any_defer and np.count_nonzero(defer & ((self.frame - self.pframe) >= self.max_deferral)):
            raise ValueError("DEFER given for a measurement at the deferral limit")
        problem = self.problem()  # its pose indices and p_detect are those of the state before this update
        pose_idx = problem.z_pose_index
        tentative_before = ~self.lm_confirmed
        any_tentative = np.count_nonzero(tentative_before) > 0
        newly_confirmed = None
        if cols.size:
            # 1. confirmed associations update the whole state, in one batch
            # the first batch is linearised at the problem's mean: its innovations and Jacobians are the problem's
            conf = self.lm_confirmed[cols]
            if np.count_nonzero(conf) == conf.size:
                self._update(self.pz[assoc], pose_idx[assoc], cols, linearised=_pairs_of(problem, assoc, cols))
            else:
                tent = ~conf
                if np.count_nonzero(conf):
                    a, c = assoc[conf], cols[conf]
                    self._update(self.pz[a], pose_idx[a], c, linearised=_pairs_of(problem, a, c))
                    lin = None  # the mean has moved
                else:
                    lin = _pairs_of(problem, assoc, cols)
                # 2. tentative associations update their own landmark only (Schmidt gain)
                self._update(self.pz[assoc[tent]], pose_idx[assoc[tent]], cols[tent], restrict=True, linearised=lin)
            # 3. landmark maintenance
            # hits count associated frames: with deferral one step can associate a landmark in several frames (at
            # most once per frame), and each counts towards confirmation as it would have on time
            hit = np.bincount(cols, minlength=lm_ids.shape[0])
            self.lm_hits = self.lm_hits + hit
            if any_tentative:  # (without tentative landmarks none can be confirmed)
                newly_confirmed = tentative_before & (hit > 0) & (self.lm_hits >= self.confirm_after)
                self.lm_confirmed = self.lm_confirmed | newly_confirmed
        if not any_defer and not self.clones and not self._frame_hits:
            # every pending measurement is from the current frame and all are decided now: the frame is complete
            drop = self._missed_current(cols, tentative_before, problem.p_detect) if any_tentative else None
        else:
            drop = self._missed_tentative(assoc, cols, defer, tentative_before, problem.p_detect)
        confirmed_ids = _NO_IDS if newly_confirmed is None else lm_ids[newly_confirmed]
        any_drop = drop is not None and np.count_nonzero(drop) > 0
        deleted_ids = lm_ids[drop] if any_drop else _NO_IDS
        # 4. new tentative landmarks, from the posterior pose of each measurement's frame
        new_rows = (d == NEW).nonzero()[0]
        created = (self._add_landmarks(self.pz[new_rows], pose_idx[new_rows], self.pframe[new_rows]) if new_rows.size
                   else np.zeros(0, np.int64))
        if any_drop:
            self._remove_landmarks(drop.nonzero()[0])
        # 5. pending measurements: keep the deferred ones; drop clones nobody needs
        if any_defer:
            self.pz, self.pframe = self.pz[defer], self.pframe[defer]
        else:
            self.pz, self.pframe = np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        if self.clones:
            waiting = set(self.pframe.tolist())
            stale = [f for f in self.clones if f not in waiting]
            if stale:
                if self.record_decided_poses:  # each of those frames is decided: its clone's posterior
                    for f in stale:
                        self.decided_poses[int(f)] = self.x[self.clones[f]].copy()
                self._remove_indices(np.concatenate([self.clones[f] for f in stale]))  # also forgets those clones
        self._problem = None
        if self.record_decided_poses and not np.count_nonzero(self.pframe == self.frame):
            self.decided_poses[int(self.frame)] = self.x[:3].copy()  # the current frame defers nothing: decided
        return {"created": created, "new_rows": new_rows, "deleted": deleted_ids, "confirmed": confirmed_ids}

    # ---- filter mechanics --------------------------------------------------------------------------------------
    def _missed_current(self, cols, tentative, p_detect):
        """:meth:`_missed_tentative` when the current frame is the only one pending and it is complete now (no
        deferral, no earlier frame waiting): the landmarks hit in it are this step's columns ``cols``."""
        hit = np.zeros(self.lm_ids.shape[0], dtype=bool)
        hit[cols] = True
        return tentative & (self.lm_born < self.frame) & ~hit & (p_detect > 0)

    def _missed_tentative(self, assoc, cols, defer, tentative, p_detect):
        """(L,) bool: tentative landmarks missed in a frame whose decisions this step completes.

        A frame is complete once none of its measurements is pending any more (the current frame also when it has
        none). A tentative landmark started before such a frame, predicted in view from that frame's pose and not
        associated with any of its measurements (at this step or an earlier one) is deleted. Without deferral this
        is "missed in the current frame"; with deferral each frame is judged when its last decision is made.
        """
        lm_ids = self.lm_ids
        L = lm_ids.shape[0]
        drop = np.zeros(L, dtype=bool)
        pframe = self.pframe
        for f, j in zip(pframe[assoc].tolist(), lm_ids[cols].tolist()):
            self._frame_hits.setdefault(f, set()).add(j)
        waiting = set(pframe[defer].tolist())
        frames = set(pframe[~defer].tolist())
        frames.add(int(self.frame))
        any_tentative = np.count_nonzero(tentative) > 0
        for f in sorted(frames):
            if f in waiting:
                continue  # not complete yet
            hits = self._frame_hits.pop(f, set())
            if not any_tentative:
                continue
            if f == self.frame:
                in_view = p_detect > 0
            else:
                zp = self.sensor_model.measure(self.x[self.clones[f]], self.landmark_means)[0]
                in_view = self._p_detect_at(zp) > 0
            hit = np.zeros(L, dtype=bool)
            if hits:  # ids hit in frame f that are still in the map
                h = np.fromiter(hits, dtype=np.int64, count=len(hits))
                pos = np.minimum(np.searchsorted(lm_ids, h), L - 1)
                hit[pos[lm_ids[pos] == h]] = True
            drop |= tentative & (self.lm_born < f) & ~hit & in_view
        return drop

    def _add_pending(self, z):
        z = np.array(z, dtype=float).reshape(-1, 2)  # a copy: pending rows must not change with the caller's buffer
        new_frames = np.empty(z.shape[0], dtype=np.int64)
        new_frames.fill(self.frame)
        if self.pz.shape[0]:
            self.pz = np.concatenate([self.pz, z])  # never written in place
            self.pframe = np.concatenate([self.pframe, new_frames])
        else:  # nothing pending: the frame's own arrays (pframe is then empty too)
            self.pz, self.pframe = z, new_frames
        self._problem = None

    def _own_P(self) -> np.ndarray:
        """The joint covariance, ready to be written in place.

        The association problem holds ``P`` itself, read-only (a snapshot that nothing may change), rather than a
        copy; the first in-place change after that works on a copy (copy on write), and most steps never need one:
        the update replaces ``P`` with a new array anyway.
        """
        if not self.P.flags.writeable:
            self.P = self.P.copy()
        return self.P

    def _predict(self, u, dt):
        x_new, F, Fu = self.motion_model.predict(self.x[:3], u, dt)
        self.x[:3] = x_new
        self.kernels.predict_cov(self._own_P(), F, Fu, self.Q)

    def _measure_pairs(self, pose_idx, cols):
        """z_pred (k, 2) and H (k, 2, 5) of each (pose, landmark) pair at the current mean."""
        k = cols.shape[0]
        if not self.clones:  # every measurement is from the current pose
            z_pred, Hx, Hm = self.sensor_model.measure(self.x[:3], self.x[self.lm_idx[cols]])
            return z_pred, np.concatenate([Hx, Hm], axis=2)
        z_pred = np.empty((k, 2))
        H = np.empty((k, 2, 5))
        starts = pose_idx[:, 0]
        for s in np.unique(starts):
            rows = (starts == s).nonzero()[0]
            zp, Hx, Hm = self.sensor_model.measure(self.x[pose_idx[rows[0]]], self.x[self.lm_idx[cols[rows]]])
            z_pred[rows] = zp
            H[rows, :, :3] = Hx
            H[rows, :, 3:] = Hm
        return z_pred, H

    def _update(self, z, pose_idx, cols, restrict=False, linearised=None):
        """Batch EKF update with measurements z (k, 2) of landmarks ``cols`` from poses ``pose_idx`` (k, 3).

        ``linearised``: the innovations (k, 2) and Jacobians H (k, 2, 5) at the current mean when the caller has them
        (the association problem's); otherwise they are evaluated here.

        The full-gain Joseph update (:func:`slam_gym.kernels.reference.update_full`), or with ``restrict`` the
        Schmidt "consider" update (:func:`~slam_gym.kernels.reference.update_schmidt`: rows of the gain outside the
        landmarks ``cols`` are zero), through the back-end's kernels. Raises :class:`BackendError`, with nothing
        changed, where the innovation covariance is not positive definite.
        """
        k = cols.shape[0]
        if not k:
            return
        idx = np.concatenate([pose_idx, self.lm_idx[cols]], axis=1)  # (k, 5) state indices [pose, landmark]
        if linearised is None:
            z_pred, H = self._measure_pairs(pose_idx, cols)
            nu = self.sensor_model.residual(z, z_pred).reshape(-1)
        else:
            nu, H = linearised
            nu = nu.reshape(-1)
        if restrict:  # in place: rows and columns of P (a copy where the problem holds P) and entries of x
            status = self.kernels.update_schmidt(self.x, self._own_P(), idx, H, nu, self.R)
        else:  # new arrays (P may be held by the association problem)
            x, P, status = self.kernels.update_full(self.x, self.P, idx, H, nu, self.R)
        if status == NOT_POSITIVE_DEFINITE:
            raise BackendError(f"innovation covariance of {k} measurement(s) is not positive definite")
        if not restrict:
            self.x, self.P = x, P

    def _augment(self, x_new, cross, block):
        """Append states with mean x_new (m,), cross-covariance (m, d) and covariance block (m, m)."""
        d, m = self.x.shape[0], x_new.shape[0]
        P = np.empty((d + m, d + m))
        P[:d, :d] = self.P
        P[d:, :d] = cross
        P[:d, d:] = cross.T
        P[d:, d:] = block
        self.P = P
        self.x = np.concatenate([self.x, x_new])
        return np.arange(d, d + m)

    def _add_clone(self, frame):
        pidx = np.arange(3)
        self.clones[frame] = self._augment(self.x[pidx].copy(), self.P[pidx].copy(), self.P[:3, :3].copy())
        self._problem = None

    def _add_landmarks(self, z, pose_idx, frames=None):
        """Initialise landmarks (MDA eq. 26-28) from measurements z (k, 2) taken at poses pose_idx (k, 3)."""
        k = z.shape[0]
        m = np.empty((k, 2))
        Gx = np.empty((k, 2, 3))
        Gz = np.empty((k, 2, 2))
        starts = pose_idx[:, 0]
        for s in np.unique(starts):
            rows = (starts == s).nonzero()[0]
            m[rows], Gx[rows], Gz[rows] = self.sensor_model.inverse(self.x[pose_idx[rows[0]]], z[rows])
        A = np.einsum("kij,kjd->kid", Gx, self.P[pose_idx])  # (k, 2, d) = G_x P_{pose, :}
        NN = np.einsum("aibj,bmj->aibm", A[:, :, pose_idx], Gx).reshape(2 * k, 2 * k)
        NN[np.kron(np.eye(k, dtype=bool), np.ones((2, 2), dtype=bool))] += np.einsum(
            "kij,jl,kml->kim", Gz, self.R, Gz).reshape(-1)
        NN = 0.5 * (NN + NN.T)
        new_idx = self._augment(m.reshape(-1), A.reshape(2 * k, -1), NN).reshape(k, 2)
        ids = np.arange(self.next_id, self.next_id + k, dtype=np.int64)
        self.next_id += k
        self.lm_ids = np.concatenate([self.lm_ids, ids])
        self.lm_idx = np.concatenate([self.lm_idx, new_idx])
        self.lm_confirmed = np.concatenate([self.lm_confirmed, np.full(k, self.confirm_after == 0)])
        self.lm_hits = np.concatenate([self.lm_hits, np.zeros(k, dtype=np.int64)])
        born = np.full(k, self.frame, dtype=np.int64) if frames is None else np.asarray(frames, dtype=np.int64)
        self.lm_born = np.concatenate([self.lm_born, born])
        return ids

    def _remove_landmarks(self, cols):
        idx = self.lm_idx[cols].reshape(-1)
        keep = np.ones(self.lm_ids.shape[0], dtype=bool)
        keep[cols] = False
        for name in ("lm_ids", "lm_idx", "lm_confirmed", "lm_hits", "lm_born"):
            setattr(self, name, getattr(self, name)[keep])
        self._remove_indices(idx)

    def _remove_indices(self, idx):
        """Marginalise state entries out (delete their rows and columns) and renumber the index maps."""
        keep = np.ones(self.x.shape[0], dtype=bool)
        keep[idx] = False
        new_pos = np.cumsum(keep) - 1
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        self.lm_idx = new_pos[self.lm_idx]
        self.clones = {f: new_pos[i] for f, i in self.clones.items() if keep[i[0]]}
        self._problem = None


# ---------------------------------------------------------------------------------------------------------------------
# The back-end of a scenario
# ---------------------------------------------------------------------------------------------------------------------


def linear_p_detect(p: float, max_range: float, r) -> np.ndarray:
    """p_D(r) = p (1 - r / max_range), clipped to [0, p] (a module-level function, so that a back-end pickles)."""
    return p * np.clip(1.0 - r / max_range, 0.0, 1.0)


def scenario_p_detect(scenario: Scenario):
    """The scenario's p_D model as :class:`EkfSlamBackend` takes it: the number ``p_detect`` (``"constant"``) or
    the callable r -> ``p_detect (1 - r / max_range)`` (``"linear"``)."""
    if scenario.p_detect_model == "linear":
        return functools.partial(linear_p_detect, scenario.p_detect, scenario.max_range)
    return scenario.p_detect


def backend_from_scenario(scenario: Scenario, motion_model, sensor_model, *, kernels=None, p_detect=None,
                          false_return_rate: float | None = None) -> EkfSlamBackend:
    """The EKF-SLAM back-end of a scenario, as every env (simulated or recorded) builds it.

    Parameters
    ----------
    scenario : the scenario's noise (R, Q, ``pose_noise``), gate, deferral, confirmation and sensor fields
    motion_model, sensor_model : the models (:mod:`slam_gym.models`)
    kernels : the loaded kernels (:func:`slam_gym.kernels.load`); None: ``load("auto")``, the compiled ones where
        numba imports
    p_detect : the p_D model, a number or a callable of the predicted range [m] (default: the scenario's,
        :func:`scenario_p_detect`)
    false_return_rate : the expected false returns per frame the problem states (``clutter_rate``), with
        ``clutter_density`` = rate / footprint area [m^-2] (default: the scenario's ``expected_clutter``)
    """
    sc = scenario
    if false_return_rate is None:
        rate, density = sc.expected_clutter, sc.filter_clutter_density
    else:
        rate = float(false_return_rate)
        density = rate / sc.footprint_area
    return EkfSlamBackend(
        motion_model=motion_model, sensor_model=sensor_model, R=sc.R, Q=sc.Q,
        pose_noise=np.diag(np.square(sc.pose_noise)), gate=sc.gate, max_deferral=sc.max_deferral,
        confirm_after=sc.confirm_after, sensor=SensorGeometry(max_range=sc.max_range, half_fov=sc.half_fov),
        p_detect=scenario_p_detect(sc) if p_detect is None else p_detect,
        clutter_density=density, clutter_rate=rate, dt=sc.dt, kernels=kernels,
    )
