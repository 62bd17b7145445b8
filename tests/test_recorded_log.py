"""Your own recorded log (slam_gym.recorded.log, log_env, manifest): the RecordedLog type and its builder, the file,
the env and its keywords (episode_steps, false_return_rate, the p_D model, gospa_c), truth shorter than the log, and
a log registered in the data directory, played in a fresh process by `slam-gym run` and `slam-gym leaderboard`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agents
import slam_gym
from slam_gym.datasets import DataCorruptError
from slam_gym.env import GOSPA_C, SlamGymEnv
from slam_gym.evaluation import run_episode
from slam_gym.metrics import gospa
from slam_gym.models import AckermannMotion, RangeBearingSensor, VelocityMotion
from slam_gym.recorded import (MANIFEST, RecordedLog, RecordedLogEnv, TruthCoverageWarning, load_log,
                               load_registered, log_scenario, model_from_spec, model_spec, register_log,
                               registered_logs)
from recorded_logs import TOY_MODEL, toy_lists, toy_log

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lists():
    return toy_lists()


@pytest.fixture(scope="module")
def log():
    return toy_log()


# ---------------------------------------------------------------------------------------------------------------------
# The type, its builder and its file
# ---------------------------------------------------------------------------------------------------------------------


def test_from_detections_groups_rows_of_one_time_into_frames(lists, log):
    t, z, o = lists[:3]
    frame_times = np.unique(t)
    np.testing.assert_array_equal(log.frame_times, frame_times)
    np.testing.assert_array_equal(np.diff(log.frame_start), [np.count_nonzero(t == ft) for ft in frame_times])
    np.testing.assert_array_equal(log.detections, z)  # the rows were already in time order
    np.testing.assert_array_equal(log.origins, o)
    assert not log.detections.flags.writeable and log.truth_dropped_frames == 0
    at = np.searchsorted(lists[5], frame_times)  # the frames are at truth samples: the truth there, exactly
    np.testing.assert_allclose(log.true_poses, lists[6][at], rtol=0, atol=1e-12)
    assert log.own_false_rate == pytest.approx(np.count_nonzero(o < 0) / frame_times.size)  # measured from origins


@pytest.mark.parametrize("field, value, match", [
    ("frame_times", [0.0, 0.0], "frame_times: must be strictly increasing"),
    ("frame_start", [0, 1], r"frame_start: must have shape \(3,\)"),
    ("frame_start", [0, 2, 1], "frame_start: must rise from 0 to the 1 detections"),
    ("detections", np.zeros((1, 3)), r"detections: must have shape \(\*, 2\)"),
    ("origins", [5], "origins: each must be a row of landmarks"),
    ("input_period", 0.0, "input_period: must be None or a finite number > 0"),
    ("initial_pose", None, "initial_pose: needed where the true pose"),
])
def test_bad_fields_are_refused_naming_the_field(field, value, match):
    good = dict(frame_times=[0.0, 1.0], frame_start=[0, 1, 1], detections=[[1.0, 0.0]], input_times=[0.0],
                inputs=[[1.0, 0.0]], initial_pose=[0.0, 0.0, 0.0], landmarks=[[1.0, 0.0]], origins=[0])
    RecordedLog(**good)
    with pytest.raises(ValueError, match=match):
        RecordedLog(**{**good, field: value})


def test_save_and_load_give_the_same_log(log, tmp_path):
    back = load_log(log.save(tmp_path / "toy.npz"))
    for name in ("frame_times", "frame_start", "detections", "input_times", "inputs", "true_poses", "landmarks",
                 "origins"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    assert (back.name, back.input_period, back.initial_pose) == ("toy", 0.5, None)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="is not a slam-gym log"):
        load_log(tmp_path / "other.npz")


# ---------------------------------------------------------------------------------------------------------------------
# The env
# ---------------------------------------------------------------------------------------------------------------------


def test_a_log_env_without_a_log_says_what_it_needs():
    with pytest.raises(ValueError, match=r"needs a log: log=NAME"):
        gym.make("SlamGym/RecordedLog-v0")


def test_the_log_env_passes_check_env_and_the_oracle_follows_the_truth(log):
    env = gym.make("SlamGym/RecordedLog-v0", log=log, **TOY_MODEL)  # a log object through gym.make
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    row = run_episode(env, agents.make("oracle"), seed=0)
    assert row["steps"] == log.n_frames
    assert row["assoc_tpr"] == 1.0 and row["assoc_tnr"] == 1.0
    assert row["pos_rmse"] < 0.3  # [m] landmark noise 0.1 m, exact commands: the oracle's filter stays close


def test_a_log_without_origins_gets_reference_identities(lists):
    t, z, o, ti, u, tt, tp, lm = lists
    real = o >= 0  # without origin truth, the log's false returns are real detections too: leave them out
    log = RecordedLog.from_detections(t[real], z[real], ti, u, truth_times=tt, truth_poses=tp, name="nolabels")
    env = RecordedLogEnv(log, **TOY_MODEL, clutter_rate=1.0)
    row = run_episode(env, agents.make("oracle"), seed=0)
    assert row["assoc_tnr"] == 1.0  # the added clutter is known exactly
    assert row["assoc_tpr"] > 0.95  # the oracle replays the reference run
    assert np.isnan(row["gospa"])  # no map truth


@pytest.mark.parametrize("make", ["log_env", "source"])
def test_episode_steps_cuts_the_log_and_more_than_it_has_is_refused(log, make):
    """The issue's case: 100 frames of a longer log asked, 100 played (it was the whole log before)."""
    n = log.n_frames
    if make == "log_env":
        env = RecordedLogEnv(log, **TOY_MODEL, episode_steps=20)
    else:  # the low-level route: a source and a scenario of one's own
        sc = log_scenario(log).replace(**TOY_MODEL, episode_steps=20)
        env = SlamGymEnv(sc, source=log.source(sc, VelocityMotion(), RangeBearingSensor()))
    assert env.scenario.episode_steps == 20
    assert run_episode(env, agents.make("nn"), seed=0)["steps"] == 20
    with pytest.raises(ValueError, match=rf"episode_steps={n + 1}: the log has only {n} frames"):
        if make == "log_env":
            RecordedLogEnv(log, **TOY_MODEL, episode_steps=n + 1)
        else:
            sc = log_scenario(log).replace(**TOY_MODEL, episode_steps=n + 1)
            SlamGymEnv(sc, source=log.source(sc, VelocityMotion(), RangeBearingSensor()))
    with pytest.raises(ValueError, match="episode_steps"):
        RecordedLogEnv(log, episode_steps=0)


