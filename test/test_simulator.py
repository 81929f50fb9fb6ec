"""Tests of the hybrid simulator (dynmanip_core.simulator) against closed-form answers.

Arm and objects are built by hand here (not from config/), so these tests pin the physics,
not the configuration.  Each test states the closed form it compares with and why its
tolerance is what it is.
"""
import json
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dynmanip_core import contact as C
from dynmanip_core import flight as F
from dynmanip_core.model import (GRAVITY, Arm, Contact, Library, Motor, Obstacle, RigidObject,
                                 Surface, Task, World, rot)
from dynmanip_core.motor import object_torque
from dynmanip_core.plan import ArmTrajectory, Plan
from dynmanip_core.problem import landing_spin, tip_on_barrier
from dynmanip_core.roll import RollGeometry, roll_dynamics
from dynmanip_core.simulator import (MODES, SIM_DEFAULTS, Event, FreeState, ObjectSimulator,
                                     SimResult, replay_plan, simulate)

MOTOR = Motor(rotor_inertia=0.15, peak_torque=150.0, max_speed=10.0, viscous=0.3, coulomb=2.0,
              torque_lag=0.004)
TOP_Y = 0.05  # m: height of the test arm's top surface above the joint axis
ARM = Arm("test_arm", 0.6, 1.22, 0.10, (-3.0, 3.0),
          (Surface("top", (-0.61, TOP_Y), (0.61, TOP_Y)),
           Surface("palm", (0.54, TOP_Y), (0.61, TOP_Y + 0.07))), MOTOR)


def box(half_w, half_h, mass=0.1, name="box"):
    """A uniform rectangle: edge 0 is the bottom face, vertex 0 its -x (lower-s) end."""
    return RigidObject(name, [[-half_w, -half_h], [half_w, -half_h], [half_w, half_h],
                              [-half_w, half_h]], mass, math.sqrt((half_w ** 2 + half_h ** 2) / 3))


def on_top(obj, x_cm):
    """Line contact of edge 0 on `top` with the object's centre of mass at link x = x_cm."""
    half_w = -obj.vertices[0][0]
    return Contact("top", x_cm - half_w + 0.61, edge=0)


def ramp(theta0, rate):
    """Arm motion turning at a constant rate: theta = theta0 + rate t."""
    return lambda t: (theta0 + rate * t, rate, 0.0)


def grasp_margins_at(obj, contact, mu, theta, dtheta, ddtheta):
    """The grasp margins of :mod:`contact` (the lead's force form) for a line contact, computed
    independently of the simulator: F = m (a_cm - g) in surface axes, I alpha = I ddtheta."""
    surf = ARM.surface(contact.surface)
    g = C.edge_contact(obj, surf, contact.edge, contact.s)
    c = g["c_L"]
    a_L = ddtheta * np.array([-c[1], c[0]]) - dtheta ** 2 * c
    g_L = np.array([-GRAVITY * math.sin(theta), -GRAVITY * math.cos(theta)])
    F_L = obj.mass * (a_L - g_L)
    F_S = np.array([F_L @ surf.tangent, F_L @ surf.normal])
    return C.grasp_margins(F_S, obj.inertia * ddtheta, g["q1"], g["length"], mu), F_S


def first(events, to_mode=None):
    for ev in events:
        if to_mode is None or ev.to_mode == to_mode:
            return ev
    return None


# --------------------------------------------------------------------------- slip and tip
@pytest.mark.parametrize("mu", [0.3, 0.6])
def test_flat_object_slips_when_tilt_reaches_friction_angle(mu):
    """Static friction holds a block on a plane tilted by theta while tan(theta) <= mu.

    The arm ramps at 0.02 rad/s, so the block also feels a centripetal w^2 |c| = 1.6e-4 m/s^2
    (|c| ~ 0.4 m): it moves the onset by about w^2 |c| / g < 2e-5 rad, far inside the 0.2 deg
    (3.5e-3 rad) the test allows; the exact onset, with those terms, is compared to 1e-6 rad.
    """
    obj = box(0.04, 0.01)  # flat: tips only beyond atan(4) = 76 deg
    rate, x_cm = 0.02, 0.3
    contact = on_top(obj, x_cm)
    theta0 = math.atan(mu) - 0.03  # start 1.5 s before the friction angle
    res = simulate(ARM, obj, mu, contact, ramp(theta0, rate), 1.8, dt=1e-3, max_substep=1e-3)
    ev = res.events[0]
    assert (ev.from_mode, ev.to_mode) == ("grasp", "slip")
    assert "toward -s" in ev.why  # down the slope
    tilt = theta0 + rate * ev.t
    assert abs(math.degrees(tilt - math.atan(mu))) < 0.2
    assert tilt > math.atan(mu) - 1e-4  # not before (up to the centripetal shift)

    # exact onset: mu F_n - F_t = 0 for the ramp, from contact.grasp_margins
    def margin(t):
        return grasp_margins_at(obj, contact, mu, theta0 + rate * t, rate, 0.0)[0][2]
    t_exact = brentq(margin, 0.0, 1.8, xtol=1e-12)
    assert abs(ev.t - t_exact) * rate < 1e-6
    # and it does slide down after that
    k = res.t > ev.t + 0.2
    assert np.all(np.array(res.mode)[k] == "slip")
    assert res.x[-1] < res.x[np.searchsorted(res.t, ev.t)]


def test_tall_block_tips_about_lower_vertex_at_tipping_angle():
    """A block of half-width a and half-height b (CM to the lower vertex) on a plane tilted by
    theta tips when tan(theta) = a / b; with mu > a / b it does not slip first.  The slow
    ramp's centripetal terms shift the onset by < 1e-4 rad (see the slip test)."""
    a, b, mu = 0.02, 0.05, 1.0
    obj = box(a, b)
    tip = math.atan(a / b)  # 21.8 deg < atan(mu) = 45 deg
    rate = 0.02
    theta0 = tip - 0.02
    contact = on_top(obj, 0.0)
    res = simulate(ARM, obj, mu, contact, ramp(theta0, rate), 1.9, dt=1e-3)
    ev = res.events[0]
    assert (ev.from_mode, ev.to_mode) == ("grasp", "roll")
    assert ev.why.startswith("normal force at vertex 1 crossed zero")  # upper end lifts
    assert ev.why.endswith("rolls about vertex 0")  # the lower vertex (the -s end)
    tilt = theta0 + rate * ev.t
    assert abs(math.degrees(tilt - tip)) < 0.2
    assert tilt > tip - 1e-4

    def f2n(t):
        return grasp_margins_at(obj, contact, mu, theta0 + rate * t, rate, 0.0)[0][1]
    assert abs(ev.t - brentq(f2n, 0.0, 1.5, xtol=1e-12)) * rate < 1e-6
    # no slip before the tip, nor during the first 45 degrees of the fall (a toppling
    # block does slip late in its fall, when its normal force drops)
    slips = [e for e in res.events if e.to_mode in ("slip", "roll-slip")]
    if slips:
        k = np.searchsorted(res.t, slips[0].t)
        assert math.degrees(res.phi[k] - res.theta[k]) > 45.0
    assert np.degrees(np.max(res.phi - res.theta)) > 45.0  # it did fall that far


