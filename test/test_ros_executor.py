"""Executor and simulated driver together, with hand-built plans published on
/planner/trajectory (the executor's only plan input): execution with feed-forward, refusals,
abort with a safe stop, pre-emption, and the tracking watchdog.  No planner needed."""
import json
import threading
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.parameter import Parameter
from std_msgs.msg import String

from dynmanip_ros import conversions as cv
from dynmanip_ros.bringup import Bringup
from dynmanip_ros.qos import CONTACT_QOS
from ros_support import STALL_TOLERANT, Client, grasp_plan

pytestmark = pytest.mark.timeout(120)
EXECUTOR = "dynmanip/executor"


@pytest.fixture(scope="module")
def suite():
    with Bringup(nodes=("executor", "nsk_driver"), params=STALL_TOLERANT) as s:
        client = Client(s)
        assert client.wait_for(lambda: client.joint_states, 10.0), "no /joint_states"
        yield s, client


def load(client, plan):
    """Publish a plan as the planner would and wait until the executor has it."""
    stamp = client.publish_plan(plan)
    assert client.wait_executor_has(stamp), "the executor did not receive the plan"
    return stamp


def start(client, plan):
    """Reset the drive to the carry, load ``plan`` and execute it: the execute answer."""
    reset(client)
    load(client, plan)
    ok, msg = client.call("/executor/execute")
    assert ok, msg
    return msg


def reset(client, task="carry"):
    ok, msg = client.call(f"/nsk_driver/reset/{task}")
    assert ok, msg
    assert client.wait_reset_applied(msg)  # the executor needs the drive's new state
    return msg


def set_param(suite, node, name, value):
    s, _ = suite
    result = s[node].set_parameters([Parameter(name, value=value)])[0]
    assert result.successful, result.reason


def test_execute_without_a_plan_is_refused(suite):
    _, client = suite
    ok, msg = client.call("/executor/execute")
    assert not ok and msg["error"].startswith("no plan: nothing received on "
                                              "/planner/trajectory")


def test_abort_with_nothing_running_is_refused(suite):
    _, client = suite
    ok, msg = client.call("/executor/abort")
    assert not ok and "nothing to abort" in msg["error"]


def test_a_carry_executes_with_feedforward_and_reaches_its_goal(suite, library):
    _, client = suite
    reset(client)
    plan = grasp_plan(library, waypoints=((0.0, 0.0), (1.2, 0.3)))
    stamp = load(client, plan)
    ok, msg = client.call("/executor/execute")
    assert ok, msg
    assert msg["plan_stamp"] == stamp and msg["duration"] == pytest.approx(plan.arm.duration)
    running = client.wait_diag(EXECUTOR, lambda d: d[3].get("state") == "running"
                               and d[3].get("progress", 0) > 0.2, 10.0)
    assert running is not None, "no progress on /diagnostics"
    assert "tracking_error_peak" in running[3]
    result = client.wait_result(msg["run"], 20.0)
    assert result is not None and result["success"], result
    assert result["tracking_error"]["peak"] < 0.005
    assert result["object"]["position_error"] < 0.01
    assert abs(result["object"]["angle_error"]) < np.radians(3)
    assert result["setpoints"]["sent"] == len(np.arange(0.0, plan.arm.duration, 0.002)) + 1
    # the run starts on the servo grid of absolute time: a whole number of setpoint periods
    # (2 ms) after the clock's zero, with the driver's servo steps (1 ms) on that grid too,
    # so a plan meets the servo steps in the same phase on every run (the demo's rolling
    # throw, whose roll onset moved by 0.5 ms with that phase, failed in 4 of 15 runs before)
    assert msg["start_stamp"] % 2_000_000 == 0
    stamps = np.array([st[0] for st in client.states_since(msg["start_stamp"])], dtype=np.int64)
    assert len(stamps) > 100
    off = stamps % 1_000_000
    assert np.all(np.minimum(off, 1_000_000 - off) <= 1_000)  # within 1 us of the grid


def test_a_plan_that_does_not_start_at_the_arm_is_refused(suite, library):
    _, client = suite
    reset(client)
    load(client, grasp_plan(library, waypoints=((0.0, 0.5), (1.0, 0.8))))
    ok, msg = client.call("/executor/execute")
    assert not ok
    assert msg["error"].startswith("plan starts at theta=0.5000 rad but the arm is at 0.0000")


