"""Messages <-> core records, once, at the node boundary (STYLE item 3).

Only message packages are imported here (no rclpy), so the conversions are testable without a
ROS graph.  Conventions:

* Times: a node keeps its own epoch (``epoch_ns``, a ROS time in nanoseconds) and works in
  float seconds since it; :func:`to_stamp` / :func:`from_stamp` convert.  Executor and driver
  share the ROS clock, so a stamp means the same instant to both.
* ``/planner/trajectory`` (JointTrajectory): one joint; ``header.stamp`` identifies the plan
  (the same stamp is on ``/planner/object_path`` and ``/planner/plan_info``); point k carries
  theta, dtheta, ddtheta and the feed-forward torque at ``time_from_start`` t_k.
* ``/planner/object_path`` (Path): pose k of the predicted object trajectory is stamped
  ``header.stamp + t_k``; its yaw is the object angle phi.
* ``/nsk_driver/command`` (JointTrajectory): exactly one joint and one point with one
  position, velocity, acceleration and effort each; it applies at
  ``header.stamp + time_from_start`` (the executor sends time_from_start = 0).
"""
from __future__ import annotations

import json
import math

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped, Quaternion
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from dynmanip_core.execution import Setpoint
from dynmanip_core.model import rot
from dynmanip_core.plan import ArmTrajectory, grid_with_steps, plain

LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN,
          "error": DiagnosticStatus.ERROR, "stale": DiagnosticStatus.STALE}


# ---------------------------------------------------------------------------------------
# time and JSON

def to_stamp(t: float, epoch_ns: int) -> Time:
    """ROS Time of local time t (s since the node's epoch)."""
    ns = int(epoch_ns) + int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def on_grid(t: float, epoch_ns: int, period: float, up: bool = False) -> float:
    """Local time t (s since the node's epoch) moved onto the grid of absolute time whose
    instants are whole multiples of ``period`` (s) since the clock's zero: back to the one at
    or before t, or with ``up`` on to the one at or after it.  Nodes with different epochs
    meet on the same grid (the executor starts runs on it, the driver steps its servo on it)."""
    step_ns = round(period * 1e9)
    t_ns = int(epoch_ns) + (math.ceil(t * 1e9) if up else round(t * 1e9))
    t_ns += (-t_ns) % step_ns if up else -(t_ns % step_ns)
    return (t_ns - int(epoch_ns)) * 1e-9


def stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def check_time_field(value, field: str) -> None:
    """ValueError naming ``field`` when a ROS Time or Duration's nanosec is not below 1e9
    (it would read as whole extra seconds)."""
    if not 0 <= int(value.nanosec) < 1_000_000_000:
        raise ValueError(f"{field}.nanosec is {int(value.nanosec)}; it must be below 1e9")


