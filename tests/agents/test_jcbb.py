"""JCBB against brute-force search for the largest jointly compatible hypothesis (under both of its bounds); the
matching bound against scipy's maximum bipartite matching; the compiled search against the numpy reference; the
close-landmarks scene."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.sparse import csr_array
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.stats import chi2

import agents
from agents.jcbb import BOUNDS, JCBBSettings, _suffix_matching, jcbb, jcbb_search
from agents.nn import nn
from scenes import env_problems, single_frame_problem
from slam_gym.models import CartesianSensor, RangeBearingSensor
from slam_gym.problem import CLUTTER


def brute_force(problem, probability=None):
    """Every hypothesis (each measurement with candidates: one gated landmark or none, a landmark at most once per
    frame) whose every node on the JCBB path is jointly compatible; the most pairings, then the smallest NIS."""
    p = chi2.cdf(problem.gate, 2) if probability is None else probability
    meas = [i for i in range(problem.n_measurements) if problem.gated[i].any()]
    options = [[None] + [int(c) for c in problem.candidates(i)] for i in meas]
    best = (0, 0.0, [])
    for choice in itertools.product(*options):
        pairs = [(i, c) for i, c in zip(meas, choice) if c is not None]
        keys = [(int(problem.z_frame[i]), c) for i, c in pairs]
        if len(set(keys)) < len(keys):
            continue
        ok = True
        for k in range(1, len(pairs) + 1):  # the nodes where JCBB adds a pairing
            nu, S = problem.joint_innovation(pairs[:k])
            if nu @ np.linalg.solve(S, nu) > chi2.ppf(p, 2 * k):
                ok = False
                break
        if not ok:
            continue
        nis = 0.0
        if pairs:
            nu, S = problem.joint_innovation(pairs)
            nis = float(nu @ np.linalg.solve(S, nu))
        if len(pairs) > best[0] or (len(pairs) == best[0] and nis < best[1]):
            best = (len(pairs), nis, pairs)
    return best


def _small(problems, max_meas=7, max_options=20000):
    out = []
    for p in problems:
        if p.n_landmarks == 0:
            continue
        meas = [i for i in range(p.n_measurements) if p.gated[i].any()]
        n_opt = np.prod([1 + p.candidates(i).size for i in meas]) if meas else 1
        if 2 <= len(meas) <= max_meas and n_opt <= max_options:
            out.append(p)
    return out


def _check_equal(p, **kw):
    r = jcbb_search(p, **kw)
    k, nis, pairs = brute_force(p, kw.get("joint_probability"))
    assert r.pairs.shape[0] == k
    assert sorted(map(tuple, r.pairs.tolist())) == sorted(pairs)
    assert r.nis == pytest.approx(nis, rel=1e-9, abs=1e-12)
    assert not r.truncated


@pytest.fixture(scope="module")
def clutter_rollout():
    """jcbb's own rollout in clutter: tentative landmarks born from clutter crowd the gates (module docstring of
    agents.jcbb), so the trees are large."""
    return env_problems("SlamGym/MdaDense-v0", 40, seed=1, agent_name="jcbb", clutter_density=0.1)


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
@pytest.mark.parametrize("bound", BOUNDS)
def test_equals_brute_force_on_env_problems(bound, kernels):
    # loose odometry, noisy returns and dense clutter make wide, overlapping gates
    probs = env_problems("SlamGym/MdaCircle-v0", 40, seed=3, clutter_density=0.1, control_noise=(1.0, 0.15),
                         n_landmarks=60, range_noise=0.3, bearing_noise=0.02)
    small = _small(probs, max_meas=8)
    assert len(small) >= 8
    for p in small:
        _check_equal(p, bound=bound, kernels=kernels)


@pytest.mark.parametrize("bound", BOUNDS)
@pytest.mark.parametrize("sensor", ["cartesian", "range_bearing"])
def test_equals_brute_force_on_random_scenes(sensor, bound):
    rng = np.random.default_rng(7)
    sm = CartesianSensor() if sensor == "cartesian" else RangeBearingSensor()
    checked = 0
    for _ in range(60):
        L = rng.integers(2, 6)
        lms = rng.uniform([4, -4], [12, 4], size=(L, 2))
        pose_cov = np.diag([0.3, 0.3, 0.01]) * rng.uniform(0.2, 2.0)
        true_pose = rng.multivariate_normal(np.zeros(3), pose_cov)
        seen = lms[rng.random(L) < 0.8]
        zt, _, _ = sm.measure(true_pose, seen)
        if sensor == "cartesian":
            zc = rng.uniform([2, -6], [14, 6], size=(rng.integers(0, 3), 2))
            R = np.eye(2) * 0.01
        else:
            zc = np.column_stack([rng.uniform(4, 13, 3), rng.uniform(-0.5, 0.5, 3)])[: rng.integers(0, 3)]
            R = np.diag([0.01, 1e-4])
        z = np.concatenate([zt + rng.multivariate_normal(np.zeros(2), R, zt.shape[0]), zc])
        p = single_frame_problem(np.zeros(3), pose_cov, lms, np.eye(2) * 0.02, z, R, sensor_model=sm)
        if _small([p]):
            _check_equal(p, bound=bound)
            _check_equal(p, joint_probability=0.95, bound=bound)
            checked += 1
    assert checked >= 20


def test_suffix_matching_equals_scipy_maximum_matching():
    rng = np.random.default_rng(11)
    for _ in range(300):
        m, n_keys = rng.integers(1, 9), rng.integers(1, 7)
        adj = rng.random((m, n_keys)) < rng.uniform(0.1, 0.6)
        keys = [[(0, int(c)) for c in np.flatnonzero(row)] for row in adj]
        got = _suffix_matching(keys)
        assert len(got) == m + 1 and got[m] == 0
        for pos in range(m):
            match = maximum_bipartite_matching(csr_array(adj[pos:].astype(np.int8)), perm_type="column")
            assert got[pos] == int((match >= 0).sum()), (adj.astype(int), pos)
    # keys of different frames never collide: two returns of two frames can both take landmark 0
    assert _suffix_matching([[(0, 0)], [(1, 0)]])[0] == 2
    assert _suffix_matching([[(0, 0)], [(0, 0)]])[0] == 1


def test_suffix_matching_follows_an_augmenting_path_longer_than_the_recursion_limit():
    import sys

    # returns m_0 .. m_{L-1} take keys k_0 .. k_{L-1} in turn (each its first free key); the last one added can
    # take only k_0, held by m_0, which moves to k_1, ... up to m_{L-1}, which moves to the free k_L: one
    # augmenting path through all L matched returns (the list is in measurement order, added from its end)
    L = sys.getrecursionlimit() + 500
    keys = [[(0, 0)]] + [[(0, j), (0, j + 1)] for j in reversed(range(L))]
    got = _suffix_matching(keys)
    assert got[0] == L + 1 and got[1] == L and got[-1] == 0


def test_matching_bound_finds_the_counting_bounds_hypothesis_through_fewer_nodes(clutter_rollout):
    fewer = 0
    for p in clutter_rollout:
        a, b = jcbb_search(p, bound="count", kernels="numpy"), jcbb_search(p, bound="matching", kernels="numpy")
        assert not a.truncated and not b.truncated
        np.testing.assert_array_equal(a.pairs, b.pairs)
        assert a.nis == b.nis  # the same pairings in the same order: the same arithmetic
        assert b.nodes <= a.nodes
        fewer += b.nodes < a.nodes
    assert fewer >= 5


@pytest.fixture(scope="module")
def multi_frame_problems():
    """Problems with deferred returns of earlier frames (MDA defers every return one frame): the tree's levels span
    two frames, and a landmark may be paired once in each."""
    probs = env_problems("SlamGym/MdaDense-v0", 30, seed=2, agent_name="mda", clutter_density=0.05)
    return [p for p in probs if np.unique(p.z_frame[p.gated.any(axis=1)]).size > 1]


def _compare_kernels(problems, bound, budgets):
    """(searches, searches whose nodes, cuts or pairings differ) of the numpy and the compiled search. Where the
    pairings differ, the two hypotheses must tie to rounding: as many pairings, the joint NIS within 1e-9."""
    searches = differ = 0
    for p in problems:
        for budget in budgets:
            a = jcbb_search(p, max_nodes=budget, bound=bound, kernels="numpy")
            b = jcbb_search(p, max_nodes=budget, bound=bound, kernels="numba")
            # the joint NIS summed in the kernel's order rather than through numpy's products: equal to rounding
            if np.array_equal(b.pairs, a.pairs):
                assert b.nis == pytest.approx(a.nis, rel=1e-9, abs=1e-12)
            else:
                assert b.pairs.shape == a.pairs.shape and b.nis == pytest.approx(a.nis, rel=1e-9, abs=1e-12)
            searches += 1
            differ += (b.nodes, b.truncated) != (a.nodes, a.truncated) or not np.array_equal(b.pairs, a.pairs)
    return searches, differ


@pytest.mark.parametrize("bound", BOUNDS)
def test_compiled_search_visits_the_references_nodes(clutter_rollout, multi_frame_problems, bound):
    assert sum(jcbb_search(p, kernels="numpy").nodes > 20 for p in clutter_rollout) >= 3  # real branching
    assert len(multi_frame_problems) >= 5
    searches, differ = _compare_kernels(clutter_rollout + multi_frame_problems, bound, (None, 7))
    # the same tree: the same nodes, budget cuts and pairings, but for a joint test or a tie that falls within the
    # rounding of the two sums (none in these problems when this was written; a few would still be a pass)
    assert searches >= 100 and differ <= searches // 50


def test_a_landmark_is_paired_once_per_frame_by_both_searches(multi_frame_problems):
    twice = 0
    for p in multi_frame_problems:
        for k in ("numpy", "numba"):
            r = jcbb_search(p, kernels=k)
            keys = [(int(p.z_frame[i]), int(c)) for i, c in r.pairs]
            assert len(set(keys)) == len(keys)
            cols = r.pairs[:, 1].tolist()
            twice += len(cols) - len(set(cols))  # one landmark in two frames: allowed
    assert twice > 0


def test_a_time_budget_runs_the_reference(clutter_rollout, monkeypatch):
    import agents.jcbb_kernel

    def refuse(*args, **kwargs):
        raise AssertionError("the compiled search cannot read the clock")

    monkeypatch.setattr(agents.jcbb_kernel, "search", refuse)
    p = max(clutter_rollout, key=lambda q: q.n_measurements)
    want = jcbb_search(p, kernels="numpy")
    got = jcbb_search(p, max_time_ms=1e6, kernels="numba")
    assert (got.nodes, got.nis) == (want.nodes, want.nis)  # the reference's own arithmetic, bit for bit
    np.testing.assert_array_equal(got.pairs, want.pairs)
    with pytest.raises(AssertionError, match="clock"):
        jcbb_search(p, kernels="numba")  # and without a time budget the kernel is called


def close_landmarks_scene():
    """Two landmarks 1 m apart and a third one; the pose estimate is 0.6 m off laterally (within its covariance).
    Every measurement is shifted by -0.6 m: B's lands nearer A's prediction than A's does."""
    lms = np.array([[10.0, 0.0], [10.0, 1.0], [10.0, -5.0]])
    true_pose = np.array([0.0, 0.6, 0.0])
    z, _, _ = CartesianSensor().measure(true_pose, lms)
    return single_frame_problem(np.zeros(3), np.diag([0.01, 0.25, 1e-6]), lms, np.eye(2) * 1e-4, z,
                                np.eye(2) * 0.01, sensor_model=CartesianSensor())