def test_truth_shorter_than_the_log_is_warned_and_counted(lists):
    """Truth cut at 40 s of a 60 s log: the frames after it are dropped with a warning, and counted (the counts
    checked against the lists) in the log, the reset info and the episode's metrics."""
    t, z, o, ti, u, tt, tp, lm = lists
    cut = tt <= 40.0
    after = t > tt[cut][-1]
    assert after.sum() > 20
    with pytest.warns(TruthCoverageWarning, match=rf"{np.unique(t[after]).size} frame\(s\) with {after.sum()} "
                                                    r"detection\(s\) are dropped"):
        log = RecordedLog.from_detections(t, z, ti, u, origins=o, truth_times=tt[cut], truth_poses=tp[cut],
                                          landmarks=lm, name="short")
    assert log.truth_dropped_detections == after.sum() and log.frame_times[-1] <= 40.0
    env = RecordedLogEnv(log, **TOY_MODEL)
    _, info = env.reset(seed=0)
    assert info["truth_dropped_frames"] == np.unique(t[after]).size
    assert info["truth_dropped_detections"] == after.sum()
    metrics = env.episode_metrics()
    assert metrics["truth_dropped_frames"] == np.unique(t[after]).size
    assert metrics["truth_dropped_detections"] == after.sum()


# ---------------------------------------------------------------------------------------------------------------------
# The filter's keywords, on a simulated env and on a log (the recorded data sets: test_recorded.py)
# ---------------------------------------------------------------------------------------------------------------------


def _make(kind, log, **kw):
    if kind == "simulated":
        return gym.make("SlamGym/MdaCircle-v0", episode_steps=30, **kw).unwrapped
    return RecordedLogEnv(log, **TOY_MODEL, **kw)


