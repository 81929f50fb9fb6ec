"""Compiled (numba) kernels of the flight block of
:class:`dynmanip_core.problem.ManipulationProblem` (``add_flight``): the release goal and the
catch rows as functions of the release state (theta, dtheta, psi, dpsi, t_f, mu).

Imported lazily, by the first evaluation of a flight block, so that importing the planner
does not import numba. The functions are compiled once per machine and cached in
``__pycache__`` (``cache=True``); a later process loads them in milliseconds
(:func:`dynmanip_core.problem.warm_up_flight` loads them ahead of the first plan).

The rows are those of the numpy reference, ``ManipulationProblem._release_fun_reference``
(a complex-safe function evaluated by :func:`dynmanip_core.problem.complex_step`); one
routine, :func:`_rows`, writes them for scalar inputs of either type:

* float64, for the values (:func:`flight_values`, and the values of
  :func:`flight_jacobian`, which are the same): the same operations, in the same order, as
  the real parts of the reference's first complex-step copy. The real part of a complex
  operation on inputs perturbed by i 1e-30 is the real operation on the real parts (a
  product loses a term of order 1e-60; cosh(1e-30) = 1, and numpy's complex ``cos``,
  ``sin`` and ``sqrt`` then return the bits of glibc's real ones, which these kernels
  call), with one exception that :func:`_div` reproduces: numpy divides complex numbers
  by Smith's algorithm with a reciprocal, so a real quotient a / b there is
  ``a * (1 / b)``, which may differ from a / b in the last bit;
* complex128, for the partials (:func:`flight_jacobian`): complex-step differentiation
  inside the kernel, one evaluation per input with i h added to it (h = ``CS_H``, passed
  in), the partial its imaginary part over h, with the reference's complex arithmetic:
  its division (:func:`_div`), cos, sin and sqrt (:func:`_cos_sin`, :func:`_sqrt`, glibc's
  formulas) and its products of two complex numbers (:func:`_mul`): numpy's complex
  multiply (numpy 2.4 on this project's AMD EPYC machines, in every layout the reference's
  broadcasting uses) rounds them with fused multiply-adds, (fma(ar, br, -ai bi),
  fma(ar, bi, ai br)), which :func:`_mul` computes with ``llvm.fma`` (there is no other
  FMA: no ``fastmath``, so LLVM neither fuses nor reassociates). The branches (the
  bang-bang arc, the clearance's surfaces, the lowest vertex) are chosen on each copy's
  real parts, as in the reference.

So values, partials and the block's Jacobian are the reference's to the last bit, and the
plans are the same (``test/test_flight_kernel.py`` checks the numbers at the starts of the
shipped flight tasks, at perturbations of them and at random release states). Where numpy
multiplies complex numbers otherwise (another CPU or build), the reference's partials
differ from these kernels' in their last bits; the test probes for that and then compares
them to a tolerance.

``gravity`` and the complex step are passed in (in ``prm``) rather than read as globals:
numba freezes globals into the compiled code, and the cache would not notice a change to
``model.GRAVITY``. ``error_model="numpy"``: a division by zero gives inf or nan, as in the
reference, rather than raising.

Inputs of both kernels: the six release-state scalars; ``prm``, the per-problem constants
laid out as :data:`PARAMS` (build it with :func:`pack_params`); ``goal`` (n_goal, 3) rows
of (state index in x, y, phi, dx, dy, dphi; target; scale); ``verts`` (nv, 2) the object's
vertices in its body frame; ``surfs`` (ns, 7) per arm surface its start (x, y), tangent,
normal and length; ``fr`` (p - 2,) the flight fractions of the clearance samples;
``settle`` (n_settle, 2) the pinned vertex of a vertex touchdown in world axes at each
settling angle ((0, 2) otherwise); ``roll`` whether the object is released from a roll
(else from a grasp); ``touchdown`` one of :data:`NO_CATCH`, :data:`CATCH_ONLY`,
:data:`FLUSH`, :data:`VERTEX`.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba.core import types
from numba.extending import overload

from ._roll_numba import _fma  # a * b + c with one rounding (llvm.fma)

# The layout of ``prm``: scalars of the problem, in this order.
PARAMS = (
    "gravity", "h",  # m/s^2; the complex step
    "reserve", "A", "pscale", "catch_margin", "cone", "clearance_scale", "width",
    "m", "I", "rho2", "mg",  # object mass, inertia, rho^2 (as Python computes it), m g
    # release from a roll: the pin P and the pinned vertex v (link axes, body axes), beta
    "P0", "P1", "v0", "v1", "beta",
    # release from a grasp: the CM and the body angle in link axes
    "c0", "c1", "phi_L",
    # the catch: arm angle, surface normal and tangent (world), the touchdown's turn sense
    "thc", "nW0", "nW1", "tW0", "tW1", "turn",
    # vertex touchdown: the landing vertex (body); flush touchdown: the edge a-b and |b - a|
    "vB0", "vB1", "ax", "ay", "bx", "by", "L",
)
(_G, _H, _RESERVE, _A, _PSCALE, _CATCH_MARGIN, _CONE, _CLEAR_SCALE, _WIDTH, _M, _I, _RHO2,
 _MG, _P0, _P1, _V0, _V1, _BETA, _C0, _C1, _PHI_L, _THC, _NW0, _NW1, _TW0, _TW1, _TURN,
 _VB0, _VB1, _AX, _AY, _BX, _BY, _L) = range(len(PARAMS))

# touchdown: the catch rows a problem has
NO_CATCH = 0  # a state goal: the release goal rows alone
CATCH_ONLY = 1  # a catch without its touchdown rows (planner option catch_impact False)
FLUSH = 2  # an edge lands flush: a plastic line impact (6 rows)
VERTEX = 3  # a vertex lands first: impact, pivot and settling (5 + 3 n_settle rows)
TOUCHDOWN = {"none": NO_CATCH, "catch": CATCH_ONLY, "flush": FLUSH, "vertex": VERTEX}
STATE_KEYS = ("x", "y", "phi", "dx", "dy", "dphi")  # the release goal's keys, in row order


def pack_params(values: dict) -> np.ndarray:
    """``prm`` from a dict of the :data:`PARAMS` (those a problem does not use may be left
    out; they are 0)."""
    unknown = set(values) - set(PARAMS)
    if unknown:
        raise KeyError(f"unknown flight kernel parameters: {sorted(unknown)}")
    return np.array([float(values.get(k, 0.0)) for k in PARAMS], dtype=np.float64)


def pack(params: dict, goal, vertices, surfaces, fractions, settle, roll: bool,
         touchdown: str) -> tuple:
    """The kernels' arguments after the six release-state scalars, from plain values:
    ``goal`` a sequence of (key of :data:`STATE_KEYS`, target, scale) in row order,
    ``touchdown`` a key of :data:`TOUCHDOWN`, the rest as in the module docstring. Every
    array is a fresh C-contiguous float64 one, so the kernels see one signature."""
    goal = np.array([(STATE_KEYS.index(k), target, scale) for k, target, scale in goal],
                    dtype=np.float64).reshape(-1, 3)
    return (pack_params(params), goal, np.array(vertices, dtype=np.float64).reshape(-1, 2),
            np.array(surfaces, dtype=np.float64).reshape(-1, 7),
            np.array(fractions, dtype=np.float64).reshape(-1),
            np.array(settle, dtype=np.float64).reshape(-1, 2), bool(roll),
            TOUCHDOWN[touchdown])


# ------------------------------------------------------------------------ type-generic helpers
# Each has a float64 and a complex128 implementation (numba overloads); :func:`_rows` calls
# them on its scalars, whichever type they are.

def _mul(a, b):
    """a * b as numpy multiplies two complex numbers (for a product of two inputs-dependent
    scalars; a product with a real constant is a plain ``*``)."""
    raise NotImplementedError  # compiled code only


def _div(a, b):
    """a / b as numpy divides complex numbers."""
    raise NotImplementedError


def _cos_sin(z):
    """(cos z, sin z)."""
    raise NotImplementedError


def _sqrt(z):
    """The principal square root."""
    raise NotImplementedError


@overload(_mul)
def _mul_impl(a, b):
    if isinstance(a, types.Complex) and isinstance(b, types.Complex):
        def mul_complex(a, b):
            # as numpy's complex multiply rounds (module docstring): real
            # fma(ar, br, -(ai bi)), imaginary fma(ar, bi, ai br) -- not symmetric in a, b
            ar, ai = a.real, a.imag
            br, bi = b.real, b.imag
            return complex(_fma(ar, br, -(ai * bi)), _fma(ar, bi, ai * br))
        return mul_complex

    def mul_real(a, b):
        return a * b
    return mul_real


@overload(_div, jit_options={"error_model": "numpy"})
def _div_impl(a, b):
    if isinstance(a, types.Float) and isinstance(b, types.Float):
        def div_real(a, b):
            # the real part of numpy's (a + 0i) / (b + 0i): (a + 0 * 0) * (1 / (b + 0 * 0))
            return a * (1.0 / b)
        return div_real

    def div_complex(a, b):
        # numpy's complex division (its loops.c.src): Smith's algorithm, the quotient's
        # parts multiplied by the reciprocal of the scaled divisor
        ar, ai = a.real, a.imag
        br, bi = b.real, b.imag
        if abs(br) >= abs(bi):
            if br == 0.0 and bi == 0.0:
                return complex(ar / abs(br), ai / abs(br))
            rat = bi / br
            scl = 1.0 / (br + bi * rat)
            return complex((ar + ai * rat) * scl, (ai - ar * rat) * scl)
        if abs(bi) >= abs(br):
            rat = br / bi
            scl = 1.0 / (bi + br * rat)
            return complex((ar * rat + ai) * scl, (ai * rat - ar) * scl)
        return complex(np.nan, np.nan)
    return div_complex


@overload(_cos_sin, jit_options={"error_model": "numpy"})
def _cos_sin_impl(z):
    if isinstance(z, types.Float):
        def cos_sin_real(z):
            return math.cos(z), math.sin(z)
        return cos_sin_real

    def cos_sin_complex(z):
        # cos(x + iy) = cos x cosh y - i sin x sinh y, sin(x + iy) = sin x cosh y
        # + i cos x sinh y, as glibc's ccos and csin (and numpy) compute them
        x, y = z.real, z.imag
        c, s = math.cos(x), math.sin(x)
        if abs(y) < 1e-9:  # a complex step: cosh y and sinh y round to 1 and y
            ch, sh = 1.0, y
        else:
            ch, sh = math.cosh(y), math.sinh(y)
        return complex(c * ch, -(s * sh)), complex(s * ch, c * sh)
    return cos_sin_complex


@overload(_sqrt, jit_options={"error_model": "numpy"})
def _sqrt_impl(z):
    if isinstance(z, types.Float):
        def sqrt_real(z):
            # the real part of the complex root: 0 for a negative z (q < 0 only by rounding)
            if z < 0.0:
                return 0.0
            return math.sqrt(z)
        return sqrt_real

    def sqrt_complex(z):
        # glibc's csqrt for finite z (numpy's complex sqrt gives the same bits where the
        # imaginary part is a complex step)
        x, y = z.real, z.imag
        if y == 0.0:
            if x < 0.0:
                return complex(0.0, math.copysign(math.sqrt(-x), y))
            return complex(math.sqrt(x), y)
        d = math.hypot(x, y)
        if x > 0.0:
            r = math.sqrt(0.5 * (d + x))
            s = 0.5 * (y / r)
        else:
            s = math.sqrt(0.5 * (d - x))
            r = abs(0.5 * (y / s))
        return complex(r, math.copysign(s, y))
    return sqrt_complex


@numba.njit(cache=True, inline="always")
def _sign(x):
    """np.sign of a float (nan for nan)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


