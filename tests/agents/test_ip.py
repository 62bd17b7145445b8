"""Innovation projections: the paper's one-dimensional examples (Monte Carlo P(CA) against the IP and NIS bounds),
and the agent's integrity statistics on a two-dimensional scene."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.stats import multivariate_normal, norm

import agents
from agents.ip import IPSettings, ip, ip_select, ip_step
from scenes import single_frame_problem
from slam_gym.models import CartesianSensor
from slam_gym.reproduce import ip_examples

SIGMA_V = ip_examples.SIGMA_V  # measurement noise std; the state prediction variance is "inconsequential" (the paper)


def one_d(n_landmarks: int, spacing: float, samples: int = 200_000, seed: int = 0):
    """The 1-D example (Fig. 1) as ``slam-gym reproduce ip-examples`` runs it, with the ip agent's kernel (eq. 9-10,
    17-20, 4-5): the Monte Carlo P(CA) of the IP and NIS criteria and the two bounds."""
    return ip_examples.one_d(agents.make("ip"), n_landmarks, spacing, samples, seed)


def test_two_landmarks_87_percent():
    # noise chosen so that P(CA) = Phi(s / (sqrt(2) sigma_v)) = 0.87
    s = np.sqrt(2) * SIGMA_V * norm.ppf(0.87)
    r = one_d(2, s)
    assert r["mc_ip"] == pytest.approx(0.87, abs=0.005)
    assert r["same"]  # the IP and NIS criteria make the same wrong associations (the paper's Fig. 2)
    assert abs(r["ip17"] - r["mc_ip"]) < 0.01  # paper: 86.9 against 87
    assert r["ip19"] == pytest.approx(r["ip17"], abs=1e-12)  # in 1-D the permutations leave H eps unchanged
    assert r["nis"] == pytest.approx(0.26, abs=0.01)  # paper: 26
    assert r["nis"] < r["mc_ip"] - 0.5


def exact_pca_three(s):
    """P(CA) of the three-landmark example: the order of the returns must match (both adjacent gaps keep sign)."""
    cov = SIGMA_V**2 * np.array([[2.0, -1.0], [-1.0, 2.0]])  # of (v2 - v1, v3 - v2)
    return float(multivariate_normal(np.zeros(2), cov).cdf(np.array([s, s])))


def test_three_landmarks_88_percent():
    s = brentq(lambda x: exact_pca_three(x) - 0.882, 0.5, 5.0)  # the paper's 88.2 %
    r = one_d(3, s)
    assert r["mc_ip"] == pytest.approx(0.882, abs=0.005)
    assert r["same"]
    assert abs(r["ip17"] - r["mc_ip"]) < 0.01  # paper: 88 against 88.2
    assert r["ip17"] <= r["mc_ip"] + 0.003  # a lower bound (up to Monte Carlo noise)
    assert 0.25 < r["nis"] < 0.45  # paper: 35.5
    assert r["nis"] < r["mc_ip"] - 0.4


def test_ip_select_is_the_projection_argmin():
    g = np.array([1.0, -1.0])
    assert ip_select(np.array([[0.1, 0.0], [2.0, -2.0], [-1.0, 1.0]]), g) == 2


def close_pair_problem(sep=0.8):
    lms = np.array([[10.0, 0.0], [10.0, sep], [10.0, -5.0]])
    z, _, _ = CartesianSensor().measure(np.array([0.0, 0.1, 0.0]), lms)
    return single_frame_problem(np.zeros(3), np.diag([0.01, 0.09, 1e-6]), lms, np.eye(2) * 1e-4, z,
                                np.eye(2) * 0.02, sensor_model=CartesianSensor())


def test_agent_reports_per_step_integrity():
    p = close_pair_problem()
    assert p.gated[0, 1] and p.gated[1, 0]  # an ambiguous cluster
    a = agents.make("ip")
    for _ in range(3):
        d = a.act(p)
        np.testing.assert_array_equal(d, [0, 1, 2])
    st = a.stats()
    assert st["steps"] == 3 and len(st["ip_bound_per_step"]) == 3 and len(st["nis_bound_per_step"]) == 3
    assert st["ambiguous_clusters"] == 3
    ipb, nisb = st["ip_bound_per_step"][0], st["nis_bound_per_step"][0]
    assert 0.0 <= nisb < ipb <= 1.0  # the IP bound is the tighter one
    assert st["ip_bound_cumulative"] == pytest.approx(ipb**3)
    r = ip_step(p)
    assert r.ip_bound == pytest.approx(ipb) and r.clusters == 2  # {z0, z1 | A, B} and {z2 | C}


def test_wider_separation_raises_both_bounds():
    near, far = ip_step(close_pair_problem(0.8)), ip_step(close_pair_problem(1.2))
    assert far.ip_bound > near.ip_bound and far.nis_bound > near.nis_bound


def test_settings_are_validated():
    with pytest.raises(ValueError, match="IPSettings.max_hypotheses"):
        IPSettings(max_hypotheses=0)
    with pytest.raises(ValueError, match="unknown setting"):
        ip(close_pair_problem(), gate=2.0)
