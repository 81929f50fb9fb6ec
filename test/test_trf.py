"""The planner's bounded least squares (dynmanip_core.trf) against scipy's least_squares.

``least_squares_trf`` claims scipy's ``least_squares(method="trf")`` iterates bit for bit in
the one case it covers (dense Jacobian, exact trust-region solver, linear loss, x_scale 1).
Checked here on problems with known answers (a bounded Rosenbrock, an exponential fit whose
bound is active at the answer, a linear fit within loose bounds against the normal equations) and on
the planner's own restorations from the starts of two shipped tasks, where the two must
agree in every bit of x, in the function evaluations and in the status.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from dynmanip_core.config import load_library
from dynmanip_core.planner import initial_guesses, make_problems, restoration_least_squares
from dynmanip_core.trf import least_squares_trf

LIB = load_library()


def rosenbrock(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosenbrock_jac(x):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


T = np.linspace(0.0, 3.0, 25)
Y = 2.5 * np.exp(-1.3 * T) + 0.3 + 0.01 * np.sin(7.0 * T)  # fitted by a exp(-b t) + c


def fit(x):
    return x[0] * np.exp(-x[1] * T) + x[2] - Y


def fit_jac(x):
    e = np.exp(-x[1] * T)
    return np.stack([e, -x[0] * T * e, np.ones_like(T)], axis=1)


CASES = {
    # name: fun, jac, x0, lb, ub
    "rosenbrock, bound inactive": (rosenbrock, rosenbrock_jac, [-1.2, 1.0], [-2.0, -2.0],
                                   [2.0, 2.0]),
    "rosenbrock, bound active": (rosenbrock, rosenbrock_jac, [-1.2, 1.0], [-2.0, -2.0],
                                 [0.5, 2.0]),
    "exponential fit, c <= 0.2": (fit, fit_jac, [1.0, 0.5, 0.0], [0.0, 0.0, -1.0],
                                  [10.0, 10.0, 0.2]),
    "exponential fit, one side bounded": (fit, fit_jac, [1.0, 0.5, 0.0],
                                          [0.0, -np.inf, -np.inf], [np.inf, np.inf, 1.0]),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("max_nfev", [5, None])
def test_same_iterates_as_scipy(case, max_nfev):
    fun, jac, x0, lb, ub = CASES[case]
    lb, ub = np.array(lb), np.array(ub)
    ref = least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf", max_nfev=max_nfev,
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    got = least_squares_trf(fun, jac, x0, lb, ub, max_nfev=max_nfev, xtol=1e-12,
                            ftol=1e-12, gtol=1e-12)
    assert got.x.tobytes() == ref.x.tobytes()
    assert (got.nfev, got.status, got.cost) == (ref.nfev, ref.status, ref.cost)


def test_answers():
    # the bounded Rosenbrock's answer is on its bound x0 = 0.5 at x1 = 0.25
    fun, jac, x0, lb, ub = CASES["rosenbrock, bound active"]
    r = least_squares_trf(fun, jac, x0, lb, ub, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert r.success
    np.testing.assert_allclose(r.x, [0.5, 0.25], atol=1e-8)
    # a linear fit within loose bounds is the normal equations' answer
    A = np.stack([np.ones_like(T), T, T ** 2], axis=1)
    b = np.cos(T)
    r = least_squares_trf(lambda x: A @ x - b, lambda x: A, np.zeros(3), np.full(3, -50.0),
                          np.full(3, 50.0), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(r.x, np.linalg.solve(A.T @ A, A.T @ b), rtol=1e-9)


def stop_at(nit, seen):
    def callback(intermediate_result):
        seen.append((intermediate_result.nit, intermediate_result.cost))
        if intermediate_result.nit == nit:
            raise StopIteration
    return callback


def test_callback_ends_the_run():
    fun, jac, x0, lb, ub = CASES["exponential fit, c <= 0.2"]
    lb, ub = np.array(lb), np.array(ub)
    seen, seen_ref = [], []
    r = least_squares_trf(fun, jac, x0, lb, ub, callback=stop_at(2, seen))
    assert r.status == -2 and not r.success and r.nit == 2
    assert [nit for nit, _ in seen] == [1, 2] and seen[1][1] <= seen[0][1]
    ref = least_squares(fun, x0, jac=jac, bounds=(lb, ub), method="trf",
                        callback=stop_at(2, seen_ref))
    assert r.x.tobytes() == ref.x.tobytes() and seen == seen_ref and ref.status == -2


@pytest.mark.parametrize("lb,ub,x0,message", [
    ([0.0, 0.0], [1.0, 1.0], [2.0, 0.5], "outside of provided bounds"),
    ([0.0, 1.0], [1.0, 1.0], [0.5, 1.0], "strictly less"),
    ([0.0], [1.0], [0.5, 0.5], "Inconsistent shapes"),
])
def test_bad_arguments(lb, ub, x0, message):
    with pytest.raises(ValueError, match=message):
        least_squares_trf(rosenbrock, rosenbrock_jac, x0, np.array(lb), np.array(ub))


@pytest.mark.parametrize("task", ["throw", "rolling_throw"])
def test_planner_restorations_match_scipy(task):
    # the restoration's least squares as planner.restore_feasibility solves it, from the
    # first four starts of the task's whole problem and of its relaxed first stage
    t = LIB.tasks[task]
    problem, relaxed = make_problems(LIB.arm, LIB.objects[t.object], t, None)
    for pr in (relaxed, problem):
        residual, jacobian, lo, hi = restoration_least_squares(pr)
        for _, z0 in initial_guesses(pr)[:4]:
            z0 = np.clip(z0, lo, hi)
            ref = least_squares(residual, z0, jac=jacobian, bounds=(lo, hi), method="trf",
                                max_nfev=60, xtol=1e-12, ftol=1e-12, gtol=1e-12)
            got = least_squares_trf(residual, jacobian, z0, lo, hi, max_nfev=60,
                                    xtol=1e-12, ftol=1e-12, gtol=1e-12)
            assert got.x.tobytes() == ref.x.tobytes()
            assert (got.nfev, got.status) == (ref.nfev, ref.status)


def test_compiled_sum_is_numpys():
    # the kernels' sum reproduces numpy's pairwise summation, not a running sum, at the
    # sizes a restoration sums (its design vector: 10 to 13 entries) and beyond
    from dynmanip_core._trf_numba import _pairwise_sum
    rng = np.random.default_rng(3)
    running_differs = 0
    for n in list(range(1, 40)) * 50 + [64, 100, 128]:
        a = rng.standard_normal(n) * 10.0 ** rng.integers(-6, 6, n)
        assert _pairwise_sum(a) == np.sum(a), n
        running = 0.0
        for v in a:
            running += v
        running_differs += running != np.sum(a)
    assert running_differs > 0  # the check can tell the two summations apart