# --------------------------------------------------------------------------- separation
def test_block_separates_when_required_normal_force_crosses_zero():
    """The arm spins at constant w = sqrt(g / |c|) and carries the block's centre of mass c
    over the top of the axis and on, down the other side, faster than gravity can follow.

    Required contact force F = m (a_cm - g) with a_cm = -w^2 c (link axes), so
        F_n / m = g cos(theta) - w^2 c_y,    F_t / m = g sin(theta) - w^2 c_x,
    and both cross zero together at the instant the CM is straight above the axis,
    theta* = atan2(c_x, c_y): t* = (theta* - theta0) / w.  (For a rigid block this is the
    one clean crossing: with F_t != 0 or ddtheta != 0 at the crossing, friction or an
    endpoint fails first and the block slips or pivots an instant earlier.)  With ddtheta = 0
    the endpoint forces vanish together too, so the block goes straight from grasp to flight.
    """
    obj = box(0.04, 0.01)
    mu, x_cm = 0.8, 0.3
    contact = on_top(obj, x_cm)
    c_y = TOP_Y + 0.01
    w = math.sqrt(GRAVITY / math.hypot(x_cm, c_y))
    theta_star = math.atan2(x_cm, c_y)
    theta0 = theta_star - 0.6  # |F_t| / F_n = tan(beta + 0.3) = 0.54 < mu on the way up
    t_star = 0.6 / w

    # the required normal force of contact.grasp_margins crosses zero at t*
    def Fn(t):
        return grasp_margins_at(obj, contact, mu, theta0 + w * t, w, 0.0)[1][1]
    assert abs(brentq(Fn, 0.0, 0.3, xtol=1e-14) - t_star) < 1e-9

    res = simulate(ARM, obj, mu, contact, ramp(theta0, w), 0.2, dt=1e-3)
    assert [(e.from_mode, e.to_mode) for e in res.events] == [("grasp", "flight")]
    ev = res.events[0]
    assert abs(ev.t - t_star) < 1e-6
    assert "normal force crossed zero" in ev.why
    # it leaves with the link's velocity: the parabola from grasp_release_state
    g = C.edge_contact(obj, ARM.surface("top"), 0, contact.s)
    x0, v0, phi0, w0 = F.grasp_release_state(theta_star, w, g["c_L"], g["phi_L"])
    x, v, phi, _ = F.flight_state(x0, v0, phi0, w0, res.t[-1] - t_star)
    assert np.allclose([res.x[-1], res.y[-1]], x, atol=1e-5)
    assert abs(res.phi[-1] - phi) < 1e-5


def test_generic_downward_swing_pivots_an_instant_before_flight():
    """The arm swings down with growing acceleration (ddtheta = -J t): the required normal
    force F_n(t) = m (ddtheta c_x - dtheta^2 c_y + g cos theta) crosses zero at t*.  Because
    the block must also turn with the arm (I ddtheta != 0), the outer end of its line contact
    unloads first (at the zero of f2n from contact.grasp_margins) and it pivots on the inner
    vertex for a fraction of a millisecond before it flies.  Tolerances: the simulator holds
    ddtheta constant over each 1e-5 s step (J dt = 0.02 rad/s^2, a few microseconds)."""
    obj = box(0.04, 0.01)
    J, x_cm, mu = 2000.0, 0.5, 3.0
    contact = on_top(obj, x_cm)

    def motion(t):
        return -J * t ** 3 / 6, -J * t ** 2 / 2, -J * t

    def margins(t):
        return grasp_margins_at(obj, contact, mu, *motion(t))
    t_star = brentq(lambda t: margins(t)[1][1], 1e-4, 0.1, xtol=1e-12)
    t_first = min(brentq(lambda t, i=i: margins(t)[0][i], 1e-4, t_star, xtol=1e-12)
                  for i in range(4) if margins(t_star)[0][i] < 0)
    res = simulate(ARM, obj, mu, contact, motion, t_star + 0.003, dt=1e-5)
    assert abs(res.events[0].t - t_first) < 2e-5
    assert res.events[0].to_mode == "roll" and res.events[0].why.endswith("vertex 0")
    fly = first(res.events, "flight")
    assert fly is not None and abs(fly.t - t_star) < 1e-3
    assert res.mode[-1] == "flight"
    # each event names the surface it enters contact with, none in flight
    assert res.events[0].surface == contact.surface and fly.surface is None


def swing_then_brake(A, T, brake=-60.0):
    """The arm from rest at +A rad/s^2 until T, then at ``brake`` rad/s^2: (theta, dtheta,
    ddtheta) of t."""
    def motion(t):
        if t < T:
            return 0.5 * A * t * t, A * t, A
        d = t - T
        return 0.5 * A * T * T + A * T * d + 0.5 * brake * d * d, A * T + brake * d, brake
    return motion


def test_hard_brake_releases_a_throw_with_the_link_velocity():
    """Swing up at +6 rad/s^2 for 0.3 s, then brake at -60 rad/s^2: at the braking instant the
    required normal force jumps negative at both ends and the block flies off with the
    link's velocity (flight.grasp_release_state)."""
    obj = box(0.038, 0.025)
    contact = on_top(obj, 0.45)
    A, T = 6.0, 0.3
    motion = swing_then_brake(A, T)
    res = simulate(ARM, obj, 1.0, contact, motion, T + 0.02, dt=1e-3)
    ev = first(res.events, "flight")
    assert ev.t == pytest.approx(T, abs=1e-9) and res.events[0] is ev
    g = C.edge_contact(obj, ARM.surface("top"), 0, contact.s)
    x0, v0, phi0, w0 = F.grasp_release_state(0.5 * A * T * T, A * T, g["c_L"], g["phi_L"])
    x, v, phi, _ = F.flight_state(x0, v0, phi0, w0, 0.02)
    assert np.allclose([res.x[-1], res.y[-1], res.dx[-1], res.dy[-1]], [*x, *v], atol=1e-9)


