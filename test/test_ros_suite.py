"""The whole suite end to end, through its ROS interfaces only, with the real planner: the
paper's four tasks reach their goals; a world with less friction than planned ends in a
detected failure; the planner stays responsive and answers "busy"; bad requests get clear
answers and every node keeps serving.  (The same path as ``dynmanip demo``.)"""
import json
import math
import threading
import time

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters

from dynmanip_ros.bringup import Bringup
from ros_support import STALL_TOLERANT, Client

PAPER_TASKS = ("snatch", "throw", "roll", "rolling_throw")
pytestmark = [pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def suite():
    with Bringup(params=STALL_TOLERANT) as s:
        client = Client(s)
        assert client.wait_for(lambda: client.joint_states, 10.0), "no /joint_states"
        yield s, client


@pytest.fixture(autouse=True)
def planner_idle(suite):
    """Each test starts with the planner idle (a plan that outlived an earlier test's
    patience would answer "busy")."""
    _, client = suite
    assert client.wait_planner_idle(300.0), "the planner is still busy after 300 s"


def call_srv(client, srv_type, name, request, timeout=10.0):
    cli = client.node.create_client(srv_type, name)
    try:
        assert cli.wait_for_service(timeout_sec=10.0), f"{name} not available"
        fut = cli.call_async(request)
        done = threading.Event()
        fut.add_done_callback(lambda f: done.set())
        assert done.wait(timeout), f"{name}: no answer in {timeout} s"
        return fut.result()
    finally:
        client.node.destroy_client(cli)


def set_remote(client, node, name, value):
    """Set a parameter through the node's /<node>/set_parameters service (as `ros2 param
    set` does); returns the SetParametersResult."""
    if isinstance(value, float):
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    elif isinstance(value, bool):
        pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=pv)])
    return call_srv(client, SetParameters, f"/{node}/set_parameters", req).results[0]


def get_remote(client, node, name, timeout=10.0):
    req = GetParameters.Request(names=[name])
    return call_srv(client, GetParameters, f"/{node}/get_parameters", req, timeout).values[0]


def settled_tail(client, t_from_ns, window=0.3):
    """The object's odometry over the last ``window`` s: (max speed, max turn rate)."""
    odom = client.odom_since(t_from_ns)
    assert odom, "no /object/odom"
    t_end = odom[-1][0]
    tail = [o[1] for o in odom if o[0] >= t_end - window * 1e9]
    return (max(math.hypot(o["dx"], o["dy"]) for o in tail),
            max(abs(o["dphi"]) for o in tail))


@pytest.mark.slow
@pytest.mark.timeout(420)
@pytest.mark.parametrize("task", PAPER_TASKS)
def test_paper_task_reaches_its_goal(suite, library, task):
    _, client = suite
    if task not in library.tasks:
        pytest.fail(f"task {task!r} is not in config/tasks.yaml")
    rec = client.run_task(task, plan_timeout=280.0)
    assert "error" not in rec, rec["error"]
    result = rec["result"]
    assert result["success"], result["reason"]
    # the client's own reading of /object/odom: settled, and within 1 cm and 3 degrees
    speed, rate = settled_tail(client, rec["execute"]["start_stamp"])
    assert speed < 0.01 and rate < 0.05
    assert rec["position_error"] <= 0.01
    assert abs(rec["angle_error"]) <= math.radians(3.0)
    assert result["tracking_error"]["peak"] < 0.01


def test_a_plan_that_takes_too_long_is_a_failed_run_not_a_crash(suite):
    """run_task (the demo's loop) gives up on a plan that outlasts its patience with a
    reason; the planner finishes it in the background and serves the next request."""
    _, client = suite
    rec = client.run_task("throw", plan_timeout=0.0)
    assert rec["error"].startswith("planning failed: /planner/plan/throw: no answer in")
    deadline = time.monotonic() + 120.0
    while True:  # "busy" while it finishes the abandoned request, then it answers
        ok, answer = client.call("/planner/plan/throw", 120.0)
        if ok or "busy" not in json.dumps(answer) or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert ok, answer


@pytest.mark.slow
def test_less_friction_than_planned_ends_in_a_detected_failure(suite, library):
    s, client = suite
    task = "throw"
    ok, plan = client.call(f"/planner/plan/{task}", 300.0)
    assert ok, plan
    mu_true = 0.9 * plan["mu"]
    assert set_remote(client, "nsk_driver", "mu_true", mu_true).successful
    try:
        ok, reset = client.call(f"/nsk_driver/reset/{task}")
        assert ok and reset["mu_true"] == pytest.approx(mu_true)
        assert client.wait_reset_applied(reset)
        assert client.wait_executor_has(plan["stamp"])
        ok, ex = client.call("/executor/execute")
        assert ok, ex
        result = client.wait_result(ex["run"], ex["duration"] + 20.0)
    finally:
        assert set_remote(client, "nsk_driver", "mu_true",
                          float(library.world.mu_true)).successful
    assert result is not None
    assert not result["success"], "a world with 10 % less friction than planned succeeded"
    diag = client.wait_diag("dynmanip/executor",
                            lambda d: d[1] == "error" and f"run {ex['run']} " in d[2], 5.0)
    assert diag is not None, "the failure was not reported on /diagnostics"
    assert "FAILED" in diag[2] and result["reason"] in diag[2]


