"""The planner's NLP, its solver and its plans (dynmanip_core.problem, .planner, .recheck, .plan).

Fast checks only (the whole file runs in well under a minute on two cores); the slow
end-to-end planning and replay of the paper's tasks live elsewhere.

* Jacobians: every constraint block and the objective of every task in the shipped
  config, analytic against central differences, at the first initial guess and at a seeded
  perturbation of it.  The check is scale-aware, |J - J_fd| <= 1e-6 max(|J_fd|, 1)
  elementwise, and is itself tested: one entry off by 1e-4 must be caught.  At the first
  guess, which is built from round numbers, a sample of the roll can sit exactly on a
  B-spline breakpoint; there theta'''(t) jumps, so d theta''(t_j)/d(duration) has two
  one-sided values and the analytic derivative must equal one of them.
* Structure: which blocks each phase sequence gets, their kinds and sizes in terms of the
  knots K and samples per phase p.
* Plans: a solved plan passes ``verify_plan``; the same plan altered after solving is
  rejected, naming the constraint it breaks.
* Bad requests (STYLE item 6): a table of inputs and the error each raises; an unreachable
  goal comes back as an unsuccessful Plan naming the violated constraints.
* The plan file round trip and ``dynmanip plan`` on the command line.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import json
import re
from typing import NamedTuple

import numpy as np
import pytest

from dynmanip_core.config import load_library
from dynmanip_core.plan import SCHEMA, Plan, plain
from dynmanip_core.planner import (apply_overrides, initial_guesses, make_problems,
                                   nlp_violation, plan, plan_task, restore_feasibility,
                                   run_start, solve_start, verify_plan)
from dynmanip_core.problem import PLANNER_DEFAULTS, ManipulationProblem, check_options
from dynmanip_core.recheck import recheck

LIB = load_library()


def rolling_throw_30():
    """The rolling throw on its former grid of 30 samples per phase (it ships with 25) and
    with its former cap of 200 evaluations a restoration (it ships with 140): the starts
    whose stalls, caps and plateaus the tests below show were found on it."""
    task = LIB.tasks["rolling_throw"]
    return apply_overrides(task, {"samples": 30,
                                  "planner": dict(task.planner, restore_max_nfev=200)})


TASKS = sorted(LIB.tasks)

RTOL = 1e-6  # |J - J_fd| <= RTOL * max(|J_fd|, 1); the analytic Jacobians agree to ~1e-7
FD_STEP = 1e-6  # relative step, h_i = FD_STEP * max(1, |z_i|)
PERTURB = {"knots": 0.05, "durations": 0.02, "mu": 0.05}  # std of the seeded perturbation


def build(task, lib=LIB):
    """The default NLP of ``task`` (a Task or a task name)."""
    if isinstance(task, str):
        task = lib.tasks[task]
    return ManipulationProblem(lib.arm, lib.objects[task.object], task).add_defaults()


def guess(task, name):
    """The start that ``task``'s (a Task or a task name) shaped guess ``name`` gives, whichever
    guesses its planner option ``guesses`` keeps."""
    if isinstance(task, str):
        task = LIB.tasks[task]
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task,
                                  {"guesses": [name]})
    return initial_guesses(problem, n_random=0)[0][1]


# ------------------------------------------------------------------------------ Jacobians

def design_points(problem):
    """The first initial guess (clipped to the bounds) and a seeded perturbation of it."""
    lo, hi = np.array(problem.bounds(), dtype=float).T
    z0 = np.clip(initial_guesses(problem, n_random=0)[0][1], lo, hi)
    std = np.full(problem.n, PERTURB["knots"])
    std[problem.K:] = PERTURB["durations"]
    if problem.mu_free:
        std[problem.i_mu] = PERTURB["mu"]
    rng = np.random.default_rng(20240917)
    z1 = np.clip(z0 + std * rng.standard_normal(problem.n), lo, hi)
    return z0, z1


def test_an_iterate_is_freed_as_soon_as_the_next_replaces_it():
    # nothing in an iterate refers back to it (its phases complete it through a weak
    # reference), so reference counting frees it and its arrays at once, without the
    # garbage collector; a values-only iterate completes its derivatives all the same
    import gc
    import weakref
    problem = build("rolling_throw")
    z0, z1 = design_points(problem)
    gc.disable()
    try:
        for jac in (True, False):
            it = problem.iterate(z0, jac=jac)
            gone = weakref.ref(it)
            del it
            problem.iterate(z1, jac=jac)
            assert gone() is None, jac
        it = problem.iterate(z0, jac=False)
        assert not it["has_jac"]
        du = it["phase"]["roll"]["du"]  # the first use of a derivative completes them all
        assert it["has_jac"] and du.shape[-1] == problem.n
        np.testing.assert_array_equal(du, problem.iterate(z0)["phase"]["roll"]["du"])
        phase = it["phase"]["g1"]
        problem.iterate(z1, jac=False)
        del it
        assert phase["u"] is not None  # its values stay with it
    finally:
        gc.enable()


def test_a_phase_kept_past_its_iterate_says_so_when_its_derivatives_are_asked_for():
    problem = build("throw")
    z0, z1 = design_points(problem)
    phase = problem.iterate(z0, jac=False)["phase"]["g1"]
    problem.iterate(z1, jac=False)  # the iterate of z0 is freed
    with pytest.raises(RuntimeError, match="after its iterate was freed"):
        phase["du"]


def evaluate_all(problem, z):
    """{block name (or 'objective'): (values (m,), Jacobian (m, n))} at z."""
    it = problem.iterate(z)
    out = {}
    for block, fun in zip(problem.blocks, problem._block_funs):
        v, j = fun(it)
        out[block.name] = (np.array(v, dtype=float), np.array(j, dtype=float))
    f, g = problem.objective(z)
    out["objective"] = (np.array([f], dtype=float), np.array(g, dtype=float)[None, :])
    return out


class FD(NamedTuple):
    """Analytic Jacobian J and finite differences of one block at one point, each (m, n)."""

    J: np.ndarray
    central: np.ndarray
    forward: np.ndarray  # second order one-sided: (-3 f0 + 4 f(z + h) - f(z + 2h)) / 2h
    backward: np.ndarray
    noise: np.ndarray  # bound on the rounding error of the one-sided differences


def finite_differences(problem, z):
    """{name: FD} for every block (and the objective) at z."""
    f0 = evaluate_all(problem, z)
    fd = {k: [j] + [np.zeros_like(j) for _ in range(4)] for k, (_, j) in f0.items()}
    eps = np.finfo(float).eps
    for i in range(problem.n):
        h = FD_STEP * max(1.0, abs(z[i]))
        e = np.zeros(problem.n)
        e[i] = h
        fp, fm = evaluate_all(problem, z + e), evaluate_all(problem, z - e)
        fp2, fm2 = evaluate_all(problem, z + 2 * e), evaluate_all(problem, z - 2 * e)
        for k, (_, central, forward, backward, noise) in fd.items():
            v0 = f0[k][0]
            central[:, i] = (fp[k][0] - fm[k][0]) / (2 * h)
            forward[:, i] = (-3 * v0 + 4 * fp[k][0] - fp2[k][0]) / (2 * h)
            backward[:, i] = (3 * v0 - 4 * fm[k][0] + fm2[k][0]) / (2 * h)
            mag = np.max(np.abs([v0, fp[k][0], fm[k][0], fp2[k][0], fm2[k][0]]), axis=0)
            # each value carries a few ulps of rounding; the stencils' weights sum to 8 / 2h
            noise[:, i] = 64 * eps * mag / (2 * h)
    return {k: FD(*v) for k, v in fd.items()}


@functools.lru_cache(maxsize=None)
def jacobian_data(task_name):
    """(problem, [per design point: {name: FD}]), computed once per task."""
    problem = build(task_name)
    return problem, [finite_differences(problem, z) for z in design_points(problem)]


def jacobian_errors(J, fd: FD, one_sided: bool = True):
    """Boolean mask of the entries where J disagrees with the finite differences ``fd``.

    An entry agrees if it is within RTOL * max(|J_fd|, 1) of the central difference; with
    ``one_sided``, an entry at a kink (the two one-sided differences disagree beyond their
    rounding error) also agrees if it is within RTOL of one of them.
    """
    scale = np.maximum(np.abs(fd.central), 1.0)
    bad = np.abs(J - fd.central) > RTOL * scale
    if one_sided:
        tol = RTOL * scale + fd.noise
        side = (np.abs(J - fd.forward) <= tol) | (np.abs(J - fd.backward) <= tol)
        bad &= ~(kinks(fd) & side)
    return bad


def kinks(fd: FD):
    """Entries where the function has a kink along that coordinate: the one-sided
    differences disagree by more than RTOL plus their rounding error."""
    scale = np.maximum(np.abs(fd.central), 1.0)
    return np.abs(fd.forward - fd.backward) > RTOL * scale + 2 * fd.noise


JACOBIAN_CASES = [(t, name) for t in TASKS
                  for name in [b.name for b in build(t).blocks] + ["objective"]]
JACOBIAN_IDS = [f"{t}-{n}" for t, n in JACOBIAN_CASES]


def _describe(bad, J, fd):
    rows, cols = np.nonzero(bad)
    worst = np.max(np.abs(J - fd.central)[bad] / np.maximum(np.abs(fd.central), 1.0)[bad])
    i, j = rows[0], cols[0]
    return (f"{bad.sum()} of {bad.size} entries disagree (worst relative {worst:.2e}); "
            f"first at row {i}, column {j}: J {J[i, j]:.8g}, central {fd.central[i, j]:.8g}, "
            f"forward {fd.forward[i, j]:.8g}, backward {fd.backward[i, j]:.8g}")


@pytest.mark.parametrize("task,name", JACOBIAN_CASES, ids=JACOBIAN_IDS)
def test_jacobian_at_first_guess(task, name):
    problem, data = jacobian_data(task)
    fd = data[0][name]
    assert fd.J.shape == (len(fd.central), problem.n)
    bad = jacobian_errors(fd.J, fd)
    assert not bad.any(), _describe(bad, fd.J, fd)


@pytest.mark.parametrize("task,name", JACOBIAN_CASES, ids=JACOBIAN_IDS)
def test_jacobian_at_perturbed_point(task, name):
    # a generic point: no sample on a breakpoint, no tie in a min, so no one-sided escape
    problem, data = jacobian_data(task)
    fd = data[1][name]
    bad = jacobian_errors(fd.J, fd, one_sided=False)
    assert not bad.any(), _describe(bad, fd.J, fd)
    assert not kinks(fd).any()


@pytest.mark.parametrize("task", TASKS)
def test_kinks_only_in_duration_columns(task):
    # sample times t_j move with the durations across fixed breakpoint fractions of T; the
    # knots and mu enter every block smoothly
    problem, data = jacobian_data(task)
    durations = range(problem.K, problem.K + len(problem.phase_keys))
    for point in data:
        for name, fd in point.items():
            cols = np.nonzero(kinks(fd).any(axis=0))[0]
            assert all(c in durations for c in cols), (name, cols)


@pytest.mark.parametrize("task,block", [("roll", "roll"), ("demo_roll", "roll")])
def test_first_roll_guess_has_a_breakpoint_sample(task, block):
    # the kink branch of the check is exercised, not dead code: the roll task's first guess
    # (durations 0.3, 0.2, 0.3 s, 9 knots: breakpoints every 0.8/6 s) puts a roll sample on
    # the breakpoint at t = 0.4 s
    problem, data = jacobian_data(task)
    fd = data[0][block]
    assert kinks(fd).any()
    assert jacobian_errors(fd.J, fd, one_sided=False).any()  # central alone fails here
    assert not jacobian_errors(fd.J, fd).any()


def live_tip_on_point(problem):
    """A design point at which the roll-landing block's tip-on row has its kinetic term:
    the arm, tilted past the object's balance angle, lets it roll over its pivot under
    gravity, and the roll ends near flush turning in its own sense, so the impact's kinetic
    energy counts.  (Tilted that far, the standing object has no barrier left; the first
    guesses of the roll and the snatch test the barrier's terms.)  Searched on a small grid
    (values only)."""
    K, x = problem.K, np.linspace(0.0, 1.0, problem.K)
    r = problem.roll
    sense = np.sign(r["psi_goal"] - r["psi0"])
    obj = problem.obj
    j, piv = r["land_edge"], r["vertex"]
    w_B = obj.vertex(j + 1) if j == piv % obj.n_vertices else obj.vertex(j)
    row = problem._tip_on_row(w_B)
    for T in np.linspace(0.05, 1.0, 96):
        z = np.zeros(problem.n)
        z[:K] = -1.3 + 0.5 * x ** 2  # dtheta, ddtheta nonzero at the roll's end
        z[problem.i_dur["g1"]], z[problem.i_dur["roll"]], z[problem.i_dur["g2"]] = 0.1, T, 0.2
        if problem.mu_free:
            z[problem.i_mu] = 1.0
        it = problem.iterate(z, jac=False)
        ph = it["phase"]["roll"]
        psi, dpsi = ph["psi"][-1], ph["dpsi"][-1]
        u = ph["u"][:, -1]
        if sense * dpsi > 0 and abs(psi - r["psi_goal"]) < 0.1:
            if abs(row(u[0], u[1], u[2], psi, dpsi) - row(u[0], u[1], u[2], psi, 0.0)) > 0.01:
                return z
    raise AssertionError("no live tip-on point on the grid")


@pytest.mark.parametrize("task", ["demo_roll", "roll"])
def test_jacobian_of_live_tip_on_row(task):
    # the shipped first guesses end their rolls turning the wrong way or far from flush,
    # where the tip-on row is 0 or has no kinetic term; check it where both count
    problem = build(task)
    z = live_tip_on_point(problem)
    fd = finite_differences(problem, z)["roll_landing"]
    assert np.count_nonzero(fd.J[2]) > 0
    bad = jacobian_errors(fd.J, fd)
    assert not bad.any(), _describe(bad, fd.J, fd)


@pytest.mark.parametrize("task", ["demo_roll", "roll"])
def test_recheck_tip_on_agrees_with_the_planner_row(task):
    # two derivations of one condition: the planner's closed forms (angular momentum about
    # w, the barrier's top along up) against the re-check's (the sticking impulse J at w,
    # the potential swept over the turn onto the next edge), at random landing states
    from dynmanip_core.model import perp, rot
    from dynmanip_core.recheck import _tip_on_excess
    from dynmanip_core.roll import RollGeometry
    t = LIB.tasks[task]
    problem = ManipulationProblem(LIB.arm, LIB.objects[t.object], t,
                                  {"tip_on_margin": 0.0}).add_defaults()
    obj, r = problem.obj, problem.roll
    w_B = problem._far_vertex()
    row = problem._tip_on_row(w_B)
    geom = RollGeometry.make(obj, problem.surface, r["vertex"], r["s"])
    rng = np.random.default_rng(7)
    live = 0
    for _ in range(200):
        th, dth, ddth = rng.normal(size=3) * [0.3, 1.5, 4.0]
        psi = r["psi_goal"] + 0.01 * rng.normal()
        dpsi = rng.normal() * 8.0
        R = rot(geom.beta + psi)
        r_v, r_w = R @ r["v_B"], R @ w_B
        v_w = dpsi * perp(-r_v) + dpsi * perp(r_w)
        K = np.eye(2) / obj.mass + np.outer(perp(r_w), perp(r_w)) / obj.inertia
        J = -np.linalg.solve(K, v_w)
        got = _tip_on_excess(obj, r, geom, w_B, r_v, r_w, J, psi, dpsi, th, dth, ddth)
        want = -float(row(th, dth, ddth, psi, dpsi))
        # the sweep's grid (20001 points over the turn) finds the top to ~1e-8 m g r_w
        assert got == pytest.approx(want, abs=1e-6)
        live += want != 0.0
    assert live > 100


ROLL_ROWS = {"roll_exact_onset": True, "roll_min_rate": 1.5, "roll_rate_ramp": 0.25}


def _grasp_values(problem, key, z):
    fun = problem._block_funs[[b.name for b in problem.blocks].index(f"grasp[{key}]")]
    vals, _ = fun(problem.iterate(z))
    return vals.reshape(-1, problem.p)


@pytest.mark.parametrize("ramp", [1, 2, 3, 5])
def test_the_tip_margin_falls_linearly_to_zero_at_a_handover(ramp):
    # the end normal force rows f/(m g) - margin of g1 before the roll and g2 after it:
    # the margin falls from tip_margin to 0 over the last (first) `ramp` intervals; the
    # other rows and the phases' other samples keep their margins
    task = LIB.tasks["roll"]
    base = ManipulationProblem(LIB.arm, LIB.objects[task.object], task).add_defaults()
    ramped = ManipulationProblem(LIB.arm, LIB.objects[task.object], task,
                                 {"handover_ramp": ramp}).add_defaults()
    z = design_points(base)[1]
    m, p = base.opts["tip_margin"], base.p
    for key, to_handover in (("g1", np.arange(p)[::-1]), ("g2", np.arange(p))):
        gained = _grasp_values(ramped, key, z) - _grasp_values(base, key, z)
        # by default the margin is m everywhere but at the handover sample itself (0)
        want = m * (1.0 - np.minimum(to_handover / ramp, 1.0)) * (to_handover > 0)
        np.testing.assert_allclose(gained[0], want, atol=1e-15)
        np.testing.assert_allclose(gained[1], want, atol=1e-15)
        assert not np.any(gained[2:])


def test_demo_roll_has_the_roll_rows():
    # the demo's roll asks for them in its config (`planner:`, beside its 5 rounds per
    # start, its one guess and no random start, its 5 retry batches and its feasible stall
    # window), the paper's rolling throw for the exact onset alone (beside its
    # restorations' 140 evaluations, its stall windows and rule, its one random start, its
    # one guess and its 3 retry batches); the other paper tasks for neither
    assert dict(LIB.tasks["demo_roll"].planner) == {**ROLL_ROWS, "restore_rounds": 5,
                                                    "handover_ramp": 3, "roll_substeps": 8,
                                                    "random_starts": 0,
                                                    "guesses": ("windup",),
                                                    "retry_batches": 5,
                                                    "feasible_stall_iterations": 15}
    names = [b.name for b in build("demo_roll").blocks]
    assert "roll_onset" in names and "roll_min_rate" in names
    assert dict(LIB.tasks["rolling_throw"].planner) == {"roll_exact_onset": True,
                                                        "restore_max_nfev": 140,
                                                        "restore_stall_iterations": 20,
                                                        "stall_iterations": 20,
                                                        "feasible_stall_iterations": 5,
                                                        "stall_violation": 0.3,
                                                        "random_starts": 1,
                                                        "guesses": ("windback",),
                                                        "retry_batches": 3}
    names = {b.name for b in build("rolling_throw").blocks}
    assert "roll_onset" in names and "roll_min_rate" not in names
    for t in ("snatch", "throw", "roll"):
        assert not {"roll_onset", "roll_min_rate"} & {b.name for b in build(t).blocks}, t


@pytest.mark.parametrize("task", ["roll", "rolling_throw", "snatch"])
def test_jacobian_of_roll_rows_on_other_tasks(task):
    # the rows where no shipped config asks for them: a roll after a grasp (grg, grf; the
    # snatch, rg, has no grasp before its roll and so no onset row), both design points
    t = LIB.tasks[task]
    problem = ManipulationProblem(LIB.arm, LIB.objects[t.object], t, ROLL_ROWS).add_defaults()
    names = [b.name for b in problem.blocks]
    assert ("roll_onset" in names) == (t.phases != "rg") and "roll_min_rate" in names
    for z in design_points(problem):
        fd = finite_differences(problem, z)
        for name in ("roll_onset", "roll_min_rate"):
            if name in fd:
                assert np.count_nonzero(fd[name].J) > 0, name
                bad = jacobian_errors(fd[name].J, fd[name])
                assert not bad.any(), _describe(bad, fd[name].J, fd[name])


@pytest.mark.parametrize("point", [0, 1])
def test_recheck_roll_rows_agree_with_the_planner_rows(point):
    # the re-check's least rate (on its 4x denser grid, which holds the solver's samples)
    # is at least the planner row's worst shortfall; its onset delay is 0 exactly where the
    # planner row says the lifting end carries nothing by the onset, and the grasp formula
    # it uses gives the planner row's force at the onset
    from dynmanip_core.bspline import UniformCubicBSpline
    from dynmanip_core.recheck import _onset_delay
    problem = build("demo_roll")
    z = design_points(problem)[point]
    blocks = evaluate_all(problem, z)
    chk = {c["constraint"]: c["violation"] for c in recheck(problem, z)["violations"]}
    w_min = problem.opts["roll_min_rate"]
    short = max(0.0, -float(np.min(blocks["roll_min_rate"][0]))) * w_min
    # (their RK4 grids differ: the rates agree to ~1e-9 relative)
    assert chk.get("roll.min_rate", 0.0) >= short - 1e-6 * max(short, 1.0)
    knots, dur, _ = problem.unpack(z)
    T = sum(dur[k] for k in problem.contact_phases)
    spline = UniformCubicBSpline(problem.task.knots)

    def arm_state(t):
        return spline.evaluate(knots, T, t)
    f_onset = float(blocks["roll_onset"][0][0])
    delay = _onset_delay(problem, problem.geom["g1"], arm_state, dur["g1"])
    assert (delay == 0.0) == (f_onset <= 0.0)
    assert chk.get("roll_onset", 0.0) == pytest.approx(delay)


TEST_OF_TEST = [("carry", "grasp[g1]"), ("throw", "catch"), ("throw", "objective"),
                ("roll", "roll"), ("roll", "objective"), ("rolling_throw", "release_goal"),
                ("rolling_throw", "catch"), ("snatch", "roll")]


@pytest.mark.parametrize("task,name", TEST_OF_TEST)
@pytest.mark.parametrize("which", ["largest", "smallest"])
@pytest.mark.parametrize("point", [0, 1])
def test_jacobian_check_catches_one_wrong_entry(task, name, which, point):
    problem, data = jacobian_data(task)
    fd = data[point][name]
    mag = np.abs(fd.J)
    i, j = np.unravel_index(np.argmax(mag) if which == "largest" else np.argmin(mag),
                            fd.J.shape)
    wrong = fd.J.copy()
    wrong[i, j] += 1e-4 * max(abs(fd.J[i, j]), 1.0)
    bad = jacobian_errors(wrong, fd)
    assert bad[i, j] and bad.sum() == 1


def test_jacobian_check_catches_wrong_entry_at_a_kink():
    problem, data = jacobian_data("roll")
    fd = data[0]["roll"]
    for i, j in np.argwhere(kinks(fd)):
        wrong = fd.J.copy()
        wrong[i, j] += 1e-4 * max(abs(fd.J[i, j]), 1.0)
        assert jacobian_errors(wrong, fd)[i, j]


@pytest.mark.parametrize("task", TASKS)
def test_blocks_return_their_declared_size(task):
    problem = build(task)
    it = problem.iterate(design_points(problem)[1])
    got = {b.name: (len(fun(it)[0]), fun(it)[1].shape) for b, fun in
           zip(problem.blocks, problem._block_funs)}
    assert got == {b.name: (b.size, (b.size, problem.n)) for b in problem.blocks}


@pytest.mark.parametrize("task", TASKS)
def test_constraint_values_stack_the_blocks(task):
    # what SLSQP sees is the blocks of each kind, in order, unchanged
    problem = build(task)
    z = design_points(problem)[1]
    blocks = evaluate_all(problem, z)
    for kind in ("eq", "ineq"):
        v, J = problem.constraint_values(z, kind)
        names = [b.name for b in problem.blocks if b.kind == kind]
        assert len(v) == sum(b.size for b in problem.blocks if b.kind == kind)
        np.testing.assert_array_equal(v, np.concatenate([blocks[n][0] for n in names]))
        np.testing.assert_array_equal(J, np.concatenate([blocks[n][1] for n in names]))


# ------------------------------------------------------------------------------ structure

# blocks by phase sequence, in the order add_defaults adds them; then, without a flight,
# end_at_rest (if the task ends at rest) and end_angle (if it bounds the end angle); with
# the planner options that ask for them (a task's `planner:`), roll_onset after grasp[g1]
# and roll_min_rate after roll
BLOCKS_BY_PHASES = {
    "g": ["initial_state", "speed_limits", "grasp[g1]"],
    "rg": ["initial_state", "speed_limits", "roll", "roll_landing", "roll_completed",
           "grasp[g2]"],
    "gf": ["initial_state", "speed_limits", "grasp[g1]", "release_goal", "catch"],
    "grg": ["initial_state", "speed_limits", "grasp[g1]", "roll", "roll_landing",
            "roll_completed", "grasp[g2]"],
    "grf": ["initial_state", "speed_limits", "grasp[g1]", "roll", "release_goal", "catch"],
}
KINDS = {"initial_state": "eq", "speed_limits": "ineq", "grasp[g1]": "ineq",
         "grasp[g2]": "ineq", "roll": "ineq", "roll_landing": "ineq", "roll_completed": "eq",
         "release_goal": "eq",
         "catch": "ineq", "end_at_rest": "eq", "end_angle": "ineq", "roll_onset": "eq",
         "roll_min_rate": "ineq"}
PHASE_OF = {"grasp[g1]": "g1", "grasp[g2]": "g2", "roll": "roll", "roll_landing": "roll",
            "roll_completed": "roll", "roll_onset": "g1", "roll_min_rate": "roll",
            "release_goal": "flight", "catch": "flight"}


def expected_sizes(task, K, p):
    """Block sizes in terms of knots K and samples per phase p (catch: its p-dependent part
    only, p - 2 clearance rows; its constant part is checked by differences)."""
    n_obs = len(task.obstacles)
    # the roll's forces change fast: it has roll_rows_per_sample rows per sample interval
    p_roll = (p - 1) * PLANNER_DEFAULTS.get("roll_rows_per_sample", 1) + 1
    return {"initial_state": 2, "speed_limits": 2 * (K - 1),  # both signs, K - 1 velocity
            "grasp[g1]": (6 + n_obs) * p, "grasp[g2]": (6 + n_obs) * p,  # knots (hull)
            # the roll's psi bounds are left out at its first and last sample, and its
            # obstacle rows at its first where the task starts with it (the initial pose)
            "roll": (6 + n_obs) * p_roll - 4 - (n_obs if task.phases[0] == "r" else 0),
            "roll_completed": 1,
            # the landing edge's impulse inside the friction cone (2), and no tipping on
            # over the far vertex after its impact (1, where the impact can leave the
            # object turning that way: not a rectangle landing on its long face)
            "roll_landing": 2 + (task.phases in ("rg", "grg") and build(task).landing_can_tip_on()),
            "release_goal": 3,  # x, y, phi of the catch pose
            "end_at_rest": 2, "end_angle": 2, "catch": p - 2,
            # the lifting end's normal force at the onset; the rate after the first sample
            "roll_onset": 1, "roll_min_rate": p_roll - 1}


def test_an_end_angle_bound_holds_whether_or_not_the_task_ends_at_rest():
    """limits.theta_end bounds the end angle of a task that need not end at rest too (the
    re-check checks it either way)."""
    import dataclasses
    carry = LIB.tasks["carry"]
    assert carry.theta_end is not None
    free_end = dataclasses.replace(carry, end_at_rest=False)
    assert [b.name for b in build(free_end).blocks][-1] == "end_angle"
    assert "end_at_rest" not in [b.name for b in build(free_end).blocks]


def test_paper_tasks_have_their_phases_and_knots():
    got = {t: (LIB.tasks[t].phases, LIB.tasks[t].knots, LIB.tasks[t].mu_fixed)
           for t in ("snatch", "throw", "roll", "rolling_throw")}
    assert got == {"snatch": ("rg", 9, None), "throw": ("gf", 7, None),
                   "roll": ("grg", 9, 1.5), "rolling_throw": ("grf", 9, None)}
    assert LIB.tasks["roll"].objective == "impact_velocity"


@pytest.mark.parametrize("task", TASKS)
def test_blocks_per_phase_sequence(task):
    t = LIB.tasks[task]
    problem = build(t)
    expected = list(BLOCKS_BY_PHASES[t.phases])
    if problem.opts["roll_exact_onset"] and "grasp[g1]" in expected and "roll" in expected:
        expected.insert(expected.index("grasp[g1]") + 1, "roll_onset")
    if problem.opts["roll_min_rate"] > 0 and "roll" in expected:
        expected.insert(expected.index("roll") + 1, "roll_min_rate")
    if not problem.has_flight and t.end_at_rest:
        expected.append("end_at_rest")
    if not problem.has_flight and t.theta_end is not None:
        expected.append("end_angle")
    assert [b.name for b in problem.blocks] == expected
    for b in problem.blocks:
        assert b.kind == KINDS[b.name], b
        assert b.phase == PHASE_OF.get(b.name, ""), b
        assert b.scale, b  # every block says what one unit of its values means


@pytest.mark.parametrize("task", TASKS)
def test_design_vector_and_bounds(task):
    t = LIB.tasks[task]
    problem = build(t)
    keys = {"g": ["g1"], "rg": ["roll", "g2"], "gf": ["g1", "flight"],
            "grg": ["g1", "roll", "g2"], "grf": ["g1", "roll", "flight"]}[t.phases]
    assert problem.phase_keys == keys
    assert problem.n == t.knots + len(keys) + (t.mu_fixed is None)
    bounds = problem.bounds()
    assert len(bounds) == problem.n
    assert all(lo <= hi for lo, hi in bounds)
    knots, dur, mu = problem.unpack(np.arange(problem.n, dtype=float))
    assert list(knots) == list(range(t.knots))
    assert list(dur) == keys
    assert mu == (problem.n - 1 if t.mu_fixed is None else t.mu_fixed)


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("dK,dp", [(0, 0), (2, 0), (0, 7), (3, 11)])
def test_block_sizes_follow_knots_and_samples(task, dK, dp):
    t0 = LIB.tasks[task]
    t = apply_overrides(t0, {"knots": t0.knots + dK, "samples": t0.samples + dp})
    sizes = {b.name: b.size for b in build(t).blocks}
    base = {b.name: b.size for b in build(t0).blocks}
    want = expected_sizes(t, t.knots, t.samples)
    for name, size in sizes.items():
        if name == "catch":
            # the touchdown rows do not depend on K or p; the clearance rows are p - 2
            assert size - want["catch"] == base["catch"] - (t0.samples - 2)
            assert size - want["catch"] > 0
        else:
            assert size == want[name], name


# ---------------------------------------------------------------------- plans and verify

@pytest.fixture(scope="module")
def carry_plan():
    p = plan(LIB, "carry", n_random=0)
    assert p.success, p.message
    return p


@pytest.fixture(scope="module")
def throw_plan():
    p = plan(LIB, "throw", n_random=0)
    assert p.success, p.message
    return p


@pytest.fixture(params=["carry", "throw"])
def solved(request, carry_plan, throw_plan):
    return {"carry": carry_plan, "throw": throw_plan}[request.param]


def violated(result):
    return [v["constraint"] for v in result["violations"]]


def test_solved_plan_passes_verify(solved):
    result = verify_plan(LIB, solved)
    assert result["feasible"], result["violations"]
    assert result["violations"] == []
    assert result["density"] >= 4
    assert solved.check["feasible"]
    assert solved.solver["feasible_starts"] >= 1


def test_solved_plan_fields(solved):
    task = LIB.tasks[solved.task]
    problem = build(task)
    assert len(solved.knots) == task.knots
    assert list(solved.durations) == problem.phase_keys
    lo, hi = np.array(problem.bounds()).T
    z = np.array(list(solved.knots) + list(solved.durations.values())
                 + ([solved.mu] if problem.mu_free else []))
    assert np.all(z >= lo - 1e-9) and np.all(z <= hi + 1e-9)
    names = [ph["name"] for ph in solved.phases]
    assert names == problem.phase_keys + ["hold"]
    for a, b in zip(solved.phases, solved.phases[1:]):
        assert a["end"] == pytest.approx(b["start"])
    assert solved.arm.t[0] == 0.0
    assert solved.arm.theta[0] == pytest.approx(task.initial_theta, abs=1e-9)
    assert set(solved.arm.phase) == set(names)


def _tamper_theta(p, phase, delta=0.01):
    q = copy.deepcopy(p)
    idx = np.nonzero(np.array(q.arm.phase) == phase)[0]
    sel = idx[len(idx) // 3: 2 * len(idx) // 3]
    assert len(sel) > 10
    q.arm.theta[sel] += delta
    return q


def test_altered_arm_trajectory_is_rejected(solved):
    result = verify_plan(LIB, _tamper_theta(solved, "g1"))
    assert not result["feasible"]
    assert "trajectory_matches_solution" in violated(result)
    entry = result["violations"][violated(result).index("trajectory_matches_solution")]
    assert entry["violation"] == pytest.approx(0.01, rel=1e-6)


@pytest.mark.parametrize("k", [0, 3, -1])
def test_altered_knot_is_rejected(solved, k):
    q = copy.deepcopy(solved)
    q.knots[k] += 0.01
    result = verify_plan(LIB, q)
    assert not result["feasible"]
    assert "trajectory_matches_solution" in violated(result)


def test_lowered_mu_is_rejected_by_a_cone(solved):
    # min-mu plans sit on a friction cone: 10% less mu breaks one (the trajectory still
    # matches its solution, so the dense re-check itself must find it)
    q = copy.deepcopy(solved)
    q.mu *= 0.9
    result = verify_plan(LIB, q)
    assert not result["feasible"]
    assert "trajectory_matches_solution" not in violated(result)
    assert any("cone" in name or "friction" in name for name in violated(result)), \
        violated(result)


def test_longer_flight_misses_the_catch(throw_plan):
    q = copy.deepcopy(throw_plan)
    q.durations["flight"] += 0.05  # the contact trajectory is unchanged
    result = verify_plan(LIB, q)
    assert not result["feasible"]
    assert any(name.startswith("release_goal.") for name in violated(result)), \
        violated(result)


def test_end_angle_moved_is_rejected_by_recheck(carry_plan):
    # a consistent tamper (solution and trajectory agree): move the last three knots, so
    # the arm still ends at rest, but at 0.31 rad instead of the goal's 0.3 rad
    problem = build("carry")
    z = np.array(list(carry_plan.knots) + list(carry_plan.durations.values())
                 + [carry_plan.mu])
    assert recheck(problem, z)["feasible"]
    z[problem.K - 3: problem.K] += 0.01
    result = recheck(problem, z)
    assert not result["feasible"]
    assert violated(result) == ["end_angle"]
    assert result["violations"][0]["violation"] == pytest.approx(0.01, rel=1e-6)


@pytest.mark.parametrize("task", ["carry", "throw", "rolling_throw"])
def test_recheck_names_what_a_nan_design_vector_violates(task):
    # NaN compares false both ways: max(nan, 0) kept NaN, which is no violation above the
    # tolerance, so such a point was infeasible with an empty list of violations
    problem = build(task)
    z = np.array(design_points(problem)[0], dtype=float)
    z[1] = np.nan
    with np.errstate(all="ignore"):
        result = recheck(problem, z)
    assert not result["feasible"] and result["violations"]
    assert "initial_state.theta" in violated(result)
    assert all(v["violation"] > v["tolerance"] for v in result["violations"])
    assert result["worst"][0]["violation"] == float("inf")


@pytest.mark.parametrize("phase", ["flight", "hold"])
def test_altered_flight_or_hold_trajectory_is_rejected(throw_plan, phase):
    # after the contact phases the arm follows the catch (bang-bang) and then rests: those
    # samples are part of what the executor streams, so they are checked too
    result = verify_plan(LIB, _tamper_theta(throw_plan, phase))
    assert not result["feasible"]
    assert "trajectory_matches_solution" in violated(result)


@pytest.mark.parametrize("field,delta", [("effort", 0.5), ("ddtheta", 0.5)])
def test_altered_effort_or_acceleration_is_rejected(carry_plan, field, delta):
    # the feed-forward torque (N m) is what the executor streams; ddtheta (rad/s^2) with it
    q = copy.deepcopy(carry_plan)
    getattr(q.arm, field)[100:200] += delta
    result = verify_plan(LIB, q)
    assert not result["feasible"]
    assert "trajectory_matches_solution" in violated(result)


def test_unsuccessful_plan_does_not_verify():
    failed = Plan(task="carry", success=False, message="no plan")
    assert not verify_plan(LIB, failed)["feasible"]


# ----------------------------------------------------------------------------- bad input

CARRY = LIB.tasks["carry"]

BAD_REQUESTS = [
    # (what, call, exception, message pattern)
    ("unknown task", lambda: plan(LIB, "no_such_task"), KeyError,
     r"unknown task 'no_such_task'; known: .*carry.*throw"),
    ("unknown override field", lambda: apply_overrides(CARRY, {"bogus": 1}), ValueError,
     r"override 'bogus': unknown field 'bogus' of Task; known: .*knots"),
    ("unknown nested override", lambda: apply_overrides(CARRY, {"contact.bogus": 1}),
     ValueError, r"unknown field 'bogus' of Contact"),
    ("override of a plain value's field", lambda: apply_overrides(CARRY, {"knots.x": 1}),
     ValueError, r"override 'knots.x'"),
    ("override not a number", lambda: apply_overrides(CARRY, {"knots": "seven"}), ValueError,
     r"override 'knots': expected a finite number"),
    ("override not finite", lambda: apply_overrides(CARRY, {"initial_theta": float("nan")}),
     ValueError, r"expected a finite number"),
    ("knots < 4", lambda: plan(LIB, "carry", {"knots": 3}, n_random=0), ValueError,
     r"n_knots must be an integer >= 4"),
    ("knots not an integer", lambda: plan(LIB, "carry", {"knots": 6.5}, n_random=0),
     ValueError, r"n_knots must be an integer"),
    ("zero duration", lambda: plan(LIB, "carry", {"durations": (("g1", (0.0, 0.0)),)},
                                   n_random=0),
     ValueError, r"duration bounds of phase g1 must satisfy 0 < min <= max"),
    ("inverted durations", lambda: plan(LIB, "carry", {"durations": (("g1", (1.0, 0.5)),)},
                                        n_random=0),
     ValueError, r"duration bounds of phase g1"),
    ("samples < 2", lambda: plan(LIB, "carry", {"samples": 1}, n_random=0), ValueError,
     r"samples must be an integer >= 2"),
    ("unsupported phases", lambda: plan(LIB, "carry", {"phases": "gg"}, n_random=0),
     ValueError, r"phase sequence 'gg' is not supported"),
    ("unknown planner option", lambda: plan(LIB, "carry", n_random=0,
                                            options={"max_iter": 10}),
     ValueError, r"unknown planner option 'max_iter'; known: .*maxiter"),
    ("unknown option, problem", lambda: check_options({"bogus": 1}), ValueError,
     r"unknown planner option 'bogus'"),
    ("unknown SLSQP backend", lambda: plan(LIB, "carry", n_random=0,
                                           options={"slsqp": "fortran"}),
     ValueError, r"planner option slsqp must be one of scipy, numba, minimize; got 'fortran'"),
    ("overrides on a sequence", lambda: plan(LIB, "demo", {"knots": 7}), ValueError,
     r"'demo' is a sequence"),
    ("sparse re-check", lambda: recheck(build("carry"), design_points(build("carry"))[0],
                                        density=2),
     ValueError, r"density must be >= 4"),
    ("initial pose in an obstacle", lambda: build(raised_table(1e-3)), ValueError,
     r"snatch.*initial pose sinks 1\.000 mm into obstacle 'table'"),
]


def raised_table(dy):
    """The snatch with its table dy higher (the block's start pose then inside it)."""
    t = LIB.tasks["snatch"]
    return dataclasses.replace(t, obstacles=tuple(
        dataclasses.replace(o, start=(o.start[0], o.start[1] + dy),
                            end=(o.end[0], o.end[1] + dy)) for o in t.obstacles))


@pytest.mark.parametrize("what,call,exc,pattern", BAD_REQUESTS,
                         ids=[b[0] for b in BAD_REQUESTS])
def test_bad_request_raises(what, call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()


def test_fixed_duration_plans():
    # 0 < min <= max is accepted by the problem, so min == max must plan (or fail cleanly)
    p = plan(LIB, "carry", {"durations": (("g1", (1.0, 1.0)),)}, n_random=0)
    assert isinstance(p, Plan)
    if p.success:
        assert p.durations["g1"] == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("task,start", [("carry", 3), ("roll", 0)])
def test_restoration_stops_at_the_feasible_set(task, start):
    # planner option restore_tol: the least squares stops at the first accepted iterate
    # within the tolerance, short of its own convergence, and a start already within it
    # is taken as it is
    problem = build(task)
    z0 = initial_guesses(problem)[start][1]
    z_full, n_full = restore_feasibility(problem, z0)
    z_tol, n_tol = restore_feasibility(problem, z0, tol=1e-6)
    assert nlp_violation(problem, z_full) <= 1e-6
    assert 0 < nlp_violation(problem, z_tol) <= 1e-6
    assert 0 < n_tol < n_full
    z_again, n_again = restore_feasibility(problem, z_tol, tol=1e-6)
    assert n_again == 0 and np.array_equal(z_again, z_tol)


def test_plan_with_restoration_stopped_at_the_feasible_set():
    default = plan(LIB, "carry", n_random=1)
    stopped = plan(LIB, "carry", n_random=1, options={"restore_tol": 1e-6})
    assert default.success and stopped.success
    assert stopped.check["feasible"] and verify_plan(LIB, stopped)["feasible"]
    assert stopped.solver["evaluations"] < default.solver["evaluations"]
    assert stopped.mu <= default.mu * 1.001


@pytest.mark.parametrize("task", TASKS)
def test_starts_are_within_bounds_and_distinct(task):
    problem = build(task)
    lo, hi = np.array(problem.bounds(), dtype=float).T
    starts = initial_guesses(problem)
    for _, z in starts:
        assert np.all(lo <= z) and np.all(z <= hi)
    for i, (_, z) in enumerate(starts):
        assert not any(np.array_equal(z, other) for _, other in starts[:i])


def test_a_start_that_clips_onto_an_earlier_one_is_dropped():
    # the snatch's second and fourth random walks both fall below the table's joint limit
    # and clip to the same knots: one start of 7 goes (with all three shaped guesses; the
    # snatch's config keeps one)
    task = LIB.tasks["snatch"]
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task, {"guesses": None})
    starts = initial_guesses(problem)
    assert [kind for kind, _ in starts] == ["shaped"] * 3 + ["random"] * 3
    assert len(initial_guesses(problem, n_random=0)) == 3


def _solve(task, start, **options):
    problem = ManipulationProblem(LIB.arm, LIB.objects[LIB.tasks[task].object],
                                  LIB.tasks[task], options).add_defaults()
    return problem, solve_start(problem, initial_guesses(problem)[start][1])


def test_a_stalled_feasible_run_ends_with_its_best_point():
    # the roll's random start 6 reaches the feasible set at iteration 28 and then wanders:
    # without the stall rule it runs both rounds to maxiter (300 iterations).  With the
    # default window (the roll's config sets 10, which ends this start at iteration 10)
    n = PLANNER_DEFAULTS["stall_iterations"]
    problem, run = _solve("roll", 6, stall_iterations=n)
    assert run["status"] == 10 and run["message"].startswith("Stalled: the best feasible")
    assert n < run["iterations"] < PLANNER_DEFAULTS["maxiter"]
    assert run["nlp_violation"] <= 1e-6
    _, full = _solve("roll", 6, stall_iterations=10**6)
    assert full["status"] == 9 and full["iterations"] == 2 * PLANNER_DEFAULTS["maxiter"]
    # what the extra 240 iterations gained is below the feasible set's own tolerance in
    # the objective (squared impact speed): 3e-4 of 0.31
    assert full["objective"] <= run["objective"] <= full["objective"] * (1 + 1e-3)


def test_a_stalled_infeasible_run_goes_on_to_the_next_round():
    # the rolling throw's relaxed stage from its guess pump: SLSQP's first round makes no
    # headway on the violation; the stall ends it, the restoration and a second round follow
    # (the rule's default fall of 1 %, not the task's own 30 %, under which the round runs
    # on into another end)
    task = rolling_throw_30()
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task,
                                  {"catch_impact": False, "stall_violation": 0.01}
                                  ).add_defaults()
    z0 = guess(task, "pump")
    run = solve_start(problem, z0, rounds=1)
    assert run["status"] == 10 and "least constraint violation" in run["message"]
    assert run["iterations"] == problem.opts["stall_iterations"] == 20  # the task's window
    both = solve_start(problem, z0)
    assert both["iterations"] > run["iterations"]


def test_a_feasible_run_may_stall_sooner_than_an_infeasible_one():
    # feasible_stall_iterations sets the first rule's window alone.  The snatch's winning
    # run has its best point by iteration 12: its config's window of 15 ends the run 15
    # iterations after it, where the general window of 30 ran on for 30, with the same
    # point kept (the plan the same to the last bit)
    task = LIB.tasks["snatch"]
    assert dict(task.planner)["feasible_stall_iterations"] == 15
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task).add_defaults()
    z0 = guess(task, "sweep_long")
    short = solve_start(problem, z0)
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task,
                                  {"feasible_stall_iterations": 0}).add_defaults()
    long = solve_start(problem, z0)  # 0: the window of stall_iterations, 30
    for run, n in ((short, 15), (long, 30)):
        assert run["status"] == 10
        assert run["message"].endswith(f"(relative) in {n} iterations")
    assert long["iterations"] - short["iterations"] == 30 - 15
    assert np.array_equal(short["z"], long["z"])
    # the second rule keeps stall_iterations: the rolling throw's relaxed stage from pump
    # (no feasible iterate) stalls after 20 however short the feasible window (at the
    # rule's default fall of 1 %, as in the test above)
    rt = rolling_throw_30()
    relaxed = ManipulationProblem(LIB.arm, LIB.objects[rt.object], rt,
                                  {"catch_impact": False, "feasible_stall_iterations": 1,
                                   "stall_violation": 0.01}).add_defaults()
    run = solve_start(relaxed, guess(rt, "pump"), rounds=1)
    assert "least constraint violation" in run["message"] and run["iterations"] == 20