def test_a_malformed_plan_message_is_refused_and_not_replaced_by_the_one_before(suite,
                                                                               library):
    _, client = suite
    reset(client)
    good = grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 0.3)))
    load(client, good)
    msg = cv.arm_to_joint_trajectory(good.arm, client.joint, 500.0,
                                     client.node.get_clock().now().to_msg(), "world")
    msg.points[3].time_from_start = msg.points[2].time_from_start  # times not increasing
    client.plan_pubs[0].publish(msg)
    diag = client.wait_diag(EXECUTOR, lambda d: "time_from_start must increase strictly"
                            in str(d[3].get("plan_error", "")), 5.0)
    assert diag is not None, "the executor did not report the rejection"
    ok, answer = client.call("/executor/execute")
    assert not ok  # the plan loaded before it is not run in its place
    assert answer["error"].startswith("no plan: the latest message was refused, rejected "
                                      "plan on /planner/trajectory: trajectory "
                                      "time_from_start must increase strictly")
    # and the executor still takes and runs a valid plan
    load(client, good)
    ok, answer = client.call("/executor/execute")
    assert ok, answer
    assert client.wait_result(answer["run"], 10.0)["success"]


@pytest.mark.parametrize("data", ['{"stamp": 5, "goal_pose": [1.0, "a", 2.0]}',
                                  '{"stamp": 5, "goal_pose": [1.0, NaN, 2.0]}',
                                  '{"stamp": 5, "goal_pose": [1.0, 2.0]}',
                                  '[5]', '{"goal_pose": null}', 'not json'])
def test_a_malformed_plan_info_is_ignored(suite, data):
    s, _ = suite
    executor = s["executor"]
    executor.infos.pop(5, None)
    executor.plan_info_callback(String(data=data))  # as the subscription would call it
    assert 5 not in executor.infos


@pytest.mark.parametrize("data", ['5', '[1]', 'null', '{"stamp": "x"}',
                                  '{"stamp": Infinity}', '{"mode": 5}',
                                  '[' * 100_000 + ']' * 100_000])
def test_a_malformed_contact_message_is_ignored(suite, data):
    s, _ = suite
    executor = s["executor"]
    before = executor.ignored.get("/object/contact", 0)
    executor.contact_callback(String(data=data))  # raised, killing the node, before
    assert executor.ignored["/object/contact"] == before + 1


@pytest.mark.parametrize("data", ['{"stamp": Infinity}', '{"stamp": 5.5}',
                                  '{"stamp": 5, "goal_pose": [1.0, 1' + '0' * 400 + ', 2.0]}',
                                  '{"stamp": 5, "releases": 5}',
                                  '{"stamp": 5, "touchdowns": ["a"]}',
                                  '[' * 100_000 + ']' * 100_000])
def test_a_plan_info_that_would_break_a_later_judgement_is_ignored(suite, data):
    s, _ = suite
    executor = s["executor"]
    executor.infos.pop(5, None)
    executor.plan_info_callback(String(data=data))
    assert 5 not in executor.infos


def test_plan_infos_stamped_far_ahead_do_not_push_out_the_latest(suite):
    s, _ = suite
    executor = s["executor"]
    for k in range(9):
        executor.plan_info_callback(String(data=f'{{"stamp": {9 * 10 ** 18 + k}}}'))
    executor.plan_info_callback(String(data='{"stamp": 77, "task": "carry"}'))
    assert executor.infos[77]["task"] == "carry"  # kept: the latest to arrive
    assert len(executor.infos) == 8


def test_measurements_in_the_wrong_frame_or_far_from_the_clock_are_ignored(suite, library):
    s, _ = suite
    executor = s["executor"]
    now = executor.get_clock().now()
    state = {"x": 0.1, "y": 0.2, "phi": 0.0, "dx": 0.0, "dy": 0.0, "dphi": 0.0}
    counts = dict(executor.ignored)
    far = Time(sec=now.to_msg().sec + 86400)
    for stamp, frame, why in ((now.to_msg(), "camera_link", "frame_id 'camera_link' is not"),
                              (far, "world", "s ahead of the clock")):
        executor.odom_callback(cv.odometry_msg(state, stamp, frame, "object", 0, 0, 0, 0))
        assert why in executor.last_ignored, executor.last_ignored
    assert executor.ignored["/object/odom"] == counts.get("/object/odom", 0) + 2
    old = Time(sec=now.to_msg().sec - 3600)
    executor.joint_state_callback(cv.joint_state_msg("arm_joint", old, 1.0, 0.0, 0.0))
    assert "s behind the clock" in executor.last_ignored, executor.last_ignored
    bad_ns = now.to_msg()
    bad_ns.nanosec = 4_000_000_000
    executor.joint_state_callback(cv.joint_state_msg("arm_joint", bad_ns, 1.0, 0.0, 0.0))
    assert "nanosec is 4000000000" in executor.last_ignored, executor.last_ignored
    assert executor.ignored["/joint_states"] == counts.get("/joint_states", 0) + 2
    plan = grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 0.3)))
    path = cv.object_to_path(plan.object, Time(sec=8), "base_link")
    executor.path_callback(path)
    assert cv.stamp_ns(Time(sec=8)) not in executor.paths
    assert "frame_id 'base_link' is not 'world'" in executor.last_ignored


