"""ESS and systematic resampling, statistically."""

from __future__ import annotations

import numpy as np
import pytest

from agents.phd.resampling import effective_sample_size, normalize_log_weights, systematic_resample


def test_ess_bounds_and_values():
    assert effective_sample_size(np.zeros(10)) == pytest.approx(10.0)
    assert effective_sample_size(np.array([0.0, -np.inf, -np.inf])) == pytest.approx(1.0)
    assert effective_sample_size(np.log([0.5, 0.25, 0.25])) == pytest.approx(1 / (0.25 + 2 * 0.0625))
    # large log magnitudes do not overflow
    assert effective_sample_size(np.array([-1e4, -1e4 + np.log(3.0)])) == pytest.approx(1 / (0.0625 + 0.5625))
    with pytest.raises(ValueError, match="all -inf"):
        normalize_log_weights(np.full(3, -np.inf))
    with pytest.raises(ValueError, match="NaN"):
        normalize_log_weights(np.array([0.0, np.nan]))


@pytest.mark.parametrize("seed", range(5))
def test_systematic_counts_are_floor_or_ceil(seed):
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(17) * 0.5)
    for n in (17, 5, 100):
        idx = systematic_resample(w, rng, n)
        assert idx.shape == (n,) and np.all(np.diff(idx) >= 0)
        counts = np.bincount(idx, minlength=w.size)
        assert np.all(counts >= np.floor(n * w) - 1e-9) and np.all(counts <= np.ceil(n * w) + 1e-9)


def test_systematic_unbiased():
    """Mean count over many draws equals n w_i (unbiasedness), within Monte Carlo error."""
    rng = np.random.default_rng(42)
    w = np.array([0.05, 0.4, 0.01, 0.3, 0.24])
    n, reps = 10, 20000
    total = np.zeros(w.size)
    for _ in range(reps):
        total += np.bincount(systematic_resample(w, rng, n), minlength=w.size)
    # per-draw count variance is at most 1/4 (floor/ceil), so the standard error is <= 0.5 / sqrt(reps)
    assert np.all(np.abs(total / reps - n * w) < 5 * 0.5 / np.sqrt(reps))


def test_seeded_generator_is_the_only_randomness():
    w = np.array([0.2, 0.3, 0.5])
    a = systematic_resample(w, np.random.default_rng(7))
    np.random.seed(0)
    b = systematic_resample(w, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


def test_degenerate_and_bad_input():
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(systematic_resample(np.array([0.0, 1.0, 0.0]), rng), [1, 1, 1])
    with pytest.raises(ValueError, match="non-negative"):
        systematic_resample(np.array([0.5, -0.1]), rng)
    with pytest.raises(ValueError, match="all be zero"):
        systematic_resample(np.zeros(3), rng)
    with pytest.raises(ValueError, match="n must be"):
        systematic_resample(np.ones(2), rng, 0)
