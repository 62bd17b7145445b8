"""Simulator statistics match the configuration: clutter counts, detection rate, field of view, moving objects."""

import numpy as np
import pytest

from slam_gym import models
from slam_gym.scenarios import get_preset
from slam_gym.sources import ORIGIN_CLUTTER, ORIGIN_MOVING, SimulatedSource


def frames(source, seed, n):
    out = [source.reset(np.random.default_rng(seed))]
    for _ in range(n - 1):
        f = source.next()
        if f is None:
            break
        out.append(f)
    return out


def test_area_clutter_count_detection_rate_and_field_of_view():
    sc = get_preset("MdaCircle").replace(episode_steps=600)
    src = SimulatedSource(sc)
    fs = frames(src, 0, 600)
    n_clutter = np.array([(f.origin == ORIGIN_CLUTTER).sum() for f in fs])
    lam = sc.clutter_density * sc.footprint_area  # 0.02 m^-2 * 628 m^2
    assert lam == pytest.approx(12.566, abs=1e-3)
    se = np.sqrt(lam / len(fs))
    assert abs(n_clutter.mean() - lam) < 4 * se
    assert abs(n_clutter.var() / lam - 1.0) < 0.2  # Poisson: variance = mean
    detected = sum(int((f.origin >= 0).sum()) for f in fs)
    detectable = sum(f.detectable.size for f in fs)
    p = detected / detectable
    assert abs(p - sc.p_detect) < 4 * np.sqrt(sc.p_detect * (1 - sc.p_detect) / detectable)
    for f in fs:
        lm = f.origin >= 0
        ztrue, _, _ = models.range_bearing(f.true_pose, src.landmarks[f.origin[lm]])
        assert np.all(ztrue[:, 0] <= sc.max_range) and np.all(np.abs(ztrue[:, 1]) <= sc.half_fov)
        np.testing.assert_allclose(f.z[lm, 0], ztrue[:, 0], atol=6 * sc.range_noise)
        c = f.z[f.origin == ORIGIN_CLUTTER]
        assert np.all(c[:, 0] <= sc.max_range) and np.all(np.abs(c[:, 1]) <= sc.half_fov)
    # clutter uniform in area: P(r < R/2) = 1/4
    cr = np.concatenate([f.z[f.origin == ORIGIN_CLUTTER, 0] for f in fs])
    assert abs(np.mean(cr < sc.max_range / 2) - 0.25) < 0.02


def test_returns_are_shuffled():
    src = SimulatedSource(get_preset("MdaCircle"))
    fs = frames(src, 1, 200)
    first_is_clutter = np.mean([f.origin[0] == ORIGIN_CLUTTER for f in fs if f.origin.size])
    share = np.mean(np.concatenate([f.origin == ORIGIN_CLUTTER for f in fs]))
    assert abs(first_is_clutter - share) < 0.12  # position in the frame says nothing about origin


def test_phd_generator_thins_clutter_and_is_uniform_in_range_bearing(data_dir):
    from slam_gym.datasets import load_phd_synthetic

    w = load_phd_synthetic(data_dir)
    sc = get_preset("PhdSynthetic")
    src = SimulatedSource(sc, world_landmarks=w.landmarks, world_controls=w.controls)
    fs = frames(src, 0, 4000)
    assert len(fs) == 4000
    n_clutter = np.array([(f.origin == ORIGIN_CLUTTER).sum() for f in fs])
    assert abs(n_clutter.mean() - 5 * 0.95) < 4 * np.sqrt(4.75 / len(fs))  # spec: effective rate 4.75
    cr = np.concatenate([f.z[f.origin == ORIGIN_CLUTTER, 0] for f in fs])
    assert abs(np.mean(cr < 75.0) - 0.5) < 0.03  # uniform in range, not in area
    vis = np.array([f.detectable.size for f in fs])
    assert vis.min() == 3 and vis.max() == 14 and abs(vis.mean() - 7.6) < 0.05  # spec: 3-14, mean 7.6
    np.testing.assert_allclose(fs[0].true_pose, [300.0, 400.0, np.deg2rad(-5.0)])


def test_moving_objects_return_and_occlude():
    sc = get_preset("MdaDynamic").replace(moving_object_density=0.01, episode_steps=300)
    src = SimulatedSource(sc)
    fs = frames(src, 2, 300)
    assert src.objects.shape[0] > 50
    moving = sum(int((f.origin == ORIGIN_MOVING).sum()) for f in fs)
    assert moving > 100
    # with occlusion, fewer landmarks are detectable than are in view
    no_obj = SimulatedSource(sc.replace(moving_object_density=0.0))
    fs0 = frames(no_obj, 2, 300)
    assert sum(f.detectable.size for f in fs) < sum(f.detectable.size for f in fs0)
    # objects stay in the world box
    x0, x1, y0, y1 = sc.world_box
    assert np.all((src.objects[:, 0] >= x0) & (src.objects[:, 0] <= x1))


def test_odometry_noise_statistics():
    sc = get_preset("MdaCircle").replace(episode_steps=2000, clutter_density=0.0)
    src = SimulatedSource(sc)
    fs = frames(src, 3, 2000)
    odo = np.array([f.controls[0] for f in fs[1:]])
    err = odo - src.true_controls[: len(odo)]
    np.testing.assert_allclose(err.std(axis=0), sc.control_noise, rtol=0.08)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.array(sc.control_noise) / np.sqrt(len(odo)))


def test_circle_path_is_a_closed_20m_circle():
    sc = get_preset("MdaCircle")
    src = SimulatedSource(sc)
    r = np.hypot(src.true_poses[:, 0], src.true_poses[:, 1])
    np.testing.assert_allclose(r, 20.0, atol=0.15)  # Euler steps of the bicycle drift outwards by ~0.1 m a lap
    assert np.hypot(*(src.true_poses[-1, :2] - src.true_poses[0, :2])) < 1.0  # one lap
