"""dynmanip_ros.conversions: messages <-> core records, round trips and refusals (no ROS
graph: messages are plain Python objects)."""
import math
import re

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dynmanip_core.execution import Setpoint
from dynmanip_core.plan import ArmTrajectory, ObjectTrajectory
from dynmanip_ros import conversions as cv

EPOCH = 1_700_000_000_123_456_789


def arm_traj(T=0.9, dt=1e-3):
    t = np.arange(0.0, T + dt / 2, dt)
    return ArmTrajectory(t=t, theta=np.sin(t), dtheta=np.cos(t), ddtheta=-np.sin(t),
                         effort=3.0 * t, phase=["g1"] * len(t))


def test_stamps_round_trip():
    for t in (0.0, 1e-9, 0.123456789, 12345.5):
        assert cv.from_stamp(cv.to_stamp(t, EPOCH), EPOCH) == pytest.approx(t, abs=1e-9)


def test_planned_trajectory_round_trip_at_the_executor_rate():
    arm = arm_traj(T=0.901)
    msg = cv.arm_to_joint_trajectory(arm, "arm_joint", 500.0, Time(sec=5), "world")
    assert msg.joint_names == ["arm_joint"]
    assert len(msg.points) == 452  # 0, 2 ms, ..., 900 ms and the end 901 ms
    back = cv.joint_trajectory_to_arm(msg, "arm_joint")
    assert back.t[-1] == pytest.approx(0.901)
    assert np.allclose(np.diff(back.t[:-1]), 0.002)
    th, dth, ddth, eff = arm.sample(back.t)
    assert np.allclose(back.theta, th) and np.allclose(back.effort, eff)


@pytest.mark.parametrize("change, message", [
    (lambda m: setattr(m, "joint_names", ["other"]), "joint_names ['other'] != ['arm_joint']"),
    (lambda m: setattr(m, "points", m.points[:1]), "need at least 2"),
    (lambda m: setattr(m.points[3], "effort", []), "point 3: effort has 0 values"),
    (lambda m: setattr(m.points[2], "positions", [float("nan")]), "positions holds non-finite"),
    (lambda m: setattr(m.points[5], "time_from_start", m.points[4].time_from_start),
     "must increase strictly"),
])
def test_malformed_planned_trajectories_are_refused(change, message):
    msg = cv.arm_to_joint_trajectory(arm_traj(), "arm_joint", 500.0, Time(sec=5), "world")
    change(msg)
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        cv.joint_trajectory_to_arm(msg, "arm_joint")


def test_setpoint_round_trip():
    sp = Setpoint(12.345678, 0.5, -1.25, 30.0, 7.5)
    back = cv.msg_to_setpoint(cv.setpoint_to_msg(sp, "arm_joint", EPOCH), "arm_joint", EPOCH)
    assert back.t == pytest.approx(sp.t, abs=1e-9)
    assert (back.theta, back.dtheta, back.ddtheta, back.effort) == (0.5, -1.25, 30.0, 7.5)


def command(**kw):
    msg = JointTrajectory()
    msg.header.stamp = Time(sec=1_700_000_001)
    msg.joint_names = kw.get("names", ["arm_joint"])
    p = JointTrajectoryPoint()
    p.positions = kw.get("positions", [0.1])
    p.velocities = kw.get("velocities", [0.0])
    p.accelerations = kw.get("accelerations", [0.0])
    p.effort = kw.get("effort", [0.0])
    if "tfs_nanosec" in kw:
        p.time_from_start.nanosec = kw["tfs_nanosec"]
    msg.points = [p] * kw.get("n_points", 1)
    if kw.get("zero_stamp"):
        msg.header.stamp = Time()
    return msg


MALFORMED = [
    (dict(positions=[float("nan")]), "positions[0] is nan (not finite)"),
    (dict(effort=[float("inf")]), "effort[0] is inf (not finite)"),
    (dict(names=["wrist"]), "joint_names ['wrist'] != ['arm_joint']"),
    (dict(names=[]), "joint_names [] != ['arm_joint']"),
    (dict(positions=[]), "positions has 0 values; need exactly 1"),
    (dict(velocities=[0.0, 1.0]), "velocities has 2 values; need exactly 1"),
    (dict(n_points=0), "0 points; a command carries exactly 1"),
    (dict(n_points=2), "2 points; a command carries exactly 1"),
    (dict(zero_stamp=True), "header.stamp is zero"),
    (dict(tfs_nanosec=3_000_000_000), "time_from_start.nanosec is 3000000000; it must be "
                                      "below 1e9"),
]