def test_close_landmarks_fool_nn_not_jcbb():
    p = close_landmarks_scene()
    d_nn = nn(p)
    assert d_nn[1] == 0  # B's measurement taken by A (nearest)
    assert d_nn[0] == CLUTTER  # and A's left over
    np.testing.assert_array_equal(jcbb(p), [0, 1, 2])


@pytest.mark.parametrize("tentative", ["together", "after"])
def test_budget_is_reported(tentative):
    probs = _small(env_problems("SlamGym/MdaCircle-v0", 30, seed=5, clutter_density=0.05))
    a = agents.make("jcbb", max_nodes=2, tentative=tentative)
    hits = 0
    for p in probs:
        d = a.act(p)
        assert d.shape == (p.n_measurements,)
        cols = p.landmark_confirmed if tentative == "after" else None
        hits += jcbb_search(p, max_nodes=2, columns=cols).truncated
    assert a.stats()["truncated_steps"] == hits > 0
    assert a.stats()["max_nodes_step"] == 2  # the budget is the number of nodes visited, not one more


def test_node_budget_counts_visited_nodes():
    p = max(_small(env_problems("SlamGym/MdaCircle-v0", 30, seed=5, clutter_density=0.05)),
            key=lambda q: jcbb_search(q).nodes)
    full = jcbb_search(p)
    assert full.nodes > 5 and not full.truncated
    cut = jcbb_search(p, max_nodes=5)
    assert cut.truncated and cut.nodes == 5
    exact = jcbb_search(p, max_nodes=full.nodes)  # a budget the search just fits in is not a cut
    assert not exact.truncated and exact.nodes == full.nodes


