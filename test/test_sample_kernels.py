"""The compiled per-sample kernels of the planner's grasp, roll and roll-landing blocks
(dynmanip_core._sample_numba) against their numpy references: ManipulationProblem's
_grasp_sample, _roll_sample, _landing_sample and _tip_on_row through complex_step.

* Kernels alone, at seeded random arm states, roll angles, roll rates and mu that reach
  every branch of the references (an obstacle's vertices over it and not, ties among them,
  the tip-on row's kinetic energy counted or not, its barrier ahead or passed), for tasks
  with 0, 1 and 3 obstacles and landings with and without the tip-on row: values and
  partials, full and values alone.
* Blocks: every block that uses a kernel, for every task of the shipped config, the demo
  sequence's primitives as plan_sequence builds them, the roll tasks with the exact onset
  and tasks given obstacles, at every start of the planner and at seeded perturbations of
  it, with Jacobians and values alone: COMPILED_SAMPLES on and off.
* Values alone stay values alone; after problem.warm_up no evaluation compiles anything;
  importing the planner does not import numba.

The kernels round as numpy's complex loops do on this project's machines (with an FMA in
the complex multiply), so the comparisons are to the last bit there; where numpy rounds
otherwise (a probe tells) they check agreement to rounding instead, 1e-12 of each array's
largest entry.
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from dynmanip_core import _sample_numba
from dynmanip_core import problem as problem_module
from dynmanip_core.config import load_library
from dynmanip_core.model import GRAVITY, Carry, Obstacle
from dynmanip_core.planner import apply_overrides, initial_guesses
from dynmanip_core.problem import CS_H, ManipulationProblem, complex_step, landing_spin

LIB = load_library()
REPO = Path(__file__).resolve().parent.parent

TABLE = LIB.tasks["snatch"].obstacles
OBSTACLE_SETS = {
    0: (),
    1: TABLE,  # horizontal: its vertices are over it at some arm angles, not at others
    3: TABLE + (Obstacle(name="ramp", start=(0.25, -0.35), end=(0.6, 0.25), thickness=0.05),
                Obstacle(name="far", start=(3.0, 3.0), end=(4.0, 3.5), thickness=0.01)),
}


def _bits_equal(a, b):
    """Same shape, dtype and bytes: equal to the last bit (signed zeros and NaNs included)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _numpy_complex_rounds_as_the_kernels():
    """Whether numpy's complex multiply rounds as (fma(a.re, b.re, -(a.im b.im)),
    fma(a.re, b.im, a.im b.re)) (its AVX2/FMA loop) and its division as Smith's algorithm
    with a reciprocal, as the kernels assume (exact reference values from fractions)."""
    rng = np.random.default_rng(9)
    a = rng.normal(size=64) * 10.0 ** rng.integers(-3, 3, 64) + 1j * rng.normal(size=64)
    b = rng.normal(size=64) + 1j * rng.normal(size=64) * 10.0 ** rng.integers(-3, 3, 64)

    def fma(x, y, z):
        return float(Fraction(x) * Fraction(y) + Fraction(z))
    mul = np.array([complex(fma(x.real, y.real, -(x.imag * y.imag)),
                            fma(x.real, y.imag, x.imag * y.real)) for x, y in zip(a, b)])
    plain = np.array([complex(x.real * y.real - x.imag * y.imag,
                              x.real * y.imag + x.imag * y.real) for x, y in zip(a, b)])
    assert not _bits_equal(mul, plain)  # the probe tells the two apart

    def smith(x, y):
        if abs(y.real) >= abs(y.imag):
            rat = y.imag / y.real
            scl = 1.0 / (y.real + y.imag * rat)
            return complex((x.real + x.imag * rat) * scl, (x.imag - x.real * rat) * scl)
        rat = y.real / y.imag
        scl = 1.0 / (y.imag + y.real * rat)
        return complex((x.real * rat + x.imag) * scl, (x.imag * rat - x.real) * scl)
    div = np.array([smith(x, y) for x, y in zip(a, b)])
    return _bits_equal(a * b, mul) and _bits_equal(a / b, div)


BITWISE = _numpy_complex_rounds_as_the_kernels()


