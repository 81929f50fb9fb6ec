"""The simulated NSK direct-drive arm (DESIGN sections 7 and 8): node ``nsk_driver``.

A fixed-step servo loop (``servo_rate``, default 1 kHz) that never depends on the timer
being punctual: each time the timer fires, the simulation advances in fixed steps until it
has caught up with the clock (after a stall it replays the missed steps; beyond
``max_catch_up`` it skips ahead and says so on /diagnostics).  Each step samples the
setpoint buffer at the step's own time, applies PD plus the setpoint's feed-forward, and
integrates the motor with its "true" parameters (``*_scale`` times the nominal ones of
config/arm.yaml) and the hybrid object simulator with the true friction ``mu_true``.

Setpoints come one per message on /nsk_driver/command, each stamped with the time it
applies (:mod:`dynmanip_core.execution` describes the buffer).  Malformed ones are refused
and counted, never applied.  When the newest setpoint lies more than ``command_timeout`` in
the past while it still asks for motion, the stream has stopped: the drive brakes to rest
within ``brake_fraction`` of its peak torque, holds, and reports the fault.

Publishes /joint_states, /object/odom, /object/contact and /diagnostics; serves
/nsk_driver/reset/<task> for every task and sequence of config/tasks.yaml.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from dynmanip_core.config import load_library
from dynmanip_core.execution import (Setpoint, SetpointBuffer, brake_profile, servo_torque)
from dynmanip_core.model import Task
from dynmanip_core.motor import MotorState
from dynmanip_core.simulator import ObjectSimulator

from . import conversions as cv
from .qos import COMMAND_QOS, CONTACT_QOS
from .queues import take_pending
from .params import NSK_DRIVER, ParamCache, declare_config_dir, load_node_defaults
from .spin import spin_node


def true_arm(arm, scale: dict):
    """The arm with its 'true' motor: nominal parameters times the scale factors."""
    motor = dataclasses.replace(
        arm.motor,
        rotor_inertia=arm.motor.rotor_inertia * scale["inertia_scale"],
        peak_torque=arm.motor.peak_torque * scale["peak_torque_scale"],
        viscous=arm.motor.viscous * scale["viscous_scale"],
        coulomb=arm.motor.coulomb * scale["coulomb_scale"],
        torque_lag=arm.motor.torque_lag * scale["torque_lag_scale"])
    return dataclasses.replace(arm, link_inertia=arm.link_inertia * scale["inertia_scale"],
                               motor=motor)


def first_task(library, name: str) -> Task:
    """The task whose initial state a reset to ``name`` (task or sequence) means."""
    if name in library.tasks:
        return library.tasks[name]
    seq = library.sequences[name]
    for step in seq.steps:
        if isinstance(step, str):
            return library.tasks[step]
    raise ValueError(f"sequence {name!r} has no task step")


CHUNK = 0.02  # s of simulated time per servo timer call at most (timer_period's upper bound)
# a setpoint whose speed, effort or acceleration exceeds this many times the motor's speed
# limit, its peak torque or the bare arm's acceleration at peak torque is refused: a plan
# that passes the executor's limit check stays well inside (its feed-forward within 2 %)
COMMAND_SLACK = 1.5

SCALES = ("inertia_scale", "viscous_scale", "coulomb_scale", "torque_lag_scale",
          "peak_torque_scale")


class NskDriverNode(Node):
    """Simulated NSK arm: servo loop, motor, object simulator, safety stop."""

    def __init__(self, **kwargs):
        super().__init__("nsk_driver", **kwargs)
        self.config_dir = declare_config_dir(self)
        self.library = load_library(self.config_dir)
        defaults = load_node_defaults("nsk_driver", self.config_dir)
        defaults.setdefault("mu_true", float(self.library.world.mu_true))
        self.p = ParamCache(self, [s for s in NSK_DRIVER if s.name != "config_dir"], defaults,
                            extra_check=self._check_param, on_change=self._params_changed)
        self.joint = self.p["joint_name"]
        self.dt = 1.0 / self.p["servo_rate"]
        self.epoch_ns = self.get_clock().now().nanoseconds
        self.rng = np.random.default_rng(self.p["odom_noise_seed"])

        self.arm = true_arm(self.library.arm, self.p.values)
        self.motor = MotorState(self.arm.motor, self.arm.inertia, 0.0, 0.0)
        self.sim = None
        self.sim_running = False  # the object waits, as placed, for the first motion
        self.sim_args = None
        self.sim_error = ""  # why the object's simulation stopped (it stays frozen till a reset)
        self.stream_start = math.inf
        self.task_name = ""
        # simulation time, s since epoch, on the servo grid of absolute time (the executor
        # starts every run on it, so a plan meets the servo steps in the same phase each run)
        self.t = cv.on_grid(self._now(), self.epoch_ns, self.dt)
        self.reset_t = -math.inf  # when the last reset took effect (setpoints before it refused)
        self.step_error = ""
        self.buffer = SetpointBuffer(Setpoint(self.t, 0.0, 0.0, 0.0, 0.0))
        self.mode = "hold"  # hold | stream | fault_brake | fault_hold
        self.brake = None
        self.brake_t0 = 0.0
        self.fault = ""
        self.counts = {"received": 0, "rejected": 0, "late": 0, "late_wall": 0, "superseded": 0,
                       "ignored_after_fault": 0, "faults": 0, "steps": 0,
                       "max_steps_per_tick": 0, "skipped_time": 0.0, "max_behind": 0.0}
        self.last_rejection = ""
        self.margins = collections.deque(maxlen=5000)  # stamp - clock at arrival, s
        self.peak_torque_seen = 0.0
        self.contact_key = None
        self.last_contact_pub = -math.inf
        self.next_state = self.t
        self.next_odom = self.t
        self.last_why = ""  # the reason of the object's latest mode change
        self.step_events = []  # the object's mode changes in the current servo step

        self.joint_pub = self.create_publisher(JointState, "/joint_states", 50)
        self.odom_pub = self.create_publisher(Odometry, "/object/odom", 50)
        self.contact_pub = self.create_publisher(String, "/object/contact", CONTACT_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.command_sub = self.create_subscription(JointTrajectory, "/nsk_driver/command",
                                                    self.command_callback, COMMAND_QOS)
        self.reset_services = []
        for name in list(self.library.tasks) + list(self.library.sequences):
            self.reset_services.append(self.create_service(
                Trigger, f"/nsk_driver/reset/{name}",
                lambda req, resp, name=name: self.reset_callback(name, req, resp)))
        self.servo_timer = self.create_timer(self.p["timer_period"], self.servo_callback)
        self.diag_timer = self.create_timer(self.p["diagnostics_period"],
                                            self.diagnostics_callback)
        if self.p["initial_task"]:
            self._reset_to(self.p["initial_task"])
        self.get_logger().info(
            f"nsk_driver: servo {self.p['servo_rate']:.0f} Hz, kp {self.p['kp']}, "
            f"kd {self.p['kd']}, mu_true {self.p['mu_true']}, "
            f"{len(self.reset_services)} reset services")

    # ------------------------------------------------------------------ parameters
    def _check_param(self, name, value):
        if name == "initial_task" and value and value not in self.library.tasks \
                and value not in self.library.sequences:
            return (f"initial_task {value!r} is not a task or sequence of config/tasks.yaml; "
                    f"known: {', '.join(sorted(self.library.tasks))}")
        if name == "mu_true" and not value > 0:
            return f"mu_true must be > 0 (the object's true friction coefficient), got {value}"
        return None

    def _params_changed(self, names):
        if any(n in SCALES for n in names):
            self.arm = true_arm(self.library.arm, self.p.values)
            self.motor.motor = self.arm.motor
            self.motor.inertia = self.arm.inertia
        if "timer_period" in names:
            self.servo_timer.timer_period_ns = int(self.p["timer_period"] * 1e9)
            self.servo_timer.reset()
        if "diagnostics_period" in names:
            self.diag_timer.timer_period_ns = int(self.p["diagnostics_period"] * 1e9)
            self.diag_timer.reset()
        if "odom_noise_seed" in names:
            self.rng = np.random.default_rng(self.p["odom_noise_seed"])

    # ------------------------------------------------------------------ time
    def _now(self) -> float:
        return (self.get_clock().now().nanoseconds - self.epoch_ns) * 1e-9

    def _stamp(self, t):
        return cv.to_stamp(t, self.epoch_ns)

    # ------------------------------------------------------------------ commands
    def command_callback(self, msg):
        self.counts["received"] += 1
        try:
            sp = cv.msg_to_setpoint(msg, self.joint, self.epoch_ns)
            lo, hi = self.arm.theta_limits
            if not lo <= sp.theta <= hi:
                raise ValueError(f"position {sp.theta:.4f} rad outside the joint limits "
                                 f"[{lo}, {hi}]")
            motor = self.arm.motor
            for what, value, limit, unit in (
                    ("velocity", sp.dtheta, motor.max_speed, "rad/s"),
                    ("effort", sp.effort, motor.peak_torque, "N m"),
                    ("acceleration", sp.ddtheta, motor.peak_torque / self.arm.inertia,
                     "rad/s^2")):
                if abs(value) > COMMAND_SLACK * limit:
                    raise ValueError(f"{what} {value:.4g} {unit} beyond {COMMAND_SLACK:g} x the "
                                     f"motor's {limit:.4g} {unit}")
            if sp.t > self.t + 10.0:
                raise ValueError(f"stamped {sp.t - self.t:.1f} s ahead of the drive's clock "
                                 "(more than 10 s)")
            if sp.t < self.t - 1.0:
                raise ValueError(f"stamped {self.t - sp.t:.1f} s in the past")
            if sp.t < self.reset_t:
                raise ValueError(f"stamped {self.reset_t - sp.t:.3f} s before the last reset "
                                 f"(a setpoint of the stream before it)")
        except ValueError as exc:
            self.counts["rejected"] += 1
            self.last_rejection = str(exc)[:300]
            self.get_logger().warning(f"rejected setpoint: {exc}", throttle_duration_sec=1.0)
            return
        if self.mode == "fault_brake" or (self.mode == "fault_hold" and sp.t < self.t):
            # after a stream stopped, only a fresh stream (stamped ahead) resumes motion
            self.counts["ignored_after_fault"] += 1
            return
        if sp.t < self.t:  # the servo loop already passed its stamp: applied late
            self.counts["late"] += 1
        now = self._now()
        if sp.t < now:  # taken after its stamp by the wall clock (stricter)
            self.counts["late_wall"] += 1
        self.margins.append(sp.t - now)
        self.counts["superseded"] += self.buffer.push(sp)
        if self.mode != "stream":
            self.mode = "stream"
            self.stream_start = sp.t
            self.fault = ""
            self.peak_torque_seen = 0.0

    # ------------------------------------------------------------------ servo loop
    def servo_callback(self):
        # Setpoints that arrived since the last call go into the buffer before the loop
        # steps past their stamps (dynmanip_ros.queues).
        take_pending(self.command_sub, self.command_callback)
        now = self._now()
        # how far the simulation is behind the clock when the loop gets the interpreter back
        self.counts["max_behind"] = max(self.counts["max_behind"], now - self.t)
        if now - self.t > self.p["max_catch_up"]:
            skipped = now - self.t - self.dt
            self.counts["skipped_time"] += skipped
            self.get_logger().warning(f"servo loop stalled {skipped:.3f} s; skipping ahead")
            self.t = cv.on_grid(now - self.dt, self.epoch_ns, self.dt)
            self.next_state = max(self.next_state, self.t)
            self.next_odom = max(self.next_odom, self.t)
        # At most CHUNK of simulated time per call: after a stall the catch-up continues on
        # the next call (the timer is due again at once), and the setpoints that queued
        # meanwhile are taken in between.
        n = 0
        n_max = max(int(CHUNK / self.dt), 1)
        while self.t + self.dt <= now and n < n_max:
            try:
                self._step()
            except (ValueError, TypeError, ArithmeticError, RuntimeError) as exc:
                # never let a step take the node down: fault, say why; a reset recovers
                self.step_error = f"servo step failed at t={self.t:.3f} s: {exc}"
                self.get_logger().error(self.step_error, throttle_duration_sec=1.0)
                self.t += self.dt
                self.mode = "fault_hold"
                self.fault = self.step_error
            n += 1
        self.counts["steps"] += n
        self.counts["max_steps_per_tick"] = max(self.counts["max_steps_per_tick"], n)

    def _step(self):
        # One fixed step from self.t to t: the setpoint and the state are both taken at the
        # step's start (zero-order hold of the command over the step), except that a step the
        # stream samples on both sides (a brake, a release) takes effect at its own time: the
        # servo step is split there, so the command's step is not held back to the next tick
        # (up to 1 ms late, which moves a release and what the object does after it).
        t0 = self.t
        t = t0 + self.dt
        self.step_events = []
        if self.mode == "fault_brake":
            tb = t0 - self.brake_t0
            sp = self.brake.sample(tb)
            if tb >= self.brake.duration:
                self.mode = "fault_hold"
                th = float(self.brake.theta[-1])
                self.buffer.clear(Setpoint(t0, th, 0.0, 0.0, float(self.brake.effort[-1])))
            cuts = []
        else:
            cuts = self.buffer.steps_between(t0, t)
            sp = self.buffer.sample(t0)
            newest = self.buffer.newest
            if self.mode == "stream" and newest is not None \
                    and sp[4] > self.p["command_timeout"]:
                cuts = []
                if newest.at_rest:
                    self.mode = "hold"  # the stream ended at rest: hold there, no fault
                else:
                    self._start_fault_brake(t0, newest)
                    sp = self.brake.sample(0.0)
        if self.sim is not None and not self.sim_running and not self.sim_error \
                and self.mode == "stream" and t0 >= self.stream_start:
            self._start_object(t0)
        for ta, tb in zip([t0] + cuts, cuts + [t]):
            if ta > t0:
                sp = self.buffer.sample(ta)
            self._advance(ta, tb - ta, sp)
        self.t = t
        self._publish_outputs(t)

    def _advance(self, t0, h, sp):
        """Motor and object from t0 over h (s) under setpoint ``sp``."""
        tau_cmd = servo_torque(sp, self.motor.theta, self.motor.dtheta, self.p["kp"],
                               self.p["kd"])
        tau_obj = self.sim.load_torque if self.sim_running else 0.0
        theta0, dtheta0 = self.motor.theta, self.motor.dtheta
        ddtheta = self.motor.step(tau_cmd, h, tau_obj)
        self.peak_torque_seen = max(self.peak_torque_seen, abs(self.motor.tau_act))
        if self.sim_running:
            try:  # the object sees the arm move from its state at the step's start
                events = self.sim.step(h, theta0, dtheta0, ddtheta)
            except (RuntimeError, ValueError, TypeError, ArithmeticError) as exc:
                # never let the object model take the servo loop down: freeze the object
                self.sim_running = False
                self.sim_error = f"object simulation stopped at t={t0 + h:.3f} s: {exc}"
                self.get_logger().error(self.sim_error)
                events = []
            if events:
                self.step_events.extend(events)
                self.last_why = str(events[-1].why)

    def _world_surfaces(self):
        return tuple(getattr(self.library.world, "surfaces", ()) or ())

    def _start_object(self, t0):
        """Start simulating the object at the first motion after a reset.

        Until then the object rests as the reset placed it (supported by whatever the task
        describes, e.g. the snatch's shelf, which the simulator does not model): its
        simulation begins from the initial contact with the arm's state at t0."""
        cls, obj, mu_true, contact = self.sim_args
        try:
            self.sim = cls(self.arm, obj, mu_true, contact, self.motor.theta,
                           self.motor.dtheta, t0=t0, world_surfaces=self._world_surfaces(),
                           max_substep=self.p["object_substep"])
        except (RuntimeError, ValueError, TypeError, ArithmeticError) as exc:
            self.sim_error = f"object simulation could not start at t={t0:.3f} s: {exc}"
            self.get_logger().error(self.sim_error)
            return
        self.sim_running = True

    def _start_fault_brake(self, t, newest):
        self.counts["faults"] += 1
        tau_obj = self.sim.load_torque if self.sim_running else 0.0
        self.brake = brake_profile(self.arm, self.motor.theta, self.motor.dtheta, tau_obj,
                                   self.p["brake_fraction"], dt=self.dt)
        self.brake_t0 = t
        self.mode = "fault_brake"
        self.fault = (f"command stream stopped: newest setpoint (t={newest.t:.3f} s, "
                      f"{newest.dtheta:+.3f} rad/s) is {t - newest.t:.3f} s old at t={t:.3f} s; "
                      f"braking from {self.motor.dtheta:+.3f} rad/s to rest in "
                      f"{self.brake.duration:.3f} s")
        self.get_logger().error(self.fault)
        self.diagnostics_callback()

    # ------------------------------------------------------------------ outputs
    def _publish_outputs(self, t):
        if t >= self.next_state:
            self.next_state = max(self.next_state + 1.0 / self.p["state_rate"], t)
            self.joint_pub.publish(cv.joint_state_msg(self.joint, self._stamp(t),
                                                      self.motor.theta, self.motor.dtheta,
                                                      self.motor.tau_act))
        if self.sim is None:
            return
        if t >= self.next_odom:
            self.next_odom = max(self.next_odom + 1.0 / self.p["odom_rate"], t)
            state = dict(self.sim.state())
            sp, sa = self.p["odom_noise_position"], self.p["odom_noise_angle"]
            if sp > 0 or sa > 0:
                noise = self.rng.standard_normal(3)
                state["x"] += sp * noise[0]
                state["y"] += sp * noise[1]
                state["phi"] += sa * noise[2]
            self.odom_pub.publish(cv.odometry_msg(
                state, self._stamp(t), self.p["frame_id"], self.p["object_frame_id"],
                max(sp, 1e-4), max(sa, 1e-3), max(sp, 1e-4) * self.p["odom_rate"],
                max(sa, 1e-3) * self.p["odom_rate"]))
        # every change of this step, at its own time: a slip that ends within the step
        # (a grazing slip, a bounce) is a failure the executor must hear of, which the
        # step's final mode does not show
        for ev in self.step_events:
            key = (str(ev.to_mode), str(ev.surface))
            if key != self.contact_key:
                self._publish_contact(ev.t, key, str(ev.why))
        key = (str(self.sim.mode), str(self.sim.surface))
        if key != self.contact_key or t - self.last_contact_pub >= self.p["contact_period"]:
            self._publish_contact(t, key)

    def _publish_contact(self, t, key, why=None):
        self.contact_key = key
        self.last_contact_pub = t
        if why is None:
            why = self.last_why
        self.contact_pub.publish(cv.string_msg(
            {"mode": key[0], "surface": key[1], "t": t, "stamp": cv.stamp_ns(self._stamp(t)),
             "why": why}))

    def diagnostics_callback(self):
        c = self.counts
        received = max(c["received"] - c["rejected"], 1)
        if not (math.isfinite(self.motor.theta) and math.isfinite(self.motor.dtheta)):
            level, message = "error", (f"arm state not finite (theta {self.motor.theta}, "
                                       f"dtheta {self.motor.dtheta}); reset the drive")
        elif self.mode in ("fault_brake", "fault_hold"):
            level, message = "error", f"FAULT: {self.fault}"
        elif self.sim_error:
            level, message = "error", self.sim_error
        elif c["rejected"] and self.last_rejection:
            level, message = "warn", (f"{self.mode}; {c['rejected']} malformed setpoints "
                                      f"rejected, last: {self.last_rejection}")
        else:
            level, message = "ok", {"hold": "holding", "stream": "tracking setpoints"}[self.mode]
        values = {
            "mode": self.mode, "t": self.t, "theta": self.motor.theta,
            "dtheta": self.motor.dtheta, "torque": self.motor.tau_act,
            "peak_torque_seen": self.peak_torque_seen,
            "torque_limit": self.arm.motor.peak_torque,
            "setpoints_received": c["received"], "setpoints_rejected": c["rejected"],
            "setpoints_late": c["late"], "late_share": c["late"] / received,
            "setpoints_late_wall": c["late_wall"],
            "arrival_margin_min": min(self.margins) if self.margins else None,
            "arrival_margin_p01": (float(np.percentile(self.margins, 1))
                                   if self.margins else None),
            "setpoints_superseded": c["superseded"],
            "setpoints_ignored_after_fault": c["ignored_after_fault"],
            "last_rejection": self.last_rejection, "faults": c["faults"],
            "fault": self.fault, "buffered": len(self.buffer), "servo_steps": c["steps"],
            "max_steps_per_tick": c["max_steps_per_tick"], "skipped_time": c["skipped_time"],
            "max_behind": c["max_behind"],
            "task": self.task_name, "mu_true": self.p["mu_true"],
            "object_error": self.sim_error,
            "object_mode": str(self.sim.mode) if self.sim is not None else "",
            "object_surface": str(self.sim.surface) if self.sim is not None else "",
        }
        values.update({k: self.p[k] for k in SCALES})
        self.diag_pub.publish(cv.diagnostic_array(self._stamp(self.t), "dynmanip/nsk_driver",
                                                  "nsk_arm", level, message, values))

    # ------------------------------------------------------------------ reset
    def reset_callback(self, name, request, response):
        newest = self.buffer.newest
        if self.mode == "stream" and newest is not None and newest.t > self.t:
            response.success = False
            response.message = cv.json_line({
                "error": f"busy: a command stream is running (setpoints up to "
                         f"{newest.t - self.t:.3f} s ahead); abort it before a reset"})
            return response
        try:
            info = self._reset_to(name)
        except Exception as exc:  # a simulator that refuses the state: say why, keep serving
            self.get_logger().error(f"reset to {name!r} failed: {exc}")
            response.success = False
            response.message = cv.json_line({"error": f"reset to {name!r} failed: {exc}"})
            return response
        response.success = True
        response.message = cv.json_line(info)
        return response

    def _reset_to(self, name):
        task = first_task(self.library, name)
        obj = self.library.objects[task.object]
        th0, dth0 = float(task.initial_theta), float(task.initial_dtheta)
        arm = true_arm(self.library.arm, self.p.values)
        sim = ObjectSimulator(arm, obj, self.p["mu_true"], task.contact, th0, dth0,
                              t0=self.t, world_surfaces=self._world_surfaces(),
                              max_substep=self.p["object_substep"])  # may refuse: then
        self.arm = arm  # nothing has changed
        self.sim_args = (ObjectSimulator, obj, self.p["mu_true"], task.contact)
        self.sim = sim
        self.sim_running = False
        self.sim_error = ""
        self.task_name = name
        self.motor = MotorState(self.arm.motor, self.arm.inertia, th0, dth0)
        self.buffer.clear(Setpoint(self.t, th0, dth0, 0.0, 0.0))
        self.mode = "hold"
        self.fault = ""
        self.step_error = ""
        self.reset_t = self.t
        self.brake = None
        self.peak_torque_seen = 0.0
        self.margins.clear()
        self.last_why = ""
        self.contact_key = None
        self.next_odom = self.t
        state = sim.state()
        self.get_logger().info(f"reset to {name!r}: theta {th0} rad, object {task.object} "
                               f"({state.get('mode')}), mu_true {self.p['mu_true']}")
        return {"reset": name, "task": task.name, "object": task.object, "theta": th0,
                "dtheta": dth0, "mu_true": self.p["mu_true"],
                "object_state": {k: state[k] for k in ("x", "y", "phi") if k in state},
                "mode": str(state.get("mode", "")), "stamp": cv.stamp_ns(self._stamp(self.t))}


def main(args=None):
    spin_node(NskDriverNode, args)


if __name__ == "__main__":
    main()
