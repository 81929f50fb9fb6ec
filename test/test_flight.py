"""Flight, release states, landing times and the bang-bang catch move (dynmanip_core.flight).

References: projectile closed forms (apex, range, energy), np.roots on the landing
quadratic, the flying polygon shrunk to a point, finite differences of the released
object's position as the arm (and the roll) move, and a linear program over
piecewise-constant accelerations for the minimum time of the bang-bang move.
"""
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from dynmanip_core.flight import (bang_bang, bang_bang_profile, bang_bang_time_gradient,
                                  ballistic_landing_time, flight_state, grasp_release_state,
                                  polygon_landing_time, roll_release_state)
from dynmanip_core.model import GRAVITY, RigidObject


def _rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


# ----------------------------------------------------------------------------- flight

@pytest.mark.parametrize("x0,v0,phi0,omega0", [
    ((0.0, 0.0), (3.0, 4.0), 0.2, 5.0),
    ((0.5, 1.2), (-1.0, 7.0), -1.0, -3.0),
    ((-0.3, 0.4), (2.0, -1.0), 0.0, 0.0),
])
def test_flight_state_projectile_closed_forms(x0, v0, phi0, omega0):
    x0, v0 = np.array(x0), np.array(v0)
    t = np.linspace(0, 1.5, 31)
    x, v, phi, omega = flight_state(x0, v0, phi0, omega0, t)
    assert x.shape == (31, 2) and v.shape == (31, 2) and phi.shape == (31,)
    # energy per unit mass is conserved; horizontal motion is uniform; spin is constant
    E = 0.5 * np.sum(v ** 2, 1) + GRAVITY * x[:, 1]
    np.testing.assert_allclose(E, E[0], atol=1e-12 * max(1, abs(E[0])))
    np.testing.assert_allclose(x[:, 0], x0[0] + v0[0] * t, atol=1e-14)
    np.testing.assert_allclose(np.diff(phi) / np.diff(t), omega0, atol=1e-12)
    np.testing.assert_allclose(omega, omega0)
    # velocity is the time derivative of position (central differences)
    eps = 1e-6
    fd = (flight_state(x0, v0, phi0, omega0, t + eps)[0]
          - flight_state(x0, v0, phi0, omega0, t - eps)[0]) / (2 * eps)
    np.testing.assert_allclose(fd, v, atol=1e-8)
    # apex: at t* = v0y / g, height y0 + v0y^2 / (2 g), vertical velocity zero
    if v0[1] > 0:
        ts = v0[1] / GRAVITY
        xa, va, _, _ = flight_state(x0, v0, phi0, omega0, ts)
        assert abs(va[1]) < 1e-14
        assert np.isclose(xa[1], x0[1] + v0[1] ** 2 / (2 * GRAVITY), rtol=1e-14)
        # back at the launch height after 2 t*: range v0x * 2 v0y / g
        xr, _, _, _ = flight_state(x0, v0, phi0, omega0, 2 * ts)
        np.testing.assert_allclose(xr, [x0[0] + 2 * v0[0] * v0[1] / GRAVITY, x0[1]],
                                   atol=1e-13)


# ----------------------------------------------------------------------------- landing

def _first_landing_by_roots(x0, v0, point, normal):
    """Smallest t > 0 where the height above the line crosses 0 going down (np.roots)."""
    n = np.asarray(normal)
    coeffs = [0.5 * n @ np.array([0, -GRAVITY]), n @ v0, n @ (np.asarray(x0) - point)]
    while coeffs and abs(coeffs[0]) < 1e-14:
        coeffs = coeffs[1:]
    if len(coeffs) < 2:
        return None
    roots = [r.real for r in np.roots(coeffs) if abs(r.imag) < 1e-12 and r.real > 1e-12]
    for r in sorted(roots):
        slope = n @ v0 + n @ np.array([0, -GRAVITY]) * r
        if slope <= 0:
            return r
    return None


