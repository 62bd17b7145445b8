"""Leaderboard: backends agree, a killed run resumes to the same tables, damaged files are refused, errors named."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

import slam_gym
from slam_gym import leaderboard
from slam_gym.leaderboard import ResultsFileError, run_leaderboard


def load_grid(*args, **kwargs):
    """The test grids name test agents as ``module:Class`` (tests/leaderboard_agents.py): they opt in to the import."""
    return leaderboard.load_grid(*args, allow_import=True, **kwargs)


GRID = """
rank_by = "pos_rmse"
[[grid]]
env = "SlamGym/MdaCircle-v0"
agents = ["oracle", "nn", "leaderboard_agents:AllClutter"]
seeds = [0, 1]
env_kwargs = {episode_steps = 40}
sweep = {clutter_density = [0.005, 0.02]}
"""


def grid_file(tmp_path, text=GRID):
    p = tmp_path / "grid.toml"
    p.write_text(text)
    return p


def tables(out: Path):
    """The final tables without the measured time (the only column that differs between runs)."""
    long = pd.read_csv(out / "results.csv")
    long = long[long["metric"] != "ms_per_step"].reset_index(drop=True)
    md = [line for line in (out / "leaderboard.md").read_text().splitlines()]
    return long, md


def strip_time(md_lines):
    out = []
    for line in md_lines:
        if line.startswith("| "):
            line = " | ".join(line.split(" | ")[:-1])  # drop the ms_per_step cell
        out.append(line)
    return out


def test_local_and_ray_backends_give_identical_tables(tmp_path):
    pytest.importorskip("ray")
    g = load_grid(config=grid_file(tmp_path))
    a = run_leaderboard(g, tmp_path / "local", backend="local", workers=2, progress=False)
    b = run_leaderboard(g, tmp_path / "ray", backend="ray", workers=2, progress=False)
    la, ma = tables(tmp_path / "local")
    lb, mb = tables(tmp_path / "ray")
    pd.testing.assert_frame_equal(la, lb)
    assert strip_time(ma) == strip_time(mb)
    # 2 densities x 3 agents x 2 seeds, the report's 12 columns without the time
    assert len(la) == 12 * (len(leaderboard.REPORT_COLUMNS) - 1) == 12 * 11
    assert a["plots"] and b["plots"]


def test_killed_run_resumes_to_the_same_tables(tmp_path):
    cfg = grid_file(tmp_path, GRID.replace("seeds = [0, 1]", "seeds = [0, 1, 2, 3]"))
    whole = tmp_path / "whole"
    first = run_leaderboard(load_grid(config=cfg), whole, workers=1, progress=False)
    assert first["timing"]["episodes_run"] == 24 and first["timing"]["episodes_s"] > 0
    again = run_leaderboard(load_grid(config=cfg), whole, workers=1, progress=False)  # resumed: nothing left to play
    assert again["timing"]["episodes_run"] == 0
    assert again["markdown"] == first["markdown"]
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    cmd = [sys.executable, "-m", "slam_gym.cli", "leaderboard", "--config", str(cfg), "--out", str(out),
           "--workers", "1", "--quiet", "--allow-import"]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    results = out / "results.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline:
        if results.exists() and results.read_text().count("\n") >= 4:  # header + 3 episodes
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its worker, mid-grid
    proc.wait()
    n_done = results.read_text().count("\n") - 1
    assert 3 <= n_done < 24, n_done
    assert not (out / "leaderboard.md").exists()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(x) for x in results.read_text().splitlines()[1:]]
    assert len(rows) == 24 and len({x["key"] for x in rows}) == 24  # nothing run twice, nothing lost
    lw, mw = tables(whole)
    lk, mk = tables(out)
    pd.testing.assert_frame_equal(lw, lk)
    assert strip_time(mw) == strip_time(mk)


def checked_line(record: dict) -> bytes:
    """A results-file line as the leaderboard writes it: the record plus the sha256 of its canonical JSON."""
    import hashlib

    canon = json.dumps(record, sort_keys=True, separators=(",", ":"))
    return (json.dumps({**record, "checksum": hashlib.sha256(canon.encode()).hexdigest()}) + "\n").encode()


HEADER = checked_line({"slam_gym_results": 2, "created": "2026-01-01T00:00:00"})
RECORD = checked_line({"key": "abc", "agent": "nn", "env_params": {"clutter_density": 0.01}})


@pytest.mark.parametrize("content, message", [
    (b"not json at all\n", "not a slam-gym results file"),
    (HEADER + RECORD + b'{"key": \n', r"results.jsonl: line 3 is not a results record \(not JSON\)"),
    (HEADER + RECORD + b'[1, 2]\n', r"line 3 is not a results record \(not a JSON object\)"),
    (HEADER + RECORD + RECORD[:-20], r"the last line is incomplete \(line 3\)"),  # a crash mid-write
    (b"", "empty"),
    (HEADER + b'{"key": "abc"}\n' + RECORD, r"results.jsonl: line 2 has no checksum; the file is damaged and was "
                                             r"left untouched. Remove that line"),
    (HEADER + RECORD.replace(b'"nn"', b'"jcbb"'), "line 2 does not match its checksum \\(it was edited or damaged\\)"),
    (HEADER + checked_line({"agent": "nn"}), r"line 2 is not a results record \(no task key\)"),
    (HEADER.replace(b"2026", b"2025") + RECORD, "line 1, the header, has no checksum or does not match it"),
    (b'{"slam_gym_results": 1, "created": "2025-01-01T00:00:00"}\n{"key": "abc"}\n',
     r"results.jsonl is a results file of format 1, written by an older slam-gym: this one reads format 2 \(a "
     r"checksum on every record\) and cannot resume it. It was left untouched: move it away or choose another --out"),
    (checked_line({"slam_gym_results": 3}), "format 3, written by a newer slam-gym.*upgrade slam-gym"),
])
def test_damaged_or_foreign_results_file_is_refused_and_untouched(tmp_path, content, message):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.jsonl").write_bytes(content)
    before = (out / "results.jsonl").stat()
    with pytest.raises(ResultsFileError, match=message):
        run_leaderboard(load_grid(config=grid_file(tmp_path)), out, workers=1, progress=False)
    assert (out / "results.jsonl").read_bytes() == content
    assert (out / "results.jsonl").stat().st_mtime_ns == before.st_mtime_ns
    assert not (out / "results.csv").exists()


def test_each_record_carries_the_checksum_of_its_content(tmp_path):
    cfg = grid_file(tmp_path, BLOCK + "seeds = 2\nenv_kwargs = {episode_steps = 5, clutter_density = 0.01}\n")
    run_leaderboard(load_grid(config=cfg), tmp_path / "o", workers=1, progress=False)
    lines = (tmp_path / "o" / "results.jsonl").read_bytes().splitlines(keepends=True)
    assert len(lines) == 3 and json.loads(lines[0])["slam_gym_results"] == 2
    for line in lines:  # recomputed here from the content: sha256 of its canonical JSON without the checksum
        record = json.loads(line)
        del record["checksum"]
        assert checked_line(record) == line


def test_a_record_edited_into_other_valid_json_is_refused_and_the_file_untouched(tmp_path):
    cfg = grid_file(tmp_path, BLOCK + "seeds = 2\nenv_kwargs = {episode_steps = 5, clutter_density = 0.01}\n")
    out = tmp_path / "o"
    first = run_leaderboard(load_grid(config=cfg), out, workers=1, progress=False)
    assert first["timing"]["episodes_run"] == 2
    again = run_leaderboard(load_grid(config=cfg), out, workers=1, progress=False)  # untampered: resumes
    assert again["timing"]["episodes_run"] == 0 and again["markdown"] == first["markdown"]
    path = out / "results.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    assert b'"clutter_density"' in lines[2]
    lines[2] = lines[2].replace(b'"clutter_density"', b'"clutter_densitx"')  # a parameter renamed in the middle
    json.loads(lines[2])  # still valid JSON: only the checksum tells
    tampered = b"".join(lines)
    path.write_bytes(tampered)
    csv_before = (out / "results.csv").read_bytes()
    with pytest.raises(ResultsFileError, match=rf"{path}: line 3 does not match its checksum \(it was edited or "
                                               r"damaged\); the file is damaged and was left untouched"):
        run_leaderboard(load_grid(config=cfg), out, workers=1, progress=False)
    assert path.read_bytes() == tampered
    assert (out / "results.csv").read_bytes() == csv_before  # the edited name never reaches the tables
    assert b"clutter_densitx" not in csv_before
    from slam_gym.cli import main

    with pytest.raises(SystemExit, match="slam-gym: .*line 3 does not match its checksum"):
        main(["leaderboard", "--config", str(cfg), "--out", str(out), "--workers", "1", "--quiet"])
    assert path.read_bytes() == tampered


def test_an_episode_that_raises_is_recorded_and_the_grid_goes_on(tmp_path):
    cfg = grid_file(tmp_path, GRID.replace('"leaderboard_agents:AllClutter"', '"leaderboard_agents:Boom"'))
    res = run_leaderboard(load_grid(config=cfg), tmp_path / "o", workers=2, progress=False)
    rows = [json.loads(x) for x in (tmp_path / "o" / "results.jsonl").read_text().splitlines()[1:]]
    errors = [r for r in rows if r["error"]]
    assert len(rows) == 12 and len(errors) == 4
    assert all("boom on purpose" in r["error"] for r in errors)
    assert "(2 failed)" in res["markdown"]
    assert res["episodes_failed"] == 4


@pytest.mark.parametrize("grid, message", [
    ('[[grid]]\nenv = "SlamGym/Nope-v0"\nagents = ["nn"]\n', "unknown env id 'SlamGym/Nope-v0'; registered"),
    ('[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["nope"]\n', "unknown agent 'nope'; known: \\["),
    ('rank_by = "accuracy"\n[[grid]]\nenv = "SlamGym/MdaCircle-v0"\n', "unknown metric 'accuracy'; valid"),
    ('[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nseed = 3\n', "unknown key"),
])
def test_unknown_names_are_clear_errors(tmp_path, grid, message):
    with pytest.raises(ValueError, match=message):
        load_grid(config=grid_file(tmp_path, grid))


def test_unknown_preset_and_cli_errors(capsys):
    with pytest.raises(ValueError, match=r"unknown preset 'fast'; known: \['paper', 'quick', 'real', 'standard'\]"):
        load_grid(preset="fast")
    from slam_gym.cli import main

    with pytest.raises(SystemExit, match="unknown metric"):
        main(["leaderboard", "--rank-by", "speed", "--out", "/nonexistent/never"])


def test_evaluate_api_returns_one_row_per_episode():
    df = slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", seeds=[3, 4], episode_steps=30)
    assert list(df["seed"]) == [3, 4]
    for col in ("agent", "agent_params", "env_id", "env_params", "pos_rmse", "missed_assoc_pct", "ms_per_step",
                "versions", "steps"):
        assert col in df.columns
    assert json.loads(df["env_params"][0]) == {"episode_steps": 30}
    assert (df["steps"] == 30).all()
    from leaderboard_agents import AllClutter

    df2 = slam_gym.evaluate(AllClutter(), "SlamGym/MdaCircle-v0", seeds=1, episode_steps=10)
    assert df2["agent"][0] == "all-clutter" and df2["assoc_tpr"][0] == 0.0


def test_records_flag_the_truth_fed_references_and_score_gospa_over_the_observed_landmarks(data_dir):
    rows = {a: slam_gym.evaluate(a, "SlamGym/PhdSynthetic-v0", seeds=1, episode_steps=40).iloc[0]
            for a in ("oracle", "nn", "phd3")}
    assert bool(rows["oracle"]["reference"]) and not rows["nn"]["reference"] and not rows["phd3"]["reference"]
    for a, r in rows.items():
        # PhdSynthetic scores gospa against all 160 landmarks; 40 steps see a few of them
        assert r["gospa_observed"] < 0.5 * r["gospa"], a
    # phd3 is scored on its own map, the back-end's figure kept beside it
    assert rows["phd3"]["estimator"] == "agent"
    assert rows["phd3"]["gospa_observed"] != rows["phd3"]["backend_gospa_observed"]


def test_evaluate_progress_bar_reaches_the_total_and_changes_no_result(monkeypatch, capsys):
    import tqdm

    updates = []  # (steps shown, total) after each update

    class Spy(tqdm.tqdm):
        def update(self, n=1):
            out = super().update(n)
            updates.append((self.n, self.total))
            return out

    monkeypatch.setattr(tqdm, "tqdm", Spy)
    quiet = slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", seeds=[1, 2], episode_steps=30)
    assert not updates and "nn on SlamGym" not in capsys.readouterr().err  # no bar unless asked
    shown = slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", seeds=[1, 2], episode_steps=30, progress=True)
    assert updates == [(n, 60) for n in range(1, 61)]  # one per step; the total known from the first step on
    err = capsys.readouterr().err
    assert "nn on SlamGym/MdaCircle-v0: 100%" in err and "60/60" in err and "episode 2/2, seed 2" in err
    timed = ["ms_per_step"]  # the agent's measured time is the one column that differs between runs
    pd.testing.assert_frame_equal(quiet.drop(columns=timed), shown.drop(columns=timed))
    # a user's on_step beside the bar: called once per step of every episode, the bar still advanced
    seen, updates[:] = [], []
    both = slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", seeds=[1, 2], episode_steps=30, progress=True,
                             on_step=lambda rec: seen.append(rec.step))
    assert seen == list(range(30)) * 2 and len(updates) == 60
    pd.testing.assert_frame_equal(quiet.drop(columns=timed), both.drop(columns=timed))


@pytest.mark.parametrize("agent", ["jcbb", "mda", "phd2b", "learned-imitation"])
def test_evaluate_warms_the_agent_up_untimed_and_its_episodes_do_not_change(agent):
    """evaluate's warm-up (the first steps of the first seed's episode, untimed) leaves every episode and every
    metric as without it, for an agent given by name (warmed up as its own instance) and for the same agent given as
    an object (warmed up itself, then reset); only the agents' measured time may differ."""
    from slam_gym import registry

    if agent.startswith("learned"):
        pytest.importorskip("torch")
    kw = dict(seeds=[2, 3], episode_steps=25, clutter_density=0.02)
    cold = slam_gym.evaluate(agent, "SlamGym/MdaCircle-v0", warm_up=False, **kw).drop(columns=["ms_per_step"])
    warm = slam_gym.evaluate(agent, "SlamGym/MdaCircle-v0", **kw).drop(columns=["ms_per_step"])
    pd.testing.assert_frame_equal(warm, cold)
    obj = slam_gym.evaluate(registry.make(agent), "SlamGym/MdaCircle-v0", **kw).drop(columns=["ms_per_step"])
    cols = [c for c in cold.columns if c not in ("agent_params",)]
    pd.testing.assert_frame_equal(obj[cols], cold[cols])


