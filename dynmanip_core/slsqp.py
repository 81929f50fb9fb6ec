"""SLSQP for the planner: Kraft's SLSQP iteration, compiled, driven directly.

``minimize_slsqp`` runs the SQP iteration of scipy's ``minimize(method="SLSQP")`` with the
driver loop of ``scipy.optimize._slsqp_py._minimize_slsqp`` (BSD-3-Clause, Copyright (c)
2001-2002 Enthought, Inc. and 2003-2024 SciPy Developers) cut down to the planner's case: an
objective with its gradient, equality and inequality constraints with their Jacobians, one
callable of each kind, bounds.  It drops the general routine's per-call work: the argument
standardisation, the callback's signature inspection, the scalar-function wrapper, the
constraint dictionaries.

Three backends make the iteration itself (planner option ``slsqp``):

* ``"scipy"`` (the default): scipy's compiled routine (``scipy.optimize._slsqplib``,
  private) handed the same arrays in the same order as ``minimize`` hands it, so the
  iterates are ``minimize``'s bit for bit.  Checked once per process on a small problem with
  a known answer; where the routine is missing or differs, ``minimize`` itself is used;
* ``"numba"``: :mod:`dynmanip_core._slsqp_numba`, scipy's C routine written again in numba
  with its LAPACK calls as loops.  scipy's QP subproblems spend most of their time in
  per-column LAPACK calls; this one solves them several times faster.  Same algorithm,
  other rounding: where the QPs are well-conditioned its iterates are scipy's to rounding;
  where they are not (an inconsistent linearisation, a nearly singular BFGS matrix) the two
  part, and a task's plan can differ (docs/design-notes.md, "Two SLSQPs");
* ``"minimize"``: ``scipy.optimize.minimize`` itself.
"""
from __future__ import annotations

import functools

import numpy as np
from scipy.optimize import OptimizeResult, minimize

from .compiled import kernels

BACKENDS = ("scipy", "numba", "minimize")

EXIT_MODES = {-1: "Gradient evaluation required (g & a)",
              0: "Optimization terminated successfully",
              1: "Function evaluation required (f & c)",
              2: "More equality constraints than independent variables",
              3: "More than 3*n iterations in LSQ subproblem",
              4: "Inequality constraints incompatible",
              5: "Singular matrix E in LSQ subproblem",
              6: "Singular matrix C in LSQ subproblem",
              7: "Rank-deficient equality constraint subproblem HFTI",
              8: "Positive directional derivative for linesearch",
              9: "Iteration limit reached"}


def _compiled():
    try:
        from scipy.optimize._slsqplib import slsqp
    except ImportError:
        return None
    return slsqp


def _driven(slsqp, fun, grad, x0, lb, ub, eq, ineq, maxiter, ftol, callback):
    """The driver loop; ``slsqp`` is scipy's compiled routine or None for the numba one."""
    x = np.clip(np.array(x0, dtype=float).reshape(-1), lb, ub)
    meq = len(np.atleast_1d(eq[0](x))) if eq is not None else 0
    mieq = len(np.atleast_1d(ineq[0](x))) if ineq is not None else 0
    m, n = meq + mieq, len(x)
    xl, xu = lb.copy(), ub.copy()
    xl[~np.isfinite(lb)] = np.nan
    xu[~np.isfinite(ub)] = np.nan
    state = {"acc": ftol, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0, "h2": 0.0,
             "h3": 0.0, "h4": 0.0, "t": 0.0, "t0": 0.0, "tol": 10.0 * ftol, "exact": 0,
             "inconsistent": 0, "reset": 0, "iter": 0, "itermax": int(maxiter), "line": 0,
             "m": m, "meq": meq, "mode": 0, "n": n}
    size = (n * (n + 1) // 2 + 3 * m * n - (m + 5 * n + 7) * meq + 9 * m + 8 * n * n
            + 35 * n + meq * meq + 28)
    if mieq == 0:
        size += 2 * n * (n + 1)
    buffer = np.zeros(max(size, 1), dtype=np.float64)
    fx = fun(np.copy(x))
    g = np.ascontiguousarray(np.atleast_1d(grad(np.copy(x))), dtype=float)
    mult = np.zeros([max(1, m + 2 * n + 2)], dtype=np.float64)
    C = np.zeros([max(1, m), n], dtype=np.float64, order="F")
    d = np.zeros([max(1, m)], dtype=np.float64)

    def normals():
        if meq:
            C[:meq, :] = np.atleast_2d(eq[1](x))
        if mieq:
            C[meq:m, :] = np.atleast_2d(ineq[1](x))

    def values():
        if meq:
            d[:meq] = np.atleast_1d(eq[0](x)).ravel()
        if mieq:
            d[meq:m] = np.atleast_1d(ineq[0](x)).ravel()

    if m:
        normals()
        values()
    if slsqp is not None:  # scipy's routine's integer workspace
        indices = np.zeros([max(m + 2 * n + 2, 1)], dtype=np.int32)
    else:
        kernel = kernels("_slsqp_numba")
        fs = np.array([state[k] for k in kernel.F_NAMES], dtype=float)
        ist = np.array([state[k] for k in kernel.I_NAMES], dtype=np.int64)
        i_mode, i_iter = kernel.MODE, kernel.ITER
    iter_prev = 0
    while True:
        if slsqp is None:
            kernel.slsqp(fs, ist, float(fx), g, C, d, x, mult, xl, xu, buffer)
            state["mode"], state["iter"] = int(ist[i_mode]), int(ist[i_iter])
        else:
            slsqp(state, fx, g, C, d, x, mult, xl, xu, buffer, indices)
        if state["mode"] == 1:  # values wanted at the new x (the line search)
            fx = fun(np.copy(x))
            if m:
                values()
        if state["mode"] == -1:  # gradients wanted: a new iterate
            g = np.ascontiguousarray(np.atleast_1d(grad(np.copy(x))), dtype=float)
            if m:
                normals()
        if state["iter"] > iter_prev and callback is not None:
            try:
                callback(np.copy(x))
            except StopIteration:
                break
        if abs(state["mode"]) != 1:
            break
        iter_prev = state["iter"]
    mode = state["mode"]
    return OptimizeResult(x=x, fun=fx, jac=g, nit=state["iter"], status=mode,
                          message=EXIT_MODES[mode], success=mode == 0, multipliers=mult[:m])