def test_breaks_locate_a_release_between_the_grid_points():
    """The hard brake of the test above at T = 0.3004 s, between the 1 ms grid points: a step
    holds its mean acceleration, so without breaks the step that contains the brake already
    brakes on average (0.4 x 6 - 0.6 x 60 rad/s^2) and the block is released at its start,
    0.4 ms early, and 20 ms later it flies 4.8 mm/s off (how plans were replayed before).  With
    the brake time as a break (or an ArmTrajectory, whose sample times are its breaks by
    default) the step is advanced in two pieces and the release is at T, with the link's velocity
    (flight.grasp_release_state) to 1e-9."""
    obj = box(0.038, 0.025)
    contact = on_top(obj, 0.45)
    A, T = 6.0, 0.3004
    motion = swing_then_brake(A, T)
    g = C.edge_contact(obj, ARM.surface("top"), 0, contact.s)
    x0, v0, phi0, w0 = F.grasp_release_state(0.5 * A * T * T, A * T, g["c_L"], g["phi_L"])
    x, v, phi, _ = F.flight_state(x0, v0, phi0, w0, 0.32 - T)
    on_grid = simulate(ARM, obj, 1.0, contact, motion, 0.32, dt=1e-3)
    assert first(on_grid.events, "flight").t == pytest.approx(0.300, abs=1e-9)
    assert not np.allclose([on_grid.dx[-1], on_grid.dy[-1]], v, atol=1e-3)
    res = simulate(ARM, obj, 1.0, contact, motion, 0.32, dt=1e-3, breaks=[T])
    ev = first(res.events, "flight")
    assert ev.t == pytest.approx(T, abs=1e-9) and res.events[0] is ev
    assert np.allclose([res.x[-1], res.y[-1], res.dx[-1], res.dy[-1]], [*x, *v], atol=1e-9)
    assert len(res.t) == 321 and res.t[-1] == pytest.approx(0.32)
    # the same motion sampled as a plan does (a 1 ms grid of its own, the brake sampled on
    # both sides 1e-6 s apart): its sample times split the simulator's steps
    ts = np.union1d(np.union1d(np.arange(0.0, T, 1e-3) + 2e-4, [0.0, T, T + 1e-6]),
                    np.arange(T + 1e-3, 0.32, 1e-3))
    ts = ts[np.concatenate([[True], np.diff(ts) > 5e-7])]
    ts[-1] = 0.32
    m = np.array([motion(t) if t != T else (*motion(T - 1e-12)[:2], A) for t in ts])
    traj = ArmTrajectory(ts, m[:, 0], m[:, 1], m[:, 2], np.zeros(len(ts)), ["g1"] * len(ts))
    res = simulate(ARM, obj, 1.0, contact, traj, 0.32, dt=1e-3)
    assert first(res.events, "flight").t == pytest.approx(T, abs=1e-6)
    assert np.allclose([res.dx[-1], res.dy[-1]], v, atol=1e-5)
    with pytest.raises(ValueError, match="breaks must be finite"):
        simulate(ARM, obj, 1.0, contact, motion, 0.32, breaks=[float("nan")])


# --------------------------------------------------------------------------- flight
@pytest.mark.parametrize("omega", [0.0, 2.0])
def test_flight_lands_where_the_parabola_says(omega):
    """A block thrown over a still, tilted arm touches `top` at the time and point of
    flight.polygon_landing_time (and, without spin, flight.ballistic_landing_time of the
    vertex that lands); the event is located to 1e-9 s."""
    obj = box(0.04, 0.01)
    theta = 0.1
    x0, v0, phi0 = np.array([0.1, 0.5]), np.array([0.5, 1.0]), 0.3
    sim = ObjectSimulator.in_flight(ARM, obj, 1.0, x0, v0, phi0, omega, theta, 0.0)
    events = []
    while not events and sim.t < 2.0:
        events = sim.step(1e-3, theta, 0.0, 0.0)
    ev = events[0]
    assert ev.from_mode == "flight" and "hit surface top" in ev.why
    surf = ARM.surface("top")
    point, normal = rot(theta) @ surf.start, rot(theta) @ surf.normal
    t_land, k = F.polygon_landing_time(obj, x0, v0, phi0, omega, point, normal, 1.5)
    assert abs(ev.t - t_land) < 1e-8
    assert f"vertex {k} hit" in ev.why
    # the point: the same line as a static world surface (on an arm without surfaces) stops
    # the block where it touches; its vertex k is then where the parabola put it
    bare = Arm("bare", 0.6, 1.22, 0.1, (-3.0, 3.0), (), MOTOR)
    line = Surface("line", point - 2 * rot(theta) @ surf.tangent,
                   point + 2 * rot(theta) @ surf.tangent)
    res = simulate(bare, obj, 1.0, FreeState(*x0, phi0, *v0, omega), lambda t: (0, 0, 0),
                   1.0, world_surfaces=[line])
    landed = first(res.events, "landed")
    assert abs(landed.t - t_land) < 1e-8
    x, v, phi, _ = F.flight_state(x0, v0, phi0, omega, t_land)
    p = x + rot(phi) @ obj.vertices[k]
    q = np.array([res.x[-1], res.y[-1]]) + rot(res.phi[-1]) @ obj.vertices[k]
    assert np.linalg.norm(q - p) < 1e-8
    if omega == 0.0:
        t_b = F.ballistic_landing_time(x0 + rot(phi0) @ obj.vertices[k], v0, point, normal)
        assert abs(ev.t - t_b) < 1e-8


def test_landing_on_a_world_surface_stops_the_object():
    """A block dropped onto a floor segment lands (mode 'landed', a plastic stop) when its
    lowest vertex reaches the floor: t = sqrt(2 h / g)."""
    obj = box(0.04, 0.01)
    floor = Surface("floor", (-2.0, -0.7), (2.0, -0.7))
    h = 0.3
    start = FreeState(1.0, -0.7 + 0.01 + h, 0.0, 0.0, 0.0, 0.0)  # beside the arm
    res = simulate(ARM, obj, 1.0, start, lambda t: (0.0, 0.0, 0.0), 0.5, world_surfaces=[floor])
    ev = first(res.events, "landed")
    assert ev is not None and "world surface floor" in ev.why
    assert abs(ev.t - math.sqrt(2 * h / GRAVITY)) < 1e-8
    assert res.mode[-1] == "landed" and res.surface[-1] == "floor"
    assert res.y[-1] == pytest.approx(-0.7 + 0.01, abs=1e-9) and res.dy[-1] == 0.0
    # an Obstacle (the config's static segments) works the same way
    table = Obstacle("table", (-2.0, -0.7), (2.0, -0.7))
    res2 = simulate(ARM, obj, 1.0, start, lambda t: (0.0, 0.0, 0.0), 0.5, world_surfaces=[table])
    assert first(res2.events, "landed").t == pytest.approx(ev.t, abs=1e-12)


