"""The planner's SLSQP driver (dynmanip_core.slsqp) against scipy.optimize.minimize.

``minimize_slsqp`` drives scipy's compiled SLSQP iteration itself and claims the iterates of
``minimize(method="SLSQP")`` bit for bit.  Checked on problems with known answers (a
quadratic with an active equality and inequality; Hock-Schittkowski 71, whose answer is
published; a run ended by its callback; an infeasible one, which both must call
incompatible) and on the planner's own SLSQP runs from starts of two shipped tasks.
"""
from __future__ import annotations

import numpy as np
import pytest

from dynmanip_core import planner, slsqp
from dynmanip_core.config import load_library
from dynmanip_core.planner import initial_guesses, make_problems, restore_feasibility
from dynmanip_core.slsqp import minimize_slsqp

LIB = load_library()


def quadratic():
    # min (x0 - 1)^2 + (x1 - 2.5)^2, x0 + x1 = 3, x0 - 2 x1 + 2 >= 0: both active at (4/3, 5/3)
    return dict(fun=lambda x: (x[0] - 1) ** 2 + (x[1] - 2.5) ** 2,
                grad=lambda x: np.array([2 * (x[0] - 1), 2 * (x[1] - 2.5)]),
                x0=np.array([2.0, 0.0]), lb=np.zeros(2), ub=np.full(2, 4.0),
                eq=(lambda x: np.array([x[0] + x[1] - 3.0]), lambda x: np.array([[1.0, 1.0]])),
                ineq=(lambda x: np.array([x[0] - 2 * x[1] + 2]),
                      lambda x: np.array([[1.0, -2.0]])),
                answer=(4 / 3, 5 / 3))


def hs071():
    # Hock and Schittkowski problem 71: min x0 x3 (x0 + x1 + x2) + x2, x0 x1 x2 x3 >= 25,
    # sum x_i^2 = 40, 1 <= x <= 5; answer (1, 4.74299963, 3.82114998, 1.37940829)
    def fun(x):
        return x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]

    def grad(x):
        return np.array([x[3] * (2 * x[0] + x[1] + x[2]), x[0] * x[3], x[0] * x[3] + 1,
                         x[0] * (x[0] + x[1] + x[2])])
    return dict(fun=fun, grad=grad, x0=np.array([1.0, 5.0, 5.0, 1.0]), lb=np.ones(4),
                ub=np.full(4, 5.0),
                eq=(lambda x: np.array([x @ x - 40.0]), lambda x: 2 * x[None, :]),
                ineq=(lambda x: np.array([np.prod(x) - 25.0]),
                      lambda x: np.array([[x[1] * x[2] * x[3], x[0] * x[2] * x[3],
                                           x[0] * x[1] * x[3], x[0] * x[1] * x[2]]])),
                answer=(1.0, 4.74299963, 3.82114998, 1.37940829))


def run_both(problem, **kw):
    args = {k: v for k, v in problem.items() if k != "answer"}
    got = minimize_slsqp(**args, driven=True, **kw)
    ref = minimize_slsqp(**args, driven=False, **kw)
    return got, ref


def test_the_driver_is_in_use_here():
    # this machine's scipy has the compiled routine the driver expects: CI tests the fast path
    assert slsqp._driver_works()


@pytest.mark.parametrize("make", [quadratic, hs071])
def test_same_iterates_as_minimize_and_the_known_answer(make):
    problem = make()
    got, ref = run_both(problem, maxiter=100, ftol=1e-10)
    assert got.x.tobytes() == ref.x.tobytes()
    assert (got.nit, got.status, got.message) == (ref.nit, ref.status, ref.message)
    assert got.success
    np.testing.assert_allclose(got.x, problem["answer"], atol=1e-7)


def test_callback_sees_every_iterate_and_can_end_the_run():
    seen = {True: [], False: []}

    def stop_at_3(driven):
        def callback(x):
            seen[driven].append(x.copy())
            if len(seen[driven]) == 3:
                raise StopIteration
        return callback

    args = {k: v for k, v in hs071().items() if k != "answer"}
    got = minimize_slsqp(**args, maxiter=100, ftol=1e-10, callback=stop_at_3(True),
                         driven=True)
    ref = minimize_slsqp(**args, maxiter=100, ftol=1e-10, callback=stop_at_3(False),
                         driven=False)
    assert len(seen[True]) == len(seen[False]) == 3
    assert all(a.tobytes() == b.tobytes() for a, b in zip(seen[True], seen[False]))
    assert got.x.tobytes() == ref.x.tobytes() and got.nit == ref.nit == 3


def test_incompatible_constraints_are_reported_alike():
    # x0 >= 3 within bounds [0, 2]: SLSQP's mode 4
    problem = dict(fun=lambda x: x @ x, grad=lambda x: 2 * x, x0=np.array([1.0, 1.0]),
                   lb=np.zeros(2), ub=np.full(2, 2.0),
                   ineq=(lambda x: np.array([x[0] - 3.0]), lambda x: np.array([[1.0, 0.0]])))
    got, ref = run_both(problem, maxiter=50, ftol=1e-10)
    assert not got.success and (got.status, got.message) == (ref.status, ref.message)
    assert got.x.tobytes() == ref.x.tobytes()


@pytest.mark.parametrize("task", ["throw", "snatch"])
def test_planner_runs_match_minimize(task, monkeypatch):
    # solve_start's SLSQP runs (after its restoration) from the first three starts, once
    # through the driver and once through minimize: the same iterates and the same ends
    t = LIB.tasks[task]
    problem, relaxed = make_problems(LIB.arm, LIB.objects[t.object], t, None)
    pr = relaxed or problem
    for _, z0 in initial_guesses(pr)[:3]:
        z, _ = restore_feasibility(pr, z0)
        runs = {}
        for driven in (True, False):
            monkeypatch.setattr(planner, "minimize_slsqp",
                                lambda *a, driven=driven, **k: minimize_slsqp(
                                    *a, driven=driven, **k))
            runs[driven] = planner.solve_start(pr, z, restore=False, rounds=1)
        assert runs[True]["z"].tobytes() == runs[False]["z"].tobytes()
        assert runs[True]["iterations"] == runs[False]["iterations"]
        assert (runs[True]["status"], runs[True]["message"]) == \
            (runs[False]["status"], runs[False]["message"])
