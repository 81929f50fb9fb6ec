"""dynmanip_core.execution: setpoint buffer, safe stops, plan checks and the servo loop,
against answers derived by hand (no ROS graph)."""
import math

import numpy as np
import pytest

from dynmanip_core.config import load_library
from dynmanip_core.execution import (CommandSchedule, SettleDetector, Setpoint,
                                     SetpointBuffer, TrackingStats, brake_profile,
                                     check_limits, check_start, object_load, pose_error,
                                     servo_torque)
from dynmanip_core.motor import MotorState, inverse_dynamics
from dynmanip_core.plan import ArmTrajectory


@pytest.fixture(scope="module")
def arm():
    return load_library().arm


def traj_from(f, T, dt=1e-3):
    """ArmTrajectory of theta = f(t) given as (theta, dtheta, ddtheta) callables."""
    t = np.arange(0.0, T + dt / 2, dt)
    th, dth, ddth = f(t)
    return ArmTrajectory(t=t, theta=th, dtheta=dth, ddtheta=ddth, effort=np.zeros_like(t),
                         phase=["g1"] * len(t))


def cubic(t):
    return 0.3 * t ** 3 - 0.2 * t, 0.9 * t ** 2 - 0.2, 1.8 * t


# ---------------------------------------------------------------------------- buffer
def test_buffer_interpolates_a_cubic_exactly():
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    for t in np.arange(0.0, 1.0001, 0.002):
        th, dth, ddth = cubic(t)
        buf.push(Setpoint(t, th, dth, ddth, 2.0 * t))
    for t in (0.0011, 0.3333, 0.5, 0.9999):
        th, dth, ddth, eff, dry = buf.sample(t)
        assert th == pytest.approx(cubic(t)[0], abs=1e-12)  # Hermite is exact on cubics
        assert dth == pytest.approx(cubic(t)[1], abs=1e-5)
        assert eff == pytest.approx(2.0 * t, abs=1e-12)
        assert dry == 0.0


def test_buffer_holds_before_the_first_setpoint_and_reports_dry_time():
    buf = SetpointBuffer(Setpoint(0.0, 0.25, 0.0, 0.0, 1.5))
    assert buf.sample(5.0)[:4] == (0.25, 0.0, 0.0, 1.5)
    buf.push(Setpoint(1.0, 0.5, 2.0, 0.0, 0.0))
    assert buf.sample(0.5)[0] == 0.25  # still the hold before the stream starts
    th, dth, _, _, dry = buf.sample(1.01)  # past the newest: extended at its speed
    assert th == pytest.approx(0.52)
    assert dth == 2.0
    assert dry == pytest.approx(0.01)


def test_buffer_names_the_steps_a_stream_samples_on_both_sides():
    """A stream sends a step (a brake) as two setpoints 1 us apart; the driver splits its
    servo step at the second, from which the new command holds."""
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    for t in (0.000, 0.002, 0.0034, 0.003401, 0.004, 0.006, 0.006001):
        a = 5.0 if t < 0.0034005 else -60.0
        buf.push(Setpoint(t, 0.0, 0.0, a, a))
    assert buf.steps_between(0.002, 0.004) == [0.003401]
    assert buf.steps_between(0.003401, 0.004) == []  # open at the left: already in effect
    assert buf.steps_between(0.0, 0.0034) == []  # only its first side lies inside
    assert buf.steps_between(0.0, 0.01) == [0.003401, 0.006001]
    before, after = buf.sample(0.003400), buf.sample(0.003401)
    assert (before[2], after[2]) == (5.0, -60.0)  # each side holds its own command


def test_a_setpoint_at_rest_is_held_without_drift():
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    buf.push(Setpoint(1.0, 0.7, 1e-4, 0.0, 0.3))
    th, dth, _, eff, dry = buf.sample(100.0)
    assert (th, dth, eff) == (0.7, 0.0, 0.3)
    assert dry == pytest.approx(99.0)