def test_carried_object_lands_on_a_table_the_arm_lowers_it_onto():
    """The arm turns down at 0.5 rad/s carrying a block near its end over a table top at
    y = -0.2: the block lands (plastic stop) when its lowest vertex reaches the table, i.e.
    when R(theta) p_k has y = -0.2 for the block's lower outer vertex p_k (closed form in
    theta, found by brentq)."""
    obj = box(0.04, 0.01)
    contact = on_top(obj, 0.5)
    table = Obstacle("table", (0.3, -0.2), (0.9, -0.2), thickness=0.02)
    res = simulate(ARM, obj, 1.0, contact, ramp(0.0, -0.5), 1.5, world_surfaces=[table])
    (ev,) = res.events
    assert (ev.from_mode, ev.to_mode) == ("grasp", "landed") and "world surface table" in ev.why
    g = C.edge_contact(obj, ARM.surface("top"), 0, contact.s)
    p = g["c_L"] + rot(g["phi_L"]) @ obj.vertices[1]  # lower outer vertex, link frame
    t_hit = brentq(lambda t: (rot(-0.5 * t) @ p)[1] + 0.2, 0.0, 1.5, xtol=1e-12)
    assert ev.t == pytest.approx(t_hit, abs=1e-8)
    assert res.mode[-1] == "landed" and res.surface[-1] == "table"


# --------------------------------------------------------------------------- rest, energy
@pytest.mark.parametrize("theta", [0.0, 0.25])
def test_object_at_rest_on_still_arm_does_not_drift(theta):
    """At rest on a still arm (tilted below the friction angle) for 10 s: no event, no
    creep (< 1e-9 m), and the load torque is the static m g x_cm."""
    obj = box(0.038, 0.025)
    res = simulate(ARM, obj, 0.5, on_top(obj, 0.25), lambda t: (theta, 0.0, 0.0), 10.0)
    assert res.events == []
    assert np.all(np.array(res.mode) == "grasp")
    drift = np.hypot(res.x - res.x[0], res.y - res.y[0]).max()
    assert drift < 1e-9
    assert np.max(np.abs(res.phi - res.phi[0])) < 1e-12
    assert np.allclose(res.load_torque[1:], obj.mass * GRAVITY * res.x[0], rtol=1e-12)


def test_rocking_roll_on_still_arm_conserves_energy_until_it_lands():
    """A tall block balanced on its vertex, tilted back less than its balance angle, falls
    back onto its base like a pendulum: the pin joint does no work, so
    E = m v^2 / 2 + I w^2 / 2 + m g y stays constant (RK4 at 1e-4 s) until the edge lands;
    then the plastic impact (Housner's rocking block: the old pivot lifts) loses energy."""
    obj = box(0.02, 0.05)
    lo, hi = C.roll_bounds(obj, 0)
    contact = Contact("top", 0.6, vertex=0, psi=lo + 0.2)  # balance at lo + atan(0.4) = 0.38
    res = simulate(ARM, obj, 2.0, contact, lambda t: (0.0, 0.0, 0.0), 0.3)
    E = (0.5 * obj.mass * (res.dx ** 2 + res.dy ** 2) + 0.5 * obj.inertia * res.dphi ** 2
         + obj.mass * GRAVITY * res.y)
    land = res.events[0]
    assert land.from_mode == "roll" and "edge 0 landed" in land.why
    before = res.t < land.t
    assert np.ptp(E[before]) < 1e-9 * E[0]
    assert E[-1] < E[0] - 1e-4  # the impact dissipates
    # pendulum time to land from rest: t = int dpsi / sqrt(2 (E0 - V(psi)) / I_pivot)
    r = np.hypot(0.02, 0.05)
    I_pivot = obj.inertia + obj.mass * r ** 2
    beta = math.atan2(0.05, 0.02)  # CM angle over the pivot at psi = lo

    def height(p):
        return r * math.sin(beta + p)

    from scipy.integrate import quad
    t_fall, _ = quad(lambda p: 1 / math.sqrt(2 * obj.mass * GRAVITY * (height(0.2) - height(p))
                                             / I_pivot), 0.0, 0.2, limit=200)
    assert abs(land.t - t_fall) < 1e-6


# --------------------------------------------------------------------------- slip, impacts
@pytest.mark.parametrize("tilt, mu", [(0.5, 0.3), (0.2, 0.5)])
def test_slip_on_a_still_incline_follows_kinetic_friction(tilt, mu):
    """A block sliding down a still arm tilted by `tilt` (ds0 = -0.2 m/s) accelerates along
    the surface at s'' = -g (sin tilt - mu cos tilt) (RK4 is exact for this constant
    acceleration); below the friction angle it decelerates and stops, back in a grasp, at
    t = 0.2 / |s''|."""
    obj = box(0.04, 0.01)
    contact = on_top(obj, 0.3)
    acc = -GRAVITY * (math.sin(tilt) - mu * math.cos(tilt))
    sim = ObjectSimulator(ARM, obj, mu, contact, tilt, 0.0, ds0=-0.2)
    assert sim.mode == "slip"
    T = 0.4
    while sim.t < T - 1e-9:
        sim.step(1e-3, tilt, 0.0, 0.0)
    if acc < 0:
        st = sim.state()
        assert st["mode"] == "slip" and sim.events == []
        assert st["s"] == pytest.approx(contact.s - 0.2 * T + 0.5 * acc * T * T, abs=1e-12)
        assert st["ds"] == pytest.approx(-0.2 + acc * T, abs=1e-12)
    else:
        (ev,) = sim.events
        assert (ev.from_mode, ev.to_mode) == ("slip", "grasp")
        assert "ds crossed zero" in ev.why
        assert ev.t == pytest.approx(0.2 / acc, abs=1e-8)
        assert sim.state()["s"] == pytest.approx(contact.s - 0.2 ** 2 / (2 * acc), abs=1e-9)


