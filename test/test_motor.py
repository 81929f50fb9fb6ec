"""Motor model and inverse dynamics (dynmanip_core.motor).

References: the Lagrangian of arm + object derived here with sympy (object fixed to the
link, and object rolling on a pin), the closed form for a point mass on the link
((J + m |c|^2) ddtheta + m g x), and the analytic responses of the motor model: constant
acceleration, the first-order torque lag, Coulomb stiction and viscous decay.
"""
import numpy as np
import pytest
import sympy as sp

from dynmanip_core.kinematics import point_acceleration, point_position
from dynmanip_core.model import GRAVITY, Arm, Motor
from dynmanip_core.motor import MotorState, inverse_dynamics, object_torque, saturate
from dynmanip_core.roll import RollGeometry, roll_dynamics


def make_motor(viscous=0.0, coulomb=0.0, torque_lag=0.0, peak=200.0):
    return Motor(rotor_inertia=0.05, peak_torque=peak, max_speed=10.0, viscous=viscous,
                 coulomb=coulomb, torque_lag=torque_lag)


def make_arm(motor):
    return Arm(name="test", link_inertia=0.45, length=1.22, width=0.1, theta_limits=(-3, 3),
               surfaces=(), motor=motor)


G_VEC = np.array([0.0, -GRAVITY])


# ----------------------------------------------------------------------------- sympy models

@pytest.fixture(scope="module")
def arm_lagrangians():
    t = sp.symbols("t")
    J, m, rho, g, cx, cy, Px, Py, vx, vy, beta = sp.symbols(
        "J m rho g c_x c_y P_x P_y v_x v_y beta", real=True)
    th_f, ps_f = sp.Function("theta")(t), sp.Function("psi")(t)
    th, dth, ddth, ps, dps, ddps = sp.symbols("th dth ddth ps dps ddps", real=True)

    def R(a):
        return sp.Matrix([[sp.cos(a), -sp.sin(a)], [sp.sin(a), sp.cos(a)]])

    def plain(e):
        return (e.subs(th_f.diff(t, 2), ddth).subs(ps_f.diff(t, 2), ddps)
                .subs(th_f.diff(t), dth).subs(ps_f.diff(t), dps).subs(th_f, th).subs(ps_f, ps))

    def body_lagrangian(x_cm, phi):
        v = x_cm.diff(t)
        return (m / 2 * (v.T * v)[0] + m * rho ** 2 / 2 * phi.diff(t) ** 2 - m * g * x_cm[1])

    def euler_lagrange(L, q):
        return sp.diff(L.diff(q.diff(t)), t) - L.diff(q)

    arm = J / 2 * th_f.diff(t) ** 2
    # object fixed to the link with its CM at c (grasp)
    L_g = arm + body_lagrangian(R(th_f) * sp.Matrix([cx, cy]), th_f)
    tau_g = sp.expand(plain(euler_lagrange(L_g, th_f)))
    # object pinned at link point P by its vertex v, angle psi relative to a surface at beta
    phi = th_f + beta + ps_f
    L_r = arm + body_lagrangian(R(th_f) * sp.Matrix([Px, Py]) - R(phi) * sp.Matrix([vx, vy]), phi)
    E_psi = sp.expand(plain(euler_lagrange(L_r, ps_f)))
    ddpsi = -E_psi.subs(ddps, 0) / E_psi.coeff(ddps)
    tau_r = plain(euler_lagrange(L_r, th_f)).subs(ddps, ddpsi)
    return {
        "grasp": sp.lambdify((th, dth, ddth, J, m, rho, g, cx, cy), tau_g, "numpy"),
        "roll": sp.lambdify((th, dth, ddth, ps, dps, J, m, rho, g, Px, Py, vx, vy, beta),
                            tau_r, "numpy"),
    }


def _states(rng, n):
    return rng.uniform(-np.pi, np.pi, n), rng.normal(0, 5, n), rng.normal(0, 40, n)


