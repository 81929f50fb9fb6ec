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
through the same RK4 steps (they are the derivatives of the numbers RK4 returns).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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

    @property
    def r2(self) -> float:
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
    """
    f = _RollODE(geom)
    N = (len(u_half) - 1) // 2
    y = np.empty((N + 1, 2))
    psi, dpsi = float(y0[0]), float(y0[1])
    y[0] = psi, dpsi
    U = np.asarray(u_half, dtype=float).tolist()
    if du_half is None:
        for k in range(N):
            u0, u1, u2 = U[2 * k], U[2 * k + 1], U[2 * k + 2]
            k1a, k1b = f(psi, dpsi, *u0)
            k2a, k2b = f(psi + 0.5 * h * k1a, dpsi + 0.5 * h * k1b, *u1)
            k3a, k3b = f(psi + 0.5 * h * k2a, dpsi + 0.5 * h * k2b, *u1)
            k4a, k4b = f(psi + h * k3a, dpsi + h * k3b, *u2)
            psi += h / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
            dpsi += h / 6 * (k1b + 2 * k2b + 2 * k3b + k4b)
            y[k + 1] = psi, dpsi
        return y

    # Sensitivities.  One RK4 step is linear in the perturbations (dy, du at the step's
    # three distinct times, dh):  dy+ = Phi dy + G [du0; du_half; du1] + g_h dh.  With
    # A_i = df/dy = [[0, 1], [a_i, 0]] and B_i = df/du = [[0, 0, 0], b_i] at stage i, write
    # dk_i = P_i dy + Q_i du + r_i dh and build P, Q, r stage by stage from
    # dy_i = dy + c_i (dh k_{i-1} + h dk_{i-1}); then Phi = I + h/6 sum w_i P_i,
    # G = h/6 sum w_i Q_i, g_h = sum w_i k_i / 6 + h/6 sum w_i r_i  (w = 1, 2, 2, 1).
    # The scalar coefficients are built in the loop; the n-wide products run vectorised.
    n = du_half.shape[-1]
    du_half = np.asarray(du_half, dtype=float)
    dh = np.asarray(dh, dtype=float)
    Phi = np.empty((N, 2, 2))
    G = np.zeros((N, 2, 9))
    gh = np.empty((N, 2))
    zeros9 = [0.0] * 9
    for k in range(N):
        us = (U[2 * k], U[2 * k + 1], U[2 * k + 1], U[2 * k + 2])
        # P = [[p00, p01], [p10, p11]]; Q rows q0, q1 (9 each); r = (r0, r1)
        p00 = p01 = p10 = p11 = 0.0
        q0, q1 = zeros9, zeros9
        r0 = r1 = 0.0
        ka = kb = 0.0
        s00 = s01 = s10 = s11 = 0.0
        sq0, sq1 = [0.0] * 9, [0.0] * 9
        sr0 = sr1 = ska = skb = 0.0
        for i, (c, w, slot) in enumerate(((0.0, 1.0, 0), (0.5, 2.0, 3), (0.5, 2.0, 3),
                                          (1.0, 1.0, 6))):
            ch = c * h
            ka_n, kb_n, a, b = f(psi + ch * ka, dpsi + ch * kb, *us[i], partials=True)
            # dy_i = My dy + Mu du + mh dh
            m00, m01, m10, m11 = 1.0 + ch * p00, ch * p01, ch * p10, 1.0 + ch * p11
            mu0 = [ch * x for x in q0]
            mu1 = [ch * x for x in q1]
            mh0, mh1 = c * (ka + h * r0), c * (kb + h * r1)
            # dk_i = A_i dy_i + B_i du_i, A_i = [[0, 1], [a, 0]], B_i = [[0]*3, b]
            p00, p01, p10, p11 = m10, m11, a * m00, a * m01
            q0 = mu1
            q1 = [a * x for x in mu0]
            q1[slot] += b[0]
            q1[slot + 1] += b[1]
            q1[slot + 2] += b[2]
            r0, r1 = mh1, a * mh0
            ka, kb = ka_n, kb_n
            s00 += w * p00
            s01 += w * p01
            s10 += w * p10
            s11 += w * p11
            for j in range(9):
                sq0[j] += w * q0[j]
                sq1[j] += w * q1[j]
            sr0 += w * r0
            sr1 += w * r1
            ska += w * ka
            skb += w * kb
        h6 = h / 6
        Phi[k] = ((1.0 + h6 * s00, h6 * s01), (h6 * s10, 1.0 + h6 * s11))
        G[k, 0] = sq0
        G[k, 1] = sq1
        G[k] *= h6
        gh[k] = (ska / 6 + h6 * sr0, skb / 6 + h6 * sr1)
        psi += h6 * ska
        dpsi += h6 * skb
        y[k + 1] = psi, dpsi
    # du stacked per step: (N, 9, n) from half-step samples 2k, 2k+1, 2k+2
    DU = np.concatenate([du_half[0:-1:2], du_half[1::2], du_half[2::2]], axis=1)
    Gamma = np.einsum("kij,kjn->kin", G, DU) + gh[:, :, None] * dh[None, None, :]
    dy = np.empty((N + 1, 2, n))
    S = np.array(dy0, dtype=float)
    dy[0] = S
    for k in range(N):
        S = Phi[k] @ S + Gamma[k]
        dy[k + 1] = S
    return y, dy