def check_same(got, ref, what=""):
    """The kernels' numbers are the reference's: to the last bit where numpy rounds as they
    assume (BITWISE), else to 1e-12 of the array's largest entry."""
    if ref is None:
        assert got is None, what
        return
    got, ref = np.asarray(got), np.asarray(ref)
    assert got.shape == ref.shape, (what, got.shape, ref.shape)
    if BITWISE:
        bad = np.nonzero(~((got == ref) | (np.isnan(got) & np.isnan(ref))))
        assert _bits_equal(got, ref), (what, [(i, got[i], ref[i]) for i in zip(*bad)][:5])
    else:
        scale = max(1.0, float(np.max(np.abs(ref)))) if ref.size else 1.0
        assert np.all(np.abs(got - ref) <= 1e-12 * scale), what


def make_problem(name, obstacles=None, options=None, overrides=None):
    task = LIB.tasks[name]
    if overrides:
        task = apply_overrides(task, overrides)
    if obstacles is not None:
        task = dataclasses.replace(task, obstacles=OBSTACLE_SETS[obstacles])
    return ManipulationProblem(LIB.arm, LIB.objects[task.object], task, options)


GRASP_CASES = [(t, k) for t in sorted(LIB.tasks) for k in ("g1", "g2")
               if k in make_problem(t).geom]
ROLL_TASKS = sorted(t for t in LIB.tasks if make_problem(t).roll is not None)


def assert_some_vertices_over(problem, rows):
    """The samples took both branches of the obstacle rows: with the three obstacles, some
    vertex over the ramp at some samples and none at others, never over the far one; the
    table not at every sample."""
    over = {ob.name: r != 1.0 for ob, r in zip(problem.task.obstacles, rows)}
    assert not over["table"].all()
    if len(over) == 3:
        assert over["ramp"].any() and not over["ramp"].all() and not over["far"].any()


def random_arm(rng, p, theta0):
    """(3, p) arm states over every angle, some of them at round angles (0, the task's
    start), where vertices of the object can be level (ties in an obstacle row)."""
    u = np.stack([rng.uniform(-np.pi, np.pi, p), rng.normal(0.0, 5.0, p),
                  rng.normal(0.0, 60.0, p)])
    u[0, :3] = 0.0, theta0, -theta0
    u[1:, :2] = 0.0
    return u


# ------------------------------------------------------------------------------ kernels
@pytest.mark.parametrize("n_obs", sorted(OBSTACLE_SETS))
@pytest.mark.parametrize("task,key", GRASP_CASES)
def test_grasp_kernel_is_the_reference(task, key, n_obs):
    """grasp_rows against _grasp_sample with complex_step at 200 random samples (and the
    roll onset's single sample), full and values alone."""
    problem = make_problem(task, n_obs)
    g = problem.geom[key]
    ref, kernel = problem._grasp_sample(g), problem._grasp_kernel(g)
    rng = np.random.default_rng(100 + 7 * n_obs + len(task))
    u = random_arm(rng, 200, problem.task.initial_theta)
    mu = float(rng.uniform(0.0, 2.0))
    for uu in (u, u[:, -1:]):
        for values_only in (False, True):
            want = complex_step(ref, [uu[0], uu[1], uu[2], np.full(uu.shape[1], mu)],
                                values_only=values_only)
            got = kernel(uu, mu, values_only)
            check_same(got[0], want[0], "values")
            check_same(got[1], want[1], "partials")
    if n_obs:
        rows = complex_step(ref, [u[0], u[1], u[2], np.full(200, mu)], values_only=True)[0]
        assert_some_vertices_over(problem, rows[6:])


