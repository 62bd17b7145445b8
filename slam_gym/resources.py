"""Up-front memory estimates of a scenario, checked when the :class:`~slam_gym.scenarios.Scenario` is made.

A setting the machine cannot hold (a clutter rate of 1e9, a million observation slots, ten million landmarks, 1e12
frames) is refused with a ValueError before any array or space is built, instead of exhausting the machine part-way
into ``gym.make`` or an episode. Each estimate is a formula over the fields, from the arrays the code allocates, and
is compared with one limit, the scenario field ``memory_limit_gb`` (GB = 1e9 bytes); a refusal names the field, its
value, the estimate and the limit, and says what limit would admit it.

The estimates are of the nominal need: one env, an agent that decides each frame's measurements when they come, and a
map that holds every landmark once. They leave out what depends on the agent (a deferring agent keeps up to
``1 + max_deferral`` frames pending, which multiplies the per-step terms; spurious landmarks grow the map), and for
the recorded data sets the log itself, its own detections and, where it has no landmark truth (Victoria Park,
``n_landmarks=0``), its map.
Per-item sizes are ``tracemalloc`` peaks measured on the numpy path (see each constant), rounded up.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .scenarios import Scenario

__all__ = ["MemoryEstimate", "memory_estimates", "check_memory"]

GB = 1e9  #: bytes in the GB of ``memory_limit_gb``

#: [B] per frame of a simulated episode's fixed path: its true pose (3 float64) and control (2 float64)
PATH_FRAME_BYTES = 40
#: [B] per frame of the simulator's view table, kept for the episode: the frame's two array views and their tuple
#: (measured 306-330 B)
VIEW_FRAME_BYTES = 330
#: [B] per env step, kept until the episode ends: the true and the estimated pose of the env's paths (a (3,) array and
#: a list slot each) and the metrics' pose errors (measured 388-409 B)
STEP_RECORD_BYTES = 410
#: [B] per (frame, landmark) entry of the view table while it is built at reset: dx and dy (16), range and bearing
#: (16), and the temporaries of the bearing, its wrapping and the field-of-view masks (measured 56.0 B)
VIEW_ENTRY_BYTES = 56
#: [B] per measurement of one step: the simulator's frame (uniform draws 16, returns 16, origins 8, permutation 8,
#: the shuffled copies 24, temporaries), the back-end's pending copy (returns 16, frame 8), the problem's pose rows
#: (24), and the env's decision and scoring arrays (measured 172-196 B with no map)
RETURN_BYTES = 200
#: [B] per (pending measurement, map landmark) pair: the association problem's 19 float64 (z_pred 2, innovation 2,
#: S 4, H_pose 6, H_landmark 4, d2 1: 152 B) and its temporaries while built (16 B); a step holds two problems at
#: once, the one just decided (kept for on_step and render) and the next (measured 152 B kept and 168 B built)
PAIR_BYTES = 320
#: [B] per moving object in the world box: position and velocity (32), and each frame its range-bearing from the pose
#: and its random-walk draws (measured 83-87 B)
OBJECT_BYTES = 90
#: joint covariances of d x d float64 held at once during an update: the previous problem's, the current one's, and
#: the two a full update builds, (I - K H) P and its symmetrised sum (measured: 2.00 x 8 d^2 above the two held)
COVARIANCE_COPIES = 4
#: [B] per observation slot: meas (12), meas_mask (1) and the slot's three action codes (3), in the observation held
#: and the one being built, the spaces' bounds and bounded-masks of those, the action space's nvec and start (16)
#: (measured 104 B)
SLOT_BYTES = 104
#: [B] per candidate of a slot: cand_innov (8), cand_S (12), cand_d2 (4), cand_confirmed, cand_mask and the action
#: code (3) and the candidate's landmark column (8), in the observation held and the one being built (70), the
#: spaces' bounds and bounded-masks (72) and the empty-observation template (9) (measured 151.2 B)
CANDIDATE_BYTES = 152


@dataclass(frozen=True)
class MemoryEstimate:
    """One estimate: what it counts, its bytes, the field a refusal names, and how it was counted."""

    field: str  # the Scenario field a refusal names (the one that drives the estimate)
    what: str  # what is counted, e.g. "per step"
    bytes: float
    detail: str  # the formula with the scenario's numbers


def _count(v) -> float:
    """A count as a float; inf beyond float range (an int field may be any Python int)."""
    try:
        return float(v)
    except OverflowError:
        return math.inf


def _driver(scenario: Scenario, names: tuple[str, ...]) -> str:
    """Of fields that multiply into one estimate, the one furthest above its default (the one to name)."""
    defaults = {f.name: f.default for f in dataclasses.fields(scenario)}
    return max(names, key=lambda n: _count(getattr(scenario, n)) / _count(defaults[n]))


def memory_estimates(scenario: Scenario) -> list[MemoryEstimate]:
    """The scenario's memory estimates, in the order :func:`check_memory` checks them.

    - the episode: ``episode_steps x (PATH_FRAME_BYTES + VIEW_FRAME_BYTES + STEP_RECORD_BYTES)`` on a simulated world,
      ``episode_steps x STEP_RECORD_BYTES`` on a recorded one
    - the map: ``COVARIANCE_COPIES x 8 x d^2`` bytes, d = 3 + 2 n_landmarks, the joint covariance had every landmark
      been mapped
    - the simulator's view table (simulated worlds): ``episode_steps x n_landmarks x VIEW_ENTRY_BYTES``
    - one step: ``n x (RETURN_BYTES + n_landmarks x PAIR_BYTES) + objects x OBJECT_BYTES``, n = the expected returns
      of a frame = clutter mean + (n_landmarks + objects) x min(1, footprint area / world-box area) (the mean count in
      view of points uniform in the box is at most this), objects = moving_object_density x world-box area
    - the observation and action spaces: ``max_measurements x (SLOT_BYTES + n_candidates x CANDIDATE_BYTES)``
    """
    sc = scenario
    out = []
    steps, n_lm = _count(sc.episode_steps), _count(sc.n_landmarks)
    simulated = sc.world != "recorded"
    per_frame = (PATH_FRAME_BYTES + VIEW_FRAME_BYTES + STEP_RECORD_BYTES) if simulated else STEP_RECORD_BYTES
    kept = "the true path, the view table's frame entries and the per-step records" if simulated else \
        "the per-step records"
    out.append(MemoryEstimate("episode_steps", "for the episode", steps * per_frame,
                              f"{steps:.3g} frames x {per_frame} B: {kept}"))
    d = 3.0 + 2.0 * n_lm
    out.append(MemoryEstimate("n_landmarks", "for the map", COVARIANCE_COPIES * 8.0 * d * d,
                              f"the joint covariance had every landmark been mapped: d = 3 + 2 x {n_lm:.3g} = {d:.3g} "
                              f"states, 8 B per entry, {COVARIANCE_COPIES} copies during an update"))
    if simulated:
        out.append(MemoryEstimate(_driver(sc, ("episode_steps", "n_landmarks")), "at reset",
                                  steps * n_lm * VIEW_ENTRY_BYTES,
                                  f"the simulator's view table: episode_steps={sc.episode_steps!r} x "
                                  f"n_landmarks={sc.n_landmarks!r} entries x {VIEW_ENTRY_BYTES} B"))
    x0, x1, y0, y1 = sc.world_box
    box = (x1 - x0) * (y1 - y0)
    in_view = min(1.0, sc.footprint_area / box)
    clutter, objects = _count(sc.expected_clutter), _count(sc.moving_object_density) * box
    landmarks, objects_in_view = n_lm * in_view, objects * in_view
    n = clutter + landmarks + objects_in_view
    per_return = RETURN_BYTES + n_lm * PAIR_BYTES
    clutter_field = "clutter_rate" if sc.clutter_rate is not None else "clutter_density"
    shares = {clutter_field: clutter * per_return, "n_landmarks": landmarks * per_return,
              "moving_object_density": objects_in_view * per_return + objects * OBJECT_BYTES}
    out.append(MemoryEstimate(
        max(shares, key=shares.get), "per step", sum(shares.values()),
        f"{n:.3g} returns expected per frame: {clutter:.3g} clutter, {landmarks:.3g} landmarks and "
        f"{objects_in_view:.3g} moving objects in view; {RETURN_BYTES} B each and {PAIR_BYTES} B per pair with a map "
        f"of {n_lm:.3g} landmarks; {objects:.3g} moving objects in the world, {OBJECT_BYTES} B each"))
    m, k = _count(sc.max_measurements), _count(sc.n_candidates)
    out.append(MemoryEstimate(_driver(sc, ("max_measurements", "n_candidates")), "for the observation and action",
                              m * (SLOT_BYTES + k * CANDIDATE_BYTES),
                              f"max_measurements={sc.max_measurements!r} slots x ({SLOT_BYTES} B + "
                              f"n_candidates={sc.n_candidates!r} candidates x {CANDIDATE_BYTES} B)"))
    return out


def _limit_that_admits(nbytes: float) -> str:
    """The estimate in GB rounded up to two significant digits (a memory_limit_gb that admits it)."""
    gb = nbytes / GB
    step = 10.0 ** (math.floor(math.log10(gb)) - 1)
    limit = math.ceil(gb / step) * step
    limit = float(f"{limit:.2g}")
    if limit * GB < nbytes:  # (rounding the decimal back down)
        limit += step
    return f"{limit:g}"


def check_memory(scenario: Scenario) -> None:
    """ValueError for the first of :func:`memory_estimates` over ``scenario.memory_limit_gb``."""
    limit = scenario.memory_limit_gb
    for e in memory_estimates(scenario):
        if e.bytes <= limit * GB:
            continue
        allow = (f"pass memory_limit_gb={_limit_that_admits(e.bytes)} to allow it" if math.isfinite(e.bytes)
                 else "no memory_limit_gb allows it")
        raise ValueError(f"Scenario.{e.field}={getattr(scenario, e.field)!r}: about {e.bytes / GB:.3g} GB {e.what} "
                         f"({e.detail}), over memory_limit_gb={limit!r}; {allow}")
