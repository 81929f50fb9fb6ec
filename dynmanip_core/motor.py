"""Motor model and inverse dynamics of the arm with its object (DESIGN section 7).

    J_total ddtheta + b dtheta + tau_c sign(dtheta) + tau_obj = tau,
    tau_obj = x_cm x F + I alpha,      F = m (a_cm - g),

where tau_obj is the torque the motor must supply for the object: the moment about the
joint axis of the contact forces the arm applies to it (the rate of change of the object's
angular momentum about the axis minus the moment of gravity).  It is zero in flight.  The
torque loop lags: tau_act' = (sat(tau_cmd) - tau_act) / torque_lag.

One routine, :func:`inverse_dynamics`, serves every contact mode; the mode only changes
``tau_obj``.
"""
from __future__ import annotations

import math

import numpy as np

from .model import Arm, Motor, cross2
from .plan import check_number


def object_torque(x_cm, F, I_alpha):
    """Torque (N m) the arm must exert about the joint axis to give the object contact
    force F (N, world, on the object) at CM position x_cm (m, world) and moment I alpha."""
    return cross2(np.asarray(x_cm), np.asarray(F)) + np.asarray(I_alpha)


def inverse_dynamics(arm: Arm, dtheta, ddtheta, tau_obj=0.0, coulomb_sign=None):
    """Motor torque (N m) for the arm motion with the object load tau_obj.

    ``coulomb_sign`` overrides sign(dtheta) (e.g. +-1 for a worst-case bound).
    """
    _check_operands(dtheta=dtheta, ddtheta=ddtheta, tau_obj=tau_obj,
                    coulomb_sign=coulomb_sign)
    m = arm.motor
    dtheta = np.asarray(dtheta, dtype=float)
    sgn = np.sign(dtheta) if coulomb_sign is None else coulomb_sign
    return arm.inertia * np.asarray(ddtheta) + m.viscous * dtheta + m.coulomb * sgn + tau_obj


def _check_operands(**operands):
    """inverse_dynamics' operands: numbers or arrays of numbers (TypeError naming the one
    that is not), of shapes that broadcast together (ValueError naming the shapes)."""
    shapes = {}
    for name, value in operands.items():
        if value is None and name == "coulomb_sign":
            continue
        try:
            a = np.asarray(value)
        except (TypeError, ValueError) as exc:  # ragged nesting
            raise TypeError(f"inverse_dynamics: {name} must be a number or an array of "
                            f"numbers ({exc})") from None
        if a.dtype.kind not in "iuf":
            shown = repr(value)
            raise TypeError(f"inverse_dynamics: {name} must be a number or an array of "
                            f"numbers, got {shown if len(shown) <= 60 else shown[:57] + '...'}"
                            f" ({a.dtype} values)")
        shapes[name] = a.shape
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError:
        raise ValueError("inverse_dynamics: the operands' shapes do not match (each must be "
                         "a scalar or an array of the same length): "
                         + ", ".join(f"{k} {v}" for k, v in shapes.items())) from None


def saturate(motor: Motor, tau):
    return np.clip(tau, -motor.peak_torque, motor.peak_torque)