@pytest.mark.parametrize("n_obs", sorted(OBSTACLE_SETS))
@pytest.mark.parametrize("task", ROLL_TASKS)
def test_roll_kernel_is_the_reference(task, n_obs):
    """roll_rows against _roll_sample with complex_step at 200 random samples: psi within
    and beyond its bounds, dpsi of both senses; the planner's strided views as inputs."""
    problem = make_problem(task, n_obs)
    ref, kernel = problem._roll_sample(), problem._roll_kernel()
    rng = np.random.default_rng(200 + 7 * n_obs + len(task))
    u = np.repeat(random_arm(rng, 200, problem.task.initial_theta), 2, axis=1)[:, ::2]
    y = np.repeat(np.stack([rng.uniform(problem.roll["lo"] - 0.5, problem.roll["hi"] + 0.5,
                                        200), rng.normal(0.0, 8.0, 200)], -1), 3, axis=0)
    psi, dpsi = y[::3, 0], y[::3, 1]  # (strided, as the NLP's)
    mu = float(rng.uniform(0.0, 2.0))
    for values_only in (False, True):
        want = complex_step(ref, [u[0], u[1], u[2], psi, dpsi, np.full(200, mu)],
                            values_only=values_only)
        got = kernel(u, psi, dpsi, mu, values_only)
        check_same(got[0], want[0], "values")
        check_same(got[1], want[1], "partials")
    if n_obs:
        assert_some_vertices_over(problem, want[0][6:])


def tip_on_cases(problem, th, dth, ddth, psi, dpsi):
    """Which of the tip-on row's cases each sample takes: (kinetic energy counted: omega_plus
    in the roll's sense, barrier ahead: up ahead of c - w); float arithmetic as
    ManipulationProblem._tip_on_row's."""
    w_B, v_B, P = problem._far_vertex(), problem.roll["v_B"], problem.roll["P"]
    m, I = problem.obj.mass, problem.obj.inertia
    sense = np.sign(problem.roll["psi_goal"] - problem.roll["psi0"])
    c, s_ = np.cos(problem.surface.angle + psi), np.sin(problem.surface.angle + psi)
    rv = (c * v_B[0] - s_ * v_B[1], s_ * v_B[0] + c * v_B[1])
    rw = (c * w_B[0] - s_ * w_B[1], s_ * w_B[0] + c * w_B[1])
    counted = sense * landing_spin(m, I, rv, rw, dpsi) > 0
    wx, wy = P[0] - rv[0] + rw[0], P[1] - rv[1] + rw[1]
    up = (-ddth * wy - dth ** 2 * wx + GRAVITY * np.sin(th),
          ddth * wx - dth ** 2 * wy + GRAVITY * np.cos(th))
    ahead = sense * (-rw[0] * up[1] + rw[1] * up[0]) > 0
    return counted, ahead


@pytest.mark.parametrize("tip", [False, True])
@pytest.mark.parametrize("task", ROLL_TASKS)
def test_landing_kernel_is_the_reference(task, tip):
    """landing_rows against _landing_sample with complex_step (with and without the tip-on
    row, whatever the task's own landing has) at 300 random states reaching each of the
    tip-on row's cases, full and values alone."""
    problem = make_problem(task)
    w_B = problem._far_vertex()
    ref = problem._landing_sample(w_B, problem._tip_on_row(w_B) if tip else None)
    kernel = problem._landing_kernel(w_B, tip)
    rng = np.random.default_rng(300 + len(task) + tip)
    n = 300
    th, dth, ddth = random_arm(rng, n, problem.task.initial_theta)
    psi = rng.uniform(problem.roll["lo"] - 0.5, problem.roll["hi"] + 0.5, n)
    dpsi = rng.normal(0.0, 8.0, n)
    mu = rng.uniform(0.0, 2.0, n)
    for values_only in (False, True):
        want = complex_step(ref, [th, dth, ddth, psi, dpsi, mu], values_only=values_only)
        for i in range(n):
            got = kernel(th[i], dth[i], ddth[i], psi[i], dpsi[i], mu[i], values_only)
            check_same(got[0], want[0][:, i], "values")
            check_same(got[1], None if values_only else want[1][:, i], "partials")
    if tip:
        counted, ahead = tip_on_cases(problem, th, dth, ddth, psi, dpsi)
        assert 0 < counted.sum() < n and 0 < ahead.sum() < n


