"""Compiled (numba) kernels of the planner's per-sample mechanics: the complex-step values and
partials of the grasp, roll and roll-landing blocks of
:class:`dynmanip_core.problem.ManipulationProblem`.

Imported lazily, by the first evaluation of one of those blocks (or by
:func:`dynmanip_core.problem.warm_up`), so that importing the planner does not import numba.
The functions are compiled once per machine and cached in ``__pycache__`` (``cache=True``);
a later process loads them in about 40 ms, after numba's own start (about 1 s here, which
the first compiled kernel a process loads pays, these or the roll's).

Each kernel does what ``complex_step(fun, inputs, values_only)`` does with the block's numpy
function ``fun`` (``ManipulationProblem._grasp_sample``, ``._roll_sample``, ``add_roll``'s
``landing`` and ``._tip_on_row``, kept as the reference): it evaluates ``fun`` on k complex
copies of the inputs, copy j with ``i h`` added to input j (one copy, input 0 perturbed, for
values alone), and returns the real parts of copy 0 as the values (m, p) and the imaginary
parts over h as the partials, laid out (m, k, p) as complex_step's before its moveaxis (the
caller takes the (m, p, k) view, so that numpy's einsum over them rounds the same; the
compiled chain rule, :func:`chain_partials`, sums as that einsum does). The
complex numbers are pairs of floats here, and every operation rounds as numpy's does on this
project's machines, so the values and the partials are the reference's to the last bit
(``test/test_sample_kernels.py`` checks that):

* ``a * b`` of two complex arrays: numpy's SIMD loop (AVX2 with FMA, the X86_V3 dispatch
  target) rounds it as (fma(a.re, b.re, -(a.im b.im)), fma(a.re, b.im, a.im b.re));
  :func:`_mul` does the same with LLVM's ``llvm.fma`` (a single rounding on every CPU). A real
  scalar c is the complex (c, 0), on its side of the product (:func:`_mulr`, :func:`_rmul`):
  then signed zeros come out as in numpy too; ``x ** 2`` is ``x * x``;
* ``a / b``: Smith's algorithm with the reciprocal of the scaled divisor, as numpy's loop
  (:func:`_div`); a division by a real scalar D (:func:`_divr`) is in effect a
  multiplication by 1 / D, not a division, in the values too;
* ``sin``, ``cos``, ``sqrt`` of a complex number: glibc's ``csin``, ``ccos`` and ``csqrt``
  (numpy calls them), written out in :func:`_sincos` and :func:`_sqrt` with the libm
  functions they use;
* no ``fastmath``: LLVM may then neither reassociate nor contract a multiply and an add;
  ``error_model="numpy"``: a division by zero gives inf or NaN, as in numpy, rather than
  raising.

A numpy whose complex multiply rounds otherwise (no FMA) makes the reference differ from
these kernels in the last bits of the partials; the test probes for it and then checks
agreement to rounding only.

The selections of the reference follow the real parts of each copy, as ``np.where`` and
``np.argmin`` on ``.real`` do: an obstacle row's ``over`` mask and its minimum over the
vertices (:func:`_obstacle_row`, the first smallest, or the first NaN), the tip-on row's
kinetic energy and barrier cases.

Physical constants (``GRAVITY``), the geometry and the planner options come in as arguments,
packed into one float array per block (its layout: the ``*_PARAMS`` names below) rather
than read as globals: numba freezes globals into the compiled code, and the cache would not
notice a change to them.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ._roll_numba import _fma  # a * b + c with one rounding (llvm.fma)

#: layouts of the ``par`` arrays (built by ManipulationProblem); the names are those of the
#: reference functions in dynmanip_core/problem.py
GRASP_PARAMS = ("keep_mu", "c0", "c1", "t0", "t1", "n0", "n1", "m", "I", "q10", "q11", "L",
                "J_arm", "viscous", "tau_lim", "mg", "peak_torque", "gravity",
                "clearance_scale")
ROLL_PARAMS = ("keep_mu", "beta", "v0", "v1", "P0", "P1", "D", "m", "t0", "t1", "n0", "n1",
               "J_arm", "viscous", "m_rho2", "tau_lim", "peak_torque", "mg", "cone_margin",
               "lo", "hi", "gravity", "clearance_scale")
LANDING_PARAMS = ("keep_mu", "beta", "v0", "v1", "w0", "w1", "m", "I", "t0", "t1", "n0", "n1",
                  "cone_margin", "tip_on", "P0", "P1", "gravity", "sense", "keep_energy",
                  "tip_scale")
#: columns of an obstacle row of ``obst`` (one row per task obstacle)
OBSTACLE_COLUMNS = ("a0", "a1", "tx", "ty", "nx", "ny", "L", "thickness")


# complex numbers as (re, im) pairs, rounded as numpy rounds them ---------------------------
# A real operand c of the reference is numpy's complex (c, 0): the helpers with an r take it
# on the side it stands in the reference's expression, so that signed zeros come out as there.
@numba.njit(cache=True, error_model="numpy", inline="always")
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1])


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1])


@numba.njit(cache=True, error_model="numpy", inline="always")
def _neg(a):
    return (-a[0], -a[1])


@numba.njit(cache=True, error_model="numpy", inline="always")
def _radd(c, a):
    """c + a, c real."""
    return (c + a[0], 0.0 + a[1])


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rsub(c, a):
    """c - a, c real."""
    return (c - a[0], 0.0 - a[1])


@numba.njit(cache=True, error_model="numpy", inline="always")
def _subr(a, c):
    """a - c, c real."""
    return (a[0] - c, a[1] - 0.0)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _mul(a, b):
    """a * b as numpy's AVX2/FMA loop rounds it."""
    return (_fma(a[0], b[0], -(a[1] * b[1])), _fma(a[0], b[1], a[1] * b[0]))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _mulr(a, c):
    """a * c, c real."""
    return _mul(a, (c, 0.0))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _rmul(c, a):
    """c * a, c real."""
    return _mul((c, 0.0), a)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _div(a, b):
    """a / b: Smith's algorithm with the reciprocal of the scaled divisor, as numpy's
    complex division loop."""
    ar, ai, br, bi = a[0], a[1], b[0], b[1]
    abr, abi = abs(br), abs(bi)
    if abr >= abi:
        if abr == 0.0 and abi == 0.0:
            return (ar / abr, ai / abr)
        rat = bi / br
        scl = 1.0 / (br + bi * rat)
        return ((ar + ai * rat) * scl, (ai - ar * rat) * scl)
    rat = br / bi
    scl = 1.0 / (bi + br * rat)
    return ((ar * rat + ai) * scl, (ai * rat - ar) * scl)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _divr(a, c):
    """a / c, c real: a / (c, 0), in effect a multiplication by 1 / c."""
    return _div(a, (c, 0.0))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sincos(a, s, c, hyp):
    """sin and cos of a = (x, y), given s = sin(x) and c = cos(x) (the same for every
    perturbed copy of a sample, so computed once): glibc's csin, (cosh(y) s, sinh(y) c), and
    its ccos, ccosh(-y + i x) = (cosh(-y) c, sinh(-y) s) (finite arguments). The imaginary
    part is the step h or 0 here: cosh(0) = 1 and sinh(+-0) = +-0, and ``hyp`` = (h, cosh(h),
    sinh(h), sinh(-h)) (:func:`_hyperbolic`), without a libm call."""
    y = a[1]
    if y == 0.0:
        ch, sh, shm = 1.0, y, -y
    elif y == hyp[0]:
        ch, sh, shm = hyp[1], hyp[2], hyp[3]
    else:
        ch, sh, shm = math.cosh(y), math.sinh(y), math.sinh(-y)
    return (ch * s, sh * c), (ch * c, shm * s)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _hyperbolic(h):
    """(h, cosh(h), sinh(h), sinh(-h)) for :func:`_sincos`."""
    return (h, math.cosh(h), math.sinh(h), math.sinh(-h))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _sqrt(a):
    """glibc's csqrt for a finite argument of positive real part (the planner's squared
    norms), or of zero imaginary part and non-negative real part; NaN otherwise."""
    x, y = a[0], a[1]
    if y == 0.0 and x >= 0.0:
        return (math.sqrt(x), y)
    if x > 0.0:
        r = math.sqrt(0.5 * (math.hypot(x, y) + x))
        return (r, math.copysign(0.5 * (y / r), y))
    return (math.nan, math.nan)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _put(out, r, a):
    """out[r] = a (out: (n, 2) pairs)."""
    out[r, 0] = a[0]
    out[r, 1] = a[1]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _obstacle_row(ct, st, vx, vy, ob, scale):
    """The lowest vertex over obstacle ``ob`` (a row of ``obst``): its height over
    ``scale``, or 1 where none is over it (``ManipulationProblem._obstacle_terms``; the
    minimum by real part, the first smallest or the first NaN, as ``_cmin``). ct, st: cos and
    sin of theta; vx, vy (nv, 2): the vertices' link-frame coordinates as pairs."""
    a0, a1, tx, ty, nx, ny, L, thick = ob[0], ob[1], ob[2], ob[3], ob[4], ob[5], ob[6], ob[7]
    best = (0.0, 0.0)
    for q in range(vx.shape[0]):
        px = (vx[q, 0], vx[q, 1])
        py = (vy[q, 0], vy[q, 1])
        wx = _subr(_sub(_mul(ct, px), _mul(st, py)), a0)
        wy = _subr(_add(_mul(st, px), _mul(ct, py)), a1)
        along = _add(_mulr(wx, tx), _mulr(wy, ty))
        height = _add(_mulr(wx, nx), _mulr(wy, ny))
        if along[0] >= 0 and along[0] <= L and height[0] > -thick:
            cand = _divr(height, scale)
        else:
            cand = _radd(1.0, _rmul(0.0, height))
        if q == 0:
            best = cand
        elif not (best[0] != best[0]) and (cand[0] < best[0] or cand[0] != cand[0]):
            best = cand
    return best