def test_evaluate_warm_up_plays_the_first_steps_of_the_first_seed():
    from leaderboard_agents import AllClutter
    from slam_gym.evaluation import WARM_UP_STEPS, play_warm_up

    class Counting(AllClutter):
        def __init__(self):
            super().__init__()
            self.acts, self.seeds = 0, []

        def reset(self, seed=None):
            self.seeds.append(seed)

        def act(self, problem):
            self.acts += 1
            return super().act(problem)

    a = Counting()
    slam_gym.evaluate(a, "SlamGym/MdaCircle-v0", seeds=[7, 8], episode_steps=10)
    assert a.acts == WARM_UP_STEPS + 20 and a.seeds == [7, 7, 8]
    b = Counting()
    slam_gym.evaluate(b, "SlamGym/MdaCircle-v0", seeds=[7], episode_steps=10, warm_up=False)
    assert b.acts == 10 and b.seeds == [7]
    import gymnasium as gym

    c = Counting()  # an episode shorter than the warm-up: it stops where the episode ends
    assert play_warm_up(gym.make("SlamGym/MdaCircle-v0", episode_steps=3), c, 0) == 3 and c.acts == 3


def test_each_agent_is_warmed_up_once_per_process_and_env_untimed_and_results_do_not_change(monkeypatch):
    """The first task of an (agent, settings, env id) in a process plays an untimed warm-up episode first (so that
    loading its kernels is not in ms_per_step); later ones do not; the episode's metrics are those of a plain run."""
    from slam_gym.leaderboard import backends
    from slam_gym.leaderboard.grid import Task
    from slam_gym.metrics import METRIC_COLUMNS

    monkeypatch.setattr(backends, "_WARMED", set())
    played = []
    real = backends.warm_up

    def spy(task, allow_import=False):
        s, error = real(task, allow_import)
        played.append((task.agent, task.seed, s > 0))
        return s, error

    monkeypatch.setattr(backends, "warm_up", spy)
    kw = {"episode_steps": 12, "clutter_density": 0.01}
    rows = [backends.run_task(Task("SlamGym/MdaCircle-v0", agent, seed, kw)) for agent, seed in
            [("nn", 3), ("nn", 4), ("jcbb", 3), ("nn", 3)]]
    assert played == [("nn", 3, True), ("nn", 4, False), ("jcbb", 3, True), ("nn", 3, False)]
    assert [r["warm_up_s"] > 0 for r in rows] == [True, False, True, False]
    assert all(r["error"] is None and r["warm_up_error"] is None for r in rows)
    plain = slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", [3], **kw).iloc[0]
    for c in (c for c in METRIC_COLUMNS if c != "ms_per_step"):
        assert rows[0][c] == pytest.approx(plain[c], rel=0, abs=0, nan_ok=True), c  # the same episode, bit for bit
        assert rows[3][c] == pytest.approx(rows[0][c], rel=0, abs=0, nan_ok=True), c
    # a warm-up that fails is recorded, the episode records its own error, and the next task tries again
    failing = Task("SlamGym/MdaCircle-v0", "ip", 1, {"episode_steps": 12, "no_such_parameter": 1})
    for _ in range(2):
        row = backends.run_task(failing)
        assert "no_such_parameter" in row["warm_up_error"] and "no_such_parameter" in row["error"]
    assert played[-2:] == [("ip", 1, True), ("ip", 1, True)]
    # an env whose episode_steps is None (the whole log) is warmed up on the first steps
    assert backends.warm_up_kwargs({"episode_steps": None, "a": 1}) == {"episode_steps": 5, "a": 1}
    assert backends.warm_up_kwargs({"episode_steps": 3}) == {"episode_steps": 3}


