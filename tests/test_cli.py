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


# ---- one-line errors instead of tracebacks (review findings 6, 8-11, 16) -------------------------------------------

import importlib.util  # noqa: E402
import os  # noqa: E402
import textwrap  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
_RUN = ["run", "--env", "SlamGym/MdaCircle-v0", "--env-kwarg", "episode_steps=3", "--quiet"]

#: a prelude for a child Python: ``import <module>`` fails as on an install without it (the core install has no
#: torch or ray); sys.modules[name] = None would not do, scipy looks torch up there
_WITHOUT = textwrap.dedent("""
    import sys

    class _Without:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in {missing!r}:
                raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)

    sys.meta_path.insert(0, _Without())
    from slam_gym.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def _cli_without(missing: set, argv: list, cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-c", _WITHOUT.format(missing=missing), *argv], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=120)


def _one_line_error(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "Warning" not in ln and "logger.warn" not in ln]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for f in fragments:
        assert f in lines[0], proc.stderr


def test_run_refuses_a_negative_seed():
    with pytest.raises(SystemExit) as exc:
        main([*_RUN, "--agent", "nn", "--seed", "-1"])
    assert str(exc.value) == "slam-gym: --seed must be >= 0"


def _without_pygame(monkeypatch):
    """``find_spec("pygame")`` finds nothing, as on an install without it (whether or not it is installed here)."""
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a, **k: None if name == "pygame" else real(name, *a, **k))


def test_run_human_render_mode_without_pygame_is_one_line(monkeypatch):
    _without_pygame(monkeypatch)
    with pytest.raises(SystemExit) as exc:
        main([*_RUN, "--agent", "nn", "--env-kwarg", "render_mode=human"])
    assert str(exc.value) == ("slam-gym: render_mode 'human' needs pygame, which is not installed (pip install "
                              "pygame); supported here: None, 'rgb_array', 'rgb_array_list'")


def test_run_unknown_render_mode_names_the_supported_ones(monkeypatch):
    _without_pygame(monkeypatch)
    with pytest.raises(SystemExit) as exc:
        main([*_RUN, "--agent", "nn", "--env-kwarg", "render_mode=ansi"])
    assert str(exc.value) == ("slam-gym: unknown render_mode 'ansi'; supported here: None, 'rgb_array', "
                              "'rgb_array_list' (and 'human' where pygame is installed)")
    assert main([*_RUN, "--agent", "nn", "--env-kwarg", "render_mode=rgb_array"]) == 0  # a supported mode plays


def test_human_render_mode_is_accepted_where_pygame_is_installed(monkeypatch):
    from slam_gym.env import check_render_mode

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a, **k: object() if name == "pygame" else real(name, *a, **k))
    check_render_mode("human")  # no error: gymnasium's HumanRendering will show the frames
    with pytest.raises(ValueError, match=r"supported here: None, 'rgb_array', 'rgb_array_list', 'human'$"):
        check_render_mode("ansi")


def test_run_turns_gymnasium_errors_during_an_episode_into_one_line(monkeypatch):
    import gymnasium

    import slam_gym.evaluation

    def fail(*a, **k):
        raise gymnasium.error.Error("Seed must be greater or equal to zero, actual value: -1")

    monkeypatch.setattr(slam_gym.evaluation, "run_episode", fail)
    with pytest.raises(SystemExit) as exc:
        main([*_RUN, "--agent", "nn"])
    assert str(exc.value) == "slam-gym: Seed must be greater or equal to zero, actual value: -1"


def test_run_learned_agent_without_torch_is_one_line(tmp_path):
    proc = _cli_without({"torch"}, [*_RUN, "--agent", "learned-ppo"], tmp_path)
    _one_line_error(proc, "slam-gym: ", "pip install 'slam-gym[learn]'")


def test_train_without_torch_is_one_line(tmp_path):
    proc = _cli_without({"torch"}, ["train", "--algo", "imitation", "--env", "SlamGym/MdaDense-v0", "--out",
                                    str(tmp_path / "runs")], tmp_path)
    _one_line_error(proc, "pip install 'slam-gym[learn]'", "torch")
    assert not (tmp_path / "runs").exists()


@pytest.fixture
def torch_or_skip():
    return pytest.importorskip("torch")


@pytest.mark.parametrize("kind", ["garbage", "empty", "foreign", "list"])
def test_run_with_a_bad_checkpoint_is_one_line(tmp_path, torch_or_skip, kind):
    torch = torch_or_skip
    path = tmp_path / f"{kind}.pt"
    if kind == "garbage":
        path.write_text("garbage\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "foreign":
        torch.save({"a": 1}, path)
    else:
        torch.save([1, 2], path)
    with pytest.raises(SystemExit) as exc:
        main([*_RUN, "--agent", "learned-ppo", "--agent-kwarg", f"checkpoint={path}"])
    msg = str(exc.value)
    assert msg.startswith(f"slam-gym: {path}: not a slam-gym checkpoint (") and "\n" not in msg


def _grid(tmp_path, agents='["nn"]') -> str:
    p = tmp_path / "grid.toml"
    p.write_text(f'[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = {agents}\nseeds = 1\n'
                 "env_kwargs = {episode_steps = 3}\n")
    return str(p)


def test_leaderboard_out_that_is_a_file_is_one_line(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x\n")
    with pytest.raises(SystemExit) as exc:
        main(["leaderboard", "--config", _grid(tmp_path), "--out", str(afile), "--workers", "1", "--quiet"])
    assert str(exc.value) == f"slam-gym: --out {afile} is a file, not a folder"
    assert afile.read_text() == "x\n"


@pytest.mark.parametrize("error", [PermissionError(13, "Permission denied", "/no/such/out"),
                                   RuntimeError("the ray backend needs Ray: pip install 'slam-gym[ray]'")])
def test_leaderboard_os_and_runtime_errors_are_one_line(tmp_path, monkeypatch, error):
    import slam_gym.leaderboard

    def fail(*a, **k):
        raise error

    monkeypatch.setattr(slam_gym.leaderboard, "run_leaderboard", fail)
    with pytest.raises(SystemExit) as exc:
        main(["leaderboard", "--config", _grid(tmp_path), "--out", str(tmp_path / "out"), "--quiet"])
    assert str(exc.value) == f"slam-gym: {error}"


def test_leaderboard_ray_backend_without_ray_is_one_line(tmp_path):
    proc = _cli_without({"ray"}, ["leaderboard", "--config", _grid(tmp_path), "--out", str(tmp_path / "out"),
                                  "--backend", "ray", "--workers", "1", "--quiet"], tmp_path)
    _one_line_error(proc, "slam-gym: ", "pip install 'slam-gym[ray]'")


def test_leaderboard_preset_and_config_are_exclusive(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["leaderboard", "--preset", "paper", "--config", _grid(tmp_path), "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert "not allowed with" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_leaderboard_ctrl_c_is_one_line_and_exit_130(tmp_path, monkeypatch, capsys):
    import slam_gym.leaderboard

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(slam_gym.leaderboard, "run_leaderboard", interrupted)
    try:
        rc = main(["leaderboard", "--config", _grid(tmp_path), "--out", str(tmp_path / "out"), "--quiet"])
    except KeyboardInterrupt:  # (uncaught, it would end the test session)
        pytest.fail("KeyboardInterrupt escaped the CLI")
    assert rc == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == \
        "slam-gym: interrupted; rerun with the same --out to resume"


def test_leaderboard_with_failed_episodes_exits_1(tmp_path, monkeypatch, capsys):
    import slam_gym.leaderboard

    result = {"markdown": "# table", "plots": [], "episodes_failed": 2}  # the shape run_leaderboard returns
    monkeypatch.setattr(slam_gym.leaderboard, "run_leaderboard", lambda *a, **k: result)
    assert main(["leaderboard", "--config", _grid(tmp_path), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    out, err = capsys.readouterr()
    assert "# table" in out
    assert err.strip().splitlines()[-1] == ("slam-gym: 2 episode(s) failed (see the errors above); fix the cause and "
                                            "rerun with the same --out to retry them")


def test_leaderboard_without_failures_exits_0(tmp_path, capsys):
    assert main(["leaderboard", "--config", _grid(tmp_path), "--out", str(tmp_path / "out"), "--workers", "1",
                 "--quiet"]) == 0
    assert "| nn |" in capsys.readouterr().out
