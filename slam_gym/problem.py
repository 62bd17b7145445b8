"""The association problem: what a data-association agent sees at one step, as arrays, without ground truth.

The EKF back-end builds one :class:`AssociationProblem` per env step (``env.unwrapped.problem``). Every pending
measurement (the current frame's and the deferred ones of earlier frames) is paired with every map landmark; each pair
carries its predicted measurement, innovation, innovation covariance, Jacobians and Mahalanobis distance, evaluated
against the pose of the frame the measurement was taken in (a pose clone in the joint state for deferred ones).

A *decision* per pending measurement is an integer: a landmark id (``>= 0``, from ``landmark_ids``), or one of
:data:`NEW`, :data:`CLUTTER`, :data:`DEFER`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["NEW", "CLUTTER", "DEFER", "DECISION_NAMES", "AssociationProblem", "Decisions", "SensorGeometry"]

NEW = -1  #: start a new (tentative) landmark from the measurement
CLUTTER = -2  #: discard the measurement as clutter
DEFER = -3  #: decide later, with the next frame (at most ``max_deferral`` frames)
DECISION_NAMES = {NEW: "NEW", CLUTTER: "CLUTTER", DEFER: "DEFER"}


@dataclass(frozen=True)
class SensorGeometry:
    """Field of view of a range-bearing sensor."""

    max_range: float  # [m]
    half_fov: float  # [rad], a detection needs |bearing| <= half_fov
    min_range: float = 0.0  # [m]

    @property
    def area(self) -> float:
        """Footprint area [m^2] of the annular sector."""
        return self.half_fov * (self.max_range**2 - self.min_range**2)

    def contains(self, z: np.ndarray) -> np.ndarray:
        """(n,) bool: which range-bearing points (n, 2) lie inside the field of view (inclusive)."""
        z = np.asarray(z).reshape(-1, 2)
        return (z[:, 0] <= self.max_range) & (z[:, 0] >= self.min_range) & (np.abs(z[:, 1]) <= self.half_fov)


@dataclass(frozen=True)
class Decisions:
    """Decisions in problem terms, one per pending measurement (landmark id, NEW, CLUTTER or DEFER).

    ``env.step`` takes either the Gym action (one code per measurement slot) or a ``Decisions``; this is the path of
    the classical agents, which may pick a gated landmark outside the observation's few candidates.
    """

    values: np.ndarray

    def __post_init__(self):
        v = np.asarray(self.values)
        if v.ndim != 1 or (v.size and v.dtype.kind not in "iu"):  # signed or unsigned integers
            raise ValueError(f"Decisions.values must be a 1-D integer array, got shape {v.shape} dtype {v.dtype}")
        if v.size and v.dtype.kind == "u" and v.max() > np.iinfo(np.int64).max:  # would wrap to the negative codes
            raise ValueError(f"Decisions.values: {int(v.max())} is not a landmark id or a decision code")
        object.__setattr__(self, "values", v.astype(np.int64))


def _readonly(a: np.ndarray) -> np.ndarray:
    if type(a) is not np.ndarray:
        a = np.asarray(a)
    a.flags.writeable = False
    return a


_ARRAY_FIELDS = (
    "z", "z_frame", "can_defer", "landmark_ids", "landmark_confirmed", "landmark_mean", "landmark_cov",
    "state_mean", "state_cov", "pose_index", "landmark_index", "z_pose_index", "z_pred", "innovation", "S",
    "H_pose", "H_landmark", "d2", "R", "Q", "p_detect", "controls", "control_dts",
)


@dataclass(frozen=True, eq=False)
class AssociationProblem:
    """One step's data-association problem. Arrays are read-only; ``n`` pending measurements, ``L`` landmarks.

    Attributes
    ----------
    frame : int, index of the current frame (the first frame is 0)
    time : float, time of the current frame [s]
    z : (n, 2) pending measurements [range m, bearing rad]
    z_frame : (n,) frame each measurement was taken in
    can_defer : (n,) bool, False for measurements already deferred ``max_deferral`` times, and for all of them on an
        episode's last frame (no frame follows to decide them in)
    landmark_ids : (L,) int, stable ids of the map landmarks (decisions name landmarks by these ids)
    landmark_confirmed : (L,) bool, confirmed (True) or tentative (False)
    landmark_mean : (L, 2) [m]; landmark_cov : (L, 2, 2) [m^2]
    state_mean : (d,), state_cov : (d, d): the joint Gaussian of pose, pose clones and landmarks
    pose_index : (3,) indices of the current pose in the joint state
    landmark_index : (L, 2) indices of each landmark in the joint state
    z_pose_index : (n, 3) indices of the pose each measurement was taken from (the current pose or a clone)
    z_pred : (n, L, 2) predicted measurement of landmark l from measurement i's pose
    innovation : (n, L, 2) z_i - z_pred (bearing wrapped)
    S : (n, L, 2, 2) innovation covariance H P H^T + R
    H_pose : (n, L, 2, 3), H_landmark : (n, L, 2, 2) measurement Jacobians
    d2 : (n, L) squared Mahalanobis distance of the innovation
    gate : float, chi-square gate on d2 (pairs with d2 <= gate are compatible)
    R : (2, 2) measurement noise covariance
    Q : (2, 2) control noise covariance
    p_detect : (L,) detection probability of each landmark at the current pose (0 outside the field of view)
    clutter_density : float, expected false measurements per m^2 of sensor footprint per frame [m^-2]
    clutter_rate : float, expected false measurements per frame
    sensor : SensorGeometry
    motion_model, sensor_model : the model objects of :mod:`slam_gym.models`
    max_deferral : int, how many frames a measurement may wait
    dt : float, nominal frame period [s]
    controls : (s, 2) odometry inputs applied since the previous frame, in order (zero-order hold segments)
    control_dts : (s,) length of each segment [s] (empty for the first frame)
    """

    frame: int
    time: float
    z: np.ndarray
    z_frame: np.ndarray
    can_defer: np.ndarray
    landmark_ids: np.ndarray
    landmark_confirmed: np.ndarray
    landmark_mean: np.ndarray
    landmark_cov: np.ndarray
    state_mean: np.ndarray
    state_cov: np.ndarray
    pose_index: np.ndarray
    landmark_index: np.ndarray
    z_pose_index: np.ndarray
    z_pred: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    H_pose: np.ndarray
    H_landmark: np.ndarray
    d2: np.ndarray
    gate: float
    R: np.ndarray
    Q: np.ndarray
    p_detect: np.ndarray
    clutter_density: float
    clutter_rate: float
    sensor: SensorGeometry
    motion_model: Any
    sensor_model: Any
    max_deferral: int
    dt: float
    controls: np.ndarray
    control_dts: np.ndarray
    _column: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        d = self.__dict__
        for name in _ARRAY_FIELDS:
            a = d[name]
            if type(a) is np.ndarray:
                a.setflags(write=False)
            else:
                object.__setattr__(self, name, _readonly(a))
        self._check_shapes()
        # ``_column`` (landmark id -> column) is filled on first use: most steps never look an id up one by one

    def _check_shapes(self):
        """ValueError naming the first array whose shape disagrees with n = len(z), L = len(landmark_ids) and
        d = len(state_mean) (a problem built by hand; the back-end's own are right by construction)."""
        d = self.__dict__
        if d["z"].ndim != 2 or d["z"].shape[1] != 2:
            raise ValueError(f"AssociationProblem.z must have shape (n, 2), got {d['z'].shape}")
        n, L, dim = d["z"].shape[0], d["landmark_ids"].shape[0], d["state_mean"].shape[0]
        expected = {
            "z_frame": (n,), "can_defer": (n,), "landmark_ids": (L,), "landmark_confirmed": (L,),
            "landmark_mean": (L, 2), "landmark_cov": (L, 2, 2), "state_mean": (dim,), "state_cov": (dim, dim),
            "pose_index": (3,), "landmark_index": (L, 2), "z_pose_index": (n, 3), "z_pred": (n, L, 2),
            "innovation": (n, L, 2), "S": (n, L, 2, 2), "H_pose": (n, L, 2, 3), "H_landmark": (n, L, 2, 2),
            "d2": (n, L), "R": (2, 2), "p_detect": (L,), "control_dts": (d["controls"].shape[0],),
        }
        for name, shape in expected.items():
            if d[name].shape != shape:
                raise ValueError(f"AssociationProblem.{name} must have shape {shape} (n = {n} measurements, "
                                 f"L = {L} landmarks, d = {dim} states), got {d[name].shape}")

    @classmethod
    def trusted(cls, fields: dict) -> "AssociationProblem":
        """A problem with no validation: for callers that built the arrays themselves (the back-end, each step).

        ``fields`` holds every field, each array an ``np.ndarray`` of the right shape and dtype already. The arrays
        are only marked read-only (in place, not copied), and the entries become the problem's attributes as they
        are: the dataclass ``__init__`` and the per-field checks of ``__post_init__`` are skipped (they cost more
        than the step's arithmetic at small sizes).
        """
        for name in _ARRAY_FIELDS:
            fields[name].setflags(write=False)
        fields["_column"] = {}
        obj = object.__new__(cls)
        obj.__dict__.update(fields)
        return obj

    # ---- sizes and look-ups ---------------------------------------------------------------------------------
    @property
    def n_measurements(self) -> int:
        return int(self.z.shape[0])

    @property
    def n_landmarks(self) -> int:
        return int(self.landmark_ids.shape[0])

    @property
    def z_age(self) -> np.ndarray:
        """(n,) how many frames each measurement has waited (0 for the current frame)."""
        return self.frame - self.z_frame

    @property
    def gated(self) -> np.ndarray:
        """(n, L) bool, pairs inside the gate."""
        return self.d2 <= self.gate

    def _column_map(self) -> dict:
        """{landmark id: column}, filled on first use."""
        column = self._column
        if not column and self.landmark_ids.size:
            column.update({j: c for c, j in enumerate(self.landmark_ids.tolist())})
        return column

    def column(self, landmark_id: int) -> int:
        """Column (index into the landmark axis) of a landmark id; KeyError names unknown ids."""
        column = self._column_map()
        try:
            return column[int(landmark_id)]
        except KeyError:
            raise KeyError(f"landmark id {landmark_id} is not in the map (ids: {sorted(column)})") from None

    def columns(self, landmark_ids) -> np.ndarray:
        """Columns of many landmark ids at once (ids are kept in increasing order); KeyError names unknown ids."""
        ids = np.asarray(landmark_ids, dtype=np.int64)
        cols = np.searchsorted(self.landmark_ids, ids)
        ok = (cols < self.n_landmarks) & (self.landmark_ids[np.minimum(cols, max(self.n_landmarks - 1, 0))] == ids
                                          if self.n_landmarks else np.zeros(ids.shape, bool))
        if np.count_nonzero(ok) != ok.size:
            raise KeyError(f"landmark ids {ids[~ok].tolist()} are not in the map")
        return cols

    def candidates(self, i: int) -> np.ndarray:
        """Columns of the landmarks gated with measurement i, nearest (smallest d2) first."""
        cols = (self.d2[i] <= self.gate).nonzero()[0]
        return cols[np.argsort(self.d2[i, cols], kind="stable")]

    # ---- joint quantities for JCBB-type tests ---------------------------------------------------------------
    def joint_innovation(self, pairs) -> tuple[np.ndarray, np.ndarray]:
        """Stacked innovation and its full covariance for a joint hypothesis.

        Parameters
        ----------
        pairs : sequence of (measurement index, landmark column)

        Returns
        -------
        nu : (2k,) stacked innovations; S : (2k, 2k) joint innovation covariance H P H^T + blockdiag(R), with all
        cross-correlations between the poses and landmarks involved.
        """
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        k = pairs.shape[0]
        if k == 0:
            return np.zeros(0), np.zeros((0, 0))
        i, c = pairs[:, 0], pairs[:, 1]
        idx = np.concatenate([self.z_pose_index[i], self.landmark_index[c]], axis=1)  # (k, 5)
        H = np.concatenate([self.H_pose[i, c], self.H_landmark[i, c]], axis=2)  # (k, 2, 5)
        P = self.state_cov[idx[:, None, :, None], idx[None, :, None, :]]  # (k, k, 5, 5)
        S = np.einsum("aij,abjl,bml->aibm", H, P, H).reshape(2 * k, 2 * k)
        S = S + np.kron(np.eye(k), self.R)
        return self.innovation[i, c].reshape(-1), S

    def validate(self, decisions) -> np.ndarray:
        """Check a decision array's form (length, dtype, known codes and ids); return it as int64.

        Raises ValueError naming what is wrong. It does not judge contradictions (one landmark twice in a frame,
        deferring past the limit, gated-out pairs): the env applies its documented rule to those.
        """
        d = decisions.values if isinstance(decisions, Decisions) else np.asarray(decisions)
        if d.shape != (self.n_measurements,):
            raise ValueError(
                f"expected {self.n_measurements} decisions (one per pending measurement), got shape {d.shape}")
        if d.size and d.dtype.kind not in "iu":  # signed or unsigned integers
            raise ValueError(f"decisions must be integers, got dtype {d.dtype}")
        if d.size and d.dtype.kind == "u" and d.max() > np.iinfo(np.int64).max:  # would wrap to the negative codes
            raise ValueError(f"unknown decision {int(d.max())}: use a landmark id from problem.landmark_ids "
                             f"or NEW ({NEW}), CLUTTER ({CLUTTER}), DEFER ({DEFER})")
        d = d.astype(np.int64)
        unknown = d < DEFER
        lm = d >= 0
        if np.count_nonzero(lm):
            ids = self.landmark_ids
            # a sorted look-up first (the back-end keeps ids in increasing order), then the id map for the misses
            miss = lm & (ids[np.minimum(np.searchsorted(ids, d), ids.size - 1)] != d) if ids.size else lm
            if np.count_nonzero(miss):
                known = self._column_map()
                miss[miss] = [x not in known for x in d[miss].tolist()]
            unknown |= miss
        if np.count_nonzero(unknown):
            bad = d[unknown].tolist()
            raise ValueError(
                f"unknown decisions {bad}: use a landmark id from problem.landmark_ids "
                f"or NEW ({NEW}), CLUTTER ({CLUTTER}), DEFER ({DEFER})"
            )
        return d