def test_star_leaves_out_agents_whose_extra_is_missing(monkeypatch):
    """A core install (no torch): "*" skips the learned agents and says why, instead of failing every episode."""
    import importlib.util

    real = importlib.util.find_spec

    def find_spec(name, *args, **kwargs):
        return None if name == "torch" else real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    g = load_grid(preset="quick")
    agents_in = {t.agent for t in g.tasks}
    assert "learned-imitation" not in agents_in and "learned-ppo" not in agents_in
    assert {"nn", "jcbb", "mda", "ip", "phd3", "oracle"} <= agents_in
    assert set(g.skipped) == {"learned-imitation", "learned-ppo"}
    assert all("slam-gym[learn]" in why for why in g.skipped.values())
    monkeypatch.undo()
    full = load_grid(preset="quick")  # with torch installed nothing is left out
    if real("torch") is not None:
        assert not full.skipped and {"learned-imitation", "learned-ppo"} <= {t.agent for t in full.tasks}


def test_exclude_leaves_agents_out_of_star(tmp_path):
    star = '[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = "*"\n'
    every = {t.agent for t in load_grid(config=grid_file(tmp_path, star)).tasks}
    g = load_grid(config=grid_file(tmp_path, star + 'exclude = ["phd1", "oracle-rbpf"]\n'))
    assert {t.agent for t in g.tasks} == every - {"phd1", "oracle-rbpf"} and "phd1" in every
    standard = {t.agent for t in load_grid(preset="standard").tasks}
    assert not {"phd1", "phd2b", "oracle-rbpf"} & standard and {"oracle", "nn", "jcbb", "mda", "ip"} <= standard
    for bad, message in (('exclude = ["nope"]', r"grid block 0: exclude names unknown agent\(s\) \['nope'\]"),
                         ('exclude = "phd1"', "grid block 0: exclude must be a list of agent names"),
                         ('agents = ["nn"]\nexclude = ["phd1"]', "exclude leaves agents out of agents = \"\\*\"")):
        text = star.replace('agents = "*"\n', "") + bad + "\n" if bad.startswith("agents") else star + bad + "\n"
        with pytest.raises(ValueError, match=message):
            load_grid(config=grid_file(tmp_path, text))


