"""The compiled forward (baselines.compiled) against the numpy forward it evaluates (baselines.fast), and the choice
between them (``kernels``, baselines.policy).

Tolerances. Both evaluate the same folded float32 products, in different orders (numpy's BLAS calls on whole arrays
against the kernel's own BLAS calls and loops, which may reassociate), so a logit differs by float32 rounding: about
6e-8 relative per operation, through ~10 products of up to 65 terms and two LayerNorms per block. On the shipped
checkpoints the logits reach ~15 in magnitude and differ by ~6e-6; LOGIT_ATOL = 1e-4 (with 1e-5 relative) bounds that
with a margin and is far below the gaps that decide. A decision can differ only where two options' logits are within
that rounding of each other: such near-ties are counted, not compared, and must be rare. Features are elementwise
float32 (numba's libm against numpy's SIMD sqrt, log, cos, sin, a few ulp apart): FEATURE_TOL = 1e-6.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("numba")

from baselines import fast, policy  # noqa: E402
from baselines.compiled import CompiledPolicy  # noqa: E402
from baselines.features import RIVAL_KEY  # noqa: E402
from baselines.network import MASKED_LOGIT, AssociationNet, NetConfig  # noqa: E402

from learned_obs import (K, M, near_tie, random_problem, real_deferral_problems, real_oracle_problems,  # noqa: E402
                         with_echo)

LOGIT_ATOL, LOGIT_RTOL = 1e-4, 1e-5
FEATURE_TOL = 1e-6


def _policies(seed, **cfg):
    torch.manual_seed(seed)
    net = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, **cfg))
    ref = fast.NumpyPolicy(net.cfg, net.state_dict())
    return ref, CompiledPolicy(ref)


def _assert_same_logits(got, ref):
    """Masked options exactly MASKED_LOGIT in both; the others within float32 rounding."""
    masked = ref == np.float32(MASKED_LOGIT)
    np.testing.assert_array_equal(got == np.float32(MASKED_LOGIT), masked)
    np.testing.assert_allclose(got[~masked], ref[~masked], rtol=LOGIT_RTOL, atol=LOGIT_ATOL)
    assert np.all(np.abs(ref[~masked]) < 1e8)


@pytest.mark.parametrize("cfg", [dict(d_model=16, n_heads=2, n_blocks=1), dict(d_model=16, n_heads=2, n_blocks=2),
                                 dict(d_model=32, n_heads=4, n_blocks=1),
                                 dict(d_model=16, n_heads=2, n_blocks=1, echo=True)])
def test_compiled_forward_gives_the_numpy_logits(cfg):
    """Random networks on random observations (padded measurement slots, 0 to K candidates, masked DEFER, shared
    landmarks; random echo features for an echo network), with and without a decision bias."""
    ref, comp = _policies(7, **cfg)
    bias = np.r_[np.full(K, 0.3), 0.0, -0.2, 0.1].astype(np.float32)
    kmaxes, padded = set(), 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        obs, _ = random_problem(rng)
        if cfg.get("echo"):
            obs = with_echo(obs, rng)
        inputs = ref.features(obs)
        kmaxes.add(inputs["kmax"])
        padded += inputs["meas_mask"] is not None
        for b in (None, bias):
            got = comp.forward(**inputs, bias=b)
            assert got.shape == (K + 3, M) and got.dtype == np.float32
            _assert_same_logits(got, ref.forward(**inputs, bias=b))
    assert {0, K} <= kmaxes and padded > 0


def test_twin_candidates_tie_exactly_and_the_first_is_chosen():
    """Two candidate tokens with the same features are the same token: the compiled forward gives them one logit,
    bit for bit (each token runs the same loops), and the argmax takes the first slot; masked options are never
    chosen."""
    ref, comp = _policies(3, d_model=16, n_heads=2, n_blocks=1)
    bias = np.r_[np.full(K, 50.0), 0, 0, 0].astype(np.float32)  # the candidates lead: the tie decides
    twins = 0
    for seed in range(30):
        obs, _ = random_problem(np.random.default_rng(seed))
        inputs = ref.features(obs)
        cf, pk, pi = inputs["cf"], inputs["pk"], inputs["pi"]
        rows = [i for i in range(M) if np.count_nonzero((pi == i) & (pk <= 1)) == 2]
        for i in rows:  # slot 1 gets slot 0's features; the other candidate slots are masked
            cf[(pi == i) & (pk == 1)] = cf[(pi == i) & (pk == 0)]
            inputs["allowed"][2: inputs["kmax"], i] = False
        got = comp.forward(**inputs, bias=bias).T
        _assert_same_logits(got, ref.forward(**inputs, bias=bias).T)
        for i in rows:
            assert got[i, 0] == got[i, 1]
            assert got[i].argmax() == 0
            twins += 1
        allowed = np.concatenate([inputs["allowed"][: inputs["kmax"]],
                                  np.zeros((K - inputs["kmax"], M), bool), inputs["allowed"][inputs["kmax"]:]]).T
        assert np.all(allowed[np.arange(M), got.argmax(1)])  # never a masked option
    assert twins >= 5


@pytest.fixture(scope="module")
def oracle_problems():
    return real_oracle_problems()


def test_compiled_problem_inputs_are_the_numpy_ones(oracle_problems):
    """The compiled inputs straight from a problem are the reference's: the same candidates, slots, masks and
    columns exactly, the features within float32 rounding."""
    ref, comp = _policies(0, d_model=16, n_heads=2, n_blocks=1)
    rivals = 0
    for problem in oracle_problems:
        want, want_cols = ref.problem_inputs(problem)
        got, got_cols = comp.problem_inputs(problem)
        np.testing.assert_array_equal(got_cols, want_cols)
        assert got["kmax"] == want["kmax"]
        for key in ("pk", "pi", "allowed"):
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)
        for key in ("cf", "mf"):
            assert got[key].dtype == np.float32 and got[key].shape == want[key].shape
            np.testing.assert_allclose(got[key], want[key], rtol=FEATURE_TOL, atol=FEATURE_TOL, err_msg=key)
        rivals += int(np.any(want["cf"][:, 8:10] > 0))
    assert rivals > 0  # the rival counts were exercised


def test_compiled_problem_inputs_carry_the_echo_features():
    """An echo network's compiled inputs: the reference's, echo features included, on problems with two frames
    pending."""
    ref, comp = _policies(0, d_model=16, n_heads=2, n_blocks=1, echo=True)
    echoed = 0
    for problem in real_deferral_problems():
        want, _ = ref.problem_inputs(problem)
        got, _ = comp.problem_inputs(problem)
        for key in ("pk", "pi", "allowed"):
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)
        assert got["mf"].shape == want["mf"].shape == (min(problem.n_measurements, M), 8 + 2 + 7)
        np.testing.assert_allclose(got["mf"], want["mf"], rtol=FEATURE_TOL, atol=FEATURE_TOL)
        np.testing.assert_array_equal(got["mf"][:, 8:10], want["mf"][:, 8:10])  # the compiled pairs: the same values
        _assert_same_logits(comp.problem_logits(problem)[0], ref.forward(**want).T)
        echoed += int(np.any(want["mf"][:, 8] > 0))
    assert echoed >= 5


def test_compiled_echo_features_are_the_numpy_ones():
    """The echo features with their pairs compiled equal the reference's value for value: on problems with two frames
    pending, and on a clutter-0.1 rollout that defers (about a hundred pending, more than the slots: only the first
    M are featured), for several slot counts."""
    import gymnasium as gym

    from baselines.compiled import echo_features as compiled_echo
    from baselines.features import echo_features
    from slam_gym.problem import CLUTTER, DEFER, Decisions

    problems = list(real_deferral_problems())
    env = gym.make("SlamGym/MdaDense-v0", clutter_density=0.1, episode_steps=6).unwrapped
    env.reset(seed=3)
    for t in range(5):  # defer what can be deferred, so that two frames are pending
        p = env.problem
        problems.append(p)
        env.step(Decisions(np.where(p.can_defer, DEFER, CLUTTER)))
    assert max(p.n_measurements for p in problems) > 100
    echoed = 0
    for p in problems:
        for slots in (M, 192):
            want = echo_features(p, slots)
            got = compiled_echo(p, slots)
            assert got.dtype == want.dtype == np.float32 and got.shape == want.shape == (slots, 2)
            np.testing.assert_array_equal(got, want)
            echoed += int(np.count_nonzero(want[:, 0] > 0))
    assert echoed > 50  # echoes were found, not only the empty default


def test_compiled_echo_pairs_leave_out_degenerate_pairs_as_numpy_does():
    """The two pair functions on made-up points: three frames, near and far pairs, and points whose covariance is
    zero (det S = 0 for a pair of two of them: left out by both, the row's minimum then 2)."""
    from baselines.compiled import _echo_pairs
    from baselines.features import CLAMP, echo_pairs

    rng = np.random.default_rng(5)
    n = 40
    m = rng.normal(scale=2.0, size=(n, 2))
    m[20:] = m[:20] + rng.normal(scale=0.05, size=(20, 2))  # echoes of the first 20
    A = rng.normal(size=(n, 2, 2))
    C = A @ np.swapaxes(A, 1, 2) * 0.05 + 0.01 * np.eye(2)
    C[[3, 25, 30]] = 0.0  # 30 with 25: det S = 0
    m[36:] += 1000.0  # far from every other frame's points: no echo, the minimum clipped to 2
    frames = np.repeat(np.arange(3), [15, 15, 10])
    want = np.zeros((n + 4, 2), np.float32)
    want[:, 1] = 2.0
    got = want.copy()
    echo_pairs(m, C, frames, 9.21, CLAMP, want)
    _echo_pairs(m, C, frames, 9.21, CLAMP, got)
    np.testing.assert_array_equal(got, want)
    assert np.count_nonzero(want[:n, 0] > 0) > 10
    assert np.all(want[36:n] == [0.0, 2.0]) and np.all(want[n:] == [0.0, 2.0])


def test_ties_of_d2_go_to_the_lower_column():
    """Exact d2 ties among a measurement's gated landmarks: the lower column first, the first K kept (as the
    reference's stable sort)."""
    from baselines.compiled import problem_features

    L = 7
    D = np.array([[3.0, 1.0, 3.0, 1.0, 20.0, 1.0, 3.0], [np.nan, np.inf, 9.21, 0.0, 0.0, 5.0, 0.0]])
    n = 2
    S = np.tile(np.eye(2), (n, L, 1, 1))
    out = problem_features(D, 9.21, S, np.zeros((n, L, 2)), np.ones(L, bool), np.ones((n, 2)), np.zeros(n, np.int64),
                           0, np.ones(n, bool), np.eye(3), np.arange(3), n, 4, 64, 9.21, 20.0, 2, 1e6,
                           np.zeros((n, 0), np.float32))
    cols = out[-1]
    np.testing.assert_array_equal(cols, [[1, 3, 5, 0], [3, 4, 6, 5]])
    assert out[3] == 4


@pytest.mark.parametrize("name,checkpoint,env_id,kw,steps", [
    ("learned-imitation", "MdaDense", "SlamGym/MdaDense-v0", dict(clutter_density=0.03), 300),
    ("learned-ppo", "MdaDense", "SlamGym/MdaDense-v0", dict(clutter_density=0.03), 300),
    ("learned-ppo", "MdaDynamic", "SlamGym/MdaDynamic-v0", {}, 100),
    ("learned-imitation", "imitation_defer_MdaDynamic.pt", "SlamGym/MdaDynamic-v0", {}, 100),
])
def test_shipped_checkpoints_decide_as_the_numpy_forward_over_whole_episodes(name, checkpoint, env_id, kw, steps):
    """The numpy forward plays a whole episode; on every problem the compiled agent gives the same logits (within
    rounding), the same masked options and the same decisions (the full rule: argmax under the mask, one landmark
    per frame), except where a near-tie leaves the order to rounding, which must be rare."""
    import gymnasium as gym

    import agents
    from slam_gym import Decisions

    from baselines.agent import CHECKPOINT_DIR

    if checkpoint.endswith(".pt"):  # a shipped checkpoint that no scenario name resolves to
        checkpoint = str(CHECKPOINT_DIR / checkpoint)
    ref = agents.make(name, checkpoint=checkpoint, kernels="numpy")
    comp = agents.make(name, checkpoint=checkpoint, kernels="numba")
    assert (ref.kernels, comp.kernels) == ("numpy", "numba")
    env = gym.make(env_id, episode_steps=steps, **kw).unwrapped
    env.reset(seed=10003)
    compared = near = 0
    for _ in range(steps):
        problem = env.problem
        s_ref, c_ref = ref.scores(problem)
        s_got, c_got = comp.scores(problem)
        np.testing.assert_array_equal(c_got, c_ref)
        _assert_same_logits(s_got, s_ref)
        d_ref = ref.act(problem)
        if s_ref.shape[0] and near_tie(s_ref):
            near += 1
        else:
            np.testing.assert_array_equal(comp.act(problem), d_ref)
            compared += 1
        env.step(Decisions(d_ref))
    assert compared >= 0.97 * steps, (compared, near)


def test_make_policy_choices():
    """"numpy" is the reference, "numba" and "auto" (numba imports here) the compiled forward; anything else is
    refused."""
    net = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, d_model=16, n_heads=2, n_blocks=1))
    sd = net.state_dict()
    assert type(policy.make_policy(net.cfg, sd, "numpy")) is fast.NumpyPolicy
    assert type(policy.make_policy(net.cfg, sd, "numba")) is CompiledPolicy
    assert type(policy.make_policy(net.cfg, sd)) is CompiledPolicy
    for bad in ("torch", None, 1):
        with pytest.raises(ValueError, match="kernels must be one of"):
            policy.make_policy(net.cfg, sd, bad)