def test_an_earlier_stamp_supersedes_the_rest_of_the_buffer():
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    for k in range(10):
        buf.push(Setpoint(0.1 * k, float(k), 0.0, 0.0, 0.0))
    assert buf.push(Setpoint(0.45, -1.0, 0.0, 0.0, 0.0)) == 5  # 0.5 .. 0.9 dropped
    assert len(buf) == 6
    assert buf.newest.theta == -1.0


# ---------------------------------------------------------------------------- safe stop
@pytest.mark.parametrize("dtheta0, tau_obj", [(8.0, 0.0), (-5.0, 12.0), (0.3, -3.0)])
def test_brake_profile_stops_within_the_torque_budget(arm, dtheta0, tau_obj):
    f = 0.8
    b = brake_profile(arm, 1.0, dtheta0, tau_obj, fraction=f, dt=1e-3)
    a_b = (f * arm.motor.peak_torque - abs(tau_obj)) / arm.inertia
    assert b.duration == pytest.approx(abs(dtheta0) / a_b, abs=1e-9)
    assert b.dtheta[-1] == 0.0 and b.ddtheta[-1] == 0.0
    assert np.all(np.sign(b.dtheta[:-1]) * np.sign(dtheta0) >= 0)  # never reverses
    assert b.theta[-1] == pytest.approx(1.0 + dtheta0 * abs(dtheta0) / (2 * a_b))
    assert np.max(np.abs(b.effort)) <= f * arm.motor.peak_torque + 1e-9
    assert b.phase[-1] == "hold"


def test_brake_from_rest_is_a_hold(arm):
    b = brake_profile(arm, 0.4, 0.0)
    assert np.all(b.theta == 0.4) and np.all(b.dtheta == 0.0)


def test_object_load_inverts_inverse_dynamics(arm):
    eff = inverse_dynamics(arm, 1.5, -20.0, 3.25)
    assert object_load(arm, 1.5, -20.0, eff) == pytest.approx(3.25)


# ---------------------------------------------------------------------------- checks
def test_check_limits_names_each_broken_limit(arm):
    ok = traj_from(cubic, 1.0)
    assert check_limits(arm, ok) == []
    fast = traj_from(lambda t: (12.0 * t, np.full_like(t, 12.0), 0 * t), 0.2)
    strong = ArmTrajectory(t=ok.t, theta=ok.theta, dtheta=ok.dtheta, ddtheta=ok.ddtheta,
                           effort=np.full_like(ok.t, 200.0), phase=ok.phase)
    far = traj_from(lambda t: (4.0 + 0 * t, 0 * t, 0 * t), 0.1)
    jerky = ArmTrajectory(t=ok.t, theta=ok.theta, dtheta=ok.dtheta,
                          ddtheta=np.where(ok.t > 0.5, 1e6, ok.ddtheta), effort=ok.effort,
                          phase=ok.phase)  # its brake would ask for 1e6 x the arm's inertia
    cases = [(fast, "exceeds the motor limit 10.0 rad/s"),
             (strong, "exceeds the peak torque 150.0 N m"),
             (far, "leaves the joint limits"),
             (jerky, f"exceeds what the peak torque gives the arm, "
                     f"{arm.motor.peak_torque / arm.inertia:.1f} rad/s^2")]
    for traj, message in cases:
        problems = check_limits(arm, traj)
        assert len(problems) == 1 and message in problems[0], problems


@pytest.mark.parametrize("theta, dtheta, message", [
    (0.0, -0.2, None),
    (0.004, -0.19, None),
    (0.05, -0.2, "plan starts at theta=0.0000 rad but the arm is at 0.0500 rad"),
    (0.0, 0.5, "plan starts at dtheta=-0.2000 rad/s but the arm moves at 0.5000 rad/s"),
])
def test_check_start(theta, dtheta, message):
    traj = traj_from(cubic, 1.0)  # starts at theta 0, dtheta -0.2
    got = check_start(traj, theta, dtheta, 0.005, 0.02)
    if message is None:
        assert got is None
    else:
        assert got.startswith(message)


