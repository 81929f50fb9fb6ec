"""The simulated NSK driver alone, driven through its ROS interfaces: reset, hold, stream
stop (safe brake and fault report), malformed setpoints (refused, counted, never applied)."""
import time

import numpy as np
import pytest

from dynmanip_core.execution import CommandSchedule
from dynmanip_core.plan import ArmTrajectory
from dynmanip_core.simulator import Event
from dynmanip_ros import conversions as cv
from dynmanip_ros.bringup import Bringup
from ros_support import Client
from test_ros_conversions import MALFORMED, command

pytestmark = pytest.mark.timeout(120)
DRIVER = "dynmanip/nsk_driver"


@pytest.fixture(scope="module")
def suite():
    with Bringup(nodes=("nsk_driver",)) as s:
        client = Client(s)
        assert client.wait_for(lambda: client.joint_states, 10.0), "no /joint_states"
        yield s, client


def stream(client, traj, t0_from_now=0.15, rate=500.0):
    """Send a whole trajectory as stamped setpoints at once (stamped from now + t0)."""
    t0 = client.node.get_clock().now().nanoseconds * 1e-9 + t0_from_now
    sch = CommandSchedule(0.0, traj)
    for sp in sch.setpoints(0.0, traj.duration, 1.0 / rate):
        msg = cv.setpoint_to_msg(sp, "arm_joint", int(t0 * 1e9))
        client.command(msg)
    return int(t0 * 1e9)


def swing(theta0, accel, T, dt=1e-3):
    """Constant-acceleration swing from rest: still moving at its end."""
    t = np.arange(0.0, T + dt / 2, dt)
    return ArmTrajectory(t=t, theta=theta0 + 0.5 * accel * t ** 2, dtheta=accel * t,
                         ddtheta=np.full_like(t, accel), effort=np.zeros_like(t),
                         phase=["g1"] * len(t))


def diag_count(client, key):
    d = client.wait_diag(DRIVER, lambda d: key in d[3], 5.0)
    return d[3][key] if d else None


def test_reset_places_arm_and_object_at_the_task_start(suite, library):
    s, client = suite
    for name in ("carry", "throw"):
        task = library.tasks[name]
        ok, msg = client.call(f"/nsk_driver/reset/{name}")
        assert ok, msg
        assert msg["theta"] == pytest.approx(task.initial_theta)
        t_reset = msg["stamp"]
        state = client.wait_for(lambda: next((js for js in client.joint_states
                                              if js[0] > t_reset + 50_000_000), None), 5.0)
        assert state[1] == pytest.approx(task.initial_theta, abs=1e-3)
        odom = client.wait_for(lambda: next((o for o in client.odom
                                             if o[0] > t_reset + 50_000_000), None), 5.0)
        assert odom[1]["x"] == pytest.approx(msg["object_state"]["x"], abs=1e-6)
        assert odom[1]["y"] == pytest.approx(msg["object_state"]["y"], abs=1e-6)


def test_the_arm_holds_still_without_commands(suite, library):
    s, client = suite
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok
    time.sleep(1.0)
    states = client.states_since(msg["stamp"] + 100_000_000)
    assert len(states) > 50
    theta = np.array([st[1] for st in states])
    assert np.max(np.abs(theta - library.tasks["carry"].initial_theta)) < 1e-4
    assert np.max(np.abs([st[2] for st in states])) < 1e-3


def test_stream_stop_mid_motion_brakes_to_rest_within_the_torque_limit(suite, library):
    s, client = suite
    arm = library.arm
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok, msg
    faults0 = diag_count(client, "faults")
    accel, T = 12.0, 0.35  # ends at 4.2 rad/s: the stream stops mid-motion
    t0 = stream(client, swing(0.0, accel, T))
    # while the stream runs the drive refuses a reset (a bad request) and keeps going
    time.sleep(0.2)
    ok, busy = client.call("/nsk_driver/reset/carry")
    assert not ok and "busy" in busy["error"]
    fault = client.wait_diag(DRIVER, lambda d: d[3].get("faults", 0) > faults0, 5.0)
    assert fault is not None, "no fault reported on /diagnostics"
    assert fault[1] == "error" and "command stream stopped" in fault[2]
    time.sleep(0.5)
    states = client.states_since(t0)
    v = np.array([st[2] for st in states])
    effort = np.array([st[3] for st in states])
    assert v.max() > 0.8 * accel * T  # it was moving fast when the stream stopped
    assert np.max(np.abs(effort)) <= arm.motor.peak_torque * (1 + 1e-9)
    # braking at 80 % of the peak torque takes v / (0.8 tau_max / J); allow 0.1 s more for
    # the torque lag and the servo settling onto the rest angle
    t_brake = v.max() / (0.8 * arm.motor.peak_torque / arm.inertia)
    k_peak = int(np.argmax(v))
    t_stop = next(st[0] for st in states[k_peak:] if abs(st[2]) < 0.01)
    assert (t_stop - states[k_peak][0]) * 1e-9 < t_brake + 0.1
    rest = states[-50:]
    assert max(abs(st[2]) for st in rest) < 1e-3  # and it holds at rest
    assert max(st[1] for st in rest) - min(st[1] for st in rest) < 1e-4


