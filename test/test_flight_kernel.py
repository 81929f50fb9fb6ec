"""The compiled flight block (dynmanip_core._flight_numba) against its numpy reference
(ManipulationProblem._release_fun_reference, evaluated by complex_step).

* Cases: every flight task of the shipped config (throw, rolling_throw, and the demo
  sequence's flight primitives with the start its carries give them), each as the planner
  solves it (make_problems: the whole problem and, for a catch, its relaxed first stage
  without the touchdown rows), and variants that reach the kernels' other branches: a
  state goal (no catch) with a subset of the keys after a grasp and after a roll, a vertex
  touchdown after a roll, another friction reserve.
* At every start of initial_guesses (the task-shaped and the seeded random ones) and at
  seeded perturbations of them: the block's values, its partials w.r.t. the release state
  and its Jacobian are the reference's bit for bit, with and without the Jacobian (and the
  values-only evaluation is the full one's), so the plans are the same. The partials
  are so where numpy multiplies complex numbers as the kernels do, with fused
  multiply-adds (its SIMD loops on a CPU with FMA3; probed below); elsewhere they may
  differ in their last bits, and must agree to 1e-13 (partials) and 1e-12 (Jacobian) of
  each row's largest entry.
* At seeded random release states (wider than any start reaches), the same.
* The planner evaluates the compiled kernels (the reference is not called), values alone
  without the partials; the relaxed problems' flight Jacobian against finite differences
  of the NLP (test_planner.py checks every block of the whole problems so); after
  problem.warm_up_flight or planner.warm_up no evaluation, re-check or plan record needs a
  new compiled specialisation.
"""
from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

import numpy as np
import pytest

from dynmanip_core import problem as problem_module
from dynmanip_core.config import load_library
from dynmanip_core.model import Carry, CatchGoal, StateGoal
from dynmanip_core.planner import apply_overrides, initial_guesses, make_problems
from dynmanip_core.problem import complex_step

LIB = load_library()
PARTIALS_RTOL = 1e-13  # of the row's largest partial, where numpy's products round otherwise
JACOBIAN_RTOL = 1e-12  # of the row's largest Jacobian entry, the same


def _fma(x, y, z):
    return float(Fraction(x) * Fraction(y) + Fraction(z))


def _numpy_multiplies_complex_numbers_with_fmas():
    """Whether numpy's complex products are (fma(ar, br, -(ai bi)), fma(ar, bi, ai br)),
    as the kernels compute them (_flight_numba._mul), in the layouts the reference's
    broadcasting uses (contiguous, a broadcast operand, a scalar)."""
    rng = np.random.default_rng(2)

    def c(shape):
        return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    for a, b in ((c((6, 1)), c((6, 1))), (c((4, 1, 1, 1)), c((6, 1, 5))), (c((6, 1)), c(()))):
        got = a * b
        a, b = np.broadcast_arrays(a, b)
        want = [complex(_fma(x.real, y.real, -(x.imag * y.imag)),
                        _fma(x.real, y.imag, x.imag * y.real))
                for x, y in zip(a.ravel(), b.ravel())]
        if not _bits_equal(got.ravel(), np.array(want)):
            return False
    return True


