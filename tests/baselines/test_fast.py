"""The numpy forward (what the agents play with) against the torch network it mirrors."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from baselines.fast import NumpyPolicy  # noqa: E402
from baselines.network import AssociationNet, NetConfig, obs_to_torch  # noqa: E402

from learned_obs import K, M, random_problem  # noqa: E402


@pytest.mark.parametrize("n_blocks", [1, 2])
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_numpy_forward_matches_torch(n_blocks, seed):
    torch.manual_seed(seed % 997)
    net = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, d_model=16, n_heads=2, n_blocks=n_blocks))
    net.eval()
    obs, _ = random_problem(np.random.default_rng(seed))
    with torch.no_grad():
        ref = net(obs_to_torch(obs))[0][0].numpy()
    got = NumpyPolicy(net.cfg, net.state_dict()).logits(obs)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(got.argmax(1), ref.argmax(1))
