"""Bounded nonlinear least squares by the trust-region-reflective method: the planner's
feasibility restoration.

This is scipy's ``least_squares(method="trf")`` (scipy/optimize/_lsq/trf.py,
``trf_bounds``; BSD-3-Clause, Copyright (c) 2001-2002 Enthought, Inc. and 2003-2024 SciPy
Developers) cut down to the one case the planner runs: a dense Jacobian, the exact
trust-region solver (one SVD per iteration), the linear loss, ``x_scale`` 1, finite or
infinite bounds.  It does the same floating-point operations in the same order (the same
BLAS and LAPACK routines, numpy's summation; :mod:`dynmanip_core._trf_numba` says how), so
it returns the same iterates bit for bit: test_trf.py compares the two on problems with
known answers and on restorations of the shipped tasks.  What it drops is the work around
those operations: the argument checks and function wrappers, the SVD's validation and its
workspace query on every call, the loss and scaling branches, and the hundred or so small
numpy calls of each trial step, which run compiled (numba).  When an evaluation costs a
fraction of a millisecond, that work was most of a restoration's time (bench/RESULTS.md,
"Lean trust-region restoration and stall windows per task").

The method (Branch, Coleman and Li 1999): at x, with residuals f, Jacobian J and gradient
g = J^T f, the Coleman-Li scaling v (the distance to the bound the gradient points away
from, 1 where there is none) turns the bounded problem into a trust-region one in the
variables x_h = x / sqrt(v), regularised by diag(g dv); its solution (More's
Levenberg-Marquardt root-finding on one SVD) is cut back to stay strictly inside the bounds,
and compared with its reflection off the first bound hit and with the scaled
steepest-descent step, the best of the three by the quadratic model taken.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import get_lapack_funcs
from scipy.optimize import OptimizeResult

from .compiled import kernels


class _SVD:
    """``scipy.linalg.svd(a, full_matrices=False)`` of matrices of one shape: the same
    LAPACK routine (gesdd) with the same workspace, queried once."""

    def __init__(self, a):
        self.gesdd, gesdd_lwork = get_lapack_funcs(("gesdd", "gesdd_lwork"), (a,),
                                                   ilp64="preferred")
        # LAPACK's optimal workspace, as scipy.linalg.svd asks for it (its private
        # _compute_lwork: for double precision, the returned float as an int)
        work, info = gesdd_lwork(a.shape[0], a.shape[1], compute_uv=True,
                                 full_matrices=False)
        if info != 0:
            raise ValueError(f"gesdd's workspace query failed (info {info})")
        self.lwork = int(np.real(work))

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
    lb = np.ascontiguousarray(lb, dtype=float)
    ub = np.ascontiguousarray(ub, dtype=float)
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
    k = kernels("_trf_numba")
    cost = 0.5 * np.dot(f, f)
    g = J.T.dot(f)
    f_augmented = np.zeros(m + n)
    J_augmented = np.empty((m + n, n))
    svd = _SVD(J_augmented)
    # the trust region's first radius, in the scaled variables x / sqrt(v)
    _, d, _, _ = k.scaled_problem(x, g, f, J, lb, ub, J_augmented, f_augmented)
    Delta = _norm(x / d)
    if Delta == 0:
        Delta = 1.0
    alpha = 0.0  # the Levenberg-Marquardt parameter
    status = None
    iteration = 0
    while True:
        g_norm, d, diag_h, g_h = k.scaled_problem(x, g, f, J, lb, ub, J_augmented,
                                                  f_augmented)
        if g_norm < gtol:
            status = 1
        if status is not None or nfev == max_nfev:
            break
        J_h = J_augmented[:m]
        U, s, Vt = svd(J_augmented)
        uf = U.T.dot(f_augmented)
        theta = max(0.995, 1 - g_norm)  # how far short of a bound a step stops
        actual_reduction = -1
        while actual_reduction <= 0 and nfev < max_nfev:
            x_new, step_h_norm, predicted, alpha, step_norm, x_norm = k.trial_step(
                uf, s, Vt, Delta, alpha, x, J_h, diag_h, g_h, d, lb, ub, theta, k.POW)
            f_new = np.atleast_1d(fun(x_new)).astype(float, copy=False)
            nfev += 1
            if not np.isfinite(f_new).all():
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
            xtol_met = step_norm < xtol * (xtol + x_norm)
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



def warm_up():
    """Load the compiled kernels (:mod:`dynmanip_core._trf_numba`) now, from numba's cache
    or by compiling them, for the array layouts a restoration passes: one small bounded
    fit."""
    t = np.linspace(0.0, 1.0, 5)
    least_squares_trf(lambda x: x[0] * t + x[1] - np.exp(t),
                      lambda x: np.stack([t, np.ones_like(t)], axis=1), np.zeros(2),
                      np.array([-1.0, -1.0]), np.array([1.0, 0.5]), max_nfev=5)
