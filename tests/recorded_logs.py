"""A small recorded log made here (no data set needed): a robot on a unicycle arc among random landmarks, seen by a
range-bearing sensor with noise, plus some false returns; truth for everything. For the recorded-log tests and the
tutorial's test."""

from __future__ import annotations

import numpy as np

from slam_gym.models import velocity_motion, wrap_angle

DT = 0.5  #: [s] the input period and the time between sensor readings
CONTROL = (1.0, 0.1)  #: [m/s, rad/s] the constant command


def toy_lists(seed: int = 0, duration: float = 60.0, n_landmarks: int = 12, false_per_frame: float = 0.3):
    """Flat lists: (detection times, detections, origins, input times, inputs, truth times, truth poses, landmarks).

    Every reading sees the landmarks within 8 m and 1.2 rad (noise 0.1 m, 0.01 rad), plus Poisson(false_per_frame)
    false returns (origin -1); readings with nothing in them are left out, as a sensor log would.
    """
    rng = np.random.default_rng(seed)
    landmarks = rng.uniform(-10.0, 10.0, (n_landmarks, 2))
    times = np.arange(0.0, duration, DT)
    poses = np.zeros((times.size, 3))
    x = np.array([0.0, -5.0, 0.0])
    for i in range(times.size):
        poses[i] = x[0], x[1], wrap_angle(x[2])
        x = velocity_motion(x, np.array(CONTROL), DT)[0]
    t, z, o = [], [], []
    for ti, p in zip(times, poses):
        d = landmarks - p[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - p[2])
        for i in np.flatnonzero((r < 8.0) & (np.abs(b) < 1.2)):
            t.append(ti)
            z.append([r[i] + rng.normal(0.0, 0.1), b[i] + rng.normal(0.0, 0.01)])
            o.append(int(i))
        for _ in range(rng.poisson(false_per_frame)):
            t.append(ti)
            z.append([rng.uniform(0.0, 8.0), rng.uniform(-1.2, 1.2)])
            o.append(-1)
    inputs = np.tile(CONTROL, (times.size, 1))
    return np.array(t), np.array(z), np.array(o), times, inputs, times, poses, landmarks


def toy_log(seed: int = 0):
    """The lists of :func:`toy_lists` as a RecordedLog (every truth given)."""
    from slam_gym.recorded import RecordedLog

    t, z, o, ti, u, tt, tp, lm = toy_lists(seed)
    return RecordedLog.from_detections(t, z, ti, u, origins=o, truth_times=tt, truth_poses=tp, landmarks=lm,
                                       input_period=DT, name="toy")


#: the noise that made the toy log: the env keywords of its filter model
TOY_MODEL = dict(range_noise=0.1, bearing_noise=0.01, control_noise=(0.05, 0.01), max_range=8.0, half_fov=1.2)