def test_no_feasible_start_brings_retry_batches_of_random_starts():
    # the throw's catch 1.2 m from the palm it leaves: no start is feasible, so the planner
    # draws retry_batches more batches of n_random random starts (the same seeded stream
    # continued), numbered on from the first batch, before it gives up (here without the
    # batches' jittered copies of the shaped guesses, retry_jitter 0: the next test)
    shown = []
    p = plan(LIB, "throw", {"goal.surface": "top", "goal.s": 0.05}, n_random=2, cache=False,
             progress=lambda run: shown.append((run["start"], run["kind"])),
             options={"retry_batches": 2, "retry_jitter": 0.0})
    first = initial_guesses(build("throw"), n_random=2)
    assert not p.success and p.solver["batches"] == 3
    assert p.solver["starts"] == len(first) + 4
    assert shown == [(i, "shaped" if i < len(first) - 2 else "random")
                     for i in range(len(first) + 4)]
    assert [r["start"] for r in p.solver["runs"]] == list(range(len(first) + 4))
    again = plan(LIB, "throw", {"goal.surface": "top", "goal.s": 0.05}, n_random=2,
                 cache=False, options={"retry_batches": 0})
    assert again.solver["batches"] == 1 and again.solver["starts"] == len(first)
    # a feasible first batch draws no more
    assert plan(LIB, "carry", n_random=1).solver["batches"] == 1