def test_named_learned_agent_without_torch_is_a_clear_error(monkeypatch):
    import agents

    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    with pytest.raises(ImportError, match=r"needs torch.*slam-gym\[learn\]"):
        agents.make("learned-imitation")


BLOCK = '[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["nn"]\n'


@pytest.mark.parametrize("grid, message", [
    (BLOCK + "seeds = 2.5\n", r"grid block 0: seeds must be a count \(an int >= 0\) or a list of ints >= 0, got 2.5"),
    (BLOCK + 'seeds = "abc"\n', "grid block 0: seeds must be .*got 'abc'"),
    (BLOCK + "seeds = -2\n", "grid block 0: seeds must be .*got -2"),
    (BLOCK + "seeds = [-1, 0]\n", r"grid block 0: seeds must be .*got \[-1, 0\]"),
    (BLOCK + "seeds = [1.0]\n", "grid block 0: seeds must be"),
    (BLOCK + "seeds = true\n", "grid block 0: seeds must be"),
    (BLOCK + "sweep = {clutter_density = 0.01}\n", "grid block 0: sweep.clutter_density must be a list"),
    (BLOCK + "sweep = 3\n", "grid block 0: sweep must be a table"),
    (BLOCK + "agent_kwargs = {nn = 1}\n", "grid block 0: agent_kwargs.nn must be a table"),
    (BLOCK + "agent_kwargs = 1\n", "grid block 0: agent_kwargs must be a table"),
    (BLOCK + "env_kwargs = 5\n", "grid block 0: env_kwargs must be a table, got 5"),
    ('[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = "nn"\n', "grid block 0: agents must be \"\\*\" or a list"),
    ('[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["nn", 3]\n', "grid block 0: agents must be"),
    ('[grid]\nenv = "SlamGym/MdaCircle-v0"\n', r"write each block as \[\[grid\]\], not \[grid\]"),
    ("grid = 5\n", "grid must be a list of tables"),
    ("grid = [5]\n", "grid block 0: must be a table"),
    (BLOCK + "[[grid]]\nenv = \"SlamGym/MdaCircle-v0\"\nseeds = 1.5\n", "grid block 1: seeds must be"),
])
def test_malformed_grid_files_are_one_line_errors_naming_block_and_key(tmp_path, grid, message):
    with pytest.raises(ValueError, match=message):
        load_grid(config=grid_file(tmp_path, grid))


