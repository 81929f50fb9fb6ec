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

import numpy as np

from .model import Arm, Motor, cross2


def object_torque(x_cm, F, I_alpha):
    """Torque (N m) the arm must exert about the joint axis to give the object contact
    force F (N, world, on the object) at CM position x_cm (m, world) and moment I alpha."""
    return cross2(np.asarray(x_cm), np.asarray(F)) + np.asarray(I_alpha)


def inverse_dynamics(arm: Arm, dtheta, ddtheta, tau_obj=0.0, coulomb_sign=None):
    """Motor torque (N m) for the arm motion with the object load tau_obj.

    ``coulomb_sign`` overrides sign(dtheta) (e.g. +-1 for a worst-case bound).
    """
    m = arm.motor
    dtheta = np.asarray(dtheta, dtype=float)
    sgn = np.sign(dtheta) if coulomb_sign is None else coulomb_sign
    return arm.inertia * np.asarray(ddtheta) + m.viscous * dtheta + m.coulomb * sgn + tau_obj


def saturate(motor: Motor, tau):
    return np.clip(tau, -motor.peak_torque, motor.peak_torque)


class MotorState:
    """Integrates the motor: state (theta, dtheta, tau_act) with lag, saturation and
    Coulomb friction (stiction at rest).  ``inertia`` is J_total; ``motor`` the (true)
    parameters."""

    def __init__(self, motor: Motor, inertia: float, theta=0.0, dtheta=0.0):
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
        ahead of it by dtheta dt / 2 every step (0.75 mrad at 1.5 rad/s and 1 ms)."""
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
