"""Innovation projections: the paper's one-dimensional examples (Monte Carlo P(CA) against the IP and NIS bounds),
and the agent's integrity statistics on a two-dimensional scene."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.stats import multivariate_normal, norm

import agents
from agents.ip import IPSettings, ip, ip_bound, ip_direction, ip_select, ip_step, nis_bound
from scenes import single_frame_problem
from slam_gym.models import CartesianSensor

SIGMA_V = 1.0  # measurement noise std; the state prediction variance is "inconsequential" (the paper): 1.0 here
P_STATE = 1.0


def one_d(n_landmarks: int, spacing: float, samples: int = 200_000, seed: int = 0):
    """The 1-D example (Fig. 1): a sensor at x on a line ranges to equally spaced landmarks p_j; z_j = p_j - x + v_j,
    h(x_bar) = p - x_bar with x_bar = x + eps. Returns the Monte Carlo P(CA) of the IP and NIS criteria, the IP
    bound (eq. 17-20, and eq. 19 with the prediction), and the NIS bound (eq. 4-5, m = 1 state)."""
    rng = np.random.default_rng(seed)
    p = spacing * np.arange(n_landmarks)
    h = p[:, None]  # h(x) at x = 0, (k, 1)
    perms = np.array(list(itertools.permutations(range(n_landmarks))))  # identity first: the correct association
    wrong = perms[1:]
    V = SIGMA_V**2 * np.eye(n_landmarks)
    H = -np.ones((n_landmarks, 1))
    Y = V + P_STATE * H @ H.T
    g = ip_direction(wrong, h, Y)  # eq. 9-10 with the reference ordering
    eps = rng.normal(0.0, np.sqrt(P_STATE), samples)
    z = p[None, :] + rng.normal(0.0, SIGMA_V, (samples, n_landmarks))
    hb = p[None, :] - eps[:, None]
    gam = np.stack([z[:, q] - hb for q in perms], axis=1)  # (samples, hypotheses, k): A_i z - h(x_bar)
    ip_choice = np.argmin(gam @ g, axis=1)
    Yi = np.linalg.inv(Y)
    nis_choice = np.argmin(np.einsum("sqa,ab,sqb->sq", gam, Yi, gam), axis=1)
    return {
        "mc_ip": float(np.mean(ip_choice == 0)),
        "mc_nis": float(np.mean(nis_choice == 0)),
        "same": bool(np.all(ip_choice == nis_choice)),
        "ip17": ip_bound(wrong, g, h, V)[0],
        "ip19": ip_bound(wrong, g, h, Y)[0],
        "nis": nis_bound(wrong, h, Y, n_states=1),
    }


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