# ----------------------------------------------------------------------------- object torque

@pytest.mark.parametrize("c,m", [((0.5, 0.05), 1.0), ((-0.3, 0.2), 0.2), ((0.0, 0.6), 3.0)])
def test_point_mass_torque_closed_form(c, m):
    """tau_obj = d/dt (m x cross v) - x cross (m g) = m |c|^2 ddtheta + m g x."""
    rng = np.random.default_rng(1)
    th, dth, ddth = _states(rng, 50)
    c = np.array(c)
    x = point_position(th, c)
    F = m * (point_acceleration(th, dth, ddth, c) - G_VEC)
    tau = object_torque(x, F, 0.0)
    np.testing.assert_allclose(tau, m * (c @ c) * ddth + m * GRAVITY * x[:, 0],
                               atol=1e-11 * np.max(np.abs(tau)))
    # angular momentum about the axis by central differences of a trajectory
    eps = 1e-6
    w1, w2 = rng.normal(0, 2, 2)

    def H(t):  # theta(t) = w1 t + w2 t^2 / 2 starting at th[0]
        theta, dtheta = th[0] + w1 * t + 0.5 * w2 * t ** 2, w1 + w2 * t
        xx = point_position(theta, c)
        vv = dtheta * np.array([-xx[1], xx[0]])
        return m * (xx[0] * vv[1] - xx[1] * vv[0])

    dH = (H(eps) - H(-eps)) / (2 * eps)
    x0 = point_position(th[0], c)
    F0 = m * (point_acceleration(th[0], w1, w2, c) - G_VEC)
    gravity_moment = x0[0] * (m * G_VEC[1]) - x0[1] * (m * G_VEC[0])
    assert abs(object_torque(x0, F0, 0.0) - (dH - gravity_moment)) < 1e-7 * max(1.0, abs(dH))


@pytest.mark.parametrize("seed", range(4))
def test_inverse_dynamics_grasp_vs_lagrangian(arm_lagrangians, seed):
    rng = np.random.default_rng(10 + seed)
    arm = make_arm(make_motor())
    c, m, rho = rng.uniform(-0.6, 0.6, 2), rng.uniform(0.1, 3.0), rng.uniform(0.01, 0.1)
    th, dth, ddth = _states(rng, 100)
    x = point_position(th, c)
    F = m * (point_acceleration(th, dth, ddth, c) - G_VEC)
    tau = inverse_dynamics(arm, dth, ddth, object_torque(x, F, m * rho ** 2 * ddth))
    ref = arm_lagrangians["grasp"](th, dth, ddth, arm.inertia, m, rho, GRAVITY, c[0], c[1])
    np.testing.assert_allclose(tau, ref, rtol=1e-10, atol=1e-10 * np.max(np.abs(ref)))


@pytest.mark.parametrize("seed", range(4))
def test_inverse_dynamics_roll_vs_lagrangian(arm_lagrangians, seed):
    """Rolling object: the reaction of the pin force on the arm, x_contact x F, equals
    the arm's Euler-Lagrange torque of the coupled arm + pinned body."""
    rng = np.random.default_rng(20 + seed)
    arm = make_arm(make_motor())
    beta = rng.uniform(-np.pi, np.pi)
    geom = RollGeometry(P=rng.uniform(-0.6, 0.6, 2), beta=beta, vertex_B=rng.normal(0, 0.05, 2),
                        rho=rng.uniform(0.01, 0.05), mass=rng.uniform(0.1, 3.0),
                        tangent=np.array([np.cos(beta), np.sin(beta)]),
                        normal=np.array([-np.sin(beta), np.cos(beta)]))
    th, dth, ddth = _states(rng, 100)
    ps, dps = rng.uniform(-np.pi, np.pi, 100), rng.normal(0, 5, 100)
    out = roll_dynamics(geom, th, dth, ddth, ps, dps)
    c, s = np.cos(th), np.sin(th)

    def to_W(v):
        return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], -1)

    x_cm = to_W(np.broadcast_to(geom.cm_L(ps), (100, 2)))
    tau_obj = object_torque(x_cm, to_W(out["F_L"]), geom.mass * geom.rho ** 2 * out["alpha"])
    tau = inverse_dynamics(arm, dth, ddth, tau_obj)
    ref = arm_lagrangians["roll"](th, dth, ddth, ps, dps, arm.inertia, geom.mass, geom.rho,
                                  GRAVITY, geom.P[0], geom.P[1], geom.vertex_B[0],
                                  geom.vertex_B[1], beta)
    np.testing.assert_allclose(tau, ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))


