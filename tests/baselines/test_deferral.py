"""The two-frame expert's labels (baselines.deferral) on hand-made scenes: a return inside two gates and a return
inside no gate are deferred in their own frame, a clear return is not, and after one frame they are decided."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "agents"))
from scenes import make_problem, single_frame_problem  # noqa: E402

from baselines.deferral import DeferralRule, decision_codes, deferral_decisions  # noqa: E402
from slam_gym.problem import CLUTTER, DEFER, NEW  # noqa: E402
from slam_gym.sources import ORIGIN_CLUTTER, ORIGIN_MOVING  # noqa: E402

R = np.diag([0.05 ** 2, 0.01 ** 2])
#: two landmarks 0.6 m apart at 10 m ahead, one to the left; map columns 0, 1, 2 started from truth 0, 1, 2
LANDMARKS = [[10.0, 0.3], [10.0, -0.3], [0.0, 10.0]]
LM_COV = np.eye(2) * 0.05
#: a return between the two close landmarks, a clear return of the left one, a return where no landmark is
Z = [[10.0, 0.0], [10.0, np.pi / 2], [5.0, -np.pi / 2]]


def scene():
    return single_frame_problem([0.0, 0.0, 0.0], np.eye(3) * 1e-4, LANDMARKS, LM_COV, Z, R)


def test_the_scene_is_what_it_says():
    p = scene()
    np.testing.assert_array_equal(np.count_nonzero(p.gated, axis=1), [2, 1, 0])


def test_two_gates_and_no_gate_are_deferred_a_clear_return_is_not():
    p = scene()
    d, kind = deferral_decisions(p, np.array([0, 2, ORIGIN_CLUTTER]), np.array([0, 1, 2]))
    np.testing.assert_array_equal(d, [DEFER, 2, DEFER])
    np.testing.assert_array_equal(kind, [1, 0, 2])


def test_rules_can_be_switched_off_and_moving_objects_in_a_gate():
    p = scene()
    origin = np.array([0, ORIGIN_MOVING, ORIGIN_CLUTTER])
    d, _ = deferral_decisions(p, origin, np.array([0, 1, 2]), DeferralRule(two_gates=False, no_gate=False))
    np.testing.assert_array_equal(d, [0, CLUTTER, NEW])  # the one-frame expert: truth, ungated_new
    d, kind = deferral_decisions(p, origin, np.array([0, 1, 2]), DeferralRule(moving_in_gate=True))
    np.testing.assert_array_equal(d, [DEFER, DEFER, DEFER])
    np.testing.assert_array_equal(kind, [1, 3, 2])


def test_nothing_is_deferred_where_the_env_forbids_it():
    p = make_problem(*_two_frame_state(), z=Z, z_frame=[0, 0, 0], frame=0, R=R, max_deferral=0)
    d, _ = deferral_decisions(p, np.array([0, 2, ORIGIN_CLUTTER]), np.array([0, 1, 2]))
    np.testing.assert_array_equal(d, [0, 2, NEW])


def _two_frame_state():
    """State [pose of frame 0 (a clone), pose of frame 1 (current), landmarks], the robot still."""
    L = len(LANDMARKS)
    x = np.concatenate([np.zeros(6), np.ravel(LANDMARKS)])
    P = np.zeros((6 + 2 * L,) * 2)
    P[:6, :6] = np.eye(6) * 1e-4
    for c in range(L):
        P[6 + 2 * c:8 + 2 * c, 6 + 2 * c:8 + 2 * c] = LM_COV
    return x, P, {0: np.arange(3), 1: np.arange(3, 6)}, (6 + np.arange(2 * L)).reshape(L, 2)


def test_after_one_frame_the_deferred_returns_are_decided_by_what_the_second_frame_shows():
    """Frame 1 holds frame 0's three deferred returns (age 1) and its own: landmark 0 again, and a first return of
    an unmapped landmark (truth 7). The two-gate return goes to its landmark, the clutter to CLUTTER; the new
    frame's ambiguous returns are deferred in turn."""
    z = Z + [[10.0, 0.01], [7.0, 0.5]]
    p = make_problem(*_two_frame_state(), z=z, z_frame=[0, 0, 0, 1, 1], frame=1, R=R)
    origin = np.array([0, 2, ORIGIN_CLUTTER, 0, 7])
    d, kind = deferral_decisions(p, origin, np.array([0, 1, 2]))
    np.testing.assert_array_equal(d, [0, 2, CLUTTER, DEFER, DEFER])
    np.testing.assert_array_equal(kind, [1, 0, 2, 1, 2])


def test_a_missed_landmark_falls_back_to_the_one_frame_rule():
    """A deferred first return of a real landmark mapped elsewhere (truth CLUTTER: the map's landmark from it is
    outside the gate) whose landmark is not seen in the second frame: the one-frame rule (NEW)."""
    p = make_problem(*_two_frame_state(), z=[[5.0, -np.pi / 2]], z_frame=[0], frame=1, R=R)
    d, _ = deferral_decisions(p, np.array([2]), np.array([0, 1, 2]))
    assert d[0] == NEW
    p2 = make_problem(*_two_frame_state(), z=[[5.0, -np.pi / 2], [5.0, -np.pi / 2]], z_frame=[0, 1], frame=1, R=R)
    d2, _ = deferral_decisions(p2, np.array([2, 2]), np.array([0, 1, 2]))
    assert d2[0] == CLUTTER  # seen again: truth (its landmark is mapped, outside the gate)


