"""Settings presets of the PHD agents (``agents.make("phd3", settings=...)``), the linear p_D model and the absolute
resampling threshold they use, and the presets' agreement with what the recorded envs declare."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import agents
import slam_gym  # noqa: F401  (registers the env ids)
from agents.phd.agent import filter_settings_for
from agents.phd.filter import PhdSettings, PhdSlam
from agents.phd.gmphd import detection_probability
from agents.phd.presets import MRCLAM, SETTINGS_PRESETS, VICTORIA_PARK, preset


def test_linear_detection_probability_by_hand():
    pose = np.array([10.0, 0.0, 0.0])
    means = np.array([[10.0, 0.0], [35.0, 0.0], [60.0, 0.0], [10.0 + 30 * math.cos(0.5), 30 * math.sin(0.5)],
                      [-10.0, 0.0], [61.0, 0.0]])
    pd = detection_probability(pose, means, 0.7, 50.0, math.radians(85.0), linear=True)
    # r = 0, 25, 50 (on the edge: p_D 0), 30 at 0.5 rad; behind the vehicle and beyond the range: 0
    np.testing.assert_allclose(pd, [0.7, 0.35, 0.0, 0.7 * 0.4, 0.0, 0.0], atol=1e-12)
    const = detection_probability(pose, means, 0.7, 50.0, math.radians(85.0))
    np.testing.assert_allclose(const, [0.7, 0.7, 0.7, 0.7, 0.0, 0.0])


def test_victoria_park_preset_is_the_spec():
    s = agents.make("phd3", settings="victoria-park").settings.filter
    assert s.max_range == 50.0 and s.half_fov == pytest.approx(math.radians(85.0))
    assert (s.p_detect, s.p_detect_model) == (0.7, "linear")
    np.testing.assert_allclose(s.R, np.diag([1.0, math.radians(1.0) ** 2]))
    np.testing.assert_allclose(s.Q_u, np.diag([1.0, math.radians(4.0) ** 2]))
    assert s.clutter_intensity == pytest.approx(1.3481e-3, rel=1e-4)  # 5 / ((170 / 360) pi 50^2)
    assert math.log(s.map_weight) == pytest.approx(math.log(0.09))
    assert s.merge_threshold == 10.0 and s.range_buffer == 5.0 and s.angle_buffer == pytest.approx(math.radians(5))
    assert s.resample_ess_threshold == 1.0
    # the variant's own settings stay: 2.0b is the best assignment alone, 1.0 the motion-model proposal
    assert agents.make("phd2b", settings="victoria-park").settings.filter.max_hypotheses == 1
    assert agents.make("phd1", settings="victoria-park").settings.filter.max_hypotheses == 0


def test_presets_leave_the_synthetic_defaults_and_yield_to_keywords():
    for name in ("phd1", "phd2b", "phd3"):
        assert agents.make(name).settings.filter == PhdSettings.variant(name)
        assert agents.make(name, settings="synthetic").settings.filter == PhdSettings.variant(name)
    a = agents.make("phd3", settings="victoria-park", n_particles=5, merge_threshold=20.0)
    assert a.settings.filter.n_particles == 5 and a.settings.filter.merge_threshold == 20.0
    off = agents.make("phd3", settings="victoria-park", n_particles=5, resample=False).settings.filter
    assert off.resample_ess_threshold is None and off.resample_ess_fraction == 0.0
    assert preset("mrclam") == dict(MRCLAM) and preset("victoria-park") == dict(VICTORIA_PARK)
    assert set(SETTINGS_PRESETS) == {"synthetic", "victoria-park", "mrclam"}


@pytest.mark.parametrize("kwargs, match", [
    ({"settings": "kitti"}, "unknown PHD settings preset 'kitti'"),
    ({"settings": 3}, "settings must be a preset name"),
    ({"p_detect_model": "quadratic"}, "PhdSettings.p_detect_model"),
    ({"resample_ess_threshold": -1.0}, "PhdSettings.resample_ess_threshold"),
    ({"resample_ess_threshold": True}, "PhdSettings.resample_ess_threshold"),
    ({"resample": False, "resample_ess_threshold": 1.0}, "not both"),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        agents.make("phd3", **kwargs)


class _FixedIncrements(PhdSlam):
    """A filter whose particles' log-weight increments are given (to test the resampling rule alone)."""

    increments: list[float] = []

    def _step_particle(self, p, controls, dts, z):
        return self.increments[next(i for i, q in enumerate(self._particles) if q is p)]


@pytest.mark.parametrize("increments, threshold, fraction, resampled", [
    ([0.0, -1.0], 1.0, 1.0, False),  # ESS 1.79 > 1: the threshold, not the fraction (1.0 N = 2), decides
    ([0.0, -1.0], None, 1.0, True),
    ([0.0, -800.0], 1.0, 0.2, True),  # all the weight on one particle: ESS = 1
    ([0.0, -800.0], 0.0, 0.2, False),
])
def test_absolute_resampling_threshold(increments, threshold, fraction, resampled):
    f = _FixedIncrements(PhdSettings(n_particles=2, resample_ess_threshold=threshold,
                                     resample_ess_fraction=fraction))
    f.increments = increments
    f.reset(np.zeros(3), np.random.default_rng(0))
    out = f.step(np.empty((0, 2)), np.empty(0), np.empty((0, 2)))
    assert out["resampled"] is resampled


@pytest.mark.parametrize("env_id, kwargs, name", [("SlamGym/VictoriaPark-v0", {}, "victoria-park"),
                                                  ("SlamGym/Mrclam-v0", {"robot": 2}, "mrclam")])
def test_presets_agree_with_what_the_env_declares(data_dir, env_id, kwargs, name):
    """What env_models takes from the env (R, Q, field of view, and on Victoria Park lambda_c) is the preset's, so
    the preset holds with env_models=False too; the p_D of the env's model is the preset's."""
    env = gym.make(env_id, episode_steps=2, **kwargs)
    env.reset(seed=0)
    base = env.unwrapped
    a = agents.make("phd3", settings=name)
    taken, _ = filter_settings_for(base.problem, a.settings, "phd3")
    mine = a.settings.filter
    for field in ("measurement_noise_std", "control_noise_std"):
        np.testing.assert_allclose(getattr(taken, field), getattr(mine, field), rtol=1e-12)
    assert taken.max_range == pytest.approx(mine.max_range) and taken.half_fov == pytest.approx(mine.half_fov)
    if name == "victoria-park":
        assert taken.clutter_intensity == pytest.approx(mine.clutter_intensity, rel=1e-12)
    sc = base.scenario
    assert (sc.p_detect, sc.p_detect_model) == (mine.p_detect, mine.p_detect_model)
    env.close()