LANDING = [  # x0, v0, point, normal
    ((0.0, 1.0), (1.0, 2.0), (0.0, 0.0), (0.0, 1.0)),  # thrown up over a floor
    ((0.0, 1.0), (1.0, -2.0), (0.0, 0.0), (0.0, 1.0)),  # thrown down
    ((0.2, 0.5), (-0.5, 3.0), (0.0, 0.3), (np.sin(0.3), np.cos(0.3))),  # tilted line
    ((0.0, 0.0), (0.0, 5.0), (0.0, 0.8), (0.0, 1.0)),  # starts below a shelf, comes down on it
    ((0.0, 0.0), (0.0, 2.0), (0.0, 0.8), (0.0, 1.0)),  # never reaches the shelf: None
    ((0.0, 0.0), (1.0, 0.5), (-0.5, 0.0), (1.0, 0.0)),  # wall behind it: None
    ((0.0, 0.0), (-1.0, 0.5), (-0.5, 0.0), (1.0, 0.0)),  # towards a vertical wall
    ((0.0, 0.0), (1.0, 0.5), (0.5, 0.0), (1.0, 0.0)),  # far side, moving towards it: None
    ((0.0, 0.0), (-1.0, 0.5), (0.5, 0.0), (1.0, 0.0)),  # far side, moving away: None
]


@pytest.mark.parametrize("x0,v0,point,normal", LANDING)
def test_ballistic_landing_time_vs_quadratic_roots(x0, v0, point, normal):
    x0, v0, point, normal = map(np.asarray, (x0, v0, point, normal))
    t = ballistic_landing_time(x0, v0, point, normal)
    ref = _first_landing_by_roots(x0, v0, point, normal)
    if ref is None:
        assert t is None
        return
    assert t is not None and abs(t - ref) < 1e-12 * max(1.0, ref)
    x, v, _, _ = flight_state(x0, v0, 0.0, 0.0, t)
    assert abs((x - point) @ normal) < 1e-12
    assert v @ normal <= 0  # arriving from the normal side


@pytest.mark.parametrize("x0,v0,point,normal", [c for c in LANDING])
def test_polygon_landing_of_tiny_polygon_is_ballistic(x0, v0, point, normal):
    x0, v0, point, normal = map(np.asarray, (x0, v0, point, normal))
    tiny = RigidObject("dot", 1e-7 * np.array([[-1.0, -1.0], [1.0, -1.0], [0.0, 1.0]]), 1.0,
                       1e-7)
    if (x0 - point) @ normal < 0:
        # starts on the far side of the line: the polygon test reports contact at once
        assert polygon_landing_time(tiny, x0, v0, 0.3, 2.0, point, normal, t_max=3.0)[0] == 0
        return
    t_ball = ballistic_landing_time(x0, v0, point, normal)
    t_poly, vertex = polygon_landing_time(tiny, x0, v0, 0.3, 2.0, point, normal, t_max=3.0)
    if t_ball is None or t_ball > 3.0:
        assert t_poly is None and vertex is None
        return
    # a vertex 1e-7 m from the CM lands within ~1e-7 / |v_n| of the CM
    vn = abs(flight_state(x0, v0, 0, 0, t_ball)[1] @ normal)
    assert abs(t_poly - t_ball) < 3e-7 / vn
    assert t_poly <= t_ball + 1e-12 or abs(t_poly - t_ball) < 1e-9
    assert 0 <= vertex < 3


def test_polygon_landing_time_of_spinning_bar():
    """A spinning bar dropped flat from height h lands when a tip comes down: check the
    returned time is a root of the lowest-vertex height and nothing touched before."""
    bar = RigidObject("bar", [[-0.2, -0.01], [0.2, -0.01], [0.2, 0.01], [-0.2, 0.01]], 1.0, 0.1)
    x0, v0 = np.array([0.0, 0.5]), np.array([0.0, 1.0])
    t, k = polygon_landing_time(bar, x0, v0, 0.0, 7.0, (0, 0), (0, 1), t_max=2.0)

    def lowest(tt):
        x, _, phi, _ = flight_state(x0, v0, 0.0, 7.0, tt)
        V = (_rot(phi) @ bar.vertices.T).T + x
        return V[:, 1].min(), int(np.argmin(V[:, 1]))

    h, k_ref = lowest(t)
    assert abs(h) < 1e-10 and k == k_ref
    assert all(lowest(tt)[0] > 0 for tt in np.linspace(0, t, 2000)[:-1])
    # the bar is longer than it is thick, so it lands before its CM would (ballistic)
    assert t < ballistic_landing_time(x0, v0, (0, 0), (0, 1))


# ----------------------------------------------------------------------------- release

