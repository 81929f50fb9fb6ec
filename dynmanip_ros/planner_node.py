"""The planner node (DESIGN section 8): node ``planner``.

Loads the task library (config/tasks.yaml of ``config_dir``) and serves one std_srvs/Trigger
``/planner/plan/<name>`` per task and per sequence.  Task fields can be overridden through
parameters ``tasks.<task>.<field>`` (``initial_theta``, ``initial_dtheta``, ``mu_max``,
``mu_fixed`` (0 = mu is free), ``knots``, ``samples``, ``contact.s`` and, for a catch,
``goal.theta``, ``goal.s``, ``goal.psi``), each declared with its range and checked by the
planner's own ``apply_overrides`` before it is accepted; a value equal to the config's
leaves the task as configured.

Planning runs in a worker process (parameter ``plan_process``, default true;
:class:`dynmanip_core.plan_worker.PlanWorker`), driven from a worker thread: the service
callback is a coroutine that awaits it, so the node's executor (single- or multi-threaded)
keeps answering parameters and publishing diagnostics while it plans, and nodes sharing this
process (the one-process bring-up's driver and executor) keep the interpreter lock.  With
``plan_process: false`` the plan runs in the thread itself.  A second request during a plan
is answered at once with ``success: false`` and a "busy" message.  A
successful plan is published, all stamped with the same ``header.stamp``, on the latched
/planner/trajectory (arm motion at ``trajectory_rate`` with feed-forward effort),
/planner/object_path, /planner/plan_info (one line of JSON: task, mu, goal pose, phases)
and /planner/markers.  The Trigger answer is one line of JSON with the plan's figures, or
the reason it failed.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import threading
import time
import traceback
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path as PathMsg
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from dynmanip_core.config import load_library
from dynmanip_core.model import CatchGoal
from dynmanip_core.plan_worker import PlanCancelledError, PlanWorker

from . import conversions as cv
from .params import PLANNER, ParamCache, ParamSpec, declare_config_dir, load_node_defaults
from .qos import LATCHED
from .spin import spin_node


class PlanCancelled(Exception):
    """Raised from the planner's progress callback to stop a plan (node shutting down)."""


def override_specs(library, task) -> list:
    """(ParamSpec, task field path, config value) for each overridable field of a task."""
    arm = library.arm
    lo, hi = task.theta_limits or arm.theta_limits
    vmax = arm.motor.max_speed
    pre = f"tasks.{task.name}."
    out = [
        (ParamSpec(pre + "initial_theta", float, f"{task.name}: initial arm angle, rad",
                   (lo, hi)), "initial_theta", float(task.initial_theta)),
        (ParamSpec(pre + "initial_dtheta", float, f"{task.name}: initial arm speed, rad/s",
                   (-vmax, vmax)), "initial_dtheta", float(task.initial_dtheta)),
        (ParamSpec(pre + "mu_max", float, f"{task.name}: largest friction coefficient the "
                   "plan may need", (1e-3, 100.0)), "mu_max", float(task.mu_max)),
        (ParamSpec(pre + "mu_fixed", float, f"{task.name}: plan with this fixed friction "
                   "coefficient; 0 = mu is a design variable", (0.0, 100.0)), "mu_fixed",
         float(task.mu_fixed) if task.mu_fixed is not None else 0.0),
        (ParamSpec(pre + "knots", int, f"{task.name}: B-spline knots", (4, 30)), "knots",
         int(task.knots)),
        (ParamSpec(pre + "samples", int, f"{task.name}: constraint samples per phase",
                   (2, 1000)), "samples", int(task.samples)),
        (ParamSpec(pre + "contact.s", float, f"{task.name}: initial contact position along "
                   f"surface {task.contact.surface!r}, m",
                   (0.0, arm.surface(task.contact.surface).length)), "contact.s",
         float(task.contact.s)),
    ]
    if isinstance(task.goal, CatchGoal):
        g = task.goal
        out += [
            (ParamSpec(pre + "goal.theta", float, f"{task.name}: catching arm angle, rad",
                       (lo, hi)), "goal.theta", float(g.theta)),
            (ParamSpec(pre + "goal.s", float, f"{task.name}: landing position along surface "
                       f"{g.surface!r}, m", (0.0, arm.surface(g.surface).length)), "goal.s",
             float(g.s)),
            (ParamSpec(pre + "goal.psi", float, f"{task.name}: object angle to the surface "
                       "at landing, rad", (-2 * math.pi, 2 * math.pi)), "goal.psi",
             float(g.psi)),
        ]
    # a range always admits the configured value itself
    widened = []
    for spec, path, value in out:
        lo, hi = spec.range
        if not lo <= value <= hi:
            spec = dataclasses.replace(spec, range=(min(lo, value), max(hi, value)))
        widened.append((spec, path, value))
    return widened


