"""PhdSlam on the PHD-SLAM 3.0 synthetic world, run directly (no env), plus settings and input checks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agents.phd.filter import PhdSettings, PhdSlam
from slam_gym.problem import CLUTTER, NEW

from phd_synthetic_world import WORLD_FILE, generate, load_world, run


@pytest.fixture(scope="module")
def world(request):
    data_dir = request.getfixturevalue("data_dir")
    path = data_dir / WORLD_FILE
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return load_world(path)


@pytest.fixture(scope="module")
def frames(world):
    return generate(world, 200, np.random.default_rng(1))


def test_settings_defaults_are_the_papers():
    s = PhdSettings()
    assert (s.max_hypotheses, s.ipl_iterations, s.n_particles) == (50, 5, 1)
    assert s.gate == 41.4465 and s.merge_threshold == 50.0 and s.p_detect == 0.95
    assert s.clutter_intensity == pytest.approx(1.4147e-4, rel=1e-4)
    np.testing.assert_allclose(np.diag(s.Q_u), [0.64, math.radians(0.5) ** 2])
    np.testing.assert_allclose(np.diag(s.R), [0.64, math.radians(0.3) ** 2])
    assert PhdSettings.variant("phd1").max_hypotheses == 0 and PhdSettings.variant("phd1").ipl_iterations == 0
    assert PhdSettings.variant("phd2b").max_hypotheses == 1
    assert not PhdSettings.variant("phd2b").append_all_missed  # Gamma = 1 in all
    assert PhdSettings.variant("phd3").append_all_missed
    assert PhdSettings.variant("phd3", n_particles=10).n_particles == 10


@pytest.mark.parametrize(
    "field,value",
    [
        ("n_particles", 0),
        ("n_particles", 1.5),
        ("max_hypotheses", -1),
        ("ipl_iterations", True),
        ("p_detect", 1.5),
        ("clutter_intensity", 0.0),
        ("measurement_noise_std", (0.8,)),
        ("control_noise_std", (0.8, -1.0)),
        ("pose_noise_var", (1.0, 1.0, -1.0)),
        ("half_fov", 4.0),
        ("hypothesis_ratio", 2.0),
        ("resample_ess_fraction", -0.1),
        ("append_all_missed", 1),
    ],
)
def test_settings_refuse_bad_values(field, value):
    with pytest.raises(ValueError, match=f"PhdSettings.{field}"):
        dataclasses.replace(PhdSettings(), **{field: value})


def test_variant_refuses_unknown():
    with pytest.raises(ValueError, match="unknown PHD-SLAM variant"):
        PhdSettings.variant("phd4")
    with pytest.raises(ValueError, match="no field"):
        PhdSettings.variant("phd3", n_particle=3)


def test_step_input_checks():
    f = PhdSlam()
    with pytest.raises(ValueError, match="before reset"):
        f.step(np.empty((0, 2)), np.empty(0), np.empty((0, 2)))
    with pytest.raises(ValueError, match="rng"):
        f.reset(np.zeros(3), 42)
    f.reset(np.zeros(3), np.random.default_rng(0))
    with pytest.raises(ValueError, match="z must have shape"):
        f.step(np.empty((0, 2)), np.empty(0), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="controls must have shape"):
        f.step(np.ones((2, 3)), np.ones(2), np.empty((0, 2)))
    with pytest.raises(ValueError, match="one entry per control"):
        f.step(np.ones((2, 2)), np.ones(1), np.empty((0, 2)))
    with pytest.raises(ValueError, match="finite"):
        f.step(np.empty((0, 2)), np.empty(0), np.array([[np.nan, 0.0]]))
    out = f.step(np.empty((0, 2)), np.empty(0), np.empty((0, 2)))
    assert out["pose"].tolist() == [0.0, 0.0, 0.0] and out["map"].shape == (0, 2)


def test_phd3_single_particle_tracks_the_synthetic_world(world, frames):
    filt = PhdSlam(PhdSettings.variant("phd3"))
    pos_err, head_err, _, outs = run(filt, world, frames, np.random.default_rng(7))
    assert np.sqrt(np.mean(pos_err**2)) < 2.0
    assert np.degrees(np.sqrt(np.mean(head_err**2))) < 1.0
    # the map: estimated landmarks lie near true ones seen so far
    seen = np.unique(np.concatenate([f.origin[f.origin >= 0] for f in frames]))
    est = outs[-1]["map"]
    d = np.linalg.norm(est[:, None, :] - world.landmarks[seen][None], axis=2).min(axis=1)
    assert est.shape[0] >= 0.8 * seen.size and np.median(d) < 2.0
    # associations: landmark returns mostly go to a component, clutter mostly not (after the first frames)
    det_ok = clut_ok = det_n = clut_n = 0
    for f, o in zip(frames[20:], outs[20:]):
        a = o["association"]
        assert a.shape == f.origin.shape
        det_ok += np.sum(a[f.origin >= 0] >= 0)
        det_n += np.sum(f.origin >= 0)
        clut_ok += np.sum(np.isin(a[f.origin < 0], [NEW, CLUTTER]))
        clut_n += np.sum(f.origin < 0)
    assert det_ok / det_n > 0.9 and clut_ok / clut_n > 0.9


def test_deterministic_given_seed(world, frames):
    outs = []
    for _ in range(2):
        filt = PhdSlam(PhdSettings.variant("phd3", n_particles=2))
        outs.append(run(filt, world, frames[:40], np.random.default_rng(3))[3])
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a["pose"], b["pose"])
        np.testing.assert_array_equal(a["map"], b["map"])
        np.testing.assert_array_equal(a["association"], b["association"])


def test_several_particles_resample(world, frames):
    filt = PhdSlam(PhdSettings.variant("phd3", n_particles=4, resample_ess_fraction=0.9))
    pos_err, _, _, outs = run(filt, world, frames[:60], np.random.default_rng(5))
    assert any(o["resampled"] for o in outs)
    assert all(o["log_weights"].shape == (4,) for o in outs)
    assert all(1.0 - 1e-9 <= o["ess"] <= 4.0 + 1e-9 for o in outs)
    assert np.sqrt(np.mean(pos_err**2)) < 2.0


def test_phd1_motion_model_proposal_runs(world, frames):
    filt = PhdSlam(PhdSettings.variant("phd1"))
    pos_err, _, _, outs = run(filt, world, frames[:60], np.random.default_rng(5))
    assert np.all(np.isfinite(pos_err))
    assert all(o["n_components"] == 1 for o in outs)


def test_outputs_trace_births_and_assignments(world, frames):
    """born_ids / born_from name the previous step's unused measurements; association_means are the prior means."""
    filt = PhdSlam(PhdSettings.variant("phd3"))
    _, _, _, outs = run(filt, world, frames[:40], np.random.default_rng(7))
    seen: set[int] = set()
    for prev, out in zip(outs, outs[1:]):
        born = out["born_ids"].tolist()
        assert not seen & set(born) and len(set(born)) == len(born)  # fresh ids
        seen |= set(born)
        # N = 1: the births come from the measurements the particle left unused (NEW) in the previous step
        assert np.all(prev["association"][out["born_from"]] == NEW)
        assert out["born_from"].size == np.sum(prev["association"] == NEW)
        a = out["association"]
        assert np.all(np.isfinite(out["association_means"][a >= 0]))
        assert np.all(np.isnan(out["association_means"][a < 0]))
        assert set(out["map_ids"].tolist()) <= set(out["component_ids"].tolist())
    np.testing.assert_array_equal(outs[-1]["component_ids"], filt.maps[0].ids)


def test_custom_motion_model_is_used(world, frames):
    from slam_gym.models import velocity_motion

    calls = []

    def motion(pose, u, dt):
        calls.append(dt)
        return velocity_motion(pose, u, dt)

    a = run(PhdSlam(PhdSettings.variant("phd3", n_particles=2), motion=motion), world, frames[:20],
            np.random.default_rng(1))[3]
    b = run(PhdSlam(PhdSettings.variant("phd3", n_particles=2)), world, frames[:20], np.random.default_rng(1))[3]
    assert len(calls) == 2 * 19  # one control per step after the first, per particle
    for oa, ob in zip(a, b):
        np.testing.assert_array_equal(oa["pose"], ob["pose"])
    with pytest.raises(ValueError, match="motion"):
        PhdSlam(motion="velocity")
