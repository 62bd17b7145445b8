"""Training: imitation learns (beats the random agent), PPO runs and saves a pure-torch checkpoint, the YAML files."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import agents  # noqa: E402
import slam_gym  # noqa: E402
from baselines.agent import ImitationAgent  # noqa: E402
from baselines.imitation import ImitationConfig, expert_codes, train_imitation  # noqa: E402
from baselines.network import load_checkpoint  # noqa: E402
from baselines.train import ALGOS, HYPERPARAMS_DIR, load_hyperparams  # noqa: E402

torch.set_num_threads(1)
EASY = {"episode_steps": 80, "clutter_density": 0.01}
ENV = "SlamGym/MdaCircle-v0"


def test_learning_works_imitation_beats_random(tmp_path):
    """A few hundred env steps of imitation on an easy scenario already play far better than random."""
    cfg = ImitationConfig(total_steps=320, n_envs=4, rollout_steps=40, grad_steps=15, batch_size=16, lr=3e-3,
                          buffer_size=1000, beta_decay_frac=0.5, eval_every=0, eval_episodes=1,
                          net={"d_model": 16, "n_heads": 2, "n_blocks": 1}, env_kwargs=EASY)
    ckpt = tmp_path / "imitation_easy.pt"
    train_imitation(ENV, cfg, ckpt, seed=0, progress=False)
    assert (tmp_path / "imitation_easy.csv").read_text().count("\n") == 1 + 320 // (4 * 40)
    seeds = [10000, 10001]
    learned = slam_gym.evaluate(ImitationAgent(checkpoint=str(ckpt)), ENV, seeds, **EASY)
    rand = slam_gym.evaluate("random", ENV, seeds, **EASY)
    assert learned.missed_assoc_pct.mean() < 0.5 * rand.missed_assoc_pct.mean()
    assert learned.assoc_tpr.mean() > rand.assoc_tpr.mean() + 0.2


def test_expert_birth_rule():
    K = 4
    obs = {"cand_mask": np.array([[0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]]), "meas_mask": np.array([1, 1, 0])}
    truth = np.array([K + 1, K + 1, K + 1])  # CLUTTER everywhere
    np.testing.assert_array_equal(expert_codes(obs, truth, "ungated_new"), [K, K + 1, K + 1])
    np.testing.assert_array_equal(expert_codes(obs, truth, "truth"), truth)


def test_ppo_runs_and_saves_a_pure_torch_checkpoint(tmp_path):
    pytest.importorskip("sb3_contrib")
    from baselines.ppo import PPOConfig, train_ppo

    cfg = PPOConfig(total_timesteps=64, n_envs=2, n_steps=32, batch_size=32, n_epochs=1, eval_every=0,
                    eval_episodes=1, net={"d_model": 16, "n_heads": 2, "n_blocks": 1}, env_kwargs={"episode_steps": 20})
    train_ppo(ENV, cfg, tmp_path / "ppo.pt", seed=0, progress=False)
    net, meta = load_checkpoint(tmp_path / "ppo.pt")
    assert meta["algo"] == "ppo" and net.cfg.d_model == 16
    assert "eval_missed_assoc_pct" in (tmp_path / "ppo.csv").read_text()


def test_ppo_extractor_matches_the_network():
    """The SB3 policy's action logits are the network's scores (padded slots: CLUTTER only)."""
    pytest.importorskip("sb3_contrib")
    from baselines.common import make_env, stack_obs
    from baselines.network import obs_to_torch
    from baselines.ppo import AssociationExtractor

    env = make_env(ENV, {"episode_steps": 5})
    obs, _ = env.reset(seed=1)
    ext = AssociationExtractor(env.observation_space, d_model=16, n_heads=2, n_blocks=1)
    t = obs_to_torch(stack_obs([obs]))
    feats = ext(t)
    M, K = obs["cand_mask"].shape
    assert feats.shape == (1, M * (K + 3) + 1)
    logits, value = ext.net(t)
    np.testing.assert_allclose(feats[0, :-1].detach().reshape(M, K + 3).numpy().argmax(1),
                               logits[0].detach().numpy().argmax(1))
    np.testing.assert_allclose(float(feats[0, -1].detach()), float(value[0].detach()), rtol=1e-5)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_yaml_entry_is_a_valid_config(algo):
    import yaml

    from baselines.imitation import ImitationConfig as IC

    table = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    for env_id in table:
        assert env_id in slam_gym.env_ids()
        hp = load_hyperparams(algo, env_id)
        if algo == "imitation":
            IC.from_dict(hp)
        else:
            pytest.importorskip("sb3_contrib")
            from baselines.ppo import PPOConfig

            PPOConfig.from_dict(hp)


def test_unknown_hyperparameters_and_env_ids_are_refused():
    with pytest.raises(ValueError, match="unknown imitation hyperparameter"):
        ImitationConfig.from_dict({"total_step": 3})
    with pytest.raises(ValueError, match="no imitation hyperparameters"):
        load_hyperparams("imitation", "SlamGym/Nope-v0")
    with pytest.raises(ValueError, match="batch_size"):
        ImitationConfig(batch_size=0)


def test_learned_agents_are_registered():
    assert {"learned-imitation", "learned-ppo"} <= set(agents.names())


def test_batched_distribution_matches_sb3_per_slot_distribution():
    """log p(a), the entropy and the mode of the batched masked distribution equal sb3-contrib's per-slot one (M
    MaskableCategorical objects) on random logits, masks and actions, within float32 rounding (1e-4 relative: the
    sums run over 64 slots of terms up to ~10 in magnitude)."""
    pytest.importorskip("sb3_contrib")
    from sb3_contrib.common.maskable.distributions import MaskableMultiCategoricalDistribution

    from baselines.ppo import BatchedMaskableDistribution

    gen = torch.Generator().manual_seed(3)
    B, M, O = 7, 64, 7
    logits = torch.randn(B, M * O, generator=gen) * 3.0
    masks = torch.rand(B, M, O, generator=gen) < 0.5
    masks[..., O - 2] = True  # CLUTTER is always allowed, as in the env
    masks = masks.reshape(B, M * O)
    ref = MaskableMultiCategoricalDistribution([O] * M).proba_distribution(logits)
    ref.apply_masking(masks)
    new = BatchedMaskableDistribution([O] * M).proba_distribution(logits)
    new.apply_masking(masks)
    for _ in range(3):
        actions = ref.sample()
        np.testing.assert_allclose(new.log_prob(actions).numpy(), ref.log_prob(actions).numpy(), rtol=1e-4, atol=1e-3)
        drawn = new.sample().reshape(B, M, 1)
        assert bool(torch.gather(masks.reshape(B, M, O), -1, drawn).all())  # samples only allowed options
    np.testing.assert_allclose(new.entropy().numpy(), ref.entropy().numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(new.mode().numpy(), ref.mode().numpy())
    # unmasked (masks None) as well
    ref2 = MaskableMultiCategoricalDistribution([O] * M).proba_distribution(logits)
    new2 = BatchedMaskableDistribution([O] * M).proba_distribution(logits)
    a = ref2.sample()
    np.testing.assert_allclose(new2.log_prob(a).numpy(), ref2.log_prob(a).numpy(), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(new2.entropy().numpy(), ref2.entropy().numpy(), rtol=1e-4, atol=1e-4)


def test_ppo_config_refuses_unknown_vec_env():
    pytest.importorskip("sb3_contrib")
    from baselines.ppo import PPOConfig

    with pytest.raises(ValueError, match="vec_env"):
        PPOConfig(vec_env="threads")


def test_bench_training_writes_its_page(tmp_path):
    """64 steps of the training benchmark (batched distribution, envs in process): a CSV and a stamped page."""
    pytest.importorskip("sb3_contrib")
    import pandas as pd

    from baselines.bench_training import cli, parse_config

    with pytest.raises(ValueError, match="--configs"):
        parse_config("batched")
    assert cli(["--steps", "64", "--configs", "batched/dummy", "--out", str(tmp_path)]) == 0
    df = pd.read_csv(tmp_path / "bench_training.csv")
    assert list(df.config) == ["batched/dummy"] and int(df.env_steps[0]) >= 64
    assert df.cpu_ms_per_step[0] > 0 and df.steps_per_s[0] > 0
    assert (tmp_path / "bench_training.md").read_text().startswith("Command: `slam-gym bench-training --steps 64")


def test_per_env_kwargs_give_each_training_env_and_validation_episode_its_own_log(monkeypatch):
    """per_env_kwargs (one MRCLAM robot per env): env j takes entry j mod its length, in training (the vectorised
    envs) and in the logged validation, so an entry that is not in the list (a held-out robot) is never played."""
    import baselines.common as common
    from baselines.common import evaluate_net
    from baselines.network import AssociationNet, NetConfig

    cfg = ImitationConfig(n_envs=3, env_kwargs={"episode_steps": 4},
                          per_env_kwargs=[{"clutter_density": 0.01}, {"clutter_density": 0.02}])
    assert [cfg.env_kwargs_for(j) for j in range(3)] == [
        {"episode_steps": 4, "clutter_density": 0.01}, {"episode_steps": 4, "clutter_density": 0.02},
        {"episode_steps": 4, "clutter_density": 0.01}]
    assert ImitationConfig().env_kwargs_for(5) == {}
    with pytest.raises(ValueError, match="per_env_kwargs"):
        ImitationConfig(per_env_kwargs={"robot": 1})
    with pytest.raises(ValueError, match="at most n_envs = 2"):  # an entry no env would train on
        ImitationConfig(n_envs=2, per_env_kwargs=[{"robot": 1}, {"robot": 2}, {"robot": 3}])

    made = []
    real = common.make_env
    monkeypatch.setattr(common, "make_env", lambda env_id, kw=None, **k: made.append(dict(kw)) or real(env_id, kw, **k))
    probe = real(ENV, cfg.env_kwargs_for(0))
    net = AssociationNet(NetConfig.for_env(probe, d_model=8, n_heads=2, n_blocks=1))
    evaluate_net(net, ENV, cfg.env_kwargs_for, [20000, 20001, 20002])
    assert [m["clutter_density"] for m in made] == [0.01, 0.02, 0.01]

    pytest.importorskip("sb3_contrib")
    from baselines.ppo import make_vec_env

    venv = make_vec_env(ENV, 3, cfg.env_kwargs_for, vec_env="dummy")
    assert [e.unwrapped.scenario.clutter_density for e in venv.venv.envs] == [0.01, 0.02, 0.01]
    venv.close()