@pytest.mark.parametrize("kwargs", ["{foo = 1}", "{max_nodes = 100}", "{jcbb = {max_nodes = 100}}"])
def test_agent_kwargs_not_keyed_by_an_agent_of_the_block_are_refused(tmp_path, kwargs):
    with pytest.raises(ValueError, match=r"grid block 0: agent_kwargs key '(foo|max_nodes|jcbb)' is not an agent "
                                         r"of the block \['nn'\]"):
        load_grid(config=grid_file(tmp_path, BLOCK + f"agent_kwargs = {kwargs}\n"))
    g = load_grid(config=grid_file(tmp_path, BLOCK.replace('["nn"]', '["nn", "jcbb"]')
                                   + "agent_kwargs = {jcbb = {max_nodes = 100}}\n"))
    assert [(t.agent, t.agent_kwargs) for t in g.tasks] == [("nn", {}), ("jcbb", {"max_nodes": 100})]


@pytest.mark.parametrize("grid, message", [
    (BLOCK.replace('["nn"]', '["nn", "nn"]'), "grid block 0: duplicate task: agent 'nn', seed 0 on SlamGym/MdaCircle"),
    (BLOCK + "seeds = [0, 0, 1]\n", "grid block 0: duplicate task: agent 'nn', seed 0"),
    (BLOCK + "seeds = 2\n" + BLOCK + "seeds = [1, 2]\n",
     r"grid block 1: duplicate task: agent 'nn', seed 1 on SlamGym/MdaCircle-v0 \(already in block 0\)"),
    (BLOCK + "sweep = {clutter_density = [0.01, 0.02]}\n" + BLOCK + "env_kwargs = {clutter_density = 0.02}\n",
     r"grid block 1: duplicate task: agent 'nn', seed 0 on SlamGym/MdaCircle-v0 with \{\"clutter_density\":0.02\} "
     r"\(already in block 0\)"),
])
def test_duplicate_tasks_in_a_grid_are_refused(tmp_path, grid, message):
    with pytest.raises(ValueError, match=message):
        load_grid(config=grid_file(tmp_path, grid))


def test_distinct_blocks_on_one_env_are_fine(tmp_path):
    g = load_grid(config=grid_file(tmp_path, BLOCK + "seeds = 2\n" + BLOCK + "seeds = [2, 3]\n"
                                   + BLOCK + "seeds = 1\nenv_kwargs = {clutter_density = 0.02}\n"))
    assert [t.seed for t in g.tasks] == [0, 1, 2, 3, 0]


@pytest.mark.parametrize("seeds", [0, -1, 2.0, [], [-1], [0, 1.5], "abc", True, None])
def test_evaluate_refuses_empty_or_invalid_seeds(seeds):
    with pytest.raises(ValueError, match=r"seeds must be an int >= 1 or a non-empty iterable of ints >= 0, got"):
        slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", seeds=seeds, episode_steps=5)


def test_evaluate_takes_numpy_and_range_seeds():
    import numpy as np

    df = slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", seeds=np.arange(2, 4), episode_steps=5)
    assert list(df["seed"]) == [2, 3]
    assert list(slam_gym.evaluate("nn", "SlamGym/MdaCircle-v0", seeds=range(1), episode_steps=5)["seed"]) == [0]