@numba.njit(cache=True, inline="always")
def _buffers(nr, k, p, nv, full):
    """A kernel's outputs and work rows: values (nr, p), partials (nr, k, p) (k = 0 when
    values alone), one sample's rows as (re, im) pairs, the vertices' x and y pairs."""
    return (np.empty((nr, p)), np.empty((nr, k if full else 0, p)), np.empty((nr, 2)),
            np.empty((nv, 2)), np.empty((nv, 2)))


@numba.njit(cache=True, inline="always")
def _store(row, vals, parts, i, j, h, full):
    """Copy j's rows at sample i out: their real parts (copy 0) as the values, their
    imaginary parts / h as the partials by input j."""
    if j == 0:
        for r in range(row.shape[0]):
            vals[r, i] = row[r, 0]
    if full:
        for r in range(row.shape[0]):
            parts[r, j, i] = row[r, 1] / h


@numba.njit(cache=True, error_model="numpy")
def grasp_rows(u, mu, par, vlx, vly, obst, h, full):
    """The grasp block's rows at every sample (``ManipulationProblem._grasp_sample``): end
    normal forces, cone, torque, then one row per obstacle.

    u (3, p): theta, dtheta, ddtheta; mu: the friction coefficient; par: ``GRASP_PARAMS``;
    vlx, vly (nv,): the object's vertices in link axes; obst (n_obs, 8): ``OBSTACLE_COLUMNS``;
    h: the complex step; full: the partials too (else values alone). Returns values
    (6 + n_obs, p) and partials (6 + n_obs, 4, p) w.r.t. (theta, dtheta, ddtheta, mu), or
    (6 + n_obs, 0, p) for values alone: complex_step's ``out.imag / h`` before its moveaxis,
    whose layout the caller keeps (a transposed view) so that numpy's einsum over the
    partials rounds as with complex_step's.
    """
    keep_mu, c0, c1, t0, t1, n0, n1 = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    m, I, q10, q11, L, J_arm, visc = par[7], par[8], par[9], par[10], par[11], par[12], par[13]
    tau_lim, mg, peak, G, clear = par[14], par[15], par[16], par[17], par[18]
    p, n_obs, nv = u.shape[1], obst.shape[0], vlx.shape[0]
    nk = 4 if full else 1
    vals, parts, row, vx, vy = _buffers(6 + n_obs, 4, p, nv, full)
    hyp = _hyperbolic(h)
    for i in range(p):
        x_th = u[0, i] + 0.0  # the real parts of x + (0 or i h), as complex_step's
        s_th, c_th = math.sin(x_th), math.cos(x_th)
        for j in range(nk):
            th = (x_th, h if j == 0 else 0.0)
            dth = (u[1, i] + 0.0, h if j == 1 else 0.0)
            ddth = (u[2, i] + 0.0, h if j == 2 else 0.0)
            mu_ = _mulr((mu + 0.0, h if j == 3 else 0.0), keep_mu)
            st, ct = _sincos(th, s_th, c_th, hyp)
            dth2 = _mul(dth, dth)
            ax = _add(_sub(_mulr(_neg(ddth), c1), _mulr(dth2, c0)), _rmul(G, st))
            ay = _add(_sub(_mulr(ddth, c0), _mulr(dth2, c1)), _rmul(G, ct))
            Fx, Fy = _rmul(m, ax), _rmul(m, ay)
            Ft = _add(_mulr(Fx, t0), _mulr(Fy, t1))
            Fn = _add(_mulr(Fx, n0), _mulr(Fy, n1))
            Ia = _rmul(I, ddth)
            f2n = _divr(_sub(Ia, _sub(_rmul(q10, Fn), _rmul(q11, Ft))), L)
            f1n = _sub(Fn, f2n)
            tau = _add(_add(_add(_rmul(J_arm, ddth), _rmul(visc, dth)),
                            _sub(_rmul(c0, Fy), _rmul(c1, Fx))), Ia)
            _put(row, 0, _divr(f1n, mg))
            _put(row, 1, _divr(f2n, mg))
            _put(row, 2, _divr(_sub(_mul(mu_, Fn), Ft), mg))
            _put(row, 3, _divr(_add(_mul(mu_, Fn), Ft), mg))
            _put(row, 4, _divr(_rsub(tau_lim, tau), peak))
            _put(row, 5, _divr(_radd(tau_lim, tau), peak))
            if n_obs:
                zero = _rmul(0.0, th)  # the fixed vertices as x + 0 theta
                for q in range(nv):
                    _put(vx, q, _add((vlx[q], 0.0), zero))
                    _put(vy, q, _add((vly[q], 0.0), zero))
                for o in range(n_obs):
                    _put(row, 6 + o, _obstacle_row(ct, st, vx, vy, obst[o], clear))
            _store(row, vals, parts, i, j, h, full)
    return vals, parts


