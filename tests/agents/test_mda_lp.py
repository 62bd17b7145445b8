"""MDA's small LP: the decomposed solver (per-feature minima with their certificate, the simplex on conflicting
components) against HiGHS on the whole program, the exact 0-1 program (MILP) and the cvxpy formulation, on 1,000
seeded random programs with MDA's structure; and whole episodes decided alike by the decomposed and HiGHS paths."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import agents
from agents import mda_lp

N_RANDOM = 1000
# objectives: HiGHS and the simplex are exact to their feasibility tolerances (1e-7 / 1e-9) on costs of order 10
OBJ_TOL = 1e-6
# points: a unique vertex, found by simplex methods to their tolerances
ETA_TOL = 1e-6


def random_program(rng):
    """A program with MDA's structure: 1-6 features, a window of 1-3 frames with 0-4 measurements each, gates drawn
    at random, every sequence of gated measurements (and dummies) a variable, each feature with its all-dummy one.
    Cost: -ln(1 - p_d) per dummy, a per-(feature, measurement) detection term, and a term per sequence with two or
    more detections (the conditioning of eq. 42, which makes the costs non-separable)."""
    N = int(rng.integers(1, 4))
    T = int(rng.integers(1, 7))
    per = rng.integers(0, 5, size=N)
    frame_of = np.repeat(np.arange(N), per)
    n = frame_of.size
    gate = rng.random((T, n)) < rng.uniform(0.2, 0.8)
    miss = -np.log1p(-rng.uniform(0.5, 0.99, size=T))
    det = rng.normal(-3.0, 2.0, size=(T, n))
    feature, sequence, cost = [], [], []
    for t in range(T):
        choices = [[-1] + [int(i) for i in np.flatnonzero(gate[t] & (frame_of == l))] for l in range(N)]
        for seq in itertools.product(*choices):
            hits = [i for i in seq if i >= 0]
            c = sum(miss[t] if i < 0 else det[t, i] for i in seq)
            if len(hits) > 1:
                c += rng.normal(0.0, 3.0)
            feature.append(t)
            sequence.append(seq)
            cost.append(c)
    return np.array(feature), np.array(sequence, dtype=np.int64).reshape(-1, N), np.array(cost)


@pytest.fixture(scope="module")
def random_programs():  # (the two tests on them take about a minute on a loaded 2-core machine: marked expensive)
    rng = np.random.default_rng(20261218)
    return [random_program(rng) for _ in range(N_RANDOM)]


@pytest.mark.expensive
def test_random_programs_decomposed_equals_highs_and_milp(random_programs):
    fractional = coupled = 0
    for feature, sequence, cost in random_programs:
        A = mda_lp.constraint_matrices(feature, sequence)
        x_h, f_h, ok_h = mda_lp.solve_highs(cost, *A)
        x_d, f_d, ok_d, _ = mda_lp.solve_decomposed(feature, sequence, cost)
        x_i, f_i, ok_i = mda_lp.solve_milp(cost, *A)
        assert ok_h and ok_d and ok_i
        assert f_d == pytest.approx(f_h, abs=OBJ_TOL)
        np.testing.assert_allclose(x_d, x_h, atol=ETA_TOL)
        assert f_h <= f_i + OBJ_TOL  # the relaxation never does worse than the 0-1 program
        if np.all(np.abs(x_h - np.round(x_h)) < ETA_TOL):
            assert f_h == pytest.approx(f_i, abs=OBJ_TOL)
            np.testing.assert_array_equal(np.round(x_h), x_i)
        else:
            fractional += 1
        coupled += _minima_conflict(feature, sequence, cost)
    # the programs exercise every path: the certificate, the simplex, and fractional optima
    assert coupled >= 0.2 * N_RANDOM and coupled <= 0.9 * N_RANDOM
    assert fractional >= 5


def _minima_conflict(feature, sequence, cost) -> bool:
    best = [np.flatnonzero(feature == t)[np.argmin(cost[feature == t])] for t in np.unique(feature)]
    used = sequence[best]
    used = used[used >= 0]
    return bool(used.size != np.unique(used).size)


@pytest.mark.expensive
def test_random_programs_cvxpy_formulation_agrees(random_programs):
    pytest.importorskip("cvxpy")
    for feature, sequence, cost in random_programs:
        x_d, f_d, ok_d, _ = mda_lp.solve_decomposed(feature, sequence, cost)
        x_c, f_c, ok_c = mda_lp.solve_cvxpy(feature, sequence, cost)
        assert ok_d and ok_c
        # Clarabel stops at a duality gap of 1e-8 (relative); its point is within CVXPY_ROUND of the vertex
        assert f_c == pytest.approx(f_d, rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(x_c, x_d, atol=mda_lp.CVXPY_ROUND)


def test_fractional_optimum_of_an_odd_cycle():
    """Three features over three frames, each wanting two of the measurements m0, m1, m2 (one per frame) that the
    others want: the 0-1 optimum takes one pair (-3), the LP half of each (-4.5), and every solver finds it."""
    feature = np.repeat([0, 1, 2], 2)
    sequence = np.array([[-1, -1, -1], [0, 1, -1], [-1, -1, -1], [-1, 1, 2], [-1, -1, -1], [0, -1, 2]])
    cost = np.array([0.0, -3.0, 0.0, -3.0, 0.0, -3.0])
    A = mda_lp.constraint_matrices(feature, sequence)
    x_d, f_d, ok, n_highs = mda_lp.solve_decomposed(feature, sequence, cost)
    assert ok and n_highs == 0  # the simplex certified it
    np.testing.assert_allclose(x_d, 0.5, atol=1e-12)
    assert f_d == pytest.approx(-4.5)
    np.testing.assert_allclose(mda_lp.solve_highs(cost, *A)[0], 0.5, atol=ETA_TOL)
    x_i, f_i, _ = mda_lp.solve_milp(cost, *A)
    assert f_i == pytest.approx(-3.0) and x_i.sum() == 3.0
    if mda_lp.cvxpy_available():
        np.testing.assert_allclose(mda_lp.solve_cvxpy(feature, sequence, cost)[0], 0.5, atol=mda_lp.CVXPY_ROUND)


def test_ties_go_to_highs():
    """Two sequences of one feature with equal cost: no unique optimum, the certificate refuses and HiGHS decides."""
    feature = np.array([0, 0, 0])
    sequence = np.array([[-1], [0], [1]])
    cost = np.array([2.3, -1.0, -1.0])
    x, f, ok, n_highs = mda_lp.solve_decomposed(feature, sequence, cost)
    assert ok and n_highs == 1 and f == pytest.approx(-1.0) and x[0] == 0 and x[1:].sum() == pytest.approx(1.0)


def test_bad_solver_is_refused():
    with pytest.raises(ValueError, match="solver"):
        mda_lp.solve("simplex", np.zeros(1, int), np.full((1, 1), -1), np.zeros(1))


@pytest.mark.parametrize("env_id, kw, seed, akw", [
    ("SlamGym/MdaDense-v0", dict(clutter_density=0.2, episode_steps=40), 3, {}),
    ("SlamGym/MdaDense-v0", dict(clutter_density=0.03, episode_steps=60), 4, {}),
    ("SlamGym/MdaCircle-v0", dict(clutter_density=0.08, episode_steps=40), 5, dict(window=3)),
])
def test_episodes_decided_alike_by_decomposed_and_highs(env_id, kw, seed, akw):
    import gymnasium as gym

    from slam_gym.evaluation import run_episode

    runs = {}
    for solver in ("decomposed", "highs"):
        env = gym.make(env_id, **kw)
        a = agents.make("mda", solver=solver, **akw)
        got = []
        run_episode(env, a, seed, on_step=lambda rec: got.append(rec.decisions.copy()))
        runs[solver] = (got, a.stats())
    (d_dec, s_dec), (d_hi, s_hi) = runs["decomposed"], runs["highs"]
    assert len(d_dec) == len(d_hi) == kw["episode_steps"]
    for a, b in zip(d_dec, d_hi):
        np.testing.assert_array_equal(a, b)
    assert s_dec["lp_solves"] == s_hi["lp_solves"] > 0 and s_dec["solver_failures"] == 0
