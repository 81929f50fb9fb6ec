"""Bounded nonlinear least squares by the trust-region-reflective method: the planner's
feasibility restoration.

This is scipy's ``least_squares(method="trf")`` (scipy/optimize/_lsq/trf.py,
``trf_bounds``; BSD-3-Clause, Copyright (c) 2001-2002 Enthought, Inc. and 2003-2024 SciPy
Developers) cut down to the one case the planner runs: a dense Jacobian, the exact
trust-region solver (one SVD per iteration), the linear loss, ``x_scale`` 1, finite or
infinite bounds.  It does the same floating-point operations in the same order (the same
numpy reductions, the same LAPACK routine for the SVD), so it returns the same iterates bit
for bit (test_trf.py compares the two on every start of the shipped tasks); what it drops is
the per-call work around them that the general routine needs and this case does not: the
argument checks, the function wrappers, the SVD's validation and its workspace query on
every call, the loss and scaling branches.  A restoration's trust-region overhead is most of
its time when an evaluation costs a fraction of a millisecond (bench/RESULTS.md, "Lean
trust-region restoration").

The method (Branch, Coleman and Li 1999): at x, with residuals f, Jacobian J and gradient
g = J^T f, the Coleman-Li scaling v (the distance to the bound the gradient points away
from, 1 where there is none) turns the bounded problem into a trust-region one in the
variables x_h = x / sqrt(v), regularised by diag(g dv); its solution (More's
Levenberg-Marquardt root-finding on one SVD) is cut back to stay strictly inside the bounds,
and compared with its reflection off the first bound hit and with the scaled
steepest-descent step, the best of the three by the quadratic model taken.
"""
from __future__ import annotations

from math import copysign

import numpy as np
from scipy.linalg import get_lapack_funcs
from scipy.linalg.lapack import _compute_lwork
from scipy.optimize import OptimizeResult

EPS = np.finfo(float).eps


class _SVD:
    """``scipy.linalg.svd(a, full_matrices=False)`` of matrices of one shape: the same
    LAPACK routine (gesdd) with the same workspace, queried once."""

    def __init__(self, a):
        self.gesdd, gesdd_lwork = get_lapack_funcs(("gesdd", "gesdd_lwork"), (a,),
                                                   ilp64="preferred")
        self.lwork = _compute_lwork(gesdd_lwork, a.shape[0], a.shape[1], compute_uv=True,
                                    full_matrices=False)

    def __call__(self, a):
        if not np.isfinite(a).all():
            raise ValueError("array must not contain infs or NaNs")
        u, s, vt, info = self.gesdd(a, compute_uv=True, lwork=self.lwork,
                                    full_matrices=False, overwrite_a=False)
        if info > 0:
            raise np.linalg.LinAlgError("SVD did not converge")
        if info < 0:
            raise ValueError(f"illegal value in {-info}th argument of internal gesdd")
        return u, s, vt


def _norm(x):
    return np.sqrt(x.dot(x))  # numpy.linalg.norm of a 1-D real array, as it computes it


def _cl_scaling(x, g, lb, ub, lb_finite, ub_finite):
    """Coleman-Li scaling vector v and its derivative dv (scipy's CL_scaling_vector)."""
    v = np.ones_like(x)
    dv = np.zeros_like(x)
    mask = (g < 0) & ub_finite
    v[mask] = ub[mask] - x[mask]
    dv[mask] = -1
    mask = (g > 0) & lb_finite
    v[mask] = x[mask] - lb[mask]
    dv[mask] = 1
    return v, dv


def _step_to_bound(x, s, lb, ub):
    """Least t >= 0 at which x + t s meets a bound, and which entries meet it."""
    non_zero = np.nonzero(s)
    s_non_zero = s[non_zero]
    steps = np.full_like(x, np.inf)
    with np.errstate(over="ignore"):
        steps[non_zero] = np.maximum((lb - x)[non_zero] / s_non_zero,
                                     (ub - x)[non_zero] / s_non_zero)
    min_step = np.min(steps)
    return min_step, (steps == min_step) & (s != 0)


