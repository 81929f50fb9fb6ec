"""Pin-joint roll dynamics of an object on a moving arm surface (paper section 5.1.2).

One vertex v of the object is pinned at link point P (arc length s on a surface at angle
beta); psi is the object's angle relative to the surface and phi = theta + beta + psi its
world angle.  With r the vector from the CM to the contact (r_L = R(beta + psi) v in link
axes), a the acceleration of the pin minus gravity, expressed in link axes,

    a = ddtheta perp(P) - dtheta^2 P - g_L(theta),     g_L = (-g sin theta, -g cos theta),

the object's angular acceleration and the contact force (per unit mass) are

    alpha = (r x a) / (rho^2 + |r|^2),          ddpsi = alpha - ddtheta,
    F / m = a_cm - g = a - alpha perp(r) + omega^2 r,    omega = dtheta + dpsi.

(Newton on the CM, Euler about it, and the pin constraint a_cm + alpha perp(r) - omega^2 r
= a_P; this is the paper's rho^2 + |r|^2 form.)  F must lie in the friction cone of the
contact; psi must stay within :func:`dynmanip_core.contact.roll_bounds`.

The state y = (psi, dpsi) is integrated with classical RK4 on a uniform grid; with
``sensitivity`` inputs the discrete forward sensitivities dy/dz are propagated exactly
through the same RK4 steps (they are the derivatives of the numbers RK4 returns).  Both
loops run compiled (numba, :mod:`dynmanip_core._roll_numba`); :class:`_RollRK4Reference` is
the same arithmetic in Python and numpy, with the same results to the last bit.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .checks import is_real
from .compiled import kernels
from .model import GRAVITY, RigidObject, Surface, cross2, perp, rot


@dataclass(frozen=True)
class RollGeometry:
    """A vertex of an object pinned to a surface point (everything in link axes)."""

    P: np.ndarray  # (2,) pin position in L, m
    beta: float  # surface angle in L, rad
    vertex_B: np.ndarray  # (2,) pinned vertex in B, m
    rho: float  # radius of gyration, m
    mass: float  # kg
    tangent: np.ndarray  # (2,) surface tangent in L
    normal: np.ndarray  # (2,) surface normal in L

    @classmethod
    def make(cls, obj: RigidObject, surface: Surface, vertex: int, s: float) -> "RollGeometry":
        return cls(P=surface.point(s), beta=surface.angle, vertex_B=obj.vertex(vertex),
                   rho=obj.rho, mass=obj.mass, tangent=surface.tangent, normal=surface.normal)

    @functools.cached_property  # asked for at every evaluation of a roll (the geometry
    def r2(self) -> float:  # is fixed: frozen)
        return float(self.vertex_B @ self.vertex_B)

    def r_L(self, psi):
        """CM-to-contact vector in link axes, (..., 2)."""
        return np.einsum("...ij,j->...i", rot(self.beta + np.asarray(psi)), self.vertex_B)

    def cm_L(self, psi):
        """CM in L, (..., 2)."""
        return self.P - self.r_L(psi)


def pin_acceleration_L(geom: RollGeometry, theta, dtheta, ddtheta):
    """Pin acceleration minus gravity in link axes, (..., 2)."""
    theta = np.asarray(theta, dtype=float)
    dtheta = np.asarray(dtheta, dtype=float)[..., None]
    ddtheta = np.asarray(ddtheta, dtype=float)[..., None]
    g_L = np.stack([-GRAVITY * np.sin(theta), -GRAVITY * np.cos(theta)], -1)
    return ddtheta * perp(geom.P) - dtheta ** 2 * geom.P - g_L


def roll_dynamics(geom: RollGeometry, theta, dtheta, ddtheta, psi, dpsi) -> dict:
    """Vectorised roll dynamics at samples (all inputs broadcast to shape (n,)).

    Returns dict: alpha (world angular acceleration, rad/s^2), ddpsi, F_L (contact force on
    the object in link axes, N), F_S (same in surface axes (t, n)), r_L.
    """
    r = geom.r_L(psi)
    a = pin_acceleration_L(geom, theta, dtheta, ddtheta)
    alpha = cross2(r, a) / (geom.rho ** 2 + geom.r2)
    omega = np.asarray(dtheta) + np.asarray(dpsi)
    F_L = geom.mass * (a - alpha[..., None] * perp(r) + (omega ** 2)[..., None] * r)
    F_S = np.stack([F_L @ geom.tangent, F_L @ geom.normal], -1)
    return {"alpha": alpha, "ddpsi": alpha - np.asarray(ddtheta), "F_L": F_L, "F_S": F_S,
            "r_L": r}


class _RollODE:
    """f(y, u) = (dpsi, alpha - ddtheta) and its partials, scalar and fast."""

    def __init__(self, geom: RollGeometry):
        self.Px, self.Py = float(geom.P[0]), float(geom.P[1])
        self.vx, self.vy = float(geom.vertex_B[0]), float(geom.vertex_B[1])
        self.beta = geom.beta
        self.D = geom.rho ** 2 + geom.r2

    def __call__(self, psi, dpsi, th, dth, ddth, partials=False):
        ang = self.beta + psi
        c, s = math.cos(ang), math.sin(ang)
        rx = c * self.vx - s * self.vy
        ry = s * self.vx + c * self.vy
        st, ct = math.sin(th), math.cos(th)
        dth2 = dth * dth
        ax = -ddth * self.Py - dth2 * self.Px + GRAVITY * st
        ay = ddth * self.Px - dth2 * self.Py + GRAVITY * ct
        D = self.D
        alpha = (rx * ay - ry * ax) / D
        f1 = alpha - ddth
        if not partials:
            return dpsi, f1
        d_psi = -(rx * ax + ry * ay) / D
        # d a / d theta = (g cos th, -g sin th); d a / d dth = -2 dth P; d a / d ddth = perp(P)
        d_th = (rx * (-GRAVITY * st) - ry * (GRAVITY * ct)) / D
        d_dth = (rx * (-2 * dth * self.Py) - ry * (-2 * dth * self.Px)) / D
        d_ddth = (rx * self.Px - ry * (-self.Py)) / D - 1.0
        return dpsi, f1, d_psi, (d_th, d_dth, d_ddth)


def _as_float_array(name, value):
    if value is None or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be an array of numbers, got {value!r}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of numbers, got {value!r}") from None


def _check_roll_arguments(u_half, h, y0, du_half, dh, dy0):
    """Raise a ValueError / TypeError naming the argument of :func:`integrate_roll` whose
    shape or value breaks its contract."""
    u = _as_float_array("u_half", u_half)
    if u.ndim != 2 or u.shape[1] != 3 or u.shape[0] % 2 != 1:
        raise ValueError(f"u_half must have shape (2N + 1, 3): the arm state (theta, dtheta, "
                         f"ddtheta) at an odd number 2N + 1 >= 1 of half-step times; got "
                         f"shape {u.shape}")
    n_half = u.shape[0]
    if not is_real(h, arrays=True):
        raise TypeError(f"h must be a real number > 0 (the RK4 step, s), got {h!r}")
    if not (float(h) > 0 and math.isfinite(float(h))):
        raise ValueError(f"h must be a finite step > 0 (s), got {float(h)!r}")
    y = _as_float_array("y0", y0)
    if y.shape != (2,):
        raise ValueError(f"y0 must be (psi0, dpsi0), shape (2,), got shape {y.shape}: {y0!r}")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"y0 must be finite, got {y0!r}")
    given = [name for name, v in (("du_half", du_half), ("dh", dh), ("dy0", dy0))
             if v is not None]
    if not given:
        return
    if len(given) < 3:
        missing = [name for name in ("du_half", "dh", "dy0") if name not in given]
        raise ValueError(f"sensitivities need du_half, dh and dy0 together; got "
                         f"{', '.join(given)} without {', '.join(missing)}")
    du = _as_float_array("du_half", du_half)
    if du.ndim != 3 or du.shape[:2] != (n_half, 3):
        raise ValueError(f"du_half must have shape ({n_half}, 3, n) (d u_half / dz, u_half "
                         f"having {n_half} rows), got shape {du.shape}")
    n = du.shape[2]
    dh_a = _as_float_array("dh", dh)
    if dh_a.shape != (n,):
        raise ValueError(f"dh must have shape ({n},) (dh/dz, n = {n} from du_half), got "
                         f"shape {dh_a.shape}")
    dy0_a = _as_float_array("dy0", dy0)
    if dy0_a.shape != (2, n):
        raise ValueError(f"dy0 must have shape (2, {n}) (dy0/dz, n = {n} from du_half), got "
                         f"shape {dy0_a.shape}")


def integrate_roll(geom: RollGeometry, u_half, h, y0, du_half=None, dh=None, dy0=None):
    """RK4 of the roll ODE on a uniform grid of N steps of length h.

    Args:
        geom: the pinned vertex.
        u_half: (2N + 1, 3) arm state (theta, dtheta, ddtheta) at the half-step times
            t0 + j h / 2, j = 0..2N.
        h: step, s.
        y0: (psi0, dpsi0).
        du_half: optional (2N + 1, 3, n) total derivatives of u_half w.r.t. design vars z.
        dh: optional (n,) dh/dz.
        dy0: optional (2, n) dy0/dz.
    Returns:
        y (N + 1, 2) at the step times, and dy (N + 1, 2, n) if sensitivities were given.

    The arguments are checked against that contract (a ValueError / TypeError names the
    one that is wrong): u_half a 2-D array of 2N + 1 rows (an odd number, N >= 0) of 3
    columns, h a finite step > 0, y0 two finite numbers, and du_half, dh and dy0 either all
    None or all given with the shapes above (the same N and n).  The compiled kernel reads
    u_half by those shapes unchecked, and :class:`RollRK4` (the planner's per-iterate call)
    does not check them.
    """
    _check_roll_arguments(u_half, h, y0, du_half, dh, dy0)
    run = RollRK4(geom, u_half, h, y0)
    if du_half is None:
        return run.y
    return run.y, run.sensitivities(du_half, dh, dy0)


def warm_up():
    """Load the compiled kernels of :class:`RollRK4` now (from numba's cache in about 0.3 s,
    or compile them, once per machine and source change, in a few seconds) for every array
    layout the planner passes, so that the first roll integration of a process costs no
    more than the next (about 0.7 s here, from the cache).  The planner's worker process
    calls it as it starts, with the node, before the first request."""
    geom = RollGeometry(P=np.array([0.5, 0.05]), beta=0.0, vertex_B=np.array([0.03, -0.03]),
                        rho=0.02, mass=0.1, tangent=np.array([1.0, 0.0]),
                        normal=np.array([0.0, 1.0]))
    n_half, n = 5, 3
    u = np.zeros((3, n_half))  # as ManipulationProblem.iterate has it: rows of (3, m)
    run = RollRK4(geom, u.T, 0.01, (0.0, 0.0))  # the NLP: a transposed (Fortran) view
    RollRK4(geom, np.ascontiguousarray(u.T), 0.01, (0.0, 0.0))  # re-check, plan, simulator
    du = np.zeros((3, n_half, n))
    run.sensitivities(np.moveaxis(du, 0, 1), np.zeros(n), np.zeros((2, n)))  # a strided view


class RollRK4:
    """One RK4 run of the roll ODE (:func:`integrate_roll`): the states ``y`` (N + 1, 2) at
    once, their forward sensitivities on demand (:meth:`sensitivities`), so that a caller
    that needs only values does not pay for them.

    Sensitivities.  One RK4 step is linear in the perturbations (dy, du at the step's
    three distinct times, dh):  dy+ = Phi dy + G [du0; du_half; du1] + g_h dh.  With
    A_i = df/dy = [[0, 1], [a_i, 0]] and B_i = df/du = [[0, 0, 0], b_i] at stage i, a
    perturbation e of stage i's slope reaches y+ as M_i e, where (backwards)
        M_4 = h/6 w_4 I,   M_i = h/6 w_i I + M_{i+1} c_{i+1} h A_{i+1}   (w = 1, 2, 2, 1)
    so Phi = I + sum M_i A_i, G gets M_i[:, 1] b_i in stage i's slot, and
    g_h = sum w_i k_i / 6 + sum M_i A_i c_i k_{i-1}.
    The run itself precomputes the parts of f that depend on the arm state alone (the pin
    acceleration a) for every half-step and records each stage's r and slope k; the
    sensitivities then make the partials, the M_i, Phi, G and g_h of each step by the same
    arithmetic, in the same order, as :class:`_RollODE`.

    Both loops are compiled with numba (:mod:`dynmanip_core._roll_numba`, imported on first
    use); :class:`_RollRK4Reference` is the same computation in Python and numpy, and gives
    the same numbers to the last bit.
    """

    def __init__(self, geom: RollGeometry, u_half, h, y0):
        k = kernels("_roll_numba")
        self.N, self.h = (len(u_half) - 1) // 2, h
        self._geom = (float(geom.P[0]), float(geom.P[1]), geom.rho ** 2 + geom.r2)
        Px, Py, D = self._geom
        self.y, self._rec, self._arm = k.rk4_states(
            np.asarray(u_half, dtype=float), float(h), float(y0[0]), float(y0[1]), Px, Py,
            float(geom.vertex_B[0]), float(geom.vertex_B[1]), float(geom.beta), D,
            GRAVITY)

    def sensitivities(self, du_half, dh, dy0):
        """dy (N + 1, 2, n): the derivatives of ``y`` w.r.t. z, given du_half (2N + 1, 3, n)
        = d u_half / dz, dh (n,) = dh/dz and dy0 (2, n) = dy0/dz."""
        Px, Py, D = self._geom
        return kernels("_roll_numba").rk4_sensitivities(
            self._rec, self._arm, np.asarray(du_half, dtype=float),
            np.asarray(dh, dtype=float), np.asarray(dy0, dtype=float), float(self.h), Px,
            Py, D, GRAVITY)


class _RollRK4Reference:
    """The pure-Python/numpy implementation of :class:`RollRK4`, kept as its reference:
    ``test/test_roll.py`` checks that the compiled kernels give the same numbers to the last
    bit. The state recursion runs as a Python loop over scalars; the partials, the M_i,
    Phi, G and g_h are computed for all steps at once with numpy, by the same arithmetic, in
    the same order, as :class:`_RollODE`; the sequential sensitivity recursion is a loop of
    2x2 numpy products.
    """

    def __init__(self, geom: RollGeometry, u_half, h, y0):
        f = _RollODE(geom)
        N = (len(u_half) - 1) // 2
        self.N, self.h = N, h
        y = np.empty((N + 1, 2))
        psi, dpsi = float(y0[0]), float(y0[1])
        y[0] = psi, dpsi
        Ua = np.asarray(u_half, dtype=float)
        th_a, dth_a, ddth_a = Ua[:, 0], Ua[:, 1], Ua[:, 2]
        Px, Py, vx, vy, beta, D = f.Px, f.Py, f.vx, f.vy, f.beta, f.D
        st_a = np.array([math.sin(x) for x in th_a.tolist()], dtype=float)
        ct_a = np.array([math.cos(x) for x in th_a.tolist()], dtype=float)
        dth2_a = dth_a * dth_a
        ax_a = -ddth_a * Py - dth2_a * Px + GRAVITY * st_a
        ay_a = ddth_a * Px - dth2_a * Py + GRAVITY * ct_a
        AX, AY, DD = ax_a.tolist(), ay_a.tolist(), ddth_a.tolist()
        cos, sin = math.cos, math.sin
        h6 = h / 6
        hh = 0.5 * h
        rec = []  # per step: rx, ry of stages 0..3, then ka, kb of stages 0..3
        push = rec.extend
        ys = []
        push_y = ys.extend
        for ax0, ay0, dd0, ax1, ay1, dd1, ax3, ay3, dd3 in zip(
                AX[0:-1:2], AY[0:-1:2], DD[0:-1:2], AX[1::2], AY[1::2], DD[1::2], AX[2::2],
                AY[2::2], DD[2::2]):
            ang = beta + psi
            c, s = cos(ang), sin(ang)
            rx0, ry0 = c * vx - s * vy, s * vx + c * vy
            ka0, kb0 = dpsi, (rx0 * ay0 - ry0 * ax0) / D - dd0
            ps, dps = psi + hh * ka0, dpsi + hh * kb0
            ang = beta + ps
            c, s = cos(ang), sin(ang)
            rx1, ry1 = c * vx - s * vy, s * vx + c * vy
            ka1, kb1 = dps, (rx1 * ay1 - ry1 * ax1) / D - dd1
            ps, dps = psi + hh * ka1, dpsi + hh * kb1
            ang = beta + ps
            c, s = cos(ang), sin(ang)
            rx2, ry2 = c * vx - s * vy, s * vx + c * vy
            ka2, kb2 = dps, (rx2 * ay1 - ry2 * ax1) / D - dd1
            ps, dps = psi + h * ka2, dpsi + h * kb2
            ang = beta + ps
            c, s = cos(ang), sin(ang)
            rx3, ry3 = c * vx - s * vy, s * vx + c * vy
            ka3, kb3 = dps, (rx3 * ay3 - ry3 * ax3) / D - dd3
            push((rx0, rx1, rx2, rx3, ry0, ry1, ry2, ry3, ka0, ka1, ka2, ka3, kb0, kb1, kb2, kb3))
            psi += h6 * (ka0 + 2 * ka1 + 2 * ka2 + ka3)
            dpsi += h6 * (kb0 + 2 * kb1 + 2 * kb2 + kb3)
            push_y((psi, dpsi))
        y[1:] = np.array(ys, dtype=float).reshape(N, 2)  # (dtype given: a faster copy)
        self.y = y
        self._rec = rec
        self._arm = (ax_a, ay_a, st_a, ct_a, dth_a, Px, Py, D)

    def sensitivities(self, du_half, dh, dy0):
        """dy (N + 1, 2, n): the derivatives of ``y`` w.r.t. z, given du_half (2N + 1, 3, n)
        = d u_half / dz, dh (n,) = dh/dz and dy0 (2, n) = dy0/dz."""
        N, h = self.N, self.h
        h6 = h / 6
        rec = self._rec
        ax_a, ay_a, st_a, ct_a, dth_a, Px, Py, D = self._arm
        n = du_half.shape[-1]
        du_half = np.asarray(du_half, dtype=float)
        dh = np.asarray(dh, dtype=float)
        R = np.array(rec, dtype=float).reshape(N, 4, 4)  # (step, quantity, stage)
        rx, ry, ka, kb = R[:, 0], R[:, 1], R[:, 2], R[:, 3]  # (N, 4)
        # the arm state at each stage: half-steps 2k, 2k + 1, 2k + 1, 2k + 2
        idx = 2 * np.arange(N)[:, None] + np.array([0, 1, 1, 2])[None, :]
        ax, ay, st, ct, dth = ax_a[idx], ay_a[idx], st_a[idx], ct_a[idx], dth_a[idx]
        a_ = -(rx * ax + ry * ay) / D  # d f1 / d psi
        b_th = (rx * (-GRAVITY * st) - ry * (GRAVITY * ct)) / D
        b_dth = (rx * (-2 * dth * Py) - ry * (-2 * dth * Px)) / D
        b_ddth = (rx * Px - ry * (-Py)) / D - 1.0
        a0, a1, a2, a3 = a_.T
        b = np.stack([b_th, b_dth, b_ddth], -1)  # (N, 4 stages, 3)
        b0, b1, b2, b3 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
        # backward M_i (2x2 as m00, m01, m10, m11)
        M3 = (h6, 0.0, 0.0, h6)
        ch = h  # c_4 h
        M2 = (2 * h6 + ch * a3 * M3[1], ch * M3[0], ch * a3 * M3[3], 2 * h6 + ch * M3[2])
        ch = 0.5 * h  # c_3 h
        M1 = (2 * h6 + ch * a2 * M2[1], ch * M2[0], ch * a2 * M2[3], 2 * h6 + ch * M2[2])
        M0 = (h6 + ch * a1 * M1[1], ch * M1[0], ch * a1 * M1[3], h6 + ch * M1[2])
        # Phi = I + sum M_i A_i, with (M A) = [[a m01, m00], [a m11, m10]]
        p00 = 1.0 + a0 * M0[1] + a1 * M1[1] + a2 * M2[1] + a3 * M3[1]
        p01 = M0[0] + M1[0] + M2[0] + M3[0]
        p10 = a0 * M0[3] + a1 * M1[3] + a2 * M2[3] + a3 * M3[3]
        p11 = 1.0 + M0[2] + M1[2] + M2[2] + M3[2]
        Phi = np.stack(np.broadcast_arrays(p00, p01, p10, p11), -1).reshape(N, 2, 2)
        m01, m03, m11, m13, m21, m23, m31, m33 = (M0[1], M0[3], M1[1], M1[3], M2[1], M2[3],
                                                  M3[1], M3[3])
        m01, m03, m11, m13, m21, m23 = (np.reshape(x, (-1, 1)) for x in (m01, m03, m11, m13, m21,
                                                                       m23))
        G = np.concatenate([m01 * b0, m11 * b1 + m21 * b2, m31 * b3,
                            m03 * b0, m13 * b1 + m23 * b2, m33 * b3], -1).reshape(N, 2, 9)
        # g_h: stage i's input moves by c_i k_{i-1} dh; M_i A_i v = M_i (v1, a_i v0)
        ka0, ka1, ka2, ka3 = ka.T
        kb0, kb1, kb2, kb3 = kb.T
        g0 = (ka0 + 2 * ka1 + 2 * ka2 + ka3) / 6
        g1 = (kb0 + 2 * kb1 + 2 * kb2 + kb3) / 6
        for (M, a, c, kpa, kpb) in ((M1, a1, 0.5, ka0, kb0), (M2, a2, 0.5, ka1, kb1),
                                    (M3, a3, 1.0, ka2, kb2)):
            v0, v1 = c * kpb, a * c * kpa
            g0 = g0 + (M[0] * v0 + M[1] * v1)
            g1 = g1 + (M[2] * v0 + M[3] * v1)
        gh = np.stack([g0, g1], -1)
        # du stacked per step: (N, 9, n) from half-step samples 2k, 2k+1, 2k+2
        DU = np.concatenate([du_half[0:-1:2], du_half[1::2], du_half[2::2]], axis=1)
        Gamma = np.einsum("kij,kjn->kin", G, DU) + gh[:, :, None] * dh[None, None, :]
        # dy_{k+1} = Phi_k dy_k + Gamma_k, written straight into dy (views made once)
        dy = np.empty((N + 1, 2, n))
        dy[0] = dy0
        outs, Phis, Gams = list(dy), list(Phi), list(Gamma)
        tmp = np.empty((2, n))
        add = np.add
        S = outs[0]
        for k in range(N):
            Phis[k].dot(S, out=tmp)
            S = outs[k + 1]
            add(tmp, Gams[k], out=S)
        return dy