class MotorState:
    """Integrates the motor: state (theta, dtheta, tau_act) with lag, saturation and
    Coulomb friction (stiction at rest).  ``inertia`` is J_total; ``motor`` the (true)
    parameters."""

    def __init__(self, motor: Motor, inertia: float, theta=0.0, dtheta=0.0):
        """TypeError/ValueError unless ``motor`` is a :class:`Motor` with a finite peak
        torque > 0 and finite viscous, Coulomb and lag terms >= 0, ``inertia`` (kg m^2) is a
        finite number > 0 and theta, dtheta are finite numbers."""
        if not isinstance(motor, Motor):
            raise TypeError(f"MotorState: motor must be a dynmanip_core.model.Motor, got "
                            f"{type(motor).__name__}")
        check_number("MotorState", "motor.peak_torque", motor.peak_torque,
                     "a finite number > 0 (N m)", lambda v: v > 0)
        for name in ("viscous", "coulomb", "torque_lag"):
            check_number("MotorState", f"motor.{name}", getattr(motor, name),
                         "a finite number >= 0", lambda v: v >= 0)
        check_number("MotorState", "inertia", inertia, "a finite number > 0 (kg m^2)",
                     lambda v: v > 0)
        check_number("MotorState", "theta", theta, "a finite number (rad)")
        check_number("MotorState", "dtheta", dtheta, "a finite number (rad/s)")
        self.motor = motor
        self.inertia = inertia
        self.theta = float(theta)
        self.dtheta = float(dtheta)
        self.tau_act = 0.0

    def acceleration(self, tau_act, tau_obj):
        m = self.motor
        drive = tau_act - tau_obj - m.viscous * self.dtheta
        if self.dtheta == 0.0 and abs(drive) <= m.coulomb:
            return 0.0
        sgn = np.sign(self.dtheta) if self.dtheta != 0.0 else np.sign(drive)
        return (drive - m.coulomb * sgn) / self.inertia

    def step(self, tau_cmd, dt, tau_obj=0.0):
        """Advance by dt; returns the angular acceleration used.

        The torque loop's state is advanced first (exactly, for the command held over the
        step), then the arm moves with the acceleration ``dd`` that torque gives, held over
        the step: dtheta += dd dt, theta += dtheta dt + dd dt^2 / 2.  That is the motion the
        object simulator is handed for the same step (theta, dtheta at its start and a
        constant dd), so arm and object agree; a first-order position update would run
        ahead of it by dtheta dt / 2 every step (0.75 mrad at 1.5 rad/s and 1 ms).

        ``dt`` must be a finite number > 0 (s), ``tau_cmd`` and ``tau_obj`` finite numbers
        (N m): ValueError/TypeError naming the one that is not, the state left as it was."""
        try:  # cheap scalar tests: this runs once per servo step
            ok = dt > 0.0 and math.isfinite(dt) and math.isfinite(tau_cmd) \
                and math.isfinite(tau_obj)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            _refuse_step(tau_cmd, dt, tau_obj)
        m = self.motor
        tau_cmd = float(saturate(m, tau_cmd))
        if m.torque_lag > 0:
            self.tau_act += (tau_cmd - self.tau_act) * (1.0 - np.exp(-dt / m.torque_lag))
        else:
            self.tau_act = tau_cmd
        dd = self.acceleration(self.tau_act, tau_obj)
        new_dtheta = self.dtheta + dd * dt
        if self.dtheta != 0.0 and np.sign(new_dtheta) != np.sign(self.dtheta):
            # Coulomb friction cannot reverse the motion within a step: stop at zero, at
            # t_stop = -dtheta / dd, and stay there for the rest of the step.
            drive = self.tau_act - tau_obj
            if abs(drive) <= m.coulomb:
                t_stop = -self.dtheta / dd
                self.theta += self.dtheta * t_stop + 0.5 * dd * t_stop ** 2
                self.dtheta = 0.0
                return dd
        self.theta += self.dtheta * dt + 0.5 * dd * dt * dt
        self.dtheta = new_dtheta
        return dd


def _refuse_step(tau_cmd, dt, tau_obj):
    """Raise the error :meth:`MotorState.step` gives for its arguments (one is bad)."""
    check_number("MotorState.step", "dt", dt, "a finite number > 0 (s)", lambda v: v > 0)
    check_number("MotorState.step", "tau_cmd", tau_cmd, "a finite number (N m)")
    check_number("MotorState.step", "tau_obj", tau_obj, "a finite number (N m)")
    raise TypeError(f"MotorState.step: arguments not understood: tau_cmd {tau_cmd!r}, "
                    f"dt {dt!r}, tau_obj {tau_obj!r}")
