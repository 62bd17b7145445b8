"""The oracle RBPF of the PHD-SLAM 3.0 paper: FastSLAM 2.0 with known associations and the same IPL proposal.

Kaltiokallio et al., "A Multihypotheses Importance Density for SLAM in Cluttered Scenarios", IEEE T-RO 40, 2024,
Sec. VI-A2 ("Oracle RBPF", Table II): "similar to FastSLAM 2.0 [Montemerlo et al. 2003] with the difference that the
used sampling distribution is replaced with the IPL-based OID approximation". With the correspondences known,
clutter, misdetections and the association problem drop out: every particle keeps one EKF per landmark it has seen.

Per particle and step (the order of ``../shared/specs/phd-slam-3.md`` where it applies):

1. pose prediction as in PHD-SLAM (:func:`agents.phd.motion.predict_pose`);
2. the measurements of landmarks already in the particle's map form the one known hypothesis; its proposal moments
   come from the partitioned IPL (:func:`agents.phd.proposal.ipl_moments`, Algorithm 1); a pose is sampled from it
   (the predicted mean if that Cholesky factorisation fails; the motion model when no mapped landmark is observed);
3. the log-weight increment ``sum_j log N(z_j; h(m_j, x), H_m P_j H_m^T + R) + log N(x; x_pred, P_pred) -
   log N(x; mu, Sigma)`` (the FastSLAM 2.0 weight, p(z | x) p(x | x_prev) / q(x), evaluated at the sample);
4. EKF update of the observed landmarks at the sampled pose (Joseph form); landmarks seen for the first time are
   initialised through the inverse sensor model, covariance ``G R G^T``;
5. the estimate of the heaviest particle (its pose and every landmark it holds) and resampling when ESS <= T_ESS
   (N = 1 never resamples), as in :class:`agents.phd.filter.PhdSlam`.

Landmark labels are the true landmark indices (``>= 0``); a label ``< 0`` (clutter) is ignored. A landmark measured
twice in one frame (never in the synthetic world) uses its first measurement only.

References
----------
- M. Montemerlo, S. Thrun, D. Koller, B. Wegbreit, "FastSLAM 2.0: An improved particle filtering algorithm for
  simultaneous localization and mapping that provably converges", IJCAI 2003.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agents.phd._numerics import cholesky_or_none, inv2, is_pd, symmetrize
from agents.phd.filter import PhdSettings
from agents.phd.motion import predict_pose
from agents.phd.gmphd import LOG_2PI, birth_components
from agents.phd.proposal import gaussian_logpdf, ipl_moments
from agents.phd.resampling import effective_sample_size, normalize_log_weights, systematic_resample
from slam_gym.models import range_bearing, velocity_motion, wrap_angle

__all__ = ["OracleRbpf"]


@dataclass
class _Landmarks:
    ids: np.ndarray  # (K,) true landmark indices, ascending
    means: np.ndarray  # (K, 2) [m]
    covs: np.ndarray  # (K, 2, 2) [m^2]


@dataclass
class _Particle:
    pose: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3); zero after sampling
    lm: _Landmarks


class OracleRbpf:
    """FastSLAM 2.0 with known associations and the partitioned-IPL optimal-importance-density approximation.

    Parameters
    ----------
    settings : :class:`~agents.phd.filter.PhdSettings`; used: ``n_particles``, ``control_noise_std``,
        ``pose_noise_var``, ``measurement_noise_std``, ``ipl_iterations``, ``ipl_tolerance``,
        ``resample_ess_fraction`` (the PHD-specific fields are ignored: nothing is gated, pruned or weighed by p_D).

    motion : the motion model, as for :class:`~agents.phd.filter.PhdSlam` (default: the velocity model, eq. 49)

    Use ``reset(start_pose, rng)`` then ``step(controls, dts, z, labels)`` once per measurement frame.
    """

    def __init__(self, settings: PhdSettings | None = None, motion=None):
        self.settings = PhdSettings() if settings is None else settings
        if not isinstance(self.settings, PhdSettings):
            raise ValueError(f"settings must be a PhdSettings, got {type(self.settings).__name__}")
        if motion is not None and not callable(motion):
            raise ValueError(f"motion must be callable (pose, control, dt) -> (pose, F_x, F_u), got {motion!r}")
        self._motion = velocity_motion if motion is None else motion
        s = self.settings
        self._R, self._Q_u, self._Q_n = s.R, s.Q_u, s.Q_n
        self._particles: list[_Particle] = []
        self._log_weights = np.empty(0)
        self._rng: np.random.Generator | None = None

    def reset(self, start_pose: np.ndarray, rng: np.random.Generator) -> None:
        """Start all N particles at ``start_pose`` (3,) with zero covariance and no landmarks."""
        pose = np.asarray(start_pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"start_pose must be 3 finite numbers [x, y, heading], got {start_pose!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._rng = rng
        N = self.settings.n_particles
        empty = _Landmarks(np.empty(0, dtype=np.int64), np.empty((0, 2)), np.empty((0, 2, 2)))
        self._particles = [_Particle(pose.copy(), np.zeros((3, 3)), empty) for _ in range(N)]
        self._log_weights = np.full(N, -math.log(N))

    @property
    def log_weights(self) -> np.ndarray:
        """(N,) normalised particle log weights."""
        return self._log_weights.copy()

    @property
    def poses(self) -> np.ndarray:
        """(N, 3) particle poses."""
        return np.array([p.pose for p in self._particles]).reshape(-1, 3)

    def step(self, controls: np.ndarray, dts: np.ndarray, z: np.ndarray, labels: np.ndarray) -> dict:
        """One filter step.

        Parameters
        ----------
        controls : (s, 2) odometry [v [m/s], w [rad/s]] since the last frame (s = 0: no motion, the first frame)
        dts : (s,) duration of each control [s]
        z : (n, 2) the measurement frame [range m, bearing rad]
        labels : (n,) int, the true landmark index of each measurement, < 0 for clutter

        Returns
        -------
        dict with ``pose`` (3,), ``map`` (K, 2) and ``map_ids`` (K,) (the true landmark indices) of the heaviest
        particle, ``best_particle``, ``log_weights`` (N,) normalised before resampling, ``ess``, ``resampled``.
        """
        if self._rng is None:
            raise ValueError("OracleRbpf.step called before reset(start_pose, rng)")
        controls = np.asarray(controls, dtype=float)
        if controls.size == 0:
            controls = np.empty((0, 2))
        dts = np.asarray(dts, dtype=float).reshape(-1)
        z = np.asarray(z, dtype=float)
        if z.size == 0:
            z = np.empty((0, 2))
        labels = np.asarray(labels).reshape(-1)
        if controls.ndim != 2 or controls.shape[1] != 2:
            raise ValueError(f"controls must have shape (s, 2), got {controls.shape}")
        if z.ndim != 2 or z.shape[1] != 2:
            raise ValueError(f"z must have shape (n, 2), got {z.shape}")
        if dts.shape[0] != controls.shape[0]:
            raise ValueError(f"dts must have one entry per control: {controls.shape[0]} controls, {dts.shape[0]} dts")
        if labels.shape[0] != z.shape[0] or (labels.size and not np.issubdtype(labels.dtype, np.integer)):
            raise ValueError(f"labels must be {z.shape[0]} integers (one per measurement), got {labels!r}")
        for name, a in (("controls", controls), ("dts", dts), ("z", z)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite")
        if np.any(dts < 0):
            raise ValueError("dts must be non-negative")
        # landmark measurements, first per landmark, by landmark index
        lab_ids, first = np.unique(labels, return_index=True)
        keep = lab_ids >= 0
        lab_ids, lab_rows = lab_ids[keep], first[keep]

        increments = np.array([self._step_particle(p, controls, dts, z, lab_ids, lab_rows) for p in self._particles])
        w = normalize_log_weights(self._log_weights + increments)
        with np.errstate(divide="ignore"):
            lw = np.log(w)
        best = int(np.argmax(lw))
        bp = self._particles[best]
        out = {
            "pose": bp.pose.copy(),
            "map": bp.lm.means.copy(),
            "map_ids": bp.lm.ids.copy(),
            "best_particle": best,
            "log_weights": lw.copy(),
        }
        N = lw.size
        ess = effective_sample_size(lw)
        resampled = N > 1 and ess <= self.settings.resample_ess_fraction * N
        if resampled:
            idx = systematic_resample(w, self._rng)
            self._particles = [replace(self._particles[i]) for i in idx]  # nothing is written in place
            lw = np.full(N, -math.log(N))
        self._log_weights = lw
        out["ess"] = ess
        out["resampled"] = bool(resampled)
        return out

    def _step_particle(self, p: _Particle, controls, dts, z, lab_ids, lab_rows) -> float:
        s = self.settings
        x_pred, P_pred = predict_pose(p.pose, p.cov, controls, dts, self._Q_u, self._Q_n, self._motion)
        lm = p.lm
        seen = np.isin(lab_ids, lm.ids)
        cols = np.searchsorted(lm.ids, lab_ids[seen])  # rows of the particle's landmarks that were observed
        rows = lab_rows[seen]  # their measurements
        log_inc = 0.0
        if controls.shape[0] == 0 or not is_pd(P_pred):
            x = x_pred.copy()  # first frame: no motion, nothing to sample
        elif cols.size:
            assoc = np.arange(cols.size)[None, :]  # the one known hypothesis over the observed landmarks
            mu, Sig, _ = ipl_moments(
                x_pred, P_pred, lm.means[cols], lm.covs[cols], z[rows], assoc, self._R, s.ipl_iterations,
                s.ipl_tolerance, s.ipl_joint_update,
            )
            Lc = cholesky_or_none(Sig[0])
            x = x_pred.copy() if Lc is None else mu[0] + Lc @ self._rng.standard_normal(3)
            prior = gaussian_logpdf(x, x_pred[None], P_pred[None])[0]
            prop = gaussian_logpdf(x, mu, Sig)[0]
            if np.isfinite(prior) and np.isfinite(prop):
                log_inc += float(prior - prop)
        else:
            x = x_pred + np.linalg.cholesky(P_pred) @ self._rng.standard_normal(3)  # motion model: no correction

        means, covs = lm.means, lm.covs
        if cols.size:
            # likelihood of the observed landmarks at the sampled pose, then their EKF update (Joseph form)
            z_hat, _, H = range_bearing(x, means[cols])
            Ht = np.swapaxes(H, 1, 2)
            P = covs[cols]
            S = H @ P @ Ht + self._R  # S_j = H_m P_j H_m^T + R
            S_inv, S_det = inv2(S)
            nu = z[rows] - z_hat
            nu[:, 1] = wrap_angle(nu[:, 1])
            d = np.einsum("ka,kab,kb->k", nu, S_inv, nu)
            log_inc += float(np.sum(-0.5 * (2.0 * LOG_2PI + np.log(S_det) + d)))
            K = P @ Ht @ S_inv
            IKH = np.eye(2) - K @ H
            means = means.copy()
            covs = covs.copy()
            means[cols] = means[cols] + np.einsum("kab,kb->ka", K, nu)
            covs[cols] = symmetrize(IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ self._R @ np.swapaxes(K, 1, 2))
        new = ~seen
        if new.any():
            bm, bP, _ = birth_components(x, z[lab_rows[new]], self._R, 0.0)
            ids = np.concatenate([lm.ids, lab_ids[new]])
            order = np.argsort(ids, kind="stable")
            lm = _Landmarks(ids[order], np.concatenate([means, bm])[order], np.concatenate([covs, bP])[order])
        else:
            lm = _Landmarks(lm.ids, means, covs)
        p.pose = x
        p.cov = np.zeros((3, 3))
        p.lm = lm
        return log_inc
