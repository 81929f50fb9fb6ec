"""ROS parameters of the dynmanip nodes: one table per node, defaults from config/nodes.yaml.

Each node declares every parameter of its table with a ``ParameterDescriptor`` (description,
``FloatingPointRange`` / ``IntegerRange`` where a range applies, read-only where a change
would need a restart).  The default values live in ``config/nodes.yaml`` (DESIGN section 8:
"defaults come from config/*.yaml"), under ``<node>: ros__parameters:``, the standard ROS 2
parameter file layout, so the same file serves ``ros2 launch`` and the Python bring-up.
A value given to the node (launch file, ``--ros-args -p``, the bring-up's overrides) wins
over the file.

Changes at run time go through :class:`ParamCache`: rclpy checks the type and the range; a
spec's ``check`` refuses values that are in range but still wrong, with a reason that names
the parameter; accepted values land in ``cache.values`` for the node's callbacks to read
without a service round trip.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import yaml
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)

NODES_FILE = "nodes.yaml"
_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
          bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, Python type, description (with its unit), optional closed range
    (lo, hi), read-only flag, and an optional ``check(value) -> reason or None``."""

    name: str
    type: type
    description: str
    range: Optional[tuple] = None
    read_only: bool = False
    check: Optional[Callable] = None

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, type=_TYPES[self.type],
                                description=self.description, read_only=self.read_only)
        if self.range is not None and self.type is float:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(self.range[0]), to_value=float(self.range[1]), step=0.0)]
        elif self.range is not None and self.type is int:
            d.integer_range = [IntegerRange(from_value=int(self.range[0]),
                                            to_value=int(self.range[1]), step=1)]
        return d

    def coerce(self, value, where: str):
        """The value as this parameter's type (an int where a float is due is accepted);
        ValueError naming ``where`` otherwise."""
        if self.type is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if self.type is float and isinstance(value, float):
            return value
        if self.type is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if self.type in (bool, str) and isinstance(value, self.type):
            return value
        raise ValueError(f"{where}: parameter {self.name!r} must be a {self.type.__name__}, "
                         f"got {value!r}")

    def validate(self, value) -> Optional[str]:
        """Why ``value`` is refused (range, finiteness, ``check``); None when accepted."""
        if self.type is float and not math.isfinite(value):
            return f"{self.name} must be a finite number, got {value}"
        if self.range is not None and self.type in (float, int):
            lo, hi = self.range
            if not lo <= value <= hi:
                return f"{self.name} = {value} is outside [{lo}, {hi}]"
        if self.check is not None:
            return self.check(value)
        return None


def positive(name):
    return lambda v: None if v > 0 else f"{name} must be > 0, got {v}"


COMMON = [
    ParamSpec("config_dir", str, "folder with arm.yaml, objects.yaml, tasks.yaml, world.yaml "
              "and nodes.yaml; empty = the package's config (dynmanip_core.resources)",
              read_only=True),
    ParamSpec("joint_name", str, "name of the arm's joint in JointState and JointTrajectory",
              read_only=True,
              check=lambda v: None if v.strip() else "joint_name must not be empty"),
    ParamSpec("frame_id", str, "world frame W of poses, paths and markers", read_only=True),
    ParamSpec("diagnostics_period", float, "period of /diagnostics messages, s", (0.05, 10.0)),
]

PLANNER = COMMON + [
    ParamSpec("trajectory_rate", float, "points per second on /planner/trajectory (the "
              "executor's setpoint rate), Hz", (10.0, 5000.0)),
    ParamSpec("plan_dir", str, "folder where every successful plan is saved as "
              "<task>.json (a plan file); empty = do not save"),
    ParamSpec("plan_process", bool, "plan in a worker process (true), so that planning does "
              "not hold the interpreter lock of the nodes sharing this process; false = in "
              "a thread of this process", read_only=True),
    ParamSpec("plan_workers", int, "processes that solve a plan's starts (the planning "
              "process and plan_workers - 1 helpers, dynmanip_core.start_pool); the plan is "
              "the same for any value, only its time changes", (1, 64)),
]

