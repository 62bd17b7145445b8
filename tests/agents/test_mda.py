"""MDA: the relaxed program against the exact 0-1 program, the costs against independent formulas, the deferral
protocol, the paper's Fig. 8 story (a moving object's return in an occluded landmark's gate), and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import agents
import agents.mda as mda_module
import agents.mda_lp as mda_lp
from agents.jcbb import jcbb
from agents.mda import MDASettings, mda, mda_program, solve_program
from agents.nn import nn
from scenes import env_problems, make_problem, single_frame_problem
from slam_gym.models import CartesianSensor
from slam_gym.problem import CLUTTER, DEFER, NEW

PD = 0.9


# ---- the relaxation against the exact program ----------------------------------------------------------------
@pytest.fixture(scope="module")
def programs():
    out = []
    for env_id, kw in (("SlamGym/MdaDense-v0", dict(clutter_density=0.03)),
                       ("SlamGym/MdaCircle-v0", dict(clutter_density=0.08, control_noise=(1.0, 0.1)))):
        for p in env_problems(env_id, 40, seed=2, agent_name="mda", **kw):
            for window in (2, 3):
                prog = mda_program(p, window=window)
                if prog.n_variables:
                    out.append((p, window, prog))
    return out


def test_lp_with_integral_optimum_equals_milp(programs):
    integral = 0
    for p, window, prog in programs:
        eta, f_lp, ok = solve_program(prog)
        eta_i, f_ip, ok_i = solve_program(prog, integral=True)
        assert ok and ok_i
        assert f_lp <= f_ip + 1e-7 * max(1.0, abs(f_ip))  # a relaxation never does worse
        if np.all(np.abs(eta - np.round(eta)) < 1e-6):
            integral += 1
            assert f_lp == pytest.approx(f_ip, rel=1e-9, abs=1e-9)
            # and the decisions agree: the LP's point is an optimum of the 0-1 program
            np.testing.assert_array_equal(mda(p, window=window), mda(p, window=window, fractional="milp"))
    assert integral >= 0.9 * len(programs) and len(programs) >= 40


def test_solvers_agree_on_the_scenes(programs):
    """The decomposed solver, HiGHS on the whole program and the cvxpy formulation give the same optimum on every
    scene (the env rollouts above and the hand-built scenes below); where it is integral, it is the MILP's. (Every
    optimum here is unique: an interior-point solver would return the middle of a tied face.)"""
    hand = [two_frame_scene(), fig8_problems()[1], contested_problem()]
    progs = [prog for _, _, prog in programs] + [mda_program(p, window=1 if p.n_measurements == 1 else 2)
                                                 for p in hand]
    check_cvxpy = mda_lp.cvxpy_available()
    for prog in progs:
        x_h, f_h, ok_h = solve_program(prog, solver="highs")
        x_d, f_d, ok_d = solve_program(prog, solver="decomposed")
        assert ok_h and ok_d
        assert f_d == pytest.approx(f_h, abs=1e-6)  # costs of order 10, HiGHS's tolerances 1e-7
        np.testing.assert_allclose(x_d, x_h, atol=1e-6)
        if check_cvxpy:
            x_c, f_c, ok_c = solve_program(prog, solver="cvxpy")
            assert ok_c and f_c == pytest.approx(f_h, rel=1e-6, abs=1e-6)  # Clarabel's gap: 1e-8 relative
            np.testing.assert_allclose(x_c, x_h, atol=mda_lp.CVXPY_ROUND)
        if np.all(np.abs(x_h - np.round(x_h)) < 1e-6):
            x_i, f_i, _ = solve_program(prog, integral=True)
            np.testing.assert_array_equal(np.round(x_h), x_i)


def test_cvxpy_solver_option_decides_alike():
    pytest.importorskip("cvxpy")
    for p in env_problems("SlamGym/MdaCircle-v0", 12, seed=6, agent_name="mda", clutter_density=0.08):
        np.testing.assert_array_equal(mda(p, solver="cvxpy"), mda(p))


def test_constraints_are_the_papers(programs):
    for p, window, prog in programs[:20]:
        V = prog.n_variables
        # each feature in exactly one sequence (eq. 10 / 67); the all-dummy sequence always exists
        assert np.allclose(prog.b_eq, 1.0)
        assert prog.A_eq.sum() == V
        for t in np.unique(prog.feature):
            assert np.any((prog.feature == t) & np.all(prog.sequence < 0, axis=1))
        # every sequence respects the validation matrices (eq. 33-36)
        for v in range(V):
            for i in prog.sequence[v][prog.sequence[v] >= 0]:
                assert p.gated[i, prog.feature[v]]


# ---- costs (eq. 37-42, 53) -----------------------------------------------------------------------------------
def two_frame_scene(sensor=None, offset=0.0):
    """State [current pose, clone of the previous frame, landmark A, landmark B]; one measurement per frame of A."""
    sm = sensor or CartesianSensor()
    Pk = np.diag([0.09, 0.09, 4e-4])
    Q = np.diag([1e-4, 1e-4, 1e-6])
    x = np.concatenate([[0.3, 0.0, 0.0], [0.0, 0.0, 0.0], [10.0, 0.0], [10.0, 4.0]])
    P = np.zeros((10, 10))
    P[0:3, 0:3] = Pk + Q
    P[3:6, 3:6] = Pk
    P[0:3, 3:6] = P[3:6, 0:3] = Pk
    P[6:8, 6:8] = P[8:10, 8:10] = np.eye(2) * 2.5e-3
    lm = np.array([[10.0, 0.0], [10.0, 4.0]])
    z_prev = sm.measure(x[3:6], lm[:1])[0] + np.array([0.0, offset])
    z_cur = sm.measure(x[0:3], lm[:1])[0]
    R = np.diag([0.01, 0.01]) if isinstance(sm, CartesianSensor) else np.diag([0.01, np.deg2rad(0.5) ** 2])
    return make_problem(x, P, {1: np.arange(3), 0: np.arange(3, 6)}, [[6, 7], [8, 9]],
                        np.concatenate([z_prev, z_cur]), [0, 1], 1, R, sensor_model=sm, p_detect=PD,
                        clutter_density=0.01)


def _cost_of(prog, t, seq):
    hit = np.flatnonzero((prog.feature == t) & np.all(prog.sequence == np.asarray(seq), axis=1))
    assert hit.size == 1
    return prog.cost[hit[0]]


def test_costs_equal_the_joint_gaussian_for_a_linear_sensor():
    p = two_frame_scene()
    prog = mda_program(p)
    lam = 0.01  # Cartesian: V_s = 1 / clutter density
    nu0, S0 = p.innovation[0, 0], p.S[0, 0]
    nu1, S1 = p.innovation[1, 0], p.S[1, 0]

    def logn(nu, S):
        return -0.5 * nu @ np.linalg.solve(S, nu) - 0.5 * np.log(np.linalg.det(2 * np.pi * S))

    assert _cost_of(prog, 0, [-1, -1]) == pytest.approx(-2 * np.log(1 - PD))  # eq. 37
    assert _cost_of(prog, 0, [0, -1]) == pytest.approx(-np.log(PD * (1 - PD) / lam) - logn(nu0, S0))  # eq. 38-39
    assert _cost_of(prog, 0, [-1, 1]) == pytest.approx(-np.log(PD * (1 - PD) / lam) - logn(nu1, S1))  # eq. 40-41
    # eq. 42 with eq. 53: L(z0) L(z1 | z0) is the joint Gaussian of the two innovations (linear models)
    nu, S = p.joint_innovation([(0, 0), (1, 0)])
    assert _cost_of(prog, 0, [0, 1]) == pytest.approx(-2 * np.log(PD / lam) - logn(nu, S), rel=1e-10)


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_second_frame_likelihood_is_update_then_predict(kernels):
    """Eq. 43-53 done on the whole state: EKF update with z0, predict z1 at the updated mean (range-bearing), by the
    numpy enumeration and by the compiled one."""
    from slam_gym.models import RangeBearingSensor

    sm = RangeBearingSensor()
    p = two_frame_scene(sm, offset=0.01)
    prog = mda_program(p, kernels=kernels)
    x, P = p.state_mean.copy(), p.state_cov.copy()
    Hf = np.zeros((2, x.size))
    Hf[:, 3:6] = p.H_pose[0, 0]
    Hf[:, 6:8] = p.H_landmark[0, 0]
    S0 = Hf @ P @ Hf.T + p.R
    K = P @ Hf.T @ np.linalg.inv(S0)
    x1 = x + K @ p.innovation[0, 0]
    P1 = P - K @ S0 @ K.T
    zp, Hx, Hm = sm.measure(x1[0:3], x1[6:8][None])
    H2 = np.zeros((2, x.size))
    H2[:, 0:3] = Hx[0]
    H2[:, 6:8] = Hm[0]
    S2 = H2 @ P1 @ H2.T + p.R
    nu2 = sm.residual(p.z[1][None], zp)[0]
    ll2 = -0.5 * nu2 @ np.linalg.solve(S2, nu2) - 0.5 * np.log(np.linalg.det(2 * np.pi * S2))
    ll1 = -0.5 * p.d2[0, 0] - 0.5 * np.log(np.linalg.det(2 * np.pi * p.S[0, 0]))
    lam = 0.01 * p.z[:, 0]
    expected = -np.log(PD / lam[0]) - np.log(PD / lam[1]) - ll1 - ll2
    assert _cost_of(prog, 0, [0, 1]) == pytest.approx(expected, rel=1e-9)


def _same_program(a, b):
    np.testing.assert_array_equal(a.feature, b.feature)  # the same variables, in the same order
    np.testing.assert_array_equal(a.sequence, b.sequence)
    # the costs summed in the kernel's order, its 2 x 2 inverses in closed form: equal to rounding
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-9, atol=1e-9)


def test_compiled_enumeration_equals_the_reference(programs):
    assert any(w == 3 for _, w, _ in programs)  # three-frame windows: two EKF updates along a sequence
    for p, window, _ in programs:
        _same_program(mda_program(p, window=window, kernels="numpy"), mda_program(p, window=window, kernels="numba"))


def test_compiled_mda_decides_as_the_reference_in_clutter():
    probs = env_problems("SlamGym/MdaDense-v0", 40, seed=4, agent_name="mda", clutter_density=0.2)
    a, b = agents.make("mda", kernels="numpy"), agents.make("mda", kernels="numba")
    big = differ = 0
    for p in probs:
        _same_program(mda_program(p, kernels="numpy"), mda_program(p, kernels="numba"))
        differ += not np.array_equal(a.act(p), b.act(p))
        big += mda_program(p).n_variables > 60
    assert big >= 10
    # costs within 1e-12 of each other change a decision only through an LP tie within that rounding (none in
    # these problems when this was written)
    assert differ <= len(probs) // 20


def test_too_large_a_program_falls_back_alike():
    probs = env_problems("SlamGym/MdaDense-v0", 20, seed=4, agent_name="mda", clutter_density=0.1)
    a = agents.make("mda", kernels="numpy", max_variables=8)
    b = agents.make("mda", kernels="numba", max_variables=8)
    for p in probs:
        a.act(p)
        b.act(p)
    # the size check counts variables, which the two enumerations make alike (test above)
    assert a.stats()["fallback_steps"] == b.stats()["fallback_steps"] > 0


# ---- the deferral protocol -----------------------------------------------------------------------------------
def test_decides_the_previous_frame_and_defers_the_current_one():
    import gymnasium as gym

    from slam_gym.problem import Decisions

    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=30)
    base = env.unwrapped
    env.reset(seed=4)
    agent = agents.make("mda")
    done = False
    while not done:
        p = base.problem
        d = agent.act(p)
        # the current frame waits for the next, except on the last frame, where nothing may wait
        np.testing.assert_array_equal(d == DEFER, (p.z_age == 0) & (p.frame < 29))
        _, _, done, _, _ = env.step(Decisions(d))
    assert agent.stats()["lp_solves"] > 0


def test_window_one_is_single_frame_and_window_three_waits_two_frames():
    probs = env_problems("SlamGym/MdaCircle-v0", 12, seed=1, agent_name="mda")
    for p in probs:
        assert not np.any(mda(p, window=1) == DEFER)
    probs3 = env_problems("SlamGym/MdaCircle-v0", 12, seed=1, agent_name="mda", agent_kwargs={"window": 3})
    assert max(int(p.z_age.max()) for p in probs3 if p.n_measurements) == 2
    for p in probs3:
        d = mda(p, window=3)
        np.testing.assert_array_equal(d == DEFER, (p.z_age < 2) & p.can_defer)


def test_tentative_landmarks_are_deleted_under_deferral():
    """Regression: with every frame deferred, clutter-born tentative landmarks must still be deleted when missed."""
    import gymnasium as gym

    from slam_gym.evaluation import run_episode

    env = gym.make("SlamGym/MdaCircle-v0", episode_steps=60, clutter_density=0.05)
    run_episode(env, agents.make("mda"), seed=0)
    b = env.unwrapped.backend
    # about 30 clutter returns a frame start tentative landmarks; those of the last decided frame are not judged
    # yet, and those that left the field of view before they could be missed are kept (for every agent)
    zp = b.sensor_model.measure(b.pose, b.landmark_means)[0]
    old = ~b.lm_confirmed & (b.lm_born < b.frame - 1) & b.sensor.contains(zp)
    assert old.sum() <= 3


# ---- the Fig. 8 story ----------------------------------------------------------------------------------------
def fig8_problems():
    """Landmark A mapped; in frame k it is occluded and a moving object returns M2 inside A's gate; in frame k+1
    A is seen again where the map predicts it. Returns the problem at step k (frame k alone) and at step k+1
    (frame k deferred, frame k+1 current)."""
    from slam_gym.models import RangeBearingSensor

    sm = RangeBearingSensor()
    Pk = np.diag([0.09, 0.09, 4e-4])
    R = np.diag([0.01, np.deg2rad(0.5) ** 2])
    A = np.array([10.0, 0.0])
    M2 = sm.measure(np.zeros(3), A[None])[0] + np.array([0.0, 0.06])  # 0.6 m to the side of A, inside its gate
    # step k: state [pose_k, A]
    xk = np.concatenate([np.zeros(3), A])
    Pk_full = np.zeros((5, 5))
    Pk_full[:3, :3] = Pk
    Pk_full[3:, 3:] = np.eye(2) * 2.5e-3
    p_k = make_problem(xk, Pk_full, {0: np.arange(3)}, [[3, 4]], M2, [0], 0, R, sensor_model=sm)
    # step k+1: state [pose_k+1, clone_k, A]
    x = np.concatenate([[0.3, 0.0, 0.0], np.zeros(3), A])
    P = np.zeros((8, 8))
    P[:3, :3] = Pk + np.diag([1e-4, 1e-4, 1e-6])
    P[3:6, 3:6] = P[:3, 3:6] = P[3:6, :3] = Pk
    P[6:, 6:] = np.eye(2) * 2.5e-3
    zA = sm.measure(x[:3], A[None])[0]
    p_k1 = make_problem(x, P, {1: np.arange(3), 0: np.arange(3, 6)}, [[6, 7]], np.concatenate([M2, zA]),
                        [0, 1], 1, R, sensor_model=sm)
    return p_k, p_k1


def test_fig8_moving_object_fools_nn_and_jcbb_not_mda():
    p_k, p_k1 = fig8_problems()
    assert p_k.gated[0, 0] and p_k1.gated[0, 0]
    assert nn(p_k)[0] == 0 and jcbb(p_k)[0] == 0  # single-frame methods take M2 for A
    assert mda(p_k, window=1)[0] == 0  # so does the single-frame assignment
    np.testing.assert_array_equal(mda(p_k1), [CLUTTER, DEFER])  # two frames: M2 is spurious, A waits


# ---- bad input -----------------------------------------------------------------------------------------------
def contested_problem():
    """One measurement between two mapped landmarks 0.3 m apart (nearer the first), inside both gates, decided at
    once (window 1): each landmark's cheapest sequence takes it, so the per-feature minima conflict."""
    return single_frame_problem(np.zeros(3), np.eye(3) * 1e-4, np.array([[10.0, 0.0], [10.0, 0.3]]), np.eye(2) * 0.01,
                                np.array([[10.0, 0.1]]), np.eye(2) * 0.01, sensor_model=CartesianSensor(),
                                max_deferral=0)