FLAKY = """
import os

import numpy as np

from slam_gym import CLUTTER


class Flaky:
    \"\"\"Fails while LB_FLAKY_FAIL=1 (a cause the user fixes between runs, e.g. a missing extra).\"\"\"

    name = "flaky"

    def reset(self, seed=None):
        if os.environ.get("LB_FLAKY_FAIL") == "1":
            raise RuntimeError("flaky on purpose")

    def act(self, problem):
        return np.full(problem.n_measurements, CLUTTER)
"""


def test_resume_retries_failed_episodes_and_the_result_counts_failures(tmp_path, monkeypatch):
    (tmp_path / "lb_flaky_agents.py").write_text(FLAKY)
    monkeypatch.syspath_prepend(str(tmp_path))  # spawned workers get the parent's sys.path
    cfg = grid_file(tmp_path, '[[grid]]\nenv = "SlamGym/MdaCircle-v0"\nagents = ["nn", "lb_flaky_agents:Flaky"]\n'
                              'seeds = 2\nenv_kwargs = {episode_steps = 10}\n')
    out = tmp_path / "o"
    monkeypatch.setenv("LB_FLAKY_FAIL", "1")
    first = run_leaderboard(load_grid(config=cfg), out, workers=2, progress=False)
    assert first["episodes_failed"] == 2 and first["timing"]["episodes_run"] == 4
    assert "(2 failed)" in first["markdown"]
    monkeypatch.setenv("LB_FLAKY_FAIL", "0")  # the cause is fixed: the rerun plays only the failed episodes
    second = run_leaderboard(load_grid(config=cfg), out, workers=2, progress=False)
    assert second["timing"]["episodes_run"] == 2 and second["episodes_failed"] == 0
    assert "failed" not in second["markdown"]
    lines = (out / "results.jsonl").read_text().splitlines()
    assert len(lines) == 1 + 4 + 2  # the failed records stay in the file; the newer ones win
    fresh = run_leaderboard(load_grid(config=cfg), tmp_path / "fresh", workers=2, progress=False)
    assert fresh["episodes_failed"] == 0
    la, ma = tables(out)
    lb, mb = tables(tmp_path / "fresh")
    pd.testing.assert_frame_equal(la, lb)
    assert strip_time(ma) == strip_time(mb)
    third = run_leaderboard(load_grid(config=cfg), out, workers=2, progress=False)  # nothing left to play
    assert third["timing"]["episodes_run"] == 0 and third["episodes_failed"] == 0


def _fake_rows(env_id, nees_by_agent, heading=0.1):
    from slam_gym.metrics import METRIC_COLUMNS

    return [{"env_id": env_id, "env_params": {}, "agent": a, "agent_params": {}, "seed": 0, "error": None,
             **{m: 1.0 for m in METRIC_COLUMNS}, "heading_rmse": heading, "nees": v}
            for a, v in nees_by_agent.items()]


def _ranked_agents(md, env_id):
    section = md.split(f"## {env_id}")[1].split("## ")[0]
    return [line.split(" | ")[1] for line in section.splitlines() if line.startswith("| ") and "rank" not in line]


def test_rank_by_nees_puts_the_closest_to_its_dof_first():
    from slam_gym.leaderboard import Grid, markdown, summarise

    grid = Grid((), {}, rank_by="nees")
    # the reviewer's MdaDynamic figures, plus an underconfident agent and one without a covariance (NaN)
    rows = _fake_rows("SlamGym/MdaDynamic-v0", {"nn": 4.66, "oracle": 3.86, "mda": 3.25, "under": 2.0,
                                                 "phd3": float("nan")})
    rows += _fake_rows("SlamGym/VictoriaPark-v0", {"a": 3.0, "b": 2.1}, heading=float("nan"))  # 2 dof: no heading
    md = markdown(grid, summarise(grid, rows)[1])
    assert "ranked by `nees` (closest to 3, its degrees of freedom, is best" in md
    assert "higher is better" not in md
    # |ln(nees / 3)|: mda 0.08, oracle 0.25, under 0.41, nn 0.44; NaN last
    assert _ranked_agents(md, "SlamGym/MdaDynamic-v0") == ["mda", "oracle", "under", "nn", "phd3"]
    assert _ranked_agents(md, "SlamGym/VictoriaPark-v0") == ["b", "a"]
    assert "`nees` has 2 degrees of freedom here" in md.split("## SlamGym/VictoriaPark-v0")[1]
    assert "degrees of freedom here" not in md.split("## SlamGym/VictoriaPark-v0")[0]
    other = markdown(Grid((), {}, rank_by="pos_rmse"), summarise(grid, rows)[1])
    assert "ranked by `pos_rmse` (lower is better)" in other and "degrees of freedom" not in other


@pytest.mark.parametrize("workers", [0, -1, 1.5, "2"])
def test_bad_workers_are_refused_before_anything_is_written(tmp_path, workers):
    out = tmp_path / "a" / "out"
    with pytest.raises(ValueError, match=r"workers \(--workers\) must be an int >= 1, got"):
        run_leaderboard(load_grid(config=grid_file(tmp_path)), out, workers=workers, progress=False)
    assert not (tmp_path / "a").exists()


