"""Executing a plan on the arm: setpoint streams, the servo law, safe stops, judging a run.

DESIGN section 7.  The executor samples a plan at the actual clock time and streams stamped
setpoints ahead of time; the (simulated) drive applies each setpoint at its stamp from a
buffer.  Everything here is plain Python on numpy (no ROS); the nodes in ``dynmanip_ros``
only move these records in and out of messages.

Times are seconds on one clock shared by executor and drive (the ROS clock in the nodes).

Servo law of the drive, per fixed step, with the setpoint (theta_d, dtheta_d, ddtheta_d,
tau_ff) interpolated at the step's time:

    tau_cmd = tau_ff + k_p (theta_d - theta) + k_d (dtheta_d - dtheta),

then saturation and the torque-loop lag inside :class:`dynmanip_core.motor.MotorState`.

A *safe stop* brakes at constant deceleration a_b from (theta_0, dtheta_0) to rest and then
holds:

    a_b = (f tau_peak - |tau_obj|) / J_total,     T_b = |dtheta_0| / a_b,

so the torque the brake needs, J a_b - b |dtheta| - tau_c + |tau_obj| <= f tau_peak, stays
inside the limit with a margin (1 - f) tau_peak for the servo's corrections.

>>> from dynmanip_core.model import Motor, Arm
>>> m = Motor(0.15, 150.0, 10.0, 0.3, 2.0, 0.004)
>>> arm = Arm('a', 0.6, 1.2, 0.1, (-3.0, 3.0), (), m)
>>> b = brake_profile(arm, 0.0, 5.0, fraction=0.5)
>>> round(float(b.dtheta[-1]), 9), round(b.duration, 4)
(0.0, 0.05)
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from .motor import inverse_dynamics
from .plan import STEP_GAP, ArmTrajectory, check_number

# ---------------------------------------------------------------------------------------
# Execution options: one defaults table (STYLE item 7).  The nodes expose each as a ROS
# parameter with the same name; config/nodes.yaml holds the values used by the bring-up.
EXECUTION_DEFAULTS = {
    "brake_fraction": 0.8,  # safe stop: this fraction of the peak torque
    "start_tolerance_theta": 0.02,  # rad: plan start vs measured arm angle
    "start_tolerance_dtheta": 0.05,  # rad/s: plan start vs measured arm speed
    "limit_tolerance": 0.02,  # relative slack on the speed and torque limits
    "rest_speed": 1e-3,  # rad/s: a setpoint slower than this is "at rest"
}
# Most samples one call builds: beyond this a request is refused (it would run for minutes
# or exhaust memory; valid ones are far below: a 20 s plan at 5 kHz is 1e5 setpoints).
MAX_SETPOINTS = 10 ** 6
MAX_BRAKE_SAMPLES = 10 ** 7
SETPOINT_FIELDS = ("t", "theta", "dtheta", "ddtheta", "effort")


@dataclass(frozen=True)
class Setpoint:
    """One stamped setpoint: the arm state the drive should track at time ``t`` (s), with
    the feed-forward torque ``effort`` (N m)."""

    t: float
    theta: float
    dtheta: float
    ddtheta: float
    effort: float

    def __post_init__(self):
        """Every field a finite number (ValueError/TypeError naming it otherwise)."""
        try:  # cheap scalar tests: setpoints are made at the stream's rate
            ok = (math.isfinite(self.t) and math.isfinite(self.theta)
                  and math.isfinite(self.dtheta) and math.isfinite(self.ddtheta)
                  and math.isfinite(self.effort))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            for name in SETPOINT_FIELDS:
                check_number("Setpoint", name, getattr(self, name))
            raise TypeError(f"Setpoint: fields not understood: {self!r}")

    @property
    def at_rest(self) -> bool:
        return abs(self.dtheta) < EXECUTION_DEFAULTS["rest_speed"]


class SetpointBuffer:
    """Time-ordered setpoints that the drive samples at its own clock.

    * ``push`` appends a setpoint; one stamped at or before the newest buffered one
      supersedes every buffered setpoint from its stamp on (a new stream, an abort or a
      pre-emption takes over without waiting for the old one to drain).
    * ``sample(t)`` interpolates between the two setpoints around t: cubic Hermite on
      (theta, dtheta), linear on ddtheta and the feed-forward.  Before the first setpoint it
      holds the last applied state; past the newest it holds the newest setpoint's angle
      extended at its speed (a short gap between late messages costs no jump) and reports
      how long the buffer has been dry.
    """

    def __init__(self, hold: Setpoint):
        _check_setpoint("SetpointBuffer", "hold", hold)
        self._pts: list[Setpoint] = []
        self._times: list[float] = []
        self.hold = hold  # what the drive tracks when no setpoint applies

    def __len__(self):
        return len(self._pts)

    @property
    def newest(self) -> Setpoint | None:
        return self._pts[-1] if self._pts else None

    def clear(self, hold: Setpoint):
        _check_setpoint("SetpointBuffer.clear", "hold", hold)
        self._pts.clear()
        self._times.clear()
        self.hold = hold

    def push(self, sp: Setpoint) -> int:
        """Add ``sp``; returns how many buffered setpoints it superseded.  ``sp`` must be a
        :class:`Setpoint` (whose fields are finite by construction): TypeError otherwise."""
        if not isinstance(sp, Setpoint):
            _check_setpoint("SetpointBuffer.push", "sp", sp)
        superseded = 0
        if self._times and sp.t <= self._times[-1]:
            k = bisect.bisect_left(self._times, sp.t)
            superseded = len(self._times) - k
            del self._pts[k:]
            del self._times[k:]
        self._pts.append(sp)
        self._times.append(sp.t)
        return superseded

    def steps_between(self, t_a: float, t_b: float) -> list:
        """The steps a stream samples on both sides (two setpoints less than
        :data:`~dynmanip_core.plan.STEP_GAP` apart, as plans and the executor send a step of
        the acceleration and feed-forward) whose second side lies in (t_a, t_b): the times
        from which the new command holds."""
        try:
            ok = math.isfinite(t_a) and math.isfinite(t_b)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            check_number("SetpointBuffer.steps_between", "t_a", t_a, "a finite time (s)")
            check_number("SetpointBuffer.steps_between", "t_b", t_b, "a finite time (s)")
        times = self._times
        k = bisect.bisect_right(times, t_a)
        out = []
        while k < len(times) and times[k] < t_b:
            if k > 0 and times[k] - times[k - 1] < STEP_GAP:
                out.append(times[k])
            k += 1
        return out

    def sample(self, t: float) -> tuple:
        """(theta, dtheta, ddtheta, effort, dry) at time t; ``dry`` is how long (s) t lies
        past the newest setpoint (0 while t is inside the buffer or before it).  ``t`` must
        be a finite time (s)."""
        try:
            ok = math.isfinite(t)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            check_number("SetpointBuffer.sample", "t", t, "a finite time (s)")
        pts, times = self._pts, self._times
        if not pts or t < times[0]:
            h = self.hold
            return h.theta, h.dtheta, h.ddtheta, h.effort, 0.0
        k = bisect.bisect_right(times, t) - 1
        # Forget what lies wholly in the past, keeping the setpoint at or before t.
        if k > 0:
            del pts[:k]
            del times[:k]
            k = 0
        a = pts[k]
        self.hold = a
        if k + 1 >= len(pts):
            dt = t - a.t
            if a.at_rest:
                return a.theta, 0.0, 0.0, a.effort, dt
            return a.theta + a.dtheta * dt, a.dtheta, 0.0, a.effort, dt
        b = pts[k + 1]
        h = b.t - a.t
        s = (t - a.t) / h
        h00 = 2 * s ** 3 - 3 * s ** 2 + 1
        h10 = s ** 3 - 2 * s ** 2 + s
        h01 = -2 * s ** 3 + 3 * s ** 2
        h11 = s ** 3 - s ** 2
        th = h00 * a.theta + h10 * h * a.dtheta + h01 * b.theta + h11 * h * b.dtheta
        return (th, a.dtheta + s * (b.dtheta - a.dtheta), a.ddtheta + s * (b.ddtheta - a.ddtheta),
                a.effort + s * (b.effort - a.effort), 0.0)


def _check_setpoint(where, name, sp):
    if not isinstance(sp, Setpoint):
        raise TypeError(f"{where}: {name} must be a dynmanip_core.execution.Setpoint, got "
                        f"{sp!r:.60} ({type(sp).__name__})")


def servo_torque(setpoint, theta, dtheta, kp, kd, feedforward=True) -> float:
    """PD on the setpoint plus its feed-forward, N m (before saturation and lag).

    ``setpoint`` is (theta_d, dtheta_d, ddtheta_d, tau_ff, ...)."""
    theta_d, dtheta_d, _, tau_ff = setpoint[:4]
    return (tau_ff if feedforward else 0.0) + kp * (theta_d - theta) + kd * (dtheta_d - dtheta)


def brake_profile(arm, theta0: float, dtheta0: float, tau_obj: float = 0.0,
                  fraction: float = EXECUTION_DEFAULTS["brake_fraction"],
                  dt: float = 0.002) -> ArmTrajectory:
    """Safe stop from (theta0 rad, dtheta0 rad/s): constant deceleration to rest within
    ``fraction`` of the peak torque, given the object load ``tau_obj`` (N m, the torque the
    object needs, :func:`dynmanip_core.motor.inverse_dynamics`).

    Returns an :class:`ArmTrajectory` from t = 0 (phase ``brake``, then ``hold``) whose last
    sample is at rest, with feed-forward = inverse dynamics of the braking motion.

    ``dt`` (s) is the largest sample spacing: the brake's duration T is split into
    ceil(T / dt) equal steps, so a brake shorter than ``dt`` has just its two ends, the
    start and the rest at T.  From rest (dtheta0 = 0, T = 0) the profile is a hold of
    ``dt`` at theta0.

    An object load beyond the brake's share, |tau_obj| > fraction * peak torque, leaves no
    torque to brake with inside the limit.  The brake is not refused (it is the safe stop,
    and the executor and the drive pass the load they measure, which a heavy or an impacting
    object can push that far): it decelerates at the floor 0.1 * fraction * peak / J_total
    instead, and its feed-forward, J a_b + b |dtheta| + tau_c + |tau_obj|, then exceeds
    fraction * peak and may exceed the peak torque itself (:func:`check_limits` names it):
    the drive saturates, so the arm stops later than the profile says, or not at all while
    the load lasts.

    TypeError/ValueError naming the argument: theta0, dtheta0, tau_obj not finite numbers,
    ``fraction`` not in (0, 1], ``dt`` not a finite number > 0, or a brake of more than
    :data:`MAX_BRAKE_SAMPLES` samples (T / dt; a speed or a ``dt`` no arm has).
    """
    where = "brake_profile"
    check_number(where, "theta0", theta0, "a finite number (rad)")
    check_number(where, "dtheta0", dtheta0, "a finite number (rad/s)")
    check_number(where, "tau_obj", tau_obj, "a finite number (N m)")
    check_number(where, "fraction", fraction, "a number in (0, 1]", lambda v: 0.0 < v <= 1.0)
    check_number(where, "dt", dt, "a finite number > 0 (s)", lambda v: v > 0.0)
    peak = arm.motor.peak_torque
    a_b = max(fraction * peak - abs(tau_obj), 0.1 * fraction * peak) / arm.inertia
    T = abs(dtheta0) / a_b
    if not T / dt <= MAX_BRAKE_SAMPLES:
        raise ValueError(f"{where}: braking from dtheta0={dtheta0!r} rad/s at {a_b:.4g} "
                         f"rad/s^2 takes {T:.4g} s, more than {MAX_BRAKE_SAMPLES} samples of "
                         f"dt={dt!r} s")
    n = max(int(math.ceil(T / dt)), 1)
    t = np.linspace(0.0, T, n + 1) if T > 0 else np.array([0.0, dt])
    sgn = math.copysign(1.0, dtheta0) if dtheta0 != 0 else 0.0
    tt = np.minimum(t, T)
    dtheta = dtheta0 - sgn * a_b * tt
    theta = theta0 + dtheta0 * tt - 0.5 * sgn * a_b * tt ** 2
    ddtheta = np.full_like(t, -sgn * a_b)
    ddtheta[-1] = 0.0
    dtheta[-1] = 0.0
    effort = inverse_dynamics(arm, dtheta, ddtheta, tau_obj)
    phase = ["brake"] * (len(t) - 1) + ["hold"]
    return ArmTrajectory(t=t, theta=theta, dtheta=dtheta, ddtheta=ddtheta, effort=effort,
                         phase=phase)


def hold_trajectory(theta: float, effort: float = 0.0, dt: float = 0.002) -> ArmTrajectory:
    """Two samples at rest at ``theta``: holding still (finite numbers, dt > 0)."""
    check_number("hold_trajectory", "theta", theta, "a finite number (rad)")
    check_number("hold_trajectory", "effort", effort, "a finite number (N m)")
    check_number("hold_trajectory", "dt", dt, "a finite number > 0 (s)", lambda v: v > 0.0)
    return ArmTrajectory(t=[0.0, dt], theta=[theta, theta], dtheta=[0.0, 0.0],
                         ddtheta=[0.0, 0.0], effort=[effort, effort], phase=["hold", "hold"])


def check_limits(arm, traj: ArmTrajectory,
                 tolerance: float = EXECUTION_DEFAULTS["limit_tolerance"]) -> list:
    """Reasons (strings) why ``traj`` breaks the arm's joint or motor limits; [] if none."""
    problems = []
    lo, hi = arm.theta_limits
    span = (hi - lo) * 1e-3
    if traj.theta.min() < lo - span or traj.theta.max() > hi + span:
        problems.append(f"arm angle {traj.theta.min():.3f}..{traj.theta.max():.3f} rad leaves "
                        f"the joint limits [{lo}, {hi}] rad")
    vmax = arm.motor.max_speed * (1 + tolerance)
    k = int(np.argmax(np.abs(traj.dtheta)))
    if abs(traj.dtheta[k]) > vmax:
        problems.append(f"speed {traj.dtheta[k]:.3f} rad/s at t={traj.t[k]:.3f} s exceeds the "
                        f"motor limit {arm.motor.max_speed} rad/s")
    amax = arm.motor.peak_torque / arm.inertia * (1 + tolerance)
    k = int(np.argmax(np.abs(traj.ddtheta)))
    if abs(traj.ddtheta[k]) > amax:
        problems.append(f"acceleration {traj.ddtheta[k]:.1f} rad/s^2 at t={traj.t[k]:.3f} s "
                        f"exceeds what the peak torque gives the arm, "
                        f"{arm.motor.peak_torque / arm.inertia:.1f} rad/s^2")
    tmax = arm.motor.peak_torque * (1 + tolerance)
    k = int(np.argmax(np.abs(traj.effort)))
    if abs(traj.effort[k]) > tmax:
        problems.append(f"feed-forward torque {traj.effort[k]:.2f} N m at t={traj.t[k]:.3f} s "
                        f"exceeds the peak torque {arm.motor.peak_torque} N m")
    for name in ("theta", "dtheta", "ddtheta", "effort"):
        if not np.all(np.isfinite(getattr(traj, name))):
            problems.append(f"the trajectory's {name} holds non-finite values")
    return problems