def test_codes():
    p = scene()
    d, _ = deferral_decisions(p, np.array([0, 2, ORIGIN_CLUTTER]), np.array([0, 1, 2]))
    K = 4
    np.testing.assert_array_equal(decision_codes(p, d, 5, K), [K + 2, 0, K + 2, K + 1, K + 1])
    d[0] = 1
    codes = decision_codes(p, d, 5, K)
    assert codes[0] in (0, 1) and codes[0] != decision_codes(p, np.array([0, 2, NEW]), 5, K)[0]


def test_bad_origin_is_refused():
    with pytest.raises(ValueError, match="origin"):
        deferral_decisions(scene(), np.array([0, 1]), np.array([0, 1, 2]))


def test_learning_works_a_policy_learns_to_defer_where_the_expert_does(tmp_path):
    """320 env steps of imitation of the two-frame expert on a tiny scenario: on held-out seeds the greedy policy
    defers (nearly) exactly the measurements the expert defers, the ones where no single-frame decision is right
    but by chance (inside two gates, inside none), and defers (nearly) none of the others."""
    torch = pytest.importorskip("torch")
    from baselines.common import act_batch, make_env, stack_obs
    from baselines.deferral import deferral_codes
    from baselines.imitation import ImitationConfig, train_imitation
    from baselines.train import load_hyperparams

    torch.set_num_threads(1)
    env_id = "SlamGym/MdaCircle-v0"
    hp = load_hyperparams("imitation", env_id, str(Path(__file__).resolve().parents[2] / "baselines" / "hyperparams"
                                                  / "imitation_defer.yml"))
    cfg = ImitationConfig.from_dict(hp)
    net = train_imitation(env_id, cfg, tmp_path / "defer.pt", seed=0, progress=False)
    env = make_env(env_id, cfg.env_kwargs, expose_truth=True, echo=True)
    K = env.unwrapped.K
    table = np.zeros((2, 2), dtype=int)  # rows: the expert defers no / yes; columns: the learner
    for seed in (10000, 10001):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            label = deferral_codes(env)
            act = act_batch(net, stack_obs([obs]))[0]
            used = np.flatnonzero(obs["meas_mask"] > 0)
            np.add.at(table, ((label[used] == K + 2).astype(int), (act[used] == K + 2).astype(int)), 1)
            obs, _, term, trunc, _ = env.step(act)
            done = term or trunc
    assert table[1].sum() > 100 and table[0].sum() > 100  # both kinds are common in this scenario
    assert table[1, 1] >= 0.9 * table[1].sum()
    assert table[0, 1] <= 0.05 * table[0].sum()


def test_deferral_profile_counts_every_deferral_once_by_truth_and_kind():
    from baselines.deferral import TRUTH_CLASSES, deferral_profile

    class DeferAll:  # defers every measurement it may, once (age 0), then calls it clutter
        def reset(self, seed=None):
            pass

        def act(self, problem):
            return np.where(problem.can_defer & (problem.z_age == 0), DEFER, CLUTTER)

    prof = deferral_profile(DeferAll(), "SlamGym/MdaCircle-v0", [3], {"episode_steps": 12, "clutter_density": 0.01})
    assert prof["deferred"] > 0 and prof["decisions"] >= prof["deferred"]
    assert prof["decisions"] - prof["deferred"] < prof["decisions"] / 4  # only the last frame's are not deferred
    assert sum(prof["by_truth"].values()) == prof["deferred"] == sum(prof["by_kind"].values())
    assert set(prof["by_truth"]) == set(TRUTH_CLASSES)
    assert prof["by_truth"]["clutter"] > 0


def test_the_expert_plays_as_an_agent_and_defers():
    import slam_gym
    from baselines.deferral import DeferralExpert

    kw = {"episode_steps": 20, "clutter_density": 0.01}
    df = slam_gym.evaluate(DeferralExpert(), "SlamGym/MdaCircle-v0", [4], **kw)
    oracle = slam_gym.evaluate("oracle", "SlamGym/MdaCircle-v0", [4], **kw)
    assert df.n_deferred[0] > 0 and oracle.n_deferred[0] == 0
    # the expert's decisions are truth wherever it decides: it calls no false return a landmark
    assert df.assoc_tnr[0] == pytest.approx(1.0)


def test_every_imitation_defer_yaml_entry_is_a_valid_config():
    import yaml

    import slam_gym
    from baselines.imitation import ImitationConfig
    from baselines.train import HYPERPARAMS_DIR

    table = yaml.safe_load((HYPERPARAMS_DIR / "imitation_defer.yml").read_text())
    for env_id, hp in table.items():
        assert env_id in slam_gym.env_ids()
        cfg = ImitationConfig.from_dict(hp)
        assert cfg.birth_rule == "defer" and cfg.net.get("echo") is True
