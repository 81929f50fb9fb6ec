"""Compiled (numba) kernels of :class:`dynmanip_core.bspline.UniformCubicBSpline` and of the
planner's arm-state derivatives
(:meth:`dynmanip_core.problem.ManipulationProblem._arm_derivatives`).

Imported lazily, by the first basis evaluation, so that importing the package does not
import numba. Compiled once per machine and source change, and cached in ``__pycache__``
(``cache=True``); a later process loads them in milliseconds.

They do the same floating-point operations, in the same order, as the numpy reference
(:meth:`dynmanip_core.bspline.UniformCubicBSpline._bases_reference`), so their numbers are
the same to the last bit (``test/test_bspline.py``), as :mod:`dynmanip_core._roll_numba`'s
are the roll reference's. No ``fastmath``. Three details make it so:

* the reference's local polynomials are an (n, 4) x (4, 4) numpy product, which numpy hands
  to OpenBLAS. Its gemm kernel on this project's machines (AMD EPYC, Haswell kernels)
  accumulates the four terms as fma(p3, c3, fma(p2, c2, fma(p1, c1, p0 c0))); at a single
  sample (n = 1: the motion's ends) numpy calls gemv instead, which sums
  fma(p2, c2, p0 c0) + fma(p3, c3, p1 c1). The kernel does the same with ``llvm.fma``
  (:func:`dynmanip_core._roll_numba._fma`). A BLAS that sums otherwise makes the reference,
  not these kernels, move by a rounding;
* ``tau ** 3`` and ``(M / T) ** k`` are libm's ``pow`` in both (numpy's power for an
  exponent of 3, Python's float power), ``tau ** 2`` a product;
* the values ``B @ knots`` stay numpy's (:meth:`ManipulationProblem._arm_values`).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ._roll_numba import _fma

@numba.njit(cache=True)
def bases(t, T, M, K, orders, PC, DC):
    """Basis matrices B (len(orders), n, K): d^k theta/dt^k (t_i) = B[a, i] @ knots for
    k = orders[a]; each row's four nonzeros sit at the columns j .. j + 3 of its segment j.
    PC: the power coefficients (power of tau, basis function); DC[k, p]: d^k/dtau^k tau^p =
    DC[k, p] tau^(p - k) (:mod:`dynmanip_core.bspline`'s tables)."""
    n = t.shape[0]
    no = orders.shape[0]
    B = np.zeros((no, n, K))
    MT = M / T
    scales = np.empty(no)  # (M / T)^k of each order, libm's pow as the reference's
    for a in range(no):
        scales[a] = math.pow(MT, float(orders[a]))
    tp = np.empty(4)
    pw = np.empty(4)
    for i in range(n):
        u = min(max(t[i] * MT, 0.0), float(M))  # clipped to [0, M]
        j = min(int(math.floor(u)), M - 1)
        tau = u - j
        tp[0] = 1.0
        tp[1] = tau
        tp[2] = tau * tau
        tp[3] = math.pow(tau, 3.0)
        for a in range(no):
            k = orders[a]
            scale = scales[a]
            for p in range(4):  # column p of the order's power row: coefficient tau^(p - k)
                pw[p] = tp[p - k] * DC[k, p] if p >= k else 0.0
            for c in range(4):
                if n == 1:  # numpy: a (1, 4) x (4, 4) product, BLAS's gemv
                    s = (_fma(pw[2], PC[2, c], pw[0] * PC[0, c])
                         + _fma(pw[3], PC[3, c], pw[1] * PC[1, c]))
                else:  # BLAS's gemm
                    s = pw[0] * PC[0, c]
                    for p in range(1, 4):
                        s = _fma(pw[p], PC[p, c], s)
                B[a, i, j + c] = s * scale
    return B


@numba.njit(cache=True)
def arm_derivatives(B, vals, T, t, dt_dz, dT_dz):
    """Total derivatives du (3, m, n) of theta, dtheta, ddtheta at times t w.r.t. the design
    vector: the knots' columns of B, plus theta^(k+1) dt/dz, plus d theta^(k)/dT dT/dz with
    d theta^(k)/dT = -(t / T) theta^(k+1) - k theta^(k) / T."""
    K = B.shape[2]
    m = t.shape[0]
    n = dT_dz.shape[0]
    du = np.zeros((3, m, n))
    for k in range(3):
        for i in range(m):
            for c in range(K):
                du[k, i, c] = B[k, i, c]
            dT = -(t[i] / T) * vals[k + 1, i] - k * vals[k, i] / T
            v1 = vals[k + 1, i]
            for c in range(n):
                du[k, i, c] += v1 * dt_dz[i, c] + dT * dT_dz[c]
    return du


@numba.njit(cache=True)
def speed_rows(c, T, M, vmax, dT_dz, full):
    """The speed limits' rows (vmax -+ d_i) / vmax, d_i = (c_{i+1} - c_i) M / T the
    velocity's control points, and, if ``full``, their Jacobian (2 (K - 1), n) (else an
    empty one): the numpy reference's operations, entry by entry
    (:meth:`dynmanip_core.problem.ManipulationProblem._speed_rows_reference`)."""
    K = c.shape[0]
    n = dT_dz.shape[0]
    MT = M / T
    d = np.empty(K - 1)
    vals = np.empty(2 * (K - 1))
    for i in range(K - 1):
        d[i] = (c[i + 1] - c[i]) * MT
        vals[i] = (vmax - d[i]) / vmax
        vals[K - 1 + i] = (vmax + d[i]) / vmax
    if not full:
        return vals, np.zeros((0, n))
    J = np.empty((2 * (K - 1), n))
    for i in range(K - 1):
        dT = d[i] / T
        for j in range(n):
            if j == i + 1:
                e = 1.0 * MT
            elif j == i:
                e = -1.0 * MT
            elif j < K:
                e = 0.0 * MT
            else:
                e = 0.0
            e -= dT * dT_dz[j]
            J[i, j] = -e / vmax
            J[K - 1 + i, j] = e / vmax
    return vals, J