def test_obstacle_rows_take_the_first_of_level_vertices():
    """A tie in an obstacle row's minimum (two vertices at the same height) takes the first
    vertex, as _cmin (numpy's argmin) does; the derivative tells which was taken."""
    problem = make_problem("snatch")
    ob = problem._obstacle_table()[0]
    scale = problem.opts["clearance_scale"]
    th = np.array([0.0 + 1j * CS_H])
    ct, st = np.cos(th)[0], np.sin(th)[0]
    x = np.array([0.2, 0.3, 0.3, 0.4, 0.05])  # all but the last over the table
    y = np.array([-0.59, -0.60, -0.60, -0.58, -0.7])  # the 2nd and 3rd lowest, level
    taken = set()
    for order in ([0, 1, 2, 3, 4], [1, 0, 3, 2, 4], [4, 3, 0, 2, 1]):
        vx = (x[order] + 1j * CS_H * np.arange(1, 6))[:, None]  # each its own derivative
        vy = (y[order] + 1j * CS_H * np.arange(2, 7))[:, None]
        want = problem._obstacle_terms(th, vx, vy)[0][0]
        pairs = [np.stack([v.real[:, 0], v.imag[:, 0]], -1) for v in (vx, vy)]
        got = _sample_numba._obstacle_row((ct.real, ct.imag), (st.real, st.imag), pairs[0],
                                          pairs[1], ob, scale)
        assert got == (want.real, want.imag)
        taken.add(want.imag)
    assert len(taken) == 3  # the first level vertex, a different one in each order


# ------------------------------------------------------------------------------- blocks
KERNEL_BLOCKS = ("grasp[g1]", "grasp[g2]", "roll", "roll_landing", "roll_onset")


def demo_primitives():
    """The demo sequence's primitives with the overrides plan_sequence gives them: a
    primitive after a carry starts at rest at the carry's angle."""
    out, prev = [], None
    for step in LIB.sequences["demo"].steps:
        if isinstance(step, Carry):
            prev = step
            continue
        ov = {} if prev is None else {"initial_theta": float(prev.theta),
                                      "initial_dtheta": 0.0}
        out.append((step, ov))
        prev = None
    assert len(out) == 4
    return out


BLOCK_CASES = ([(t, None, None, None) for t in sorted(LIB.tasks)]
               + [(t, None, None, ov) for t, ov in demo_primitives() if ov]
               + [(t, None, {"roll_exact_onset": True}, None) for t in ROLL_TASKS]
               + [("roll", 3, None, None), ("snatch", 3, None, None), ("carry", 1, None, None)])
BLOCK_IDS = [f"{t}-obs{o}-{'onset' if opt else ''}{'demo' if ov else ''}"
             for t, o, opt, ov in BLOCK_CASES]


def evaluate_blocks(problem, z, jac, compiled, monkeypatch):
    monkeypatch.setattr(problem_module, "COMPILED_SAMPLES", compiled)
    problem._cache_key = None  # a fresh iterate
    it = problem.iterate(z, jac=jac)
    it["values_only"] = not jac
    return {b.name: fun(it) for b, fun in zip(problem.blocks, problem._block_funs)
            if b.name in KERNEL_BLOCKS}


@pytest.mark.parametrize("task,n_obs,options,overrides", BLOCK_CASES, ids=BLOCK_IDS)
def test_blocks_are_the_reference_s_at_the_planner_starts(task, n_obs, options, overrides,
                                                          monkeypatch):
    """Each block that uses a kernel, at every start of the task and at two seeded
    perturbations of the first, with Jacobians and values alone: the compiled kernels give
    the blocks' values and Jacobians of their numpy references."""
    problem = make_problem(task, n_obs, options, overrides).add_defaults()
    starts = [z for _, z in initial_guesses(problem)]
    rng = np.random.default_rng(17)
    lo, hi = np.array(problem.bounds(), dtype=float).T
    starts += [np.clip(starts[0] + s * rng.standard_normal(problem.n), lo, hi)
               for s in (0.02, 0.1)]
    names = set()
    for z in starts:
        for jac in (True, False):
            got = evaluate_blocks(problem, z, jac, True, monkeypatch)
            want = evaluate_blocks(problem, z, jac, False, monkeypatch)
            assert got.keys() == want.keys()
            for name in got:
                check_same(got[name][0], want[name][0], f"{name} values")
                check_same(got[name][1], want[name][1], f"{name} Jacobian")
            names |= got.keys()
    assert names  # every case has a kernel block
    if options:
        assert "roll_onset" in names or "g1" not in problem.contact_phases