def test_a_feedforward_change_applies_from_the_next_run(suite, library):
    _, client = suite
    msg = start(client, grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 0.3))))
    time.sleep(msg["starts_in"] + 0.3)
    set_param(suite, "executor", "feedforward", False)
    try:
        result = client.wait_result(msg["run"], 10.0)
    finally:
        set_param(suite, "executor", "feedforward", True)
    assert result["success"] and result["feedforward"] is True


def test_an_object_path_with_a_non_finite_pose_is_ignored(suite, library):
    s, _ = suite
    executor = s["executor"]
    plan = grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 0.3)))
    msg = cv.object_to_path(plan.object, Time(sec=7), "world")
    msg.poses[-1].pose.position.y = float("nan")
    executor.path_callback(msg)
    assert cv.stamp_ns(Time(sec=7)) not in executor.paths


def test_execute_is_refused_while_the_drive_is_silent(suite, library):
    s, client = suite
    reset(client)
    load(client, grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 0.3))))
    driver = s["nsk_driver"]
    set_param(suite, "executor", "joint_state_timeout", 0.1)
    driver.servo_timer.cancel()  # a drive that has stopped publishing /joint_states
    try:
        time.sleep(0.3)
        ok, msg = client.call("/executor/execute")
    finally:
        driver.servo_timer.reset()
        set_param(suite, "executor", "joint_state_timeout",
                  STALL_TOLERANT["executor"]["joint_state_timeout"])
    assert not ok
    assert "/joint_states is " in msg["error"]
    assert "s old (joint_state_timeout 0.1 s): is the drive running?" in msg["error"]
    # the drive back, the executor serves again
    reset(client)
    ok, msg = client.call("/executor/execute")
    assert ok, msg
    assert client.wait_result(msg["run"], 10.0)["success"]


def test_a_plan_beyond_the_motor_limits_is_refused(suite, library):
    _, client = suite
    reset(client)
    load(client, grasp_plan(library, waypoints=((0.0, 0.0), (0.25, 2.5))))
    ok, msg = client.call("/executor/execute")
    assert not ok
    assert msg["error"].startswith("plan breaks the motor limits: ")
    assert "exceeds the motor limit 10.0 rad/s" in msg["error"]
    assert "exceeds the peak torque 150.0 N m" in msg["error"]


def test_abort_brakes_to_rest_within_the_torque_limit(suite, library):
    _, client = suite
    msg = start(client, grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 1.0))))
    time.sleep(msg["starts_in"] + 0.45)  # mid-motion, near the top speed
    ok, ab = client.call("/executor/abort")
    assert ok and ab["aborted_run"] == msg["run"] and ab["brake_time"] > 0
    result = client.wait_result(msg["run"], 10.0)
    assert not result["success"] and result["reason"] == "aborted by /executor/abort"
    time.sleep(0.3)
    states = client.states_since(msg["start_stamp"])
    assert max(abs(s[3]) for s in states) <= library.arm.motor.peak_torque
    assert max(abs(s[2]) for s in states[-20:]) < 1e-2
    assert states[-1][1] == pytest.approx(ab["rest_theta"], abs=5e-3)
    assert states[-1][1] < 0.9  # it stopped short of the plan's end