def test_settings_are_validated():
    with pytest.raises(ValueError, match="JCBBSettings.max_nodes"):
        JCBBSettings(max_nodes=0)
    with pytest.raises(ValueError, match="JCBBSettings.joint_probability"):
        JCBBSettings(joint_probability=1.5)
    with pytest.raises(ValueError, match="unknown setting"):
        agents.make("jcbb", max_node=3)
    with pytest.raises(ValueError, match="JCBBSettings.bound"):
        JCBBSettings(bound="tight")
    with pytest.raises(ValueError, match="JCBBSettings.kernels"):
        JCBBSettings(kernels="fast")
    with pytest.raises(ValueError, match="bound must be one of"):
        jcbb_search(crowding_scene(), bound="tight")
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="max_nodes must be None or an integer >= 1"):
            jcbb_search(crowding_scene(), max_nodes=bad)


def crowding_scene():
    """Confirmed A and B, a broad tentative T (as one born from a clutter return is). A's return lies near its gate's
    edge (d2 = 8.6), B's is exact, a clutter return lies in T's gate (d2 = 8.4). All three pairings together fail the
    joint test (17.0 > chi2_6 = 16.81); of the two-pairing hypotheses {B, T} has the smaller NIS than {A, B}."""
    lms = np.array([[10.0, 0.0], [10.0, 5.0], [10.0, -8.0]])
    lcov = np.array([np.eye(2) * 1e-4, np.eye(2) * 1e-4, np.eye(2)])
    R = np.eye(2) * 0.01
    sA, sT = 1e-4 + 0.01, 1.0 + 0.01
    z = np.array([[10.0, np.sqrt(8.6 * sA)], [10.0, 5.0], [10.0 + np.sqrt(8.4 * sT), -8.0]])
    return single_frame_problem(np.zeros(3), np.diag([1e-12, 1e-12, 1e-14]), lms, lcov, z, R,
                                sensor_model=CartesianSensor(), confirmed=[True, True, False])


