"""Compiled (numba) kernels of :class:`dynmanip_core.roll.RollRK4`.

Imported lazily, by the first roll integration, so that importing the planner does not
import numba (about 0.2 s). The functions are compiled once per machine and cached in
``__pycache__`` (``cache=True``); a later process loads them in milliseconds.

They do the same floating-point operations, in the same order, as the pure-Python/numpy
reference (:class:`dynmanip_core.roll._RollRK4Reference`), so their numbers are the same
to the last bit; ``test/test_roll.py`` checks that. Two details make it so:

* no ``fastmath``: LLVM may then neither reassociate nor contract a multiply and an add
  into a fused multiply-add (FMA);
* the one FMA that the reference does compute: its step map ``Phi_k dy_k`` is a numpy
  ``dot`` of a 2x2 by a 2xn matrix, which numpy hands to OpenBLAS, whose Haswell gemm
  kernel (the one it picks on this project's machines, AMD EPYC) rounds
  ``Phi[i, 0] dy[0] + Phi[i, 1] dy[1]`` as ``fma(Phi[i, 1], dy[1], Phi[i, 0] dy[0])``.
  :func:`_fma` (LLVM's ``llvm.fma``, a single rounding on every CPU) does the same here. A
  BLAS that rounds that product another way makes the reference differ from these kernels
  in the last bits of the sensitivities (``test/test_roll.py`` probes for it);
* LLVM turns each sin/cos pair into one call of glibc's ``sincos``, which returns the bits
  of ``sin`` and ``cos`` (the libm functions behind ``math.sin`` and ``math.cos``).

``gravity`` is passed in rather than read as a global: numba freezes globals into the
compiled code, and the cache would not notice a change to ``model.GRAVITY``.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c with a single rounding (LLVM ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType()] * 3)
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.fma.f64")
        return builder.call(fn, args)
    return sig, codegen


@numba.njit(cache=True, inline="always")
def _stage(ang, vx, vy, ax, ay, dd, D):
    """One RK4 stage of the roll ODE at angle beta + psi = ``ang``: the CM-to-contact vector
    (rx, ry) and the slope of dpsi, (r x a) / D - ddtheta."""
    c, s = math.cos(ang), math.sin(ang)
    rx, ry = c * vx - s * vy, s * vx + c * vy
    return rx, ry, (rx * ay - ry * ax) / D - dd


@numba.njit(cache=True)
def rk4_states(u_half, h, psi, dpsi, Px, Py, vx, vy, beta, D, gravity):
    """The RK4 run of :class:`RollRK4`.

    Returns y (N + 1, 2); rec (N, 4, 4), per step (rx, ry, ka, kb) of stages 0..3; arm
    (5, 2N + 1): sin theta, cos theta, a_x, a_y, dtheta at the half-steps.
    """
    n_half = u_half.shape[0]
    N = (n_half - 1) // 2
    arm = np.empty((5, n_half))
    for j in range(n_half):
        th, dth, dd = u_half[j, 0], u_half[j, 1], u_half[j, 2]
        st = math.sin(th)
        ct = math.cos(th)
        dth2 = dth * dth
        arm[0, j] = st
        arm[1, j] = ct
        arm[2, j] = -dd * Py - dth2 * Px + gravity * st
        arm[3, j] = dd * Px - dth2 * Py + gravity * ct
        arm[4, j] = dth
    y = np.empty((N + 1, 2))
    rec = np.empty((N, 4, 4))
    y[0, 0] = psi
    y[0, 1] = dpsi
    h6 = h / 6
    hh = 0.5 * h
    for k in range(N):
        j0, j1, j3 = 2 * k, 2 * k + 1, 2 * k + 2
        ax0, ay0, dd0 = arm[2, j0], arm[3, j0], u_half[j0, 2]
        ax1, ay1, dd1 = arm[2, j1], arm[3, j1], u_half[j1, 2]
        ax3, ay3, dd3 = arm[2, j3], arm[3, j3], u_half[j3, 2]
        rx0, ry0, kb0 = _stage(beta + psi, vx, vy, ax0, ay0, dd0, D)
        ka0 = dpsi
        ps, dps = psi + hh * ka0, dpsi + hh * kb0
        rx1, ry1, kb1 = _stage(beta + ps, vx, vy, ax1, ay1, dd1, D)
        ka1 = dps
        ps, dps = psi + hh * ka1, dpsi + hh * kb1
        rx2, ry2, kb2 = _stage(beta + ps, vx, vy, ax1, ay1, dd1, D)
        ka2 = dps
        ps, dps = psi + h * ka2, dpsi + h * kb2
        rx3, ry3, kb3 = _stage(beta + ps, vx, vy, ax3, ay3, dd3, D)
        ka3 = dps
        r = rec[k]
        r[0, 0], r[0, 1], r[0, 2], r[0, 3] = rx0, rx1, rx2, rx3
        r[1, 0], r[1, 1], r[1, 2], r[1, 3] = ry0, ry1, ry2, ry3
        r[2, 0], r[2, 1], r[2, 2], r[2, 3] = ka0, ka1, ka2, ka3
        r[3, 0], r[3, 1], r[3, 2], r[3, 3] = kb0, kb1, kb2, kb3
        psi += h6 * (ka0 + 2 * ka1 + 2 * ka2 + ka3)
        dpsi += h6 * (kb0 + 2 * kb1 + 2 * kb2 + kb3)
        y[k + 1, 0] = psi
        y[k + 1, 1] = dpsi
    return y, rec, arm


@numba.njit(cache=True)
def rk4_sensitivities(rec, arm, du_half, dh, dy0, h, Px, Py, D, gravity):
    """dy (N + 1, 2, n) of :meth:`RollRK4.sensitivities`, step by step: the partials, the
    M_i, Phi_k, G_k, g_h and Gamma_k of step k, then dy_{k+1} = Phi_k dy_k + Gamma_k."""
    N = rec.shape[0]
    n = du_half.shape[2]
    h6 = h / 6
    dy = np.empty((N + 1, 2, n))
    for q in range(n):
        dy[0, 0, q] = dy0[0, q]
        dy[0, 1, q] = dy0[1, q]
    a = np.empty(4)
    b = np.empty((4, 3))  # stage, (theta, dtheta, ddtheta)
    G = np.empty((2, 9))
    for k in range(N):
        for i in range(4):  # stage i at half-step 2k, 2k + 1, 2k + 1, 2k + 2
            j = 2 * k + (0, 1, 1, 2)[i]
            rx, ry = rec[k, 0, i], rec[k, 1, i]
            st, ct, ax, ay, dth = arm[0, j], arm[1, j], arm[2, j], arm[3, j], arm[4, j]
            a[i] = -(rx * ax + ry * ay) / D
            b[i, 0] = (rx * (-gravity * st) - ry * (gravity * ct)) / D
            b[i, 1] = (rx * (-2 * dth * Py) - ry * (-2 * dth * Px)) / D
            b[i, 2] = (rx * Px - ry * (-Py)) / D - 1.0
        a0, a1, a2, a3 = a[0], a[1], a[2], a[3]
        # backward M_i (m00, m01, m10, m11), as in the reference (its zeros included)
        M30, M31, M32, M33 = h6, 0.0, 0.0, h6
        ch = h
        M20, M21, M22, M23 = (2 * h6 + ch * a3 * M31, ch * M30, ch * a3 * M33,
                              2 * h6 + ch * M32)
        ch = 0.5 * h
        M10, M11, M12, M13 = (2 * h6 + ch * a2 * M21, ch * M20, ch * a2 * M23,
                              2 * h6 + ch * M22)
        M00, M01, M02, M03 = (h6 + ch * a1 * M11, ch * M10, ch * a1 * M13, h6 + ch * M12)
        p00 = 1.0 + a0 * M01 + a1 * M11 + a2 * M21 + a3 * M31
        p01 = M00 + M10 + M20 + M30
        p10 = a0 * M03 + a1 * M13 + a2 * M23 + a3 * M33
        p11 = 1.0 + M02 + M12 + M22 + M32
        for c in range(3):
            G[0, c] = M01 * b[0, c]
            G[0, 3 + c] = M11 * b[1, c] + M21 * b[2, c]
            G[0, 6 + c] = M31 * b[3, c]
            G[1, c] = M03 * b[0, c]
            G[1, 3 + c] = M13 * b[1, c] + M23 * b[2, c]
            G[1, 6 + c] = M33 * b[3, c]
        ka0, ka1, ka2, ka3 = rec[k, 2, 0], rec[k, 2, 1], rec[k, 2, 2], rec[k, 2, 3]
        kb0, kb1, kb2, kb3 = rec[k, 3, 0], rec[k, 3, 1], rec[k, 3, 2], rec[k, 3, 3]
        g0 = (ka0 + 2 * ka1 + 2 * ka2 + ka3) / 6
        g1 = (kb0 + 2 * kb1 + 2 * kb2 + kb3) / 6
        v0, v1 = 0.5 * kb0, a1 * 0.5 * ka0
        g0 = g0 + (M10 * v0 + M11 * v1)
        g1 = g1 + (M12 * v0 + M13 * v1)
        v0, v1 = 0.5 * kb1, a2 * 0.5 * ka1
        g0 = g0 + (M20 * v0 + M21 * v1)
        g1 = g1 + (M22 * v0 + M23 * v1)
        v0, v1 = 1.0 * kb2, a3 * 1.0 * ka2
        g0 = g0 + (M30 * v0 + M31 * v1)
        g1 = g1 + (M32 * v0 + M33 * v1)
        # Gamma = G [du(2k); du(2k + 1); du(2k + 2)] + g_h dh (summed over the 9 inputs in
        # order, from 0, as numpy's einsum does), then dy_{k+1} = Phi dy_k + Gamma
        for q in range(n):
            e0 = 0.0
            e1 = 0.0
            for jj in range(9):
                d = du_half[2 * k + jj // 3, jj % 3, q]
                e0 = e0 + G[0, jj] * d
                e1 = e1 + G[1, jj] * d
            s0, s1 = dy[k, 0, q], dy[k, 1, q]
            dy[k + 1, 0, q] = _fma(p01, s1, p00 * s0) + (e0 + g0 * dh[q])
            dy[k + 1, 1, q] = _fma(p11, s1, p10 * s0) + (e1 + g1 * dh[q])
    return dy