# ------------------------------------------------------------------- values alone, warm-up
def test_values_alone_stay_values_alone(monkeypatch):
    """A values-only evaluation asks the kernels for no partials and leaves the iterate's
    derivatives out; a full one asks for them."""
    calls = []
    for name in ("grasp_rows", "roll_rows", "landing_rows"):
        kernel = getattr(_sample_numba, name)

        def recorder(*args, _kernel=kernel, _name=name):
            calls.append((_name, args[-1]))
            return _kernel(*args)
        monkeypatch.setattr(_sample_numba, name, recorder)
    problem = make_problem("demo_roll").add_defaults()
    z = initial_guesses(problem)[0][1]
    problem.objective_value(z)
    for kind in ("eq", "ineq"):
        problem.constraint_values(z, kind, jac=False)
    assert not problem.iterate(z, jac=False)["has_jac"]
    assert sorted({n for n, _ in calls}) == ["grasp_rows", "landing_rows", "roll_rows"]
    assert not any(full for _, full in calls)
    calls.clear()
    problem.constraint_values(z, "ineq")
    assert calls and all(full for _, full in calls)


@pytest.mark.parametrize("task", sorted(LIB.tasks))
def test_speed_rows_are_the_reference(task):
    # the speed limits' kernel (dynmanip_core._bspline_numba.speed_rows) against its numpy
    # reference, values alone and with the Jacobian, at every start and 10 perturbations
    t = LIB.tasks[task]
    problem = ManipulationProblem(LIB.arm, LIB.objects[t.object], t).add_defaults()
    fun = problem._block_funs[[b.name for b in problem.blocks].index("speed_limits")]
    rng = np.random.default_rng(7)
    for _, z0 in initial_guesses(problem):
        for z in [z0] + [z0 * (1 + 1e-3 * rng.standard_normal(z0.size)) for _ in range(10)]:
            for full in (False, True):
                problem._cache_key = None
                it = problem.iterate(z, jac=full)
                it["values_only"] = not full
                (v, J), (v_ref, J_ref) = fun(it), problem._speed_rows_reference(it)
                it["values_only"] = False
                assert v.tobytes() == v_ref.tobytes()
                assert (J is None and J_ref is None) if not full else \
                    J.tobytes() == J_ref.tobytes()


def test_warm_up_loads_every_signature_the_planner_uses():
    """In a fresh process, after problem.warm_up and the B-spline's, evaluating every
    task's NLP (values and Jacobians; every task of the shipped config, with and without
    the exact roll onset, and with obstacles) compiles no new specialisation of the
    kernels (the speed limits' among them); importing the planner did not import numba."""
    script = textwrap.dedent("""
        import dataclasses, sys
        from dynmanip_core.config import load_library
        from dynmanip_core.planner import initial_guesses, make_problems, plan
        assert "numba" not in sys.modules
        from dynmanip_core.problem import warm_up
        warm_up()
        from dynmanip_core import _bspline_numba as kb, _sample_numba as k
        from dynmanip_core.bspline import warm_up as warm_up_bspline
        warm_up_bspline()
        kernels = (k.grasp_rows, k.roll_rows, k.landing_rows, k.chain_partials,
                   k.chain_partials_kept, kb.speed_rows)
        before = [list(f.signatures) for f in kernels]
        lib = load_library()
        table = lib.tasks["snatch"].obstacles
        for task in lib.tasks.values():
            for opts in (None, {"roll_exact_onset": True}):
                for obstacles in ((), table):
                    t = dataclasses.replace(task, obstacles=obstacles)
                    for pr in make_problems(lib.arm, lib.objects[t.object], t, opts):
                        if pr is None:
                            continue
                        z = initial_guesses(pr, n_random=1)[0][1]
                        for jac in (False, True):
                            pr.objective(z, jac=jac)
                            pr.constraint_values(z, "eq", jac=jac)
                            pr.constraint_values(z, "ineq", jac=jac)
        after = [list(f.signatures) for f in kernels]
        print("same" if after == before else f"new: {after} {before}")
    """)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in env.get(
        "PYTHONPATH", "").split(os.pathsep) if p])
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "same", out.stdout
