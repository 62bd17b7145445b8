"""PHD-SLAM for N particles: the whole filter step (spec steps a-i), PHD-SLAM 1.0, 2.0b and 3.0 by settings.

Kaltiokallio et al., "A Multihypotheses Importance Density for SLAM in Cluttered Scenarios", IEEE T-RO 40, 2024,
Algorithms 2 and 3; ``../shared/specs/phd-slam-3.md`` for the choices of the reference implementation.

Per particle and step: (a) births from the previous step's unused measurements at the previous pose, pose prediction;
(b-e) the multi-hypothesis importance density and a pose sampled from it with its weight correction (or, for
PHD-SLAM 1.0, a pose sampled from the motion model); (f) the GM-PHD map update at the sampled pose, whose
``sum_j log D_j`` is the measurement term of the particle weight; (g) pruning, merging and active/passive marking.
Then (h) the estimate of the heaviest particle and (i) systematic resampling when the ESS is low.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from agents.phd._numerics import log0
from agents.phd.gmphd import GaussianMixtureMap, map_estimate
from agents.phd.proposal import IPL_MIN_TOLERANCE, importance_density
from agents.phd.kernels import load as load_kernels
from agents.phd.resampling import effective_sample_size, normalize_log_weights, systematic_resample
from slam_gym.models import velocity_motion
from slam_gym.problem import CLUTTER, NEW

__all__ = ["PhdSettings", "PhdSlam", "VARIANTS", "P_DETECT_MODELS"]

P_DETECT_MODELS = ("constant", "linear")  #: the p_D models of :attr:`PhdSettings.p_detect_model`


@dataclass(frozen=True)
class PhdSettings:
    """Settings of :class:`PhdSlam`; the defaults are the paper's synthetic-world values (PHD-SLAM 3.0).

    Use :meth:`variant` for PHD-SLAM 1.0 / 2.0b / 3.0 and ``dataclasses.replace`` for overrides.
    """

    n_particles: int = 1  #: N
    max_hypotheses: int = 50  #: Gamma, data associations from Murty (0: motion-model proposal, PHD-SLAM 1.0)
    hypothesis_ratio: float = 1e-3  #: T_gamma: keep hypotheses while gamma_t / gamma_1 >= this (0: no limit)
    append_all_missed: bool = True  #: append the all-missed (prior) component to the mixture (Gamma = Gamma~ + 1)
    ipl_iterations: int = 5  #: L, IPL iterations per hypothesis
    ipl_tolerance: float = 1e-3  #: epsilon, KL divergence convergence threshold (0: always ipl_iterations)
    ipl_joint_update: bool = False  #: one stacked update per IPL iteration instead of Algorithm 1's sequence (same result)
    control_noise_std: tuple[float, float] = (0.8, math.radians(0.5))  #: sqrt diag Q_u [m/s], [rad/s]
    pose_noise_var: tuple[float, float, float] = (1e-9, 1e-9, 1e-18)  #: diag Q_n [m^2, m^2, rad^2], once per prediction
    measurement_noise_std: tuple[float, float] = (0.8, math.radians(0.3))  #: sqrt diag R [m], [rad]
    p_detect: float = 0.95  #: p_D inside the field of view (0 outside)
    p_detect_model: str = "constant"  #: "constant": p_D = p_detect in view; "linear": p_detect (1 - r / max_range)
    clutter_intensity: float = 5.0 / (0.5 * math.pi * 150.0**2)  #: lambda_c, a per-area density [1/m^2]
    birth_weight: float = 1e-6  #: P_B, weight of a new component
    gate: float = 41.4465  #: squared Mahalanobis gate (strict <)
    prune_weight: float = 1e-6  #: components with weight below this are pruned
    merge_threshold: float = 50.0  #: squared Mahalanobis distance for merging
    map_weight: float = 0.05**2  #: eta_T, a component is in the map estimate when its weight exceeds this
    max_range: float = 150.0  #: field of view [m]
    half_fov: float = math.pi / 2  #: field of view, |bearing| <= half_fov [rad]
    range_buffer: float = 10.0  #: active-component buffer beyond max_range [m]
    angle_buffer: float = math.radians(10.0)  #: active-component buffer beyond half_fov [rad]
    resample_ess_fraction: float = 0.2  #: resample when ESS <= this * N
    resample_ess_threshold: float | None = None  #: resample when ESS <= this (a count); replaces the fraction if given

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"PhdSettings.{name} {why}, got {getattr(self, name)!r}")

        for name in ("n_particles", "max_hypotheses", "ipl_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                bad(name, "must be an integer")
        if self.n_particles < 1:
            bad("n_particles", "must be >= 1")
        if self.max_hypotheses < 0:
            bad("max_hypotheses", "must be >= 0")
        if self.ipl_iterations < 0:
            bad("ipl_iterations", "must be >= 0")
        for name in ("append_all_missed", "ipl_joint_update"):
            if not isinstance(getattr(self, name), bool):
                bad(name, "must be a bool")
        if self.p_detect_model not in P_DETECT_MODELS:
            bad("p_detect_model", f"must be one of {P_DETECT_MODELS}")
        t = self.resample_ess_threshold
        if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not 0.0 <= t < math.inf):
            bad("resample_ess_threshold", "must be None or a finite number >= 0")
        for name, size, strict in (
            ("control_noise_std", 2, True),
            ("pose_noise_var", 3, False),
            ("measurement_noise_std", 2, True),
        ):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (size,) or not np.all(np.isfinite(v)) or np.any(v <= 0 if strict else v < 0):
                bad(name, f"must be {size} finite {'positive' if strict else 'non-negative'} numbers")
        checks = {
            "hypothesis_ratio": 0.0 <= self.hypothesis_ratio <= 1.0,
            "ipl_tolerance": self.ipl_tolerance == 0.0 or self.ipl_tolerance >= IPL_MIN_TOLERANCE,
            "p_detect": 0.0 <= self.p_detect <= 1.0,
            "clutter_intensity": 0.0 < self.clutter_intensity < math.inf,
            "birth_weight": 0.0 < self.birth_weight < math.inf,
            "gate": self.gate > 0.0,
            "prune_weight": 0.0 <= self.prune_weight < math.inf,
            "merge_threshold": self.merge_threshold >= 0.0,
            "map_weight": 0.0 <= self.map_weight < math.inf,
            "max_range": 0.0 < self.max_range < math.inf,
            "half_fov": 0.0 < self.half_fov <= math.pi,
            "range_buffer": 0.0 <= self.range_buffer < math.inf,
            "angle_buffer": 0.0 <= self.angle_buffer <= math.pi,
            "resample_ess_fraction": 0.0 <= self.resample_ess_fraction <= 1.0,
        }
        for name, ok in checks.items():
            if not ok:
                bad(name, "is out of range")

    @classmethod
    def variant(cls, name: str, **overrides) -> PhdSettings:
        """Settings of a named variant (``phd1``, ``phd2b``, ``phd3``) with keyword overrides; unknown keys refused."""
        if name not in VARIANTS:
            raise ValueError(f"unknown PHD-SLAM variant {name!r}; known: {sorted(VARIANTS)}")
        known = {f.name for f in fields(cls)}
        unknown = set(overrides) - known
        if unknown:
            raise ValueError(f"PhdSettings has no field(s) {sorted(unknown)}")
        return replace(cls(), **{**VARIANTS[name], **overrides})

    # Matrices and logs derived from the fields.
    @property
    def Q_u(self) -> np.ndarray:
        return np.diag(np.square(self.control_noise_std))

    @property
    def Q_n(self) -> np.ndarray:
        return np.diag(np.asarray(self.pose_noise_var, dtype=float))

    @property
    def R(self) -> np.ndarray:
        return np.diag(np.square(self.measurement_noise_std))


#: Named variants: PHD-SLAM 1.0 samples from the motion model (Gamma = 0, L = 0); 2.0b uses the best assignment only
#: (Gamma = 1), without the all-missed component that PHD 3.0 appends (``append_all_missed=True`` adds it back).
VARIANTS: dict[str, dict] = {
    "phd1": {"max_hypotheses": 0, "ipl_iterations": 0},
    "phd2b": {"max_hypotheses": 1, "append_all_missed": False},
    "phd3": {},
}


def _log(x: float) -> float:
    return math.log(x) if x > 0 else -math.inf


@dataclass
class _Particle:
    pose: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3); zero after sampling
    gm: GaussianMixtureMap
    birth_z: np.ndarray  # (b, 2) unused measurements of the previous step
    birth_from: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))  # (b,) their indices
    association: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    association_means: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # (n, 2) prior component means
    n_components: int = 0  # mixture components of the last importance density


class PhdSlam:
    """Rao-Blackwellised PHD-SLAM with the multi-hypothesis importance density (PHD-SLAM 3.0), or 1.0 / 2.0b.

    Parameters
    ----------
    settings : :class:`PhdSettings`
    motion : ``predict(pose (3,), control (2,), dt) -> (pose (3,), F_x (3, 3), F_u (3, 2))``, the motion model
        (default: the velocity model of eq. 49, :func:`slam_gym.models.velocity_motion`)

    kernels : ``"auto"`` (default: the compiled kernels where numba imports), ``"numba"`` or ``"numpy"`` (the
        reference), see :mod:`agents.phd.kernels`

    Use ``reset(start_pose, rng)`` then ``step(controls, dts, z)`` once per measurement frame.
    """

    def __init__(self, settings: PhdSettings | None = None, motion=None, kernels: str = "auto"):
        self.settings = PhdSettings() if settings is None else settings
        if not isinstance(self.settings, PhdSettings):
            raise ValueError(f"settings must be a PhdSettings, got {type(self.settings).__name__}")
        if motion is not None and not callable(motion):
            raise ValueError(f"motion must be callable (pose, control, dt) -> (pose, F_x, F_u), got {motion!r}")
        self._motion = velocity_motion if motion is None else motion
        self._k = load_kernels(kernels)
        s = self.settings
        self._R = s.R
        self._Q_u = s.Q_u
        self._Q_n = s.Q_n
        self._log_birth = _log(s.birth_weight)
        self._log_prune = _log(s.prune_weight)
        self._log_map = _log(s.map_weight)
        self._log_ratio = _log(s.hypothesis_ratio) if s.hypothesis_ratio > 0 else None
        self._pd_linear = s.p_detect_model == "linear"
        self._particles: list[_Particle] = []
        self._log_weights = np.empty(0)
        self._rng: np.random.Generator | None = None
        self._next_id = 0
        self._born: list[tuple[np.ndarray, np.ndarray]] = []  # this step's births: (ids, measurement indices)

    # ---------------------------------------------------------------------------------------------------------
    def reset(self, start_pose: np.ndarray, rng: np.random.Generator) -> None:
        """Start all N particles at ``start_pose`` (3,) with zero covariance and an empty map.

        ``rng`` is the filter's only source of randomness (pose sampling, resampling).
        """
        pose = np.asarray(start_pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"start_pose must be 3 finite numbers [x, y, heading], got {start_pose!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self._rng = rng
        self._next_id = 0
        N = self.settings.n_particles
        self._particles = [
            _Particle(pose.copy(), np.zeros((3, 3)), GaussianMixtureMap.empty(), np.empty((0, 2))) for _ in range(N)
        ]
        self._log_weights = np.full(N, -math.log(N))

    @property
    def log_weights(self) -> np.ndarray:
        """(N,) normalised particle log weights."""
        return self._log_weights.copy()

    @property
    def poses(self) -> np.ndarray:
        """(N, 3) particle poses."""
        return np.array([p.pose for p in self._particles]).reshape(-1, 3)

    @property
    def maps(self) -> list[GaussianMixtureMap]:
        """The GM-PHD map of every particle."""
        return [p.gm for p in self._particles]

    # ---------------------------------------------------------------------------------------------------------
    def step(self, controls: np.ndarray, dts: np.ndarray, z: np.ndarray) -> dict:
        """One filter step (spec steps a-i).

        Parameters
        ----------
        controls : (s, 2) odometry [v [m/s], w [rad/s]] since the last frame, applied in order (zero-order hold);
            s = 0 means no motion (the first frame: no propagation)
        dts : (s,) duration of each control [s]
        z : (n, 2) the measurement frame [range m, bearing rad]

        Returns
        -------
        dict with
            ``pose`` (3,) and ``map`` (K, 2), ``map_ids`` (K,): the estimate of the heaviest particle;
            ``association`` (n,) int64: per measurement, in the hypothesis the heaviest particle sampled from, the id
            of the map component it was assigned to, ``NEW`` (-1) when no component gated it (it seeds a birth) or
            ``CLUTTER`` (-2) when it was gated but left unassigned. Without a hypothesis (PHD-SLAM 1.0, or the
            all-missed component drawn) each measurement takes its most probable origin under the PHD update;
            ``best_particle`` int, ``log_weights`` (N,) normalised before resampling, ``ess`` float,
            ``resampled`` bool, ``n_components`` int (mixture size of the heaviest particle's proposal);
            ``association_means`` (n, 2): for each measurement with a component id in ``association``, that
            component's mean in the heaviest particle's predicted map (before this step's update) [m], NaN otherwise;
            ``component_ids`` (J,): ids of every component (active or passive) of the heaviest particle after the
            step; ``born_ids`` (b,), ``born_from`` (b,): the components born in this step in any particle, and the
            index of the previous step's measurement each was born from (component ids are unique across
            particles, so they name the same birth in every descendant).
        """
        if self._rng is None:
            raise ValueError("PhdSlam.step called before reset(start_pose, rng)")
        controls = np.asarray(controls, dtype=float)
        if controls.size == 0:
            controls = np.empty((0, 2))
        if controls.ndim != 2 or controls.shape[1] != 2:
            raise ValueError(f"controls must have shape (s, 2), got {controls.shape}")
        dts = np.asarray(dts, dtype=float).reshape(-1)
        z = np.asarray(z, dtype=float)
        if z.size == 0:
            z = np.empty((0, 2))
        if z.ndim != 2 or z.shape[1] != 2:
            raise ValueError(f"z must have shape (n, 2), got {z.shape}")
        if dts.shape[0] != controls.shape[0]:
            raise ValueError(f"dts must have one entry per control: {controls.shape[0]} controls, {dts.shape[0]} dts")
        for name, a in (("controls", controls), ("dts", dts), ("z", z)):
            if not np.isfinite(a).all():
                raise ValueError(f"{name} must be finite")
        if (dts < 0).any():
            raise ValueError("dts must be non-negative")

        self._born = []
        increments = np.array([self._step_particle(p, controls, dts, z) for p in self._particles])
        lw = self._log_weights + increments
        if lw.size == 1 and math.isfinite(lw[0]):
            w, lw, ess = np.ones(1), np.zeros(1), 1.0  # one particle: normalised weight 1, what the general path gives
        else:
            w = normalize_log_weights(lw)
            lw = log0(w)
            ess = effective_sample_size(lw)
        best = int(lw.argmax())
        bp = self._particles[best]
        m, ids = map_estimate(bp.gm, self._log_map)
        out = {
            "pose": bp.pose.copy(),
            "map": m,
            "map_ids": ids,
            "association": bp.association.copy(),
            "association_means": bp.association_means.copy(),
            "component_ids": bp.gm.ids.copy(),
            "born_ids": np.concatenate([b[0] for b in self._born]) if self._born else np.empty(0, dtype=np.int64),
            "born_from": np.concatenate([b[1] for b in self._born]) if self._born else np.empty(0, dtype=np.int64),
            "best_particle": best,
            "log_weights": lw.copy(),
            "n_components": bp.n_components,
        }
        N = lw.size
        threshold = self.settings.resample_ess_threshold
        resampled = N > 1 and ess <= (self.settings.resample_ess_fraction * N if threshold is None else threshold)
        if resampled:
            idx = systematic_resample(w, self._rng)
            # maps and arrays are never written in place, so copies of the particle record suffice
            self._particles = [replace(self._particles[i]) for i in idx]
            lw = np.full(N, -math.log(N))
        self._log_weights = lw
        out["ess"] = ess
        out["resampled"] = bool(resampled)
        return out

    # ---------------------------------------------------------------------------------------------------------
    def _step_particle(self, p: _Particle, controls: np.ndarray, dts: np.ndarray, z: np.ndarray) -> float:
        """Steps a-g for one particle, in place on its record; returns its log-weight increment."""
        s, k = self.settings, self._k
        # (a) births from last step's unused measurements, placed with the previous pose
        gm = p.gm
        if p.birth_z.shape[0]:
            bm, bP, blw = k.birth_components(p.pose, p.birth_z, self._R, self._log_birth)
            nb = bm.shape[0]
            bids = np.arange(self._next_id, self._next_id + nb, dtype=np.int64)
            births = GaussianMixtureMap.trusted(blw, bm, bP, np.ones(nb, dtype=bool), bids)
            self._next_id += nb
            self._born.append((bids, p.birth_from))
            gm = GaussianMixtureMap.concatenate(gm, births)
        # (a) pose prediction: P += Q_n once, then x = f(x, u), P = F_x P F_x^T + F_u Q_u F_u^T per control
        x_pred, P_pred = k.predict_pose(p.pose, p.cov, controls, dts, self._Q_u, self._Q_n, self._motion)
        prior_ok = controls.shape[0] > 0 and k.is_pd(P_pred)

        act = gm.active.nonzero()[0]
        a_means = gm.means[act]
        log_corr = 0.0
        hyp = None  # (assoc over active components) of the drawn mixture component, None without hypotheses
        p.n_components = 1
        if not prior_ok:
            x = x_pred.copy()  # first frame (or a degenerate prior): no sampling
        elif s.max_hypotheses > 0 and act.size:
            # (b-e) multi-hypothesis importance density, sample, weight correction
            pd_pred = k.detection_probability(x_pred, a_means, s.p_detect, s.max_range, s.half_fov, self._pd_linear)
            dens = importance_density(
                x_pred,
                P_pred,
                a_means,
                gm.covs[act],
                gm.log_weights[act],
                pd_pred,
                z,
                self._R,
                s.clutter_intensity,
                max_hypotheses=s.max_hypotheses,
                min_log_ratio=self._log_ratio,
                iterations=s.ipl_iterations,
                tol=s.ipl_tolerance,
                joint=s.ipl_joint_update,
                gate=s.gate,
                append_all_missed=s.append_all_missed,
                kernels=k,
            )
            x, t, log_corr = k.sample_importance(dens, self._rng)
            p.n_components = dens.mu.shape[0]
            if (dens.assoc[t] >= 0).any():
                hyp = dens.assoc[t]
        else:
            # motion model as the importance density (PHD-SLAM 1.0): prior and proposal cancel in the weight
            x = x_pred + np.linalg.cholesky(P_pred) @ self._rng.standard_normal(3)

        # (f) GM-PHD update at the sampled pose; p_D at each component mean seen from that pose
        pd = k.detection_probability(x, gm.means, s.p_detect, s.max_range, s.half_fov, self._pd_linear)
        up = k.phd_update(gm, x, z, self._R, pd, s.clutter_intensity, s.gate)

        # association of each measurement, in component ids
        n = z.shape[0]
        assoc = np.where(up.unused, NEW, CLUTTER).astype(np.int64)
        assoc_means = np.full((n, 2), np.nan)
        a_ids = gm.ids[act]
        if hyp is not None:
            ii = (hyp >= 0).nonzero()[0]
            assoc[hyp[ii]] = a_ids[ii]
            assoc_means[hyp[ii]] = a_means[ii]
        elif n and act.size:
            best = np.argmax(up.log_assoc, axis=0)
            win = up.log_assoc[best, np.arange(n)] > up.log_clutter
            assoc[win] = a_ids[best[win]]
            assoc_means[win] = a_means[best[win]]
        p.association = assoc
        p.association_means = assoc_means

        # (g) reduction and activity at the new pose
        gm = k.prune_and_merge(up.gm, self._log_prune, s.merge_threshold)
        gm = k.update_activity(gm, x, s.max_range + s.range_buffer, s.half_fov + s.angle_buffer, self._log_map)

        p.pose = x
        p.cov = np.zeros((3, 3))  # after sampling the pose covariance is zero
        p.gm = gm
        p.birth_z = z[up.unused]
        p.birth_from = up.unused.nonzero()[0]
        return log_corr + up.log_likelihood