def test_a_retry_batch_also_starts_near_each_shaped_guess():
    # planner option retry_jitter: after its random starts a retry batch holds a copy of
    # each shaped guess, every entry scaled by (1 + retry_jitter N(0, 1)) and seeded by the
    # batch and the guess: near the guess, not on it, and the same in every plan
    from dynmanip_core.planner import jittered
    task = apply_overrides(LIB.tasks["throw"], {"goal.surface": "top", "goal.s": 0.05})
    opts = {"retry_batches": 1, "random_starts": 1, "guesses": ["swing", "windback"]}

    def kinds(**more):
        p = plan_task(LIB, task, options={**opts, **more})
        assert not p.success
        return [r["kind"] for r in p.solver["runs"]]
    assert kinds() == ["shaped"] * 2 + ["random"] * 2 + ["jittered"] * 2
    assert kinds(retry_jitter=0.0) == ["shaped"] * 2 + ["random"] * 2
    assert kinds(random_starts=0) == ["shaped"] * 2 + ["jittered"] * 2
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task, opts)
    shaped = [z for kind, z in initial_guesses(problem, n_random=1) if kind == "shaped"]
    copies = jittered(problem, shaped, 1e-3, 1)
    for (kind, z), z0 in zip(copies, shaped):
        moved = z0 != 0  # a zero entry stays zero
        rel = np.abs(z[moved] - z0[moved]) / np.abs(z0[moved])
        assert kind == "jittered" and 0 < rel.max() < 6e-3
    assert all(np.array_equal(a, b) for (_, a), (_, b) in
               zip(copies, jittered(problem, shaped, 1e-3, 1)))
    assert not np.array_equal(jittered(problem, shaped, 1e-3, 2)[0][1], copies[0][1])


