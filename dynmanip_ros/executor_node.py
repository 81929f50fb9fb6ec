"""The trajectory executor (DESIGN sections 7 and 8): node ``executor``.

Takes the latest plan from /planner/trajectory (with /planner/object_path and
/planner/plan_info for the object's goal).  ``/executor/execute`` checks the plan against the
motor limits and the measured arm state, then streams it: a timer sends every setpoint whose
stamp lies within ``lookahead`` of the clock, one stamped point per message on
/nsk_driver/command, sampled from the plan on a fixed grid of ``rate`` Hz with the plan's
feed-forward torque (sampled one torque-loop lag ahead when ``lag_compensation`` is on).  A
late timer costs no accuracy as long as its stall stays below the lookahead: the stamps, not
the send times, decide when a setpoint applies.

While it runs the executor compares each /joint_states sample with what it commanded at
that sample's stamp; beyond ``tracking_error_limit`` it aborts with a safe stop (brake to rest
within ``brake_fraction`` of the peak torque, then hold).  ``/executor/abort`` does the same on
request; a new ``/executor/execute`` during a run pre-empts it: the arm brakes to rest and the
new plan starts from there if its start matches the rest state (else it is refused, with
the reason, and the arm holds).  After the plan's end the executor waits for the object to
settle and judges the run against the goal; the result (one line of JSON) goes to the
latched /executor/result and to /diagnostics.
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import queue
import threading

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from dynmanip_core.checks import is_int, is_real
from dynmanip_core.config import load_library
from dynmanip_core.execution import (CommandSchedule, SettleDetector, TrackingStats,
                                     brake_profile, check_limits, check_start, object_load,
                                     pose_error)

from . import conversions as cv
from .qos import COMMAND_QOS, CONTACT_QOS, LATCHED
from .queues import take_pending
from .params import EXECUTOR, ParamCache, declare_config_dir, load_node_defaults
from .spin import spin_node

RELEASE_WINDOW = 0.01  # s, see _judge
TOUCHDOWN_WINDOW = 0.01  # s, see _judge
MAX_MODES = 200  # contact changes a run keeps (its result shows the last 20)
MAX_SLIPS = 1000  # slips a run keeps for its verdict; more are counted, and never excused

ACTIVE = ("running", "stopping", "settling")


STAMP_WINDOW = 5.0  # s: a measurement stamped further from the clock is not the drive's now


def _finite(v) -> bool:
    """A finite number (not a bool) that a float holds."""
    if not is_real(v):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an int beyond any float
        return False


def _check_stamp(stamp):
    """ValueError unless a JSON message's ``stamp`` is a positive integer (ns)."""
    if not (is_int(stamp) and stamp > 0):
        raise ValueError(f"stamp {cv.brief(stamp)} is not a positive integer (ns)")


def _json_object(data: str) -> dict:
    """The JSON object in a message's text; ValueError naming what it is instead."""
    try:
        value = json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"not JSON ({str(exc)[:80]})") from None
    if not isinstance(value, dict):
        raise ValueError(f"not a JSON object but {type(value).__name__} {cv.brief(value)}")
    return value


@dataclasses.dataclass
class Run:
    """One execution: what was asked, how it went."""

    id: int
    task: str
    plan_stamp: int
    t_start: float
    t_plan_end: float
    goal: list | None
    state: str = "running"  # running | stopping | settling | done
    stats: TrackingStats = dataclasses.field(default_factory=TrackingStats)
    sent: int = 0
    sent_late: int = 0
    # the latest contact changes, [t, mode, surface] (a chattering contact sends one a
    # millisecond for as long as it lasts), and every slip up to MAX_SLIPS, for the verdict
    modes: collections.deque = dataclasses.field(
        default_factory=lambda: collections.deque(maxlen=MAX_MODES))
    slips: list = dataclasses.field(default_factory=list)
    slips_dropped: int = 0
    stop_reason: str = ""
    settle: SettleDetector | None = None
    deadline: float = math.inf
    final_pose: list | None = None
    feedforward: bool = True  # as the parameter was at execute (a change applies to the next)