def overrides_from(entries, values: dict) -> dict:
    """{field path: value} of the task-override parameters whose value in ``values``
    (parameter name -> value; absent: the config's) differs from the config's; ``entries``
    (parameter name, field path, config value), as :func:`override_specs` gives them.  A
    ``mu_fixed`` of 0 means mu is free (None)."""
    out = {}
    for pname, path, default in entries:
        value = values.get(pname, default)
        if value != default:
            out[path] = None if (path == "mu_fixed" and value == 0.0) else value
    return out


def plan_dir_problem(value: str):
    """Why ``value`` cannot be the folder plans are saved in (it, or the nearest folder above
    it that exists, must be a writable folder), or None.  Empty: plans are not saved."""
    if not value:
        return None
    from dynmanip_core.resources import folder_problem
    return folder_problem(Path(value).expanduser())


class PlannerNode(Node):
    """Plans tasks on request and publishes the plans."""

    def __init__(self, **kwargs):
        super().__init__("planner", **kwargs)
        self.config_dir = declare_config_dir(self)
        self.library = load_library(self.config_dir)
        self.overridable = {}  # parameter name -> (task name, field path, config value)
        self.p = ParamCache(self, [s for s in PLANNER if s.name != "config_dir"],
                            load_node_defaults("planner", self.config_dir),
                            extra_check=self._check_param, on_change=self._params_changed)
        reason = plan_dir_problem(self.p["plan_dir"])
        if reason:
            raise ValueError(f"planner: plan_dir: {reason}")
        for task in self.library.tasks.values():
            for spec, path, value in override_specs(self.library, task):
                self.overridable[spec.name] = (task.name, path, value)
                self.p.declare(spec, value)
        self.lock = threading.Lock()
        self.planning = None  # (name, monotonic start)
        self.progress = None
        self.counts = {"plans": 0, "failed": 0, "errors": 0, "busy": 0}
        self.last = None
        self.worker = None
        self.cancel = threading.Event()
        # started now: the child imports the planner while the node comes up
        self.plan_worker = PlanWorker(self.config_dir) if self.p["plan_process"] else None

        self.trajectory_pub = self.create_publisher(JointTrajectory, "/planner/trajectory",
                                                    LATCHED)
        self.path_pub = self.create_publisher(PathMsg, "/planner/object_path", LATCHED)
        self.info_pub = self.create_publisher(String, "/planner/plan_info", LATCHED)
        self.marker_pub = self.create_publisher(MarkerArray, "/planner/markers", LATCHED)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.plan_group = ReentrantCallbackGroup()
        self.names = list(self.library.tasks) + list(self.library.sequences)
        for name in self.names:
            self.create_service(Trigger, f"/planner/plan/{name}",
                                functools.partial(self.plan_callback, name),
                                callback_group=self.plan_group)
        self.diag_timer = self.create_timer(self.p["diagnostics_period"],
                                            self.diagnostics_callback)
        self.get_logger().info(f"planner: {len(self.names)} plan services: "
                               f"{', '.join(self.names)}")

    # ------------------------------------------------------------------ overrides
    def _overrides(self, name, changed=None) -> dict:
        """The task's overrides: parameters whose value differs from the config's."""
        values = dict(self.p.values)
        if changed:
            values[changed[0]] = changed[1]
        return overrides_from([(p, path, default) for p, (task, path, default)
                               in self.overridable.items() if task == name], values)

    def _check_param(self, name, value):
        if name == "plan_dir":
            reason = plan_dir_problem(value)
            return f"plan_dir: {reason}" if reason else None
        if name not in self.overridable or name not in self.p.values:
            return None
        task_name = self.overridable[name][0]
        from dynmanip_core.planner import apply_overrides, check_task_setup
        try:
            task = apply_overrides(self.library.tasks[task_name],
                                   self._overrides(task_name, (name, value)))
            # the task's geometry as the planner will set it up (contact spans, roll range)
            check_task_setup(self.library, task)
        except (ValueError, KeyError, TypeError) as exc:
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            return f"{name}: {msg}"
        return None

    def _step_overrides(self, name) -> dict:
        """For a sequence: its steps' task overrides, {task: overrides}, which its plan does
        not apply (each step starts where the carry before it ends, as the config says)."""
        if name not in self.library.sequences:
            return {}
        steps = [s for s in self.library.sequences[name].steps if isinstance(s, str)]
        return {t: o for t in dict.fromkeys(steps) if (o := self._overrides(t))}

    def _params_changed(self, names):
        if "diagnostics_period" in names:
            self.diag_timer.timer_period_ns = int(self.p["diagnostics_period"] * 1e9)
            self.diag_timer.reset()

    # ------------------------------------------------------------------ planning
    async def plan_callback(self, name, request, response):
        # The plan is computed in a worker thread; this coroutine awaits it, so the node's
        # executor keeps serving parameters, diagnostics and the other services meanwhile.
        if not self.lock.acquire(blocking=False):
            busy_name, t0 = self.planning or ("?", time.monotonic())
            self.counts["busy"] += 1
            return self._answer(response, False, {
                "task": name, "busy": True,
                "error": f"busy: planning {busy_name!r} for {time.monotonic() - t0:.2f} s; "
                         "ask again when it has finished"})
        try:
            self.planning = (name, time.monotonic())
            self.progress = None
            self.diagnostics_callback()
            done = Future(executor=self.executor)
            done.add_done_callback(lambda _: None)  # wakes the executor when it completes

            def work():
                try:
                    answer, error = self._plan(name, response), None
                except Exception as exc:  # handed to the awaiting callback
                    answer, error = None, exc
                if self.cancel.is_set():
                    return  # shutting down: nobody waits for the answer any more
                try:
                    if error is None:
                        done.set_result(answer)
                    else:
                        done.set_exception(error)
                except Exception:  # the executor went away meanwhile
                    pass

            self.worker = threading.Thread(target=work, name=f"planner-{name}", daemon=True)
            self.worker.start()
            return await done
        finally:
            self.planning = None
            self.lock.release()
            if not self.cancel.is_set():
                self.diagnostics_callback()

    def destroy_node(self):
        worker = self.worker
        self.cancel.set()  # in process, the running plan stops after its current start
        if self.plan_worker is not None:
            self.plan_worker.cancel()  # a worker process is stopped at once
        if worker is not None and worker.is_alive():
            self.get_logger().info("shutting down: waiting for the running plan to stop")
            worker.join(timeout=120.0)
        if self.plan_worker is not None:
            self.plan_worker.close()
        return super().destroy_node()

    def _plan(self, name, response):
        overrides = self._overrides(name) if name in self.library.tasks else {}
        t0 = time.perf_counter()
        try:
            if self.plan_worker is not None:
                result = self.plan_worker.plan(name, overrides or None,
                                               progress=self._progress_callback,
                                               cancel_check=self._cancel_check,
                                               workers=self.p["plan_workers"])
            else:
                from dynmanip_core.planner import plan as plan_fn
                result = plan_fn(self.library, name, overrides or None,
                                 progress=self._progress_callback,
                                 workers=self.p["plan_workers"])
        except (PlanCancelled, PlanCancelledError) as exc:
            return self._answer(response, False, {"task": name, "error": f"cancelled: {exc}"})
        except (ValueError, KeyError) as exc:
            self.counts["errors"] += 1
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            return self._answer(response, False, {"task": name, "error": str(msg),
                                                  "overrides": overrides})
        except Exception as exc:  # report it, keep serving
            self.counts["errors"] += 1
            remote = getattr(exc, "remote_traceback", "")
            self.get_logger().error(f"planning {name!r} raised:\n{traceback.format_exc()}"
                                    + (f"\nin the worker process:\n{remote}" if remote
                                       else ""))
            return self._answer(response, False, {
                "task": name, "error": f"internal planner error: {type(exc).__name__}: {exc}"})
        elapsed = time.perf_counter() - t0
        solver = result.solver or {}
        figures = {"task": name, "plan_time": elapsed, "solver_time": solver.get("time"),
                   "starts": solver.get("starts"),
                   "feasible_starts": solver.get("feasible_starts"),
                   "iterations": solver.get("iterations"),
                   "evaluations": solver.get("evaluations"), "overrides": overrides}
        if not result.success or result.arm is None:
            self.counts["failed"] += 1
            self.last = {"task": name, "success": False, "reason": result.message}
            return self._answer(response, False, {**figures, "success": False,
                                                  "reason": result.message})
        stamp = self.get_clock().now().to_msg()
        info = self._publish(name, result, stamp)
        self.counts["plans"] += 1
        self.last = {"task": name, "success": True, "mu": result.mu, "plan_time": elapsed}
        plan_file, saved = None, {}
        if self.p["plan_dir"]:
            try:
                plan_file = str(result.save(Path(self.p["plan_dir"]).expanduser()
                                            / f"{name}.json"))
            except (OSError, ValueError, TypeError) as exc:  # planned and published: say so
                saved = {"plan_file_error": f"not saved to plan_dir: {exc}"}
                self.get_logger().error(f"plan of {name!r} {saved['plan_file_error']}")
        ignored = self._step_overrides(name)
        if ignored:
            saved["step_overrides_not_applied"] = ignored
        return self._answer(response, True, {**saved,
            **figures, "success": True, "mu": result.mu, "duration": result.arm.duration,
            "points": info["points"], "stamp": info["stamp"], "goal_pose": info["goal_pose"],
            "phases": info["phases"], "worst_violation": (result.check or {}).get("worst"),
            "feasible": (result.check or {}).get("feasible"), "plan_file": plan_file})

    def _cancel_check(self):
        if self.cancel.is_set():
            raise PlanCancelled("the planner node is shutting down")

    def _progress_callback(self, run=None, *args, **kwargs):
        self._cancel_check()
        if isinstance(run, dict):
            self.progress = {k: run.get(k) for k in ("task", "start", "kind", "iterations",
                                                     "mu", "feasible", "time")}
        else:
            self.progress = {"progress": str(run)}

    def _publish(self, name, result, stamp):
        frame = self.p["frame_id"]
        traj = cv.arm_to_joint_trajectory(result.arm, self.p["joint_name"],
                                          self.p["trajectory_rate"], stamp, frame)
        goal = (result.goal or {}).get("pose")
        if goal is None and result.object is not None and len(result.object.t):
            goal = [float(v) for v in result.object.final_pose]
        info = {"task": name, "stamp": cv.stamp_ns(stamp), "mu": result.mu,
                "duration": result.arm.duration, "goal_pose": goal,
                "phases": [p.get("name", p.get("mode", "")) if isinstance(p, dict) else str(p)
                           for p in (result.phases or [])],
                "parts": list(result.parts or []), "points": len(traj.points),
                # planned release instants (a contact phase handing over to flight)
                "releases": [float(a["end"]) for a, b in zip(result.phases or [],
                                                             (result.phases or [])[1:])
                             if isinstance(a, dict) and isinstance(b, dict)
                             and a.get("mode") != "flight" and b.get("mode") == "flight"],
                # planned touchdowns (the end of a flight: a catch)
                "touchdowns": [float(a["end"]) for a in (result.phases or [])
                               if isinstance(a, dict) and a.get("mode") == "flight"]}
        self.trajectory_pub.publish(traj)
        if result.object is not None and len(result.object.t):
            self.path_pub.publish(cv.object_to_path(result.object, stamp, frame))
        self.info_pub.publish(cv.string_msg(info))
        obj_name = (self.library.tasks[name].object if name in self.library.tasks
                    else self.library.sequences[name].object)
        try:
            self.marker_pub.publish(cv.plan_markers(self.library.arm,
                                                    self.library.objects.get(obj_name),
                                                    result, stamp, frame))
        except Exception as exc:  # markers are a view; never fail a plan over them
            self.get_logger().warning(f"markers for {name!r} not published: {exc}")
        return info

    @staticmethod
    def _answer(response, success, body):
        response.success = bool(success)
        response.message = cv.json_line(body)
        return response

    # ------------------------------------------------------------------ diagnostics
    def diagnostics_callback(self):
        values = dict(self.counts)
        values["tasks"] = ",".join(self.names)
        planning = self.planning
        if planning is not None:
            values.update({"planning": planning[0],
                           "elapsed": time.monotonic() - planning[1]})
            if self.progress:
                values["progress"] = self.progress
            level, message = "ok", f"planning {planning[0]}"
        else:
            level, message = "ok", "idle"
        if self.last is not None:
            values["last_plan"] = self.last
            if planning is None and not self.last["success"]:
                level = "warn"
                message = f"idle; last plan ({self.last['task']}) failed: {self.last['reason']}"
        self.diag_pub.publish(cv.diagnostic_array(self.get_clock().now().to_msg(),
                                                  "dynmanip/planner", "nsk_arm", level,
                                                  message, values))


def main(args=None):
    spin_node(PlannerNode, args)


if __name__ == "__main__":
    main()
