"""Nearest neighbour: gating, nearest-first, the NEW / CLUTTER rule, and the global variant against brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import agents
from agents.nn import NNSettings, nn
from scenes import single_frame_problem
from slam_gym.models import CartesianSensor
from slam_gym.problem import CLUTTER, NEW

CART = CartesianSensor()


def scene(z, lms=((10.0, 0.0), (10.0, 1.0)), pose_cov=(0.01, 0.01, 1e-6), R=0.01, **kw):
    return single_frame_problem(np.zeros(3), np.diag(pose_cov), np.asarray(lms), np.eye(2) * 1e-4,
                                np.asarray(z, dtype=float), np.eye(2) * R, sensor_model=CART, **kw)


def test_nearest_gated_landmark_new_and_clutter():
    # z0 near landmark 0, z1 near landmark 1, z2 far from both (NEW), z3 inside landmark 0's gate but 0 is taken
    p = scene([[10.0, 0.05], [10.0, 0.9], [3.0, 5.0], [10.0, 0.2]])
    assert p.gated[3, 0] and not p.gated[2].any()
    np.testing.assert_array_equal(nn(p), [0, 1, NEW, CLUTTER])
    np.testing.assert_array_equal(nn(p, new_landmarks=False), [0, 1, CLUTTER, CLUTTER])


def test_birth_density_rule():
    p = scene([[3.0, 5.0]], clutter_density=0.02)
    assert nn(p, birth_density=0.05)[0] == NEW
    assert nn(p, birth_density=0.01)[0] == CLUTTER  # the clutter likelihood dominates


def test_never_outside_the_gate():
    p = scene([[10.0, 3.0]])
    assert not p.gated[0].any()
    assert nn(p)[0] == NEW
    assert nn(p, global_assignment=True)[0] == NEW


def test_global_assignment_beats_greedy():
    # z0 is nearest to landmark 0 but also fits landmark 1; z1 fits landmark 0 only
    p = scene([[10.0, 0.45], [10.0, -0.5]], pose_cov=(0.01, 0.04, 1e-6), R=0.01)
    assert p.gated[0, 0] and p.gated[0, 1] and p.gated[1, 0] and not p.gated[1, 1]
    assert p.d2[0, 0] < p.d2[1, 0]
    np.testing.assert_array_equal(nn(p), [0, CLUTTER])
    np.testing.assert_array_equal(nn(p, global_assignment=True), [1, 0])


def brute_force_global(p, miss):
    """Minimum of sum(cost of pairs) + miss * (unpaired measurements) over one-to-one gated assignments."""
    n, L = p.n_measurements, p.n_landmarks
    best = (np.inf, None)
    options = [[None] + list(np.flatnonzero(p.gated[i])) for i in range(n)]
    for choice in itertools.product(*options):
        used = [c for c in choice if c is not None]
        if len(set(used)) < len(used):
            continue
        cost = sum(p.d2[i, c] if c is not None else miss for i, c in enumerate(choice))
        if cost < best[0] - 1e-12:
            best = (cost, choice)
    return best


@pytest.mark.parametrize("miss", [None, 4.0])
def test_global_equals_brute_force(miss):
    rng = np.random.default_rng(11)
    for _ in range(40):
        L = rng.integers(1, 5)
        lms = rng.uniform([8, -2], [12, 2], size=(L, 2))
        z = np.concatenate([lms + rng.normal(0, 0.15, lms.shape), rng.uniform([8, -2], [12, 2], (2, 2))])
        p = single_frame_problem(np.zeros(3), np.diag([0.02, 0.02, 1e-6]), lms, np.eye(2) * 1e-3, z,
                                 np.eye(2) * 0.01, sensor_model=CART)
        m = p.gate if miss is None else miss
        cost, choice = brute_force_global(p, m)
        d = nn(p, global_assignment=True, miss_cost=miss)
        got = sum(p.d2[i, p.column(d[i])] if d[i] >= 0 else m for i in range(p.n_measurements))
        assert got == pytest.approx(cost, abs=1e-9)


def test_global_new_and_miss_costs():
    p = scene([[10.0, 0.05], [10.0, 0.2], [3.0, 5.0]])  # z1 in landmark 0's gate but 0 goes to z0; z2 outside
    assert p.gated[1, 0] and not p.gated[1, 1] and not p.gated[2].any()
    np.testing.assert_array_equal(nn(p, global_assignment=True), [0, CLUTTER, NEW])  # equal costs: the shared rule
    np.testing.assert_array_equal(nn(p, global_assignment=True, miss_cost=5.0, new_cost=4.0), [0, NEW, NEW])
    np.testing.assert_array_equal(nn(p, global_assignment=True, miss_cost=4.0, new_cost=5.0), [0, CLUTTER, CLUTTER])


def test_agent_and_function_agree_and_settings_validated():
    p = scene([[10.0, 0.05], [10.0, 0.9], [3.0, 5.0]])
    a = agents.make("nn", global_assignment=True)
    np.testing.assert_array_equal(a.act(p), nn(p, global_assignment=True))
    assert a.stats()["associations"] == 2
    with pytest.raises(ValueError, match="NNSettings.metric"):
        NNSettings(metric="euclid")
    with pytest.raises(ValueError, match="NNSettings.global_assignment"):
        NNSettings(global_assignment=1)
    with pytest.raises(ValueError, match="unknown setting"):
        nn(p, gate=3.0)


def broad_tentative_scene():
    """Confirmed A and, 0.5 m from it, a broad tentative T (as one born from a clutter return is). A's return lies
    between them: inside A's gate (d2 6.2) but much nearer T in Mahalanobis distance (d2 0.06). A second return
    lies in T's gate only."""
    lms = np.array([[10.0, 0.0], [10.0, 0.5]])
    lcov = np.array([np.eye(2) * 1e-4, np.eye(2)])
    z = np.array([[10.0, 0.25], [11.5, 0.5]])
    return single_frame_problem(np.zeros(3), np.diag([1e-12, 1e-12, 1e-14]), lms, lcov, z, np.eye(2) * 0.01,
                                sensor_model=CART, confirmed=[True, False])


