"""The planner's SLSQP (dynmanip_core.slsqp and its compiled twin _slsqp_numba).

Three backends run Kraft's SLSQP: ``"scipy"`` (scipy's compiled routine driven directly, the
planner's default), ``"numba"`` (planner option ``slsqp: numba``) and ``"minimize"``
(scipy.optimize.minimize).  Checked here:

* the scipy driver gives minimize's iterates bit for bit (known-answer problems, a callback
  stop, an incompatible problem);
* the numba backend finds the published answers (a quadratic with an active equality and
  inequality; Hock-Schittkowski 71) and, on these well-conditioned problems, scipy's
  iterates to rounding;
* its pieces against independent references: NNLS against scipy's bounded-variable least
  squares, the QR and RQ factorisations against their products, the BFGS update of the
  LDL' factors against the dense formula, and each QP subproblem's step against the
  Karush-Kuhn-Tucker conditions of that QP;
* one call of each routine from the same state, on random problems with and without
  equalities, inconsistent linearisations (Kraft's augmented problem) and missing bounds:
  the same mode, and where both take a step, the same step and multipliers;
* a NaN objective beyond part of the box: both backtrack out of it;
* the planner's SLSQP runs on the roll task (well-conditioned QPs) end where scipy's do,
  and the planner option reaches the routine.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from dynmanip_core import planner, slsqp
from dynmanip_core.compiled import kernels
from dynmanip_core.config import load_library
from dynmanip_core.planner import initial_guesses, make_problems, restore_feasibility
from dynmanip_core.slsqp import minimize_slsqp

LIB = load_library()
K = kernels("_slsqp_numba")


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


def incompatible():
    # x0 >= 3 within bounds [0, 2]
    return dict(fun=lambda x: x @ x, grad=lambda x: 2 * x, x0=np.array([1.0, 1.0]),
                lb=np.zeros(2), ub=np.full(2, 2.0),
                ineq=(lambda x: np.array([x[0] - 3.0]), lambda x: np.array([[1.0, 0.0]])))


def args_of(problem):
    return {k: v for k, v in problem.items() if k != "answer"}


# ------------------------------------------------------------------ the scipy driver
def test_the_scipy_driver_is_in_use_here():
    # this machine's scipy has the compiled routine the driver expects
    assert slsqp._driver_works()


@pytest.mark.parametrize("make", [quadratic, hs071])
def test_scipy_driver_gives_minimizes_iterates_and_the_known_answer(make):
    problem = make()
    got = minimize_slsqp(**args_of(problem), maxiter=100, ftol=1e-10, backend="scipy")
    ref = minimize_slsqp(**args_of(problem), maxiter=100, ftol=1e-10, backend="minimize")
    assert got.x.tobytes() == ref.x.tobytes()
    assert (got.nit, got.status, got.message) == (ref.nit, ref.status, ref.message)
    assert got.success
    np.testing.assert_allclose(got.x, problem["answer"], atol=1e-7)


@pytest.mark.parametrize("backend", ["numba", "scipy"])
def test_callback_sees_every_iterate_and_can_end_the_run(backend):
    seen = {backend: [], "minimize": []}

    def stop_at_3(name):
        def callback(x):
            seen[name].append(x.copy())
            if len(seen[name]) == 3:
                raise StopIteration
        return callback

    got = minimize_slsqp(**args_of(hs071()), maxiter=100, ftol=1e-10,
                         callback=stop_at_3(backend), backend=backend)
    ref = minimize_slsqp(**args_of(hs071()), maxiter=100, ftol=1e-10,
                         callback=stop_at_3("minimize"), backend="minimize")
    assert len(seen[backend]) == len(seen["minimize"]) == 3 and got.nit == ref.nit == 3
    for a, b in zip(seen[backend], seen["minimize"]):
        if backend == "scipy":
            assert a.tobytes() == b.tobytes()
        else:
            np.testing.assert_allclose(a, b, rtol=1e-12)


@pytest.mark.parametrize("backend", ["numba", "scipy"])
def test_an_incompatible_problem_fails_as_minimize_says(backend):
    got = minimize_slsqp(**incompatible(), maxiter=50, ftol=1e-10, backend=backend)
    ref = minimize_slsqp(**incompatible(), maxiter=50, ftol=1e-10, backend="minimize")
    assert not got.success and not ref.success
    assert (got.status, got.message) == (ref.status, ref.message)
    assert got.x[0] == pytest.approx(2.0)  # as near x0 >= 3 as the bounds allow


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="unknown SLSQP backend 'fortran'"):
        minimize_slsqp(**args_of(quadratic()), backend="fortran")


# ------------------------------------------------------------------ the numba backend
@pytest.mark.parametrize("make", [quadratic, hs071])
def test_numba_backend_finds_the_known_answer_with_scipys_iterates(make):
    problem = make()
    seen = {"numba": [], "scipy": []}
    res = {b: minimize_slsqp(**args_of(problem), maxiter=100, ftol=1e-10,
                             callback=seen[b].append, backend=b) for b in seen}
    assert res["numba"].success
    np.testing.assert_allclose(res["numba"].x, problem["answer"], atol=1e-7)
    assert (res["numba"].nit, res["numba"].status) == (res["scipy"].nit, res["scipy"].status)
    for a, b in zip(seen["numba"], seen["scipy"]):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def test_nnls_against_bounded_least_squares():
    # Lawson-Hanson against scipy's BVLS on random problems of LDP's shapes (few rows, many
    # columns, columns of very different scales): the same least residual
    rng = np.random.default_rng(0)
    for _ in range(200):
        m, n = int(rng.integers(2, 14)), int(rng.integers(2, 300))
        A = rng.normal(size=(m, n)) * rng.choice([1e-3, 1.0, 1e3], size=n)
        b = rng.normal(size=m)
        x, rnorm, info = K.nnls(np.ascontiguousarray(A.T), b.copy(), 3 * n)
        ref = lsq_linear(A, b, bounds=(0, np.inf), method="bvls", tol=1e-14)
        assert info == 1 and np.all(x >= 0)
        best = np.linalg.norm(A @ ref.x - b)
        assert np.linalg.norm(A @ x - b) <= best * (1 + 1e-9) + 1e-12
        assert rnorm == pytest.approx(np.linalg.norm(A @ x - b), rel=1e-9, abs=1e-12)


def test_reflectors_map_a_vector_onto_its_first_axis():
    # H v = (beta, 0, ...) with H = I - tau u u', u = (1, v[1:] as returned); at 1e-300 the
    # entries are below LAPACK's safe minimum and the routines' rescaling guard runs
    rng = np.random.default_rng(4)
    for scale in (1.0, 1e-300):
        for reflector in (K._larfg, K._larfgp):
            v0 = rng.normal(size=6) * scale
            v = v0.copy()
            tau = reflector(v)
            u = np.concatenate([[1.0], v[1:]])
            Hv = v0 - tau * u * (u @ v0)
            np.testing.assert_allclose(Hv[1:] / scale, 0.0, atol=1e-12)
            assert Hv[0] / scale == pytest.approx(v[0] / scale, rel=1e-12)
            assert abs(v[0]) == pytest.approx(np.linalg.norm(v0 / scale) * scale, rel=1e-12)
            if reflector is K._larfgp:
                assert v[0] >= 0.0


def test_qr_and_rq_factorisations_rebuild_their_matrices():
    rng = np.random.default_rng(1)
    for m, n in ((7, 4), (12, 12), (30, 9)):
        A = rng.normal(size=(m, n))
        F = A.copy()
        tau = K._geqr2(F)
        R = np.triu(F)[:n]
        Qt_A = A.copy()  # Q' A = R: apply Q' to each column
        for j in range(n):
            col = Qt_A[:, j].copy()
            K._orm2r_t(F, tau, col)
            Qt_A[:, j] = col
        np.testing.assert_allclose(Qt_A[:n], R, atol=1e-12)
        np.testing.assert_allclose(Qt_A[n:], 0.0, atol=1e-12)
    for me, n in ((1, 5), (3, 7), (6, 6)):
        E = rng.normal(size=(me, n))
        F = E.copy()
        tau = K._gerq2(F)
        EQt = E.copy()  # E Q' = [0 R]
        K._ormr2_right_t(F, tau, EQt)
        np.testing.assert_allclose(EQt[:, :n - me], 0.0, atol=1e-12)
        np.testing.assert_allclose(EQt[:, n - me:], np.triu(F[:, n - me:]), atol=1e-12)
        y = rng.normal(size=n)  # x = Q' y keeps its norm, and E x = (E Q') y
        x = y.copy()
        K._ormr2_left_t(F, tau, x)
        assert np.linalg.norm(x) == pytest.approx(np.linalg.norm(y), rel=1e-13)
        np.testing.assert_allclose(E @ x, EQt @ y, atol=1e-12)


def _dense(n, packed):
    L, D, c = np.eye(n), np.zeros(n), 0
    for j in range(n):
        D[j] = packed[c]
        c += 1
        for i in range(j + 1, n):
            L[i, j] = packed[c]
            c += 1
    return L @ np.diag(D) @ L.T


def test_ldl_update_is_the_rank_one_update():
    rng = np.random.default_rng(2)
    n = 8
    packed = np.zeros(n * (n + 1) // 2)
    c = 0
    for j in range(n):  # a random LDL' factor with D > 0
        packed[c] = rng.uniform(0.5, 2.0)
        packed[c + 1:c + n - j] = rng.normal(scale=0.3, size=n - j - 1)
        c += n - j
    B = _dense(n, packed)
    for sigma in (0.7, -0.05):
        z = rng.normal(size=n)
        a = packed.copy()
        K._ldl_update(n, a, z.copy(), sigma, np.zeros(n))
        np.testing.assert_allclose(_dense(n, a), B + sigma * np.outer(z, z), atol=1e-12)


def _first_qp(n, meq, mineq, rng):
    """A consistent random QP (the first SLSQP step, B = I): C s + d = 0 on the first meq
    rows, >= 0 on the rest, -2 <= s <= 2; s = 0 satisfies the inequalities."""
    m = meq + mineq
    C = np.asfortranarray(rng.normal(size=(m, n)))
    d = np.concatenate([rng.normal(scale=0.3, size=meq), rng.uniform(0.0, 1.0, size=mineq)])
    g = rng.normal(size=n)
    return C, d, g


def test_each_qp_step_meets_its_kkt_conditions():
    # min s's/2 + g's over the linearised constraints and bounds: the step SLSQP takes at
    # its first iterate (B = I) must be that convex QP's minimiser; checked through the
    # KKT conditions with the multipliers the routine returns
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(150):
        n = int(rng.integers(3, 14))
        meq, mineq = int(rng.integers(0, min(n, 5))), int(rng.integers(1, 300))
        C, d, g = _first_qp(n, meq, mineq, rng)
        m = meq + mineq
        state = {k: 0.0 for k in K.F_NAMES}
        state.update(acc=1e-6)
        fs = np.array([state[k] for k in K.F_NAMES])
        ist = np.zeros(len(K.I_NAMES), dtype=np.int64)
        ist[K.ITERMAX], ist[K.M], ist[K.MEQ], ist[K.N] = 100, m, meq, n
        x = np.zeros(n)
        mult = np.zeros(m + 2 * n + 2)
        buffer = np.zeros(n * (n + 1) // 2 + 4 * n + m + 3)
        lo, hi = np.full(n, -2.0), np.full(n, 2.0)
        K.slsqp(fs, ist, 0.0, g, C, d, x, mult, lo, hi, buffer)
        if ist[K.MODE] != 1 or fs[K.H4] != 1.0:  # an inconsistent draw: not this check's
            continue
        checked += 1
        s, lam = x.copy(), mult[:m]  # x = 0 + the full step (alpha 1)
        r = C @ s + d
        assert np.abs(r[:meq]).max(initial=0) < 1e-9
        assert r[meq:].min() > -1e-9 and np.all(lam[meq:] >= -1e-12)
        assert np.abs(lam[meq:] * r[meq:]).max() < 1e-8  # complementarity
        grad_l = s + g - C.T @ lam  # what the bound multipliers must balance
        inside = (s > lo + 1e-9) & (s < hi - 1e-9)
        assert np.abs(grad_l[inside]).max(initial=0) < 1e-8
        assert np.all(grad_l[s <= lo + 1e-9] >= -1e-8)  # at a lower bound: pushes down
        assert np.all(grad_l[s >= hi - 1e-9] <= 1e-8)
    assert checked >= 50  # of 150 draws; the rest are inconsistent or not descent steps


@pytest.mark.parametrize("task", ["roll", "carry"])
def test_planner_runs_end_where_scipys_do(task, monkeypatch):
    # solve_start's SLSQP runs (after its restoration) from the first three starts, through
    # each backend: these tasks' QPs are well-conditioned, so the runs agree to rounding
    t = LIB.tasks[task]
    problem, relaxed = make_problems(LIB.arm, LIB.objects[t.object], t, None)
    pr = relaxed or problem
    for _, z0 in initial_guesses(pr)[:3]:
        z, _ = restore_feasibility(pr, z0)
        runs = {}
        for backend in ("numba", "scipy"):
            monkeypatch.setattr(planner, "minimize_slsqp",
                                lambda *a, backend=backend, **k: minimize_slsqp(
                                    *a, **{**k, "backend": backend}))
            runs[backend] = planner.solve_start(pr, z, restore=False, rounds=1)
        assert runs["numba"]["iterations"] == runs["scipy"]["iterations"]
        assert runs["numba"]["status"] == runs["scipy"]["status"]
        np.testing.assert_allclose(runs["numba"]["z"], runs["scipy"]["z"], rtol=1e-8,
                                   atol=1e-10)


def _one_call(routine, n, m, meq, g, C, d, lo, hi):
    """One call of a routine (scipy's or the numba one) from SLSQP's start (mode 0, x = 0):
    (mode, h4, x, multipliers)."""
    x = np.zeros(n)
    mult = np.zeros(m + 2 * n + 2)
    xl = np.where(np.isfinite(lo), lo, np.nan)
    xu = np.where(np.isfinite(hi), hi, np.nan)
    size = (n * (n + 1) // 2 + 3 * m * n - (m + 5 * n + 7) * meq + 9 * m + 8 * n * n
            + 35 * n + meq * meq + 28 + 2 * n * (n + 1))
    buffer = np.zeros(size)
    if routine == "numba":
        fs = np.zeros(len(K.F_NAMES))
        fs[K.ACC] = 1e-6
        ist = np.zeros(len(K.I_NAMES), dtype=np.int64)
        ist[K.ITERMAX], ist[K.M], ist[K.MEQ], ist[K.N] = 100, m, meq, n
        K.slsqp(fs, ist, 0.0, g, C, d, x, mult, xl, xu, buffer)
        return int(ist[K.MODE]), float(fs[K.H4]), x, mult[:m]
    state = {k: 0.0 for k in K.F_NAMES}
    state.update({k: 0 for k in K.I_NAMES})
    state.update(acc=1e-6, itermax=100, m=m, meq=meq, n=n)
    routine(state, 0.0, g, C, d, x, mult, xl, xu, buffer,
            np.zeros(m + 2 * n + 2, dtype=np.int32))
    return int(state["mode"]), float(state["h4"]), x, mult[:m]


def test_one_call_from_the_same_state_agrees_with_scipys_routine():
    # the first QP step (B = I) on random problems: equalities or not, consistent or
    # inconsistent linearisations (d may make the rows contradict each other and the box),
    # and some bounds missing.  Where both routines take a step (mode 1), the steps and
    # multipliers agree; a different mode is allowed only where the step is degenerate (the
    # merit's directional derivative within 1e-6 of zero decides whether BFGS resets)
    routine = slsqp._compiled()
    if routine is None:
        pytest.skip("scipy's compiled SLSQP routine is not available")
    rng = np.random.default_rng(5)
    both, augmented = 0, 0
    for _ in range(200):
        n = int(rng.integers(3, 12))
        meq, mineq = int(rng.integers(0, 4)), int(rng.integers(1, 120))
        m = meq + mineq
        C = np.asfortranarray(rng.normal(size=(m, n)))
        d = rng.normal(scale=0.5, size=m)
        g = rng.normal(size=n)
        lo, hi = np.full(n, -2.0), np.full(n, 2.0)
        lo[rng.random(n) < 0.2] = -np.inf
        hi[rng.random(n) < 0.2] = np.inf
        got = _one_call("numba", n, m, meq, g, C.copy(order="F"), d.copy(), lo, hi)
        ref = _one_call(routine, n, m, meq, g, C.copy(order="F"), d.copy(), lo, hi)
        if got[0] == ref[0] == 1:
            both += 1
            augmented += ref[1] != 1.0
            scale = max(1.0, np.abs(ref[2]).max())
            np.testing.assert_allclose(got[2], ref[2], atol=1e-7 * scale)
            np.testing.assert_allclose(got[3], ref[3], atol=1e-7 * max(1.0, np.abs(ref[3]).max()))
        else:
            assert abs(float(g @ ref[2])) < 1e-6 or abs(float(g @ got[2])) < 1e-6 or \
                {got[0], ref[0]} <= {1, 8}, (got[0], ref[0])
    assert both >= 60 and augmented >= 30  # 90 and 68 of the 200 draws here


def test_a_nan_objective_makes_both_backtrack():
    # f is NaN beyond x0 = 1.5: the first full step lands there; the line search must back
    # off it (a NaN merit is not an acceptable one), as scipy's does, and both then creep
    # up to the region's edge
    def fun(x):
        return np.nan if x[0] > 1.5 else (x[0] - 3.0) ** 2 + (x[1] - 0.5) ** 2

    def grad(x):
        return np.array([2 * (x[0] - 3.0), 2 * (x[1] - 0.5)])
    res = {b: minimize_slsqp(fun, grad, np.array([0.0, 1.0]), np.zeros(2), np.full(2, 3.0),
                             maxiter=50, ftol=1e-10, backend=b) for b in ("numba", "scipy")}
    for r in res.values():  # at the NaN region's edge, not at the box's far corner (3, 0)
        assert r.x[0] <= 1.5 + 1e-6 and r.x[1] > 0.4
    np.testing.assert_allclose(res["numba"].x, res["scipy"].x, rtol=1e-9)
    assert res["numba"].nit == res["scipy"].nit


def test_a_nan_bound_is_refused():
    with pytest.raises(ValueError, match="SLSQP bounds must be numbers"):
        minimize_slsqp(**{**args_of(quadratic()), "lb": np.array([0.0, np.nan])})


def test_the_planner_option_reaches_the_routine(monkeypatch):
    # solve_start with planner option slsqp: numba runs the numba routine, and with the
    # default, scipy's
    calls = {"numba": 0, "scipy": 0}
    numba_routine, scipy_compiled = K.slsqp, slsqp._compiled

    def counted_numba(*a):
        calls["numba"] += 1
        return numba_routine(*a)

    def counted_scipy():
        routine = scipy_compiled()

        def run(*a):
            calls["scipy"] += 1
            return routine(*a)
        return run
    monkeypatch.setattr(K, "slsqp", counted_numba)
    monkeypatch.setattr(slsqp, "_compiled", counted_scipy)
    t = LIB.tasks["carry"]
    for backend, options in (("numba", {"slsqp": "numba"}), ("scipy", None)):
        problem, _ = make_problems(LIB.arm, LIB.objects[t.object], t, options)
        z0 = initial_guesses(problem)[0][1]
        before = dict(calls)
        planner.solve_start(problem, z0)
        other = "scipy" if backend == "numba" else "numba"
        assert calls[backend] > before[backend] and calls[other] == before[other]