@pytest.mark.parametrize("mode, contact, ds0, dpsi0", [
    ("slip", Contact("top", 0.75, edge=0), 0.3, 0.0),
    ("roll-slip", Contact("top", 0.75, vertex=0, psi=0.6), -0.3, 1.0),
])
def test_newton_euler_hold_along_sliding_on_a_moving_arm(mode, contact, ds0, dpsi0):
    """Independent check of the rotating-frame equations (transport, centripetal, Coriolis
    2 dtheta ds): along a slip (roll-slip) on an arm that turns and accelerates, the world
    acceleration of the centre of mass, by central differences of the simulated trajectory,
    equals F / m + g with F the mode's contact force, and I phi'' equals its moment."""
    obj = box(0.03, 0.03, name="cube")
    th0, w0, a = 0.1, 1.5, -4.0
    sim = ObjectSimulator(ARM, obj, 0.4, contact, th0, w0, ds0=ds0, dpsi0=dpsi0)
    assert sim.mode == mode
    h, rows = 2e-4, []
    for i in range(400):
        t = i * h
        sim.step(h, th0 + w0 * t + 0.5 * a * t * t, w0 + a * t, a)
        if sim.mode != mode:
            break
        st = sim.state()
        c = sim._c
        th, dth, ddth = sim._arm
        d = sim._dyn(mode, c, th, dth, ddth, c.s, c.ds, c.psi, c.dpsi, sim._sigma(c.dir))
        S = ARM.surface("top")
        F_W = rot(th) @ (d.Ft * S.tangent + d.Fn * S.normal)
        rows.append((st["x"], st["y"], st["phi"], *F_W, d.M))
    assert len(rows) > 100
    R = np.array(rows)
    acc = (R[2:, :3] - 2 * R[1:-1, :3] + R[:-2, :3]) / h ** 2
    assert np.allclose(acc[:, 0], R[1:-1, 3] / obj.mass, atol=2e-4)
    assert np.allclose(acc[:, 1], R[1:-1, 4] / obj.mass - GRAVITY, atol=2e-4)
    assert np.allclose(acc[:, 2] * obj.inertia, R[1:-1, 5], atol=2e-4 * obj.inertia)


def test_plastic_vertex_impact_conserves_angular_momentum_about_the_contact():
    """A tilted block dropped without spin from 1 mm onto a still arm lands on its lowest
    vertex; with enough friction the vertex sticks and the impulse passes through it, so the
    angular momentum about it is conserved: (I + m |r|^2) w' = m (p - c) x v (r = p - c).
    (From higher up the block hops: its spin then needs a pulling pivot force.)"""
    obj = box(0.04, 0.01)
    phi0, k = 0.3, 0  # vertex 0 is the lowest
    r = rot(phi0) @ obj.vertices[k]  # CM to the landing vertex
    x0 = np.array([0.2, TOP_Y - r[1] + 1e-3])

    def dropped():
        return ObjectSimulator.in_flight(ARM, obj, 5.0, x0, (0.0, 0.0), phi0, 0.0, 0.0, 0.0)
    sim = dropped()
    while not sim.events:
        sim.step(1e-3, 0.0, 0.0, 0.0)
    ev = sim.events[0]
    assert (ev.from_mode, ev.to_mode) == ("flight", "roll") and "sticking" in ev.why
    assert ev.t == pytest.approx(math.sqrt(2e-3 / GRAVITY), abs=1e-9)
    v = -GRAVITY * ev.t  # vertical speed at the impact
    w_after = obj.mass * (-r[0] * v) / (obj.inertia + obj.mass * r @ r)  # m (-r) x (0, v)
    after = dropped()
    after.step(ev.t + 1e-9, 0.0, 0.0, 0.0)  # stop just after the impact
    st = after.state()
    assert st["mode"] == "roll" and st["vertex"] == k
    assert st["dpsi"] == pytest.approx(w_after, rel=1e-6)


def test_rocking_block_loses_housner_fraction_of_its_rate_at_each_landing():
    """Housner (1963): a rectangle rocking on one corner that lands on the other, with no
    bounce and no slip, keeps turning about the new corner with w' = w (1 - 3/2 sin^2 a),
    tan a = half-width / half-height."""
    a, b = 0.02, 0.05
    obj = box(a, b)
    lo, _ = C.roll_bounds(obj, 0)
    sim = ObjectSimulator(ARM, obj, 3.0, Contact("top", 0.6, vertex=0, psi=lo + 0.2), 0.0, 0.0)
    while not sim.events:
        sim.step(1e-4, 0.0, 0.0, 0.0)
    ev = sim.events[0]
    assert ev.to_mode == "roll" and "the other end lifts" in ev.why
    r = math.hypot(a, b)
    I_corner = obj.inertia + obj.mass * r ** 2
    drop = r * (math.sin(math.atan2(b, a) + 0.2) - math.sin(math.atan2(b, a)))
    w_before = math.sqrt(2 * obj.mass * GRAVITY * drop / I_corner)
    ratio = 1 - 1.5 * (a / r) ** 2
    st = sim.state()
    assert st["vertex"] == 1
    # just after the impact the rate is w' (a 1e-4 s step of gravity changes it by < 1e-3)
    assert abs(st["dpsi"]) == pytest.approx(ratio * w_before, rel=2e-3)


@pytest.mark.parametrize("arm", [(0.0, 0.0, 0.0), (0.3, 2.0, -5.0), (-0.2, -1.5, 8.0)])
def test_roll_landing_spin_matches_the_planners_formula_on_a_moving_arm(arm):
    """The planner's tip-on row (problem.landing_spin): an object turning at dpsi about its
    pin whose landing edge's far vertex w strikes and sticks keeps turning about w, relative
    to the arm, at dpsi (I + m (c - w).(c - P)) / (I + m |c - w|^2), whatever the arm's
    motion.  The simulator resolves the impact by its own code: an irregular quadrilateral,
    released 1e-7 s before its edge lands, on a still, turning or accelerating arm."""
    obj = RigidObject("kite", [[-0.03, -0.02], [0.035, -0.02], [0.015, 0.035], [-0.03, 0.02]],
                      0.2, 0.022)
    k, dpsi0 = 1, -6.0
    lo, _ = C.roll_bounds(obj, k)
    th0, dth0, ddth = arm
    sim = ObjectSimulator(ARM, obj, 5.0, Contact("top", 0.6, vertex=k, psi=lo - 1e-7 * dpsi0),
                          th0, dth0, dpsi0=dpsi0)
    (ev,) = sim.step(2e-7, th0, dth0, ddth)
    assert "edge 1 landed" in ev.why and "the other end lifts" in ev.why
    st = sim.state()
    assert st["mode"] == "roll" and st["vertex"] == k + 1
    R = rot(ARM.surface("top").angle + lo)
    r_v, r_w = R @ obj.vertex(k), R @ obj.vertex(k + 1)
    # 2e-7 s of roll dynamics (|ddpsi| < 300 rad/s^2) before and after move dpsi by < 1e-4
    assert st["dpsi"] == pytest.approx(landing_spin(obj.mass, obj.inertia, r_v, r_w, dpsi0),
                                       abs=1e-4)