@pytest.mark.parametrize("seed", range(6))
def test_grasp_release_velocity_is_finite_difference(seed):
    rng = np.random.default_rng(seed)
    theta, dtheta = rng.uniform(-np.pi, np.pi), rng.normal(0, 5)
    c_L, phi_L = rng.uniform(-0.6, 0.6, 2), rng.uniform(-np.pi, np.pi)
    x, v, phi, omega = grasp_release_state(theta, dtheta, c_L, phi_L)
    np.testing.assert_allclose(x, _rot(theta) @ c_L, atol=1e-15)
    eps = 1e-6
    xp = grasp_release_state(theta + dtheta * eps, dtheta, c_L, phi_L)
    xm = grasp_release_state(theta - dtheta * eps, dtheta, c_L, phi_L)
    np.testing.assert_allclose((xp[0] - xm[0]) / (2 * eps), v,
                               atol=1e-8 * max(1.0, np.linalg.norm(v)))
    assert np.isclose((xp[2] - xm[2]) / (2 * eps), omega, rtol=1e-9)
    assert np.isclose(phi, theta + phi_L)


@pytest.mark.parametrize("seed", range(6))
def test_roll_release_velocity_is_finite_difference(seed):
    """CM of a body pinned at P_L: x(t) = R(theta) P_L - R(theta + beta + psi) v_B with
    theta and psi moving at dtheta and dpsi; compare v with d x / dt."""
    rng = np.random.default_rng(40 + seed)
    P_L, v_B = rng.uniform(-0.6, 0.6, 2), rng.normal(0, 0.1, 2)
    beta = rng.uniform(-np.pi, np.pi)
    theta, psi = rng.uniform(-3, 3, 2)
    dtheta, dpsi = rng.normal(0, 5, 2)

    def state(tt):
        th, ps = theta + dtheta * tt, psi + dpsi * tt
        r_L = _rot(beta + ps) @ v_B
        return roll_release_state(th, dtheta, P_L, r_L, beta + ps, dpsi)

    x, v, phi, omega = state(0.0)
    np.testing.assert_allclose(x, _rot(theta) @ P_L - _rot(theta + beta + psi) @ v_B, atol=1e-15)
    eps = 1e-6
    fp, fm = state(eps), state(-eps)
    np.testing.assert_allclose((fp[0] - fm[0]) / (2 * eps), v,
                               atol=1e-8 * max(1.0, np.linalg.norm(v)))
    assert np.isclose((fp[2] - fm[2]) / (2 * eps), omega, rtol=1e-9)
    assert np.isclose(omega, dtheta + dpsi)
    # the pin itself does not slide: velocity of the body point at the pin = link point's
    r = _rot(theta) @ (_rot(beta + psi) @ v_B)
    v_pin_body = v + omega * np.array([-r[1], r[0]])
    P = _rot(theta) @ P_L
    np.testing.assert_allclose(v_pin_body, dtheta * np.array([-P[1], P[0]]), atol=1e-13)


# ----------------------------------------------------------------------------- bang-bang

BANG = [  # theta0, dtheta0, theta_c, A
    (0.0, 0.0, 1.0, 50.0), (0.0, 0.0, -2.0, 10.0), (0.3, 4.0, 1.5, 40.0),
    (0.3, 4.0, 0.2, 40.0), (1.0, -3.0, 2.0, 20.0), (-1.0, 6.0, -1.2, 30.0),
    (0.5, 2.0, 0.5 + 2.0 ** 2 / (2 * 25.0), 25.0),  # exactly the braking distance
]