class ExecutorNode(Node):
    """Streams plans to the drive with feed-forward; watches tracking; safe stops."""

    def __init__(self, **kwargs):
        super().__init__("executor", **kwargs)
        self.config_dir = declare_config_dir(self)
        self.arm = load_library(self.config_dir).arm  # nominal model
        self.p = ParamCache(self, [s for s in EXECUTOR if s.name != "config_dir"],
                            load_node_defaults("executor", self.config_dir),
                            on_change=self._params_changed)
        self.joint = self.p["joint_name"]
        self.epoch_ns = self.get_clock().now().nanoseconds

        self.plan = None  # {"traj", "stamp"}
        self.plan_error = ""
        self.ignored = {}  # topic -> messages refused as malformed or out of place
        self.last_ignored = ""
        self.paths = {}  # plan stamp -> path samples
        self.infos = {}  # plan stamp -> plan_info dict
        self.joint_state = None  # (t, theta, dtheta, effort, received_at)
        self.odom = None
        self.contact = None
        self.schedule = None
        self.next_t = None  # stamp of the next setpoint to send (None: stream idle)
        self.run = None
        self.runs = 0
        self.last_result = None
        self.rejected_plans = 0

        self.command_pub = self.create_publisher(JointTrajectory, "/nsk_driver/command",
                                                 COMMAND_QOS)
        self.result_pub = self.create_publisher(String, "/executor/result", LATCHED)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # A plan's trajectory and path arrive serialized and are read on a thread of their
        # own: rclpy builds a Python object per point as it takes a message (80 ms each for
        # the demo's 4454 points), and on this node's spin thread, which the driver shares
        # in a bring-up (bringup.SPIN_GROUPS), a new demo plan held the servo loop back by
        # 0.38 to 0.48 s, near its max_catch_up (0.5 s) beyond which it skips ahead.  What
        # they decode to is applied on the spin thread (_apply_intake).
        self._raw_plans = queue.SimpleQueue()  # (decode, message type, refuse, bytes)
        self._intake = queue.SimpleQueue()  # decoded, to apply on the spin thread
        self._decoding = threading.Condition()  # guards _undecoded: taken, not yet decoded
        self._undecoded = 0
        # per topic: its decoder (looked up by name when a message comes) and what refuses
        # a message that cannot be read at all, as a malformed one is refused
        for topic, decode, msg_type, refuse in (
                ("/planner/trajectory", "_decode_trajectory", JointTrajectory,
                 self._reject_plan),
                ("/planner/object_path", "_decode_path", Path,
                 functools.partial(self._ignore, "/planner/object_path"))):
            self.create_subscription(
                msg_type, topic, functools.partial(self._take_raw, decode, msg_type, refuse),
                LATCHED, raw=True)
        self._decoder = threading.Thread(target=self._decode_loop, daemon=True,
                                         name="executor-plan-decoder")
        self._decoder.start()
        self.create_subscription(String, "/planner/plan_info", self.plan_info_callback, LATCHED)
        self.joint_state_sub = self.create_subscription(JointState, "/joint_states",
                                                        self.joint_state_callback, 50)
        self.odom_sub = self.create_subscription(Odometry, "/object/odom", self.odom_callback,
                                                 50)
        self.create_subscription(String, "/object/contact", self.contact_callback,
                                 CONTACT_QOS)
        self.create_service(Trigger, "/executor/execute", self.execute_callback)
        self.create_service(Trigger, "/executor/abort", self.abort_callback)
        self.stream_timer = self.create_timer(self.p["publish_period"], self.stream_callback)
        self.diag_timer = self.create_timer(self.p["diagnostics_period"],
                                            self.diagnostics_callback)
        self.get_logger().info(f"executor: {self.p['rate']:.0f} Hz setpoints, lookahead "
                               f"{self.p['lookahead'] * 1e3:.0f} ms")

    def _params_changed(self, names):
        if "publish_period" in names:
            self.stream_timer.timer_period_ns = int(self.p["publish_period"] * 1e9)
            self.stream_timer.reset()
        if "diagnostics_period" in names:
            self.diag_timer.timer_period_ns = int(self.p["diagnostics_period"] * 1e9)
            self.diag_timer.reset()

    def _now(self) -> float:
        return (self.get_clock().now().nanoseconds - self.epoch_ns) * 1e-9

    # ------------------------------------------------------------------ inputs
    def path_callback(self, msg):
        """A /planner/object_path message, decoded and applied at once."""
        self._decode_path(msg)()

    def _decode_trajectory(self, msg):
        """What a trajectory message means, as a function that applies it to the node."""
        try:
            traj = cv.joint_trajectory_to_arm(msg, self.joint)
        except ValueError as exc:
            return functools.partial(self._reject_plan, exc)
        return functools.partial(self._set_plan, traj, cv.stamp_ns(msg.header.stamp))

    def _set_plan(self, traj, stamp):
        self.plan = {"traj": traj, "stamp": stamp}
        self.plan_error = ""
        self.diagnostics_callback()

    def _reject_plan(self, why):
        # the latest message is the plan to run: the one before it is not run instead (a
        # run in progress keeps its own trajectory)
        self.rejected_plans += 1
        self.plan = None
        self.plan_error = f"rejected plan on /planner/trajectory: {why}"
        self.get_logger().error(self.plan_error)
        self.diagnostics_callback()

    def _decode_path(self, msg):
        """What a path message means, as a function that applies it to the node."""
        if not msg.poses:
            return lambda: None
        try:
            if msg.header.frame_id != self.p["frame_id"]:
                raise ValueError(f"frame_id {cv.brief(msg.header.frame_id)} is not "
                                 f"{self.p['frame_id']!r}")
            cv.check_time_field(msg.header.stamp, "header.stamp")
            samples = cv.path_to_samples(msg)
        except ValueError as exc:
            return functools.partial(self._ignore, "/planner/object_path", exc)
        return functools.partial(self._keep, self.paths, cv.stamp_ns(msg.header.stamp),
                                 samples)

    def _take_raw(self, decode, msg_type, refuse, data):
        with self._decoding:
            self._undecoded += 1
        self._raw_plans.put((decode, msg_type, refuse, data))

    def _decode_loop(self):
        """The decoder thread: serialized plan messages in, what they mean out, in order."""
        while True:
            item = self._raw_plans.get()
            if item is None:
                return
            decode, msg_type, refuse, data = item
            try:
                apply = getattr(self, decode)(deserialize_message(data, msg_type))
            except Exception as exc:  # unreadable: refused as a malformed message is
                apply = functools.partial(
                    refuse, f"cannot be read as {msg_type.__name__}: {type(exc).__name__}: "
                            f"{exc}")
            self._intake.put(apply)
            with self._decoding:
                self._undecoded -= 1
                self._decoding.notify_all()

    def _await_decoded(self, timeout=2.0):
        """Wait until every plan message taken so far is decoded (an execute request that
        follows a new plan runs that plan, as when the spin thread read plans itself)."""
        with self._decoding:
            self._decoding.wait_for(lambda: self._undecoded == 0, timeout)

    def _apply_intake(self):
        """Apply, on the spin thread, the plan messages the decoder thread has read."""
        while True:
            try:
                apply = self._intake.get_nowait()
            except queue.Empty:
                return
            apply()

    def destroy_node(self):
        self._raw_plans.put(None)
        self._decoder.join(timeout=2.0)
        return super().destroy_node()

    def plan_info_callback(self, msg):
        try:
            info = _json_object(msg.data)
            stamp = info.get("stamp")
            _check_stamp(stamp)
            goal = info.get("goal_pose")
            if goal is not None and not (isinstance(goal, list) and len(goal) == 3
                                         and all(_finite(v) for v in goal)):
                raise ValueError(f"goal_pose {cv.brief(goal)} is not 3 finite numbers (x, y, "
                                 f"phi)")
            for key in ("releases", "touchdowns"):
                times = info.get(key, [])
                if not (isinstance(times, list) and all(_finite(v) for v in times)):
                    raise ValueError(f"{key} {cv.brief(times)} is not a list of finite times")
            self._keep(self.infos, stamp, info)
        except ValueError as exc:
            self._ignore("/planner/plan_info", exc)

    def _ignore(self, topic, why):
        """A message refused: counted per topic (diagnostics ``ignored``) and logged."""
        self.ignored[topic] = self.ignored.get(topic, 0) + 1
        self.last_ignored = f"{topic}: {why}"
        self.get_logger().warning(f"ignored {topic}: {why}", throttle_duration_sec=2.0)

    @staticmethod
    def _keep(d, key, value, keep=8):
        """d[key] = value, keeping the ``keep`` latest to arrive (not the latest stamps: a
        message stamped far ahead must not push out the plan that is about to run)."""
        d.pop(key, None)
        d[key] = value
        while len(d) > keep:
            del d[next(iter(d))]

    def joint_state_callback(self, msg):
        try:
            theta, dtheta, effort = cv.joint_state_values(msg, self.joint)
        except (ValueError, IndexError) as exc:
            self._ignore("/joint_states", exc)
            return
        t = cv.from_stamp(msg.header.stamp, self.epoch_ns)
        reason = self._stamp_problem(msg.header.stamp, t)
        if reason:
            self._ignore("/joint_states", reason)
            return
        self.joint_state = (t, theta, dtheta, effort, self._now())
        run = self.run
        if run is None or self.schedule is None or t < run.t_start:
            return
        error = self.schedule.sample(t)[0] - theta
        run.stats.add(t, error)
        if run.state == "running" and abs(error) > self.p["tracking_error_limit"]:
            self._safe_stop(f"tracking error {error:+.4f} rad at t={t - run.t_start:.3f} s "
                            f"exceeds tracking_error_limit {self.p['tracking_error_limit']} rad")

    def _stamp_problem(self, stamp, t):
        """Why a measurement stamped ``stamp`` (local time t) is not one of the drive's now,
        or None: its nanosec invalid, or its time more than STAMP_WINDOW from the clock."""
        try:
            cv.check_time_field(stamp, "header.stamp")
        except ValueError as exc:
            return str(exc)
        off = t - self._now()
        if abs(off) > STAMP_WINDOW:
            return (f"stamped {abs(off):.1f} s {'ahead of' if off > 0 else 'behind'} the "
                    f"clock (more than {STAMP_WINDOW} s)")
        return None

    def odom_callback(self, msg):
        t = cv.from_stamp(msg.header.stamp, self.epoch_ns)
        try:
            if msg.header.frame_id != self.p["frame_id"]:
                raise ValueError(f"frame_id {cv.brief(msg.header.frame_id)} is not "
                                 f"{self.p['frame_id']!r}")
            reason = self._stamp_problem(msg.header.stamp, t)
            if reason:
                raise ValueError(reason)
            v = cv.odometry_values(msg)
        except ValueError as exc:
            self._ignore("/object/odom", exc)
            return
        self.odom = (t, v)
        run = self.run
        if run is not None and run.state == "settling" and run.settle is not None:
            if run.settle.update(t, v["dx"], v["dy"], v["dphi"]):
                run.final_pose = [v["x"], v["y"], v["phi"]]
                self._judge(run, settled=True)

    def contact_callback(self, msg):
        try:
            c = _json_object(msg.data)
            for key in ("mode", "surface"):
                if not isinstance(c.get(key, ""), str):
                    raise ValueError(f"{key} {cv.brief(c[key])} is not a string")
            if c.get("stamp") is not None:
                _check_stamp(c["stamp"])
        except ValueError as exc:
            self._ignore("/object/contact", exc)
            return
        c = {**c, "mode": c.get("mode", "")[:80], "surface": c.get("surface", "")[:80]}
        self.contact = c
        run = self.run
        if run is not None:
            key = [c["mode"], c["surface"]]
            if not run.modes or run.modes[-1][1:] != key:
                stamp = c.get("stamp")
                t = (stamp - self.epoch_ns) * 1e-9 if stamp else self._now()
                run.modes.append([round(t - run.t_start, 4)] + key)
                if "slip" in key[0]:
                    if len(run.slips) < MAX_SLIPS:
                        run.slips.append(run.modes[-1])
                    else:
                        run.slips_dropped += 1

    # ------------------------------------------------------------------ services
    def execute_callback(self, request, response):
        self._await_decoded()
        self._apply_intake()
        self._take_measurements()
        now = self._now()
        refusal = self._why_not_execute(now)
        if refusal:
            return self._answer(response, False, {"error": refusal})
        traj = self.plan["traj"]
        info = self.infos.get(self.plan["stamp"], {})
        preempted = None
        if self.run is not None and self.run.state in ACTIVE:
            preempted = self.run
            t_h = now + self.p["handover_delay"]
            brake = self._brake_from(t_h)
            rest = float(brake.theta[-1])
            self._finish(preempted, False, "preempted by a new /executor/execute")
            reason = check_start(traj, rest, 0.0, self.p["start_tolerance_theta"],
                                 self.p["start_tolerance_dtheta"])
            if reason:
                return self._answer(response, False, {
                    "error": f"new plan refused: {reason} (the arm brakes to rest there)",
                    "preempted_run": preempted.id, "rest_theta": rest,
                    "brake_time": brake.duration})
            # on the setpoint grid, as a fresh run starts (the servo steps lie on it too)
            t_start = cv.on_grid(t_h + brake.duration + 0.05, self.epoch_ns,
                                 1.0 / self.p["rate"], up=True)
            self.schedule.take_over(t_start, traj, "plan")
        else:
            # on the setpoint grid of absolute time (the driver's servo steps lie on it too),
            # so that a plan meets the servo steps in the same phase on every run
            t_start = cv.on_grid(now + max(self.p["start_delay"], self.p["lookahead"]),
                                 self.epoch_ns, 1.0 / self.p["rate"], up=True)
            self.schedule = CommandSchedule(t_start, traj, "plan")
            self.next_t = t_start
        t_end = t_start + traj.duration
        if abs(traj.dtheta[-1]) > 1e-6:  # never leave the arm moving at the plan's end
            self.schedule.take_over(t_end, brake_profile(
                self.arm, float(traj.theta[-1]), float(traj.dtheta[-1]),
                object_load(self.arm, traj.dtheta[-1], traj.ddtheta[-1], traj.effort[-1]),
                self.p["brake_fraction"], dt=1.0 / self.p["rate"]), "brake")
        self.runs += 1
        goal = info.get("goal_pose")
        if goal is None and self.plan["stamp"] in self.paths:
            path = self.paths[self.plan["stamp"]]
            goal = [float(path["x"][-1]), float(path["y"][-1]), float(path["phi"][-1])]
        self.run = Run(id=self.runs, task=str(info.get("task", "")),
                       plan_stamp=self.plan["stamp"], t_start=t_start, t_plan_end=t_end,
                       goal=goal, feedforward=bool(self.p["feedforward"]))
        if self.contact is not None:
            self.run.modes.append([0.0, self.contact.get("mode", ""),
                                   self.contact.get("surface", "")])
        self.get_logger().info(f"run {self.run.id} ({self.run.task or 'plan'}): starts in "
                               f"{t_start - now:.3f} s, {traj.duration:.3f} s long")
        self.diagnostics_callback()
        return self._answer(response, True, {
            "run": self.run.id, "task": self.run.task, "plan_stamp": self.plan["stamp"],
            "start_stamp": cv.stamp_ns(cv.to_stamp(t_start, self.epoch_ns)),
            "starts_in": t_start - now, "duration": traj.duration,
            "preempted_run": preempted.id if preempted else None, "goal_pose": goal})

    def _why_not_execute(self, now):
        if self.plan is None:
            if self.plan_error:
                return (f"no plan: the latest message was refused, {self.plan_error} "
                        "(publish a valid plan or call /planner/plan/<task>)")
            return ("no plan: nothing received on /planner/trajectory (call "
                    "/planner/plan/<task> first)")
        if self.joint_state is None:
            return "no /joint_states received from the drive"
        age = now - self.joint_state[4]
        if age > self.p["joint_state_timeout"]:
            return (f"/joint_states is {age:.2f} s old (joint_state_timeout "
                    f"{self.p['joint_state_timeout']} s): is the drive running?")
        if (self.run is not None and self.run.state == "stopping") or (
                self.run is None and self.next_t is not None):
            return "busy: a safe stop is in progress; execute again once the arm is at rest"
        traj = self.plan["traj"]
        problems = check_limits(self.arm, traj, self.p["limit_tolerance"])
        if problems:
            return "plan breaks the motor limits: " + "; ".join(problems)
        if self.run is None or self.run.state not in ACTIVE:
            _, theta, dtheta, _, _ = self.joint_state
            reason = check_start(traj, theta, dtheta, self.p["start_tolerance_theta"],
                                 self.p["start_tolerance_dtheta"])
            if reason:
                return reason + " (reset the drive or plan from the arm's state)"
        return None

    def abort_callback(self, request, response):
        run = self.run
        if run is None or run.state not in ACTIVE:
            return self._answer(response, False, {"error": "nothing to abort: no execution "
                                                           "is running"})
        if run.state == "stopping":
            return self._answer(response, False, {"error": f"run {run.id} is already "
                                                           "stopping", "run": run.id})
        if run.state == "settling":
            self._finish(run, False, "aborted by /executor/abort while the object settled")
            return self._answer(response, True, {"aborted_run": run.id, "brake_time": 0.0})
        brake = self._safe_stop("aborted by /executor/abort")
        return self._answer(response, True, {"aborted_run": run.id,
                                             "rest_theta": float(brake.theta[-1]),
                                             "brake_time": brake.duration})

    @staticmethod
    def _answer(response, success, body):
        response.success = bool(success)
        response.message = cv.json_line(body)
        return response

    # ------------------------------------------------------------------ safe stop
    def _brake_from(self, t_h):
        """Replace the command from t_h on by a brake to rest from the commanded state."""
        theta, dtheta, ddtheta, effort = self.schedule.sample(t_h)
        tau_obj = object_load(self.arm, dtheta, ddtheta, effort) \
            if self.schedule.label_at(t_h) == "plan" else 0.0
        brake = brake_profile(self.arm, theta, dtheta, tau_obj, self.p["brake_fraction"],
                              dt=1.0 / self.p["rate"])
        self.schedule.take_over(t_h, brake, "brake")
        if self.next_t is None or self.next_t > t_h:
            self.next_t = t_h
        return brake

    def _safe_stop(self, reason):
        run = self.run
        brake = self._brake_from(self._now() + self.p["handover_delay"])
        run.state = "stopping"
        run.stop_reason = reason
        self.get_logger().warning(f"run {run.id}: safe stop: {reason}")
        self.diagnostics_callback()
        return brake

    # ------------------------------------------------------------------ streaming
    def _take_measurements(self):
        """Bring /joint_states and /object/odom up to date (dynmanip_ros.queues)."""
        take_pending(self.joint_state_sub, self.joint_state_callback)
        take_pending(self.odom_sub, self.odom_callback)

    def stream_callback(self):
        self._apply_intake()
        self._take_measurements()
        now = self._now()
        if self.schedule is not None and self.next_t is not None:
            lag = self.arm.motor.torque_lag if self.p["lag_compensation"] else 0.0
            pts = self.schedule.setpoints(self.next_t, now + self.p["lookahead"],
                                          1.0 / self.p["rate"], lag)
            feedforward = self.run.feedforward if self.run is not None \
                else self.p["feedforward"]
            for sp in pts:
                if not feedforward:
                    sp = dataclasses.replace(sp, effort=0.0)
                self.command_pub.publish(cv.setpoint_to_msg(sp, self.joint, self.epoch_ns))
            if pts:
                late = sum(sp.t < now for sp in pts)
                if self.run is not None:
                    self.run.sent += len(pts)
                    self.run.sent_late += late
                self.next_t = pts[-1].t + 1e-6
            if self.next_t > self.schedule.end:
                self.next_t = None  # everything sent; the drive holds the last setpoint
        self._update_run(now)

    def _update_run(self, now):
        run = self.run
        if run is None:
            return
        if run.state == "running" and now > max(run.t_plan_end, self.schedule.end):
            run.state = "settling"
            run.deadline = now + self.p["settle_timeout"]
            run.settle = SettleDetector(self.p["settle_window"], self.p["settle_speed"],
                                        self.p["settle_rate"])
            if run.goal is None:  # nothing to judge the object by: tracking alone
                self._judge(run, settled=False)
        elif run.state == "settling" and now > run.deadline:
            if self.odom is not None:
                run.final_pose = [self.odom[1]["x"], self.odom[1]["y"], self.odom[1]["phi"]]
            self._judge(run, settled=False)
        elif run.state == "stopping" and now > self.schedule.end + 0.1:
            self._finish(run, False, run.stop_reason)

    def _judge(self, run, settled):
        if run.goal is None:
            self._finish(run, True, "executed (no object goal to judge against)")
            return
        if run.final_pose is None:
            self._finish(run, False, "no /object/odom received: cannot judge the object")
            return
        dist, dang = pose_error(run.final_pose, run.goal)
        ok_pos = dist <= self.p["goal_tolerance_position"]
        ok_ang = abs(dang) <= self.p["goal_tolerance_angle"]
        # a slip is a failure, except a grazing one within RELEASE_WINDOW of a planned
        # release (there the brake's torque lag lets the normal force vanish a moment before
        # the palm falls away) or within TOUCHDOWN_WINDOW of a planned touchdown (a face
        # planned to land flat meets the arm one corner first, which may slide before the
        # face lands; the same window as the replay judgement's, docs/design-notes.md); the
        # goal check below still judges the outcome
        info = self.infos.get(run.plan_stamp, {})
        excused = ([(r, RELEASE_WINDOW) for r in info.get("releases", [])]
                   + [(t, TOUCHDOWN_WINDOW) for t in info.get("touchdowns", [])])
        slipped = [m for m in run.slips
                   if not any(abs(float(m[0]) - t) <= w for t, w in excused)]
        if run.slips_dropped and not slipped:  # too many slips to have kept: not excused
            slipped = [run.slips[-1]]
        if ok_pos and ok_ang and settled and not slipped:
            self._finish(run, True, f"object at the goal: {dist * 100:.2f} cm, "
                                    f"{math.degrees(dang):+.2f} deg", dist, dang)
            return
        why = []
        if not settled:
            why.append(f"the object did not settle within {self.p['settle_timeout']} s")
        if not ok_pos or not ok_ang:
            why.append(f"object missed the goal by {dist * 100:.2f} cm and "
                       f"{math.degrees(dang):+.2f} deg (tolerance "
                       f"{self.p['goal_tolerance_position'] * 100:.1f} cm, "
                       f"{math.degrees(self.p['goal_tolerance_angle']):.1f} deg)")
        if slipped:
            why.append(f"the object slipped at t={slipped[0][0]:.3f} s")
        self._finish(run, False, "; ".join(why), dist, dang)

    def _finish(self, run, success, reason, dist=None, dang=None):
        run.state = "done"
        sent = max(run.sent, 1)
        result = {
            "run": run.id, "task": run.task, "plan_stamp": run.plan_stamp,
            "success": bool(success), "reason": reason,
            "tracking_error": {"peak": run.stats.peak, "rms": run.stats.rms,
                               "samples": run.stats.n},
            "setpoints": {"sent": run.sent, "sent_late": run.sent_late,
                          "late_share": run.sent_late / sent},
            "object": {"final_pose": run.final_pose, "goal_pose": run.goal,
                       "position_error": dist, "angle_error": dang},
            "contact_modes": list(run.modes)[-20:],
            "feedforward": run.feedforward,
        }
        self.last_result = result
        if self.run is run:
            self.run = None
        self.result_pub.publish(cv.string_msg(result))
        text = (f"run {run.id} ({run.task or 'plan'}): {'success' if success else 'FAILED'}: "
                f"{reason}; tracking peak {run.stats.peak:.4f} rad, rms {run.stats.rms:.4f} rad")
        if success:  # (rclpy wants one severity per logging call site)
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self.diagnostics_callback()

    # ------------------------------------------------------------------ diagnostics
    def diagnostics_callback(self):
        run = self.run
        values = {"state": run.state if run else "idle",
                  "plan_stamp": self.plan["stamp"] if self.plan else 0,
                  "plan_duration": self.plan["traj"].duration if self.plan else 0.0,
                  "rejected_plans": self.rejected_plans, "plan_error": self.plan_error,
                  "ignored": dict(self.ignored), "last_ignored": self.last_ignored,
                  "runs": self.runs}
        if run is not None:
            now = self._now()
            span = max(run.t_plan_end - run.t_start, 1e-9)
            values.update({"run": run.id, "task": run.task,
                           "progress": min(max((now - run.t_start) / span, 0.0), 1.0),
                           "tracking_error": run.stats.last,
                           "tracking_error_peak": run.stats.peak,
                           "tracking_error_rms": run.stats.rms,
                           "setpoints_sent": run.sent, "setpoints_sent_late": run.sent_late})
            level = "warn" if run.state == "stopping" else "ok"
            message = (f"run {run.id} ({run.task or 'plan'}) {run.state}"
                       + (f": {run.stop_reason}" if run.stop_reason else ""))
        elif self.last_result is not None:
            res = self.last_result
            values["last_result"] = cv.json_line(res)
            level = "ok" if res["success"] else "error"
            message = (f"idle; run {res['run']} ({res['task'] or 'plan'}) "
                       f"{'succeeded' if res['success'] else 'FAILED'}: {res['reason']}")
        else:
            level, message = ("warn", self.plan_error) if self.plan_error else ("ok", "idle")
        self.diag_pub.publish(cv.diagnostic_array(self.get_clock().now().to_msg(),
                                                  "dynmanip/executor", "nsk_arm", level,
                                                  message, values))


def main(args=None):
    spin_node(ExecutorNode, args)


if __name__ == "__main__":
    main()