def test_malformed_setpoints_are_refused_counted_and_never_applied(suite, library):
    s, client = suite
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok
    rejected0 = diag_count(client, "setpoints_rejected")
    future = client.node.get_clock().now() + rclpy_duration(0.2)
    bad = []
    for kw, _ in MALFORMED:
        m = command(**kw)
        if not kw.get("zero_stamp"):
            m.header.stamp = future.to_msg()
        bad.append(m)
    far = command(positions=[4.0])  # outside the joint limits
    far.header.stamp = future.to_msg()
    late = command(positions=[0.2])  # stamped a minute ago
    late.header.stamp = (client.node.get_clock().now() - rclpy_duration(60.0)).to_msg()
    bad += [far, late]
    # finite but beyond the motor: 1.5 x its 10 rad/s, 150 N m, and the arm's 200 rad/s^2
    for kw in (dict(velocities=[15.5]), dict(effort=[-1.7e308]), dict(accelerations=[1e9])):
        m = command(**kw)
        m.header.stamp = future.to_msg()
        bad.append(m)
    before_reset = command(positions=[0.2])  # a setpoint of a stream before the reset
    before_reset.header.stamp = cv.to_stamp(-0.05, msg["stamp"])
    bad.append(before_reset)
    for m in bad:
        client.command(m)
    d = client.wait_diag(DRIVER, lambda d: d[3].get("setpoints_rejected", 0)
                         >= rejected0 + len(bad), 5.0)
    assert d is not None, "not every malformed setpoint was counted"
    assert d[3]["setpoints_rejected"] == rejected0 + len(bad)
    assert d[3]["last_rejection"]
    time.sleep(0.4)
    theta = [st[1] for st in client.states_since(msg["stamp"] + 50_000_000)]
    assert max(abs(th - library.tasks["carry"].initial_theta) for th in theta) < 1e-4
    # still serving: a valid stream moves the arm, a reset answers
    target = 0.1
    traj = ArmTrajectory(t=[0.0, 0.3, 0.6], theta=[0.0, target / 2, target],
                         dtheta=[0.0, target / 0.3 * 0.75, 0.0], ddtheta=[0.0, 0.0, 0.0],
                         effort=[0.0, 0.0, 0.0], phase=["g1"] * 3)
    t0 = stream(client, traj)
    moved = client.wait_for(lambda: next((st for st in client.joint_states
                                          if st[0] > t0 + 700_000_000), None), 5.0)
    assert moved is not None and moved[1] == pytest.approx(target, abs=2e-3)
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok, msg


def test_setpoints_beyond_the_motor_and_before_a_reset_say_why(suite):
    s, client = suite
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok
    driver = s["nsk_driver"]
    ahead = client.node.get_clock().now() + rclpy_duration(0.2)
    cases = [(dict(velocities=[15.5]), "velocity 15.5 rad/s beyond 1.5 x the motor's 10 rad/s"),
             (dict(effort=[1e6]), "effort 1e+06 N m beyond 1.5 x the motor's 150 N m"),
             (dict(accelerations=[-1e9]), "acceleration -1e+09 rad/s^2 beyond 1.5 x")]
    for kw, reason in cases:
        m = command(**kw)
        m.header.stamp = ahead.to_msg()
        driver.command_callback(m)  # as the subscription would call it
        assert reason in driver.last_rejection, driver.last_rejection
    m = command(positions=[0.0])
    m.header.stamp = cv.to_stamp(-0.05, msg["stamp"])
    driver.command_callback(m)
    assert "s before the last reset" in driver.last_rejection, driver.last_rejection


def test_an_object_simulation_that_fails_stays_stopped_until_a_reset(suite, library):
    s, client = suite
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok
    driver = s["nsk_driver"]

    def fail(*args, **kwargs):
        raise ValueError("injected")
    traj = swing(0.0, 2.0, 0.3)
    stream(client, traj)
    assert client.wait_for(lambda: driver.sim_running, 5.0)
    sim = driver.sim
    sim.step = fail
    d = client.wait_diag(DRIVER, lambda d: "object simulation stopped" in
                         d[3].get("object_error", ""), 5.0)
    assert d is not None and d[1] == "error" and "injected" in d[3]["object_error"]
    time.sleep(0.3)
    assert driver.sim is sim and not driver.sim_running  # frozen, not started again
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok, msg
    assert driver.sim is not sim and not driver.sim_error


def rclpy_duration(seconds):
    from rclpy.duration import Duration
    return Duration(nanoseconds=int(seconds * 1e9))


def test_a_slip_within_one_servo_step_is_published(suite, library):
    # A slip that starts and ends inside one 1 ms step leaves the step's final mode as it
    # was; /object/contact carried only that mode, so the executor never heard of the slip
    s, client = suite
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok, msg
    driver = s["nsk_driver"]
    stream(client, swing(0.0, 2.0, 0.3))
    assert client.wait_for(lambda: driver.sim_running, 5.0)
    sim = driver.sim
    real_step = sim.step
    injected = []

    def grazing_slip(h, *args, **kwargs):
        events = real_step(h, *args, **kwargs)
        if injected or sim.mode != "grasp":
            return events
        t0 = sim.t - h
        slip = (Event(t0 + 0.3 * h, "grasp", "slip", "injected slip", sim.surface),
                Event(t0 + 0.6 * h, "slip", "grasp", "injected stick", sim.surface))
        injected.extend(slip)
        return list(events) + list(slip)
    with client.lock:
        n0 = len(client.contacts)
    sim.step = grazing_slip
    assert client.wait_for(lambda: injected, 5.0)

    def heard():  # wait_for holds client.lock
        return [c for c in client.contacts[n0:] if c.get("why") == "injected slip"]
    assert client.wait_for(heard, 5.0), "the slip inside one step was not published"
    (c,) = client.wait_for(heard)
    assert c["mode"] == "slip" and c["t"] == pytest.approx(injected[0].t)
    with client.lock:
        after = client.contacts[client.contacts.index(c) + 1:]
    assert after and after[0]["mode"] == "grasp"  # and the stick that ended it
    sim.step = real_step

