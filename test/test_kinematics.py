"""Link-point kinematics (dynmanip_core.kinematics) against finite differences of position.

The arm follows an analytic trajectory theta(t) = a0 + a1 t + a2 sin(w t + p) whose
derivatives are known exactly; the world position of a link point is rebuilt from cos/sin
by hand, and its velocity and acceleration are central differences of that position.
"""
import numpy as np
import pytest

from dynmanip_core.kinematics import (jacobian, jacobian_dot, point_acceleration,
                                      point_position, point_velocity)


def _trajectory(rng):
    a0, a1, a2 = rng.uniform(-3, 3), rng.uniform(-4, 4), rng.uniform(0.2, 2)
    w, p = rng.uniform(0.5, 6), rng.uniform(0, 2 * np.pi)

    def th(t):
        return a0 + a1 * t + a2 * np.sin(w * t + p)

    def dth(t):
        return a1 + a2 * w * np.cos(w * t + p)

    def ddth(t):
        return -a2 * w ** 2 * np.sin(w * t + p)
    return th, dth, ddth


def _position_by_hand(theta, p):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * p[0] - s * p[1], s * p[0] + c * p[1]], -1)


SEEDS = list(range(8))


def test_position_examples():
    np.testing.assert_allclose(point_position(np.pi / 2, [1.0, 0.0]), [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(point_position(np.pi, [0.3, 0.2]), [-0.3, -0.2], atol=1e-15)
    np.testing.assert_allclose(point_position(0.0, [0.3, 0.2]), [0.3, 0.2])
    # distance to the axis is preserved
    th = np.linspace(-7, 7, 50)
    np.testing.assert_allclose(np.linalg.norm(point_position(th, [0.6, -0.05]), axis=-1),
                               np.hypot(0.6, 0.05))


@pytest.mark.parametrize("seed", SEEDS)
def test_velocity_acceleration_vs_finite_differences(seed):
    rng = np.random.default_rng(seed)
    th, dth, ddth = _trajectory(rng)
    p = rng.uniform(-0.7, 0.7, 2)
    t = np.sort(rng.uniform(0, 3, 40))
    x = point_position(th(t), p)
    np.testing.assert_allclose(x, _position_by_hand(th(t), p), atol=1e-14)
    eps = 1e-5
    v_fd = (point_position(th(t + eps), p) - point_position(th(t - eps), p)) / (2 * eps)
    a_fd = (point_position(th(t + eps), p) - 2 * x + point_position(th(t - eps), p)) / eps ** 2
    v = point_velocity(th(t), dth(t), p)
    a = point_acceleration(th(t), dth(t), ddth(t), p)
    vs = np.max(np.abs(v))
    as_ = np.max(np.abs(a))
    assert np.all(np.abs(v - v_fd) <= 1e-7 * np.maximum(np.abs(v_fd), vs))
    # second difference: truncation eps^2 and round-off 1e-16/eps^2 ~ 1e-6
    assert np.all(np.abs(a - a_fd) <= 1e-4 * np.maximum(np.abs(a_fd), as_))
    # acceleration as the central difference of the velocity (tighter)
    a_fd2 = (point_velocity(th(t + eps), dth(t + eps), p)
             - point_velocity(th(t - eps), dth(t - eps), p)) / (2 * eps)
    assert np.all(np.abs(a - a_fd2) <= 1e-7 * np.maximum(np.abs(a_fd2), as_))


@pytest.mark.parametrize("seed", SEEDS)
def test_jacobian_relations(seed):
    rng = np.random.default_rng(100 + seed)
    th, dth, ddth = _trajectory(rng)
    p = rng.uniform(-0.7, 0.7, 2)
    t = rng.uniform(0, 3, 30)
    J = jacobian(th(t), p)
    Jd = jacobian_dot(th(t), dth(t), p)
    assert J.shape == (30, 3, 1) and Jd.shape == (30, 3, 1)
    assert jacobian(0.3, p).shape == (3, 1)
    # J dtheta = (v, dphi) with dphi = dtheta (the body turns with the link)
    twist = (J @ dth(t)[:, None, None])[..., 0]
    np.testing.assert_allclose(twist[:, :2], point_velocity(th(t), dth(t), p), atol=1e-13)
    np.testing.assert_allclose(twist[:, 2], dth(t), atol=1e-15)
    # Jdot dtheta + J ddtheta = (a, ddphi)
    acc = (Jd @ dth(t)[:, None, None] + J @ ddth(t)[:, None, None])[..., 0]
    np.testing.assert_allclose(acc[:, :2], point_acceleration(th(t), dth(t), ddth(t), p),
                               atol=1e-12)
    np.testing.assert_allclose(acc[:, 2], ddth(t), atol=1e-15)
    # J is d(x, y)/d theta by central differences; Jdot is dJ/dt along the trajectory
    eps = 1e-6
    J_fd = (point_position(th(t) + eps, p) - point_position(th(t) - eps, p)) / (2 * eps)
    np.testing.assert_allclose(J[:, :2, 0], J_fd, rtol=1e-7, atol=1e-9)
    Jd_fd = (jacobian(th(t + eps), p) - jacobian(th(t - eps), p)) / (2 * eps)
    scale = np.max(np.abs(Jd))
    assert np.all(np.abs(Jd - Jd_fd) <= 1e-7 * np.maximum(np.abs(Jd_fd), scale))


def test_centripetal_closed_form():
    """Uniform rotation: |a| = dtheta^2 |p|, pointing at the axis; |v| = dtheta |p|."""
    p = np.array([0.4, 0.3])
    for th in np.linspace(0, 2 * np.pi, 7):
        x = point_position(th, p)
        v = point_velocity(th, 3.0, p)
        a = point_acceleration(th, 3.0, 0.0, p)
        np.testing.assert_allclose(np.linalg.norm(v), 3.0 * 0.5, rtol=1e-14)
        np.testing.assert_allclose(v @ x, 0.0, atol=1e-14)
        np.testing.assert_allclose(a, -9.0 * x, atol=1e-14)
