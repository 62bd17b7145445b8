"""The PHD-SLAM family as agents: ``phd1``, ``phd2b``, ``phd3`` and the oracle RBPF (``oracle-rbpf``).

Each agent runs its own filter (:class:`~agents.phd.filter.PhdSlam`, or :class:`~agents.phd.oracle.OracleRbpf`)
on what the env hands every agent -- ``problem.controls``, ``problem.control_dts`` and the current frame's
measurements (``problem.z`` where ``problem.z_frame == problem.frame``) -- and hands its own pose and map to the
evaluation through ``estimate()``. The filter starts at the problem's pose of frame 0 (the known start pose that fixes
the map frame) and draws every random number from a generator seeded by ``reset(seed)``.

Decisions for the env (PHD agents never defer)
----------------------------------------------
The env's back-end keeps its own map; the agent's decisions name its landmarks. Per measurement of the current
frame, in the hypothesis the agent's heaviest particle used (``PhdSlam.step``'s ``association``):

- treated as clutter (inside some component's gate, left unassigned) -> ``CLUTTER``;
- starts a birth (inside no component's gate) -> ``NEW``;
- updates one of the agent's landmarks (a GM-PHD component with prior mean m) -> among the env landmarks gated with
  the measurement (``problem.gated``), the one whose mean is nearest to m, if it lies within ``match_distance`` of m
  (default 10 m: well above the gap between two maps of a few metres' error each, well below the 25.6 m minimum
  spacing of the synthetic world's landmarks); else ``NEW`` (the env's map lacks that landmark).
  Conflicts: no env landmark is named twice in a frame. The (measurement, env landmark) pairs are taken nearest
  first (distance to the measurement's component), a measurement whose candidates are all taken goes on to its next
  nearest, and one with none left becomes ``NEW``.
- a pending measurement of an earlier frame (never produced by these agents, which do not defer) -> ``CLUTTER``.

The oracle RBPF is the one PHD-family agent handed truth (``uses_truth``): its filter associates by the true origin of
each measurement, and its env decisions are those of :func:`slam_gym.oracle.oracle_decisions`.

Settings
--------
Keyword arguments of the agents (``agents.make("phd3", n_particles=10)``): ``settings``, the name of a preset of
:mod:`agents.phd.presets` (``"synthetic"``, the default; ``"victoria-park"``: PHD-SLAM 3.0's Victoria Park
settings; ``"mrclam"``: the MRCLAM camera's), then every field of :class:`~agents.phd.filter.PhdSettings` (they
override the preset; defaults: the paper's synthetic-world values, with the variant's overrides), plus ``resample`` (False: never resample, the paper's Table I), ``match_distance`` [m] and ``env_models``; see
:class:`PhdAgentSettings`. With ``env_models`` (the default) the filter takes what the env declares about its models
from the first problem: the motion model (``problem.motion_model``), R, Q (``control_noise_std``), the clutter
density and the field of view; on ``SlamGym/PhdSynthetic-v0`` these are the paper's values, so nothing changes
there. The sensor must be range-bearing (the GM-PHD code is written for it); another is refused with a ValueError.

Statistics (``stats()``): ``steps``, ``ess_pct`` (mean ESS / N [%]), ``resampled_pct`` (steps that resampled [%]),
``n_components`` (mean mixture size of the heaviest particle's importance density), ``map_size``. Association TPR /
TNR need truth and are computed by the reproduction script, not here (the last step's filter output is
``last_output``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from agents.phd.filter import PhdSettings, PhdSlam
from agents.phd.oracle import OracleRbpf
from agents.phd.presets import SETTINGS_PRESETS, preset
from slam_gym.oracle import oracle_decisions
from slam_gym.models import RangeBearingSensor, VelocityMotion
from slam_gym.problem import CLUTTER, NEW, AssociationProblem

__all__ = [
    "PhdAgentSettings",
    "PhdAgent",
    "Phd1Agent",
    "Phd2bAgent",
    "Phd3Agent",
    "OracleRbpfAgent",
    "env_decisions",
    "filter_settings_for",
    "MATCH_DISTANCE",
]

MATCH_DISTANCE = 10.0  #: default largest distance [m] between an agent's landmark and the env landmark it names


@dataclass(frozen=True)
class PhdAgentSettings:
    """Settings of the PHD-family agents.

    Attributes
    ----------
    filter : the filter's settings (particles, thresholds, noise), defaults the paper's for the variant
    resample : resample when ESS <= ``filter.resample_ess_fraction`` N (True, Table II) or never (False, Table I:
        ``filter.resample_ess_fraction`` is then set to 0)
    match_distance : [m] largest distance between an agent's landmark and the env landmark its measurement is sent to
    env_models : take the motion model, ``measurement_noise_std``, ``control_noise_std``, ``clutter_intensity``,
        ``max_range`` and ``half_fov`` from the env's first problem (they replace the ``filter`` values); False: use
        ``filter`` as given, with the velocity motion model
    """

    filter: PhdSettings = PhdSettings()
    resample: bool = True
    match_distance: float = MATCH_DISTANCE
    env_models: bool = True

    def __post_init__(self):
        if not isinstance(self.filter, PhdSettings):
            raise ValueError(f"PhdAgentSettings.filter must be a PhdSettings, got {type(self.filter).__name__}")
        for name in ("resample", "env_models"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"PhdAgentSettings.{name} must be True or False, got {getattr(self, name)!r}")
        m = self.match_distance
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0.0 <= m < math.inf:
            raise ValueError(f"PhdAgentSettings.match_distance must be a finite number >= 0 [m], got {m!r}")
        f = self.filter
        if not self.resample and (f.resample_ess_fraction != 0.0 or f.resample_ess_threshold is not None):
            object.__setattr__(self, "filter", replace(f, resample_ess_fraction=0.0, resample_ess_threshold=None))

    @classmethod
    def for_variant(cls, variant: str, settings: str | None = None, **overrides) -> PhdAgentSettings:
        """Settings of a variant (``phd1``, ``phd2b``, ``phd3``) from a named preset of :mod:`agents.phd.presets`
        (``settings``; None: the synthetic world's) and keyword overrides of the agent and filter fields (they win
        over the preset).

        Unknown names are refused (ValueError). ``resample=False`` sets ``resample_ess_fraction`` to 0 and
        ``resample_ess_threshold`` to None (giving it with either is refused).
        """
        agent_keys = {f.name for f in fields(cls)} - {"filter"}
        mine = {k: overrides.pop(k) for k in list(overrides) if k in agent_keys}
        if mine.get("resample") is False and {"resample_ess_fraction", "resample_ess_threshold"} & set(overrides):
            raise ValueError("give either resample=False or resample_ess_fraction / resample_ess_threshold, not both")
        if settings is not None and not isinstance(settings, str):
            raise ValueError(f"settings must be a preset name, one of {sorted(SETTINGS_PRESETS)}, got {settings!r}")
        base = preset(settings) if settings is not None else {}
        if mine.get("resample") is False:
            base.pop("resample_ess_threshold", None)
        return cls(filter=PhdSettings.variant(variant, **{**base, **overrides}), **mine)


def env_decisions(
    problem: AssociationProblem,
    rows: np.ndarray,
    association: np.ndarray,
    association_means: np.ndarray,
    match_distance: float = MATCH_DISTANCE,
) -> np.ndarray:
    """Env decisions (n,) from an agent's own association of some of the problem's measurements (module rule).

    Parameters
    ----------
    problem : the env's association problem (n pending measurements, L landmarks)
    rows : (m,) indices of the measurements the agent associated (the current frame's), in the order of
        ``association``
    association : (m,) per measurement the agent's component id (>= 0), ``NEW`` (birth) or ``CLUTTER``
    association_means : (m, 2) the mean of each measurement's component [m] (ignored where association < 0)
    match_distance : [m] largest agent-to-env landmark distance

    Returns
    -------
    (n,) int64: env landmark ids, ``NEW`` or ``CLUTTER``; every landmark id is gated with its measurement and named
    at most once; measurements not in ``rows`` are ``CLUTTER``.
    """
    n = problem.n_measurements
    out = np.full(n, CLUTTER, dtype=np.int64)
    rows = np.asarray(rows, dtype=np.int64)
    association = np.asarray(association, dtype=np.int64)
    out[rows[association == NEW]] = NEW
    upd = np.flatnonzero(association >= 0)
    if upd.size == 0:
        return out
    out[rows[upd]] = NEW  # unless an env landmark matches below
    if problem.n_landmarks == 0:
        return out
    meas = rows[upd]
    m = np.asarray(association_means, dtype=float)[upd]
    dist = np.linalg.norm(problem.landmark_mean[None, :, :] - m[:, None, :], axis=2)  # (u, L)
    ok = problem.gated[meas] & (dist <= match_distance)
    ii, cc = np.nonzero(ok)
    if ii.size == 0:
        return out
    order = np.lexsort((cc, ii, dist[ii, cc]))  # nearest first; ties by measurement, then landmark
    used_i = np.zeros(upd.size, dtype=bool)
    used_c = np.zeros(problem.n_landmarks, dtype=bool)
    for k in order:
        i, c = ii[k], cc[k]
        if not (used_i[i] or used_c[c]):
            used_i[i] = used_c[c] = True
            out[meas[i]] = problem.landmark_ids[c]
    return out


#: floor on the clutter density taken from an env [m^-2] (the filters need lambda_c > 0; a clutter-free env gives 0)
MIN_CLUTTER_DENSITY = 1e-9


def filter_settings_for(problem: AssociationProblem, settings: PhdAgentSettings, who: str):
    """The filter settings and motion model for an env, by the ``env_models`` rule of :class:`PhdAgentSettings`.

    Returns ``(PhdSettings, motion)`` with ``motion(pose, u, dt) -> (pose, F_x, F_u)`` or None (the velocity model).
    Raises ValueError when the env's sensor is not range-bearing, or (``env_models``) R or Q is not diagonal.
    """
    if not isinstance(problem.sensor_model, RangeBearingSensor):
        raise ValueError(f"{who}: the PHD-SLAM filters need a range-bearing sensor; this env has "
                         f"{type(problem.sensor_model).__name__}")
    if not settings.env_models:
        return settings.filter, None
    R, Q = np.asarray(problem.R, dtype=float), np.asarray(problem.Q, dtype=float)
    for name, M in (("R", R), ("Q", Q)):
        if M.shape != (2, 2) or M[0, 1] != 0.0 or M[1, 0] != 0.0:
            raise ValueError(f"{who}: env_models needs a diagonal 2 x 2 problem.{name}, got {M.tolist()}; "
                             "pass env_models=False and the noise settings instead")
    f = replace(
        settings.filter,
        measurement_noise_std=tuple(float(v) for v in np.sqrt(np.diag(R))),
        control_noise_std=tuple(float(v) for v in np.sqrt(np.diag(Q))),
        clutter_intensity=max(float(problem.clutter_density), MIN_CLUTTER_DENSITY),
        max_range=float(problem.sensor.max_range),
        half_fov=float(problem.sensor.half_fov),
    )
    motion = problem.motion_model
    return f, (None if isinstance(motion, VelocityMotion) else motion.predict)


class _FilterAgent:
    """Shared episode plumbing: seeding, the filter's start at frame 0, estimate and statistics."""

    name = "phd"
    variant = "phd3"

    def __init__(self, **settings):
        self.settings = PhdAgentSettings.for_variant(self.variant, **settings)
        self.reset(None)

    def _new_filter(self, settings: PhdSettings, motion):
        return PhdSlam(settings, motion)

    def reset(self, seed: int | None = None) -> None:
        """Seed the agent's generator (its only randomness) and drop the episode; the filter starts at frame 0."""
        self._rng = np.random.default_rng(seed)
        self.filter = None  # built at frame 0, for the env's models
        self._started = False
        self._last: dict | None = None
        self._pose = np.full(3, np.nan)
        self._map = np.empty((0, 2))
        self._steps = 0
        self._ess_frac = 0.0
        self._resampled = 0
        self._components = 0

    @property
    def last_output(self) -> dict | None:
        """The filter's output of the last step (see ``PhdSlam.step``), None before the first."""
        return self._last

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """The agent's own estimate after its last step: pose (3,) and landmarks (k, 2) of the heaviest particle."""
        return self._pose.copy(), self._map.copy()

    def stats(self) -> dict:
        k = max(self._steps, 1)
        return {
            "steps": self._steps,
            "ess_pct": 100.0 * self._ess_frac / k,
            "resampled_pct": 100.0 * self._resampled / k,
            "n_components": self._components / k,
            "map_size": int(self._map.shape[0]),
        }

    def _frame_inputs(self, problem: AssociationProblem):
        if not isinstance(problem, AssociationProblem):
            raise ValueError(f"{self.name}: expected an AssociationProblem, got {type(problem).__name__}")
        if problem.frame == 0 or not self._started:
            self.filter = self._new_filter(*filter_settings_for(problem, self.settings, self.name))
            start = np.asarray(problem.state_mean)[np.asarray(problem.pose_index)]
            self.filter.reset(start, self._rng)
            self._started = True
            controls, dts = np.empty((0, 2)), np.empty(0)  # the first frame: no propagation
        else:
            controls, dts = problem.controls, problem.control_dts
        rows = np.flatnonzero(problem.z_frame == problem.frame)
        return controls, dts, rows

    def _record(self, out: dict) -> None:
        self._last = out
        self._pose = np.asarray(out["pose"], dtype=float).copy()
        self._map = np.asarray(out["map"], dtype=float).reshape(-1, 2).copy()
        self._steps += 1
        self._ess_frac += out["ess"] / out["log_weights"].size
        self._resampled += int(out["resampled"])
        self._components += out.get("n_components", 1)


class PhdAgent(_FilterAgent):
    """A PHD-SLAM filter as an agent (see the module docstring for the decision rule); the variant by subclass."""

    def act(self, problem: AssociationProblem) -> np.ndarray:
        controls, dts, rows = self._frame_inputs(problem)
        out = self.filter.step(controls, dts, problem.z[rows])
        self._record(out)
        return env_decisions(problem, rows, out["association"], out["association_means"], self.settings.match_distance)


class Phd1Agent(PhdAgent):
    """PHD-SLAM 1.0 (Mullane et al. 2011): the motion model as importance density, the GM-PHD map per particle."""

    name = "phd1"
    variant = "phd1"


class Phd2bAgent(PhdAgent):
    """PHD-SLAM 2.0b (Kaltiokallio et al. 2024, Sec. VI): the IPL proposal of the best data association only."""

    name = "phd2b"
    variant = "phd2b"


class Phd3Agent(PhdAgent):
    """PHD-SLAM 3.0 (Kaltiokallio et al., IEEE T-RO 40, 2024): the multi-hypothesis Gaussian-mixture importance
    density over the Gamma best data associations."""

    name = "phd3"
    variant = "phd3"


class OracleRbpfAgent(_FilterAgent):
    """The paper's oracle RBPF: FastSLAM 2.0 with the true associations and the IPL proposal
    (:class:`~agents.phd.oracle.OracleRbpf`). Handed truth by the harness (``uses_truth``); its env decisions are
    those of :func:`slam_gym.oracle.oracle_decisions`. Settings as the PHD agents (only particles, noise, IPL and
    resampling fields matter)."""

    name = "oracle-rbpf"
    variant = "phd3"
    uses_truth = True

    def _new_filter(self, settings: PhdSettings, motion):
        return OracleRbpf(settings, motion)

    def act(self, problem: AssociationProblem, truth=None) -> np.ndarray:
        if truth is None:
            raise ValueError("oracle-rbpf needs truth=(origin, landmark_truth), e.g. env.unwrapped.oracle_view()")
        origin, landmark_truth = (np.asarray(t) for t in truth)
        if origin.shape != (problem.n_measurements,):
            raise ValueError(
                f"oracle-rbpf: truth origin must have shape ({problem.n_measurements},), got {origin.shape}"
            )
        controls, dts, rows = self._frame_inputs(problem)
        out = self.filter.step(controls, dts, problem.z[rows], origin[rows].astype(np.int64))
        self._record(out)
        return oracle_decisions(problem, origin, landmark_truth)