def check_start(traj: ArmTrajectory, theta: float, dtheta: float,
                tol_theta: float = EXECUTION_DEFAULTS["start_tolerance_theta"],
                tol_dtheta: float = EXECUTION_DEFAULTS["start_tolerance_dtheta"]) -> str | None:
    """Why ``traj`` cannot start from the arm state (theta, dtheta); None when it can."""
    d_theta = float(traj.theta[0]) - theta
    d_dtheta = float(traj.dtheta[0]) - dtheta
    if abs(d_theta) > tol_theta:
        return (f"plan starts at theta={traj.theta[0]:.4f} rad but the arm is at "
                f"{theta:.4f} rad (difference {d_theta:+.4f}, tolerance {tol_theta})")
    if abs(d_dtheta) > tol_dtheta:
        return (f"plan starts at dtheta={traj.dtheta[0]:.4f} rad/s but the arm moves at "
                f"{dtheta:.4f} rad/s (difference {d_dtheta:+.4f}, tolerance {tol_dtheta})")
    return None


class CommandSchedule:
    """The executor's commanded motion on the shared clock: a chain of arm trajectories,
    each starting at an absolute time; after the last one ends it holds its final sample.

    ``take_over(t_h, segment)`` cuts the chain at t_h and continues with ``segment`` (whose
    own time starts at 0), which is how an abort (a brake) or a pre-emption replaces what
    was commanded after t_h.
    """

    def __init__(self, t0: float, traj: ArmTrajectory, label: str = "plan"):
        _check_segment("CommandSchedule", "t0", t0, traj, label)
        self.segments = [(float(t0), traj, label)]

    @property
    def start(self) -> float:
        return self.segments[0][0]

    @property
    def end(self) -> float:
        t0, traj, _ = self.segments[-1]
        return t0 + traj.duration

    def segment_at(self, t: float):
        check_number("CommandSchedule", "t", t, "a finite time (s)")
        for t0, traj, label in reversed(self.segments):
            if t >= t0:
                return t0, traj, label
        return self.segments[0]

    def label_at(self, t: float) -> str:
        return self.segment_at(t)[2]

    def sample(self, t: float) -> tuple:
        """(theta, dtheta, ddtheta, effort) commanded at t (held before start / after end)."""
        t0, traj, _ = self.segment_at(t)
        th, dth, ddth, eff = traj.sample(t - t0)
        return float(th), float(dth), float(ddth), float(eff)

    def take_over(self, t_h: float, segment: ArmTrajectory, label: str):
        _check_segment("CommandSchedule.take_over", "t_h", t_h, segment, label)
        self.segments = [s for s in self.segments if s[0] < t_h]
        self.segments.append((float(t_h), segment, label))

    def setpoints(self, t_from: float, t_to: float, period: float, lag: float = 0.0):
        """The setpoints stamped in [t_from, t_to]: each segment on its own grid
        t0 + k period (a segment ends where the next begins), plus the chain's end point.

        With ``lag`` (s) > 0 the feed-forward is sampled lag ahead within its segment,
        compensating a first-order torque loop of that time constant, but never across a
        step of the motion (:attr:`~dynmanip_core.plan.ArmTrajectory.steps`, e.g. the brake
        that releases a thrown object): a step is commanded at its own time, from a pair of
        setpoints on its two sides, so the drive's interpolation keeps it a step.  (Sampled
        ahead, the torque would start to fall a lag before the plan lets go of the object.)

        t_from, t_to must be finite times (s), ``period`` a finite number > 0 (s), ``lag`` a
        finite number >= 0 (s); a window of more than :data:`MAX_SETPOINTS` periods is
        refused too (TypeError/ValueError naming the argument).
        """
        where = "CommandSchedule.setpoints"
        check_number(where, "t_from", t_from, "a finite time (s)")
        check_number(where, "t_to", t_to, "a finite time (s)")
        check_number(where, "period", period, "a finite number > 0 (s)", lambda v: v > 0.0)
        check_number(where, "lag", lag, "a finite number >= 0 (s)", lambda v: v >= 0.0)
        span = min(t_to, self.end) - max(t_from, self.start)
        if span / period > MAX_SETPOINTS:
            raise ValueError(f"{where}: period={period!r} s gives {span / period:.3g} "
                             f"setpoints over the {span:.6g} s asked for; at most "
                             f"{MAX_SETPOINTS}")
        out = []
        n = len(self.segments)
        for i, (t0, traj, _) in enumerate(self.segments):
            last = i + 1 == n
            t1 = t0 + traj.duration if last else self.segments[i + 1][0]
            lo, hi = max(t0, t_from), min(t1, t_to)
            if lo > hi:
                continue
            k = math.ceil((lo - t0) / period - 1e-9)
            times = []
            while True:
                t = t0 + k * period
                if t > hi + 1e-12 or (not last and t >= t1 - 1e-12):
                    break
                times.append(t)
                k += 1
            steps = t0 + traj.steps
            times.extend(float(b) for b in t0 + traj.step_sides
                         if lo <= b <= hi and (last or b < t1 - 1e-12))
            times = sorted(set(times))
            out.extend(self._setpoint(t0, traj, t, lag, steps) for t in times)
            if last and t_from <= t1 <= t_to and (not out or out[-1].t < t1 - 1e-9):
                out.append(self._setpoint(t0, traj, t1, lag, steps))
        return out

    @staticmethod
    def _setpoint(t0, traj, t, lag, steps=()):
        th, dth, ddth, eff = traj.sample(t - t0)
        if lag > 0:
            ahead = t + lag
            for b in steps:  # the first step in (t, t + lag] stops the look-ahead
                if t - 1e-12 <= b <= ahead:
                    ahead = b
                    break
            eff = traj.sample(min(ahead - t0, traj.t[-1]))[3]
        return Setpoint(float(t), float(th), float(dth), float(ddth), float(eff))