def test_a_tasks_random_starts_option_sets_its_random_starts_and_n_random_overrides_it():
    # without n_random each task runs its own planner option random_starts (its config's,
    # or the request's options over it); an explicit n_random replaces it for every task
    def kinds(**kw):
        return [r["kind"] for r in plan(LIB, "carry", cache=False, **kw).solver["runs"]]
    shaped = ["shaped"] * len(initial_guesses(build("carry"), n_random=0))
    assert kinds() == shaped + ["random"] * PLANNER_DEFAULTS["random_starts"]
    assert kinds(options={"random_starts": 1}) == shaped + ["random"]
    assert kinds(options={"random_starts": 0}) == shaped
    assert kinds(n_random=2, options={"random_starts": 0}) == shaped + ["random"] * 2
    assert kinds(n_random=0, options={"random_starts": 3}) == shaped
    task = dataclasses.replace(LIB.tasks["carry"], planner=(("random_starts", 2),))
    assert [r["kind"] for r in plan_task(LIB, task).solver["runs"]] == shaped + ["random"] * 2


def test_the_guesses_option_keeps_the_named_shaped_guesses_and_the_random_starts():
    # the named guesses in their kind's order (SHAPED_GUESSES), each the start it is among
    # all of them; the random starts follow, the same seeded draws
    from dynmanip_core.problem import SHAPED_GUESSES
    task = LIB.tasks["roll"]
    assert SHAPED_GUESSES["roll"] == ("windup", "lift", "wave", "ramp")

    def starts(names):
        problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task,
                                      {"guesses": names})
        return initial_guesses(problem, n_random=2)
    every = starts(None)
    assert [k for k, _ in every] == ["shaped"] * 4 + ["random"] * 2
    some = starts(["ramp", "lift"])
    assert [k for k, _ in some] == ["shaped"] * 2 + ["random"] * 2
    for (_, z), (_, want) in zip(some, [every[1], every[3], every[4], every[5]]):
        assert np.array_equal(z, want)
    assert np.array_equal(guess(task, "wave"), every[2][1])