@numba.njit(cache=True, error_model="numpy")
def roll_rows(u, psi, dpsi, mu, par, verts, obst, h, full):
    """The roll block's rows at every roll sample (``ManipulationProblem._roll_sample``):
    cone, torque, the psi bounds, then one row per obstacle.

    u (3, p): theta, dtheta, ddtheta; psi, dpsi (p,); mu: the friction coefficient; par:
    ``ROLL_PARAMS``; verts (nv, 2): the object's vertices in body axes; obst (n_obs, 8):
    ``OBSTACLE_COLUMNS``; h: the complex step; full: the partials too. Returns values
    (6 + n_obs, p) and partials (6 + n_obs, 6, p) w.r.t. (theta, dtheta, ddtheta, psi, dpsi,
    mu), or (6 + n_obs, 0, p) for values alone (laid out as in :func:`grasp_rows`).
    """
    keep_mu, beta, v0, v1, P0, P1, D = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    m, t0, t1, n0, n1, J_arm, visc = par[7], par[8], par[9], par[10], par[11], par[12], par[13]
    m_rho2, tau_lim, peak, mg, e = par[14], par[15], par[16], par[17], par[18]
    lo, hi, G, clear = par[19], par[20], par[21], par[22]
    p, n_obs, nv = u.shape[1], obst.shape[0], verts.shape[0]
    nk = 6 if full else 1
    vals, parts, row, vx, vy = _buffers(6 + n_obs, 6, p, nv, full)
    hyp = _hyperbolic(h)
    for i in range(p):
        x_th, x_psi = u[0, i] + 0.0, psi[i] + 0.0
        s_th, c_th = math.sin(x_th), math.cos(x_th)
        s_b, c_b = math.sin(beta + x_psi), math.cos(beta + x_psi)
        for j in range(nk):
            th = (x_th, h if j == 0 else 0.0)
            dth = (u[1, i] + 0.0, h if j == 1 else 0.0)
            ddth = (u[2, i] + 0.0, h if j == 2 else 0.0)
            ps = (x_psi, h if j == 3 else 0.0)
            dps = (dpsi[i] + 0.0, h if j == 4 else 0.0)
            mu_ = _mulr((mu + 0.0, h if j == 5 else 0.0), keep_mu)
            sb, cb = _sincos(_radd(beta, ps), s_b, c_b, hyp)
            rx = _sub(_mulr(cb, v0), _mulr(sb, v1))
            ry = _add(_mulr(sb, v0), _mulr(cb, v1))
            st, ct = _sincos(th, s_th, c_th, hyp)
            dth2 = _mul(dth, dth)
            ax = _add(_sub(_mulr(_neg(ddth), P1), _mulr(dth2, P0)), _rmul(G, st))
            ay = _add(_sub(_mulr(ddth, P0), _mulr(dth2, P1)), _rmul(G, ct))
            alpha = _divr(_sub(_mul(rx, ay), _mul(ry, ax)), D)
            w = _add(dth, dps)
            w2 = _mul(w, w)
            Fx = _rmul(m, _add(_add(ax, _mul(alpha, ry)), _mul(w2, rx)))
            Fy = _rmul(m, _add(_sub(ay, _mul(alpha, rx)), _mul(w2, ry)))
            Ft = _add(_mulr(Fx, t0), _mulr(Fy, t1))
            Fn = _add(_mulr(Fx, n0), _mulr(Fy, n1))
            cx, cy = _rsub(P0, rx), _rsub(P1, ry)
            tau = _add(_add(_add(_rmul(J_arm, ddth), _rmul(visc, dth)),
                            _sub(_mul(cx, Fy), _mul(cy, Fx))), _rmul(m_rho2, alpha))
            _put(row, 0, _subr(_divr(_sub(_mul(mu_, Fn), Ft), mg), e))
            _put(row, 1, _subr(_divr(_add(_mul(mu_, Fn), Ft), mg), e))
            _put(row, 2, _divr(_rsub(tau_lim, tau), peak))
            _put(row, 3, _divr(_radd(tau_lim, tau), peak))
            _put(row, 4, _subr(ps, lo))
            _put(row, 5, _rsub(hi, ps))
            if n_obs:
                for q in range(nv):  # the vertices in link axes
                    VX, VY = verts[q, 0], verts[q, 1]
                    _put(vx, q, _sub(_add(cx, _mulr(cb, VX)), _mulr(sb, VY)))
                    _put(vy, q, _add(_add(cy, _mulr(sb, VX)), _mulr(cb, VY)))
                for o in range(n_obs):
                    _put(row, 6 + o, _obstacle_row(ct, st, vx, vy, obst[o], clear))
            _store(row, vals, parts, i, j, h, full)
    return vals, parts