def _strictly_feasible(x, lb, ub):
    """x with the entries on or past a bound moved just inside it (rstep 0: nextafter)."""
    x_new = x.copy()
    upper = x >= ub
    lower = (x <= lb) & ~upper
    if lower.any():
        x_new[lower] = np.nextafter(lb[lower], ub[lower])
    if upper.any():
        x_new[upper] = np.nextafter(ub[upper], lb[upper])
    tight = (x_new < lb) | (x_new > ub)
    if tight.any():
        x_new[tight] = 0.5 * (lb[tight] + ub[tight])
    return x_new


def _interior(x0, lb, ub, rstep=1e-10):
    """The start moved at least rstep (relative) inside its bounds (scipy's
    make_strictly_feasible with its default rstep, as least_squares applies it)."""
    x_new = x0.copy()
    lower_dist, upper_dist = x0 - lb, ub - x0
    lower = np.isfinite(lb) & (lower_dist <= np.minimum(
        upper_dist, rstep * np.maximum(1, np.abs(lb))))
    upper = np.isfinite(ub) & (upper_dist <= np.minimum(
        lower_dist, rstep * np.maximum(1, np.abs(ub))))
    lower &= ~upper
    x_new[lower] = lb[lower] + rstep * np.maximum(1, np.abs(lb[lower]))
    x_new[upper] = ub[upper] - rstep * np.maximum(1, np.abs(ub[upper]))
    tight = (x_new < lb) | (x_new > ub)
    x_new[tight] = 0.5 * (lb[tight] + ub[tight])
    return x_new


def _quadratic(J, g, s, diag):
    """0.5 s^T (J^T J + diag) s + g^T s."""
    Js = J.dot(s)
    q = np.dot(Js, Js)
    q += np.dot(s * diag, s)
    return 0.5 * q + np.dot(s, g)


def _quadratic_1d(J, g, s, diag, s0=None):
    """Coefficients of the model along s0 + t s: (a, b) or, with s0, (a, b, c)."""
    v = J.dot(s)
    a = np.dot(v, v)
    a += np.dot(s * diag, s)
    a *= 0.5
    b = np.dot(g, s)
    if s0 is None:
        return a, b
    u = J.dot(s0)
    b += np.dot(u, v)
    c = 0.5 * np.dot(u, u) + np.dot(g, s0)
    b += np.dot(s0 * diag, s)
    c += 0.5 * np.dot(s0 * diag, s0)
    return a, b, c


def _minimize_1d(a, b, lb, ub, c=0):
    """Least of a t^2 + b t + c over [lb, ub]: (t, value)."""
    t = [lb, ub]
    if a != 0:
        extremum = -0.5 * b / a
        if lb < extremum < ub:
            t.append(extremum)
    t = np.asarray(t)
    y = t * (a * t + b) + c
    i = np.argmin(y)
    return t[i], y[i]


def _intersect_trust_region(x, s, Delta):
    """The roots t of |x + t s| = Delta, lower first."""
    a = np.dot(s, s)
    if a == 0:
        raise ValueError("`s` is zero.")
    b = np.dot(x, s)
    c = np.dot(x, x) - Delta ** 2
    if c > 0:
        raise ValueError("`x` is not within the trust region.")
    d = np.sqrt(b * b - a * c)
    q = -(b + copysign(d, b))
    t1, t2 = q / a, c / q
    return (t1, t2) if t1 < t2 else (t2, t1)


def _solve_trust_region(n, m, uf, s, V, Delta, alpha, rtol=0.01, max_iter=10):
    """More's solution of min |J p + f| subject to |p| <= Delta from J = U s V^T:
    (p, alpha, iterations), alpha the Levenberg-Marquardt parameter (scipy's
    solve_lsq_trust_region)."""
    suf = s * uf
    full_rank = m >= n and s[-1] > EPS * m * s[0]
    if full_rank:
        p = -V.dot(uf / s)
        if _norm(p) <= Delta:
            return p, 0.0, 0

    def phi_and_derivative(alpha):
        denom = s ** 2 + alpha
        p_norm = _norm(suf / denom)
        return p_norm - Delta, -np.sum(suf ** 2 / denom ** 3) / p_norm

    alpha_upper = _norm(suf) / Delta
    if full_rank:
        phi, phi_prime = phi_and_derivative(0.0)
        alpha_lower = -phi / phi_prime
    else:
        alpha_lower = 0.0
    if alpha is None or not full_rank and alpha == 0:
        alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
    for it in range(max_iter):
        if alpha < alpha_lower or alpha > alpha_upper:
            alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
        phi, phi_prime = phi_and_derivative(alpha)
        if phi < 0:
            alpha_upper = alpha
        ratio = phi / phi_prime
        alpha_lower = max(alpha_lower, alpha - ratio)
        alpha -= (phi + Delta) * ratio / Delta
        if np.abs(phi) < rtol * Delta:
            break
    p = -V.dot(suf / (s ** 2 + alpha))
    p *= Delta / _norm(p)
    return p, alpha, it + 1