def test_tentative_after_keeps_a_broad_tentative_landmark_from_taking_a_confirmed_ones_return():
    p = broad_tentative_scene()
    assert p.gated[0].all() and p.d2[0, 1] < p.d2[0, 0] and not p.gated[1, 0] and p.gated[1, 1]
    np.testing.assert_array_equal(nn(p), [1, CLUTTER])  # default "together": nearest in d2, the broad one
    np.testing.assert_array_equal(nn(p, tentative="after"), [0, 1])  # confirmed first, then the tentative one
    a = agents.make("nn", tentative="after")
    np.testing.assert_array_equal(a.act(p), [0, 1])
    with pytest.raises(ValueError, match="NNSettings.tentative"):
        NNSettings(tentative="later")


def test_global_cheaper_label_in_every_frame_after_tentative_landmarks_and_with_birth_density():
    """With unequal label costs an unassociated measurement takes the cheaper label whether or not its frame has a
    gated pair or the map is empty; tentative landmarks are offered first (tentative="after"); NEW stays subject to
    birth_density and new_landmarks."""
    clutter_cheaper = dict(global_assignment=True, miss_cost=1.0, new_cost=5.0)
    new_cheaper = dict(global_assignment=True, miss_cost=5.0, new_cost=1.0)
    far = scene([[3.0, 5.0]])  # no gated pair in the frame
    empty = scene([[3.0, 5.0]], lms=np.zeros((0, 2)))
    for p in (far, empty):
        assert nn(p)[0] == NEW  # the shared rule: outside every gate
        assert nn(p, **clutter_cheaper)[0] == CLUTTER
        assert nn(p, **new_cheaper)[0] == NEW
        assert nn(p, **new_cheaper, new_landmarks=False)[0] == CLUTTER
        assert nn(scene([[3.0, 5.0]], clutter_density=0.02), **new_cheaper, birth_density=0.01)[0] == CLUTTER
    p = broad_tentative_scene()  # z1 lies in the tentative landmark's gate only
    np.testing.assert_array_equal(nn(p, tentative="after", global_assignment=True), [0, 1])
    for miss, new in ((7.0, 8.0), (8.0, 7.0)):  # above z0's d2 to A (6.2): the assignment pairs it with A
        np.testing.assert_array_equal(nn(p, tentative="after", global_assignment=True, miss_cost=miss,
                                         new_cost=new), [0, 1])


def test_global_likelihood_metric_default_miss_keeps_a_sole_gated_pair():
    """d2 + ln det S can exceed the gate; the default miss cost adds the row's largest ln det S, so a measurement
    whose one gated pair costs more than the gate still takes it (as greedy nn does)."""
    p = scene([[14.0, 0.0]], lms=[[10.0, 0.0]], pose_cov=(1.0, 1.0, 1e-6), R=1.0)  # S about 2 I: ln det S = 1.39
    cost = p.d2[0, 0] + np.log(np.linalg.det(p.S[0, 0]))
    assert p.gated[0, 0] and cost > p.gate
    assert nn(p, metric="likelihood")[0] == 0
    assert nn(p, metric="likelihood", global_assignment=True)[0] == 0
    # an explicit miss cost is taken as given
    assert nn(p, metric="likelihood", global_assignment=True, miss_cost=p.gate)[0] == CLUTTER