@numba.njit(cache=True, error_model="numpy")
def landing_rows(th_, dth_, ddth_, psi_, dpsi_, mu, par, h, full):
    """The roll landing's rows at the roll's last sample (``ManipulationProblem
    ._landing_sample``): the sticking impulse at the far vertex w in the friction cone (two
    rows), then, if ``par``'s tip_on is 1, the tip-on row (``._tip_on_row``).

    Scalars theta, dtheta, ddtheta, psi, dpsi, mu; par: ``LANDING_PARAMS``; h: the complex
    step; full: the partials too. Returns values (m,) and partials (m, 6) w.r.t. the six
    inputs, or (m, 0) for values alone; m = 2 or 3.
    """
    keep_mu, beta, v0, v1, w0, w1, m, I = par[0], par[1], par[2], par[3], par[4], par[5], \
        par[6], par[7]
    t0, t1, n0, n1, e, tip = par[8], par[9], par[10], par[11], par[12], par[13] != 0.0
    P0, P1, G, sense, keep_E, tip_scale = par[14], par[15], par[16], par[17], par[18], par[19]
    nr = 3 if tip else 2
    nk = 6 if full else 1
    vals = np.empty(nr)
    parts = np.empty((nr, 6 if full else 0))
    row = np.empty((nr, 2))
    inv_m = 1.0 / m
    hyp = _hyperbolic(h)
    x_th, x_psi = th_ + 0.0, psi_ + 0.0
    s_th, c_th = math.sin(x_th), math.cos(x_th)
    s_b, c_b = math.sin(beta + x_psi), math.cos(beta + x_psi)
    for j in range(nk):
        th = (x_th, h if j == 0 else 0.0)
        dth = (dth_ + 0.0, h if j == 1 else 0.0)
        ddth = (ddth_ + 0.0, h if j == 2 else 0.0)
        ps = (x_psi, h if j == 3 else 0.0)
        dps = (dpsi_ + 0.0, h if j == 4 else 0.0)
        mu_ = _mulr((mu + 0.0, h if j == 5 else 0.0), keep_mu)
        s_, c = _sincos(_radd(beta, ps), s_b, c_b, hyp)
        rvx, rvy = _sub(_mulr(c, v0), _mulr(s_, v1)), _add(_mulr(s_, v0), _mulr(c, v1))
        rwx, rwy = _sub(_mulr(c, w0), _mulr(s_, w1)), _add(_mulr(s_, w0), _mulr(c, w1))
        vx, vy = _mul(dps, rvy), _mul(_neg(dps), rvx)
        vwx, vwy = _sub(vx, _mul(dps, rwy)), _add(vy, _mul(dps, rwx))
        # sticking_impulse(rwx, rwy, vwx, vwy, m, I)
        k11 = _radd(inv_m, _divr(_mul(rwy, rwy), I))
        k12 = _divr(_mul(_neg(rwx), rwy), I)
        k22 = _radd(inv_m, _divr(_mul(rwx, rwx), I))
        det = _sub(_mul(k11, k22), _mul(k12, k12))
        Jx = _div(_neg(_sub(_mul(k22, vwx), _mul(k12, vwy))), det)
        Jy = _div(_neg(_add(_mul(_neg(k12), vwx), _mul(k11, vwy))), det)
        Jn = _add(_mulr(Jx, n0), _mulr(Jy, n1))
        Jt = _add(_mulr(Jx, t0), _mulr(Jy, t1))
        _put(row, 0, _subr(_divr(_sub(_mul(mu_, Jn), Jt), m), e))
        _put(row, 1, _subr(_divr(_add(_mul(mu_, Jn), Jt), m), e))
        if tip:
            # landing_spin(m, I, rv, rw, dpsi)
            rw2 = _add(_mul(rwx, rwx), _mul(rwy, rwy))
            w_plus = _div(_mul(dps, _radd(I, _rmul(m, _add(_mul(rwx, rvx), _mul(rwy, rvy))))),
                          _radd(I, _rmul(m, rw2)))
            ke = _mul(_rmul(0.5, _radd(I, _rmul(m, rw2))), _mul(w_plus, w_plus))
            if not (_rmul(sense, w_plus)[0] > 0):
                ke = _rmul(0.0, ke)
            wx = _add(_rsub(P0, rvx), rwx)
            wy = _add(_rsub(P1, rvy), rwy)
            st, ct = _sincos(th, s_th, c_th, hyp)
            dth2 = _mul(dth, dth)
            up0 = _add(_sub(_mul(_neg(ddth), wy), _mul(dth2, wx)), _rmul(G, st))
            up1 = _add(_sub(_mul(ddth, wx), _mul(dth2, wy)), _rmul(G, ct))
            # tip_on_barrier(m, up, rw, sense)
            d0x, d0y = _neg(rwx), _neg(rwy)
            barrier = _rmul(m, _sub(_mul(_sqrt(_add(_mul(up0, up0), _mul(up1, up1))),
                                         _sqrt(_add(_mul(d0x, d0x), _mul(d0y, d0y)))),
                                    _add(_mul(up0, d0x), _mul(up1, d0y))))
            if not (_rmul(sense, _sub(_mul(d0x, up1), _mul(d0y, up0)))[0] > 0):
                barrier = _rmul(0.0, barrier)
            _put(row, 2, _divr(_sub(_rmul(keep_E, barrier), ke), tip_scale))
        if j == 0:
            for r in range(nr):
                vals[r] = row[r, 0]
        if full:
            for r in range(nr):
                parts[r, j] = row[r, 1] / h
    return vals, parts