EXECUTOR = COMMON + [
    ParamSpec("rate", float, "setpoint rate on /nsk_driver/command, Hz", (10.0, 5000.0)),
    ParamSpec("lookahead", float, "setpoints are sent this far ahead of their stamp, s",
              (0.0, 1.0)),
    ParamSpec("publish_period", float, "period of the streaming timer, s (its jitter does "
              "not matter as long as it stays below the lookahead)", (0.0005, 0.1)),
    ParamSpec("start_delay", float, "an execution starts this long after the request, s "
              "(at least the lookahead, so the first setpoints arrive in time)", (0.0, 5.0)),
    ParamSpec("handover_delay", float, "an abort or a pre-emption takes over the stream "
              "this long after the request, s", (0.0, 1.0)),
    ParamSpec("start_tolerance_theta", float, "largest plan-start vs measured arm angle "
              "difference accepted, rad", (0.0, 1.0)),
    ParamSpec("start_tolerance_dtheta", float, "largest plan-start vs measured arm speed "
              "difference accepted, rad/s", (0.0, 10.0)),
    ParamSpec("limit_tolerance", float, "relative slack on the motor's speed and torque "
              "limits when a plan is checked", (0.0, 0.5)),
    ParamSpec("tracking_error_limit", float, "abort (safe stop) when |commanded - measured| "
              "arm angle exceeds this, rad", (1e-4, 3.2)),
    ParamSpec("brake_fraction", float, "safe stop: brake with this fraction of the peak "
              "torque", (0.05, 1.0)),
    ParamSpec("feedforward", bool, "send the plan's feed-forward torque (false: PD alone); "
              "a change applies from the next execute"),
    ParamSpec("lag_compensation", bool, "sample the feed-forward one torque-loop time "
              "constant ahead"),
    ParamSpec("settle_window", float, "the object counts as settled after resting this "
              "long, s", (0.0, 10.0)),
    ParamSpec("settle_timeout", float, "give up waiting for the object to settle after "
              "this long past the plan's end, s", (0.0, 60.0)),
    ParamSpec("settle_speed", float, "object speed below which it is at rest, m/s",
              (0.0, 10.0)),
    ParamSpec("settle_rate", float, "object turn rate below which it is at rest, rad/s",
              (0.0, 10.0)),
    ParamSpec("goal_tolerance_position", float, "success: final object position within "
              "this of the goal, m", (0.0, 10.0)),
    ParamSpec("goal_tolerance_angle", float, "success: final object angle within this of "
              "the goal, rad", (0.0, 3.2)),
    ParamSpec("joint_state_timeout", float, "refuse to execute when /joint_states is older "
              "than this, s", (0.01, 60.0)),
]

NSK_DRIVER = COMMON + [
    ParamSpec("object_frame_id", str, "child frame of /object/odom", read_only=True),
    ParamSpec("servo_rate", float, "fixed step rate of the servo loop and simulation, Hz",
              (500.0, 20000.0), read_only=True),
    ParamSpec("timer_period", float, "period of the timer that advances the servo loop to "
              "the clock, s (each firing runs as many fixed steps as are due, 20 ms at "
              "most)", (0.0002, 0.02)),
    ParamSpec("max_catch_up", float, "after a stall longer than this the simulation skips "
              "ahead instead of replaying it, s", (0.01, 10.0)),
    ParamSpec("kp", float, "servo position gain, N m/rad", (0.0, 1e6)),
    ParamSpec("kd", float, "servo velocity gain, N m s/rad", (0.0, 1e5)),
    ParamSpec("inertia_scale", float, "true J_total / nominal (arm.yaml)", (0.1, 10.0)),
    ParamSpec("viscous_scale", float, "true viscous friction / nominal", (0.0, 10.0)),
    ParamSpec("coulomb_scale", float, "true Coulomb friction / nominal", (0.0, 10.0)),
    ParamSpec("torque_lag_scale", float, "true torque-loop time constant / nominal",
              (0.0, 10.0)),
    ParamSpec("peak_torque_scale", float, "true peak torque / nominal", (0.1, 10.0)),
    ParamSpec("mu_true", float, "true friction coefficient between object and arm (default: "
              "world.yaml); applies from the next reset", (0.0, 10.0)),
    ParamSpec("object_substep", float, "longest internal step of the object simulator, s "
              "(events are located to 1e-9 s whatever it is); applies from the next reset",
              (1e-5, 1e-3)),
    ParamSpec("command_timeout", float, "the stream has stopped when the newest setpoint is "
              "this far in the past while the arm should move; then brake to rest, s",
              (0.001, 5.0)),
    ParamSpec("brake_fraction", float, "fault stop: brake with this fraction of the peak "
              "torque", (0.05, 1.0)),
    ParamSpec("state_rate", float, "/joint_states rate, Hz", (1.0, 2000.0)),
    ParamSpec("odom_rate", float, "/object/odom rate, Hz", (1.0, 2000.0)),
    ParamSpec("contact_period", float, "/object/contact is sent on every change and at "
              "least this often, s", (0.01, 60.0)),
    ParamSpec("odom_noise_position", float, "std. dev. of noise on the object position "
              "estimate, m", (0.0, 1.0)),
    ParamSpec("odom_noise_angle", float, "std. dev. of noise on the object angle estimate, "
              "rad", (0.0, 1.0)),
    ParamSpec("odom_noise_seed", int, "seed of the estimate noise", (0, 2 ** 31 - 1)),
    ParamSpec("initial_task", str, "task whose initial state the driver starts in; empty = "
              "arm at rest at 0 rad, no object", read_only=True),
]

TABLES = {"planner": PLANNER, "executor": EXECUTOR, "nsk_driver": NSK_DRIVER}


def nodes_file(config_dir) -> Path:
    return Path(config_dir) / NODES_FILE


def load_node_defaults(node_name: str, config_dir) -> dict:
    """The ``<node_name>: ros__parameters:`` mapping of config_dir/nodes.yaml."""
    path = nodes_file(config_dir)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ValueError(f"{path}: not found (the nodes' parameter file)") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    section = data.get(node_name, {})
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters", {}),
                                                       dict):
        raise ValueError(f"{path}: {node_name}.ros__parameters must be a mapping")
    return dict(section.get("ros__parameters", {}))


