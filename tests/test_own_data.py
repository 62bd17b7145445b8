"""docs/own-data.md runs as written, on a small log made here: its Python blocks in one namespace, its TOML block
saved as the file it names, its shell commands through the CLI in a fresh process; and it stays within 40 lines of
user code."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from recorded_logs import toy_lists

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "own-data.md"


def _blocks() -> list[tuple[str, str]]:
    return re.findall(r"```(python|toml|bash)\n(.*?)```", PAGE.read_text(), flags=re.S)


def test_the_tutorial_is_at_most_40_lines_of_user_code():
    lines = [ln for _, code in _blocks() for ln in code.splitlines() if ln.strip()]
    assert {kind for kind, _ in _blocks()} == {"python", "toml", "bash"}
    assert len(lines) <= 40


def test_the_tutorial_runs_on_a_log_made_here(tmp_path, monkeypatch):
    t, z, o, ti, u, tt, tp, lm = toy_lists(seed=3)
    np.savetxt(tmp_path / "detections.csv", np.column_stack([t, z, o]), delimiter=",")
    np.savetxt(tmp_path / "inputs.csv", np.column_stack([ti, u]), delimiter=",")
    np.savetxt(tmp_path / "truth.csv", np.column_stack([tt, tp]), delimiter=",")
    np.savetxt(tmp_path / "landmarks.csv", lm, delimiter=",")
    data = tmp_path / "data"
    data.mkdir()
    monkeypatch.setenv("SLAM_GYM_DATA", str(data))
    monkeypatch.chdir(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    namespace: dict = {}
    toml_files = re.findall(r"save it as `([^`]+\.toml)`", PAGE.read_text())
    outputs = []
    for kind, code in _blocks():
        if kind == "python":
            exec(compile(code, str(PAGE), "exec"), namespace)
        elif kind == "toml":
            (tmp_path / toml_files.pop(0)).write_text(code)
        else:
            for line in code.strip().splitlines():
                args = shlex.split(line)
                assert args[0] == "slam-gym"
                run = subprocess.run([sys.executable, "-m", "slam_gym.cli", *args[1:]], capture_output=True,
                                     text=True, env=env, cwd=tmp_path, timeout=600)
                assert run.returncode == 0, run.stderr
                outputs.append(run.stdout)
    assert (data / "datasets.toml").is_file() and (data / "logs" / "mylog.npz").is_file()
    assert namespace["log"].n_frames > 50 and namespace["df"]["steps"].gt(50).all()
    assert "pos_rmse" in outputs[0]  # slam-gym run's table
    board = (tmp_path / "mylog-board" / "leaderboard.md").read_text()
    assert "SlamGym/RecordedLog-v0" in board and "`log=mylog`" in board and "jcbb" in board