def test_ray_backend_without_ray_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError, as on a core install
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=r"the ray backend \(--backend ray\) needs Ray: pip install 'slam-gym\[ray\]'"):
        run_leaderboard(load_grid(config=grid_file(tmp_path)), out, backend="ray", workers=1, progress=False)
    assert not out.exists()


def test_out_that_is_a_file_is_refused_and_untouched(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x\n")
    with pytest.raises(ValueError, match=r"--out .*afile is a file, not a folder"):
        run_leaderboard(load_grid(config=grid_file(tmp_path)), f, workers=1, progress=False)
    assert f.read_text() == "x\n"
    with pytest.raises(ValueError, match=r"cannot create the --out folder .*afile/sub"):
        run_leaderboard(load_grid(config=grid_file(tmp_path)), f / "sub", workers=1, progress=False)
    from slam_gym.cli import main

    with pytest.raises(SystemExit, match="slam-gym: --out .*afile is a file, not a folder"):
        main(["leaderboard", "--config", str(grid_file(tmp_path)), "--out", str(f), "--quiet", "--allow-import"])
    with pytest.raises(SystemExit, match=r"slam-gym: workers \(--workers\) must be an int >= 1"):
        main(["leaderboard", "--config", str(grid_file(tmp_path)), "--out", str(tmp_path / "w"), "--workers", "-1",
              "--quiet", "--allow-import"])
    assert not (tmp_path / "w").exists()


def test_a_start_that_fails_before_any_episode_leaves_no_results_file(tmp_path, monkeypatch):
    import slam_gym.leaderboard.run as lb

    def broken(tasks, workers, on_result, job=()):
        raise RuntimeError("the pool could not start")

    monkeypatch.setattr(lb, "run_local", broken)
    keep = tmp_path / "existing"  # a folder that was there before is kept, the ones this run made are not
    keep.mkdir()
    with pytest.raises(RuntimeError, match="could not start"):
        run_leaderboard(load_grid(config=grid_file(tmp_path)), keep / "a" / "b", workers=1, progress=False)
    assert keep.is_dir() and not any(keep.iterdir())
    # a resumed folder keeps its records when the restart fails
    monkeypatch.undo()
    cfg = grid_file(tmp_path, BLOCK + "seeds = 1\nenv_kwargs = {episode_steps = 5}\n")
    run_leaderboard(load_grid(config=cfg), tmp_path / "o", workers=1, progress=False)
    before = (tmp_path / "o" / "results.jsonl").read_bytes()
    monkeypatch.setattr(lb, "run_local", broken)
    cfg2 = grid_file(tmp_path, BLOCK + "seeds = 2\nenv_kwargs = {episode_steps = 5}\n")
    with pytest.raises(RuntimeError, match="could not start"):
        run_leaderboard(load_grid(config=cfg2), tmp_path / "o", workers=1, progress=False)
    assert (tmp_path / "o" / "results.jsonl").read_bytes() == before


# ---- the pre-flight: every env and agent is constructed once before anything is made or played ----------------------
@pytest.fixture
def nothing_played(monkeypatch):
    """Records the episodes handed to the local backend (none, where the pre-flight refuses the grid)."""
    import slam_gym.leaderboard.run as lb

    played = []
    monkeypatch.setattr(lb, "run_local", lambda tasks, workers, on_result, job=(): played.extend(tasks))
    return played


def test_a_missing_data_set_is_one_error_before_anything_is_written_or_played(tmp_path, monkeypatch, nothing_played):
    empty = tmp_path / "nodata"
    empty.mkdir()
    monkeypatch.setenv("SLAM_GYM_DATA", str(empty))
    cfg = grid_file(tmp_path, '[[grid]]\nenv = "SlamGym/Mrclam-v0"\nagents = ["nn", "oracle"]\nseeds = 3\n'
                              'env_kwargs = {robot = 1}\n' + BLOCK)  # 6 Mrclam episodes and a simulated one
    out = tmp_path / "out" / "lb"
    from slam_gym.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["leaderboard", "--config", str(cfg), "--out", str(out), "--workers", "1", "--quiet"])
    msg = str(exc.value)
    lines = msg.splitlines()
    assert lines[0] == "slam-gym: 1 problem in the grid, nothing was played:"
    assert len(lines) == 2 and lines[1].startswith("- SlamGym/Mrclam-v0 {robot: 1}: data set 'mrclam7': ")
    assert msg.count("missing file(s)") == 1 and str(empty) in lines[1]  # named once, not once per episode
    assert not nothing_played
    assert not (tmp_path / "out").exists()  # no folder, no results file