@pytest.mark.parametrize("solver", ["highs", "decomposed"])
def test_solver_failure_falls_back(monkeypatch, solver):
    class Failed:
        status, x, fun = 2, None, None

    p = contested_problem()
    assert np.all(p.gated) and agents.make("mda", solver=solver).act(p)[0] == 0
    monkeypatch.setattr(mda_lp, "linprog", lambda *a, **k: Failed())
    monkeypatch.setattr(mda_lp, "_simplex", lambda *a, **k: None)  # the decomposed path's simplex gives up too
    a = agents.make("mda", solver=solver)
    d = a.act(p)
    assert d.shape == (1,) and d[0] in (0, 1, CLUTTER)
    assert a.stats()["solver_failures"] == 1


def test_fractional_rule_marginal_above_half():
    _, p = fig8_problems()
    prog = mda_program(p)
    eta = np.zeros(prog.n_variables)
    take = np.flatnonzero(np.all(prog.sequence == [0, 1], axis=1))[0]
    dummy = np.flatnonzero(np.all(prog.sequence == [-1, -1], axis=1))[0]
    for w, expected in ((0.6, 0), (0.5, CLUTTER), (0.4, CLUTTER)):
        eta[:] = 0
        eta[take], eta[dummy] = w, 1 - w
        m = mda_module._marginals(prog, eta, np.array([0]))
        assert m[0] == (0, pytest.approx(w))
        assert (m[0][0] if m[0][1] > 0.5 else CLUTTER) == expected