def test_a_guess_of_another_kind_is_refused_by_the_problem():
    # a request's options over the task's own (the CLI's --option, a ROS request): the
    # names are checked against the task's phases where the NLP is set up
    from dynmanip_core.planner import check_task_setup
    with pytest.raises(ValueError, match=r"task 'rolling_throw': planner option guesses: "
                                         r"'windup' is not a shaped guess of a task with "
                                         r"phases 'grf'; its guesses: swing, pump, arc, "
                                         r"windback"):
        check_task_setup(LIB, LIB.tasks["rolling_throw"], {"guesses": ["windup"]})
    with pytest.raises(ValueError, match=r"planner option guesses: expected a non-empty list"):
        check_task_setup(LIB, LIB.tasks["carry"], {"guesses": "arc"})


def test_the_shipped_guesses_and_a_plan_the_same_from_one_guess_as_from_all():
    # the tasks whose other guesses never won (docs/design-notes.md, "Random starts per
    # task") start from one; a start's run does not depend on the others, so the snatch
    # plans to the last bit as it does from all three of its guesses
    shipped = {name: dict(t.planner).get("guesses") for name, t in LIB.tasks.items()}
    assert {k: v for k, v in shipped.items() if v is not None} == {
        "snatch": ("sweep_long",), "rolling_throw": ("windback",),
        "demo_roll": ("windup",), "demo_rolling_throw": ("windback",),
        "demo_throw": ("swing",)}
    one = plan(LIB, "snatch", cache=False)
    every = plan(LIB, "snatch", cache=False, options={"guesses": None})
    assert one.success and every.success
    assert (one.solver["starts"], every.solver["starts"]) == (2, 4)
    assert one.solver["best_start"] == 0 and every.solver["best_start"] == 2
    assert one.mu == every.mu and np.array_equal(one.arm.theta, every.arm.theta)