@numba.njit(cache=True)
def chain_partials_kept(parts, du, dpsi_dz, ddpsi_dz, i_mu, keep):
    """:func:`chain_partials` of the rows (m, p) with keep[m, p] only, in numpy's order of
    ``jac[keep]`` (m major): (number kept, n)."""
    jac = chain_partials(parts, du, dpsi_dz, ddpsi_dz, i_mu)
    M, P, n = jac.shape
    out = np.empty((int(keep.sum()), n))
    r = 0
    for m in range(M):
        for p in range(P):
            if keep[m, p]:
                for j in range(n):
                    out[r, j] = jac[m, p, j]
                r += 1
    return out


@numba.njit(cache=True)
def chain_partials(parts, du, dpsi_dz, ddpsi_dz, i_mu):
    """A block's Jacobian (m, p, n) from its rows' partials (m, p, k) w.r.t. the sample's
    inputs and the inputs' derivatives w.r.t. the design vector: sum over theta, dtheta,
    ddtheta of parts[..., q] du[q] (from 0, in that order, as numpy's einsum
    ``"mpk,kpn->mpn"`` sums), then, for a roll (dpsi_dz (p, n) not empty), plus
    (parts[..., 3] dpsi_dz + parts[..., 4] ddpsi_dz), then, with mu free (i_mu >= 0),
    plus mu's partial (the last input) in mu's column: the numpy reference's operations
    (``ManipulationProblem.add_grasp``, ``.add_roll``), entry by entry."""
    M, P, nk = parts.shape[0], parts.shape[1], parts.shape[2]
    n = du.shape[2]
    roll = dpsi_dz.shape[0] > 0
    out = np.empty((M, P, n))
    for m in range(M):
        for p in range(P):
            for j in range(n):
                s = 0.0
                s += parts[m, p, 0] * du[0, p, j]
                s += parts[m, p, 1] * du[1, p, j]
                s += parts[m, p, 2] * du[2, p, j]
                if roll:
                    s += parts[m, p, 3] * dpsi_dz[p, j] + parts[m, p, 4] * ddpsi_dz[p, j]
                out[m, p, j] = s
            if i_mu >= 0:
                out[m, p, i_mu] += parts[m, p, nk - 1]
    return out