def test_roll_landing_on_a_long_face_rocks_back():
    """A rectangle landing on its long face: I + m (c - w).(c - P) < 0, so the spin left
    after the far corner's impact would turn it back onto that face (landing_spin changes
    sign): the simulator ends the roll flush, with no tip-on."""
    obj = box(0.038, 0.025)  # edge 0 (the bottom) is the long face
    k, dpsi0 = 0, -6.0
    lo, _ = C.roll_bounds(obj, k)
    R = rot(ARM.surface("top").angle + lo)
    assert landing_spin(obj.mass, obj.inertia, R @ obj.vertex(k), R @ obj.vertex(k + 1),
                        dpsi0) > 0
    sim = ObjectSimulator(ARM, obj, 5.0, Contact("top", 0.6, vertex=k, psi=lo - 1e-7 * dpsi0),
                          0.0, 0.0, dpsi0=dpsi0)
    sim.step(2e-7, 0.0, 0.0, 0.0)
    assert sim.state()["mode"] == "grasp" and sim.state()["edge"] == 0


@pytest.mark.parametrize("tilt", [0.0, 0.15, -0.15])
@pytest.mark.parametrize("fraction", [0.95, 1.05])
def test_tip_on_barrier_decides_whether_a_landed_block_tips_on(tilt, fraction):
    """The demo block tips from its long face onto its short face (edge 1) on a still arm
    tilted by `tilt`, landing so that the far corner's impact leaves it `fraction` of the
    energy problem.tip_on_barrier says it needs to tip on over that corner: below it the
    block rocks back onto edge 1, above it it tips on onto edge 2.  With the arm tilted the
    barrier is not m g_n (r_w - h) (the normal component alone: 1.57 and 0.56 times that at
    +-0.15 rad); the simulator agrees with the barrier of the whole effective gravity."""
    obj = box(0.038, 0.025)
    k = 1
    lo, _ = C.roll_bounds(obj, k)
    R = rot(ARM.surface("top").angle + lo)
    r_v, r_w = R @ obj.vertex(k), R @ obj.vertex(k + 1)
    m, I = obj.mass, obj.inertia
    up = (GRAVITY * math.sin(tilt), GRAVITY * math.cos(tilt))  # link axes, still arm
    E = float(tip_on_barrier(m, up, r_w, -1.0))
    w_plus = -math.sqrt(2 * fraction * E / (I + m * r_w @ r_w))
    dpsi0 = w_plus / landing_spin(m, I, r_v, r_w, 1.0)
    sim = ObjectSimulator(ARM, obj, 5.0, Contact("top", 0.6, vertex=k, psi=lo - 1e-7 * dpsi0),
                          tilt, 0.0, dpsi0=dpsi0)
    while sim.t < 0.8 - 1e-9:
        sim.step(1e-3, tilt, 0.0, 0.0)
    tipped = any("edge 2 landed" in e.why for e in sim.events)
    assert tipped == (fraction > 1)
    assert sim.state()["mode"] == "grasp" and sim.state()["edge"] == (2 if tipped else 1)


# --------------------------------------------------------------------------- one algorithm
def test_roll_mode_forces_match_roll_module():
    """The simulator's roll dynamics are the pin joint of roll.roll_dynamics."""
    obj = box(0.03, 0.05)
    rng = np.random.default_rng(3)
    sim = ObjectSimulator(ARM, obj, 1.0, Contact("top", 0.5, vertex=1, psi=-0.4), 0.0, 0.0)
    c = sim._c
    geom = RollGeometry.make(obj, ARM.surface("top"), 1, 0.5)
    for _ in range(20):
        th, dth, ddth, psi, dpsi = rng.normal(size=5) * [1.0, 3.0, 20.0, 0.4, 5.0]
        d = sim._dyn("roll", c, th, dth, ddth, 0.5, 0.0, psi, dpsi)
        ref = roll_dynamics(geom, np.array([th]), np.array([dth]), np.array([ddth]),
                            np.array([psi]), np.array([dpsi]))
        assert d.ddpsi == pytest.approx(float(ref["ddpsi"][0]), rel=1e-10, abs=1e-10)
        assert [d.Ft, d.Fn] == pytest.approx(ref["F_S"][0].tolist(), rel=1e-10, abs=1e-12)


def test_grasp_margins_and_load_torque_match_contact_and_motor_modules():
    obj = box(0.038, 0.025)
    contact = on_top(obj, 0.4)
    sim = ObjectSimulator(ARM, obj, 0.7, contact, 0.0, 0.0)
    c = sim._c
    for th, dth, ddth in [(0.0, 0.0, 0.0), (0.3, 2.0, -15.0), (-1.0, -3.0, 40.0)]:
        d = sim._dyn("grasp", c, th, dth, ddth, c.s, 0.0, c.psi, 0.0)
        f1, f2, _, _ = sim._endpoints(c, d)
        ref, F_S = grasp_margins_at(obj, contact, 0.7, th, dth, ddth)
        assert [f1, f2, 0.7 * d.Fn - d.Ft, 0.7 * d.Fn + d.Ft] == pytest.approx(
            ref.tolist(), abs=1e-12)
        sim._arm = (th, dth, ddth)
        st = sim.state()
        F_W = rot(th) @ (F_S[0] * np.array([1.0, 0.0]) + F_S[1] * np.array([0.0, 1.0]))
        ref_tau = object_torque([st["x"], st["y"]], F_W, obj.inertia * ddth)
        assert sim._torque() == pytest.approx(float(ref_tau), abs=1e-12)


# --------------------------------------------------------------------------- replay
def swing_plan(obj, contact, A=2.0, T=0.5, hold=0.5):
    """A hand-built plan: accelerate at A for T, decelerate at -A for T, hold; the object in a
    dynamic grasp throughout, so the goal pose is the contact's pose at theta = A T^2."""
    t = np.arange(0.0, 2 * T + hold + 1e-9, 0.002)
    th = np.where(t < T, 0.5 * A * t * t,
                  np.where(t < 2 * T, A * T * T / 2 + A * T * (t - T) - 0.5 * A * (t - T) ** 2,
                           A * T * T))
    dth = np.where(t < T, A * t, np.where(t < 2 * T, A * T - A * (t - T), 0.0))
    ddth = np.where(t < T, A, np.where(t < 2 * T, -A, 0.0))
    arm = ArmTrajectory(t, th, dth, ddth, np.zeros_like(t), ["g1"] * len(t))
    g = C.edge_contact(obj, ARM.surface(contact.surface), contact.edge, contact.s)
    pose = rot(A * T * T) @ g["c_L"]
    return Plan("swing", True, "hand-built", mu=0.3, arm=arm,
                phases=[{"name": "g1", "mode": "grasp", "start": 0.0, "end": 2 * T},
                        {"name": "hold", "mode": "rest", "start": 2 * T, "end": 2 * T + hold}],
                goal={"pose": [float(pose[0]), float(pose[1]), float(A * T * T + g["phi_L"])]})


