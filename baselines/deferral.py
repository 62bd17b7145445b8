"""A two-frame expert built from truth: DEFER where one frame is ambiguous and the next frame settles it.

The env's DEFER decides a measurement with the frames that follow it (at most ``max_deferral``). The one-frame
expert of :mod:`baselines.imitation` (the oracle's codes with the ``ungated_new`` birth rule) never defers, so a
policy imitating it never learns to. This module gives the labels of an expert that waits one frame exactly where a
single frame cannot tell the right decision and two frames can.

Where one frame is ambiguous (at age 0, the frame the measurement was taken in)
------------------------------------------------------------------------------
- **Inside two or more gates** (``n_gated >= 2``). This is where multiple-hypothesis tracking branches: a track-
  oriented MHT forms alternative hypotheses only for measurements that fall in more than one track's gate, and
  decides them (N-scan pruning) once the next N scans have arrived (Reid, "An algorithm for tracking multiple
  targets", IEEE T-AC 24(6), 1979; Blackman, "Multiple hypothesis tracking for multiple target tracking", IEEE AES
  Magazine 19(1), 2004). The multidimensional assignment of Wijesoma, Perera and Adams (IEEE T-RO 22(2), 2006;
  :mod:`agents.mda`, ``/work/shared/papers/mda-wijesoma-2006.md``) does the same over a sliding window: a frame's
  measurements wait N - 1 = 1 frame and are assigned with the next one, where the second frame's returns pick
  between the candidate features (its costs c(t, i, j), eq. 42 / 61).
- **Inside no gate** (``n_gated == 0``): a first return of a new landmark, or clutter, or a moving object. One frame
  cannot tell them apart; the second frame can: a landmark returns again near the same place, clutter does not. This
  is the track-initiation test of MDA's section III-B and eq. 26-28 (a measurement starts a feature when an
  unassociated measurement of the next frame is compatible with a feature initialised from it; in
  :mod:`agents.mda` the ``new_needs_second_frame`` option).
- Optionally (``moving_in_gate``) a moving object's return inside a landmark's gate: it looks like that landmark's
  return in one frame, and the next frame shows that it moved. This one is not visible in one frame without truth
  (a moving object's return in one gate looks like any landmark return), so it is off by default: with it on, a
  learner sees DEFER labels on returns it cannot tell from the ones labelled with a landmark.

The expert defers such a measurement once (at age 0, where the env allows it: ``problem.can_defer``).

How it decides (at age >= 1, and every measurement it does not defer)
--------------------------------------------------------------------
A deferred measurement is decided by truth (:func:`slam_gym.oracle.oracle_decisions`) when the later frame carries
the evidence: for a landmark return, a pending measurement of a later frame from that same landmark (it was seen
again); a false return (clutter or a moving object) is settled by any later frame (it does not return in place). A
landmark return whose landmark was missed in the later frame is decided by the one-frame rule, as is every
measurement the expert does not defer: the oracle's codes with the ``ungated_new`` birth rule (a measurement inside
no gate is NEW, false returns included, as NN and JCBB do).

The expert is an upper bound for a learner on the same observations: the second frame's evidence is read from truth
(which returns share a landmark), and the learner must find it in the observation of the later frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_gym.evaluation import DEFER_KINDS, DEFER_TRUTH_CLASSES, deferral_profile, one_frame_ambiguity
from slam_gym.observation import encode_observation
from slam_gym.oracle import oracle_decisions
from slam_gym.problem import CLUTTER, DEFER, NEW, AssociationProblem

__all__ = ["DeferralRule", "DeferralExpert", "deferral_decisions", "decision_codes", "deferral_codes", "deferral_profile",
           "DEFER_KINDS", "TRUTH_CLASSES"]

#: the kinds of one-frame ambiguity, as :func:`deferral_decisions` reports them (``kind`` codes 1, 2, 3; 0: none);
#: :func:`deferral_profile` (the harness's, :mod:`slam_gym.evaluation`) counts what an agent defers by them and by
#: the truth classes ``TRUTH_CLASSES``
TRUTH_CLASSES = DEFER_TRUTH_CLASSES


@dataclass(frozen=True)
class DeferralRule:
    """Which one-frame ambiguities the expert defers (see the module docstring)."""

    two_gates: bool = True
    no_gate: bool = True
    moving_in_gate: bool = False


def deferral_decisions(problem: AssociationProblem, origin: np.ndarray, landmark_truth: np.ndarray,
                       rule: DeferralRule = DeferralRule()) -> tuple[np.ndarray, np.ndarray]:
    """The two-frame expert's decisions for every pending measurement, and the kind of ambiguity of each.

    Parameters
    ----------
    problem : the association problem
    origin : (n,) truth of each pending measurement (landmark index, or < 0 for false returns)
    landmark_truth : (L,) truth of each map landmark column

    Returns
    -------
    decisions : (n,) int64, landmark ids, NEW, CLUTTER or DEFER
    kind : (n,) int8, 0 where one frame is not ambiguous, else 1 + the index in :data:`DEFER_KINDS` of the first
        ambiguity found (whether or not the measurement is deferred now: at age >= 1 it is decided)
    """
    origin = np.asarray(origin)
    n = problem.n_measurements
    if origin.shape != (n,):
        raise ValueError(f"deferral_decisions: origin must have shape ({n},), got {origin.shape}")
    truth = oracle_decisions(problem, origin, landmark_truth)
    n_gated = np.count_nonzero(problem.gated, axis=1) if problem.n_landmarks else np.zeros(n, dtype=np.int64)
    one_frame = truth.copy()
    one_frame[(n_gated == 0) & (truth == CLUTTER)] = NEW  # the ungated_new birth rule
    kind = one_frame_ambiguity(problem, origin, [k for k in DEFER_KINDS if getattr(rule, k)])
    age = problem.z_age
    out = one_frame
    # decided after waiting: truth where a later frame holds the evidence
    later = age >= 1
    if np.count_nonzero(later):
        real = origin >= 0
        seen_again = real[:, None] & (origin[:, None] == origin[None, :]) & (age[None, :] < age[:, None])
        evidence = later & (kind > 0) & (~real | np.logical_or.reduce(seen_again, axis=1))
        out[evidence] = truth[evidence]
    out[(age == 0) & (kind > 0) & problem.can_defer] = DEFER
    return out, kind


def decision_codes(problem: AssociationProblem, decisions: np.ndarray, max_measurements: int,
                   n_candidates: int) -> np.ndarray:
    """(M,) action codes of problem decisions: the candidate slot of a landmark (CLUTTER where the landmark is not
    among the slot's K candidates), K for NEW, K + 1 for CLUTTER, K + 2 for DEFER; CLUTTER in empty slots."""
    M, K = max_measurements, n_candidates
    _, cand_cols = encode_observation(problem, M, K)
    d = np.asarray(decisions)[:M]
    codes = np.full(M, K + 1, dtype=np.int64)
    codes[: d.shape[0]][d == NEW] = K
    codes[: d.shape[0]][d == DEFER] = K + 2
    rows = np.flatnonzero(d >= 0)
    if rows.size:
        cols = problem.columns(d[rows])
        hit = cand_cols[rows] == cols[:, None]
        found = hit.any(axis=1)
        codes[rows] = np.where(found, hit.argmax(axis=1), K + 1)
    return codes


def deferral_codes(env, rule: DeferralRule = DeferralRule()) -> np.ndarray:
    """(M,) the two-frame expert's action codes for an env's current observation (reads the env's truth through
    ``oracle_view``: training labels only)."""
    base = env.unwrapped
    problem = base.problem
    origin, lm_truth = base.oracle_view()
    decisions, _ = deferral_decisions(problem, origin, lm_truth, rule)
    return decision_codes(problem, decisions, base.M, base.K)


class DeferralExpert:
    """The two-frame expert as an agent (``uses_truth``: the harness hands it truth, as the ``oracle`` agent): the
    upper bound that a policy imitating it can reach, and what deferring exactly there buys over the one-frame
    oracle."""

    name = "deferral-expert"
    uses_truth = True

    def __init__(self, rule: DeferralRule = DeferralRule()):
        self.rule = rule

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, problem: AssociationProblem, truth) -> np.ndarray:
        origin, lm_truth = truth
        return deferral_decisions(problem, origin, lm_truth, self.rule)[0]