def _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta, lb, ub, theta):
    """The best of the trust-region step (cut back inside the bounds), its reflection and
    the scaled steepest-descent step: (step, step in hat variables, predicted reduction)."""
    x_p = x + p
    if np.all((x_p >= lb) & (x_p <= ub)):
        return p, p_h, -_quadratic(J_h, g_h, p_h, diag_h)
    p_stride, hits = _step_to_bound(x, p, lb, ub)
    r_h = np.copy(p_h)
    r_h[hits] *= -1
    r = d * r_h
    p *= p_stride
    p_h *= p_stride
    x_on_bound = x + p
    _, to_tr = _intersect_trust_region(p_h, r_h, Delta)
    to_bound, _ = _step_to_bound(x_on_bound, r, lb, ub)
    r_stride = min(to_bound, to_tr)
    if r_stride > 0:
        r_stride_l = (1 - theta) * p_stride / r_stride
        r_stride_u = theta * to_bound if r_stride == to_bound else to_tr
    else:
        r_stride_l, r_stride_u = 0, -1
    if r_stride_l <= r_stride_u:
        a, b, c = _quadratic_1d(J_h, g_h, r_h, diag_h, s0=p_h)
        r_stride, r_value = _minimize_1d(a, b, r_stride_l, r_stride_u, c=c)
        r_h *= r_stride
        r_h += p_h
        r = r_h * d
    else:
        r_value = np.inf
    p *= theta
    p_h *= theta
    p_value = _quadratic(J_h, g_h, p_h, diag_h)
    ag_h = -g_h
    ag = d * ag_h
    to_tr = Delta / _norm(ag_h)
    to_bound, _ = _step_to_bound(x, ag, lb, ub)
    ag_stride = theta * to_bound if to_bound < to_tr else to_tr
    a, b = _quadratic_1d(J_h, g_h, ag_h, diag_h)
    ag_stride, ag_value = _minimize_1d(a, b, 0, ag_stride)
    ag_h *= ag_stride
    ag *= ag_stride
    if p_value < r_value and p_value < ag_value:
        return p, p_h, -p_value
    if r_value < p_value and r_value < ag_value:
        return r, r_h, -r_value
    return ag, ag_h, -ag_value