def test_preempting_mid_motion_stops_safely_and_refuses_a_plan_from_elsewhere(suite,
                                                                              library):
    _, client = suite
    first = start(client, grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 1.0))))
    time.sleep(first["starts_in"] + 0.4)
    load(client, grasp_plan(library, waypoints=((0.0, 0.0), (1.0, -0.3))))
    ok, second = client.call("/executor/execute")
    assert not ok
    assert second["preempted_run"] == first["run"]
    assert second["error"].startswith("new plan refused: plan starts at theta=0.0000 rad")
    result = client.wait_result(first["run"], 5.0)
    assert not result["success"] and "preempted" in result["reason"]
    time.sleep(second["brake_time"] + 0.4)
    states = client.states_since(first["start_stamp"])
    assert max(abs(s[3]) for s in states) <= library.arm.motor.peak_torque
    assert max(abs(s[2]) for s in states[-20:]) < 1e-2  # at rest, holding
    assert states[-1][1] == pytest.approx(second["rest_theta"], abs=5e-3)


def test_preempting_during_a_dwell_hands_over_to_the_new_plan(suite, library):
    _, client = suite
    first = start(client, grasp_plan(library, waypoints=((0.0, 0.0), (0.8, 0.3), (3.0, 0.3))))
    time.sleep(first["starts_in"] + 1.3)  # the arm dwells at 0.3 rad
    second_plan = grasp_plan(library, waypoints=((0.0, 0.3), (1.0, 0.0)))
    load(client, second_plan)
    ok, second = client.call("/executor/execute")
    assert ok, second
    assert second["preempted_run"] == first["run"]
    assert second["start_stamp"] % 2_000_000 == 0  # on the 500 Hz grid, as a fresh run
    assert not client.wait_result(first["run"], 5.0)["success"]
    result = client.wait_result(second["run"], 15.0)
    assert result["success"], result
    assert result["object"]["position_error"] < 0.01
    states = client.states_since(second["start_stamp"])
    assert states[-1][1] == pytest.approx(0.0, abs=2e-3)


def test_the_tracking_watchdog_aborts_and_reports(suite, library):
    _, client = suite
    reset(client)
    load(client, grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 1.0))))
    # PD alone lags by about J ddtheta / kp = 0.748 * 5.8 / 2700 = 1.6 mrad here
    set_param(suite, "executor", "feedforward", False)
    set_param(suite, "executor", "tracking_error_limit", 1e-3)
    try:
        ok, msg = client.call("/executor/execute")
        assert ok, msg
        result = client.wait_result(msg["run"], 10.0)
    finally:
        set_param(suite, "executor", "tracking_error_limit", 0.05)
        set_param(suite, "executor", "feedforward", True)
    assert not result["success"]
    assert "exceeds tracking_error_limit 0.001 rad" in result["reason"]
    # this run's report, not a stale one of the run before it (pre-empted in another test)
    tag = f"run {msg['run']} "
    diag = client.wait_diag(EXECUTOR, lambda d: d[1] == "error" and "FAILED" in d[2]
                            and tag in d[2], 5.0)
    assert diag is not None and "tracking error" in diag[2]
    # and the executor still serves
    msg = start(client, grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 0.3))))
    assert client.wait_result(msg["run"], 10.0)["success"]


def test_a_burst_of_contact_changes_reaches_a_late_callback(suite):
    # /object/contact carries events (a grazing slip is a slip and a stick a millisecond
    # apart): with a queue of one, an executor whose callback ran late kept only the last
    s, client = suite
    executor = s["executor"]
    sub = next(x for x in executor.subscriptions if x.topic_name == "/object/contact")
    heard, real = [], sub.callback

    def late(msg):
        heard.append(json.loads(msg.data).get("why"))
        time.sleep(0.005)
        real(msg)
    now = dict(executor.contact or {})
    pub = client.node.create_publisher(String, "/object/contact", CONTACT_QOS)
    sub.callback = late
    try:
        assert client.wait_for(lambda: pub.get_subscription_count() >= 2, 5.0)
        sent = [f"burst {k}" for k in range(40)]
        for why in sent:
            pub.publish(String(data=json.dumps({"mode": str(now.get("mode", "grasp")),
                                                "surface": str(now.get("surface", "")),
                                                "why": why})))
        assert client.wait_for(lambda: sent[-1] in heard, 5.0)
        assert sorted(w for w in heard if w in sent) == sorted(sent)
    finally:
        sub.callback = real
        client.node.destroy_publisher(pub)