# ---------------------------------------------------------------------------- schedule
def test_schedule_streams_on_its_grid_and_ends_on_the_last_sample():
    traj = traj_from(cubic, 1.001)
    sch = CommandSchedule(10.0, traj)
    pts = sch.setpoints(9.0, 20.0, 0.002)
    t = np.array([p.t for p in pts])
    assert t[0] == pytest.approx(10.0) and t[-1] == pytest.approx(11.001)
    assert np.allclose(np.diff(t[:-1]), 0.002)
    # streamed in pieces, the same setpoints come out
    pieces = []
    t_from = 9.0
    for t_to in np.arange(10.0, 11.2, 0.0137):
        got = sch.setpoints(t_from, t_to, 0.002)
        if got:
            pieces += got
            t_from = got[-1].t + 1e-6
    assert [p.t for p in pieces] == pytest.approx(list(t))


def test_take_over_continues_from_the_commanded_state(arm):
    traj = traj_from(cubic, 2.0)
    sch = CommandSchedule(0.0, traj)
    t_h = 1.2345
    th, dth, _, _ = sch.sample(t_h)
    brake = brake_profile(arm, th, dth)
    sch.take_over(t_h, brake, "brake")
    assert sch.sample(t_h)[0] == pytest.approx(th)
    assert sch.label_at(t_h - 1e-3) == "plan" and sch.label_at(t_h) == "brake"
    assert sch.end == pytest.approx(t_h + brake.duration)
    pts = sch.setpoints(t_h - 0.01, t_h + 0.01, 0.002)
    assert any(abs(p.t - t_h) < 1e-12 for p in pts)  # the take-over instant itself


# ---------------------------------------------------------------------------- the loop
def closed_loop(arm, true_motor, inertia, traj, feedforward, kp=2700.0, kd=72.0, dt=1e-3):
    """Stream traj through the buffer and servo it on a motor with ``true`` parameters;
    the tracking errors (rad) at each step."""
    sch = CommandSchedule(0.0, traj)
    buf = SetpointBuffer(Setpoint(0.0, float(traj.theta[0]), 0.0, 0.0, 0.0))
    for sp in sch.setpoints(0.0, traj.duration, 0.002, arm.motor.torque_lag):
        buf.push(sp)
    m = MotorState(true_motor, inertia, float(traj.theta[0]), 0.0)
    err = []
    t = 0.0
    while t < traj.duration:
        sp = buf.sample(t)
        m.step(servo_torque(sp, m.theta, m.dtheta, kp, kd, feedforward), dt)
        t += dt
        err.append(sch.sample(t)[0] - m.theta)
    return np.array(err)


def test_feedforward_cuts_tracking_error_tenfold_with_a_10_percent_model_error(arm):
    import dataclasses
    T = 1.0
    t = np.arange(0.0, T + 5e-4, 1e-3)
    s = t / T
    th = 1.2 * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    dth = 1.2 * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
    ddth = 1.2 * (60 * s - 180 * s ** 2 + 120 * s ** 3) / T ** 2
    traj = ArmTrajectory(t=t, theta=th, dtheta=dth, ddtheta=ddth,
                         effort=inverse_dynamics(arm, dth, ddth), phase=["g1"] * len(t))
    true = dataclasses.replace(arm.motor, viscous=arm.motor.viscous * 1.1,
                               coulomb=arm.motor.coulomb * 1.1,
                               torque_lag=arm.motor.torque_lag * 1.1)
    e_ff = closed_loop(arm, true, arm.inertia * 1.1, traj, True)
    e_pd = closed_loop(arm, true, arm.inertia * 1.1, traj, False)
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    assert rms(e_pd) > 10 * rms(e_ff)


# ---------------------------------------------------------------------------- judging
def test_pose_error_wraps_the_angle():
    d, a = pose_error([0.03, 0.04, 2 * math.pi + 0.01], [0.0, 0.0, -0.01])
    assert d == pytest.approx(0.05) and a == pytest.approx(0.02)


def test_settle_detector_needs_a_whole_window_at_rest():
    s = SettleDetector(window=0.3, speed_tol=0.01, rate_tol=0.05)
    assert not s.update(0.0, 0.0, 0.0, 0.0)
    assert not s.update(0.2, 0.0, 0.0, 0.0)
    assert not s.update(0.25, 0.02, 0.0, 0.0)  # moved: start again
    assert not s.update(0.5, 0.0, 0.0, 0.0)
    assert s.update(0.81, 0.0, 0.0, 0.01)


