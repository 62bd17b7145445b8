"""The association network: equivariance over measurements, invariance over candidate / landmark order, masks."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from baselines.features import RIVAL_KEY, rival_features  # noqa: E402
from baselines.network import MASKED_LOGIT, AssociationNet, NetConfig, obs_to_torch  # noqa: E402

from learned_obs import K, M, random_problem  # noqa: E402

torch.set_num_threads(1)
NET = AssociationNet(NetConfig(max_measurements=M, n_candidates=K, d_model=16, n_heads=2, n_blocks=2))
NET.eval()


def logits_of(obs):
    with torch.no_grad():
        return NET(obs_to_torch(obs))[0][0].numpy()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_equivariant_over_measurement_slots(seed):
    rng = np.random.default_rng(seed)
    obs, cols = random_problem(rng)
    perm = rng.permutation(M)
    pobs = {k: (v[perm] if k not in ("pose_std", "map_size") else v) for k, v in obs.items()}
    np.testing.assert_allclose(logits_of(pobs), logits_of(obs)[perm], rtol=1e-4, atol=1e-4)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_invariant_over_candidate_and_landmark_order(seed):
    """Shuffling each measurement's candidate slots and relabelling the landmarks permutes the candidate scores
    the same way and leaves NEW / CLUTTER / DEFER unchanged: the chosen landmark does not depend on the order."""
    rng = np.random.default_rng(seed)
    obs, cols = random_problem(rng)
    relabel = rng.permutation(10)
    perm = np.stack([rng.permutation(K) for _ in range(M)])  # per-row candidate permutation
    rows = np.arange(M)[:, None]
    pcols = np.where(cols >= 0, relabel[np.maximum(cols, 0)], -1)[rows, perm]
    pobs = dict(obs)
    for k in ("cand_innov", "cand_S", "cand_d2", "cand_confirmed", "cand_mask"):
        pobs[k] = obs[k][rows, perm]
    am = obs["action_mask"].copy()
    am[:, :K] = obs["action_mask"][:, :K][rows, perm]
    pobs["action_mask"] = am
    pobs[RIVAL_KEY] = rival_features(pobs, pcols)
    np.testing.assert_array_equal(pobs[RIVAL_KEY], obs[RIVAL_KEY][rows, perm])  # the feature is label-free
    a, b = logits_of(obs), logits_of(pobs)
    np.testing.assert_allclose(b[:, :K], a[:, :K][rows, perm], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(b[:, K:], a[:, K:], rtol=1e-4, atol=1e-4)
    chosen = a.argmax(1)
    pchosen = b.argmax(1)
    lm = lambda c, cl: np.where(c < K, cl[np.arange(M), np.minimum(c, K - 1)], -10 - c)  # noqa: E731
    np.testing.assert_array_equal(lm(pchosen, pcols), np.where(chosen < K, np.where(
        cols[np.arange(M), np.minimum(chosen, K - 1)] >= 0, relabel[np.maximum(cols[np.arange(M), np.minimum(chosen, K - 1)], 0)], -1),
        -10 - chosen))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_masked_options_never_chosen(seed):
    rng = np.random.default_rng(seed)
    obs, _ = random_problem(rng)
    # also under random weights: a net whose raw scores favour a masked option still never picks it
    net = AssociationNet(NET.cfg)
    torch.manual_seed(seed % 1000)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, 2.0)
        logits = net(obs_to_torch(obs))[0][0].numpy()
    allowed = obs["action_mask"].astype(bool)
    assert np.all(logits[~allowed] == MASKED_LOGIT)
    assert np.all(allowed[np.arange(M), logits.argmax(1)])
    samples = net.act(obs_to_torch(obs), deterministic=False)[0].numpy()
    assert np.all(allowed[np.arange(M), samples])


def test_padding_slots_do_not_change_the_used_ones():
    obs, _ = random_problem(np.random.default_rng(3))
    n = int(obs["meas_mask"].sum())
    short = {k: (v if k in ("pose_std", "map_size") else v[:n]) for k, v in obs.items()}
    np.testing.assert_allclose(logits_of(short), logits_of(obs)[:n], rtol=1e-5, atol=1e-5)


def test_rival_counts_by_hand():
    obs = {"meas": np.array([[5, 0, 0], [6, 0, 0], [7, 0, 1]], np.float32),
           "cand_d2": np.array([[1.0, 2.0], [0.5, 3.0], [0.1, 0.0]], np.float32)}
    cols = np.array([[3, 4], [3, -1], [3, -1]])  # landmark 3 wanted by 0 and 1 (same frame) and by 2 (older frame)
    r = rival_features(obs, cols) * 3
    np.testing.assert_array_equal(r[:, :, 0], [[1, 0], [1, 0], [0, 0]])
    np.testing.assert_array_equal(r[:, :, 1], [[1, 0], [0, 0], [0, 0]])  # measurement 1 is closer to landmark 3


def test_config_refuses_bad_fields():
    with pytest.raises(ValueError, match="d_model"):
        NetConfig(d_model=30, n_heads=4)
    with pytest.raises(ValueError, match="gate"):
        NetConfig(gate=-1.0)