def test_a_chattering_contact_is_kept_bounded_and_its_slip_still_fails_the_run(suite):
    # one change a millisecond for a minute was a list of 60 000 entries a run kept whole
    from dynmanip_ros.executor_node import MAX_MODES, Run
    s, client = suite
    executor = s["executor"]
    saved = (executor.run, executor.last_result)
    assert saved[0] is None
    run = Run(id=10 ** 6, task="chatter", plan_stamp=-1, t_start=executor._now(),
              t_plan_end=0.0, goal=[0.0, 0.0, 0.0], state="done")  # no timer judges it
    executor.run = run
    try:
        for k in range(5 * MAX_MODES):
            mode = "slip" if k == 7 else ("grasp", "roll")[k % 2]
            executor.contact_callback(String(data=json.dumps({"mode": mode,
                                                               "surface": "top"})))
    finally:
        executor.run = None
    assert len(run.modes) == MAX_MODES and [m[1] for m in run.slips] == ["slip"]
    run.final_pose = [0.0, 0.0, 0.0]
    executor._judge(run, settled=True)  # at the goal, but it slipped long before the end
    result = client.wait_result(run.id, 5.0)
    executor.last_result = saved[1]
    assert result is not None and not result["success"]
    assert "slipped" in result["reason"] and len(result["contact_modes"]) == 20


def test_plans_are_read_off_the_thread_the_driver_shares(suite, library):
    # rclpy builds a Python object per trajectory point as it takes a message: on the spin
    # thread the executor shares with the driver, a demo-sized plan held the servo loop
    # back by 0.4 to 0.5 s.  The plan still takes effect, on the spin thread.
    s, client = suite
    executor = s["executor"]
    where = {}
    real = executor._decode_trajectory, executor._set_plan

    def decode(msg):
        where["decoded"] = threading.current_thread().name
        return real[0](msg)

    def apply(*args):
        where["applied"] = threading.current_thread().name
        return real[1](*args)
    executor._decode_trajectory, executor._set_plan = decode, apply
    try:
        load(client, grasp_plan(library, waypoints=((0.0, 0.0), (4.0, 0.3))))
    finally:
        del executor._decode_trajectory, executor._set_plan
    assert where["decoded"] == "executor-plan-decoder"
    assert where["applied"] not in ("executor-plan-decoder", threading.current_thread().name)


def test_an_execute_right_after_a_new_plan_runs_that_plan(suite, library):
    # the plan is decoded off the spin thread: an execute request taken while it still is
    # waits for it, and runs it (not the plan before it)
    s, client = suite
    executor = s["executor"]
    reset(client)
    first = load(client, grasp_plan(library, waypoints=((0.0, 0.0), (0.5, 0.1))))
    real = executor._decode_trajectory

    def slow(msg):
        time.sleep(0.5)
        return real(msg)
    executor._decode_trajectory = slow
    try:
        second = client.publish_plan(grasp_plan(library, waypoints=((0.0, 0.0), (0.6, 0.1))))
        assert client.wait_for(lambda: executor._undecoded > 0, 5.0)
        ok, msg = client.call("/executor/execute")
    finally:
        del executor._decode_trajectory
    assert ok, msg
    assert second != first and msg["plan_stamp"] == second
    assert client.wait_result(msg["run"], 20.0) is not None


def test_a_plan_message_that_cannot_be_read_is_refused_by_its_topic(suite, library):
    # what the decoder thread cannot read (deserialize_message or the decoder raising) is
    # refused as a malformed message of its topic is: a trajectory is a rejected plan (no
    # plan to run), a path an ignored message
    s, client = suite
    executor = s["executor"]
    rejected = executor.rejected_plans
    ignored = executor.ignored.get("/planner/object_path", 0)

    def unreadable(msg):
        raise RuntimeError("truncated")
    executor._decode_trajectory = executor._decode_path = unreadable
    try:
        client.publish_plan(grasp_plan(library, waypoints=((0.0, 0.0), (1.0, 0.3))))
        assert client.wait_for(lambda: executor._undecoded == 0
                               and executor.rejected_plans == rejected + 1
                               and executor.ignored.get("/planner/object_path", 0)
                               == ignored + 1, 10.0)
    finally:
        del executor._decode_trajectory, executor._decode_path
    assert executor.plan is None
    assert executor.plan_error == ("rejected plan on /planner/trajectory: cannot be read as "
                                   "JointTrajectory: RuntimeError: truncated")
    assert executor.last_ignored == ("/planner/object_path: cannot be read as Path: "
                                     "RuntimeError: truncated")
