"""Scenario validation: the length of a path."""

import gymnasium as gym
import numpy as np
import pytest

import slam_gym  # noqa: F401  (registers the env ids)
from slam_gym import paths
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