def swing_library(obj, contact):
    task = Task("swing", obj.name, "g", 7, 20, 0.0, 0.0, contact)
    return Library(arm=ARM, objects={obj.name: obj}, tasks={"swing": task}, world=World(1.6))


def test_replay_of_a_constant_acceleration_swing():
    """With enough friction the block rides the swing (0 -> 0.5 rad) and ends on the goal;
    with mu_true = 0.2 < tan(0.5) it slips at tan(theta) ~ mu and misses it."""
    obj = box(0.038, 0.025, name="block")
    contact = on_top(obj, 0.3)
    plan = swing_plan(obj, contact)
    lib = swing_library(obj, contact)
    ok = replay_plan(plan, lib, 1.6)
    assert ok.reached and ok.failure is None and ok.ok
    assert ok.position_error < 1e-9 and ok.angle_error < 1e-9
    assert ok.events == [] and ok.sim.mode[-1] == "grasp"

    bad = replay_plan(plan, lib, 0.2, settle=0.3)
    assert not bad.reached
    assert bad.failure is bad.events[0] and bad.failure.to_mode == "slip"
    assert "first unplanned event" in bad.message
    # the file round trip gives the same replay
    again = replay_plan(Plan.from_dict(json.loads(json.dumps(plan.to_dict()))), lib, 1.6)
    assert again.reached


def test_replay_flags_unplanned_flight_and_missed_catch():
    """A plan that only carries (phases 'g') but brakes hard enough to throw the block: the
    release is an unplanned flight and the object never comes back (missed catch)."""
    obj = box(0.038, 0.025, name="block")
    contact = on_top(obj, 0.45)
    plan = swing_plan(obj, contact, A=40.0, T=0.1, hold=0.3)
    res = replay_plan(plan, swing_library(obj, contact), 1.6, settle=0.2)
    assert not res.reached
    assert (res.failure.from_mode, res.failure.to_mode) == ("grasp", "flight")
    assert res.failure.t == pytest.approx(0.1, abs=1e-9)  # the braking instant


def _ev(t, a, b):
    return Event(t, a, b, f"{a} to {b}")


@pytest.mark.parametrize("planned, events, final, expected", [
    (["grasp"], [], "grasp", None),
    (["grasp", "flight"], [_ev(1, "grasp", "flight"), _ev(2, "flight", "roll"),
                           _ev(2, "roll", "grasp")], "grasp", None),  # a caught throw
    (["grasp", "roll", "grasp"], [_ev(1, "grasp", "roll"), _ev(2, "roll", "grasp")],
     "grasp", None),
    (["roll", "grasp"], [_ev(1, "roll", "grasp"), _ev(1.1, "grasp", "roll"),
                         _ev(1.2, "roll", "roll"), _ev(1.3, "roll", "grasp")],
     "grasp", None),  # rocks after the snatch lands, and settles
    ([("grasp", 0.0), ("roll", 1.0), ("grasp", 2.0), ("roll", 3.0)],
     [_ev(1, "grasp", "roll"), _ev(2, "roll", "grasp"), _ev(2.1, "grasp", "roll"),
      _ev(2.2, "roll", "grasp"), _ev(3, "grasp", "roll")], "grasp", None),  # rocks, rolls
    ([("grasp", 0.0), ("roll", 1.0), ("grasp", 2.0)],
     [_ev(1, "grasp", "roll"), _ev(1.5, "roll", "grasp")], "grasp", None),  # lands early
    (["grasp", "roll", "grasp"], [_ev(1, "grasp", "roll"), _ev(2, "roll", "grasp"),
                                  _ev(3, "grasp", "roll-slip")], "roll-slip", 2),
    (["grasp", "roll", "grasp"], [_ev(1, "grasp", "roll"), _ev(2, "roll", "roll"),
                                  _ev(2.1, "roll", "grasp")], "grasp", None),  # lands rocking
    (["grasp"], [_ev(1, "grasp", "slip")], "slip", 0),
    (["grasp"], [_ev(1, "grasp", "roll")], "roll", 0),  # unexpected roll
    (["grasp", "roll", "grasp"], [_ev(1, "grasp", "roll"), _ev(2, "roll", "flight")],
     "flight", 1),  # unexpected flight
    (["grasp", "flight"], [_ev(1, "grasp", "flight"), _ev(2, "flight", "landed")],
     "landed", 1),  # landed on the floor
    (["grasp", "flight"], [_ev(1, "grasp", "flight")], "flight", "missed catch"),
    ([("grasp", 0.0), ("flight", 1.0), ("grasp", 2.0)],
     [_ev(1, "grasp", "flight"), _ev(1.9, "flight", "roll"), _ev(1.9, "roll", "flight"),
      _ev(1.9002, "flight", "grasp")], "grasp", None),  # a flat catch: corner, hop, flat
    ([("grasp", 0.0), ("flight", 1.0), ("grasp", 2.0)],
     [_ev(1, "grasp", "flight"), _ev(1.9, "flight", "roll"), _ev(1.9, "roll", "flight"),
      _ev(1.95, "flight", "grasp")], "grasp", 2),  # bounced off for 50 ms: not a hop
])
def test_replay_names_the_first_unplanned_event(planned, events, final, expected):
    from dynmanip_core.simulator import _first_unplanned

    class Sim:
        mode = [final]
        t = np.array([3.0])
    got = _first_unplanned(events, planned, Sim)
    if expected is None:
        assert got is None
    elif isinstance(expected, int):
        assert got is events[expected]
    else:
        assert got.why.startswith(expected) and got.t == 3.0


@pytest.mark.parametrize("plan_change, message", [
    ({"arm": None}, "has no arm trajectory"),
    ({"goal": {}}, "goal has no 'pose'"),
    ({"task": "nope"}, "neither a task nor a sequence"),
])
def test_replay_refuses_bad_plans(plan_change, message):
    obj = box(0.038, 0.025, name="block")
    contact = on_top(obj, 0.3)
    plan = swing_plan(obj, contact)
    for k, v in plan_change.items():
        setattr(plan, k, v)
    with pytest.raises(ValueError, match=message):
        replay_plan(plan, swing_library(obj, contact), 1.0)