@pytest.mark.parametrize("kind", ["simulated", "log"])
def test_false_return_rate_is_what_the_problem_states(kind, log):
    env = _make(kind, log)
    default = env.backend.clutter_rate
    assert default == pytest.approx(env.scenario.expected_clutter + (log.own_false_rate if kind == "log" else 0.0))
    env = _make(kind, log, false_return_rate=0.75)
    env.reset(seed=0)
    p = env.problem
    assert p.clutter_rate == 0.75 and p.clutter_density == pytest.approx(0.75 / env.scenario.footprint_area)
    for bad in (-1.0, float("nan"), "1", True):
        with pytest.raises(ValueError, match="false_return_rate"):
            _make(kind, log, false_return_rate=bad)


@pytest.mark.parametrize("kind", ["simulated", "log"])
def test_the_p_d_model_reaches_the_problem(kind, log):
    """Linear (a Scenario field) and a callable of one's own (``p_detect_fn``): the problem's p_D of each landmark
    in view is the model at its predicted range."""
    for kw, expect in ((dict(p_detect=0.6, p_detect_model="linear"), lambda r, sc: 0.6 * (1 - r / sc.max_range)),
                       (dict(p_detect_fn=lambda r: 0.5 + 0.0 * r), lambda r, sc: 0.5 + 0.0 * r)):
        env = _make(kind, log, **kw)
        env.reset(seed=0)
        p = env.problem
        for _ in range(10):  # until the map has landmarks in view
            if p.n_landmarks and np.count_nonzero(p.p_detect):
                break
            env.step(slam_gym.Decisions(np.full(p.n_measurements, slam_gym.NEW)))
            p = env.problem
        seen = p.p_detect > 0
        assert seen.any()
        r = p.z_pred[0, seen, 0]  # the predicted ranges from the current pose (nothing is deferred)
        np.testing.assert_allclose(p.p_detect[seen], expect(r, env.scenario), rtol=1e-12)
    with pytest.raises(ValueError, match="p_detect_fn must be a callable"):
        _make(kind, log, p_detect_fn=0.5)


@pytest.mark.parametrize("kind", ["simulated", "log"])
def test_gospa_c_sets_the_final_map_cut_off(kind, log):
    scores = {}
    for c in (None, 0.01):
        env = _make(kind, log, **({} if c is None else {"gospa_c": c}))
        assert env.gospa_c == (GOSPA_C if c is None else c)
        run_episode(env, agents.make("oracle"), seed=0)
        truth, est = env.map_truth(), env.backend.landmark_means[env.backend.lm_confirmed]
        m = env.episode_metrics()
        assert m["gospa"] == pytest.approx(gospa(truth, est, c=env.gospa_c)["gospa"])
        assert m["gospa_observed"] == pytest.approx(gospa(env.observed_truth(), est, c=env.gospa_c)["gospa"])
        scores[c] = m["gospa"]
    # every landmark is mapped further than 1 cm from its truth, so each pair costs c there: less than at 20 m
    assert scores[0.01] < scores[None]
    with pytest.raises(ValueError, match="gospa_c must be a finite number > 0"):
        _make(kind, log, gospa_c=0.0)


# ---------------------------------------------------------------------------------------------------------------------
# The manifest: a log registered in the data directory
# ---------------------------------------------------------------------------------------------------------------------


def test_register_and_read_back_with_models_and_settings(log, tmp_path):
    motion = AckermannMotion(wheelbase=2.0, laser_a=0.5)
    manifest = register_log("toy", log, motion, data_dir=tmp_path, **TOY_MODEL, gospa_c=2.0)
    assert manifest == tmp_path / MANIFEST and set(registered_logs(tmp_path)) == {"toy"}
    entry = load_registered("toy", tmp_path)
    assert entry.motion_model == motion and entry.sensor_model == RangeBearingSensor()
    assert entry.settings == {**TOY_MODEL, "control_noise": list(TOY_MODEL["control_noise"]), "gospa_c": 2.0}
    np.testing.assert_array_equal(entry.log.detections, log.detections)
    env = gym.make("SlamGym/RecordedLog-v0", log="toy", data_dir=tmp_path).unwrapped
    assert env.gospa_c == 2.0 and env.scenario.range_noise == 0.1 and env.source.motion_model == motion
    with pytest.raises(ValueError, match="registered already"):
        register_log("toy", log, data_dir=tmp_path)
    with pytest.raises(ValueError, match="unknown scenario parameter"):
        register_log("bad", log, data_dir=tmp_path, no_such_field=1)
    with pytest.raises(ValueError, match="a log name must be"):
        register_log("../up", log, data_dir=tmp_path)
    assert set(registered_logs(tmp_path)) == {"toy"}  # nothing half-written by the refusals
    with pytest.raises(ValueError, match=r"no log 'nope' is registered .*registered: \['toy'\]"):
        gym.make("SlamGym/RecordedLog-v0", log="nope", data_dir=tmp_path)
    # a changed file is caught by its digest
    (tmp_path / "logs" / "toy.npz").write_bytes((tmp_path / "logs" / "toy.npz").read_bytes() + b"\0")
    with pytest.raises(DataCorruptError, match="SHA-256"):
        load_registered("toy", tmp_path)


