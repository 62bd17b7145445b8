"""Scenario validation: the length of a path, and the memory guards checked when a Scenario is made."""

import re
import time
import tracemalloc

import gymnasium as gym
import numpy as np
import pytest

import slam_gym
from slam_gym import paths, resources
from slam_gym.leaderboard import PRESETS as LEADERBOARD_PRESETS
from slam_gym.leaderboard import load_grid
from slam_gym.recorded import MRCLAM_SCENARIO, VICTORIA_PARK_SCENARIO
from slam_gym.scenarios import PRESETS, Scenario, get_preset
from slam_gym.sources import true_trajectory

MDA_DENSE_FRAMES = 1056  # frames of the MdaDense waypoint path: the last one comes within 3 m of (85, 85)


def test_a_waypoint_path_ends_at_the_frame_that_reaches_its_last_waypoint():
    sc = Scenario(name="Short", path="waypoints", waypoints=((0.0, -20.0), (10.0, -20.0)), episode_steps=10)
    n = paths.waypoint_frames(sc, 1000)
    assert 30 < n < 40  # 7 m to go at 0.2 m a frame
    poses, controls = true_trajectory(sc.replace(episode_steps=n))
    assert poses.shape == (n, 3) and controls.shape == (n - 1, 2)
    to_last = np.hypot(*(poses[:, :2] - sc.waypoints[-1]).T)
    assert to_last[-1] < paths.SWITCH_RADIUS <= to_last[-2]  # the last frame is the first within the radius
    with pytest.raises(ValueError, match=rf"Scenario.episode_steps={n + 1}: the waypoint path of Short ends after "
                                         rf"{n} frames \(its last waypoint is reached\); at most {n}$"):
        sc.replace(episode_steps=n + 1)


def test_mda_dense_path_length_refusal_and_presets_within_it():
    dense = get_preset("MdaDense")
    assert paths.waypoint_frames(dense, 10_000) == MDA_DENSE_FRAMES
    # the presets' 900 steps are within the path, and so is every shorter episode
    for name in ("MdaDense", "MdaDynamic"):
        assert PRESETS[name].episode_steps == 900 <= MDA_DENSE_FRAMES
    whole = dense.replace(episode_steps=MDA_DENSE_FRAMES)  # exactly the path's length: accepted
    poses, _ = true_trajectory(whole)
    assert np.hypot(*(poses[-1, :2] - dense.waypoints[-1])) < paths.SWITCH_RADIUS
    assert np.array_equal(true_trajectory(dense)[0], poses[:900])  # a shorter episode is a prefix of the path
    for steps in (MDA_DENSE_FRAMES + 1, 5000):
        with pytest.raises(ValueError, match=rf"Scenario.episode_steps={steps}: the waypoint path of MdaDense ends "
                                             rf"after {MDA_DENSE_FRAMES} frames.*at most {MDA_DENSE_FRAMES}"):
            gym.make("SlamGym/MdaDense-v0", episode_steps=steps)
    with pytest.raises(ValueError, match="MdaDynamic ends after 1056 frames"):
        gym.make("SlamGym/MdaDynamic-v0", episode_steps=5000)


def test_the_circle_laps():
    circle = get_preset("MdaCircle")
    laps = 3
    poses, controls = true_trajectory(circle.replace(episode_steps=laps * circle.episode_steps + 1))
    np.testing.assert_allclose(np.hypot(poses[:, 0], poses[:, 1]), 20.0, atol=0.5)  # drifts out ~0.1 m a lap
    turned = np.unwrap(poses[:, 2])[-1] - poses[0, 2]
    assert abs(turned - laps * 2 * np.pi) < 0.1  # three full turns
    for lap in range(1, laps + 1):  # back near the start after each lap
        assert np.hypot(*(poses[lap * circle.episode_steps, :2] - poses[0, :2])) < 1.0
    assert np.array_equal(poses[: circle.episode_steps], true_trajectory(circle)[0])
    assert np.all(controls == controls[0])


def test_a_world_file_with_too_few_controls_is_refused():
    with pytest.raises(ValueError, match="too few controls for episode_steps=4000"):
        true_trajectory(get_preset("PhdSynthetic"), np.zeros((100, 2)))


# ---- memory guards ------------------------------------------------------------------------------------------------
# settings that used to exhaust the machine (24 GB then killed, 15.9 GB and still running, MemoryError, ...), and the
# recorded envs (refused before their log is read)
HEAVY = [
    ("SlamGym/MdaCircle-v0", "clutter_rate", 1e9, "per step"),
    ("SlamGym/MdaDense-v0", "clutter_density", 1e3, "per step"),
    ("SlamGym/MdaDynamic-v0", "moving_object_density", 100.0, "per step"),
    ("SlamGym/MdaDense-v0", "max_measurements", 10**6, "for the observation and action"),
    ("SlamGym/MdaDense-v0", "n_candidates", 10**6, "for the observation and action"),
    ("SlamGym/MdaCircle-v0", "n_landmarks", 10**7, "for the map"),
    ("SlamGym/MdaDense-v0", "n_landmarks", 10**7, "for the map"),
    ("SlamGym/MdaCircle-v0", "episode_steps", 10**12, "for the episode"),
    ("SlamGym/MdaDense-v0", "episode_steps", 10**12, "for the episode"),  # before the waypoint follower runs
    ("SlamGym/Mrclam-v0", "clutter_rate", 1e9, "per step"),
    ("SlamGym/VictoriaPark-v0", "max_measurements", 10**6, "for the observation and action"),
]


