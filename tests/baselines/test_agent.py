"""The shipped checkpoints: loaded and played by the learned agents, with stable-baselines3 blocked from import."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torch")

from baselines.agent import CHECKPOINT_DIR  # noqa: E402

SHIPPED = sorted(CHECKPOINT_DIR.glob("*.pt"))


@pytest.fixture
def no_sb3(monkeypatch):
    """stable_baselines3 and sb3_contrib unimportable; baselines re-imported under that condition."""
    for mod in list(sys.modules):
        if mod.split(".")[0] in ("stable_baselines3", "sb3_contrib", "baselines"):
            monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    monkeypatch.setitem(sys.modules, "sb3_contrib", None)
    with pytest.raises(ImportError):
        import stable_baselines3  # noqa: F401


@pytest.mark.parametrize("name,scenario,env_id", [
    ("learned-imitation", "MdaDense", "SlamGym/MdaDense-v0"),
    ("learned-ppo", "MdaDense", "SlamGym/MdaDense-v0"),
    ("learned-imitation", "MdaDynamic", "SlamGym/MdaDynamic-v0"),
    ("learned-ppo", "MdaDynamic", "SlamGym/MdaDynamic-v0"),
])
def test_shipped_checkpoint_plays_an_episode_without_sb3(no_sb3, name, scenario, env_id):
    import gymnasium as gym

    import agents
    from slam_gym.evaluation import run_episode

    if not (CHECKPOINT_DIR / f"{name.split('-')[1]}_{scenario}.pt").is_file():
        pytest.fail(f"checkpoint for {name} / {scenario} is not shipped in {CHECKPOINT_DIR}")
    agent = agents.make(name, checkpoint=scenario)
    env = gym.make(env_id, episode_steps=30)
    row = run_episode(env, agent, seed=10000)
    assert row["steps"] == 30
    assert row["n_invalid"] == 0 and row["n_gated_out"] == 0  # only gated candidates are ever chosen
    assert np.isfinite(row["pos_rmse"])
    assert "stable_baselines3" not in sys.modules or sys.modules["stable_baselines3"] is None


def test_shipped_checkpoints_are_small():
    assert SHIPPED, f"no checkpoints in {CHECKPOINT_DIR}"
    for p in SHIPPED:
        assert p.stat().st_size < 5e6, p
        assert (p.with_suffix(".cmd.txt")).is_file(), f"{p.name}: the training command is not written next to it"


def test_unknown_checkpoint_is_refused():
    from baselines.agent import ImitationAgent

    with pytest.raises(ValueError, match="no shipped imitation checkpoint"):
        ImitationAgent(checkpoint="Nowhere")


def test_slam_gym_imports_neither_torch_nor_baselines():
    code = ("import sys, slam_gym, slam_gym.cli, slam_gym.env; slam_gym.cli.build_parser(); "
            "assert 'torch' not in sys.modules and 'baselines' not in sys.modules, sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cli_train_passes_its_arguments_through(capsys):
    from slam_gym.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    assert exc.value.code == 0
    assert "--algo" in capsys.readouterr().out