def test_without_numba_auto_falls_back_to_the_numpy_forward(monkeypatch):
    """Where numba does not import, "auto" plays the numpy forward with one warning and "numba" raises ImportError;
    the agent plays the same decisions on the reference."""
    import agents

    net = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, d_model=16, n_heads=2, n_blocks=1))
    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(policy, "_warned", False)
    with pytest.warns(RuntimeWarning, match="numba does not import"):
        pol = policy.make_policy(net.cfg, net.state_dict(), "auto")
    assert type(pol) is fast.NumpyPolicy
    with pytest.raises(ImportError, match='kernels="numba" needs numba'):
        policy.make_policy(net.cfg, net.state_dict(), "numba")
    agent = agents.make("learned-ppo")  # "auto", warned once already
    assert agent.kernels == "numpy"
    monkeypatch.undo()
    problem = real_oracle_problems(5)[-1]
    np.testing.assert_array_equal(agent.act(problem), agents.make("learned-ppo").act(problem))


def test_agent_kernels_argument_is_checked():
    import agents

    with pytest.raises(ValueError, match="kernels must be one of"):
        agents.make("learned-ppo", kernels="fast")
    with pytest.raises(ValueError, match="applies to backend='numpy'"):
        agents.make("learned-ppo", backend="torch", kernels="numba")
    assert agents.make("learned-ppo", backend="torch").kernels is None


