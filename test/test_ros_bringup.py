"""The Python bring-up starts the three nodes in one process and shuts down cleanly: no
thread left behind, no error at exit, Ctrl-C on ``dynmanip bringup`` ends it with status 0."""
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from dynmanip_ros.bringup import Bringup, parse_param_assignments

pytestmark = pytest.mark.timeout(120)


def test_bringup_starts_all_nodes_and_leaves_no_thread_behind():
    before = set(threading.enumerate())
    with Bringup(params={"nsk_driver": {"mu_true": 1}}) as suite:
        assert set(suite.nodes) == {"planner", "executor", "nsk_driver"}
        assert suite["nsk_driver"].p["mu_true"] == 1.0  # an int given for a float is fine
        client = suite.create_node("probe")
        names = set()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not {"planner", "executor",
                                                   "nsk_driver"} <= names:
            names = set(client.get_node_names())
            time.sleep(0.1)
        assert {"planner", "executor", "nsk_driver"} <= names
        context = suite.context
    assert not context.ok()
    left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert left == [], f"threads left running: {left}"


def test_bad_bringup_requests_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="unknown node 'gripper'"):
        Bringup(nodes=("planner", "gripper"))
    with pytest.raises(ValueError, match="expected NODE.NAME=VALUE"):
        parse_param_assignments(["mu_true=1"])
    assert parse_param_assignments(["nsk_driver.mu_true=0.5", "executor.feedforward=false"]) \
        == {"nsk_driver": {"mu_true": 0.5}, "executor": {"feedforward": False}}


def test_ctrl_c_stops_dynmanip_bringup_cleanly():
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "dynmanip_ros.cli", "bringup"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert "running (Ctrl-C to stop)" in line, line + proc.stderr.read()
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "shutting down" in out
    for bad in ("Traceback", "terminate called", "Exception", "[ERROR]"):
        assert bad not in err, err


def test_stopping_while_planning_cancels_the_plan_and_leaves_no_thread():
    from dynmanip_ros.client import SuiteClient
    before = set(threading.enumerate())
    suite = Bringup(nodes=("planner",)).start()
    try:
        client = SuiteClient(suite, name="probe")
        answers = []
        cli_thread = threading.Thread(
            target=lambda: answers.append(_try_call(client, "/planner/plan/throw")))
        cli_thread.start()
        assert client.wait_diag("dynmanip/planner",
                                lambda d: d[3].get("planning") == "throw", 20.0)
    finally:
        t0 = time.monotonic()
        suite.stop()
        stop_time = time.monotonic() - t0
    cli_thread.join(timeout=30.0)
    assert stop_time < 60.0
    left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert left == [], f"threads left running: {left}"


def _try_call(client, service):
    try:
        return client.call(service, 10.0)
    except Exception as exc:  # the suite went down under the call: expected here
        return exc
