"""`slam-gym bench agents`: a mean decision time is printed beside its target (bench_agents.TARGETS) where the env
and clutter density have one, and mda's only when mda plays (a replayed problem holds the player's deferrals)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from slam_gym.cli import main
from slam_gym.reproduce import bench_agents


def _bench(tmp_path, capsys, *agents):
    out = tmp_path / "_".join(agents)
    assert main(["bench", "agents", "--env", "SlamGym/MdaDense-v0", "--agents", *agents, "--seeds", "0:1",
                 "--env-kwarg", "clutter_density=0.03", "--env-kwarg", "episode_steps=3", "--out", str(out)]) == 0
    return pd.read_csv(out / "bench_agents.csv").set_index("agent"), capsys.readouterr().out


def test_mda_playing_is_shown_beside_its_target(tmp_path, capsys):
    df, printed = _bench(tmp_path, capsys, "mda", "nn")
    target = bench_agents.TARGETS[("SlamGym/MdaDense-v0", 0.03, "mda")]
    assert df.loc["mda", "target_ms"] == target and np.isnan(df.loc["nn", "target_ms"])
    assert np.all(df["cpu_mean_ms"] > 0) and df.loc["mda", "calls"] == 3
    assert f"<= {target:g}: " in printed  # met or missed, with the margin


def test_mda_replayed_has_no_target(tmp_path, capsys):
    df, printed = _bench(tmp_path, capsys, "nn", "mda")
    assert df["target_ms"].isna().all() and "<= " not in printed


def test_learned_default_path_beside_its_numpy_forward(tmp_path, capsys):
    """``NAME:KEY=VALUE`` times the agent with that setting under that label: the learned agent's default path has
    its target, its numpy forward is shown beside it without one."""
    import pytest

    pytest.importorskip("torch")
    df, printed = _bench(tmp_path, capsys, "nn", "learned-ppo", "learned-ppo:kernels=numpy")
    target = bench_agents.TARGETS[("SlamGym/MdaDense-v0", 0.03, "learned-ppo")]
    assert df.loc["learned-ppo", "target_ms"] == target
    assert np.isnan(df.loc["learned-ppo:kernels=numpy", "target_ms"])
    assert (df["calls"] == 3).all() and np.all(df["cpu_mean_ms"] > 0)
    assert "learned-ppo:kernels=numpy" in printed


def test_bad_agent_settings_are_refused(capsys):
    import argparse

    import pytest

    for spec, words in (("nobody:kernels=numpy", "unknown agent 'nobody'"), ("nn:kernels", "KEY=VALUE")):
        with pytest.raises(argparse.ArgumentTypeError, match=words):
            bench_agents.agent_specs_arg(spec)
