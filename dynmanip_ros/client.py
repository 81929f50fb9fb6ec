"""A client of the dynmanip suite that uses its ROS interfaces only (service calls and
topics): what ``dynmanip demo``, the integration tests and the benchmark drive the nodes
with.  It records what it hears (joint states, object estimates, results, diagnostics,
plans) so a caller can judge a run from the outside.

The client's node must be spun by an executor (``Bringup.create_node`` does that); the
methods here block the calling thread, never the executor's.
"""
from __future__ import annotations

import json
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from . import conversions as cv
from .qos import COMMAND_QOS, CONTACT_QOS, LATCHED


class SuiteClient:
    """Talks to the suite through ROS only: services, topics; records what it hears."""

    def __init__(self, suite, name="test_client", joint="arm_joint"):
        self.node = suite.create_node(name)
        self.joint = joint
        self.lock = threading.Lock()
        self.joint_states = []  # (t_ns, theta, dtheta, effort)
        self.odom = []  # (t_ns, dict)
        self.results = []  # dicts from /executor/result
        self.diagnostics = []  # (name, level, message, values)
        self.contacts = []
        self.planned = {}  # plan stamp (ns) -> {"t", "theta"} of /planner/trajectory
        self.paths = {}  # plan stamp (ns) -> {"t", "x", "y", "phi"} of /planner/object_path
        self.clients = {}
        n = self.node
        n.create_subscription(JointState, "/joint_states", self._joint_state, 100)
        n.create_subscription(Odometry, "/object/odom", self._odom, 100)
        n.create_subscription(String, "/executor/result", self._result, LATCHED)
        n.create_subscription(String, "/object/contact", self._contact, CONTACT_QOS)
        n.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 100)
        n.create_subscription(JointTrajectory, "/planner/trajectory", self._trajectory, LATCHED)
        n.create_subscription(Path, "/planner/object_path", self._path, LATCHED)
        self.plan_pubs = None
        self.command_pub = None

    # -- recording
    def _joint_state(self, m):
        try:
            th, dth, eff = cv.joint_state_values(m, self.joint)
        except ValueError:  # not the drive's (or a malformed one): not a state to record
            return
        with self.lock:
            self.joint_states.append((cv.stamp_ns(m.header.stamp), th, dth, eff))

    def _odom(self, m):
        with self.lock:
            self.odom.append((cv.stamp_ns(m.header.stamp), cv.odometry_values(m)))

    def _trajectory(self, m):
        try:
            arm = cv.joint_trajectory_to_arm(m, self.joint)
        except ValueError:
            return
        with self.lock:
            self.planned[cv.stamp_ns(m.header.stamp)] = {"t": arm.t, "theta": arm.theta}

    def _path(self, m):
        if m.poses:
            with self.lock:
                self.paths[cv.stamp_ns(m.header.stamp)] = cv.path_to_samples(m)

    def _result(self, m):
        with self.lock:
            self.results.append(json.loads(m.data))

    def _contact(self, m):
        with self.lock:
            self.contacts.append(json.loads(m.data))

    def _diag(self, m):
        for st in m.status:
            with self.lock:
                self.diagnostics.append((st.name, cv.level_name(st.level), st.message,
                                         cv.diagnostic_values(st)))

    # -- services
    def call(self, service, timeout=30.0):
        """Call a Trigger service: (success, decoded JSON message)."""
        cli = self.clients.get(service)
        if cli is None:
            cli = self.clients[service] = self.node.create_client(Trigger, service)
        if not cli.wait_for_service(timeout_sec=10.0):
            raise TimeoutError(f"service {service} not available")
        fut = cli.call_async(Trigger.Request())
        done = threading.Event()
        fut.add_done_callback(lambda f: done.set())
        if not done.wait(timeout):
            raise TimeoutError(f"{service}: no answer in {timeout} s")
        res = fut.result()
        return res.success, json.loads(res.message)

    def wait_for(self, predicate, timeout=10.0, period=0.02):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                value = predicate()
            if value:
                return value
            time.sleep(period)
        return None

    def wait_result(self, run, timeout=30.0):
        return self.wait_for(lambda: next((r for r in self.results if r["run"] == run), None),
                             timeout)

    def diag(self, name, since=0):
        """Statuses of diagnostic ``name`` (e.g. 'dynmanip/nsk_driver') from index since."""
        with self.lock:
            return [d for d in self.diagnostics[since:] if d[0] == name]

    def wait_diag(self, name, predicate, timeout=10.0):
        def find():
            return next((d for d in reversed(self.diagnostics) if d[0] == name
                         and predicate(d)), None)
        return self.wait_for(find, timeout)

    def wait_planner_idle(self, timeout=300.0):
        """Wait until the planner's newest diagnostics say it is not planning."""
        def idle():
            latest = next((d for d in reversed(self.diagnostics)
                           if d[0] == "dynmanip/planner"), None)
            return latest is not None and "planning" not in latest[3]
        return self.wait_for(idle, timeout, period=0.1)

    def wait_executor_has(self, stamp_ns, timeout=10.0):
        return self.wait_diag("dynmanip/executor",
                              lambda d: d[3].get("plan_stamp") == stamp_ns, timeout)

    # -- publishing (a stand-in planner, and raw commands)
    def publish_plan(self, plan, rate=500.0):
        """Publish a plan as the planner would (latched trajectory, path, plan_info);
        returns its stamp (ns)."""
        if self.plan_pubs is None:
            self.plan_pubs = (
                self.node.create_publisher(JointTrajectory, "/planner/trajectory", LATCHED),
                self.node.create_publisher(Path, "/planner/object_path", LATCHED),
                self.node.create_publisher(String, "/planner/plan_info", LATCHED))
        stamp = self.node.get_clock().now().to_msg()
        traj = cv.arm_to_joint_trajectory(plan.arm, self.joint, rate, stamp, "world")
        info = {"task": plan.task, "stamp": cv.stamp_ns(stamp), "mu": plan.mu,
                "goal_pose": plan.goal.get("pose"), "duration": plan.arm.duration}
        self.plan_pubs[0].publish(traj)
        if plan.object is not None:
            self.plan_pubs[1].publish(cv.object_to_path(plan.object, stamp, "world"))
        self.plan_pubs[2].publish(cv.string_msg(info))
        return cv.stamp_ns(stamp)

    def command(self, msg):
        if self.command_pub is None:
            self.command_pub = self.node.create_publisher(JointTrajectory,
                                                          "/nsk_driver/command", COMMAND_QOS)
            self.wait_for(lambda: self.command_pub.get_subscription_count() > 0, 10.0)
        self.command_pub.publish(msg)

    # -- reading
    def latest_state(self):
        with self.lock:
            return self.joint_states[-1] if self.joint_states else None

    def states_since(self, t_ns):
        with self.lock:
            return [s for s in self.joint_states if s[0] >= t_ns]

    def latest_odom(self):
        with self.lock:
            return self.odom[-1] if self.odom else None

    def odom_since(self, t_ns):
        with self.lock:
            return [o for o in self.odom if o[0] >= t_ns]

    def wait_reset_applied(self, reset: dict, timeout: float = 5.0, grace: float = 0.05):
        """After a /nsk_driver/reset answer: wait until /joint_states carries a sample
        stamped after the reset (the drive's new state), then ``grace`` s more, so that the
        executor, which checks a run's start against the latest state it has received, has
        it too.  False if none arrives within ``timeout`` s."""
        t_reset = int(reset.get("stamp", 0))
        # (wait_for holds the lock while it asks: read the list directly)
        if not self.wait_for(lambda: any(st[0] > t_reset for st in self.joint_states),
                             timeout):
            return False
        time.sleep(grace)
        return True

    # -- a whole task, as a user would run it
    def run_task(self, name, plan_timeout=120.0, settle_timeout=3.0):
        """Reset the drive to task ``name``, plan it, execute it and wait for the result.

        Returns a record: the JSON answers of the reset, plan and execute services, the
        executor's result, and this client's own reading of the final object pose against
        the plan's goal (``position_error`` m, ``angle_error`` rad).  ``error`` says which
        step failed, if one did."""
        rec = {"task": name}
        ok, rec["reset"] = self.call(f"/nsk_driver/reset/{name}")
        if not ok:
            rec["error"] = f"reset failed: {rec['reset'].get('error')}"
            return rec
        if not self.wait_reset_applied(rec["reset"]):
            rec["error"] = "no /joint_states from the drive after its reset"
            return rec
        try:
            ok, plan = self.call(f"/planner/plan/{name}", plan_timeout)
        except TimeoutError as exc:  # the planner carries on; this run gives up on it
            rec["error"] = f"planning failed: {exc}"
            return rec
        rec["plan"] = plan
        if not ok:
            rec["error"] = f"planning failed: {plan.get('reason') or plan.get('error')}"
            return rec
        if not self.wait_executor_has(plan["stamp"], timeout=15.0):
            rec["error"] = "the executor did not receive the plan on /planner/trajectory"
            return rec
        ok, ex = self.call("/executor/execute")
        rec["execute"] = ex
        if not ok:
            rec["error"] = f"execute refused: {ex.get('error')}"
            return rec
        wait = ex["starts_in"] + ex["duration"] + settle_timeout + 15.0
        rec["result"] = self.wait_result(ex["run"], timeout=wait)
        if rec["result"] is None:
            rec["error"] = f"no /executor/result for run {ex['run']} within {wait:.0f} s"
            return rec
        last = self.latest_odom()
        goal = plan.get("goal_pose")
        if last is not None and goal is not None:
            pose = [last[1]["x"], last[1]["y"], last[1]["phi"]]
            rec["final_pose"] = pose
            dist = math.hypot(pose[0] - goal[0], pose[1] - goal[1])
            dang = (pose[2] - goal[2] + math.pi) % (2 * math.pi) - math.pi
            rec["position_error"], rec["angle_error"] = dist, dang
        return rec