def test_settings_are_validated():
    with pytest.raises(ValueError, match="MDASettings.window"):
        MDASettings(window=0)
    with pytest.raises(ValueError, match="MDASettings.fractional"):
        MDASettings(fractional="round")
    with pytest.raises(ValueError, match="MDASettings.p_detect"):
        MDASettings(p_detect=1.0)
    with pytest.raises(ValueError, match="MDASettings.solver"):
        MDASettings(solver="simplex")
    with pytest.raises(ValueError, match="MDASettings.kernels"):
        MDASettings(kernels="fast")



def test_cvxpy_solver_needs_cvxpy(monkeypatch):
    monkeypatch.setattr(mda_lp, "cvxpy_available", lambda: False)
    with pytest.raises(ImportError, match=r"MDASettings.solver='cvxpy' needs cvxpy: pip install 'slam-gym\[cvxpy\]'"):
        MDASettings(solver="cvxpy")


def test_second_frame_support_comes_from_unassociated_later_measurements():
    """With new_needs_second_frame, a NEW needs a later measurement compatible with the landmark it would start that
    the program leaves unassociated; a later return the program gives to a mapped feature does not count."""
    from agents.mda import _marginals, _second_frame_support

    checked = 0
    for p in env_problems("SlamGym/MdaDense-v0", 25, seed=0, agent_name="mda",
                          agent_kwargs=dict(new_needs_second_frame=True), clutter_density=0.1):
        if not p.n_landmarks or np.unique(p.z_frame).size != 2:
            continue
        d = mda(p, new_needs_second_frame=True)
        prog = mda_program(p)
        eta, _, ok = solve_program(prog)
        assert ok
        later_all = np.flatnonzero(d == DEFER)
        taken = {j for j, (t, w) in _marginals(prog, eta, later_all).items() if w > 0.5 and t >= 0}
        free = np.array([j for j in later_all if j not in taken], dtype=np.int64)
        for i in np.flatnonzero(d == NEW):
            later = free[p.z_frame[free] > p.z_frame[i]]
            if later_all[p.z_frame[later_all] > p.z_frame[i]].size:  # (no later frame, as on the last: kept)
                assert _second_frame_support(p, int(i), later)
                checked += 1
    assert checked > 50
