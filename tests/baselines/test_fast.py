"""The numpy forward (what the agents play with) against the torch network it mirrors."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from baselines.fast import NumpyPolicy  # noqa: E402
from baselines.network import AssociationNet, NetConfig, obs_to_torch  # noqa: E402

from learned_obs import (K, M, near_tie, random_problem, real_deferral_problems, real_oracle_problems,  # noqa: E402
                         with_echo)


@pytest.mark.parametrize("echo", [False, True])
@pytest.mark.parametrize("n_blocks", [1, 2])
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_numpy_forward_matches_torch(n_blocks, echo, seed):
    torch.manual_seed(seed % 997)
    net = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, d_model=16, n_heads=2, n_blocks=n_blocks,
                                   echo=echo))
    net.eval()
    rng = np.random.default_rng(seed)
    obs, _ = random_problem(rng)
    if echo:
        obs = with_echo(obs, rng)
    with torch.no_grad():
        ref = net(obs_to_torch(obs))[0][0].numpy()
    got = NumpyPolicy(net.cfg, net.state_dict()).logits(obs)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(got.argmax(1), ref.argmax(1))


@pytest.fixture(scope="module")
def real_problems():
    return real_oracle_problems()


def test_problem_inputs_equal_the_observation_path(real_problems):
    """The agents' inputs straight from the problem's gated pairs are the observation's (encode_observation +
    rival_features), value for value."""
    from baselines.features import RIVAL_KEY, rival_features
    from slam_gym.observation import encode_observation

    pol = NumpyPolicy(NetConfig(max_measurements=64, n_candidates=4, d_model=16, n_heads=2, n_blocks=1),
                      AssociationNet(NetConfig(max_measurements=64, n_candidates=4, d_model=16, n_heads=2,
                                               n_blocks=1)).state_dict())
    shared = 0
    for problem in real_problems:
        obs, cols = encode_observation(problem, 64, 4)
        obs[RIVAL_KEY] = rival_features(obs, cols)
        n = min(problem.n_measurements, 64)
        short = {k: (v if k in ("pose_std", "map_size") else v[:n]) for k, v in obs.items()}
        ref = pol.features(short)
        got, got_cols = pol.problem_inputs(problem)
        np.testing.assert_array_equal(got_cols, cols[:n])
        assert got["kmax"] == ref["kmax"]
        for key in ("cf", "pk", "pi", "mf", "allowed"):
            np.testing.assert_array_equal(got[key], ref[key], err_msg=key)
        shared += int(np.any(obs[RIVAL_KEY] > 0))
    assert shared > 0  # the rival counts were exercised


@pytest.fixture(scope="module")
def deferral_problems():
    return real_deferral_problems()


def test_problem_inputs_with_echo_equal_the_observation_path(deferral_problems):
    """With an echo network the inputs from the problem carry the echo features of the observation wrapper
    (features.echo_features) value for value, on problems with two frames pending."""
    from baselines.features import ECHO_KEY, RIVAL_KEY, echo_features, rival_features
    from slam_gym.observation import encode_observation

    cfg = NetConfig(max_measurements=64, n_candidates=4, d_model=16, n_heads=2, n_blocks=1, echo=True)
    pol = NumpyPolicy(cfg, AssociationNet(cfg).state_dict())
    echoed = 0
    for problem in deferral_problems:
        obs, cols = encode_observation(problem, 64, 4)
        obs[RIVAL_KEY] = rival_features(obs, cols)
        obs[ECHO_KEY] = echo_features(problem, 64)
        n = min(problem.n_measurements, 64)
        short = {k: (v if k in ("pose_std", "map_size") else v[:n]) for k, v in obs.items()}
        ref = pol.features(short)
        got, _ = pol.problem_inputs(problem)
        np.testing.assert_array_equal(got["mf"], ref["mf"])
        assert got["mf"].shape == (n, 8 + 2 + 7)
        np.testing.assert_array_equal(got["mf"][:, 8:10], obs[ECHO_KEY][:n])
        echoed += int(np.any(obs[ECHO_KEY][:n, 0] > 0))
    assert echoed >= 5  # echoes were found (a landmark's first return seen again)


def test_an_echo_network_refuses_inputs_without_the_echo_features():
    cfg = NetConfig(max_measurements=M, n_candidates=K, d_model=16, n_heads=2, n_blocks=1, echo=True)
    pol = NumpyPolicy(cfg, AssociationNet(cfg).state_dict())
    obs, _ = random_problem(np.random.default_rng(0))
    with pytest.raises(ValueError, match="echo features"):
        pol.features(obs)


def _assert_plays_like(fast, ref, problems):
    """``fast`` gives ``ref``'s candidate columns and masked options, its scores within float32 rounding, and its
    decisions wherever no two options are within rounding of each other (near-ties, which must be rare)."""
    compared = near = 0
    for problem in problems:
        s_fast, c_fast = fast.scores(problem)
        s_ref, c_ref = ref.scores(problem)
        np.testing.assert_array_equal(c_fast, c_ref)
        live = s_ref > -1e8
        np.testing.assert_array_equal(s_fast > -1e8, live)
        np.testing.assert_allclose(s_fast[live], s_ref[live], rtol=1e-5, atol=1e-4)
        if s_ref.shape[0] and near_tie(s_ref):
            near += 1  # the order of two options within rounding is the rounding's
            continue
        np.testing.assert_array_equal(fast.act(problem), ref.act(problem))
        compared += 1
    assert compared >= 0.97 * (compared + near), (compared, near)


def test_the_shipped_echo_checkpoint_plays_the_torch_networks_decisions(deferral_problems):
    """The deferral checkpoint (an echo network) through the folded forward (the reference and the default) gives
    the torch network's scores and decisions on problems with two frames pending."""
    import agents
    from baselines.agent import CHECKPOINT_DIR

    ck = str(CHECKPOINT_DIR / "imitation_defer_MdaDynamic.pt")
    ref = agents.make("learned-imitation", checkpoint=ck, backend="torch")
    assert ref.net.cfg.echo
    for kernels in ("numpy", "auto"):
        fast = agents.make("learned-imitation", checkpoint=ck, kernels=kernels)
        assert fast.backend == "numpy"
        _assert_plays_like(fast, ref, deferral_problems)


