"""Kinematics of link-frame points of the revolute arm.

For a point p (fixed in the link frame L) and arm angle theta, in the world frame W:

    x   = R(theta) p
    v   = J(theta) dtheta,                J = R(theta) perp(p)   (linear rows)
    a   = J ddtheta + Jdot dtheta,        Jdot = -dtheta R(theta) p

The full planar Jacobian of a body fixed to the link at p (rows x, y, phi) appends the row 1
(the body turns with the link).  The joint dimension is the trailing axis of J (here 1), so
the same calls serve a chain whose Jacobian has more columns.

>>> import numpy as np
>>> np.allclose(point_position(np.pi / 2, np.array([1.0, 0.0])), [0.0, 1.0])
True
"""
from __future__ import annotations

import numpy as np

from .model import perp, rot


def point_position(theta, p):
    """World position (..., 2) of link point p (2,) at angle(s) theta (...,), m."""
    return np.einsum("...ij,j->...i", rot(theta), np.asarray(p, dtype=float))


def point_velocity(theta, dtheta, p):
    """World velocity (..., 2), m/s: dtheta R(theta) perp(p)."""
    return np.asarray(dtheta)[..., None] * point_position(theta, perp(p))


def point_acceleration(theta, dtheta, ddtheta, p):
    """World acceleration (..., 2), m/s^2: R(theta) (ddtheta perp(p) - dtheta^2 p)."""
    dtheta = np.asarray(dtheta, dtype=float)[..., None]
    ddtheta = np.asarray(ddtheta, dtype=float)[..., None]
    p = np.asarray(p, dtype=float)
    return ddtheta * point_position(theta, perp(p)) - dtheta ** 2 * point_position(theta, p)


def jacobian(theta, p):
    """Planar Jacobian (..., 3, 1) of a body fixed to the link at p: d(x, y, phi)/d theta."""
    theta = np.asarray(theta, dtype=float)
    lin = point_position(theta, perp(p))
    ones = np.ones(theta.shape + (1,))
    return np.concatenate([lin, ones], -1)[..., None]


def jacobian_dot(theta, dtheta, p):
    """Time derivative (..., 3, 1) of :func:`jacobian`: (-dtheta R(theta) p, 0)."""
    theta = np.asarray(theta, dtype=float)
    lin = -np.asarray(dtheta, dtype=float)[..., None] * point_position(theta, p)
    zeros = np.zeros(theta.shape + (1,))
    return np.concatenate([lin, zeros], -1)[..., None]