def test_inverse_dynamics_friction_terms():
    arm = make_arm(make_motor(viscous=0.8, coulomb=2.5))
    J = arm.inertia
    assert np.isclose(J, 0.45 + 0.05)
    np.testing.assert_allclose(inverse_dynamics(arm, [2.0, -2.0, 0.0], [1.0, 1.0, 1.0], 0.3),
                               [J + 0.8 * 2 + 2.5 + 0.3, J - 0.8 * 2 - 2.5 + 0.3, J + 0.3])
    # worst-case bound with an explicit Coulomb sign
    assert np.isclose(inverse_dynamics(arm, 0.0, 0.0, coulomb_sign=1.0), 2.5)


# ----------------------------------------------------------------------------- motor state

def test_ideal_motor_reproduces_tau_over_J():
    motor = make_motor()
    J, tau, dt = 0.5, 3.0, 1e-3
    ms = MotorState(motor, J)
    for n in range(1, 1001):
        assert ms.step(tau, dt) == pytest.approx(tau / J, rel=1e-15)
    t = 1000 * dt
    assert ms.dtheta == pytest.approx(tau / J * t, rel=1e-12)
    # position: exactly 0.5 a t^2 (the step holds the acceleration; no first-order lead)
    assert ms.theta == pytest.approx(0.5 * tau / J * t ** 2, rel=1e-12)


@pytest.mark.parametrize("dt", [4e-3, 1e-3])
def test_ideal_motor_moves_as_the_object_simulator_is_told(dt):
    """Each step moves the arm by dtheta dt + dd dt^2 / 2 with the dd it returns: the arm
    motion the drive hands the object simulator for that step, so both agree on where the
    arm is (a semi-implicit Euler update would lead it by dtheta dt / 2 per step)."""
    ms = MotorState(make_motor(viscous=0.4), 0.5, dtheta=0.7)
    rng = np.random.default_rng(1)
    for _ in range(300):
        th0, dth0 = ms.theta, ms.dtheta
        dd = ms.step(rng.normal(0.0, 3.0), dt)
        assert ms.dtheta == pytest.approx(dth0 + dd * dt, rel=1e-14, abs=1e-15)
        assert ms.theta == pytest.approx(th0 + dth0 * dt + 0.5 * dd * dt ** 2, rel=1e-14,
                                         abs=1e-15)


@pytest.mark.parametrize("lag", [0.002, 0.01, 0.05])
def test_torque_lag_first_order_response(lag):
    J, tau, dt = 0.5, 4.0, 5e-4
    ms = MotorState(make_motor(torque_lag=lag), J)
    t_end = 5 * lag
    n = int(round(t_end / dt))
    tau_act = []
    for _ in range(n):
        ms.step(tau, dt)
        tau_act.append(ms.tau_act)
    t = dt * np.arange(1, n + 1)
    np.testing.assert_allclose(tau_act, tau * (1 - np.exp(-t / lag)), rtol=1e-12, atol=1e-12)
    # speed integrates tau_act / J: tau/J (t - lag (1 - exp(-t/lag)))
    ref = tau / J * (t_end - lag * (1 - np.exp(-t_end / lag)))
    assert abs(ms.dtheta - ref) < tau / J * dt


