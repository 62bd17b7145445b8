"""The noise-free path of a simulated scenario: its true poses and the controls that drive it.

``Scenario.path`` picks one of three:

- ``"circle"``: constant controls that turn on a circle of ``circle_radius``. It repeats: an episode longer than one
  lap drives lap after lap.
- ``"waypoints"``: a pure-pursuit follower that drives through the waypoints in order, starting at
  ``initial_pose`` (taken to be at the first one) and heading for the second. The path is open: it ends at the frame
  that comes within :data:`SWITCH_RADIUS` of the last waypoint, and an episode longer than that is refused when the
  scenario is made (:func:`waypoint_frames` tells the length).
- ``"controls"``: the world file's controls, in order; a file with fewer than the episode needs is refused.

Recorded data sets bring their own paths (:mod:`slam_gym.recorded`).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np

from . import models

if TYPE_CHECKING:
    from .scenarios import Scenario

__all__ = ["SWITCH_RADIUS", "motion_model", "true_trajectory", "waypoint_frames", "waypoint_path_ended"]

SWITCH_RADIUS = 3.0  #: [m] the follower heads for the next waypoint (or ends, at the last) within this distance


def motion_model(scenario: Scenario):
    """The motion model object of a scenario (:mod:`slam_gym.models`)."""
    return _motion_model(scenario.motion, scenario.wheelbase)


def _motion_model(motion: str, wheelbase: float):
    if motion == "velocity":
        return models.VelocityMotion()
    return models.AckermannMotion(wheelbase=wheelbase)


def true_trajectory(scenario: Scenario, world_controls: np.ndarray | None = None):
    """Noise-free poses (K + 1, 3) and controls (K, 2) of a scenario's path (the same for every seed).

    K + 1 = ``episode_steps`` frames. ValueError where the path is shorter than that: a world file with too few
    controls, or a waypoint path that ends first (a validated Scenario never has the latter).
    """
    K = scenario.episode_steps - 1  # inputs between the episode's frames
    if scenario.path == "waypoints":
        poses, controls = _follow_waypoints(*_waypoint_key(scenario), K + 1)
        if poses.shape[0] < K + 1:
            raise ValueError(waypoint_path_ended(scenario, poses.shape[0]))
        return poses, controls
    motion = motion_model(scenario)
    poses = np.empty((K + 1, 3))
    poses[0] = scenario.initial_pose
    if scenario.path == "controls":
        if world_controls is None or world_controls.shape[0] < K:
            raise ValueError(f"the world file has too few controls for episode_steps={K + 1}")
        controls = np.asarray(world_controls[:K], dtype=float)
        for k in range(K):
            poses[k + 1] = motion.predict(poses[k], controls[k], scenario.dt)[0]
        return poses, controls
    # the circle: the same control at every step, so the path laps for as long as the episode asks
    controls = np.empty((K, 2))
    if scenario.motion == "ackermann":
        u = (scenario.speed, np.arctan(scenario.wheelbase / scenario.circle_radius))
    else:
        u = (scenario.speed, scenario.speed / scenario.circle_radius)
    controls[:] = u
    for k in range(K):
        poses[k + 1] = motion.predict(poses[k], controls[k], scenario.dt)[0]
    return poses, controls


def waypoint_frames(scenario: Scenario, n_frames: int) -> int:
    """Frames of a scenario's waypoint path, counted up to ``n_frames``.

    Returns ``n_frames`` where the path lasts at least that long, and otherwise its length: the number of frames up
    to and including the one that reaches the last waypoint. The cost is one follower step per frame counted (about
    0.1 ms each); the answer is cached by the path's own fields, so scenarios that differ elsewhere share it.
    """
    return _waypoint_frames(*_waypoint_key(scenario), int(n_frames))


def waypoint_path_ended(scenario: Scenario, frames: int) -> str:
    """The refusal of an ``episode_steps`` beyond a waypoint path of ``frames`` frames."""
    return (f"Scenario.episode_steps={scenario.episode_steps!r}: the waypoint path of {scenario.name} ends after "
            f"{frames} frames (its last waypoint is reached); at most {frames}")


def _waypoint_key(scenario: Scenario) -> tuple:
    """The fields that fix a waypoint path, in :func:`_follow_waypoints`'s order (hashable: the cache key)."""
    return (tuple(tuple(w) for w in scenario.waypoints), tuple(scenario.initial_pose), scenario.speed, scenario.dt,
            scenario.motion, scenario.wheelbase, scenario.max_steering)


@functools.lru_cache(maxsize=256)
def _waypoint_frames(waypoints, initial_pose, speed, dt, motion, wheelbase, max_steering, n_frames) -> int:
    return _follow_waypoints(waypoints, initial_pose, speed, dt, motion, wheelbase, max_steering, n_frames)[0].shape[0]


def _follow_waypoints(waypoints, initial_pose, speed, dt, motion, wheelbase, max_steering, n_frames):
    """Pure pursuit through the waypoints on the true pose, for at most ``n_frames`` frames.

    Returns poses (m, 3) and controls (m - 1, 2): m = ``n_frames``, or fewer where the path ends first (its last
    frame is the first that comes within :data:`SWITCH_RADIUS` of the last waypoint while heading for it).
    """
    K = n_frames - 1
    model = _motion_model(motion, wheelbase)
    poses = np.empty((K + 1, 3))
    poses[0] = initial_pose
    controls = np.empty((K, 2))
    wps = np.asarray(waypoints, dtype=float)
    last = len(wps) - 1
    target = 1
    for k in range(K):
        p = poses[k]
        d = wps[target] - p[:2]
        if np.hypot(*d) < SWITCH_RADIUS:
            if target == last:  # the path ends at frame k
                return poses[: k + 1], controls[:k]
            target += 1
            d = wps[target] - p[:2]
        eta = models.wrap_angle(np.arctan2(d[1], d[0]) - p[2])
        ld = max(np.hypot(*d), 1e-6)
        if motion == "ackermann":
            steer = np.arctan2(2.0 * wheelbase * np.sin(eta), ld)
            steer = float(np.clip(steer, -max_steering, max_steering))
            controls[k] = (speed, steer)
        else:
            w = 2.0 * speed * np.sin(eta) / ld
            controls[k] = (speed, w)
        poses[k + 1] = model.predict(p, controls[k], dt)[0]
    return poses, controls