def test_compiled_decision_rule_is_the_numpy_rule(oracle_problems):
    """The compiled rule (argmax under the mask, one landmark per frame by the greedy claim) gives the numpy rule's
    decisions on the same scores, exactly: the shipped checkpoint's scores, and random scores that make many
    measurements claim shared landmarks (with exact ties between rows and between options)."""
    import agents
    from baselines.compiled import decide
    from slam_gym.problem import CLUTTER, DEFER, NEW

    agent = agents.make("learned-ppo", kernels="numba")
    rng = np.random.default_rng(5)
    conflicts = 0
    for problem in oracle_problems:
        scores, cols = agent.scores(problem)
        n = scores.shape[0]
        mixes = [scores]
        for _ in range(3):
            rand = rng.integers(-2, 3, scores.shape).astype(np.float32)  # small integers: exact ties
            rand[:, :K] += 2.0  # prefer the landmarks: conflicts
            rand[scores <= np.float32(MASKED_LOGIT)] = np.float32(MASKED_LOGIT)
            mixes.append(rand)
        for s in mixes:
            want = agent.decide_reference(problem, s, cols)
            got = decide(s, cols, problem.z_frame, problem.landmark_ids, problem.can_defer, problem.n_measurements,
                         NEW, CLUTTER, DEFER)
            np.testing.assert_array_equal(got, want)
            best = s.argmax(1) if n else np.zeros(0, int)
            lm = best < K
            conflicts += int(lm.sum()) - int((want[:n][lm] >= 0).sum())
    assert conflicts > 20  # the fall-back to the next option was exercised