def least_squares_trf(fun, jac, x0, lb, ub, ftol=1e-8, xtol=1e-8, gtol=1e-8,
                      max_nfev=None, callback=None) -> OptimizeResult:
    """Minimise 0.5 |fun(x)|^2 subject to lb <= x <= ub from x0 (within the bounds, lb <
    ub), ``jac(x)`` the dense Jacobian of ``fun`` (m, n).  As scipy's ``least_squares(fun,
    x0, jac, bounds=(lb, ub), method="trf", ftol, xtol, gtol, max_nfev, callback)``,
    whose arguments and result fields (x, cost, fun, jac, grad, optimality, nfev, njev,
    nit, status, success) these are; ``callback(intermediate_result)`` after each
    iteration (x, fun, nit, nfev, cost) may raise StopIteration to end the run (status
    -2).  Statuses: 0 max_nfev reached, 1 gtol, 2 ftol, 3 xtol, 4 ftol and xtol."""
    x0 = np.atleast_1d(x0).astype(float)
    lb = np.asarray(lb, dtype=float)
    ub = np.asarray(ub, dtype=float)
    if lb.shape != x0.shape or ub.shape != x0.shape:
        raise ValueError("Inconsistent shapes between bounds and `x0`.")
    if np.any(lb >= ub):
        raise ValueError("Each lower bound must be strictly less than each upper bound.")
    if not np.all((x0 >= lb) & (x0 <= ub)):
        raise ValueError("Initial guess is outside of provided bounds")
    x = _interior(x0, lb, ub)
    f = np.atleast_1d(fun(x)).astype(float, copy=False)
    if not np.all(np.isfinite(f)):
        raise ValueError("Residuals are not finite in the initial point.")
    J = np.asarray(jac(x), dtype=float)
    m, n = J.shape
    if f.shape != (m,) or n != x.size:
        raise ValueError(f"the Jacobian's shape {J.shape} does not match the residuals' "
                         f"{f.shape} and the variables' {x.shape}")
    if max_nfev is None:
        max_nfev = n * 100
    nfev, njev = 1, 1
    lb_finite, ub_finite = np.isfinite(lb), np.isfinite(ub)
    cost = 0.5 * np.dot(f, f)
    g = J.T.dot(f)
    f_augmented = np.zeros(m + n)
    J_augmented = np.empty((m + n, n))
    svd = _SVD(J_augmented)
    diagonal = np.arange(n)
    v, _ = _cl_scaling(x, g, lb, ub, lb_finite, ub_finite)
    Delta = _norm(x / v ** 0.5)  # the trust region's radius, in the scaled variables
    if Delta == 0:
        Delta = 1.0
    alpha = 0.0  # the Levenberg-Marquardt parameter
    status = None
    iteration = 0
    g_norm = 0.0
    while True:
        v, dv = _cl_scaling(x, g, lb, ub, lb_finite, ub_finite)
        g_norm = np.max(np.abs(g * v))
        if g_norm < gtol:
            status = 1
        if status is not None or nfev == max_nfev:
            break
        d = v ** 0.5
        diag_h = g * dv
        g_h = d * g
        f_augmented[:m] = f
        J_augmented[:m] = J * d
        J_h = J_augmented[:m]
        J_augmented[m:] = 0.0
        J_augmented[m + diagonal, diagonal] = diag_h ** 0.5
        U, s, Vt = svd(J_augmented)
        V = Vt.T
        uf = U.T.dot(f_augmented)
        theta = max(0.995, 1 - g_norm)  # how far short of a bound a step stops
        actual_reduction = -1
        while actual_reduction <= 0 and nfev < max_nfev:
            p_h, alpha, _ = _solve_trust_region(n, m, uf, s, V, Delta, alpha)
            p = d * p_h
            step, step_h, predicted = _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta,
                                                   lb, ub, theta)
            x_new = _strictly_feasible(x + step, lb, ub)
            f_new = np.atleast_1d(fun(x_new)).astype(float, copy=False)
            nfev += 1
            step_h_norm = _norm(step_h)
            if not np.all(np.isfinite(f_new)):
                Delta = 0.25 * step_h_norm
                continue
            cost_new = 0.5 * np.dot(f_new, f_new)
            actual_reduction = cost - cost_new
            # the trust region's radius: cut to a quarter of the step when the model
            # predicted the reduction badly, doubled when it predicted it well at its edge
            if predicted > 0:
                ratio = actual_reduction / predicted
            elif predicted == actual_reduction == 0:
                ratio = 1
            else:
                ratio = 0
            Delta_new = Delta
            if ratio < 0.25:
                Delta_new = 0.25 * step_h_norm
            elif ratio > 0.75 and step_h_norm > 0.95 * Delta:
                Delta_new = Delta * 2.0
            ftol_met = actual_reduction < ftol * cost and ratio > 0.25
            xtol_met = _norm(step) < xtol * (xtol + _norm(x))
            status = (4 if xtol_met else 2) if ftol_met else (3 if xtol_met else None)
            if status is not None:
                break
            alpha *= Delta / Delta_new
            Delta = Delta_new
        if actual_reduction > 0:
            x, f, cost = x_new, f_new, cost_new
            J = np.asarray(jac(x), dtype=float)
            njev += 1
            g = J.T.dot(f)
        iteration += 1
        if callback is not None:
            result = OptimizeResult(x=x, fun=f.copy(), nit=iteration, nfev=nfev)
            result["cost"] = cost
            try:
                callback(result)
            except StopIteration:
                status = -2
                break
    if status is None:
        status = 0
    return OptimizeResult(x=x, cost=cost, fun=f, jac=J, grad=g, optimality=g_norm,
                          nfev=nfev, njev=njev, nit=iteration, status=status,
                          success=status > 0)