def test_clutter_pairing_with_a_tentative_landmark_does_not_crowd_out_a_confirmed_one():
    p = crowding_scene()
    np.testing.assert_allclose(p.d2[[0, 1, 2], [0, 1, 2]], [8.6, 0.0, 8.4], atol=1e-6)
    assert p.gated.sum() == 3  # each return gated with its own landmark only
    # the tree over every landmark keeps B and T and leaves A's return (inside A's gate: CLUTTER)
    np.testing.assert_array_equal(jcbb(p, tentative="together"), [CLUTTER, 1, 2])
    # confirmed landmarks first, the tentative one for what the tree left: every return paired
    np.testing.assert_array_equal(jcbb(p, tentative="after"), [0, 1, 2])
    np.testing.assert_array_equal(jcbb(p), jcbb(p, tentative="together"))  # the default


def test_tentative_after_is_the_tree_on_confirmed_landmarks_then_nearest_tentative():
    probs = env_problems("SlamGym/MdaDense-v0", 60, seed=2, agent_name="nn", clutter_density=0.03)
    checked = 0
    for p in probs:
        if p.n_landmarks == 0 or p.landmark_confirmed.all():
            continue
        d = jcbb(p, tentative="after")
        r = jcbb_search(p, columns=p.landmark_confirmed)
        want = np.full(p.n_measurements, -99)
        want[r.pairs[:, 0]] = p.landmark_ids[r.pairs[:, 1]]
        conf_ids = set(p.landmark_ids[p.landmark_confirmed].tolist())
        for i in range(p.n_measurements):
            if want[i] >= 0:
                assert d[i] == want[i]
            elif d[i] >= 0:  # paired by the second stage: a gated tentative landmark
                c = p.column(d[i])
                assert int(d[i]) not in conf_ids and p.gated[i, c]
                checked += 1
        taken = d[d >= 0]
        assert taken.size == np.unique(taken).size  # a landmark at most once in the frame
    assert checked >= 5
    # with every landmark confirmed the two settings agree
    for p in _small(env_problems("SlamGym/MdaCircle-v0", 30, seed=5, clutter_density=0.05)):
        if p.landmark_confirmed.all():
            np.testing.assert_array_equal(jcbb(p, tentative="after"), jcbb(p, tentative="together"))


def test_tentative_setting_is_validated():
    with pytest.raises(ValueError, match="JCBBSettings.tentative"):
        JCBBSettings(tentative="never")
    p = crowding_scene()
    with pytest.raises(ValueError, match="columns"):
        jcbb_search(p, columns=np.ones(2, dtype=bool))
