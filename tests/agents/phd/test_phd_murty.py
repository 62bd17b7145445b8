"""Murty's ranked assignment against brute-force enumeration of every assignment."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.phd.murty import assignment_cost, murty


def brute_force(cost: np.ndarray) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """Every feasible assignment (row i -> column a[i], columns distinct, finite costs), sorted by cost."""
    n, m = cost.shape
    found = []
    for cols in itertools.permutations(range(m), n):
        c = sum(cost[i, j] for i, j in enumerate(cols))
        if math.isfinite(c):
            found.append((c, cols))
    found.sort(key=lambda t: t[0])
    return [f[1] for f in found], np.array([f[0] for f in found])


@st.composite
def cost_matrices(draw):
    n = draw(st.integers(0, 4))
    m = draw(st.integers(n, n + 3))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    cost = rng.normal(size=(n, m)) * draw(st.sampled_from([0.1, 1.0, 10.0]))
    if draw(st.booleans()):
        cost = np.round(cost)  # many exact ties
    cost[rng.random((n, m)) < draw(st.sampled_from([0.0, 0.3, 0.6]))] = np.inf
    return cost


def check_valid(cost, assignments, costs):
    n = cost.shape[0]
    assert assignments.shape == (costs.size, n)
    seen = set()
    for a, c in zip(assignments, costs):
        assert len(set(a.tolist())) == n, "a column used twice"
        assert np.all(np.isfinite(cost[np.arange(n), a])), "a forbidden entry used"
        assert c == pytest.approx(assignment_cost(cost, a), abs=1e-9)
        key = tuple(a.tolist())
        assert key not in seen, "duplicate assignment"
        seen.add(key)
    assert np.all(np.diff(costs) >= -1e-9), "costs not in non-decreasing order"


@settings(max_examples=300, deadline=None)
@given(cost=cost_matrices(), k=st.integers(0, 30))
def test_matches_brute_force(cost, k):
    assignments, costs = murty(cost, k)
    all_assign, all_costs = brute_force(cost)
    check_valid(cost, assignments, costs)
    kk = min(k, len(all_assign))
    assert costs.size == kk
    np.testing.assert_allclose(costs, all_costs[:kk], atol=1e-9)
    if kk == len(all_assign):  # asked for everything: exactly the set of all feasible assignments
        assert {tuple(a) for a in assignments.tolist()} == set(all_assign)


@settings(max_examples=300, deadline=None)
@given(cost=cost_matrices(), k=st.integers(1, 30), ratio=st.sampled_from([0.0, -0.5, -2.0, math.log(1e-3)]))
def test_log_ratio_stop_rule(cost, k, ratio):
    """Keep while log(gamma_n) - log(gamma_1) = c_1 - c_n >= ratio; the first one below is not kept."""
    assignments, costs = murty(cost, k, min_log_ratio=ratio)
    _, all_costs = brute_force(cost)
    check_valid(cost, assignments, costs)
    if all_costs.size == 0:
        assert costs.size == 0
        return
    expected = all_costs[: min(k, all_costs.size)]
    # A cost exactly on the threshold is kept; use a margin so that float rounding of sums does not decide ties.
    keep = (all_costs[0] - expected) >= ratio
    n_keep = int(np.argmin(keep)) if not keep.all() else keep.size
    margin = np.abs((all_costs[0] - expected) - ratio) > 1e-9
    if margin.all():
        assert costs.size == n_keep
    np.testing.assert_allclose(costs, all_costs[: costs.size], atol=1e-9)
    assert np.all(costs[0] - costs >= ratio - 1e-9)


def test_paper_layout_with_miss_columns():
    """Rows = landmark components, columns = measurements then one miss column per row (eq. 29)."""
    rng = np.random.default_rng(3)
    n_comp, n_meas = 3, 4
    cost = np.full((n_comp, n_meas + n_comp), np.inf)
    cost[:, :n_meas] = rng.uniform(0, 5, size=(n_comp, n_meas))
    cost[0, 3] = np.inf
    cost[np.arange(n_comp), n_meas + np.arange(n_comp)] = rng.uniform(2, 4, size=n_comp)
    assignments, costs = murty(cost, 1000)
    _, all_costs = brute_force(cost)
    assert costs.size == all_costs.size
    np.testing.assert_allclose(costs, all_costs, atol=1e-12)
    # the all-missed assignment is among them
    assert any((a == n_meas + np.arange(n_comp)).all() for a in assignments)


def test_edge_cases():
    a, c = murty(np.zeros((0, 3)), 5)
    assert a.shape == (1, 0) and c.tolist() == [0.0]
    a, c = murty(np.full((2, 3), np.inf), 5)
    assert a.shape == (0, 2) and c.size == 0
    a, c = murty(np.ones((2, 2)), 0)
    assert a.shape == (0, 2)
    with pytest.raises(ValueError, match="no more rows"):
        murty(np.ones((3, 2)), 1)
    with pytest.raises(ValueError, match="NaN"):
        murty(np.array([[np.nan, 1.0]]), 1)
    with pytest.raises(ValueError, match="-inf"):
        murty(np.array([[-np.inf, 1.0]]), 1)
    with pytest.raises(ValueError, match="max_count"):
        murty(np.ones((1, 1)), -1)
    with pytest.raises(ValueError, match="min_log_ratio"):
        murty(np.ones((1, 1)), 1, min_log_ratio=0.5)