@pytest.mark.parametrize("kernels", ["numpy", "auto"])
@pytest.mark.parametrize("algo", ["imitation", "ppo"])
def test_agent_scores_and_decisions_match_the_torch_network(real_problems, algo, kernels):
    """The shipped checkpoints played by the folded forward (the numpy reference, and the default: compiled where
    numba imports) give the torch network's logits (+ the decision bias) and the same decisions as the torch
    backend."""
    import agents

    fast = agents.make(f"learned-{algo}", kernels=kernels)
    ref = agents.make(f"learned-{algo}", backend="torch")
    _assert_plays_like(fast, ref, real_problems)


def test_forward_keeps_only_the_candidate_slots_in_use():
    """kmax is the last candidate slot any measurement uses: fewer option tokens, the same logits."""
    torch.manual_seed(0)
    net = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, d_model=16, n_heads=2, n_blocks=1))
    net.eval()
    pol = NumpyPolicy(net.cfg, net.state_dict())
    seen = set()
    for seed in range(40):
        obs, _ = random_problem(np.random.default_rng(seed))
        inputs = pol.features(obs)
        seen.add(inputs["kmax"])
        assert inputs["allowed"].shape == (inputs["kmax"] + 3, M)
        with torch.no_grad():
            ref = net(obs_to_torch(obs))[0][0].numpy()
        np.testing.assert_allclose(pol.logits(obs), ref, rtol=1e-4, atol=1e-4)
    assert {0, K} <= seen and len(seen) >= 3