def test_retry_batches_draw_the_tasks_own_random_starts():
    # with n_random not given, a retry batch is random_starts random starts, as the first
    p = plan(LIB, "throw", {"goal.surface": "top", "goal.s": 0.05}, cache=False,
             options={"retry_batches": 1, "random_starts": 1, "retry_jitter": 0.0})
    first = initial_guesses(build("throw"), n_random=1)
    assert not p.success and p.solver["batches"] == 2
    assert [r["kind"] for r in p.solver["runs"]][len(first) - 1:] == ["random"] * 2


def test_a_first_stage_stuck_at_mu_max_ends_its_start():
    # the rolling throw's guess swing: its relaxed stage (no touchdown rows) ends
    # infeasible with mu at mu_max 3.0, so the whole problem is not tried from there
    from dynmanip_core.planner import make_problems, run_start
    task = rolling_throw_30()
    problem, relaxed = make_problems(LIB.arm, LIB.objects[task.object], task, None)
    z0 = guess(task, "swing")
    run = run_start(problem, relaxed, 0, "shaped", z0)
    assert run["status"] == 11 and "at mu_max 3" in run["message"]
    assert run["mu"] == pytest.approx(task.mu_max) and not run["feasible"]
    assert run["nlp_violation"] > 1e-6
    stage = solve_start(relaxed, z0, rounds=1)  # its first round left it at mu_max
    assert run["iterations"] == stage["iterations"]
    assert np.array_equal(run["z"], stage["z"])


def _recorded_restorations(monkeypatch):
    """planner.restore_feasibility wrapped: the list of its calls so far, each (problem,
    max_nfev, evaluations used)."""
    from dynmanip_core import planner
    calls, original = [], planner.restore_feasibility

    def recorded(problem, z0, max_nfev=60, **kw):
        z, nfev = original(problem, z0, max_nfev=max_nfev, **kw)
        calls.append((problem, max_nfev, nfev))
        return z, nfev
    monkeypatch.setattr(planner, "restore_feasibility", recorded)
    return calls


def test_restore_first_false_skips_the_first_rounds_restoration_alone(monkeypatch):
    problem = build("throw")
    z0 = initial_guesses(problem)[0][1]
    assert nlp_violation(problem, z0) > 1e-3  # a start SLSQP cannot finish in 1 iteration
    calls = _recorded_restorations(monkeypatch)
    solve_start(problem, z0, rounds=1)
    assert len(calls) == 1
    calls.clear()
    run = solve_start(problem, z0, rounds=1, restore_first=False)
    assert calls == [] and run["iterations"] >= 1
    # a later round still restores, from where the first round's SLSQP ended
    run = solve_start(problem, z0, rounds=2, maxiter=1, restore_first=False)
    assert [c[0] for c in calls] == [problem] and run["iterations"] == 2
    calls.clear()
    solve_start(problem, z0, rounds=2, maxiter=1, restore=False)
    assert calls == []


@pytest.mark.parametrize("restore", [True, False])
def test_touchdown_restore_decides_whether_a_catchs_second_stage_restores(monkeypatch,
                                                                           restore):
    """The throw's first start: its first stage ends feasible, and its second stage (the
    whole problem) begins with a restoration only with planner option touchdown_restore."""
    from dynmanip_core.planner import make_problems, run_start
    task = LIB.tasks["throw"]
    problem, relaxed = make_problems(LIB.arm, LIB.objects[task.object], task,
                                     {"touchdown_restore": restore})
    z0 = initial_guesses(problem)[0][1]
    calls = _recorded_restorations(monkeypatch)
    run = run_start(problem, relaxed, 0, "shaped", z0)
    assert run["feasible"]
    restored = [c[0] for c in calls]
    assert restored[0] is relaxed and relaxed in restored
    assert (problem in restored) == restore


def test_the_throw_starts_its_second_stage_without_a_restoration():
    # its config (docs/design-notes.md "Robust SQP"); the other catches keep the default
    assert dict(LIB.tasks["throw"].planner) == {"touchdown_restore": False}
    assert PLANNER_DEFAULTS["touchdown_restore"] is True
    for t in ("rolling_throw", "demo_throw", "demo_rolling_throw"):
        assert "touchdown_restore" not in dict(LIB.tasks[t].planner), t


UNREACHABLE = [
    # (task, overrides, a constraint the failure message must name)
    # the catch at the far (-x) end of the top face, 1.2 m from the palm it leaves
    ("throw", {"goal.surface": "top", "goal.s": 0.05}, "release_goal"),
]


def test_an_end_angle_beyond_the_joint_limits_is_refused_before_planning():
    with pytest.raises(ValueError, match=r"override 'theta_end': .*3\.5"):
        plan(LIB, "carry", {"theta_end": (3.5, 3.5)}, n_random=0)


@pytest.mark.parametrize("task,overrides,constraint", UNREACHABLE,
                         ids=[u[0] for u in UNREACHABLE])
def test_unreachable_goal_is_an_unsuccessful_plan(task, overrides, constraint):
    p = plan(LIB, task, overrides, n_random=0)
    assert isinstance(p, Plan)
    assert not p.success
    assert p.arm is None and p.object is None
    assert re.match(r"no feasible plan in \d+ starts; closest start \d+: \S+ violated by ",
                    p.message)
    assert not p.check["feasible"]
    # the message names the first few violations; the check has them all
    names = violated(p.check)
    assert names[0] in p.message
    assert any(n.startswith(constraint) for n in names), names
    assert all(v["violation"] > v["tolerance"] for v in p.check["violations"])
    assert p.solver["starts"] >= 1 and p.solver["feasible_starts"] == 0


# ---------------------------------------------------------------------------- plan files