def test_bad_settings_and_render_modes_are_named_once_each_up_front(tmp_path, monkeypatch, nothing_played):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a, **k: None if name == "pygame"
                        else real(name, *a, **k))  # as on an install without pygame
    cfg = grid_file(tmp_path, BLOCK.replace('["nn"]', '["nn", "jcbb"]') + "seeds = 2\n"
                    "env_kwargs = {episode_steps = 5}\nsweep = {clutter_density = [0.01, 0.02]}\n"
                    "agent_kwargs = {jcbb = {max_nodes = -1}, nn = {bogus = 1}}\n"
                    + BLOCK.replace('["nn"]', '["oracle"]') + 'env_kwargs = {render_mode = "human"}\n'
                    + BLOCK.replace('["nn"]', '["oracle"]') + "env_kwargs = {bogus_parameter = 1}\n")
    with pytest.raises(ValueError) as exc:
        run_leaderboard(load_grid(config=cfg), tmp_path / "out", workers=1, progress=False)
    lines = str(exc.value).splitlines()
    assert lines[0] == "4 problems in the grid, nothing was played:"
    assert lines[1] == ("- SlamGym/MdaCircle-v0 {render_mode: \"human\"}: render_mode 'human' needs pygame, which is "
                        "not installed (pip install pygame); supported here: None, 'rgb_array', 'rgb_array_list'")
    assert lines[2].startswith("- SlamGym/MdaCircle-v0 {bogus_parameter: 1}: unknown scenario parameter(s) "
                               "['bogus_parameter']; valid: [")
    assert lines[3] == ("- agent 'nn' {bogus: 1}: nn: unknown setting(s) ['bogus']; valid: ['birth_density', "
                        "'global_assignment', 'metric', 'miss_cost', 'new_cost', 'new_landmarks', 'tentative']")
    assert lines[4] == ("- agent 'jcbb' {max_nodes: -1}: JCBBSettings.max_nodes: must be None or an integer >= 1, "
                        "got -1")  # 4 episodes of it, one line
    assert len(lines) == 5 and not nothing_played and not (tmp_path / "out").exists()


def test_a_resumed_run_checks_only_the_episodes_it_plays(tmp_path, monkeypatch):
    cfg = grid_file(tmp_path, BLOCK + "seeds = 1\nenv_kwargs = {episode_steps = 5}\n")
    out = tmp_path / "o"
    first = run_leaderboard(load_grid(config=cfg), out, workers=1, progress=False)
    assert first["timing"]["preflight_s"] > 0
    import slam_gym.leaderboard.run as lb

    def refuse(tasks, allow_import=False):
        raise AssertionError(f"checked {len(list(tasks))} episodes with none to play")

    monkeypatch.setattr(lb, "_preflight", refuse)
    again = run_leaderboard(load_grid(config=cfg), out, workers=1, progress=False)  # all done: the tables only
    assert again["timing"]["episodes_run"] == 0 and again["markdown"] == first["markdown"]


def test_the_real_preset_loads_and_the_paper_preset_holds_it():
    """The recorded-data track (not run here: whole logs): MRCLAM 7 robots 1-5 and Victoria Park with the PHD paper's
    added clutter, every available agent, and the same blocks in the paper preset."""
    from slam_gym.leaderboard.grid import _available_agents

    grid = leaderboard.load_grid(preset="real")
    available = set(_available_agents()[0])
    by_env: dict = {}
    for t in grid.tasks:
        by_env.setdefault(t.env_id, []).append(t)
    assert set(by_env) == {"SlamGym/Mrclam-v0", "SlamGym/VictoriaPark-v0"}
    mrclam = by_env["SlamGym/Mrclam-v0"]
    assert {t.env_kwargs["robot"] for t in mrclam} == {1, 2, 3, 4, 5}
    assert {t.env_kwargs["dataset"] for t in mrclam} == {7}
    assert all("episode_steps" not in t.env_kwargs for t in grid.tasks)  # whole logs
    assert {t.env_kwargs["clutter_rate"] for t in by_env["SlamGym/VictoriaPark-v0"]} == {5.0}
    for tasks in by_env.values():
        assert {t.agent for t in tasks} == available
    assert grid.sweeps["SlamGym/Mrclam-v0"] == ["robot"]
    paper = {t.key for t in leaderboard.load_grid(preset="paper").tasks}
    assert {t.key for t in grid.tasks} <= paper


def test_a_block_that_needs_a_missing_data_set_is_left_out_with_the_reason(tmp_path, monkeypatch):
    """``requires_data``: the standard preset's MRCLAM block is left out where the data are not there (the rest still
    plays), a grid of nothing but such blocks is one error naming them, and ``pair_over`` must name a swept
    parameter."""
    from slam_gym.leaderboard import load_grid

    with_data = load_grid(preset="standard")
    mrclam = [t for t in with_data.tasks if t.env_id == "SlamGym/Mrclam-v0"]
    assert {t.env_kwargs["robot"] for t in mrclam} == {1, 2, 3, 4, 5} and {t.seed for t in mrclam} == {0}
    assert with_data.pair_over == {"SlamGym/Mrclam-v0": "robot"}
    empty = tmp_path / "nodata"
    empty.mkdir()
    monkeypatch.setenv("SLAM_GYM_DATA", str(empty))
    without = load_grid(preset="standard")
    assert {t.key for t in without.tasks} == {t.key for t in with_data.tasks} - {t.key for t in mrclam}
    (why,) = [v for k, v in without.skipped.items() if k.startswith("block ")]
    assert "data set 'mrclam7' not found" in why and str(empty) in why
    with pytest.raises(ValueError, match=r"the grid has no episodes; block 0 \(SlamGym/Mrclam-v0\): left out: data "
                                         r"set 'mrclam7' not found"):
        load_grid(preset="real")
    cfg = grid_file(tmp_path, '[[grid]]\nenv = "SlamGym/Mrclam-v0"\nagents = ["nn"]\npair_over = "robot"\n')
    with pytest.raises(ValueError, match=r"grid block 0: pair_over must name one of the block's swept parameters "
                                         r"\[\], got 'robot'"):
        load_grid(config=cfg)