@pytest.mark.parametrize("theta0,dtheta0,theta_c,A", BANG)
def test_bang_bang_profile_reaches_target_at_rest(theta0, dtheta0, theta_c, A):
    T, t1, a1 = bang_bang(theta0, dtheta0, theta_c, A)
    assert 0 <= t1 <= T and abs(a1) == A
    t = np.linspace(0, T, 20001)
    th, dth, ddth = bang_bang_profile(theta0, dtheta0, theta_c, A, t)
    assert abs(th[0] - theta0) < 1e-15 and abs(dth[0] - dtheta0) < 1e-15
    assert abs(th[-1] - theta_c) < 1e-12 and abs(dth[-1]) < 1e-12
    assert np.all(np.abs(ddth) <= A)
    # the profile integrates consistently (trapezoid on a fine grid; exact for linear dth)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.cumsum(np.r_[0, 0.5 * (dth[1:] + dth[:-1]) * dt]) + theta0, th,
                               atol=1e-9 + A * dt ** 2)
    np.testing.assert_allclose(np.cumsum(np.r_[0, 0.5 * (ddth[1:] + ddth[:-1]) * dt]) + dtheta0,
                               dth, atol=2 * A * dt)
    # and stays at rest on theta_c afterwards
    th2, dth2, ddth2 = bang_bang_profile(theta0, dtheta0, theta_c, A, np.array([T + 0.1, T + 5]))
    np.testing.assert_array_equal(th2, theta_c)
    np.testing.assert_array_equal(dth2, 0.0)
    np.testing.assert_array_equal(ddth2, 0.0)


@pytest.mark.parametrize("d,A", [(1.0, 50.0), (-2.0, 10.0), (0.01, 300.0), (3.0, 1.0)])
def test_bang_bang_rest_to_rest_closed_form(d, A):
    T, t1, _ = bang_bang(0.7, 0.0, 0.7 + d, A)
    assert np.isclose(T, 2 * np.sqrt(abs(d) / A), rtol=1e-14)
    assert np.isclose(t1, T / 2, rtol=1e-14)


def _lp_min_time(theta0, dtheta0, theta_c, A, T_guess, n=200):
    """Bisection on T for feasibility of: piecewise-constant ddtheta (n cells), |ddtheta| <= A,
    reaching theta_c at rest at T (exact integration of each cell)."""
    def feasible(T):
        h = T / n
        k = np.arange(n)
        # theta(T) = theta0 + dtheta0 T + sum a_k (h (T - (k + 1) h) + h^2 / 2)
        A_eq = np.array([np.full(n, h), h * (T - (k + 1) * h) + 0.5 * h ** 2])
        b_eq = np.array([-dtheta0, theta_c - theta0 - dtheta0 * T])
        res = linprog(np.zeros(n), A_eq=A_eq, b_eq=b_eq, bounds=[(-A, A)] * n, method="highs")
        return res.status == 0

    lo, hi = 0.5 * T_guess, 1.5 * T_guess
    assert feasible(hi) and not feasible(lo)
    for _ in range(25):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    return hi


@pytest.mark.parametrize("theta0,dtheta0,theta_c,A", BANG[:6])
def test_bang_bang_time_is_minimal(theta0, dtheta0, theta_c, A):
    T, _, _ = bang_bang(theta0, dtheta0, theta_c, A)
    T_lp = _lp_min_time(theta0, dtheta0, theta_c, A, T)
    # piecewise-constant controls can only do worse than (or equal to) the true optimum
    assert T_lp >= T * (1 - 1e-6)
    assert T_lp <= T * (1 + 2e-3)


@pytest.mark.parametrize("theta0,dtheta0,theta_c,A", BANG[:6])
def test_bang_bang_gradient_vs_central_differences(theta0, dtheta0, theta_c, A):
    T, dT_dth0, dT_ddth0 = bang_bang_time_gradient(theta0, dtheta0, theta_c, A)
    assert T == pytest.approx(bang_bang(theta0, dtheta0, theta_c, A)[0], rel=1e-14)
    eps = 1e-6
    fd0 = (bang_bang(theta0 + eps, dtheta0, theta_c, A)[0]
           - bang_bang(theta0 - eps, dtheta0, theta_c, A)[0]) / (2 * eps)
    fd1 = (bang_bang(theta0, dtheta0 + eps, theta_c, A)[0]
           - bang_bang(theta0, dtheta0 - eps, theta_c, A)[0]) / (2 * eps)
    scale = max(abs(fd0), abs(fd1))
    assert abs(dT_dth0 - fd0) <= 1e-7 * max(abs(fd0), scale)
    assert abs(dT_ddth0 - fd1) <= 1e-7 * max(abs(fd1), scale)
    # moving the target is the same as moving the start the other way
    fdc = (bang_bang(theta0, dtheta0, theta_c + eps, A)[0]
           - bang_bang(theta0, dtheta0, theta_c - eps, A)[0]) / (2 * eps)
    assert math.isclose(fdc, -dT_dth0, rel_tol=1e-7)