def brief(value, limit: int = 80) -> str:
    """repr(value), cut to ``limit`` characters (a refusal that names hostile input must not
    carry all of it into the log and every diagnostics message)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def from_stamp(stamp, epoch_ns: int) -> float:
    """Local time (s since the node's epoch) of a ROS Time."""
    return (stamp_ns(stamp) - int(epoch_ns)) * 1e-9


def duration_msg(t: float) -> Duration:
    ns = int(round(t * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def duration_s(d) -> float:
    return int(d.sec) + int(d.nanosec) * 1e-9


def json_line(obj) -> str:
    """One line of JSON (numpy values made plain, NaN/inf as null)."""
    return json.dumps(plain(obj, digits=9), separators=(",", ":"), allow_nan=False)


def string_msg(obj) -> String:
    return String(data=json_line(obj))


# ---------------------------------------------------------------------------------------
# quaternions (rotation about z only)

def yaw_quaternion(phi: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(phi / 2), w=math.cos(phi / 2))


def quaternion_yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# ---------------------------------------------------------------------------------------
# the planned arm trajectory

def arm_to_joint_trajectory(arm: ArmTrajectory, joint: str, rate: float, stamp: Time,
                            frame_id: str = "") -> JointTrajectory:
    """Sample a plan's arm trajectory at ``rate`` (Hz) from its start, plus its exact end and
    both sides of every step of its acceleration (:attr:`ArmTrajectory.steps`), so that the
    executor, interpolating the points, still sees a step there."""
    if not rate > 0:
        raise ValueError(f"trajectory rate must be > 0 Hz, got {rate}")
    T = arm.duration
    n = int(math.floor(T * rate + 1e-9))
    t = np.arange(n + 1) / rate
    if T - t[-1] > 1e-9:
        t = np.append(t, T)
    t = grid_with_steps(t, arm.step_sides - arm.t[0])
    th, dth, ddth, eff = arm.sample(arm.t[0] + t)
    msg = JointTrajectory()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.joint_names = [joint]
    pts = []
    for k in range(len(t)):
        p = JointTrajectoryPoint()
        p.positions = [float(th[k])]
        p.velocities = [float(dth[k])]
        p.accelerations = [float(ddth[k])]
        p.effort = [float(eff[k])]
        p.time_from_start = duration_msg(float(t[k]))
        pts.append(p)
    msg.points = pts
    return msg


MAX_PLAN_POINTS = 200_000  # 400 s at the planner's 500 Hz: the shipped plans have a few 1000
MAX_PLAN_STEPS = 2_000  # acceleration steps (point pairs 1 us apart): a plan has a few


def joint_trajectory_to_arm(msg: JointTrajectory, joint: str) -> ArmTrajectory:
    """The arm trajectory in a planned JointTrajectory; ValueError naming what is wrong."""
    if len(msg.points) > MAX_PLAN_POINTS:
        raise ValueError(f"trajectory has {len(msg.points)} points; at most {MAX_PLAN_POINTS}")
    if list(msg.joint_names) != [joint]:
        raise ValueError(f"trajectory joint_names {brief(list(msg.joint_names))} != "
                         f"[{joint!r}]")
    if len(msg.points) < 2:
        raise ValueError(f"trajectory has {len(msg.points)} points; need at least 2")
    cols = {"positions": [], "velocities": [], "accelerations": [], "effort": []}
    t = []
    for k, p in enumerate(msg.points):
        for name, col in cols.items():
            v = getattr(p, name)
            if len(v) != 1:
                raise ValueError(f"trajectory point {k}: {name} has {len(v)} values; need 1")
            col.append(v[0])
        check_time_field(p.time_from_start, f"trajectory point {k}: time_from_start")
        t.append(duration_s(p.time_from_start))
    arr = {k: np.array(v, dtype=float) for k, v in cols.items()}
    t = np.array(t)
    for name, a in arr.items():
        if not np.all(np.isfinite(a)):
            raise ValueError(f"trajectory {name} holds non-finite values")
    if np.any(np.diff(t) <= 0):
        raise ValueError("trajectory time_from_start must increase strictly")
    steps = int(np.count_nonzero(np.diff(t) < 1e-5))
    if steps > MAX_PLAN_STEPS:
        raise ValueError(f"trajectory has {steps} acceleration steps (points less than 10 us "
                         f"apart); at most {MAX_PLAN_STEPS}")
    return ArmTrajectory(t=t - t[0], theta=arr["positions"], dtheta=arr["velocities"],
                         ddtheta=arr["accelerations"], effort=arr["effort"],
                         phase=[""] * len(t))


# ---------------------------------------------------------------------------------------
# the predicted object path

def object_to_path(obj, stamp: Time, frame_id: str, max_poses: int = 2000) -> Path:
    """nav_msgs/Path of an ObjectTrajectory; pose k stamped stamp + t_k (decimated to at
    most ``max_poses``, always keeping the last)."""
    n = len(obj.t)
    idx = np.unique(np.append(np.linspace(0, n - 1, min(n, max_poses)).round().astype(int),
                              n - 1))
    base = stamp_ns(stamp)
    t0 = float(obj.t[0])
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    poses = []
    for k in idx:
        ps = PoseStamped()
        ns = base + int(round((float(obj.t[k]) - t0) * 1e9))
        ps.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        ps.header.frame_id = frame_id
        ps.pose.position.x = float(obj.x[k])
        ps.pose.position.y = float(obj.y[k])
        ps.pose.orientation = yaw_quaternion(float(obj.phi[k]))
        poses.append(ps)
    msg.poses = poses
    return msg


def path_to_samples(msg: Path) -> dict:
    """{'t' (s from the path's stamp), 'x', 'y', 'phi' (unwrapped)} arrays of a Path;
    ValueError when a position or an orientation is not finite."""
    base = stamp_ns(msg.header.stamp)
    t = np.array([(stamp_ns(p.header.stamp) - base) * 1e-9 for p in msg.poses])
    x = np.array([p.pose.position.x for p in msg.poses])
    y = np.array([p.pose.position.y for p in msg.poses])
    q = np.array([(p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z,
                   p.pose.orientation.w) for p in msg.poses])
    for name, a in (("x", x), ("y", y), ("orientation", q)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"path {name} holds non-finite values")
    phi = np.unwrap(np.array([quaternion_yaw(p.pose.orientation) for p in msg.poses]))
    return {"t": t, "x": x, "y": y, "phi": phi}


# ---------------------------------------------------------------------------------------
# setpoints on /nsk_driver/command

def setpoint_to_msg(sp: Setpoint, joint: str, epoch_ns: int) -> JointTrajectory:
    msg = JointTrajectory()
    msg.header.stamp = to_stamp(sp.t, epoch_ns)
    msg.joint_names = [joint]
    p = JointTrajectoryPoint()
    p.positions = [sp.theta]
    p.velocities = [sp.dtheta]
    p.accelerations = [sp.ddtheta]
    p.effort = [sp.effort]
    msg.points = [p]
    return msg


def msg_to_setpoint(msg: JointTrajectory, joint: str, epoch_ns: int) -> Setpoint:
    """The setpoint in a command message; ValueError naming what is malformed."""
    names = list(msg.joint_names)
    if names != [joint]:
        raise ValueError(f"joint_names {brief(names)} != [{joint!r}]")
    if len(msg.points) != 1:
        raise ValueError(f"{len(msg.points)} points; a command carries exactly 1")
    p = msg.points[0]
    values = {}
    for name in ("positions", "velocities", "accelerations", "effort"):
        v = getattr(p, name)
        if len(v) != 1:
            raise ValueError(f"{name} has {len(v)} values; need exactly 1 (one joint)")
        values[name] = float(v[0])
        if not math.isfinite(values[name]):
            raise ValueError(f"{name}[0] is {values[name]} (not finite)")
    if stamp_ns(msg.header.stamp) == 0:
        raise ValueError("header.stamp is zero; a command must be stamped with the time it "
                         "applies")
    check_time_field(msg.header.stamp, "header.stamp")
    check_time_field(p.time_from_start, "time_from_start")
    t = from_stamp(msg.header.stamp, epoch_ns) + duration_s(p.time_from_start)
    return Setpoint(t, values["positions"], values["velocities"], values["accelerations"],
                    values["effort"])


# ---------------------------------------------------------------------------------------
# driver outputs

def joint_state_msg(joint: str, stamp: Time, theta: float, dtheta: float,
                    effort: float) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = [joint]
    msg.position = [float(theta)]
    msg.velocity = [float(dtheta)]
    msg.effort = [float(effort)]
    return msg


def joint_state_values(msg: JointState, joint: str):
    """(theta, dtheta, effort) of ``joint`` in a JointState (effort NaN when the message has
    none); ValueError when the joint, its position or its velocity is absent or not
    finite."""
    names = list(msg.name)
    if joint not in names:
        raise ValueError(f"joint {joint!r} not in JointState names {brief(names)}")
    k = names.index(joint)
    if len(msg.position) <= k or len(msg.velocity) <= k:
        raise ValueError(f"JointState has {len(msg.position)} positions and "
                         f"{len(msg.velocity)} velocities for {len(names)} names; joint "
                         f"{joint!r} needs both")
    theta, vel = float(msg.position[k]), float(msg.velocity[k])
    if not (math.isfinite(theta) and math.isfinite(vel)):
        raise ValueError(f"joint {joint!r}: position {theta} and velocity {vel} must be "
                         f"finite")
    eff = float(msg.effort[k]) if len(msg.effort) > k else float("nan")
    return theta, vel, eff


def odometry_msg(state: dict, stamp: Time, frame_id: str, child_frame_id: str,
                 sigma_position: float, sigma_angle: float, sigma_speed: float,
                 sigma_rate: float) -> Odometry:
    """Object pose and twist in W (the twist in the world frame, as the header's frame)."""
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose.position.x = float(state["x"])
    msg.pose.pose.position.y = float(state["y"])
    msg.pose.pose.orientation = yaw_quaternion(float(state["phi"]))
    msg.twist.twist.linear.x = float(state["dx"])
    msg.twist.twist.linear.y = float(state["dy"])
    msg.twist.twist.angular.z = float(state["dphi"])
    big = 1e6  # z, roll and pitch are not estimated (planar motion)
    pc = [0.0] * 36
    tc = [0.0] * 36
    for i, v in enumerate([sigma_position, sigma_position, big, big, big, sigma_angle]):
        pc[7 * i] = v * v if v < big else big
    for i, v in enumerate([sigma_speed, sigma_speed, big, big, big, sigma_rate]):
        tc[7 * i] = v * v if v < big else big
    msg.pose.covariance = pc
    msg.twist.covariance = tc
    return msg


def odometry_values(msg: Odometry) -> dict:
    """{'x', 'y', 'phi', 'dx', 'dy', 'dphi'} of an Odometry (phi in (-pi, pi]); ValueError
    when one of them, or the orientation, is not finite."""
    p, tw = msg.pose.pose, msg.twist.twist
    q = p.orientation
    if not all(math.isfinite(v) for v in (q.x, q.y, q.z, q.w)):
        raise ValueError("odometry orientation holds non-finite values")
    out = {"x": p.position.x, "y": p.position.y, "phi": quaternion_yaw(p.orientation),
           "dx": tw.linear.x, "dy": tw.linear.y, "dphi": tw.angular.z}
    bad = [k for k, v in out.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"odometry {', '.join(bad)} not finite")
    return out


# ---------------------------------------------------------------------------------------
# diagnostics

def diagnostic_array(stamp: Time, name: str, hardware_id: str, level: str, message: str,
                     values: dict) -> DiagnosticArray:
    st = DiagnosticStatus()
    st.level = LEVELS[level]
    st.name = name
    st.hardware_id = hardware_id
    st.message = message
    st.values = [KeyValue(key=str(k), value=v if isinstance(v, str) else json_line(v))
                 for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [st]
    return arr


def level_name(level) -> str:
    for k, v in LEVELS.items():
        if v == level:
            return k
    return "unknown"


def diagnostic_values(status: DiagnosticStatus) -> dict:
    """The key/value pairs of a DiagnosticStatus (JSON values decoded where they parse)."""
    out = {}
    for kv in status.values:
        try:
            out[kv.key] = json.loads(kv.value)
        except ValueError:
            out[kv.key] = kv.value
    return out


# ---------------------------------------------------------------------------------------
# RViz markers

def _polygon_marker(ns, mid, stamp, frame_id, pts, color, width=0.005):
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.ns = ns
    m.id = mid
    m.type = Marker.LINE_STRIP
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = width
    m.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
    m.points = [Point(x=float(p[0]), y=float(p[1]), z=0.0) for p in pts]
    return m


def plan_markers(arm, obj, plan, stamp: Time, frame_id: str) -> MarkerArray:
    """The arm's outline at the plan's start and end, the object's outline at its start and
    goal, and the path of the object's centre of mass."""
    arr = MarkerArray()
    clear = Marker()
    clear.action = Marker.DELETEALL
    arr.markers.append(clear)
    outline = np.asarray(arm.outline())
    closed = np.vstack([outline, outline[:1]])
    for mid, th, color in ((0, plan.arm.theta[0], (0.5, 0.5, 0.5, 0.6)),
                           (1, plan.arm.theta[-1], (0.2, 0.4, 1.0, 0.9))):
        pts = closed @ rot(float(th)).T
        arr.markers.append(_polygon_marker("arm", mid, stamp, frame_id, pts, color))
    if obj is not None and plan.object is not None and len(plan.object.t):
        verts = np.asarray(obj.vertices)
        vclosed = np.vstack([verts, verts[:1]])
        o = plan.object
        poses = [(0, o.x[0], o.y[0], o.phi[0], (1.0, 0.6, 0.0, 0.6))]
        goal = (plan.goal or {}).get("pose")
        last = goal if goal is not None else (o.x[-1], o.y[-1], o.phi[-1])
        poses.append((1, last[0], last[1], last[2], (0.0, 0.8, 0.2, 0.9)))
        for mid, x, y, phi, color in poses:
            pts = vclosed @ rot(float(phi)).T + np.array([x, y])
            arr.markers.append(_polygon_marker("object", mid, stamp, frame_id, pts, color))
        path = np.stack([o.x, o.y], 1)
        if len(path) > 500:
            path = path[np.linspace(0, len(path) - 1, 500).round().astype(int)]
        arr.markers.append(_polygon_marker("object_path", 0, stamp, frame_id, path,
                                           (1.0, 1.0, 0.0, 0.8), 0.002))
    return arr