# --------------------------------------------------------------------------- API
def test_api_records_and_state():
    obj = box(0.038, 0.025)
    sim = ObjectSimulator(ARM, obj, 1.0, on_top(obj, 0.2), 0.0, 0.0, t0=1.5)
    assert (sim.mode, sim.surface, sim.t) == ("grasp", "top", 1.5)
    st = sim.state()
    for key in ("x", "y", "phi", "dx", "dy", "dphi", "mode", "surface", "edge", "vertex", "s",
                "psi", "t"):
        assert key in st
    assert st["edge"] == 0 and st["vertex"] is None
    assert sim.step(1e-3, 0.0, 0.0, 0.0) == [] and sim.t == pytest.approx(1.501)
    assert sim.contact() == Contact("top", on_top(obj, 0.2).s, edge=0)
    assert set(MODES) == {"grasp", "slip", "roll", "roll-slip", "flight", "landed"}
    ev = Event(0.1, "grasp", "slip", "why")
    assert str(ev).startswith("t=0.100000 s  grasp -> slip")
    res = simulate(ARM, obj, 1.0, on_top(obj, 0.2), lambda t: (0.0, 0.0, 0.0), 0.01)
    assert isinstance(res, SimResult) and len(res.t) == len(res.mode) == 11
    traj = res.to_object_trajectory()
    assert np.allclose(traj.final_pose, res.final_pose)
    assert res.mode_intervals() == [("grasp", 0.0, pytest.approx(0.01))]
    # an ArmTrajectory drives it too
    arm_traj = ArmTrajectory([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0],
                             ["g1", "g1"])
    assert simulate(ARM, obj, 1.0, on_top(obj, 0.2), arm_traj, 0.05).events == []


@pytest.mark.parametrize("kwargs, message", [
    ({"mu_true": 0.0}, "mu_true must be a positive"),
    ({"contact": Contact("nope", 0.1, edge=0)}, "has no surface 'nope'"),
    ({"contact": Contact("top", 0.1, edge=7)}, "contact.edge 7 out of range"),
    ({"contact": Contact("top", 5.0, edge=0)}, "off surface 'top'"),
    ({"contact": Contact("top", 0.1, vertex=9, psi=0.0)}, "contact.vertex 9 out of range"),
    ({"contact": Contact("top", 0.1, vertex=0, psi=3.0)}, "outside the roll bounds"),
    ({"contact": "top"}, "contact must be a model.Contact"),
    ({"max_substep": 0.0}, "max_substep must be a positive"),
    ({"bogus": 1}, "unknown simulator option"),
    ({"theta0": float("nan")}, "theta0 must be finite"),
])
def test_simulator_refuses_bad_input(kwargs, message):
    obj = box(0.038, 0.025)
    args = {"arm": ARM, "obj": obj, "mu_true": 1.0, "contact": on_top(obj, 0.2),
            "theta0": 0.0, "dtheta0": 0.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        ObjectSimulator(**args)


def test_step_and_simulate_refuse_bad_input():
    obj = box(0.038, 0.025)
    sim = ObjectSimulator(ARM, obj, 1.0, on_top(obj, 0.2), 0.0, 0.0)
    with pytest.raises(ValueError, match="dt must be a positive"):
        sim.step(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="arm state must be finite"):
        sim.step(1e-3, float("inf"), 0.0, 0.0)
    with pytest.raises(ValueError, match="motion must be a callable"):
        simulate(ARM, obj, 1.0, on_top(obj, 0.2), 3.0, 0.1)
    with pytest.raises(ValueError, match="t_end"):
        simulate(ARM, obj, 1.0, on_top(obj, 0.2), lambda t: (0, 0, 0), 0.0)
    assert set(SIM_DEFAULTS) >= {"max_substep", "event_tol", "parallel_tol", "rest_speed"}


# --------------------------------------------------------------------------- plot and CLI
def test_plot_simulation_writes_png(tmp_path):
    from dynmanip_core.plotting import plot_simulation
    obj = box(0.04, 0.01)
    res = simulate(ARM, obj, 0.3, on_top(obj, 0.3), ramp(0.25, 0.1), 0.8)
    assert res.events  # slips: a band and an event line to draw
    path = plot_simulation(res, tmp_path / "sim.png", arm_motion=ramp(0.25, 0.1), title="t")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10000


def test_cli_swing_and_errors(capsys):
    from dynmanip_ros.cli import load_subcommands, main
    assert main(["simulate", "--swing", "2", "--duration", "0.2", "--mu-true", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "events: none" in out and "final state" in out and "mode grasp" in out
    assert main(["simulate", "--object", "no_such_object"]) == 2
    assert "unknown object 'no_such_object'" in capsys.readouterr().err
    assert main(["simulate", "/no/such/plan.json"]) == 2
    assert "not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--mu-true", "-1"])
    assert exc.value.code == 2
    mods = load_subcommands(["dynmanip_core.cli_simulate", "dynmanip_core.no_such_cli"])
    assert [m.__name__ for m in mods] == ["dynmanip_core.cli_simulate"]


def test_cli_replays_a_plan_file(tmp_path, capsys):
    """`dynmanip simulate PLAN` with the package's config: a plan built by hand for the
    config's carry task (phases 'g'): the object rides from rest at the task's initial angle
    through +0.3 rad to rest."""
    from dynmanip_core.config import load_library
    from dynmanip_ros.cli import main
    lib = load_library()
    carries = [t for t in lib.tasks.values() if t.phases == "g" and t.contact.kind == "line"]
    if not carries:
        pytest.skip("config/tasks.yaml has no carry (phases 'g') task")
    task = carries[0]
    obj = lib.objects[task.object]
    surf = lib.arm.surface(task.contact.surface)
    # smooth rest-to-rest: theta = 0.3 (3 u^2 - 2 u^3), u = t / T
    T = 1.0
    t = np.arange(0.0, T + 0.5 + 1e-9, 0.002)
    u = np.clip(t / T, 0, 1)
    th0 = task.initial_theta
    th = th0 + 0.3 * (3 * u ** 2 - 2 * u ** 3)
    dth = np.where(t < T, 0.3 * (6 * u - 6 * u ** 2) / T, 0.0)
    ddth = np.where(t < T, 0.3 * (6 - 12 * u) / T ** 2, 0.0)
    g = C.edge_contact(obj, surf, task.contact.edge, task.contact.s)
    pose = rot(th0 + 0.3) @ g["c_L"]
    plan = Plan(task.name, True, "hand-built", mu=0.31,
                arm=ArmTrajectory(t, th, dth, ddth, np.zeros_like(t), ["g1"] * len(t)),
                phases=[{"name": "g1", "mode": "grasp", "start": 0.0, "end": T}],
                goal={"pose": [float(pose[0]), float(pose[1]),
                               th0 + 0.3 + float(g["phi_L"])]})
    path = plan.save(tmp_path / "carry.json")
    png = tmp_path / "carry.png"
    assert main(["simulate", str(path), "--plot", str(png), "--settle", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "reached the goal" in out and png.exists()
    assert main(["simulate", str(path), "--mu-true", "0.1", "--settle", "0.2"]) == 1
    assert "missed the goal" in capsys.readouterr().out
    assert main(["simulate", str(path), "--swing", "3"]) == 2
