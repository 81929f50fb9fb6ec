"""Free flight of the object, release states, landing times and the arm's catching move.

After release the CM follows a parabola and the angle grows linearly:

    x(t) = x0 + v0 t + g t^2 / 2,   v(t) = v0 + g t,   phi(t) = phi0 + omega0 t.

A released object's state comes from its contact mode at release: in grasp it moves with
the link (v = dtheta perp(x), omega = dtheta); in roll the pin does not slide, so
v_cm = v_pin - omega perp(r) with omega = dtheta + dpsi.

The catching move is the arm's time-optimal bang-bang motion under an acceleration bound
A from (theta0, dtheta0) to rest at theta_c (the paper: "maximally decelerated at the
release point ... a bang-bang trajectory to reach the catching configuration").
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from .checks import is_int, is_real
from .model import GRAVITY, RigidObject, perp, rot

G_VEC = np.array([0.0, -GRAVITY])
UNIT_TOL = 1e-9  # how far from 1 the length of a line's "unit" normal may be


# ------------------------------------------------------------------------ argument checks
def _number(name, value, finite=True):
    """``value`` (a real number, not a bool) as a float, or a TypeError / ValueError naming
    ``name``."""
    if not is_real(value, arrays=True):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    value_f = float(value)
    if finite and not math.isfinite(value_f):
        raise ValueError(f"{name} must be finite, got {value_f!r}")
    return value_f


def _acceleration_bound(A):
    A_f = _number("A", A, finite=False)
    if not (A_f > 0 and math.isfinite(A_f)):
        raise ValueError(f"A must be a finite acceleration bound > 0 (rad/s^2), got {A_f!r}")
    return A_f


def _vector2(name, value):
    """``value`` as a finite float array of shape (2,), or an error naming ``name``."""
    if value is None or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be a 2-vector of finite numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a 2-vector of finite numbers, got {value!r}") \
            from None
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,) (a point or vector in the plane), "
                         f"got shape {arr.shape}: {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def _unit_normal(normal):
    n = _vector2("normal", normal)
    length = math.hypot(n[0], n[1])
    if abs(length - 1.0) > UNIT_TOL:
        raise ValueError(f"normal must be a unit vector (length 1 within {UNIT_TOL:g}), got "
                         f"{normal!r} of length {length:.6g}")
    return n


def flight_state(x0, v0, phi0, omega0, t):
    """Object state after flight time(s) t: (x (..., 2), v (..., 2), phi (...), omega (...))."""
    t = np.asarray(t, dtype=float)[..., None]
    x = np.asarray(x0) + np.asarray(v0) * t + 0.5 * G_VEC * t ** 2
    v = np.asarray(v0) + G_VEC * t
    tt = t[..., 0]
    return x, v, phi0 + omega0 * tt, omega0 + 0.0 * tt


def grasp_release_state(theta, dtheta, c_L, phi_L):
    """World state (x, v, phi, omega) of an object fixed to the link at c_L, phi_L."""
    R = rot(theta)
    x = R @ np.asarray(c_L)
    return x, dtheta * perp(x), theta + phi_L, dtheta


def roll_release_state(theta, dtheta, P_L, r_L, psi_total_L, dpsi):
    """World state of a rolling object: pin at P_L, CM-to-contact r_L (link axes),
    object angle in L ``psi_total_L`` (= beta + psi), relative rate dpsi."""
    R = rot(theta)
    P = R @ np.asarray(P_L)
    r = R @ np.asarray(r_L)
    omega = dtheta + dpsi
    x = P - r
    v = dtheta * perp(P) - omega * perp(r)
    return x, v, theta + psi_total_L, omega


def release_state(release):
    """World state at release from a contact record: ("roll", theta, dtheta, psi, dpsi,
    RollGeometry) or ("grasp", theta, dtheta, edge_contact dict with c_L, phi_L)."""
    if release[0] == "roll":
        _, th, dth, psi, dpsi, geom = release
        return roll_release_state(th, dth, geom.P, geom.r_L(psi), geom.beta + psi, dpsi)
    _, th, dth, g = release
    return grasp_release_state(th, dth, g["c_L"], g["phi_L"])


def ballistic_landing_time(x0, v0, point, normal):
    """First t > 0 at which a point thrown from x0 with v0 reaches the line through
    ``point`` with unit ``normal`` (coming from the normal side), or None.

    Solves n.(x0 - p) + (n.v0) t + (n.g) t^2 / 2 = 0.

    x0, v0 and point are finite 2-vectors and ``normal`` a unit 2-vector (its length 1
    within :data:`UNIT_TOL`; a zero or non-unit normal is refused, not normalised): a
    ValueError / TypeError names the argument.
    """
    for name, value in (("x0", x0), ("v0", v0), ("point", point)):
        _vector2(name, value)
    _unit_normal(normal)
    n = np.asarray(normal, dtype=float)
    c = float(n @ (np.asarray(x0) - np.asarray(point)))
    b = float(n @ np.asarray(v0))
    a = 0.5 * float(n @ G_VEC)
    if abs(a) < 1e-15:
        if b >= 0:
            return None
        t = -c / b
        return t if t > 1e-12 else None  # c < 0: already past the line, moving away
    disc = b * b - 4 * a * c
    if disc < 0:
        return None
    sq = math.sqrt(disc)
    roots = sorted(((-b - sq) / (2 * a), (-b + sq) / (2 * a)))
    # the crossing from the normal side downward: d(t) decreasing through 0
    for r in roots:
        if r > 1e-12 and (b + 2 * a * r) <= 0:
            return r
    return None


def vertex_heights(obj: RigidObject, x, phi, point, normal):
    """Signed distances (..., N) of all vertices of ``obj`` at pose (x, phi) above the line."""
    V = np.einsum("...ij,nj->...ni", rot(phi), obj.vertices) + np.asarray(x)[..., None, :]
    return (V - np.asarray(point)) @ np.asarray(normal)


def polygon_landing_time(obj: RigidObject, x0, v0, phi0, omega0, point, normal, t_max,
                         n_grid: int = 400):
    """First time in (0, t_max] at which a vertex of the flying polygon reaches the line,
    with the vertex index, or (None, None).  Grid search then Brent's method.

    (None, None) means "does not land by t_max": so the arguments are checked first, and a
    bad one raises a ValueError / TypeError naming it: ``obj`` a RigidObject; x0, v0 and
    point finite 2-vectors; ``normal`` a unit 2-vector (length 1 within
    :data:`UNIT_TOL`); phi0, omega0 finite numbers; t_max a finite time > 0 (s); n_grid an
    integer >= 1 (grid intervals).
    """
    if not isinstance(obj, RigidObject):
        raise TypeError(f"obj must be a RigidObject, got {obj!r}")
    for name, value in (("x0", x0), ("v0", v0), ("point", point)):
        _vector2(name, value)
    _unit_normal(normal)
    _number("phi0", phi0)
    _number("omega0", omega0)
    t_max_f = _number("t_max", t_max, finite=False)
    if not (t_max_f > 0 and math.isfinite(t_max_f)):
        raise ValueError(f"t_max must be a finite time > 0 (s), got {t_max_f!r}")
    if not is_int(n_grid):
        raise TypeError(f"n_grid must be an integer >= 1 (grid intervals), got {n_grid!r}")
    if n_grid < 1:
        raise ValueError(f"n_grid must be an integer >= 1 (grid intervals), got {n_grid!r}")
    ts = np.linspace(0.0, t_max, n_grid + 1)
    x, _, phi, _ = flight_state(x0, v0, phi0, omega0, ts)
    d = vertex_heights(obj, x, phi, point, normal).min(-1)
    below = np.nonzero(d[1:] <= 0)[0]
    if len(below) == 0:
        return None, None
    k = below[0] + 1

    def h(t):
        xx, _, pp, _ = flight_state(x0, v0, phi0, omega0, t)
        return float(vertex_heights(obj, xx, pp, point, normal).min())

    t_hit = brentq(h, ts[k - 1], ts[k], xtol=1e-12) if h(ts[k - 1]) > 0 else ts[k - 1]
    xx, _, pp, _ = flight_state(x0, v0, phi0, omega0, t_hit)
    return t_hit, int(np.argmin(vertex_heights(obj, xx, pp, point, normal)))


def _check_bang_bang(theta0, dtheta0, theta_c, A):
    _number("theta0", theta0, finite=False)
    _number("dtheta0", dtheta0, finite=False)
    _number("theta_c", theta_c)
    _acceleration_bound(A)


def bang_bang(theta0: float, dtheta0: float, theta_c: float, A: float):
    """Time-optimal rest-to-target move under |ddtheta| <= A.

    Returns (t_total, t_switch, a_first): accelerate with a_first = +-A until t_switch,
    then with -a_first until t_total, arriving at theta_c at rest.

    ``A`` must be a finite number > 0 and ``theta_c`` a finite number (a ValueError /
    TypeError names them); the start state (theta0, dtheta0) must be real numbers, and a
    non-finite one gives non-finite times (the re-check of a diverged iterate reports
    that, rather than raising).
    """
    _check_bang_bang(theta0, dtheta0, theta_c, A)
    d = theta_c - theta0
    stop = dtheta0 * abs(dtheta0) / (2 * A)  # signed stopping distance under full braking
    s = 1.0 if d >= stop else -1.0
    vp = s * math.sqrt(max(s * A * d + 0.5 * dtheta0 ** 2, 0.0))
    t1 = (vp - dtheta0) / (s * A)
    t2 = vp / (s * A)
    return t1 + t2, t1, s * A


def bang_bang_time_gradient(theta0, dtheta0, theta_c, A):
    """(t_total, d t/d theta0, d t/d dtheta0) of :func:`bang_bang` (closed form); its
    arguments are checked as :func:`bang_bang`'s."""
    _check_bang_bang(theta0, dtheta0, theta_c, A)
    d = theta_c - theta0
    stop = dtheta0 * abs(dtheta0) / (2 * A)
    s = 1.0 if d >= stop else -1.0
    q = max(s * A * d + 0.5 * dtheta0 ** 2, 1e-300)
    vp = s * math.sqrt(q)
    T = (2 * vp - dtheta0) / (s * A)
    dvp_dth0 = s * (-s * A) / (2 * math.sqrt(q))
    dvp_ddth0 = s * dtheta0 / (2 * math.sqrt(q))
    return T, 2 * dvp_dth0 / (s * A), (2 * dvp_ddth0 - 1) / (s * A)