def _check_segment(where, time_name, t, traj, label):
    check_number(where, time_name, t, "a finite time (s)")
    if not isinstance(traj, ArmTrajectory):
        raise TypeError(f"{where}: the segment must be a dynmanip_core.plan.ArmTrajectory, "
                        f"got {type(traj).__name__}")
    if not isinstance(label, str):
        raise TypeError(f"{where}: label must be a string, got {label!r:.60} "
                        f"({type(label).__name__})")


def object_load(arm, dtheta: float, ddtheta: float, effort: float) -> float:
    """The object's share tau_obj (N m) of a feed-forward torque: effort minus the arm's
    own inverse dynamics (DESIGN section 7)."""
    return float(effort - inverse_dynamics(arm, dtheta, ddtheta, 0.0))


class TrackingStats:
    """Running peak and RMS of the tracking error (rad)."""

    def __init__(self):
        self.n = 0
        self.sum_sq = 0.0
        self.peak = 0.0
        self.peak_t = float("nan")
        self.last = 0.0

    def add(self, t: float, error: float):
        self.n += 1
        self.sum_sq += error * error
        self.last = error
        if abs(error) > self.peak:
            self.peak = abs(error)
            self.peak_t = t

    @property
    def rms(self) -> float:
        return math.sqrt(self.sum_sq / self.n) if self.n else 0.0

    def to_dict(self) -> dict:
        return {"peak": self.peak, "rms": self.rms, "samples": self.n,
                "peak_t": None if not math.isfinite(self.peak_t) else self.peak_t}


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def pose_error(pose, goal) -> tuple:
    """(position error m, angle error rad wrapped to [-pi, pi)) of an object pose
    (x, y, phi) against a goal pose."""
    dx = float(pose[0]) - float(goal[0])
    dy = float(pose[1]) - float(goal[1])
    return math.hypot(dx, dy), float(wrap_angle(float(pose[2]) - float(goal[2])))


class SettleDetector:
    """Decides when the object has come to rest: its speed below ``speed_tol`` (m/s) and
    its turn rate below ``rate_tol`` (rad/s) for ``window`` seconds without a break."""

    def __init__(self, window: float = 0.3, speed_tol: float = 0.01, rate_tol: float = 0.05):
        self.window = window
        self.speed_tol = speed_tol
        self.rate_tol = rate_tol
        self.since = None

    def update(self, t, dx, dy, dphi) -> bool:
        if math.hypot(dx, dy) <= self.speed_tol and abs(dphi) <= self.rate_tol:
            if self.since is None:
                self.since = t
            return t - self.since >= self.window
        self.since = None
        return False