def _bits_equal(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


NUMPY_FMA = _numpy_multiplies_complex_numbers_with_fmas()


def test_numpy_multiplies_complex_numbers_as_the_kernels():
    """Where it does not, the reference's partials differ from the kernels' in their last
    bits, and the checks below compare them to a tolerance instead."""
    if not NUMPY_FMA:
        pytest.skip("numpy's complex products here are not fma(ar, br, -(ai bi)), "
                    "fma(ar, bi, ai br): the reference's partials differ in their last bits")


def _same(a, ref, rtol):
    """a is ref bit for bit (where NUMPY_FMA), or within rtol of each row's largest."""
    if NUMPY_FMA:
        return _bits_equal(a, ref)
    return a.shape == ref.shape and _row_close(a, ref, rtol).all()


def shipped_flight_tasks():
    """(id, task) of every flight task in the config, and of every flight primitive of a
    sequence as plan_sequence plans it (its initial arm state from the carry before it)."""
    out = [(name, t) for name, t in sorted(LIB.tasks.items()) if t.phases.endswith("f")]
    for seq_name, seq in sorted(LIB.sequences.items()):
        theta = None
        for step in seq.steps:
            if isinstance(step, Carry):
                theta = step.theta
                continue
            task = LIB.tasks[step]
            if task.phases.endswith("f"):
                assert theta is not None, f"{seq_name}: {step} follows no carry"
                out.append((f"{seq_name}:{step}", apply_overrides(
                    task, {"initial_theta": float(theta), "initial_dtheta": 0.0})))
            theta = None  # (the next primitive's start comes from a carry in every sequence)
    return out


def variants():
    """(id, task, options) reaching the kernels' branches the shipped tasks do not."""
    throw, rolling = LIB.tasks["throw"], LIB.tasks["rolling_throw"]
    return [
        ("throw-state-goal", dataclasses.replace(
            throw, goal=StateGoal(values=(("x", 0.45), ("phi", 1.2), ("dy", -1.0)))), None),
        ("rolling_throw-state-goal", dataclasses.replace(
            rolling, goal=StateGoal(values=(("y", 0.3), ("dx", 0.2), ("dphi", -6.0)))),
         None),
        ("rolling_throw-state-goal-all", dataclasses.replace(
            rolling, goal=StateGoal(values=(("x", 0.6), ("y", 0.3), ("phi", -2.0),
                                            ("dx", 0.2), ("dy", -1.5), ("dphi", -6.0)))),
         None),
        ("rolling_throw-vertex-touchdown", dataclasses.replace(
            rolling, goal=CatchGoal(theta=0.0, surface="top", vertex=2, s=0.80,
                                    psi=-math.pi + 0.3)), None),
        ("throw-reserve", throw, {"friction_reserve": 0.1, "catch_margin": 0.08}),
    ]


CASES = [(i, t, None) for i, t in shipped_flight_tasks()] + variants()
IDS = [c[0] for c in CASES]


def test_the_cases_cover_every_touchdown_and_release():
    """Every kind of flight block is among the cases: grasp and roll releases, no catch, a
    catch without touchdown rows, flush and vertex touchdowns."""
    kinds = set()
    for _, task, options in CASES:
        for p in _problems(task, options):
            k = p._release_kernel()._spec
            kinds.add((k[6], k[7]))
    assert kinds == {(roll, td) for roll in (False, True)
                     for td in ("none", "catch", "flush", "vertex")}
    names = {i for i, _, _ in CASES}
    assert {"throw", "rolling_throw", "demo_throw", "demo_rolling_throw",
            "demo:demo_throw", "demo:demo_rolling_throw"} <= names


def _problems(task, options):
    problem, relaxed = make_problems(LIB.arm, LIB.objects[task.object], task, options)
    return [problem] + ([relaxed] if relaxed is not None else [])


def _points(problem, n_perturbed=2, seed=3):
    """Every start (clipped to the bounds) and seeded perturbations of each."""
    lo, hi = np.array(problem.bounds(), dtype=float).T
    rng = np.random.default_rng(seed)
    out = []
    for _, z in initial_guesses(problem):
        z = np.clip(z, lo, hi)
        out.append(z)
        std = np.full(problem.n, 0.05)
        std[problem.K:] = 0.02
        for _ in range(n_perturbed):
            out.append(np.clip(z + std * rng.standard_normal(problem.n), lo, hi))
    return out


def _row_close(a, ref, rtol):
    """|a - ref| <= rtol * (the row's largest |ref|, at least 1e-300), elementwise."""
    scale = np.maximum(np.max(np.abs(ref), axis=1, keepdims=True), 1e-300)
    return np.abs(a - ref) <= rtol * scale


def _release_inputs(problem, it):
    (u, _) = it["end"]
    if problem.contact_phases[-1] == "roll":
        ph = it["phase"]["roll"]
        psi, dpsi = ph["psi"][-1], ph["dpsi"][-1]
    else:
        psi = dpsi = 0.0
    return (float(u[0]), float(u[1]), float(psi), float(dpsi), float(it["dur"]["flight"]),
            float(it["mu"]))


def _check_release_state(problem, kernel, fun_r, x):
    """Kernel against reference at release state x: values bit for bit (both kernels),
    partials too (see _same)."""
    vals, parts = kernel.jacobian(*x)
    ref_vals, ref_parts = complex_step(fun_r, [np.array([q]) for q in x])
    ref_vals1, _ = complex_step(fun_r, [np.array([q]) for q in x], values_only=True)
    assert _bits_equal(ref_vals[:, 0], ref_vals1[:, 0])
    assert _bits_equal(vals, ref_vals[:, 0]), np.nonzero(vals != ref_vals[:, 0])
    assert _bits_equal(kernel.values(*x), vals)
    assert _same(parts, ref_parts[:, 0], PARTIALS_RTOL), \
        (x, np.argwhere(parts != ref_parts[:, 0])[:5])


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_block_is_the_reference_s_at_the_starts(case):
    """The planner's flight block (compiled) against the reference at every start and at
    perturbations of them: values bit for bit, with and without the Jacobian; the Jacobian
    too (see _same)."""
    _, task, options = case
    for problem in _problems(task, options):
        fun_r, n_goal, n_catch = problem._release_fun_reference()
        kernel = problem._release_kernel()
        for z in _points(problem):
            it = problem.iterate(z, jac=True)
            vals, jac = problem._flight_eval(it)
            ref_vals, ref_jac = problem._flight_eval_reference(it)
            assert vals.shape == (n_goal + n_catch,) and jac.shape == (vals.size, problem.n)
            assert _bits_equal(vals, ref_vals)
            assert _same(jac, ref_jac, JACOBIAN_RTOL), np.argwhere(jac != ref_jac)[:5]
            it["values_only"] = True
            try:
                v_only, none = problem._flight_eval(it)
                ref_only, _ = problem._flight_eval_reference(it)
            finally:
                it["values_only"] = False
            assert none is None
            assert _bits_equal(v_only, vals) and _bits_equal(ref_only, ref_vals)
            _check_release_state(problem, kernel, fun_r, _release_inputs(problem, it))


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_kernel_is_the_reference_s_at_random_release_states(case):
    """Seeded random release states, wider than the starts reach (either sign of dtheta,
    either arc of the bang-bang path, short and long flights)."""
    _, task, options = case
    rng = np.random.default_rng(17)
    for problem in _problems(task, options):
        fun_r, _, _ = problem._release_fun_reference()
        kernel = problem._release_kernel()
        for _ in range(25):
            x = (rng.uniform(-1.5, 1.5), rng.uniform(-8.0, 8.0), rng.uniform(-3.0, 3.0),
                 rng.uniform(-8.0, 8.0), rng.uniform(0.1, 1.0), rng.uniform(0.0, 3.0))
            _check_release_state(problem, kernel, fun_r, x)


def test_planner_evaluates_the_compiled_kernel_values_alone_without_partials(monkeypatch):
    """constraint_values evaluates the flight block by the kernels, never the reference;
    values alone (jac=False) call the values kernel only."""
    calls = []
    cls = problem_module._FlightKernel
    for name in ("values", "jacobian"):
        def counted(self, *x, _f=getattr(cls, name), _name=name):
            calls.append(_name)
            return _f(self, *x)
        monkeypatch.setattr(cls, name, counted)
    monkeypatch.setattr(problem_module, "complex_step", _refuse_flight(complex_step))
    for name in ("throw", "rolling_throw"):
        task = LIB.tasks[name]
        for problem in _problems(task, None):
            z = _points(problem, n_perturbed=0)[0]
            for jac, expected in ((False, ["values"]), (True, ["jacobian"])):
                calls.clear()
                problem.iterate(z + (1e-9 if jac else 0.0), jac=jac)  # a fresh iterate
                problem.constraint_values(z + (1e-9 if jac else 0.0), "eq", jac=jac)
                problem.constraint_values(z + (1e-9 if jac else 0.0), "ineq", jac=jac)
                assert calls == expected


def _refuse_flight(cs):
    def complex_step_not_for_flight(fun, inputs, *args, **kwargs):
        assert fun.__qualname__.split(".")[-2] != "_release_fun_reference"
        return cs(fun, inputs, *args, **kwargs)
    return complex_step_not_for_flight


@pytest.mark.parametrize("name", ["throw", "rolling_throw", "demo_throw"])
def test_relaxed_flight_jacobian_against_finite_differences(name):
    """The relaxed first stage's flight blocks (no touchdown rows), analytic against finite
    differences of the NLP by test_planner's check (its design points and tolerances)."""
    import test_planner as tp
    task = LIB.tasks[name]
    _, relaxed = make_problems(LIB.arm, LIB.objects[task.object], task, None)
    for k, z in enumerate(tp.design_points(relaxed)):
        fd = tp.finite_differences(relaxed, z)
        for block in ("release_goal", "catch"):
            bad = tp.jacobian_errors(fd[block].J, fd[block], one_sided=(k == 0))
            assert not bad.any(), (block, k, tp._describe(bad, fd[block].J, fd[block]))


@pytest.mark.parametrize("warm_up", ["problem.warm_up_flight", "planner.warm_up"])
def test_warm_up_loads_every_flight_kernel_signature_the_planner_uses(warm_up):
    """After problem.warm_up_flight (or planner.warm_up, which the planner's worker process
    calls as it starts) the flight tasks' NLPs (values, Jacobians, relaxed stages), their
    re-checks and plan records need no new compiled specialisation of the flight
    kernels."""
    from dynmanip_core import _flight_numba, planner
    from dynmanip_core.planner import build_plan
    from dynmanip_core.recheck import recheck
    {"problem.warm_up_flight": problem_module.warm_up_flight,
     "planner.warm_up": planner.warm_up}[warm_up]()
    kernels = (_flight_numba.flight_values, _flight_numba.flight_jacobian)
    before = [len(k.signatures) for k in kernels]
    assert before == [1, 1]
    for i, task, options in CASES:
        for k, problem in enumerate(_problems(task, options)):
            z = _points(problem, n_perturbed=0)[0]
            problem.constraint_values(z, "ineq", jac=False)
            problem.constraint_values(z, "ineq")
            if k == 0 and i in LIB.tasks:  # a shipped task's whole problem
                build_plan(problem, z, {}, recheck(problem, z))
    assert [len(k.signatures) for k in kernels] == before