def check_file(config_dir) -> list:
    """Problems of config_dir/nodes.yaml against the tables (unknown or missing keys)."""
    problems = []
    for node, table in TABLES.items():
        known = {s.name for s in table}
        values = load_node_defaults(node, config_dir)
        for key in values:
            if key not in known:
                problems.append(f"{nodes_file(config_dir)}: {node}.ros__parameters.{key}: "
                                f"unknown parameter; known: {', '.join(sorted(known))}")
    return problems


SIM_TIME_REFUSAL = ("dynmanip's nodes run on the wall clock (the simulated drive steps its "
                    "servo loop to it, and stamps every setpoint and state by it); simulated "
                    "time is not supported")


class ParamCache:
    """Declares a table of parameters on ``node`` and keeps their accepted values.

    ``defaults`` maps names to default values (from nodes.yaml); every spec needs one.
    ``extra_check(name, value) -> reason`` adds node-specific validation (e.g. against the
    loaded task library).  ``on_change(names)`` runs after values were accepted.
    """

    def __init__(self, node, specs, defaults: dict, source: str = NODES_FILE,
                 extra_check: Optional[Callable] = None,
                 on_change: Optional[Callable] = None):
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.values = {}
        self.extra_check = extra_check
        self.on_change = on_change
        for key in defaults:
            if key not in self.specs and not node.has_parameter(key):
                raise ValueError(f"{source}: {node.get_name()}.ros__parameters.{key}: unknown "
                                 f"parameter; known: {', '.join(sorted(self.specs))}")
        for spec in specs:
            if node.has_parameter(spec.name):
                continue
            if spec.name not in defaults:
                raise ValueError(f"{source}: {node.get_name()}.ros__parameters.{spec.name}: "
                                 f"missing ({spec.description})")
            self.declare(spec, defaults[spec.name], source)
        if node.has_parameter("use_sim_time") and node.get_parameter("use_sim_time").value:
            raise ValueError(f"{node.get_name()}: use_sim_time is true; {SIM_TIME_REFUSAL}")
        node.add_on_set_parameters_callback(self._validate_callback)
        node.add_post_set_parameters_callback(self._post_set_callback)

    def declare(self, spec: ParamSpec, default, source: str = NODES_FILE):
        """Declare one parameter (also used for parameters added after construction)."""
        self.specs[spec.name] = spec
        default = spec.coerce(default, f"{source}: {self.node.get_name()}.ros__parameters."
                                       f"{spec.name}")
        reason = spec.validate(default)
        if reason:
            raise ValueError(f"{source}: {self.node.get_name()}.ros__parameters.{spec.name}: "
                             f"{reason}")
        try:
            param = self.node.declare_parameter(spec.name, default, spec.descriptor())
        except Exception as exc:  # a wrongly typed override: name it
            raise ValueError(f"parameter {spec.name!r} of node {self.node.get_name()!r}: "
                             f"{exc}") from None
        value = param.value
        if spec.type is float and isinstance(value, int):
            value = float(value)
        reason = spec.validate(value) or (self.extra_check(spec.name, value)
                                          if self.extra_check else None)
        if reason:
            raise ValueError(f"parameter {spec.name!r} of node {self.node.get_name()!r}: "
                             f"{reason}")
        self.values[spec.name] = value
        return value

    def __getitem__(self, name):
        return self.values[name]

    def _validate_callback(self, params):
        for p in params:
            if p.name == "use_sim_time" and p.value is True:
                return SetParametersResult(successful=False,
                                           reason=f"use_sim_time: {SIM_TIME_REFUSAL}")
            spec = self.specs.get(p.name)
            if spec is None:
                continue
            value = p.value
            reason = None
            if spec.type is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if not isinstance(value, spec.type) or (spec.type is int and isinstance(value,
                                                                                   bool)):
                reason = (f"{p.name} must be a {spec.type.__name__}, got "
                          f"{type(p.value).__name__} {p.value!r}")
            else:
                reason = spec.validate(value)
                if reason is None and self.extra_check is not None:
                    reason = self.extra_check(p.name, value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set_callback(self, params):
        changed = []
        for p in params:
            if p.name in self.specs:
                value = p.value
                if self.specs[p.name].type is float and isinstance(value, int):
                    value = float(value)
                self.values[p.name] = value
                changed.append(p.name)
        if changed and self.on_change is not None:
            self.on_change(changed)


def declare_config_dir(node):
    """Declare ``config_dir`` first (the other defaults are read from the folder it names)
    and return the folder as a Path."""
    from dynmanip_core import resources
    spec = COMMON[0]
    value = node.declare_parameter(spec.name, "", spec.descriptor()).value
    if not isinstance(value, str):
        raise ValueError(f"parameter 'config_dir' of node {node.get_name()!r} must be a "
                         f"string, got {value!r}")
    folder = Path(value).expanduser() if value else resources.config_dir()
    if not folder.is_dir():
        raise ValueError(f"parameter 'config_dir' of node {node.get_name()!r}: {folder} is "
                         "not a folder")
    return folder