def test_a_model_named_as_module_class_needs_the_import_opt_in():
    spec = {"model": "recorded_logs_models:Turn", "gain": 2.0}
    with pytest.raises(ValueError, match="allow_import=True"):
        model_from_spec(spec, "motion")
    with pytest.raises(ValueError, match="unknown motion model 'warp'"):
        model_from_spec({"model": "warp"}, "motion")
    assert model_from_spec(model_spec(VelocityMotion(), "motion"), "motion") == VelocityMotion()


def _cli(args, data: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "SLAM_GYM_DATA": str(data), "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get(
        "PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "slam_gym.cli", *args], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=600)


def test_a_registered_log_is_played_by_run_and_the_leaderboard_in_a_fresh_process(log, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    register_log("toy", log, data_dir=data, **TOY_MODEL, episode_steps=30)
    listed = _cli(["list"], data, tmp_path)
    assert listed.returncode == 0 and "  toy" in listed.stdout.split("recorded logs")[1]
    run = _cli(["run", "--env", "SlamGym/RecordedLog-v0", "--env-kwarg", "log=toy", "--agent", "nn", "--json",
                "--quiet"], data, tmp_path)
    assert run.returncode == 0, run.stderr
    row = json.loads(run.stdout)[0]
    here = run_episode(gym.make("SlamGym/RecordedLog-v0", log="toy", data_dir=data), agents.make("nn"), seed=0)
    assert row["steps"] == 30 and row["assoc_tpr"] == here["assoc_tpr"] and row["pos_rmse"] == here["pos_rmse"]
    grid = tmp_path / "grid.toml"
    grid.write_text('[[grid]]\nenv = "SlamGym/RecordedLog-v0"\nagents = ["nn", "oracle"]\nseeds = 1\n'
                    'env_kwargs = { log = "toy" }\n')
    board = _cli(["leaderboard", "--config", str(grid), "--out", str(tmp_path / "board"), "--workers", "1",
                  "--quiet"], data, tmp_path)
    assert board.returncode == 0, board.stderr
    md = (tmp_path / "board" / "leaderboard.md").read_text()
    assert "SlamGym/RecordedLog-v0" in md and "`log=toy`" in md
    records = [json.loads(x) for x in (tmp_path / "board" / "results.jsonl").read_text().splitlines()[1:]]
    assert {r["agent"] for r in records} == {"nn", "oracle"} and all(r["steps"] == 30 for r in records)


def test_the_real_data_evaluation_takes_a_registered_log(log, tmp_path):
    from slam_gym import reproduce

    data = tmp_path / "data"
    data.mkdir()
    register_log("toy", log, data_dir=data, **TOY_MODEL)
    out = reproduce.run("reproduce", "real-data", tmp_path / "out", quick=True, datasets=["toy"],
                        agents=["nn", "oracle"], data_dir=str(data))
    rows = {r["agent"]: r for r in out["rows"]}
    assert set(rows) == {"dead-reckoning", "known-map-ekf", "nn", "oracle"}
    assert rows["oracle"]["dataset"] == "toy" and rows["oracle"]["steps"] == 40 and not rows["oracle"]["error"]
    assert rows["known-map-ekf"]["pos_rmse"] < 0.3  # the toy's map and origins are exact truth
    assert (tmp_path / "out" / "toy_paths.png").is_file()
    # the page names the plot it wrote, and no other
    assert "the paths: toy_paths.png." in (tmp_path / "out" / "real_data.md").read_text()