@pytest.mark.parametrize("kw, message", MALFORMED)
def test_malformed_setpoints_are_refused_with_the_reason(kw, message):
    with pytest.raises(ValueError) as err:
        cv.msg_to_setpoint(command(**kw), "arm_joint", EPOCH)
    assert message in str(err.value)


def test_a_stamp_whose_nanosec_is_a_second_or_more_is_refused():
    msg = command()
    msg.header.stamp.nanosec = 1_000_000_000
    with pytest.raises(ValueError, match="header.stamp.nanosec is 1000000000"):
        cv.msg_to_setpoint(msg, "arm_joint", EPOCH)


def test_a_refusal_quotes_a_long_input_cut_short():
    with pytest.raises(ValueError) as err:
        cv.msg_to_setpoint(command(names=["x" * 100_000]), "arm_joint", EPOCH)
    assert "joint_names ['xxxx" in str(err.value) and "(100004 characters)" in str(err.value)
    assert len(str(err.value)) < 200


@pytest.mark.parametrize("kw, message", [
    (dict(velocity=[]), "0 velocities for 1 names"),
    (dict(position=[float("nan")]), "position nan and velocity 0.0 must be finite"),
    (dict(name=["wrist"]), "joint 'arm_joint' not in JointState names ['wrist']")])
def test_a_malformed_joint_state_is_refused(kw, message):
    msg = cv.joint_state_msg("arm_joint", Time(sec=1), 0.1, 0.0, 0.0)
    for field, value in kw.items():
        setattr(msg, field, value)
    with pytest.raises(ValueError, match=re.escape(message)):
        cv.joint_state_values(msg, "arm_joint")


def test_a_plan_with_too_many_points_or_steps_is_refused(monkeypatch):
    t = np.arange(0.0, 0.1, 0.002)
    arm = ArmTrajectory(t=t, theta=t, dtheta=0 * t + 1, ddtheta=0 * t, effort=0 * t,
                        phase=["g1"] * len(t))
    msg = cv.arm_to_joint_trajectory(arm, "arm_joint", 500.0, Time(sec=1), "world")
    monkeypatch.setattr(cv, "MAX_PLAN_POINTS", 20)
    with pytest.raises(ValueError, match=r"trajectory has \d+ points; at most 20"):
        cv.joint_trajectory_to_arm(msg, "arm_joint")
    monkeypatch.setattr(cv, "MAX_PLAN_POINTS", 10_000)
    monkeypatch.setattr(cv, "MAX_PLAN_STEPS", 0)
    msg.points[5].time_from_start = cv.duration_msg(
        cv.duration_s(msg.points[4].time_from_start) + 1e-6)
    with pytest.raises(ValueError, match="1 acceleration steps .*; at most 0"):
        cv.joint_trajectory_to_arm(msg, "arm_joint")


def test_odometry_that_is_not_finite_is_refused():
    state = {"x": 0.1, "y": float("nan"), "phi": 3.0, "dx": 0.0, "dy": 0.0, "dphi": 0.0}
    msg = cv.odometry_msg(state, Time(sec=1), "world", "object", 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="odometry y not finite"):
        cv.odometry_values(msg)


def test_object_path_keeps_times_and_unwrapped_angle():
    t = np.linspace(0.0, 1.0, 101)
    phi = -4.0 * t  # more than half a turn: yaw wraps, the samples unwrap it
    obj = ObjectTrajectory(t=t, x=t, y=2 * t, phi=phi, dx=0 * t, dy=0 * t, dphi=0 * t,
                           mode=["grasp"] * 101)
    msg = cv.object_to_path(obj, Time(sec=3, nanosec=5), "world")
    back = cv.path_to_samples(msg)
    assert np.allclose(back["t"], t) and np.allclose(back["y"], 2 * t)
    assert np.allclose(back["phi"], phi)