def test_tracking_stats():
    st = TrackingStats()
    for k, e in enumerate([0.1, -0.3, 0.2]):
        st.add(k, e)
    assert st.peak == 0.3 and st.peak_t == 1
    assert st.rms == pytest.approx(math.sqrt((0.01 + 0.09 + 0.04) / 3))


# ---------------------------------------------------------------------------- steps
def stepped(t_step=0.4005, T=0.8, dt=2e-3, gap=1e-6):
    """A motion whose acceleration steps from +2 to -5 rad/s^2 at t_step, sampled on a grid
    plus both sides of the step (as the planner writes a brake that releases an object);
    effort = 10 ddtheta."""
    t = np.union1d(np.arange(0.0, T + dt / 2, dt), [t_step, t_step + gap])
    a = np.where(t <= t_step, 2.0, -5.0)
    v = np.where(t <= t_step, 2.0 * t, 2.0 * t_step - 5.0 * (t - t_step))
    th = np.where(t <= t_step, t ** 2, t_step ** 2 + 2.0 * t_step * (t - t_step)
                  - 2.5 * (t - t_step) ** 2)
    return ArmTrajectory(t=t, theta=th, dtheta=v, ddtheta=a, effort=10.0 * a,
                         phase=["g1"] * len(t))


def test_trajectory_steps_are_the_close_sample_pairs():
    assert stepped().steps == pytest.approx([0.4005])
    assert len(traj_from(cubic, 1.0).steps) == 0


@pytest.mark.parametrize("lag", [0.0, 0.001, 0.004])
def test_setpoints_keep_a_step_and_do_not_look_ahead_across_it(lag):
    """Both sides of the step are setpoints, so the drive's linear interpolation keeps it a
    step; the feed-forward is sampled lag ahead everywhere except across the step, which is
    commanded at its own time (before it: the effort before the step)."""
    traj = stepped()
    sch = CommandSchedule(10.0, traj)
    sps = sch.setpoints(10.0, 10.8, 0.002, lag)
    times = np.array([sp.t for sp in sps])
    assert np.any(np.abs(times - 10.4005) < 1e-12)
    assert np.any(np.abs(times - 10.400501) < 1e-12)
    assert np.all(np.diff(times) > 0)
    for sp in sps:
        u = sp.t - 10.0
        before = u <= 0.4005
        assert sp.ddtheta == pytest.approx(2.0 if before else -5.0)
        if lag == 0.0 or u + lag <= 0.4005:
            expected = 20.0 if before else -50.0
        elif before:  # within a lag of the step: the effort before it, not after
            expected = 20.0
        else:
            expected = -50.0
        assert sp.effort == pytest.approx(expected), (sp.t, lag)
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    for sp in sps:
        buf.push(sp)
    assert buf.sample(10.4004)[3] == pytest.approx(20.0)
    assert buf.sample(10.4006)[3] == pytest.approx(-50.0)  # a step, not a 2 ms ramp


def test_a_thrown_plan_brakes_with_a_step_at_the_release():
    """The planner writes the brake after a release, its switch and its end as steps."""
    from dynmanip_core.planner import BREAK_DT, plan
    lib = load_library()
    p = plan(lib, "throw")
    assert p.success, p.message
    release = next(ph["end"] for ph in p.phases if ph["mode"] == "grasp")
    steps = p.arm.steps
    assert len(steps) >= 2 and steps[0] == pytest.approx(release, abs=1e-12)
    A = 0.8 * lib.arm.motor.peak_torque / lib.arm.inertia
    k = int(np.searchsorted(p.arm.t, steps[0]))
    assert p.arm.t[k + 1] - p.arm.t[k] == pytest.approx(BREAK_DT)
    assert abs(p.arm.ddtheta[k + 1]) == pytest.approx(A)  # the brake, from the release on
    assert abs(p.arm.ddtheta[k] - p.arm.ddtheta[k + 1]) > 0.5 * A