@pytest.mark.parametrize("env_id, field, value, what", HEAVY, ids=[f"{e[8:-3]}-{f}" for e, f, _, _ in HEAVY])
def test_a_setting_too_big_for_memory_fails_fast_naming_the_field(env_id, field, value, what, tmp_path, monkeypatch):
    monkeypatch.setenv("SLAM_GYM_DATA", str(tmp_path))  # an empty data folder: a refusal after the log read would fail
    tracemalloc.start()  # numpy reports its allocations to tracemalloc, so the peak includes every array
    try:
        t0 = time.process_time()
        with pytest.raises(ValueError) as exc:
            gym.make(env_id, **{field: value})
        seconds = time.process_time() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # the refusal is arithmetic on the fields (about a millisecond and tens of kB here); the bounds leave room for a
    # slow, shared machine and still sit far below what these settings took before the guard (GBs, and minutes)
    assert seconds < 1.0 and peak < 1e9
    message = str(exc.value)
    assert message.startswith(f"Scenario.{field}={value!r}: about ")
    assert re.search(rf" GB {what} \(.+\), over memory_limit_gb=0\.5; pass memory_limit_gb=[0-9.e+]+ to allow it$",
                     message), message


def test_the_view_table_names_both_of_its_fields():
    # 32 (3 + 2 x 1000)^2 B = 0.13 GB for the map and 1e5 x 780 B for the episode pass; the table is 1e5 x 1000 x 56 B
    with pytest.raises(ValueError, match=r"^Scenario\.episode_steps=100000: about 5\.6 GB at reset \(the simulator's "
                                         r"view table: episode_steps=100000 x n_landmarks=1000 entries x 56 B\)"):
        get_preset("MdaCircle").replace(episode_steps=100_000, n_landmarks=1000)


# the largest value each field may take on MdaCircle under the default 0.5 GB, by the documented formulas
BOUNDS = [
    ("n_landmarks", 1974),  # 4 covariances x 8 B x (3 + 2 L)^2 <= 5e8
    ("max_measurements", 702_247),  # M (104 + 4 x 152) B <= 5e8
    ("n_candidates", 51_397),  # 64 (104 + 152 K) B <= 5e8
    ("episode_steps", 641_025),  # (40 + 330 + 410) B a frame <= 5e8
]


@pytest.mark.parametrize("field, bound", BOUNDS)
def test_a_larger_memory_limit_lets_a_value_just_over_the_default_bound_through(field, bound):
    circle = get_preset("MdaCircle")
    assert circle.memory_limit_gb == 0.5
    assert getattr(circle.replace(**{field: bound}), field) == bound  # the bound itself passes
    with pytest.raises(ValueError, match=rf"^Scenario\.{field}={bound + 1}: about 0\.5 GB .*; pass "
                                         rf"memory_limit_gb=0\.51 to allow it$"):
        circle.replace(**{field: bound + 1})
    # only the Scenario is made: the memory is never allocated
    sc = circle.replace(**{field: bound + 1}, memory_limit_gb=0.51)
    assert getattr(sc, field) == bound + 1 and sc.memory_limit_gb == 0.51
    with pytest.raises(ValueError, match=rf"Scenario\.{field}={10 * bound}: .*over memory_limit_gb=0\.51"):
        circle.replace(**{field: 10 * bound}, memory_limit_gb=0.51)  # the raised limit is a limit too


def test_the_suggested_limit_admits_the_setting():
    for field, value in (("clutter_rate", 1e9), ("clutter_density", 1e3), ("n_landmarks", 10**7),
                         ("max_measurements", 10**6), ("n_candidates", 10**6), ("episode_steps", 10**12)):
        with pytest.raises(ValueError) as exc:
            get_preset("MdaCircle").replace(**{field: value})
        limit = float(re.search(r"pass memory_limit_gb=(\S+) to allow it", str(exc.value)).group(1))
        estimate = float(re.search(r": about (\S+) GB", str(exc.value)).group(1))
        assert estimate <= limit < 1.1 * estimate + 0.01
        assert getattr(get_preset("MdaCircle").replace(**{field: value}, memory_limit_gb=limit), field) == value


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "4", True, None])
def test_memory_limit_gb_is_validated(bad):
    with pytest.raises(ValueError, match="Scenario.memory_limit_gb: must be a finite number > 0"):
        gym.make("SlamGym/MdaCircle-v0", memory_limit_gb=bad)


def test_every_preset_and_leaderboard_grid_is_well_within_the_default_limit():
    scenarios = list(PRESETS.values()) + [MRCLAM_SCENARIO.replace(episode_steps=2032),  # the logs' lengths
                                          VICTORIA_PARK_SCENARIO.replace(episode_steps=7228)]
    for name in LEADERBOARD_PRESETS:
        for task in load_grid(name).tasks:
            if task.env_id in slam_gym.SIMULATED_ENVS:
                scenarios.append(get_preset(slam_gym.SIMULATED_ENVS[task.env_id]).replace(**task.env_kwargs))
    assert len(scenarios) > 20
    for sc in scenarios:
        for e in resources.memory_estimates(sc):  # 10x headroom: the largest is PhdSynthetic's view table, 36 MB
            assert e.bytes < 0.1 * sc.memory_limit_gb * resources.GB, (sc.name, e)