def test_the_planner_stays_responsive_and_answers_busy(suite):
    _, client = suite
    first = {}

    def plan_long():
        first["answer"] = client.call("/planner/plan/throw", 300.0)

    worker = threading.Thread(target=plan_long)
    worker.start()
    try:
        busy = client.wait_diag("dynmanip/planner",
                                lambda d: d[3].get("planning") == "throw", 10.0)
        assert busy is not None, "the planner did not report planning on /diagnostics"
        t0 = time.monotonic()
        value = get_remote(client, "planner", "trajectory_rate", timeout=5.0)
        assert value.double_value == 500.0
        assert time.monotonic() - t0 < 5.0  # parameters are served during planning
        ok, answer = client.call("/planner/plan/carry", 10.0)
        if "answer" not in first:  # the throw is still being planned
            assert not ok and answer["busy"] and answer["error"].startswith(
                "busy: planning 'throw'")
    finally:
        worker.join(timeout=300.0)
    ok, answer = first["answer"]
    assert ok, answer


def test_parameter_overrides_change_the_plan(suite):
    _, client = suite
    assert set_remote(client, "planner", "tasks.carry.initial_theta", 0.1).successful
    try:
        ok, plan = client.call("/planner/plan/carry", 300.0)
        assert ok, plan
        assert plan["overrides"] == {"initial_theta": 0.1}
        traj = client.wait_for(lambda: client.planned.get(plan["stamp"]), 10.0)
        assert traj["theta"][0] == pytest.approx(0.1, abs=2e-3)
    finally:
        assert set_remote(client, "planner", "tasks.carry.initial_theta", 0.0).successful


def test_plan_workers_share_the_starts_and_give_the_same_plan(suite, library):
    from dynmanip_core.planner import plan
    _, client = suite
    theta = 0.07  # an override no other test asks for: not in the worker's memo
    assert set_remote(client, "planner", "plan_workers", 2).successful
    assert set_remote(client, "planner", "tasks.carry.initial_theta", theta).successful
    try:
        ok, answer = client.call("/planner/plan/carry", 300.0)
    finally:
        assert set_remote(client, "planner", "tasks.carry.initial_theta", 0.0).successful
        assert set_remote(client, "planner", "plan_workers", 1).successful
    assert ok, answer
    local = plan(library, "carry", {"initial_theta": theta}, cache=False)
    assert answer["mu"] == pytest.approx(local.mu, abs=1e-9)  # the answer rounds it
    assert answer["iterations"] == local.solver["iterations"]
    assert answer["evaluations"] == local.solver["evaluations"]


def test_bad_requests_get_clear_answers_and_every_node_keeps_serving(suite, library):
    _, client = suite
    # parameters out of range, or of the wrong type, are refused with the reason
    r = set_remote(client, "planner", "tasks.carry.initial_theta", 9.0)
    assert not r.successful and "out of range" in r.reason.lower()
    r = set_remote(client, "executor", "lookahead", -1.0)
    assert not r.successful and "lookahead" in r.reason
    r = set_remote(client, "nsk_driver", "kp", 7)  # an int for a float parameter
    assert not r.successful
    # an infeasible request comes back as a failure with the reason
    assert set_remote(client, "planner", "tasks.carry.mu_max", 0.05).successful
    try:
        ok, answer = client.call("/planner/plan/carry", 300.0)
        assert not ok and answer["success"] is False and answer["reason"]
    finally:
        assert set_remote(client, "planner", "tasks.carry.mu_max",
                          float(library.tasks["carry"].mu_max)).successful
    # a plan that does not start where the arm is: refused
    ok, _ = client.call("/nsk_driver/reset/throw")
    assert ok
    ok, plan = client.call("/planner/plan/carry", 300.0)
    assert ok, plan
    assert client.wait_executor_has(plan["stamp"])
    ok, ex = client.call("/executor/execute")
    assert not ok and ex["error"].startswith("plan starts at theta=0.0000 rad")
    # everyone still serves
    ok, msg = client.call("/nsk_driver/reset/carry")
    assert ok, msg
    assert client.wait_reset_applied(msg)
    ok, ex = client.call("/executor/execute")
    assert ok, ex
    result = client.wait_result(ex["run"], 20.0)
    assert result["success"], result
    assert json.loads(json.dumps(result))  # the result is plain JSON
    assert np.isfinite(result["tracking_error"]["rms"])
