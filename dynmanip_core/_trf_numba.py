"""Compiled (numba) kernels of :func:`dynmanip_core.trf.least_squares_trf`: an iteration's
scaled trust-region problem, and a trial step.

Imported lazily, at the first restoration, and cached in ``__pycache__`` (``cache=True``).
They make the floating-point operations of scipy's trf (scipy/optimize/_lsq/trf.py and
common.py; BSD-3-Clause, Copyright (c) 2001-2002 Enthought, Inc. and 2003-2024 SciPy
Developers) in the same order, so the iterates are scipy's to the last bit (test_trf.py).
No ``fastmath``. Four details make it so:

* dot products and matrix-vector products are ``np.dot``, which numba hands to the same
  BLAS routines (ddot, dgemv) numpy calls for the same array layouts;
* ``np.sum`` is numpy's pairwise summation (:func:`_pairwise_sum`), not a running sum;
* numpy computes ``a ** 2`` as a product and ``a ** 0.5`` as a square root for arrays, but
  a scalar's ``x ** 2`` and ``x ** 0.5`` and an array's ``a ** 3`` with libm's ``pow``, which
  is not always the rounded product or root. LLVM folds ``pow`` with a constant exponent of
  2 or 0.5 into those, so the kernels take the exponents as an argument (``POW``), read at
  run time: ``pow`` is then called;
* Python's ``max`` and ``min`` of two floats keep the first unless the second is larger
  (smaller), and numpy's ``maximum``, ``min`` and ``argmin`` let a NaN through; the kernels
  do the same.
"""
from __future__ import annotations

import math

import numba
import numpy as np

EPS = np.finfo(float).eps
POW = np.array([2.0, 0.5, 3.0])  # the exponents libm's pow is called with


@numba.njit(cache=True)
def _norm(x):
    return math.sqrt(np.dot(x, x))


@numba.njit(cache=True)
def _max(a, b):  # Python's max(a, b)
    return b if b > a else a


@numba.njit(cache=True)
def _min(a, b):  # Python's min(a, b)
    return b if b < a else a