# ------------------------------------------------------------------------------ the rows
@numba.njit(cache=True)
def _n_rows(n_goal, touchdown, n_clear, n_settle):
    """The row count: the goal rows, then (with a catch) timing, braking-first, the
    touchdown rows and the clearance rows."""
    if touchdown == NO_CATCH:
        return n_goal
    n_touch = 0
    if touchdown == FLUSH:
        n_touch = 6
    elif touchdown == VERTEX:
        n_touch = 5 + 3 * n_settle
    return n_goal + 2 + n_touch + n_clear


@numba.njit(cache=True, error_model="numpy")
def _rows(th, dth, psi, dpsi, tf, mu, prm, goal, verts, surfs, fr, settle, roll, touchdown,
          out):
    """Write the flight block's rows at one release state into ``out`` (the type of the
    inputs: float64 or complex128), in the reference's order and by its operations."""
    G = prm[_G]
    A = prm[_A]
    mu = mu * (1.0 - prm[_RESERVE])
    ct, st = _cos_sin(th)
    if roll:
        P0, P1, v0, v1, beta = prm[_P0], prm[_P1], prm[_V0], prm[_V1], prm[_BETA]
        cb, sb = _cos_sin(beta + psi)
        rx = cb * v0 - sb * v1
        ry = sb * v0 + cb * v1
        w = dth + dpsi
        # world: x = R(P - r); v = dth perp(R P) - w perp(R r)
        PxW, PyW = ct * P0 - st * P1, st * P0 + ct * P1
        rxW, ryW = _mul(ct, rx) - _mul(st, ry), _mul(st, rx) + _mul(ct, ry)
        x0, y0 = PxW - rxW, PyW - ryW
        vx0 = _mul(-dth, PyW) + _mul(w, ryW)
        vy0 = _mul(dth, PxW) - _mul(w, rxW)
        phi0 = th + beta + psi
    else:
        c0, c1 = prm[_C0], prm[_C1]
        x0, y0 = ct * c0 - st * c1, st * c0 + ct * c1
        vx0, vy0 = _mul(-dth, y0), _mul(dth, x0)
        w = dth + 0.0 * psi
        phi0 = th + prm[_PHI_L]
    xf = x0 + _mul(vx0, tf)
    yf = y0 + _mul(vy0, tf) - 0.5 * G * _mul(tf, tf)
    phif = phi0 + _mul(w, tf)
    dx, dy = vx0, vy0 - G * tf
    i = 0
    for k in range(goal.shape[0]):  # state (x, y, phi, dx, dy, dphi)[key] - target, scaled
        key = int(goal[k, 0])
        if key == 0:
            v = xf
        elif key == 1:
            v = yf
        elif key == 2:
            v = phif
        elif key == 3:
            v = dx
        elif key == 4:
            v = dy
        else:
            v = w
        out[i] = _div(v - goal[k, 1], goal[k, 2])
        i += 1
    if touchdown == NO_CATCH:
        return
    thc = prm[_THC]
    # time-optimal bang-bang from (th, dth) to rest at thc; its first arc must brake
    sgn = _sign(dth.real)
    stop = _div(_mul(dth, dth), 2 * A) * sgn
    d = thc - th
    s = 1.0 if (d - stop).real >= 0 else -1.0
    q = s * A * d + 0.5 * _mul(dth, dth)
    vp = s * _sqrt(q)
    tbb = _div(2 * vp - dth, s * A)
    out[i] = _div(tf - tbb - prm[_CATCH_MARGIN], 0.1)
    out[i + 1] = sgn * (th + stop - thc)  # braking first: rad
    i += 2
    m, I, e, mg = prm[_M], prm[_I], prm[_CONE], prm[_MG]
    nW0, nW1, tW0, tW1 = prm[_NW0], prm[_NW1], prm[_TW0], prm[_TW1]
    if touchdown == FLUSH:
        # the edge lands flat: a plastic line impact stops the object on the resting arm
        cf, sf = _cos_sin(phif)
        ax, ay, bx, by = prm[_AX], prm[_AY], prm[_BX], prm[_BY]
        q1x, q1y = cf * ax - sf * ay, sf * ax + cf * ay
        q2x, q2y = cf * bx - sf * by, sf * bx + cf * by
        Jx, Jy = -m * dx, -m * dy
        Jn = Jx * nW0 + Jy * nW1
        Jt = Jx * tW0 + Jy * tW1
        q1n = q1x * nW0 + q1y * nW1
        q1t = q1x * tW0 + q1y * tW1
        Hang = -I * w
        j2n = _div(Hang - (_mul(q1t, Jn) - _mul(q1n, Jt)), prm[_L])
        j1n = Jn - j2n
        v1n = (dx - _mul(w, q1y)) * nW0 + (dy + _mul(w, q1x)) * nW1
        v2n = (dx - _mul(w, q2y)) * nW0 + (dy + _mul(w, q2x)) * nW1
        out[i] = _div(j1n, m) - e
        out[i + 1] = _div(j2n, m) - e
        out[i + 2] = _div(_mul(mu, Jn) - Jt, m) - e
        out[i + 3] = _div(_mul(mu, Jn) + Jt, m) - e
        out[i + 4] = -v1n - e
        out[i + 5] = -v2n - e
        i += 6
    elif touchdown == VERTEX:
        # touchdown on a vertex: a sticking plastic impact (sticking_impulse), then the
        # pivot on the resting arm, at touchdown and at each settling angle
        cf, sf = _cos_sin(phif)
        vB0, vB1 = prm[_VB0], prm[_VB1]
        rx = cf * vB0 - sf * vB1
        ry = sf * vB0 + cf * vB1
        vcx = dx - _mul(w, ry)
        vcy = dy + _mul(w, rx)
        k11 = 1 / m + _div(_mul(ry, ry), I)
        k12 = _div(_mul(-rx, ry), I)
        k22 = 1 / m + _div(_mul(rx, rx), I)
        det = _mul(k11, k22) - _mul(k12, k12)
        Jx = _div(-(_mul(k22, vcx) - _mul(k12, vcy)), det)
        Jy = _div(-(_mul(-k12, vcx) + _mul(k11, vcy)), det)
        Jn = Jx * nW0 + Jy * nW1
        Jt = Jx * tW0 + Jy * tW1
        out[i] = _div(_mul(mu, Jn) - Jt, m) - e  # m/s
        out[i + 1] = _div(_mul(mu, Jn) + Jt, m) - e
        w_after = _div(I * w + m * (_mul(-rx, dy) + _mul(ry, dx)),
                       I + m * (_mul(rx, rx) + _mul(ry, ry)))
        out[i + 2] = prm[_TURN] * w_after  # rad/s
        rho2 = prm[_RHO2]
        alpha = _div(rx * G, rho2 + _mul(rx, rx) + _mul(ry, ry))
        wa2 = _mul(w_after, w_after)
        Fx = m * (_mul(alpha, ry) + _mul(wa2, rx))
        Fy = m * (G - _mul(alpha, rx) + _mul(wa2, ry))
        Fn = Fx * nW0 + Fy * nW1
        Ft = Fx * tW0 + Fy * tW1
        out[i + 3] = _div(_mul(mu, Fn) - Ft, mg) - e
        out[i + 4] = _div(_mul(mu, Fn) + Ft, mg) - e
        i += 5
        D = rho2 + _mul(rx, rx) + _mul(ry, ry)
        yc0 = -ry
        for f in range(settle.shape[0]):  # per settling fraction: cone -, cone +, w2
            qx, qy = settle[f, 0], settle[f, 1]
            w2 = wa2 - _div(2 * G * (-qy - yc0), D)
            al = _div(qx * G, D)
            Fx = m * (al * qy + w2 * qx)
            Fy = m * (G - al * qx + w2 * qy)
            Fn = Fx * nW0 + Fy * nW1
            Ft = Fx * tW0 + Fy * tW1
            out[i] = _div(_mul(mu, Fn) - Ft, mg) - e
            out[i + 1] = _div(_mul(mu, Fn) + Ft, mg) - e
            out[i + 2] = w2  # rad^2/s^2
            i += 3
    # clearance: every vertex stays on the outer side of every arm surface it is over, at
    # the flight samples, with the arm on its bang-bang path; the row is the lowest term,
    # over the vertices (outer) and surfaces (inner), by real part (the first if tied)
    t1 = _div(vp - dth, s * A)
    half_sA = 0.5 * s * A
    th1 = th + _mul(dth, t1) + half_sA * _mul(t1, t1)
    clear_scale, lo_height = prm[_CLEAR_SCALE], -prm[_WIDTH]
    for j in range(fr.shape[0]):
        tt = tf * fr[j]
        tb = tt - t1
        if tb.real <= 0:
            tha = th + _mul(dth, tt) + half_sA * _mul(tt, tt)
        elif (tt - tbb).real <= 0:
            tha = th1 + _mul(vp, tb) - half_sA * _mul(tb, tb)
        else:
            tha = thc + 0.0 * th
        xo = x0 + _mul(vx0, tt)
        yo = y0 + _mul(vy0, tt) - 0.5 * G * _mul(tt, tt)
        po = phi0 + _mul(w, tt)
        cp, sp = _cos_sin(po)
        ca, sa = _cos_sin(tha)
        best = 1.0 + 0.0 * th
        first = True
        for a in range(verts.shape[0]):
            VX, VY = verts[a, 0], verts[a, 1]
            vxw = xo + cp * VX - sp * VY
            vyw = yo + sp * VX + cp * VY
            lx = _mul(ca, vxw) + _mul(sa, vyw)
            ly = _mul(-sa, vxw) + _mul(ca, vyw)
            for b in range(surfs.shape[0]):
                rel_x, rel_y = lx - surfs[b, 0], ly - surfs[b, 1]
                along = rel_x * surfs[b, 2] + rel_y * surfs[b, 3]
                height = rel_x * surfs[b, 4] + rel_y * surfs[b, 5]
                if (along.real >= 0) and (along.real <= surfs[b, 6]) \
                        and (height.real > lo_height):
                    term = _div(height, clear_scale)
                else:
                    term = 1.0 + 0.0 * height
                # np.argmin: the first minimum, or the first nan
                if first or (best.real == best.real
                             and (term.real < best.real or term.real != term.real)):
                    best = term
                    first = False
        out[i] = best
        i += 1