def test_plan_file_round_trip(carry_plan, tmp_path):
    path = carry_plan.save(tmp_path / "sub" / "carry.plan.json")
    loaded = Plan.load(path)
    assert json.loads(path.read_text())["schema"] == SCHEMA
    assert plain(loaded.to_dict()) == plain(carry_plan.to_dict())
    np.testing.assert_array_equal(loaded.arm.theta, carry_plan.arm.theta)
    np.testing.assert_array_equal(loaded.object.phi, carry_plan.object.phi)
    assert loaded.arm.phase == carry_plan.arm.phase
    assert verify_plan(LIB, loaded)["feasible"]


def test_plan_file_keys(carry_plan):
    d = carry_plan.to_dict()
    assert list(d) == ["schema", "task", "success", "message", "spec", "solution", "phases",
                       "solver", "check", "goal", "parts", "arm_trajectory",
                       "object_trajectory"]
    assert set(d["solution"]) == {"knots", "durations", "mu"}
    assert set(d["arm_trajectory"]) == {"t", "theta", "dtheta", "ddtheta", "effort", "phase"}
    assert set(d["object_trajectory"]) == {"t", "x", "y", "phi", "dx", "dy", "dphi", "mode"}


@pytest.mark.parametrize("content,pattern", [
    ({"task": "carry"}, r"not a dynmanip plan file: schema None, expected 'dynmanip\.plan/1'"),
    ({"schema": "dynmanip.plan/0", "task": "carry"}, r"schema 'dynmanip\.plan/0'"),
    ("not json {", r"not valid JSON"),
])
def test_loading_a_non_plan_file_raises(tmp_path, content, pattern):
    path = tmp_path / "other.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(ValueError, match=pattern):
        Plan.load(path)


def test_failed_plan_file_round_trip(tmp_path):
    # its NaN mu is written as null and must come back as NaN
    failed = Plan(task="carry", success=False, message="no feasible plan")
    loaded = Plan.load(failed.save(tmp_path / "failed.json"))
    assert plain(loaded.to_dict()) == plain(failed.to_dict())


# ---------------------------------------------------------------------- dynmanip plan CLI

def test_cli_plan_writes_plan_and_figure(tmp_path, capsys, monkeypatch):
    from dynmanip_core import planner
    from dynmanip_ros.cli import main
    # a fresh process has no memoised plans (planner._CACHE, if any): nor does this test
    monkeypatch.setattr(planner, "_CACHE", {}, raising=False)
    out, png = tmp_path / "carry.json", tmp_path / "carry.png"
    assert main(["plan", "carry", "-o", str(out), "--plot", str(png), "--workers", "2"]) == 0
    text = capsys.readouterr().out
    saved = Plan.load(out)
    assert saved.success and saved.task == "carry"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = text.splitlines()
    # the kernels load before the first start, on a line of their own, so that the starts'
    # and the plan's times are the solving alone
    assert re.fullmatch(r"loaded the planner's compiled kernels in \d+\.\d\d s", lines[0])
    assert lines[1] == "planning carry ..."
    starts = [ln for ln in lines if re.match(r"\s+start\s+\d+ \(\w+\)\s+iterations", ln)]
    assert len(starts) == saved.solver["starts"] >= 2
    for ln in starts:
        assert re.search(r"mu \d+\.\d{4}\s+feasible (yes|no)\s+\d+\.\d+ s$", ln), ln
    summary = [ln for ln in lines if ln.startswith("carry: feasible plan, mu ")]
    assert len(summary) == 1
    assert f"{saved.solver['iterations']} iterations" in summary[0]
    assert " s (2 workers); re-check worst " in summary[0]
    assert f"wrote {out}" in lines and f"wrote {png}" in lines


@pytest.mark.parametrize("args,pattern", [
    (["--set", "knots"], r"--set 'knots': expected KEY=VALUE"),
    (["--set", "knots=[7"], r"is not a number or JSON value"),
    (["--set", "bogus=1"], r"unknown field 'bogus'"),
    (["--set", "knots=3"], r"n_knots must be an integer >= 4"),
    (["--workers", "0"], r"--workers must be >= 1, got 0"),
    (["--starts", "-1"], r"--starts must be >= 0"),
    (["--option", "slsqp"], r"--option 'slsqp': expected NAME=VALUE"),
    (["--option", "slsqp=fortran"], r"--option: slsqp: unknown SLSQP backend 'fortran'"),
    (["--option", "restore_rounds=two"], r"--option: restore_rounds: expected an integer"),
    (["--option", "max_iter=10"], r"--option: max_iter: unknown key 'max_iter'"),
])
def test_cli_plan_bad_set_exits_2(tmp_path, capsys, args, pattern):
    from dynmanip_ros.cli import main
    out = tmp_path / "x.json"
    assert main(["plan", "carry", "-o", str(out)] + args) == 2
    err = capsys.readouterr().err
    assert err.startswith("dynmanip plan: error: ")
    assert re.search(pattern, err), err
    assert not out.exists()


def test_cli_plan_option_reaches_the_planner(tmp_path, monkeypatch):
    # --option NAME=VALUE: planner options over the task's own, to plan() as options
    from dynmanip_core import planner
    from dynmanip_ros.cli import main
    seen = {}
    real = planner.plan

    def recording(*a, **k):
        seen.update(k)
        return real(*a, **k)
    monkeypatch.setattr(planner, "plan", recording)
    out = tmp_path / "carry.json"
    assert main(["plan", "carry", "-o", str(out), "--workers", "1", "--option", "slsqp=numba",
                 "--option", "stall_iterations=25"]) == 0
    assert seen["options"] == {"slsqp": "numba", "stall_iterations": 25}
    assert Plan.load(out).success


def test_cli_plan_unknown_task_exits_2(tmp_path, capsys):
    from dynmanip_ros.cli import main
    assert main(["plan", "no_such_task", "-o", str(tmp_path / "x.json")]) == 2
    assert "unknown task 'no_such_task'" in capsys.readouterr().err


def test_cli_summary_names_a_sequences_worst_checked_step():
    from types import SimpleNamespace
    from dynmanip_core.cli_plan import worst_checked
    entry = lambda name, v: {"constraint": name, "violation": v, "unit": "angle",  # noqa
                             "tolerance": 0.002}
    seq = SimpleNamespace(
        parts=["snatch", "carry(-0.700)", "demo_throw"],
        solver={"primitives": [{"task": "snatch"}, {"task": "demo_throw"}]},
        check={"feasible": True, "parts": [{"worst": [entry("roll_completed", 1e-4)]},
                                           {"worst": [entry("release_goal.phi", 1.5e-3)]}]})
    assert worst_checked(seq) == entry("demo_throw:release_goal.phi", 1.5e-3)
    single = SimpleNamespace(parts=[], check={"worst": [entry("initial_state.theta", 0.0)]})
    assert worst_checked(single) == entry("initial_state.theta", 0.0)
    assert worst_checked(SimpleNamespace(parts=[], check={"worst": []})) == {}


def test_restore_rounds_and_max_nfev_come_from_the_planner_options(monkeypatch):
    # a start that never becomes feasible (the rolling throw's relaxed stage from its
    # guess pump)
    # runs restore_rounds rounds, each restoration capped at restore_max_nfev evaluations;
    # solve_start's own rounds argument overrides the option
    calls = _recorded_restorations(monkeypatch)
    task = LIB.tasks["rolling_throw"]
    for rounds, nfev in ((3, 7), (1, 25)):
        problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task,
                                      {"catch_impact": False, "restore_rounds": rounds,
                                       "restore_max_nfev": nfev}).add_defaults()
        calls.clear()
        run = solve_start(problem, guess(task, "pump"))
        assert run["nlp_violation"] > 1e-6
        assert len(calls) == rounds
        assert all(cap == nfev and used <= nfev for _, cap, used in calls)
        assert any(used == nfev for _, _, used in calls)  # the cap is what stopped it
    calls.clear()
    solve_start(problem, guess(task, "pump"), rounds=2)
    assert len(calls) == 2


def test_a_stalled_restoration_ends_early():
    # the rolling throw's relaxed stage from its guess swing: its least squares reaches a
    # plateau (cost about 1.4e-2) within some 40 steps and would spend the rest of 200
    # evaluations there; with restore_stall_iterations 20 it ends on the plateau, no worse
    task = rolling_throw_30()
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task,
                                  {"catch_impact": False}).add_defaults()
    z0 = guess(task, "swing")
    z_full, n_full = restore_feasibility(problem, z0, max_nfev=200)
    z_stop, n_stop = restore_feasibility(problem, z0, max_nfev=200, stall=20,
                                         stall_fraction=0.01)
    assert n_full == 200 and n_stop < 120
    v_full, v_stop = nlp_violation(problem, z_full), nlp_violation(problem, z_stop)
    assert 1e-3 < v_full and v_stop <= 1.01 * v_full


# The roll task's plan before the re-check sampled at the knot times (its start 4 at
# f176ee5): between the dense samples, at the knot time t = 0.50 s, the frame's far end
# carries -0.0043 m g, a tip the 4x grid stepped over (a 16x grid found -0.0035 beside it).
OLD_ROLL_Z = [-0.405055365196061, 0.2025276825980305, -0.405055365196061, 0.0783625146322084,
              -1.1141809966209126, 0.7563809258673544, 0.3936963344239451,
              0.3936963344239451, 0.3936963344239451, 0.6189171344683143,
              0.5634291297996943, 0.31788632342990625]
# demo_rolling_throw planned with 11 knots while a clearance of -2 mm passed: 8.7 ms after
# the release its vertex 3 grazes the arm (0.2 mm in), and in replay the block is thrown off.
GRAZING_Z = [-0.03695240128343705, 0.018476200641718534, -0.03695240128343705,
             -0.4318026748821864, -0.6697044815564271, -0.697160858845204,
             -0.07756786596565149, 0.3444654544915742, 0.4233083735804452,
             0.38070531604543467, 0.8169587399326894, 0.5348229123637515,
             0.487264880854144, 0.20986028474597923, 0.7034345175849153]


