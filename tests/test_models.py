"""Models: analytic Jacobians against central finite differences, inverse model, angle wrapping."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from slam_gym import models


def numeric_jacobian(f, x, eps=1e-6, angle_rows=()):
    """Central differences; differences of the output rows in ``angle_rows`` are wrapped (bearings)."""
    x = np.asarray(x, dtype=float)
    f0 = np.asarray(f(x))
    J = np.zeros(f0.shape + x.shape)
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx.flat[i] = eps
        diff = np.asarray(f(x + dx)) - np.asarray(f(x - dx))
        for r in angle_rows:
            diff[r] = models.wrap_angle(diff[r])
        J[..., i] = diff / (2 * eps)
    return J


finite = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(x=finite, y=finite, th=st.floats(-4, 4), v=st.floats(-3, 3), w=st.floats(-1, 1), dt=st.floats(0.01, 2))
def test_velocity_motion_jacobians(x, y, th, v, w, dt):
    pose, u = np.array([x, y, th]), np.array([v, w])
    _, Fx, Fu = models.velocity_motion(pose, u, dt)
    np.testing.assert_allclose(Fx, numeric_jacobian(lambda p: models.velocity_motion(p, u, dt)[0], pose), atol=1e-6)
    np.testing.assert_allclose(Fu, numeric_jacobian(lambda q: models.velocity_motion(pose, q, dt)[0], u), atol=1e-6)


@pytest.mark.parametrize("w", [0.0, 1e-12, 1e-7, -1e-5, 1e-3])
def test_velocity_motion_small_turn_rate_matches_eq49(w):
    """Near w = 0 the stable form equals eq. (49) where (49) is well conditioned, and straight motion at w = 0."""
    pose, v, dt = np.array([1.0, 2.0, 0.3]), 1.5, 1.0
    new, Fx, Fu = models.velocity_motion(pose, np.array([v, w]), dt)
    if abs(w) >= 1e-5:
        r = v / w
        eq49 = [pose[0] - r * np.sin(pose[2]) + r * np.sin(pose[2] + w * dt),
                pose[1] + r * np.cos(pose[2]) - r * np.cos(pose[2] + w * dt), pose[2] + w * dt]
        np.testing.assert_allclose(new, eq49, atol=1e-9)
    straight = pose + [v * dt * np.cos(pose[2]), v * dt * np.sin(pose[2]), 0.0]
    np.testing.assert_allclose(new[:2], straight[:2], atol=abs(v * w) * dt**2 + 1e-12)
    assert np.all(np.isfinite(Fu))
    np.testing.assert_allclose(Fu, numeric_jacobian(lambda q: models.velocity_motion(pose, q, dt)[0], np.array([v, w])),
                               atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(th=st.floats(-4, 4), v=st.floats(-5, 5), steer=st.floats(-0.5, 0.5), dt=st.floats(0.01, 0.5))
def test_ackermann_jacobians_with_laser_offset(th, v, steer, dt):
    pose, u = np.array([3.0, -2.0, th]), np.array([v, steer])
    kw = dict(wheelbase=2.83, encoder_offset=0.76, laser_a=3.78, laser_b=0.5)
    _, Fx, Fu = models.ackermann_motion(pose, u, dt, **kw)
    np.testing.assert_allclose(Fx, numeric_jacobian(lambda p: models.ackermann_motion(p, u, dt, **kw)[0], pose), atol=1e-6)
    np.testing.assert_allclose(Fu, numeric_jacobian(lambda q: models.ackermann_motion(pose, q, dt, **kw)[0], u), atol=1e-5)


def test_ackermann_without_offsets_is_the_bicycle():
    pose = np.array([0.0, 0.0, 0.2])
    new, _, _ = models.ackermann_motion(pose, np.array([2.0, 0.1]), 0.1, wheelbase=2.5)
    expect = [0.2 * np.cos(0.2), 0.2 * np.sin(0.2), 0.2 + 0.2 * np.tan(0.1) / 2.5]
    np.testing.assert_allclose(new, expect, atol=1e-12)


def test_ackermann_rejects_bad_wheelbase():
    with pytest.raises(ValueError, match="wheelbase"):
        models.AckermannMotion(wheelbase=0.0)


@settings(max_examples=60, deadline=None)
@given(th=st.floats(-4, 4), lx=finite, ly=finite)
def test_range_bearing_jacobians(th, lx, ly):
    pose = np.array([1.0, -1.0, th])
    lm = np.array([[lx, ly]])
    if np.hypot(lx - 1.0, ly + 1.0) < 0.5:
        return
    z, Hx, Hm = models.range_bearing(pose, lm)
    Jx = numeric_jacobian(lambda p: models.range_bearing(p, lm)[0][0], pose, angle_rows=(1,))
    Jm = numeric_jacobian(lambda m: models.range_bearing(pose, m[None])[0][0], lm[0], angle_rows=(1,))
    np.testing.assert_allclose(Hx[0], Jx, atol=1e-5)
    np.testing.assert_allclose(Hm[0], Jm, atol=1e-5)


@settings(max_examples=60, deadline=None)
@given(th=st.floats(-4, 4), r=st.floats(0.5, 100), b=st.floats(-3, 3))
def test_inverse_model_inverts_and_jacobians(th, r, b):
    pose = np.array([4.0, 5.0, th])
    z = np.array([[r, b]])
    m, Gx, Gz = models.inverse_range_bearing(pose, z)
    back, _, _ = models.range_bearing(pose, m)
    np.testing.assert_allclose(back[0, 0], r, rtol=1e-9)
    assert abs(models.wrap_angle(back[0, 1] - b)) < 1e-9
    np.testing.assert_allclose(Gx[0], numeric_jacobian(lambda p: models.inverse_range_bearing(p, z)[0][0], pose), atol=1e-5)
    np.testing.assert_allclose(Gz[0], numeric_jacobian(lambda q: models.inverse_range_bearing(pose, q[None])[0][0], z[0]), atol=1e-5)


def test_wrap_angle():
    a = np.array([0.0, np.pi, -np.pi, 3 * np.pi, 2 * np.pi + 0.1, -0.1])
    w = models.wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


def test_sensors_measure_one_pose_per_landmark():
    """measure(poses (n, 3), landmarks (n, 2)) equals n calls with one pose each (MDA predicts from n updated poses)."""
    from slam_gym.models import CartesianSensor, RangeBearingSensor

    rng = np.random.default_rng(7)
    poses = rng.normal(0.0, [2.0, 2.0, 1.0], size=(5, 3))
    lms = rng.normal(0.0, 10.0, size=(5, 2))
    for sm in (RangeBearingSensor(), CartesianSensor()):
        z, Hx, Hm = sm.measure(poses, lms)
        for k in range(5):
            zk, Hxk, Hmk = sm.measure(poses[k], lms[k:k + 1])
            np.testing.assert_allclose(z[k], zk[0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(Hx[k], Hxk[0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(Hm[k], Hmk[0], rtol=1e-12, atol=1e-12)
