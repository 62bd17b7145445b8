"""The slam-gym command line."""

import json
import subprocess
import sys

import pytest

from slam_gym.cli import main
from slam_gym.metrics import METRIC_COLUMNS


def test_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "SlamGym/MdaCircle-v0" in out and "SlamGym/PhdSynthetic-v0" in out
    assert "oracle" in out and "random" in out


def test_run_json_has_the_metric_columns(capsys):
    assert main(["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "oracle", "--seed", "3", "--episodes", "2",
                 "--env-kwarg", "episode_steps=20", "--json", "--quiet"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 2 and [r["seed"] for r in rows] == [3, 4]
    for r in rows:
        assert set(METRIC_COLUMNS) <= set(r)
        assert r["env_id"] == "SlamGym/MdaCircle-v0" and r["agent"] == "oracle" and r["steps"] == 20


def test_run_table_and_agent_kwargs(capsys):
    assert main(["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "random", "--agent-kwarg", "seed=1",
                 "--env-kwarg", "episode_steps=10", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "pos_rmse" in out.splitlines()[0]


@pytest.mark.parametrize("argv, message", [
    (["run", "--env", "SlamGym/Nope-v0", "--agent", "oracle"], "unknown env id"),
    (["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "nope"], "unknown agent 'nope'"),
    (["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "oracle", "--env-kwarg", "bogus=1"], "unknown scenario parameter"),
    (["run", "--env", "SlamGym/MdaCircle-v0", "--agent", "oracle", "--env-kwarg", "novalue"], "KEY=VALUE"),
])
def test_bad_input_gives_a_clear_message(argv, message):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert message in str(exc.value)


def test_console_script_entry_point():
    out = subprocess.run([sys.executable, "-m", "slam_gym.cli", "list"], capture_output=True, text=True, check=True)
    assert "SlamGym/MdaDense-v0" in out.stdout