def bang_bang_profile(theta0, dtheta0, theta_c, A, t):
    """Arm state (theta, dtheta, ddtheta) along the bang-bang move at times t >= 0 (held at
    rest at theta_c after it ends).  The arguments are checked as :func:`bang_bang`'s, and
    t must be finite times >= 0 (a ValueError / TypeError names it)."""
    T, t1, a1 = bang_bang(theta0, dtheta0, theta_c, A)
    if t is None or isinstance(t, (str, bytes)):
        raise TypeError(f"t must be a time or an array of times >= 0 (s), got {t!r}")
    t = np.asarray(t, dtype=float)
    bad = ~(np.isfinite(t) & (t >= 0))  # (nan t would leave its samples unset)
    if np.any(bad):
        i = tuple(int(k) for k in np.argwhere(bad)[0])
        raise ValueError(f"t must be finite times >= 0 (s, from the start of the move), got "
                         f"{float(t[i])!r}" + (f" at index {i}" if i else ""))
    th = np.empty_like(t)
    dth = np.empty_like(t)
    ddth = np.empty_like(t)
    first = t <= t1
    th1 = theta0 + dtheta0 * t1 + 0.5 * a1 * t1 ** 2
    v1 = dtheta0 + a1 * t1
    tt = t[first]
    th[first] = theta0 + dtheta0 * tt + 0.5 * a1 * tt ** 2
    dth[first] = dtheta0 + a1 * tt
    ddth[first] = a1
    second = (~first) & (t <= T)
    tt = t[second] - t1
    th[second] = th1 + v1 * tt - 0.5 * a1 * tt ** 2
    dth[second] = v1 - a1 * tt
    ddth[second] = -a1
    rest = t > T
    th[rest] = theta_c
    dth[rest] = 0.0
    ddth[rest] = 0.0
    return th, dth, ddth