def test_recheck_samples_the_knot_times_where_the_forces_have_corners():
    # the arm's acceleration has a kink at every knot time, so the contact forces do: the
    # re-check samples there as well, and finds at density 4 the tip that only a 16x grid
    # found before; denser grids agree with it
    problem = build("roll")
    found = []
    for density in (4, 16, 64):
        chk = recheck(problem, np.array(OLD_ROLL_Z), density=density)
        tip = {c["constraint"]: c["violation"] for c in chk["violations"]}
        assert not chk["feasible"]
        found.append(tip["grasp[g1].tip"])
    assert found[0] == pytest.approx(4.3e-3, rel=0.05)
    assert max(found) == pytest.approx(min(found), rel=1e-6)  # the kink is the worst point


def test_recheck_rejects_a_vertex_grazing_the_arm_in_flight():
    task = apply_overrides(LIB.tasks["demo_rolling_throw"], {"knots": 11})
    problem = ManipulationProblem(LIB.arm, LIB.objects[task.object], task).add_defaults()
    chk = recheck(problem, np.array(GRAZING_Z))
    bad = {c["constraint"]: c["violation"] for c in chk["violations"]}
    assert not chk["feasible"] and list(bad) == ["catch.clearance"]
    assert bad["catch.clearance"] == pytest.approx(2.0e-4, rel=0.05)


def test_snatch_linearisations_are_consistent():
    """The first QP subproblem SLSQP solves at each snatch start (after its restoration) is
    consistent: SLSQP need not fall back on its augmented problem.  With the table row at
    the roll's first sample -- a constant of the request that rounding put 4.6 nm into the
    table -- every one was inconsistent (docs/design-notes.md, "Consistent
    linearisations").  A table lowered 1e-6 m below the block leaves the plans' rows
    unchanged elsewhere and the request accepted."""
    from dynmanip_core import slsqp
    routine = slsqp._compiled()
    if routine is None:
        pytest.skip("scipy's compiled SLSQP routine is not available")
    build(raised_table(-1e-6))  # a table just clear of the block: accepted
    problem = build("snatch")
    lo, hi = np.array(problem.bounds(), dtype=float).T
    for _, z0 in initial_guesses(problem):
        z = np.clip(restore_feasibility(problem, z0)[0], lo, hi)
        ce, Je = problem.constraint_values(z, "eq")
        ci, Ji = problem.constraint_values(z, "ineq")
        n, meq, m = problem.n, len(ce), len(ce) + len(ci)
        state = {"acc": 1e-10, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0, "h2": 0.0,
                 "h3": 0.0, "h4": 0.0, "t": 0.0, "t0": 0.0, "tol": 1e-9, "exact": 0,
                 "inconsistent": 0, "reset": 0, "iter": 0, "itermax": 10, "line": 0,
                 "m": m, "meq": meq, "mode": 0, "n": n}
        size = (n * (n + 1) // 2 + 3 * m * n - (m + 5 * n + 7) * meq + 9 * m + 8 * n * n
                + 35 * n + meq * meq + 28)
        routine(state, float(problem.objective_value(z)), problem.objective_gradient(z),
                np.asfortranarray(np.vstack([Je, Ji])), np.concatenate([ce, ci]), z.copy(),
                np.zeros(m + 2 * n + 2), lo.copy(), hi.copy(), np.zeros(size),
                np.zeros(m + 2 * n + 2, dtype=np.int32))
        assert state["mode"] == 1 and state["h4"] == 1.0, state


def test_a_round_that_would_repeat_the_last_ends_the_start(monkeypatch):
    """demo_roll's guess wave sits at an infeasible stationary point of the restoration
    after its first round: the second round's restoration ends where the first's did, and
    its SLSQP would only repeat the first's.  The start ends there (status 10), where it
    would have ended after all five rounds, with fewer evaluations."""
    import dynmanip_core.planner as planner_module
    problem = build("demo_roll")  # its planner options: 5 rounds
    assert problem.opts["restore_rounds"] == 5
    z0 = guess("demo_roll", "wave")
    ev0 = problem.n_evaluations
    short = solve_start(problem, z0)
    n_short = problem.n_evaluations - ev0
    assert short["status"] == 10 and short["message"].startswith(
        "Stalled: the restoration returned to where the previous round's SLSQP began")
    monkeypatch.setattr(planner_module, "REPEAT_TOL", 0.0)  # the rule off: all 5 rounds
    ev0 = problem.n_evaluations
    full = solve_start(problem, z0)
    assert problem.n_evaluations - ev0 > n_short
    assert full["nlp_violation"] == pytest.approx(short["nlp_violation"], rel=1e-6)
    assert full["nlp_violation"] > 0.1  # infeasible either way


def test_a_first_stage_at_mu_max_ends_after_the_round_that_put_it_there():
    """The demo's rolling throw's guess swing: its first stage's first round ends
    infeasible with mu at mu_max, and so does the second round, which run_start no longer
    runs: the start ends after one round (status 11), where two left it."""
    t = LIB.tasks["demo_rolling_throw"]
    problem, relaxed = make_problems(LIB.arm, LIB.objects[t.object], t, None)
    z0 = guess(t, "swing")
    mu_max = relaxed.task.mu_max
    ev0 = relaxed.n_evaluations
    both = solve_start(relaxed, z0)  # every round
    n_both = relaxed.n_evaluations - ev0
    assert both["nlp_violation"] > 1e-3 and relaxed.unpack(both["z"])[2] == pytest.approx(mu_max)
    ev0 = relaxed.n_evaluations + problem.n_evaluations
    run = run_start(problem, relaxed, 0, "shaped", z0)
    assert relaxed.n_evaluations + problem.n_evaluations - ev0 < n_both
    assert run["status"] == 11 and "at mu_max" in run["message"] and not run["feasible"]
    assert run["mu"] == pytest.approx(mu_max)


# ------------------------------------------------------------------------------ sequences
def _with_sequence(*steps, obj="block"):
    from dynmanip_core.model import Sequence
    seq = Sequence(name="trial", object=obj, steps=tuple(steps))
    return dataclasses.replace(LIB, sequences={**LIB.sequences, "trial": seq})


@pytest.mark.parametrize("workers", [1, 2])
def test_a_sequences_primitives_plan_together_as_they_plan_alone(workers):
    """A primitive after a carry starts at rest at the carry's angle, so the sequence plans
    it beside the ones before it (with helpers, their starts share them); each plan is the
    one the task gives alone, to the last bit, and the starts are shown in the queue's
    order: a start of each task in turn, each task's in start order."""
    from dynmanip_core.model import Carry
    from dynmanip_core.planner import plan_sequence, plan_task
    lib = _with_sequence("snatch", Carry(theta=-0.7, duration=1.0), "demo_throw")
    shown = []
    seq = plan_sequence(lib, lib.sequences["trial"], workers=workers,
                        progress=lambda r: shown.append((r["task"], r["start"])))
    assert seq.success, seq.message
    alone = [plan_task(LIB, LIB.tasks["snatch"]),
             plan_task(LIB, apply_overrides(LIB.tasks["demo_throw"],
                                            {"initial_theta": -0.7, "initial_dtheta": 0.0}))]
    assert [(q["task"], q["mu"], q["iterations"]) for q in seq.solver["primitives"]] == [
        (p.task, p.mu, p.solver["iterations"]) for p in alone]
    assert seq.check["parts"] == [p.check for p in alone]
    each = [[(p.task, r["start"]) for r in p.solver["runs"]] for p in alone]
    assert shown == [rs[j] for j in range(max(map(len, each))) for rs in each if j < len(rs)]
    assert shown[:2] == [("snatch", 0), ("demo_throw", 0)]
    for k, p in enumerate(alone):
        mine = [ph.startswith(f"{p.task}:") for ph in seq.arm.phase]
        theirs = [k == len(alone) - 1 or ph != "hold" for ph in p.arm.phase]
        a, b = seq.arm.theta[mine], p.arm.theta[theirs]
        # (where a primitive joins a carry its first sample is the carry's last: dropped,
        # or kept BREAK_DT later as a step's second side)
        assert len(a) in (len(b), len(b) - 1) and a[1 - len(b):].tolist() == b[1:].tolist()


def test_a_primitive_right_after_another_starts_where_that_one_ends(monkeypatch):
    """No carry between them: the second primitive is planned after the first, from the
    angle it ends at, at rest."""
    from dynmanip_core import planner
    first = plan(LIB, "snatch")
    seen = []
    real = planner._plan_tasks

    def spy(library, tasks, *args):
        seen.append([(t.name, t.initial_theta, t.initial_dtheta) for t in tasks])
        return real(library, tasks, *args)
    monkeypatch.setattr(planner, "_plan_tasks", spy)
    lib = _with_sequence("snatch", "demo_throw")
    seq = plan(lib, "trial", cache=False)
    assert seen == [[("snatch", LIB.tasks["snatch"].initial_theta, 0.0)],
                    [("demo_throw", first.goal["theta"], 0.0)]]
    assert seq.parts == ["snatch", "demo_throw"]


@pytest.mark.parametrize("steps,pattern", [
    (("carry", "snatch"), r"step 0 is a carry before any task"),
    (("rolling_throw",), r"task 'rolling_throw' uses object 'cube', the sequence 'block'"),
    (("demo_throw", "carry", "demo_throw"),
     r"task 'demo_throw' starts with .*surface='palm'.*, but the previous step ends with "
     r".*surface='top'"),
])
def test_a_bad_sequence_is_refused_by_name(steps, pattern):
    from dynmanip_core.model import Carry
    lib = _with_sequence(*[Carry(theta=0.0, duration=1.0) if s == "carry" else s
                           for s in steps])
    with pytest.raises(ValueError, match=pattern):
        plan(lib, "trial", cache=False)
