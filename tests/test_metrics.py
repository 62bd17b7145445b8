"""Metrics against hand-computed values."""

import numpy as np
import pytest

from slam_gym.metrics import EpisodeMetrics, gospa, nees, nees_band


def test_gospa_hand_computed():
    X = np.array([[0.0, 0.0], [10.0, 0.0]])
    Y = np.array([[3.0, 4.0]])  # 5 m from the first truth
    # p = 2, c = 20, alpha = 2: 5^2 + 20^2 / 2 * 1 missed = 25 + 200 = 225 -> 15
    out = gospa(X, Y, c=20, p=2, alpha=2)
    assert out["gospa"] == pytest.approx(15.0)
    assert out["localisation"] == pytest.approx(25.0) and out["missed"] == pytest.approx(200.0) and out["false"] == 0
    # a pair beyond the cut-off counts as one missed and one false: sqrt(c^2/2 * 2)
    assert gospa([[0, 0]], [[100, 0]], c=20)["gospa"] == pytest.approx(20.0)
    assert gospa([[0, 0]], [[100, 0]], c=20)["localisation"] == 0.0
    assert gospa(np.zeros((0, 2)), np.zeros((0, 2)))["gospa"] == 0.0
    assert gospa(np.zeros((0, 2)), [[1, 1], [2, 2]], c=10)["gospa"] == pytest.approx(np.sqrt(100.0))
    # p = 1, alpha = 1: |3 - 0| + ... optimal assignment swaps the obvious pairing
    X = np.array([[0.0, 0.0], [1.0, 0.0]])
    Y = np.array([[1.1, 0.0], [0.1, 0.0]])
    assert gospa(X, Y, c=5, p=1, alpha=1)["gospa"] == pytest.approx(0.2)


def test_gospa_rejects_bad_parameters():
    with pytest.raises(ValueError, match="alpha"):
        gospa([[0, 0]], [[0, 0]], alpha=3)
    with pytest.raises(ValueError, match="c must"):
        gospa([[0, 0]], [[0, 0]], c=0)


def test_nees_and_band():
    P = np.diag([4.0, 1.0, 0.25])
    assert nees(np.array([2.0, 1.0, 0.5]), P) == pytest.approx(3.0)
    assert np.isnan(nees(np.ones(3), np.zeros((3, 3))))
    lo, hi = nees_band(3, 1)
    assert lo == pytest.approx(0.2158, abs=1e-3) and hi == pytest.approx(9.348, abs=1e-3)


def test_confusion_counts():
    m = EpisodeMetrics()
    # landmark returns: 3 mapped (2 correct), 1 unmapped decided NEW (correct); false returns: 2, one associated
    m.add_decisions(is_landmark=[1, 1, 1, 1, 0, 0], correct=[1, 1, 0, 1, 1, 0], mapped=[1, 1, 1, 0, 0, 0],
                    associated=[1, 1, 1, 0, 0, 1])
    m.add_pose([0, 0, 0], [3, 4, 0.1], np.eye(3))
    m.add_pose([0, 0, np.nan], [0, 0, 0], np.eye(3))  # position-only truth
    m.add_pose([np.nan, np.nan, np.nan], [9, 9, 9], np.eye(3))  # no truth: skipped
    r = m.result([[0, 0]], [[0, 3]], gospa_c=20)
    assert r["assoc_tpr"] == pytest.approx(3 / 4)
    assert r["assoc_tnr"] == pytest.approx(1 / 2)
    assert r["missed_assoc_pct"] == pytest.approx(100 / 3)
    assert r["pos_rmse"] == pytest.approx(np.sqrt(25 / 2))
    assert r["heading_rmse"] == pytest.approx(0.1)
    assert r["gospa"] == pytest.approx(3.0)
    assert r["nees"] == pytest.approx((25.01 + 0.0) / 2)


def test_add_counts_is_add_decisions_from_counts():
    rng = np.random.default_rng(3)
    is_lm, correct, mapped, assoc = (rng.random((4, 50)) < 0.5)
    by_decisions, by_counts = EpisodeMetrics(), EpisodeMetrics()
    by_decisions.add_decisions(is_lm, correct, mapped, assoc)
    n = np.count_nonzero
    by_counts.add_counts(n(is_lm), n(is_lm & correct), n(~is_lm), n(~(is_lm | assoc)), n(is_lm & mapped),
                         n(is_lm & mapped & ~correct))
    by_counts.add_wrong(n(is_lm & mapped & ~correct & assoc))  # as the env's scoring adds them, apart
    assert by_counts == by_decisions and by_counts.landmark_total > 0 and by_counts.mapped_missed > 0
    assert by_counts.mapped_wrong > 0


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_small_nees_matches_the_cholesky_solve(dim):
    """The scalar path of nees (pose NEES, dim <= 3) against a dense solve, and NaN where P is not SPD."""
    rng = np.random.default_rng(dim)
    for _ in range(200):
        A = rng.normal(size=(dim, dim))
        P = A @ A.T + 1e-3 * np.eye(dim)
        e = rng.normal(size=dim)
        assert nees(e, P) == pytest.approx(float(e @ np.linalg.solve(P, e)), rel=1e-10)
    assert np.isnan(nees(np.ones(dim), -np.eye(dim)))
    assert np.isnan(nees(np.ones(dim), np.full((dim, dim), np.nan)))


def test_missed_associations_split_into_wrong_and_unassociated():
    m = EpisodeMetrics()
    # 5 returns of mapped landmarks: 1 correct, 2 associated with another landmark (wrong), 1 CLUTTER and 1 NEW
    # (unassociated); 1 return of an unmapped landmark decided NEW (correct, not counted); 1 clutter return associated
    m.add_decisions(is_landmark=[1, 1, 1, 1, 1, 1, 0], correct=[1, 0, 0, 0, 0, 1, 0], mapped=[1, 1, 1, 1, 1, 0, 0],
                    associated=[1, 1, 1, 0, 0, 0, 1])
    r = m.result()
    assert r["missed_assoc_pct"] == pytest.approx(100 * 4 / 5)
    assert r["wrong_assoc_pct"] == pytest.approx(100 * 2 / 5)
    assert r["unassoc_pct"] == pytest.approx(100 * 2 / 5)
    assert np.isnan(r["gospa_observed"])  # no observed landmarks given
    empty = EpisodeMetrics().result()
    assert np.isnan(empty["wrong_assoc_pct"]) and np.isnan(empty["unassoc_pct"])


def test_gospa_observed_scores_against_the_observed_landmarks_only():
    m = EpisodeMetrics()
    world = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0]])  # only the first was seen
    r = m.result(world, [[3.0, 4.0]], gospa_c=20, observed_landmarks=world[:1])
    assert r["gospa_observed"] == pytest.approx(5.0)
    assert r["gospa"] == pytest.approx(np.sqrt(25 + 2 * 200))  # the two never seen count as missed
