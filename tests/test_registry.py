"""The one agent registry: names registered at run time work everywhere; code runs only where the user opted in."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import agents
import slam_gym
from slam_gym import registry
from slam_gym.cli import main
from slam_gym.leaderboard import load_grid, run_leaderboard

import leaderboard_agents

TESTS = Path(__file__).parent


@pytest.fixture
def clean_registry(monkeypatch):
    """Run-time registrations made by a test stay in that test."""
    monkeypatch.setattr(registry, "_RUNTIME", dict(registry._RUNTIME))


def _marker_command(tmp_path) -> tuple[str, Path]:
    marker = tmp_path / "ran"
    return f"touch {marker}", marker


def test_module_reference_is_refused_without_opt_in_and_runs_nothing(tmp_path):
    command, marker = _marker_command(tmp_path)
    for call in (lambda: agents.make("os:system", command=command),
                 lambda: registry.make("os:system", command=command),
                 lambda: slam_gym.evaluate("os:system", "SlamGym/MdaCircle-v0", 1, {"command": command})):
        with pytest.raises(ValueError, match="needs an explicit opt-in"):
            call()
    with pytest.raises(SystemExit, match="slam-gym: agent 'os:system' is not a registered name.*--allow-import"):
        main(["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "os:system", "--agent-kwarg", f"command={command}",
              "--quiet"])
    grid = tmp_path / "grid.toml"
    grid.write_text('[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["os:system"]\n'
                    f'agent_kwargs = {{"os:system" = {{command = "{command}"}}}}\n')
    with pytest.raises(ValueError, match="grid block 0: agent 'os:system' is not a registered name"):
        load_grid(config=grid)
    with pytest.raises(SystemExit, match="needs an explicit opt-in"):
        main(["leaderboard", "--config", str(grid), "--out", str(tmp_path / "out"), "--quiet"])
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_opt_in_imports_and_a_non_agent_result_is_a_clear_error(tmp_path):
    command, marker = _marker_command(tmp_path)
    with pytest.raises(TypeError, match=r"agent 'os:system': its factory returned int .*not an Agent \(missing "
                                        r"name, reset, act"):
        registry.make("os:system", allow_import=True, command=command)
    assert marker.exists()  # the opt-in did run the module's code: that is what it is for
    agent = agents.make("leaderboard_agents:AllClutter", allow_import=True)
    assert isinstance(agent, agents.Agent) and agent.name == "all-clutter"
    with pytest.raises(ValueError, match="cannot import agent 'no_such_module_xyz:A'"):
        registry.make("no_such_module_xyz:A", allow_import=True)
    with pytest.raises(SystemExit, match="not an Agent"):
        main(["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "builtins:dict", "--allow-import", "--quiet"])


def test_registered_name_works_in_make_evaluate_cli_and_leaderboard(tmp_path, clean_registry, capsys):
    agents.register("mine", leaderboard_agents.AllClutter)
    assert "mine" in agents.names() and "mine" in registry.names()
    assert agents.make("mine").name == "all-clutter"
    df = slam_gym.evaluate("mine", "SlamGym/MdaCircle-v0", [0], episode_steps=15)
    assert df["agent"].tolist() == ["mine"] and df["assoc_tnr"].iloc[0] == 1.0  # all clutter: every clutter right
    assert main(["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "mine", "--env-kwarg", "episode_steps=15",
                 "--json", "--quiet"]) == 0
    assert '"agent": "mine"' in capsys.readouterr().out
    grid = tmp_path / "grid.toml"
    grid.write_text('[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["mine", "nn"]\nseeds = 2\n'
                    "env_kwargs = {episode_steps = 15}\n")
    res = run_leaderboard(load_grid(config=grid), tmp_path / "out", workers=2, progress=False)  # spawned workers
    assert res["episodes_failed"] == 0
    assert set(res["summary"]["agent"]) == {"mine", "nn"}
    # the same name with a lazy reference, and a registration that cannot reach worker processes
    agents.register("mine", "leaderboard_agents:AllClutter", overwrite=True)
    assert agents.make("mine").name == "all-clutter"
    agents.register("local", lambda: leaderboard_agents.AllClutter())
    grid.write_text(grid.read_text().replace('"mine"', '"local"'))
    with pytest.raises(ValueError, match="agent 'local' was registered with a factory that cannot reach worker"):
        run_leaderboard(load_grid(config=grid), tmp_path / "out2", workers=2, progress=False)
    assert not (tmp_path / "out2").exists()


def test_register_refuses_bad_names_and_duplicates(clean_registry):
    with pytest.raises(ValueError, match="already registered"):
        agents.register("nn", leaderboard_agents.AllClutter)
    for bad in ("", "a:b", 3):
        with pytest.raises(ValueError, match="agent name must be"):
            agents.register(bad, leaderboard_agents.AllClutter)
    with pytest.raises(ValueError, match="factory must be a callable"):
        agents.register("x", 42)


def test_the_env_package_needs_no_agents_package_for_the_registry():
    """`slam-gym list` names the entry points without importing the agents package (the CLI reaches agents only
    through the registry)."""
    code = ("import sys, slam_gym.cli; slam_gym.cli.main(['list']); "
            "print('agents imported' if 'agents' in sys.modules else 'agents not imported')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "  nn\n" in out and "  phd3\n" in out and out.strip().endswith("agents not imported")