def test_saturation():
    motor = make_motor(peak=10.0)
    np.testing.assert_allclose(saturate(motor, [-50.0, 3.0, 50.0]), [-10.0, 3.0, 10.0])
    ms = MotorState(motor, 0.5)
    assert ms.step(80.0, 1e-3) == pytest.approx(10.0 / 0.5)
    assert ms.tau_act == 10.0


@pytest.mark.parametrize("tau,tau_obj", [(1.9, 0.0), (-1.9, 0.0), (0.0, 1.5), (5.0, 3.5),
                                         (2.0, 0.0)])
def test_coulomb_stiction_holds_at_rest(tau, tau_obj):
    """|tau - tau_obj| <= tau_c at rest: the arm does not move at all."""
    ms = MotorState(make_motor(coulomb=2.0, viscous=0.5), 0.5, theta=0.3)
    for _ in range(2000):
        assert ms.step(tau, 1e-3, tau_obj) == 0.0
    assert ms.theta == 0.3 and ms.dtheta == 0.0


@pytest.mark.parametrize("tau", [2.5, -2.5, 6.0])
def test_coulomb_breakaway(tau):
    J, tc = 0.5, 2.0
    ms = MotorState(make_motor(coulomb=tc), J)
    a = ms.step(tau, 1e-3)
    assert a == pytest.approx((tau - tc * np.sign(tau)) / J, rel=1e-14)


@pytest.mark.parametrize("v0", [3.0, -2.0])
def test_coulomb_braking_stops_without_reversing(v0):
    J, tc, dt = 0.5, 2.0, 1e-4
    ms = MotorState(make_motor(coulomb=tc), J, dtheta=v0)
    t_stop = abs(v0) * J / tc
    speeds = []
    for _ in range(int(1.5 * t_stop / dt)):
        ms.step(0.0, dt)
        speeds.append(ms.dtheta)
    speeds = np.array(speeds)
    t = dt * np.arange(1, len(speeds) + 1)
    moving = t < t_stop - 2 * dt
    np.testing.assert_allclose(speeds[moving], v0 - np.sign(v0) * tc / J * t[moving], atol=1e-9)
    assert np.all(speeds[t > t_stop + 2 * dt] == 0.0)  # stopped, and stays stopped
    assert np.all(np.sign(speeds[speeds != 0]) == np.sign(v0))
    # distance: v0^2 J / (2 tau_c), exactly (constant deceleration, stopped at t_stop)
    assert ms.theta == pytest.approx(np.sign(v0) * v0 ** 2 * J / (2 * tc), rel=1e-9)


def test_viscous_decay():
    J, b, v0, dt = 0.5, 1.5, 4.0, 1e-4
    errs = []
    for step in (2 * dt, dt):
        ms = MotorState(make_motor(viscous=b), J, dtheta=v0)
        for _ in range(int(round(1.0 / step))):
            ms.step(0.0, step)
        errs.append(abs(ms.dtheta - v0 * np.exp(-b / J * 1.0)))
    assert errs[-1] < v0 * b / J * dt
    assert 1.8 < errs[0] / errs[1] < 2.2  # first-order integrator


@pytest.mark.parametrize("seed", range(3))
def test_motor_model_inverts_inverse_dynamics(seed):
    """The forward model with the feed-forward torque gives back the planned acceleration."""
    rng = np.random.default_rng(seed)
    motor = make_motor(viscous=0.7, coulomb=1.3, peak=1e6)
    arm = make_arm(motor)
    for _ in range(50):
        dth = rng.normal(0, 3)
        ddth, tau_obj = rng.normal(0, 30), rng.normal(0, 5)
        tau = inverse_dynamics(arm, dth, ddth, tau_obj)
        ms = MotorState(motor, arm.inertia, dtheta=dth)
        assert ms.acceleration(tau, tau_obj) == pytest.approx(ddth, rel=1e-12, abs=1e-12)