@numba.njit(cache=True, error_model="numpy")
def flight_values(th, dth, psi, dpsi, tf, mu, prm, goal, verts, surfs, fr, settle, roll,
                  touchdown):
    """The flight block's values (m,) at one release state (see the module docstring)."""
    m = _n_rows(goal.shape[0], touchdown, fr.shape[0], settle.shape[0])
    vals = np.empty(m)
    _rows(th, dth, psi, dpsi, tf, mu, prm, goal, verts, surfs, fr, settle, roll, touchdown,
          vals)
    return vals


@numba.njit(cache=True, error_model="numpy")
def flight_jacobian(th, dth, psi, dpsi, tf, mu, prm, goal, verts, surfs, fr, settle, roll,
                    touchdown):
    """The values (m,) and the partials (m, 6) w.r.t. (th, dth, psi, dpsi, tf, mu) of the
    flight block at one release state: the values as :func:`flight_values` computes them,
    the partials by complex steps of h = ``prm[_H]``, one input at a time."""
    m = _n_rows(goal.shape[0], touchdown, fr.shape[0], settle.shape[0])
    vals = np.empty(m)
    _rows(th, dth, psi, dpsi, tf, mu, prm, goal, verts, surfs, fr, settle, roll, touchdown,
          vals)
    h = prm[_H]
    parts = np.empty((m, 6))
    z = np.empty(m, dtype=np.complex128)
    for j in range(6):  # copy j: i h added to input j
        _rows(complex(th, h if j == 0 else 0.0), complex(dth, h if j == 1 else 0.0),
              complex(psi, h if j == 2 else 0.0), complex(dpsi, h if j == 3 else 0.0),
              complex(tf, h if j == 4 else 0.0), complex(mu, h if j == 5 else 0.0),
              prm, goal, verts, surfs, fr, settle, roll, touchdown, z)
        for r in range(m):
            parts[r, j] = z[r].imag / h
    return vals, parts