def _scipy(fun, grad, x0, lb, ub, eq, ineq, maxiter, ftol, callback):
    cons = []
    if ineq is not None:
        cons.append({"type": "ineq", "fun": ineq[0], "jac": ineq[1]})
    if eq is not None:
        cons.append({"type": "eq", "fun": eq[0], "jac": eq[1]})
    return minimize(fun, x0, jac=grad, method="SLSQP", bounds=list(zip(lb, ub)),
                    constraints=cons, callback=callback,
                    options={"maxiter": maxiter, "ftol": ftol})


def minimize_slsqp(fun, grad, x0, lb, ub, eq=None, ineq=None, maxiter=100, ftol=1e-6,
                   callback=None, backend: str = "scipy") -> OptimizeResult:
    """Minimise fun(x) subject to eq[0](x) = 0, ineq[0](x) >= 0 and lb <= x <= ub from x0,
    as ``scipy.optimize.minimize(fun, x0, jac=grad, method="SLSQP", bounds, constraints,
    callback, options={"maxiter", "ftol"})`` does.  ``eq`` and ``ineq`` are (values,
    Jacobian) pairs of callables or None; a bound may be infinite (none); ``callback(x)``
    after each iteration may raise StopIteration to end the run.  Result fields x, fun,
    jac, nit, status, message, success.  ``backend``: one of ``BACKENDS`` (module
    docstring)."""
    lb = np.asarray(lb, dtype=float)
    ub = np.asarray(ub, dtype=float)
    if np.isnan(lb).any() or np.isnan(ub).any():
        raise ValueError("SLSQP bounds must be numbers (-inf or inf for none), not NaN")
    if backend == "numba":
        return _driven(None, fun, grad, x0, lb, ub, eq, ineq, maxiter, ftol, callback)
    if backend == "scipy" and _driver_works():
        return _driven(_compiled(), fun, grad, x0, lb, ub, eq, ineq, maxiter, ftol,
                       callback)
    if backend in ("scipy", "minimize"):
        return _scipy(fun, grad, x0, lb, ub, eq, ineq, maxiter, ftol, callback)
    raise ValueError(f"unknown SLSQP backend {backend!r}; known: {', '.join(BACKENDS)}")


# (fun, grad, x0, lb, ub, eq, ineq, maxiter, ftol) of the small problem the backends are
# checked and loaded on
_SMALL_PROBLEM = (
    lambda x: (x[0] - 1) ** 2 + (x[1] - 2.5) ** 2,
    lambda x: np.array([2 * (x[0] - 1), 2 * (x[1] - 2.5)]), np.array([2.0, 0.0]),
    np.zeros(2), np.full(2, 4.0),
    (lambda x: np.array([x[0] + x[1] - 3.0]), lambda x: np.array([[1.0, 1.0]])),
    (lambda x: np.array([x[0] - 2 * x[1] + 2]), lambda x: np.array([[1.0, -2.0]])),
    100, 1e-10)


@functools.cache
def _driver_works() -> bool:
    """Whether the compiled routine is there and answers a small problem as ``minimize``
    does (checked once per process): min (x0 - 1)^2 + (x1 - 2.5)^2 subject to x0 + x1 = 3,
    x0 - 2 x1 + 2 >= 0 and bounds [0, 4] (both constraints active at the answer
    x = (4/3, 5/3))."""
    slsqp = _compiled()
    if slsqp is None:
        return False
    args = _SMALL_PROBLEM + (None,)  # no callback
    try:
        got = _driven(slsqp, *args)
    except Exception:  # another calling convention: use minimize
        return False
    ref = _scipy(*args)
    return bool(got.x.tobytes() == ref.x.tobytes() and got.nit == ref.nit
                and got.status == ref.status)


def warm_up_numba():
    """Load the numba SLSQP (compiled once per install into ``__pycache__``, then loaded in
    about 0.3 s) by solving the small problem of :func:`_driver_works` with it."""
    minimize_slsqp(*_SMALL_PROBLEM, backend="numba")
