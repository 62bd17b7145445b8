"""Effective sample size and systematic resampling (spec step i).

References
----------
- G. Kitagawa, "Monte Carlo filter and smoother for non-Gaussian nonlinear state space models", J. Comput. Graph.
  Stat. 5(1), 1996 (systematic resampling).
- R. Douc, O. Cappé, E. Moulines, "Comparison of resampling schemes for particle filtering", ISPA 2005.
"""

from __future__ import annotations

import numpy as np

__all__ = ["normalize_log_weights", "effective_sample_size", "systematic_resample"]


def normalize_log_weights(log_weights: np.ndarray) -> np.ndarray:
    """Normalised weights (N,) from log weights (N,) (max-shifted, so large magnitudes do not overflow).

    Raises ValueError when no weight is finite and positive.
    """
    lw = np.asarray(log_weights, dtype=float)
    if lw.ndim != 1 or lw.size == 0:
        raise ValueError(f"log_weights must be a non-empty 1-D array, got shape {lw.shape}")
    if not (lw < np.inf).all():  # false for NaN and +inf alike
        raise ValueError("log_weights must not contain NaN or +inf")
    top = lw.max()
    if top == -np.inf:
        raise ValueError("log_weights: every weight is zero (all -inf)")
    w = np.exp(lw - top)
    return w / w.sum()


def effective_sample_size(log_weights: np.ndarray) -> float:
    """ESS = 1 / sum_n w_n^2 of the normalised weights, in [1, N] (Algorithm 3, line 9)."""
    w = normalize_log_weights(log_weights)
    return float(1.0 / (w * w).sum())


def systematic_resample(weights: np.ndarray, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Indices (n,) drawn by systematic resampling from normalised weights (N,).

    One uniform ``u ~ U[0, 1/n)``; the k-th index is the first ``i`` with ``cumsum(w)[i] > u + k / n``. Each index
    ``i`` appears ``floor(n w_i)`` or ``ceil(n w_i)`` times, and its expected count is exactly ``n w_i``. Indices come
    out sorted. ``rng`` is the caller's own generator; nothing global is touched.
    """
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"weights must be a non-empty 1-D array, got shape {w.shape}")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be finite and non-negative")
    total = w.sum()
    if not total > 0:
        raise ValueError("weights must not all be zero")
    n = w.size if n is None else int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    cdf = np.cumsum(w / total)
    cdf[-1] = 1.0  # guard against rounding: the last bin closes at 1
    u = (rng.random() + np.arange(n)) / n
    return np.searchsorted(cdf, u, side="right")