@pytest.mark.parametrize("field, message", [("x", "path x holds non-finite values"),
                                            ("w", "path orientation holds non-finite")])
def test_an_object_path_with_a_non_finite_pose_is_refused(field, message):
    t = np.linspace(0.0, 1.0, 11)
    obj = ObjectTrajectory(t=t, x=t, y=t, phi=t, dx=0 * t, dy=0 * t, dphi=0 * t,
                           mode=["grasp"] * 11)
    msg = cv.object_to_path(obj, Time(sec=3), "world")
    pose = msg.poses[4].pose
    if field == "x":
        pose.position.x = float("nan")
    else:
        pose.orientation.w = float("inf")
    with pytest.raises(ValueError, match=message):
        cv.path_to_samples(msg)


def test_odometry_carries_pose_twist_and_covariance():
    state = {"x": 0.1, "y": 0.2, "phi": 3.0, "dx": -1.0, "dy": 0.5, "dphi": 2.0}
    msg = cv.odometry_msg(state, Time(sec=1), "world", "object", 0.002, 0.01, 0.2, 1.0)
    back = cv.odometry_values(msg)
    assert back == pytest.approx(state)
    assert msg.pose.covariance[0] == pytest.approx(0.002 ** 2)
    assert msg.pose.covariance[35] == pytest.approx(0.01 ** 2)
    assert msg.child_frame_id == "object"


def test_json_line_is_one_line_and_has_no_nan():
    line = cv.json_line({"a": float("nan"), "b": np.float64(1.5), "c": [np.int64(2)],
                         "d": "x\ny"})
    assert "\n" not in line and line == '{"a":null,"b":1.5,"c":[2],"d":"x\\ny"}'


def test_yaw_quaternion_round_trip():
    for phi in (-3.0, -0.5, 0.0, 1.0, math.pi - 1e-6):
        assert cv.quaternion_yaw(cv.yaw_quaternion(phi)) == pytest.approx(phi)


def test_planned_trajectory_keeps_both_sides_of_a_step():
    """A step of the acceleration (a brake at a release) survives the 500 Hz trajectory:
    its two samples are points, and a grid point closer to it than STEP_GAP gives way."""
    grid = np.arange(0.0, 0.6005, 1e-3)
    grid = grid[np.abs(grid - 0.300001) > 1e-5]  # as the planner samples: no grid point there
    t = np.union1d(grid, [0.300001, 0.300002])  # the step at 300.001 ms
    a = np.where(t <= 0.300001, 1.0, -4.0)
    arm = ArmTrajectory(t=t, theta=0 * t, dtheta=0 * t, ddtheta=a, effort=2.0 * a,
                        phase=["g1"] * len(t))
    msg = cv.arm_to_joint_trajectory(arm, "arm_joint", 500.0, Time(sec=5), "world")
    back = cv.joint_trajectory_to_arm(msg, "arm_joint")
    assert back.steps == pytest.approx([0.300001])
    assert not np.any(np.abs(back.t - 0.3) < 1e-9)  # the grid point 1 us before gave way
    k = int(np.searchsorted(back.t, 0.300001))
    assert back.ddtheta[k] == 1.0 and back.ddtheta[k + 1] == -4.0
    assert np.all(np.diff(back.t) > 0)


def test_on_grid_moves_local_time_onto_the_absolute_grid():
    # local times of two nodes with different epochs land on the same absolute instants
    from dynmanip_ros.conversions import on_grid
    for epoch_ns in (1_797_217_437_254_623_932, 1_797_217_400_000_000_000):
        t = 12.3456789
        down, up = on_grid(t, epoch_ns, 1e-3), on_grid(t, epoch_ns, 2e-3, up=True)
        assert (epoch_ns + round(down * 1e9)) % 1_000_000 == 0 and 0 <= t - down < 1e-3
        assert (epoch_ns + round(up * 1e9)) % 2_000_000 == 0 and 0 <= up - t < 2e-3
        assert on_grid(down, epoch_ns, 1e-3) == down  # an instant on the grid stays
        assert on_grid(up, epoch_ns, 2e-3, up=True) == up
