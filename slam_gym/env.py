"""The Gymnasium environment: SLAM data association as a decision problem.

The observation's space and encoder live in :mod:`slam_gym.observation`, the truth oracle in :mod:`slam_gym.oracle`;
``encode_observation`` and ``oracle_decisions`` are importable from here as well.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .backend import backend_from_scenario
from .kernels import load as load_kernels
from .kernels import reference as kernels_reference
from .metrics import EpisodeMetrics
from .observation import encode_observation, observation_space
from .oracle import oracle_decisions
from .problem import CLUTTER, DEFER, NEW, AssociationProblem, Decisions
from .scenarios import Scenario, get_preset
from .sources import ORIGIN_CLUTTER, SimulatedSource

__all__ = ["SlamGymEnv", "oracle_decisions", "encode_observation", "check_render_mode", "check_gospa_c",
           "check_false_return_rate", "GOSPA_C"]

GOSPA_C = 20.0  #: [m] the final-map GOSPA cut-off of an env that is not given one (``gospa_c``)

_RESET_OPTIONS = ("landmarks",)
_NO_ORIGIN = np.zeros(0, dtype=np.int64)
_NO_ORIGIN.flags.writeable = False


def check_render_mode(mode) -> None:
    """Refuse a render mode the slam-gym envs cannot honour here, naming the supported ones.

    Call it before ``gym.make``: gymnasium meets ``"human"`` (which the envs do not draw themselves) by wrapping
    the env in its ``HumanRendering``, whose failure without pygame says only that pygame is missing.

    Parameters
    ----------
    mode : the ``render_mode`` given to ``gym.make``. Supported: None, ``"rgb_array"`` (the env draws the frame),
        ``"rgb_array_list"`` (gymnasium's ``RenderCollection`` over it) and ``"human"`` where pygame is installed
        (gymnasium's ``HumanRendering`` shows the frames in a window).

    Raises
    ------
    ValueError
        for any other mode, and for ``"human"`` without pygame; the message lists the supported modes.
    """
    import importlib.util

    human = importlib.util.find_spec("pygame") is not None
    supported = [None, "rgb_array", "rgb_array_list"] + (["human"] if human else [])
    if mode is None or (isinstance(mode, str) and mode in supported):
        return
    listed = ", ".join(repr(m) for m in supported)
    if mode == "human":
        raise ValueError(f"render_mode 'human' needs pygame, which is not installed (pip install pygame); "
                         f"supported here: {listed}")
    raise ValueError(f"unknown render_mode {mode!r}; supported here: {listed}"
                     + ("" if human else " (and 'human' where pygame is installed)"))


def _number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def check_gospa_c(gospa_c) -> float:
    """The ``gospa_c`` keyword: None (:data:`GOSPA_C`) or a finite number > 0 [m]; ValueError otherwise."""
    if gospa_c is None:
        return GOSPA_C
    if not (_number(gospa_c) and np.isfinite(gospa_c) and gospa_c > 0):
        raise ValueError(f"gospa_c must be a finite number > 0 [m], got {gospa_c!r}")
    return float(gospa_c)


def check_false_return_rate(rate) -> float | None:
    """The ``false_return_rate`` keyword: None or a finite number >= 0 [per frame]; ValueError otherwise."""
    if rate is None:
        return None
    if not (_number(rate) and np.isfinite(rate) and rate >= 0):
        raise ValueError(f"false_return_rate must be None or a finite number >= 0 (false returns per frame), "
                         f"got {rate!r}")
    return float(rate)


def _validated_columns(problem: AssociationProblem, decisions):
    """``problem.validate(decisions)`` (a fresh int64 array), the rows that name landmarks and their columns."""
    d = problem.validate(decisions)
    lm = (d >= 0).nonzero()[0]
    return d, lm, problem.columns(d[lm])


class SlamGymEnv(gym.Env):
    """SLAM data association as a sequential decision problem.

    Description
    -----------
    A robot drives a fixed path through a world of point landmarks; each step its range-bearing sensor returns a
    frame of measurements of unknown origin (landmarks, clutter, moving objects). For every pending measurement (this
    frame's and the ones deferred from earlier frames) the agent decides: one of the measurement's gated candidate
    landmarks, NEW (start a tentative landmark), CLUTTER (discard) or DEFER (decide with the next frame, at most
    ``max_deferral`` frames). An EKF-SLAM back-end (:class:`~slam_gym.backend.EkfSlamBackend`) applies the decisions,
    and the env scores them against ground truth. The scenario (world, path, noise, sensor) is a
    :class:`~slam_gym.scenarios.Scenario`; every field is a keyword argument of ``gym.make``.

    Classical agents read the full association problem (``env.unwrapped.problem``, an
    :class:`~slam_gym.problem.AssociationProblem`: all pairs, the joint covariance, the models) and may step with a
    :class:`~slam_gym.problem.Decisions` (landmark ids, NEW, CLUTTER, DEFER per pending measurement) instead of the
    action array. Neither the problem nor the observation holds ground truth.

    Observation Space
    -----------------
    ``Dict`` of fixed-shape arrays, M = ``max_measurements`` slots (pending measurements in the problem's order) and
    K = ``n_candidates`` candidates per slot (the K gated landmarks of smallest Mahalanobis distance, nearest first):

    - ``meas`` (M, 3) float32: range [m], bearing [rad], age [frames]; ``meas_mask`` (M,) int8: slot in use
    - ``cand_innov`` (M, K, 2): innovation [m, rad]; ``cand_S`` (M, K, 3): innovation covariance S11, S12, S22;
      ``cand_d2`` (M, K): squared Mahalanobis distance; ``cand_confirmed`` (M, K) int8; ``cand_mask`` (M, K) int8
    - ``action_mask`` (M, K + 3) int8: the allowed codes of each slot (as ``action_masks()``)
    - ``pose_std`` (3,): standard deviations of the pose estimate; ``map_size`` (2,): confirmed, tentative landmarks
    Its size does not depend on the map size.

    Action Space
    ------------
    ``MultiDiscrete([K + 3] * M)``: per slot, code c < K picks candidate c, K is NEW, K + 1 CLUTTER, K + 2 DEFER.
    Codes of empty slots are ignored. ``action_masks()`` (flat, length M (K + 3), the sb3-contrib convention) marks the
    allowed codes. In-space but contradictory decisions are resolved by these rules, each counted in ``info``:
    an empty candidate slot -> CLUTTER (``invalid``); DEFER at the deferral limit or on the episode's last frame
    (no frame follows to decide it in, so every measurement is decided and scored) -> CLUTTER (``forced``); one
    landmark chosen by several measurements of one frame -> the one of smallest d2 keeps it, the others -> CLUTTER
    (``conflicts``); with ``Decisions``, a landmark outside the measurement's gate -> CLUTTER (``gated_out``);
    pending measurements beyond the M slots -> CLUTTER (``overflow``). An action outside the space (shape, dtype,
    range) or a malformed ``Decisions`` raises ValueError and changes nothing. Should a step fail after its input
    was accepted (a numerical failure in the filter), the episode is not continued: later steps raise until
    ``reset()``.

    Rewards
    -------
    Per decided measurement, scored against truth when the decision is made: +1 correct (the right landmark; NEW for
    a landmark the map lacks; CLUTTER for a false return), -0.5 for NEW on a false return (a spurious tentative
    landmark), -1 for any other error; each DEFER costs ``defer_cost`` (0.1). The step reward is the sum.

    Episode End
    -----------
    ``terminated`` after the scenario's last frame (``episode_steps`` steps); never truncated by the env itself.

    Arguments
    ---------
    ``scenario``: a preset name or a Scenario; ``render_mode``: None or "rgb_array"; ``expose_truth``: add truth to
    ``info`` (``origin`` of the pending measurements, ``truth_action``: the oracle's codes for the new observation,
    ``correct`` of the decisions made) for training and evaluation only; ``data_dir``: data directory (default
    ``SLAM_GYM_DATA``); ``kernels``: ``"auto"`` (the default: the compiled kernels where numba imports, else the
    numpy reference with a warning), ``"numba"`` or ``"numpy"`` (the readable reference the kernels are tested
    against; :mod:`slam_gym.kernels`: the same episodes to rounding); any Scenario field as a keyword
    (unknown names raise ValueError). A setting whose memory estimate (:mod:`slam_gym.resources`) is over
    ``memory_limit_gb`` (0.5 GB unless given) is refused before anything is built, by a ValueError that names the
    field and the limit that would admit it.
    ``reset(options={"landmarks": (L, 2) array})`` places the landmarks of a hand-built world.

    The filter's model facts, on every env (simulated or recorded):

    - ``false_return_rate``: the expected false returns per frame that the problem states (``problem.clutter_rate``,
      and ``clutter_density`` = rate / footprint area [m^-2]). Default: the scenario's clutter mean
      (``clutter_rate``, or ``clutter_density`` x footprint area) plus the data's own false returns where a recorded
      source knows them (``source.recorded_false_rate``). The generator does not change: on a simulated world a
      different value is a filter that assumes the wrong clutter.
    - the p_D model: the Scenario fields ``p_detect`` and ``p_detect_model`` (``"constant"``: p_detect in view;
      ``"linear"``: p_detect (1 - r / max_range)), which the simulator also draws with; or ``p_detect_fn``, a
      callable from the (n,) predicted ranges [m] to (n,) detection probabilities, for the filter only (a recorded
      sensor whose p_D is neither).
    - ``gospa_c``: the cut-off [m] of the final-map GOSPA (``gospa`` and ``gospa_observed``; default
      :data:`GOSPA_C`, 20 m).

    ``source``: instead of the simulator, any object with the source interface of
    :class:`~slam_gym.sources.SimulatedSource` (``reset(rng, landmarks=None) -> Frame``, ``next() -> Frame | None``,
    ``motion_model``, ``sensor_model``, ``initial_pose``, ``landmarks``, ``n_frames``), e.g. a
    :class:`~slam_gym.recorded.RecordedSource`; the scenario is then the filter's model (noise, gate, sensor) and the
    source's clutter. The episode is ``episode_steps`` frames of the source: a source with ``for_scenario`` (a
    recorded one) is cut to that many, or refused with a ValueError where it has fewer; another source must have
    exactly that many. :class:`~slam_gym.recorded.RecordedLogEnv` does all this for a
    :class:`~slam_gym.recorded.RecordedLog`.

    Version History
    ---------------
    v0: first release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str | Scenario = "MdaCircle", render_mode: str | None = None,
                 expose_truth: bool = False, data_dir=None, source=None, kernels: str = "auto",
                 gospa_c: float | None = None, false_return_rate: float | None = None, p_detect_fn=None,
                 **overrides):
        self.kernels = kernels
        self._kern = load_kernels(kernels)  # first: a bad value or a missing numba fails before any work
        self.gospa_c = check_gospa_c(gospa_c)
        false_return_rate = check_false_return_rate(false_return_rate)
        if p_detect_fn is not None and not callable(p_detect_fn):
            raise ValueError(f"p_detect_fn must be a callable of the predicted ranges [m] (or None), "
                             f"got {p_detect_fn!r}")
        sc = scenario if isinstance(scenario, Scenario) else get_preset(scenario)
        self.scenario = sc.replace(**overrides) if overrides else sc
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.expose_truth = bool(expose_truth)
        if source is None:
            self.source = _make_source(self.scenario, data_dir, self._kern)
        else:
            self.source = _fit_source(source, self.scenario)
        own_rate = float(getattr(self.source, "recorded_false_rate", 0.0))
        if false_return_rate is None and own_rate:  # the data's own false returns add to the clutter
            false_return_rate = self.scenario.expected_clutter + own_rate
        sc = self.scenario
        M, K = sc.max_measurements, sc.n_candidates
        self.M, self.K = M, K
        self.observation_space = observation_space(M, K, sc.max_deferral)
        self.action_space = spaces.MultiDiscrete(np.full(M, K + 3, dtype=np.int64))
        self.backend = backend_from_scenario(sc, self.source.motion_model, self.source.sensor_model,
                                             kernels=self._kern, p_detect=p_detect_fn,
                                             false_return_rate=false_return_rate)
        self.sensor = self.backend.sensor
        self._episode_started = False
        self._broken = None  # why an earlier step() failed part-way (the episode then needs a reset)
        self._tables = None

    # ---- gym API -------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options is not None:
            if not isinstance(options, dict):
                raise ValueError(f"reset options must be a dict, got {type(options).__name__}")
            unknown = sorted(set(options) - set(_RESET_OPTIONS))
            if unknown:
                raise ValueError(f"unknown reset option(s) {unknown}; valid: {list(_RESET_OPTIONS)}")
        landmarks = None
        if options and options.get("landmarks") is not None:
            landmarks = np.array(options["landmarks"], dtype=float)  # a copy: the caller's array stays the caller's
            if landmarks.ndim != 2 or landmarks.shape[1] != 2 or not np.all(np.isfinite(landmarks)):
                raise ValueError(f"reset option 'landmarks' must be a finite (L, 2) array, got shape {landmarks.shape}")
        super().reset(seed=seed)
        frame = self.source.reset(self.np_random, landmarks=landmarks)
        self.backend.reset(self.source.initial_pose, frame=frame.index, time=frame.time, z=frame.z,
                           last=frame.index >= self.source.n_frames - 1)
        self._frame = frame
        self._origin = frame.origin.copy()
        self._truth_of_id = np.zeros(0, dtype=np.int64)  # truth of each back-end landmark id (its first return)
        self._observed = set(int(t) for t in frame.origin if t >= 0)
        self.metrics = EpisodeMetrics()
        self.counts = dict(conflicts=0, invalid=0, forced=0, gated_out=0, overflow=0, deferred=0)
        self.true_path = [frame.true_pose.copy()]
        self.est_path = []
        self._terminated = False
        self._broken = None
        self._episode_started = True
        self._last_decided = None
        self._tables = None
        return self._observe(), self._info()

    def step(self, action):
        if not self._episode_started:
            raise RuntimeError("call reset() before step()")
        if self._broken is not None:
            raise RuntimeError(f"an earlier step() failed part-way ({self._broken}), so the episode's state is not "
                               "consistent any more; call reset()")
        if self._terminated:
            raise RuntimeError("the episode has terminated; call reset()")
        problem = self.problem
        decisions, counts = self._resolve(problem, action)  # raises before any change on malformed input
        try:
            return self._commit(problem, decisions, counts)
        except BaseException as exc:
            # past validation the step changes the metrics, the back-end and the source in turn: a failure there
            # (a numerical one in the filter, a broken source) leaves a half-made step, which is never continued
            self._broken = f"{type(exc).__name__}: {exc}"
            raise

    def _commit(self, problem: AssociationProblem, decisions: np.ndarray, counts: dict):
        """The part of :meth:`step` after validation: score, apply, advance, observe."""
        deferred = decisions == DEFER
        n_deferred = int(np.count_nonzero(deferred))
        reward, correct = self._score(problem, decisions, n_deferred)
        for k, v in counts.items():
            self.counts[k] += v
        self.counts["deferred"] += n_deferred
        origin = self._origin
        result = self.backend.apply(decisions)
        created = result["created"]
        if created.size:
            grow = int(created.max()) + 1 - self._truth_of_id.size
            if grow > 0:
                self._truth_of_id = np.concatenate([self._truth_of_id, np.full(grow, ORIGIN_CLUTTER, np.int64)])
            self._truth_of_id[created] = origin[result["new_rows"]]
        self._origin = origin[deferred] if n_deferred else _NO_ORIGIN
        pose = self.backend.pose
        self.metrics.add_pose(self._frame.true_pose, pose, self.backend.P[:3, :3])
        self.est_path.append(pose)
        self._last_decided = (problem, decisions, origin, correct)
        frame = self.source.next()
        if frame is None:
            self._terminated = True
        else:
            self.backend.next_frame(frame.index, frame.time, frame.controls, frame.control_dts, frame.z,
                                    last=frame.index >= self.source.n_frames - 1)
            self._origin = np.concatenate([self._origin, frame.origin]) if self._origin.size else frame.origin
            self._observed.update(frame.origin[frame.origin >= 0].tolist())
            self._frame = frame
            self.true_path.append(frame.true_pose.copy())
        obs = self._observe()  # before the info: truth_action refers to this observation's candidates
        info = self._info(step_counts=counts, correct=correct)
        return obs, float(reward), self._terminated, False, info

    # ---- agent-visible accessors ------------------------------------------------------------------------------
    @property
    def problem(self) -> AssociationProblem:
        """The current association problem (no ground truth)."""
        return self.backend.problem()

    def action_masks(self) -> np.ndarray:
        """(M (K + 3),) bool: allowed codes per slot, flattened slot by slot (the sb3-contrib MaskablePPO form)."""
        return self._obs["action_mask"].astype(bool).reshape(-1)

    def encode(self, decisions) -> np.ndarray:
        """Action codes for problem decisions (landmark ids must be among the slot's candidates)."""
        d, rows, cols = _validated_columns(self.problem, decisions)  # problem.validate's checks and errors
        return self._codes_for(d, strict=True, rows=rows, cols=cols)

    # ---- harness-only accessors (truth) ------------------------------------------------------------------------
    def oracle_view(self) -> tuple[np.ndarray, np.ndarray]:
        """Truth for the oracle agent and for training labels: origin (n,) of each pending measurement and the truth
        (L,) of each map landmark column. Not agent-visible: only the ``oracle`` agent is handed this."""
        p = self.problem
        lm_truth = self._truth_of_id[p.landmark_ids]
        return self._origin.copy(), lm_truth

    def true_pose(self) -> np.ndarray:
        """(3,) true pose of the current frame (NaN where the source has none). Harness only."""
        return self._frame.true_pose.copy()

    def map_truth(self) -> np.ndarray | None:
        """(m, 2) true landmarks the final map is scored against (GOSPA), or None without map truth. Harness only.

        ``gospa_truth="observed"``: the landmarks detected at least once in the episode; ``"all"``: every landmark.
        """
        lm = self.source.landmarks
        if lm is None:
            return None
        if self.scenario.gospa_truth == "observed":
            return self.observed_truth()
        return lm

    def observed_truth(self) -> np.ndarray | None:
        """(o, 2) the true landmarks detected at least once in the episode so far (``gospa_observed``), or None
        without map truth. Harness only."""
        lm = self.source.landmarks
        if lm is None:
            return None
        return lm[sorted(t for t in self._observed if t < lm.shape[0])]

    def episode_metrics(self) -> dict:
        """The metric columns of the episode so far (truth-based; for the evaluation harness)."""
        truth = self.map_truth()
        est = self.backend.landmark_means[self.backend.lm_confirmed]
        out = self.metrics.result(truth, est if truth is not None else None, gospa_c=self.gospa_c,
                                  observed_landmarks=self.observed_truth())
        out.update({f"n_{k}": v for k, v in self.counts.items()})
        return out

    # ---- internals -------------------------------------------------------------------------------------------
    def _observe(self):
        self._obs, self._cand_cols = encode_observation(self.problem, self.M, self.K, self._kern)
        return self._obs

    def _info(self, step_counts=None, correct=None) -> dict:
        b = self.backend
        info: dict[str, Any] = {
            "frame": int(b.frame),
            "n_pending": int(b.n_pending),
            "n_landmarks": int(b.lm_ids.shape[0]),
            "n_confirmed": int(np.count_nonzero(b.lm_confirmed)),
        }
        info.update(step_counts or dict(conflicts=0, invalid=0, forced=0, gated_out=0, overflow=0))
        if self.expose_truth:
            origin, lm_truth = self.oracle_view()
            info["origin"] = origin
            oracle = oracle_decisions(self.problem, origin, lm_truth)
            info["truth_action"] = self._codes_for(oracle)
            info["correct"] = correct if correct is not None else np.zeros(0, dtype=bool)
        if self._terminated:
            info["episode_metrics"] = self.episode_metrics() if self.expose_truth else None
        return info

    def _codes_for(self, decisions: np.ndarray, strict: bool = False, rows=None, cols=None) -> np.ndarray:
        """Action codes of valid decisions; a landmark outside its slot's candidates raises (``strict``) or gets
        CLUTTER. Pending measurements beyond the M slots have no code. ``rows``, ``cols``: the rows that name
        landmarks and their columns, when the caller has them."""
        K, M = self.K, self.M
        act = np.empty(M, dtype=np.int64)
        act.fill(K + 1)
        d = decisions[:M]
        act[: d.shape[0]] = K - 1 - d  # NEW (-1) -> K, CLUTTER (-2) -> K + 1, DEFER (-3) -> K + 2
        if rows is None:
            rows = (d >= 0).nonzero()[0]
            cols = self.problem.columns(d[rows]) if rows.size else rows
        elif rows.size and rows[-1] >= M:  # (rows are increasing) beyond the slots: no code
            inside = rows < M
            rows, cols = rows[inside], cols[inside]
        if rows.size:
            hit = self._cand_cols[rows] == cols[:, None]  # (r, K)
            found = hit.any(axis=1)
            if strict and np.count_nonzero(found) != found.size:
                i = int(rows[~found][0])
                raise ValueError(f"landmark {d[i]} is not among the {K} candidates of measurement {i}")
            act[rows] = np.where(found, hit.argmax(axis=1), K + 1)
        return act

    def _resolve(self, problem: AssociationProblem, action):
        """Turn an action (codes or Decisions) into consistent decisions; count what the rules changed."""
        counts = dict(conflicts=0, invalid=0, forced=0, gated_out=0, overflow=0)
        n = problem.n_measurements
        K = self.K
        if isinstance(action, Decisions):
            d, lm, cols = _validated_columns(problem, action)  # d: a fresh int64 array
            out = ~(problem.d2[lm, cols] <= problem.gate)  # outside the gate (NaN included)
            counts["gated_out"] = int(np.count_nonzero(out))
            d[lm[out]] = CLUTTER
            counts["forced"] = kernels_reference.deferral_limit(d, problem.can_defer, CLUTTER, DEFER)
            counts["conflicts"] = kernels_reference.one_landmark_per_frame(d, lm[~out], cols[~out], problem.z_frame,
                                                                           problem.d2, CLUTTER)
        else:
            a = np.asarray(action)
            if a.shape != (self.M,):
                raise ValueError(f"action must have shape ({self.M},) (one code per measurement slot), got {a.shape}")
            if a.dtype.kind not in "iu":
                raise ValueError(f"action must be integer codes, got dtype {a.dtype}")
            bad = (a < 0) | (a >= K + 3)
            if np.count_nonzero(bad):
                bad = bad.nonzero()[0]
                raise ValueError(f"action codes must be in [0, {K + 3}); slots {bad.tolist()} hold {a[bad].tolist()}")
            m = min(n, self.M)
            counts["overflow"] = n - m
            d, c = self._kern.resolve_codes(a[:m].astype(np.int64), n, self._cand_cols, problem.landmark_ids,
                                            problem.can_defer, problem.z_frame, problem.d2, NEW, CLUTTER, DEFER)
            counts["invalid"], counts["forced"], counts["conflicts"] = c.tolist()
        return d, counts

    def _score(self, problem: AssociationProblem, d: np.ndarray, n_defer: int | None = None):
        """Reward and per-decision correctness against truth; metrics updated for the decided measurements."""
        origin = self._origin
        if n_defer is None:
            n_defer = int(np.count_nonzero(d == DEFER))
        table, truth_pad = self._truth_tables(int(origin.max()) if origin.size else -1)
        correct, c = self._kern.score(origin, d, table, truth_pad, DEFER, NEW)
        n_landmark, n_lm_correct, n_correct, n_spurious, n_mapped, n_mapped_missed, n_mapped_wrong = c.tolist()
        k = correct.shape[0]
        self.metrics.add_counts(n_landmark, n_lm_correct, k - n_landmark, n_correct - n_lm_correct + n_spurious,
                                n_mapped, n_mapped_missed)
        # +1 correct, -0.5 NEW on a false return (never correct), -1 otherwise: sums of halves, exact in any order
        r = float(n_correct - 0.5 * n_spurious - (k - n_correct - n_spurious))
        reward = r - self.scenario.defer_cost * float(n_defer)
        self.metrics.add_wrong(n_mapped_wrong)  # the missed mapped returns associated with another landmark
        return reward, correct

    def _truth_tables(self, t_max: int):
        """(bool table over truth indices: a live map landmark started from it, with a False entry at the end;
        the truth of each landmark id followed by two ORIGIN_CLUTTER entries), cached while the map is unchanged
        (the back-end replaces ``lm_ids`` whenever landmarks are created or deleted)."""
        ids = self.backend.lm_ids
        cache = self._tables
        if cache is None or cache[0] is not ids or t_max + 1 >= cache[1].shape[0]:
            alive = self._truth_of_id[ids]
            # at least one entry past the last truth index, and the False one at the end (-1): moving-object (-2) and
            # clutter returns look up that one
            size = max(int(alive.max()) if alive.size else -1, t_max, -1) + 2
            table = np.zeros(size, dtype=bool)
            table[alive[alive >= 0]] = True
            truth_pad = np.concatenate([self._truth_of_id, np.full(2, ORIGIN_CLUTTER, dtype=np.int64)])
            cache = self._tables = (ids, table, truth_pad)
        return cache[1], cache[2]

    # ---- rendering ---------------------------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_frame

        return render_frame(self)

    def close(self):
        super().close()


def _fit_source(source, scenario: Scenario):
    """A given source for an episode of ``scenario``: its own ``for_scenario(scenario)`` where it has one (a recorded
    source: cut to ``episode_steps`` frames, or a ValueError where it has fewer), else the source itself, whose
    length must be ``episode_steps``."""
    fit = getattr(source, "for_scenario", None)
    if callable(fit):
        return fit(scenario)
    n = getattr(source, "n_frames", None)
    if n is not None and int(n) != scenario.episode_steps:
        raise ValueError(f"Scenario.episode_steps={scenario.episode_steps} but the source has {n} frames and cannot "
                         f"be cut (it has no for_scenario): pass episode_steps={n}")
    return source


def _make_source(scenario: Scenario, data_dir=None, kernels=None):
    if scenario.world == "phd_synthetic":
        from .datasets import load_phd_synthetic

        world = load_phd_synthetic(data_dir)
        return SimulatedSource(scenario, world_landmarks=world.landmarks, world_controls=world.controls,
                               kernels=kernels)
    return SimulatedSource(scenario, kernels=kernels)