@numba.njit(cache=True)
def _pairwise_sum(a):
    """numpy's sum of a contiguous 1-D float64 array of at most 128 entries: eight running
    sums, combined as a tree, then the tail."""
    n = a.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    i = 8
    while i < n - (n % 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return res


@numba.njit(cache=True)
def scaled_problem(x, g, f, J, lb, ub, J_aug, f_aug):
    """The Coleman-Li scaling at x and the iteration's augmented least squares: fills
    J_aug = [J diag(d); diag(sqrt(g dv))] and f_aug = [f; 0]; returns (g_norm, d, diag_h,
    g_h), g_norm = |g v|_inf the first-order optimality."""
    n, m = x.shape[0], f.shape[0]
    v = np.ones(n)
    dv = np.zeros(n)
    for i in range(n):
        if g[i] < 0 and np.isfinite(ub[i]):
            v[i] = ub[i] - x[i]
            dv[i] = -1.0
        if g[i] > 0 and np.isfinite(lb[i]):
            v[i] = x[i] - lb[i]
            dv[i] = 1.0
    g_norm = -np.inf
    for i in range(n):
        a = abs(g[i] * v[i])
        if a > g_norm or a != a:
            g_norm = a
            if a != a:
                break
    d = np.sqrt(v)
    diag_h = g * dv
    g_h = d * g
    f_aug[:m] = f
    f_aug[m:] = 0.0
    for i in range(m):
        for j in range(n):
            J_aug[i, j] = J[i, j] * d[j]
    J_aug[m:] = 0.0
    for j in range(n):
        J_aug[m + j, j] = math.sqrt(diag_h[j])
    return g_norm, d, diag_h, g_h


@numba.njit(cache=True)
def _phi_and_derivative(alpha, suf, s, Delta, POW):
    denom = s * s + alpha
    p_norm = _norm(suf / denom)
    denom3 = np.empty_like(denom)
    for i in range(denom.shape[0]):
        denom3[i] = math.pow(denom[i], POW[2])
    return p_norm - Delta, -_pairwise_sum(suf * suf / denom3) / p_norm


@numba.njit(cache=True)
def _solve_trust_region(n, m, uf, s, V, Delta, alpha, POW):
    """More's min |J p + f| over |p| <= Delta from J's SVD (V = its right singular
    vectors, uf = U^T f): (p, alpha), alpha the Levenberg-Marquardt parameter."""
    suf = s * uf
    full_rank = False
    if m >= n:
        full_rank = s[n - 1] > EPS * m * s[0]
    if full_rank:
        p = -np.dot(V, uf / s)
        if _norm(p) <= Delta:
            return p, 0.0
    alpha_upper = _norm(suf) / Delta
    if full_rank:
        phi, phi_prime = _phi_and_derivative(0.0, suf, s, Delta, POW)
        alpha_lower = -phi / phi_prime
    else:
        alpha_lower = 0.0
    if not full_rank and alpha == 0:
        alpha = _max(0.001 * alpha_upper, math.pow(alpha_lower * alpha_upper, POW[1]))
    for _ in range(10):
        if alpha < alpha_lower or alpha > alpha_upper:
            alpha = _max(0.001 * alpha_upper, math.pow(alpha_lower * alpha_upper, POW[1]))
        phi, phi_prime = _phi_and_derivative(alpha, suf, s, Delta, POW)
        if phi < 0:
            alpha_upper = alpha
        ratio = phi / phi_prime
        alpha_lower = _max(alpha_lower, alpha - ratio)
        alpha -= (phi + Delta) * ratio / Delta
        if abs(phi) < 0.01 * Delta:
            break
    p = -np.dot(V, suf / (s * s + alpha))
    p *= Delta / _norm(p)
    return p, alpha


@numba.njit(cache=True)
def _step_to_bound(x, s, lb, ub):
    """Least t >= 0 at which x + t s meets a bound, and which entries meet it there."""
    n = x.shape[0]
    steps = np.full(n, np.inf)
    for i in range(n):
        if s[i] != 0:
            a = (lb[i] - x[i]) / s[i]
            b = (ub[i] - x[i]) / s[i]
            steps[i] = a if (a >= b or a != a) else b
    min_step = steps[0]
    for i in range(1, n):
        if min_step != min_step:
            break
        if steps[i] < min_step or steps[i] != steps[i]:
            min_step = steps[i]
    hits = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        hits[i] = steps[i] == min_step and s[i] != 0
    return min_step, hits


@numba.njit(cache=True)
def _quadratic(J, g, s, diag):
    Js = np.dot(J, s)
    q = np.dot(Js, Js)
    q += np.dot(s * diag, s)
    return 0.5 * q + np.dot(s, g)


@numba.njit(cache=True)
def _quadratic_1d(J, g, s, diag):
    v = np.dot(J, s)
    a = np.dot(v, v)
    a += np.dot(s * diag, s)
    a *= 0.5
    return a, np.dot(g, s)


@numba.njit(cache=True)
def _quadratic_1d_from(J, g, s, diag, s0):
    v = np.dot(J, s)
    a = np.dot(v, v)
    a += np.dot(s * diag, s)
    a *= 0.5
    b = np.dot(g, s)
    u = np.dot(J, s0)
    b += np.dot(u, v)
    c = 0.5 * np.dot(u, u) + np.dot(g, s0)
    b += np.dot(s0 * diag, s)
    c += 0.5 * np.dot(s0 * diag, s0)
    return a, b, c


@numba.njit(cache=True)
def _minimize_1d(a, b, lb, ub, c):
    """Least of t (a t + b) + c over [lb, ub] and the extremum inside: (t, value)."""
    t = np.empty(3)
    t[0], t[1] = lb, ub
    k = 2
    if a != 0:
        extremum = -0.5 * b / a
        if lb < extremum < ub:
            t[2] = extremum
            k = 3
    best_t, best_y = t[0], t[0] * (a * t[0] + b) + c
    if best_y == best_y:
        for i in range(1, k):
            y = t[i] * (a * t[i] + b) + c
            if y < best_y or y != y:
                best_t, best_y = t[i], y
                if y != y:
                    break
    return best_t, best_y


@numba.njit(cache=True)
def _intersect_trust_region(x, s, Delta, POW):
    a = np.dot(s, s)
    if a == 0:
        raise ValueError("`s` is zero.")
    b = np.dot(x, s)
    c = np.dot(x, x) - math.pow(Delta, POW[0])
    if c > 0:
        raise ValueError("`x` is not within the trust region.")
    d = math.sqrt(b * b - a * c)
    q = -(b + math.copysign(d, b))
    t1, t2 = q / a, c / q
    return (t1, t2) if t1 < t2 else (t2, t1)


@numba.njit(cache=True)
def _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta, POW):
    """The best of the trust-region step cut back inside the bounds, its reflection off
    the first bound hit and the scaled steepest-descent step, by the quadratic model:
    (step, its hat-space form, predicted reduction)."""
    x_p = x + p
    inside = True
    for i in range(x.shape[0]):
        if not (x_p[i] >= lb[i] and x_p[i] <= ub[i]):
            inside = False
    if inside:
        return p, p_h, -_quadratic(J_h, g_h, p_h, diag_h)
    p_stride, hits = _step_to_bound(x, p, lb, ub)
    r_h = p_h.copy()
    for i in range(r_h.shape[0]):
        if hits[i]:
            r_h[i] *= -1
    r = d * r_h
    p *= p_stride
    p_h *= p_stride
    x_on_bound = x + p
    to_tr = _intersect_trust_region(p_h, r_h, Delta, POW)[1]
    to_bound = _step_to_bound(x_on_bound, r, lb, ub)[0]
    r_stride = _min(to_bound, to_tr)
    if r_stride > 0:
        r_stride_l = (1 - theta) * p_stride / r_stride
        r_stride_u = theta * to_bound if r_stride == to_bound else to_tr
    else:
        r_stride_l, r_stride_u = 0.0, -1.0
    r_value = np.inf
    if r_stride_l <= r_stride_u:
        a, b, c = _quadratic_1d_from(J_h, g_h, r_h, diag_h, p_h)
        r_stride, r_value = _minimize_1d(a, b, r_stride_l, r_stride_u, c)
        r_h *= r_stride
        r_h += p_h
        r = r_h * d
    p *= theta
    p_h *= theta
    p_value = _quadratic(J_h, g_h, p_h, diag_h)
    ag_h = -g_h
    ag = d * ag_h
    to_tr = Delta / _norm(ag_h)
    to_bound = _step_to_bound(x, ag, lb, ub)[0]
    ag_stride = theta * to_bound if to_bound < to_tr else to_tr
    a, b = _quadratic_1d(J_h, g_h, ag_h, diag_h)
    ag_stride, ag_value = _minimize_1d(a, b, 0.0, ag_stride, 0.0)
    ag_h *= ag_stride
    ag *= ag_stride
    if p_value < r_value and p_value < ag_value:
        return p, p_h, -p_value
    if r_value < p_value and r_value < ag_value:
        return r, r_h, -r_value
    return ag, ag_h, -ag_value


@numba.njit(cache=True)
def trial_step(uf, s, Vt, Delta, alpha, x, J_h, diag_h, g_h, d, lb, ub, theta, POW):
    """One trial step of an iteration: the trust-region solution, the step chosen from it
    and moved strictly inside the bounds.  Returns (x_new, |step_h|, predicted reduction,
    alpha, |step|, |x|)."""
    n, m = x.shape[0], J_h.shape[0]
    p_h, alpha = _solve_trust_region(n, m, uf, s, Vt.T, Delta, alpha, POW)
    p = d * p_h
    step, step_h, predicted = _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub,
                                           theta, POW)
    x_new = x + step
    for i in range(n):  # on or past a bound: the next float inside it
        if x_new[i] >= ub[i]:
            x_new[i] = np.nextafter(ub[i], lb[i])
        elif x_new[i] <= lb[i]:
            x_new[i] = np.nextafter(lb[i], ub[i])
        if x_new[i] < lb[i] or x_new[i] > ub[i]:
            x_new[i] = 0.5 * (lb[i] + ub[i])
    return x_new, _norm(step_h), predicted, alpha, _norm(step), _norm(x)
