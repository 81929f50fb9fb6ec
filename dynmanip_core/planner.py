"""The dynamic manipulation planner: multi-start SQP, independent re-check, plans.

``plan(library, name)`` solves a task (or a composed sequence) and returns a
:class:`dynmanip_core.plan.Plan`.  An infeasible request comes back as a Plan with
``success=False`` and the constraints that could not be met; a bad request (unknown task,
bad override) raises ``ValueError`` / ``KeyError`` naming what was wrong.
"""
from __future__ import annotations

import dataclasses
import math
import pickle
from collections.abc import Mapping
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

from .bspline import UniformCubicBSpline
from .checks import is_int, is_real
from .contact import pose_on_surface
from .flight import bang_bang, bang_bang_profile, flight_state, release_state
from .kinematics import point_acceleration, point_position, point_velocity
from .model import GRAVITY, Carry, Contact, Library, Sequence, Task, rot
from .motor import inverse_dynamics, object_torque
from .plan import ArmTrajectory, ObjectTrajectory, Plan, grid_with_steps
from .problem import SHAPED_GUESSES, ManipulationProblem, guess_family, settle_angle
from .recheck import recheck
from .roll import RollGeometry, integrate_roll, roll_dynamics
from .slsqp import minimize_slsqp
from .start_pool import check_workers, run_jobs
from .trf import least_squares_trf

SAMPLE_DT = 1e-3  # s, plan file sampling
# s: a step of the arm's acceleration (the brake after a release, its switch, its end) is
# sampled on both sides, this far apart, so that interpolating the plan keeps it a step; the
# ROS trajectory and the executor's setpoints keep such pairs (ArmTrajectory.steps)
BREAK_DT = 1e-6
# the largest violation of the NLP's own (scaled) rows at which an iterate counts as feasible
FEASIBLE_TOL = 1e-6
HOLD = 0.5  # s of rest appended after the motion


# ------------------------------------------------------------------------------ overrides
def apply_overrides(task: Task, overrides: dict | None, library: Library | None = None) -> Task:
    """A copy of ``task`` with dotted-path fields replaced, e.g. {'initial_theta': 0.1,
    'goal.theta': -0.2, 'contact.s': 0.05, 'mu_fixed': 1.2}.  Unknown paths raise.

    The overridden task must pass the checks a task of tasks.yaml passes
    (:func:`dynmanip_core.config.check_task`, against the arm and objects of ``library``, or
    else of the library ``task`` was loaded with), and the planner's own (knots, samples,
    phases, duration bounds); a ValueError names the override.  A task record not loaded
    from a config (and no ``library``) gets the planner's checks alone."""
    if not overrides:
        return task
    original = task
    paths = list(overrides)
    for path, value in overrides.items():
        parts = path.split(".")
        task = _replace_path(task, parts, value, path)
    _check_overridden(original, task, paths, library)
    return task


def _task_object(library: Library, task: Task):
    """The library's object that ``task`` moves, or a KeyError naming the task and it."""
    if task.object not in library.objects:
        raise KeyError(f"task {task.name!r}: unknown object {task.object!r}")
    return library.objects[task.object]


def check_task_setup(library: Library, task: Task, options: dict | None = None) -> None:
    """Set ``task``'s NLP up as the planner will (:class:`ManipulationProblem`: the options
    and the geometry of its contacts and roll) and drop it: the checks that only that set-up
    makes, for callers that refuse a request before planning it (the CLI, the planner
    node's parameters, the bring-up's ``--param``).  KeyError for an unknown object,
    ValueError naming what else fails."""
    ManipulationProblem(library.arm, _task_object(library, task), task, options)


def _override_error(task, paths, field, problem) -> ValueError:
    """The error of an overridden task whose field ``field`` (a Task field path) is wrong:
    it names the override that set the field, or all of them if none did."""
    def touches(path):
        return (path == field or field.startswith(path + ".") or field.startswith(path + "[")
                or path.startswith(field + "."))
    hits = [p for p in paths if touches(p)]
    if hits:
        where = f"override {hits[0]!r}: " + ("" if field == hits[0] else f"{field}: ")
    else:
        where = (f"overrides {', '.join(repr(p) for p in paths)}: the task they leave is "
                 f"invalid at {field}: ")
    return ValueError(f"task {task.name!r}: {where}{problem}")


def _planner_preconditions(task):
    """(field, problem) of the first of the planner's own preconditions on a task that
    fails (the checks ManipulationProblem makes, in its words), or None."""
    from .bspline import UniformCubicBSpline
    from .problem import parse_phases
    try:
        UniformCubicBSpline(task.knots)
    except (TypeError, ValueError) as exc:
        return "knots", str(exc)
    p = task.samples
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p) \
            or int(p) != p or p < 2:
        return "samples", f"samples must be an integer >= 2 per phase, got {p!r}"
    try:
        parse_phases(task.phases)
    except (TypeError, ValueError) as exc:
        return "phases", str(exc)
    durations = task.durations
    try:
        bounds = [(k, float(lo), float(hi)) for k, (lo, hi) in
                  (durations.items() if isinstance(durations, dict) else durations)]
    except (TypeError, ValueError):
        return None  # not pairs of a phase and (min, max): config.check_task says so
    for k, lo, hi in bounds:
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            return "durations", (f"duration bounds of phase {k} must satisfy 0 < min <= max, "
                                 f"got [{lo}, {hi}]")
    return None


def _check_overridden(original, task, paths, library):
    from .config import ConfigError, check_task, checked_against
    failed = _planner_preconditions(task)
    if failed is not None:
        raise _override_error(task, paths, *failed)
    context = (library.arm, library.objects) if library is not None \
        else checked_against(original)
    if context is None:
        return
    top = {p.split(".")[0] for p in paths}
    try:
        check_task(task, *context, keep=top)
    except ConfigError as exc:
        raise _override_error(task, paths, exc.key or "task", exc.problem) from None


def _replace_path(record, parts, value, full):
    if not dataclasses.is_dataclass(record):
        raise ValueError(f"override {full!r}: {parts[0]!r} is not a field of a record")
    names = {f.name for f in dataclasses.fields(record)}
    if parts[0] not in names:
        raise ValueError(f"override {full!r}: unknown field {parts[0]!r} of "
                         f"{type(record).__name__}; known: {', '.join(sorted(names))}")
    if len(parts) == 1:
        old = getattr(record, parts[0])
        if isinstance(old, (int, float)) and not isinstance(old, bool) and value is not None:
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ValueError(f"override {full!r}: expected a finite number, got {value!r}")
            value = type(old)(value) if isinstance(old, float) else value
        return dataclasses.replace(record, **{parts[0]: value})
    child = getattr(record, parts[0])
    return dataclasses.replace(record, **{parts[0]: _replace_path(child, parts[1:], value,
                                                                  full)})


# ------------------------------------------------------------------------- initial guesses
def _rest_to_rest(a: float, delta: float):
    """Profile f(tau) = delta (a tau^2 + b tau^3 + c tau^4 + d tau^5) from rest to rest at
    delta with a chosen initial acceleration (2 a delta / T^2) and zero end acceleration."""
    M = np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]])
    b, c, d = np.linalg.solve(M, [1.0 - a, -2.0 * a, -2.0 * a])

    def f(tau):
        return delta * (a * tau ** 2 + b * tau ** 3 + c * tau ** 4 + d * tau ** 5)
    return f


def initial_guesses(problem: ManipulationProblem, n_random: int = 4, seed: int = 0):
    """Deterministic starts: guesses shaped for the task type, then seeded random ones,
    each clipped to the NLP's bounds (as the feasibility restoration that begins a start
    would clip it).  A start equal to an earlier one there is dropped: it would repeat that
    start's run to the last bit (the snatch's random walks 2 and 4 both fall below the
    table's joint limit and clip to the same knots).  The shaped guesses are those of
    :data:`~dynmanip_core.problem.SHAPED_GUESSES` for the task's phases, in its order, or
    of them those that the problem's planner option ``guesses`` names; the random ones
    do not depend on which (the same seeded draws either way)."""
    task = problem.task
    K = problem.K
    durs = {}
    for k in problem.phase_keys:
        lo, hi = problem.duration_bounds(k)
        guess = 0.2 if k == "roll" else 0.3
        if task.phases.startswith("r"):
            guess = {"roll": 0.1, "g2": 0.3}.get(k, guess)
        durs[k] = min(max(guess, lo), hi)
    T = sum(durs[k] for k in problem.contact_phases)
    spline = problem.spline
    x = np.linspace(0.0, 1.0, K)
    family = guess_family(task.phases)
    if family == "flight":
        # swing through the release: forwards, with a pump (back, then forwards), up and
        # back, or wound back
        named = {"swing": 0.8 * x ** 2, "pump": -0.3 * np.sin(np.pi * x) + 0.9 * x ** 3,
                 "arc": 0.6 * np.sin(np.pi * x), "windback": -0.6 * x ** 2}
    elif family == "snatch":
        # accelerate hard into the object from rest, then come to rest: (initial
        # acceleration parameter, sweep in rad)
        named = {name: ("profile", _rest_to_rest(a, delta)) for name, (a, delta) in
                 (("sweep_medium", (10.0, 0.8)), ("sweep_short", (8.0, 0.7)),
                  ("sweep_long", (12.0, 0.9)))}
    elif family == "roll":
        # wind up, then swing (the roll task's windup), its mirror, a double wave, a ramp
        named = {"windup": -0.3 * np.sin(np.pi * x), "lift": 0.3 * np.sin(np.pi * x),
                 "wave": -0.4 * np.sin(2 * np.pi * x), "ramp": 0.5 * x}
    else:
        named = {"still": np.zeros(K), "arc": 0.2 * np.sin(np.pi * x)}
    chosen = problem.opts["guesses"]
    shapes = [named[name] for name in SHAPED_GUESSES[family]
              if chosen is None or name in chosen]
    rng = np.random.default_rng(seed)
    for _ in range(n_random):
        shapes.append(np.cumsum(rng.normal(0.0, 0.15, K)))
    starts = []
    z_lo, z_hi = np.array(problem.bounds(), dtype=float).T
    for i, shape in enumerate(shapes):
        if isinstance(shape, tuple):  # a time profile theta0 + f(t / T): fit the knots,
            tt = np.linspace(0.0, T, 4 * K)  # the start state weighted to hold exactly
            B0, B1 = spline.bases(np.array([0.0]), T, (0, 1))
            A = np.vstack([spline.basis(tt, T), 1e4 * B0, 1e4 * B1])
            rhs = np.concatenate([task.initial_theta + shape[1](tt / T),
                                  [1e4 * task.initial_theta, 1e4 * task.initial_dtheta]])
            knots = np.linalg.lstsq(A, rhs, rcond=None)[0]
        else:
            knots = spline.initial_knots(task.initial_theta, task.initial_dtheta, T, shape)
        if task.end_at_rest and not problem.has_flight:
            knots[-3:] = knots[-3]  # end at rest
        lo, hi = problem.theta_limits()
        knots = np.clip(knots, lo - 1.0, hi + 1.0)  # the knot bounds of the NLP
        z = list(knots) + [durs[k] for k in problem.phase_keys]
        if problem.mu_free:
            z.append(min(1.0, task.mu_max))
        z = np.clip(z, z_lo, z_hi)
        if not any(np.array_equal(z, other) for _, other in starts):
            starts.append(("shaped" if i < len(shapes) - n_random else "random", z))
    return starts


# ------------------------------------------------------------------------------- solving
def restoration_least_squares(problem: ManipulationProblem):
    """The restoration's least-squares problem: (residual, jacobian, lo, hi), the
    residuals being the equality rows (the initial state's weighted 100) and the negative
    parts of the inequality rows, within the design bounds lo < hi."""
    lo, hi = np.array(problem.bounds(), dtype=float).T
    hi = np.where(hi > lo, hi, lo + 1e-12)  # least squares needs lb < ub (a fixed duration)
    # the start state is where the task is, not something to trade: weigh it heavily
    w_eq = np.concatenate([np.full(b.size, 100.0 if b.name == "initial_state" else 1.0)
                           for b in problem.blocks if b.kind == "eq"])

    def residual(z):  # values only: least squares asks for the Jacobian where it needs it
        e, _ = problem.constraint_values(z, "eq", jac=False)
        g, _ = problem.constraint_values(z, "ineq", jac=False)
        return np.concatenate([w_eq * e, np.minimum(g, 0.0)])

    def jacobian(z):
        _, Je = problem.constraint_values(z, "eq")
        g, Jg = problem.constraint_values(z, "ineq")
        J = np.empty((len(w_eq) + len(g), problem.n))  # the two products, stacked
        np.multiply(w_eq[:, None], Je, out=J[:len(w_eq)])
        # the mask as 0.0 / 1.0 first: the same products (a boolean operand is cast to
        # those), without numpy's buffered casting loop (20 -> 13 us for the rolling throw)
        np.multiply(Jg, (g < 0).astype(float)[:, None], out=J[len(w_eq):])
        return J

    return residual, jacobian, lo, hi


def restore_feasibility(problem: ManipulationProblem, z0, max_nfev: int = 60,
                        tol: float | None = None, stall: int = 0,
                        stall_fraction: float = 0.01):
    """Phase 1: least-squares on the constraint violations (equality residuals and the
    negative parts of the inequalities), within the bounds.  SQP from a far-off guess can
    stall on inconsistent linearisations; from the restored point it starts near the
    feasible set.

    With ``tol`` None (planner option ``restore_tol``, the default) the least squares runs
    to its own convergence (xtol, ftol, gtol 1e-12, or ``max_nfev``).  With a ``tol`` it
    stops as soon as an accepted iterate satisfies every NLP constraint within it (as
    :func:`nlp_violation` measures it), and a start already within it is returned as it
    is: SLSQP takes over from there, rather than after a tail of steps that drive the
    residuals from 1e-6 to 1e-12 (bench/RESULTS.md, "Restoration stopped at the feasible
    set", for what that saves and what it changes).  With ``stall`` > 0 (planner option
    ``restore_stall_iterations``) it also stops once its cost (half the sum of the squared
    residuals) has fallen by less than the fraction ``stall_fraction`` (planner option
    ``stall_violation``) over the last ``stall`` accepted steps: a plateau, from which more
    evaluations gain nothing.  Returns (z, function evaluations)."""
    residual, jacobian, lo, hi = restoration_least_squares(problem)
    # within the problem's own bounds (a fixed duration at its value, not hi's 1e-12 above)
    z0 = np.clip(z0, lo, np.array(problem.bounds(), dtype=float)[:, 1])
    if tol is not None and nlp_violation(problem, z0) <= tol:
        return z0, 0
    costs = []

    def watch(intermediate_result):  # after each accepted step (its values are cached)
        if tol is not None and nlp_violation(problem, intermediate_result.x) <= tol:
            raise StopIteration
        if stall:
            costs.append(intermediate_result.cost)
            if len(costs) > stall and costs[-1] > (1.0 - stall_fraction) * costs[-1 - stall]:
                raise StopIteration  # stalled: its cost fell too little in ``stall`` steps

    res = least_squares_trf(residual, jacobian, z0, lo, hi, max_nfev=max_nfev, xtol=1e-12,
                            ftol=1e-12, gtol=1e-12,
                            callback=None if (tol is None and not stall) else watch)
    return res.x, int(res.nfev)


def nlp_violation(problem: ManipulationProblem, z) -> float:
    """Largest violation of the NLP's own (sampled, scaled) constraints at z."""
    e, _ = problem.constraint_values(z, "eq", jac=False)
    g, _ = problem.constraint_values(z, "ineq", jac=False)
    return float(max(np.max(np.abs(e), initial=0.0), np.max(-g, initial=0.0)))


REPEAT_TOL = 1e-5  # of each variable's range: a round whose restoration ends this near the
#                   previous round's, and no nearer the feasible set, would repeat that round
#                   (SLSQP from the same point takes the same path): the start ends there


def solve_start(problem: ManipulationProblem, z0, maxiter=None, restore: bool = True,
                rounds: int | None = None, feasible_tol: float = FEASIBLE_TOL,
                give_up=None, restore_first: bool = True):
    """One start: feasibility restoration, then SLSQP; if SLSQP stops at an infeasible
    point, restore from there and run it again (``rounds`` times at most; None: planner
    option ``restore_rounds``).  ``restore`` False: no round restores; ``restore_first``
    False: the first round begins with SLSQP at ``z0`` (the later ones still restore).
    Each restoration evaluates the residuals at most planner option ``restore_max_nfev``
    times.  Without a feasible iterate in hand, a round whose restoration ends where the
    previous round's did (within ``REPEAT_TOL`` of each variable's range) with a violation
    less than ``stall_violation`` (relative) lower ends the start: its SLSQP run would
    repeat the last one.  ``give_up(z)``, if given, is asked after each SLSQP run that
    ends infeasible with no feasible iterate in hand: True ends the start there.

    SLSQP's iterates are watched: the best one that satisfies every NLP constraint (within
    ``feasible_tol``) is kept, as CFSQP keeps feasible iterates, so a run that wanders off
    after reaching the feasible set still returns its best feasible point.  The watch also
    ends a run that has stalled (planner options ``stall_iterations``,
    ``feasible_stall_iterations``, ``stall_ftol``, ``stall_violation``): with a feasible
    iterate in hand, when the best feasible objective has fallen by no more than
    ``stall_ftol`` (relative) over the last ``feasible_stall_iterations`` iterations (0:
    ``stall_iterations``), and the start ends there with that iterate; without one, when
    the least violation has fallen by less than the fraction ``stall_violation`` over the
    last ``stall_iterations``, and the next round restores from there.  Returns dict with
    z, objective, iterations, evaluations, time, status, message (status 10, "Stalled:
    ...", for a stalled run).
    """
    opts = problem.opts
    ev0 = problem.n_evaluations
    t0 = time.perf_counter()
    cons = {}
    for kind in ("ineq", "eq"):
        if any(b.kind == kind for b in problem.blocks):
            # values alone where SLSQP asks for values (its line search)
            cons[kind] = ((lambda z, k=kind: problem.constraint_values(z, k, jac=False)[0]),
                          (lambda z, k=kind: problem.constraint_values(z, k)[1]))
    lo, hi = np.array(problem.bounds(), dtype=float).T
    best = {"f": np.inf, "z": None}
    n_stall, stall_ftol, stall_v = (opts["stall_iterations"], opts["stall_ftol"],
                                    opts["stall_violation"])
    n_feasible = opts["feasible_stall_iterations"] or n_stall  # 0: as n_stall
    run = {}  # this SLSQP run's progress: per iteration, best feasible f and least violation

    def keep(z):  # -> the NLP violation at z
        v = nlp_violation(problem, z)
        if v <= feasible_tol:
            f = problem.objective_value(z)
            if f < best["f"]:
                best.update(f=f, z=np.array(z, dtype=float))
        return v

    def watch(z):  # -> why the run has stalled, or None
        v = keep(z)
        if "f" not in run:  # the run's starting point, not one of its iterations
            run.update(f=[best["f"]], v=[v])
            return None
        run["f"].append(best["f"])
        run["v"].append(min(v, run["v"][-1]))
        if np.isfinite(best["f"]):
            if (len(run["f"]) > n_feasible and run["f"][-1 - n_feasible] - best["f"]
                    <= stall_ftol * max(1.0, abs(best["f"]))):
                return (f"Stalled: the best feasible objective fell by at most "
                        f"{stall_ftol:g} (relative) in {n_feasible} iterations")
        elif (len(run["v"]) > n_stall
              and run["v"][-1] > (1.0 - stall_v) * run["v"][-1 - n_stall]):
            return (f"Stalled: the least constraint violation fell by less than "
                    f"{stall_v:g} (relative) in {n_stall} iterations")
        return None

    z = z0
    iterations = 0
    span = np.where(hi > lo, hi - lo, 1.0)
    restored = None  # where the previous round's restoration ended, and its violation
    for round_ in range(opts["restore_rounds"] if rounds is None else rounds):
        if restore and (restore_first or round_ > 0):
            z_ended = z
            z, _ = restore_feasibility(problem, z, max_nfev=opts["restore_max_nfev"],
                                       tol=opts["restore_tol"],
                                       stall=opts["restore_stall_iterations"],
                                       stall_fraction=opts["stall_violation"])
            v = nlp_violation(problem, z)
            if (best["z"] is None and restored is not None and v > feasible_tol
                    and v > (1.0 - stall_v) * restored[1]
                    and np.max(np.abs(z - restored[0]) / span) < REPEAT_TOL):
                # the round would repeat the last: the start ends where that one ended
                z = z_ended
                status, message = 10, ("Stalled: the restoration returned to where the "
                                       "previous round's SLSQP began; the round would "
                                       "repeat it")
                break
            restored = (z, v)
        run.clear()
        watch(z)
        stalled = None

        def callback(z):
            nonlocal stalled
            stalled = watch(z)
            if stalled is not None:
                raise StopIteration  # SLSQP ends the run at this iterate

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # values and gradients apart: SLSQP's line search needs values alone
            res = minimize_slsqp(problem.objective_value, problem.objective_gradient, z,
                                 lo, hi, eq=cons.get("eq"), ineq=cons.get("ineq"),
                                 maxiter=maxiter or opts["maxiter"], ftol=opts["ftol"],
                                 callback=callback, backend=opts["slsqp"])
        iterations += int(res.nit)
        status, message = int(res.status), str(res.message)
        if stalled is not None:
            status, message = 10, stalled
        z = res.x
        if stalled is not None and best["z"] is not None:
            break  # a feasible point in hand and no progress on it
        if keep(z) <= feasible_tol:
            break
        if best["z"] is None and give_up is not None and give_up(z):
            break
    if best["z"] is not None:
        z = best["z"]
    return {"z": z, "objective": float(problem.objective_value(z)), "iterations": iterations,
            "evaluations": problem.n_evaluations - ev0, "time": time.perf_counter() - t0,
            "status": status, "message": message,
            "nlp_violation": nlp_violation(problem, z)}


def warm_up():
    """Load every compiled kernel the planner uses (the B-spline's, the per-sample blocks',
    the roll integration's, the flight block's, the restoration's) for the array layouts it
    passes, and checks scipy's SLSQP routine: a process that plans calls it once before its
    first plan (the planner's worker process does, as it starts), so that the first plan
    costs no more than the next.  So does the numba SLSQP (planner option ``slsqp: numba``,
    which shipped tasks use: 0.3 s from numba's cache)."""
    from . import bspline, problem, slsqp, trf
    bspline.warm_up()
    problem.warm_up()
    trf.warm_up()
    slsqp._driver_works()  # its one check of scipy's compiled SLSQP routine
    slsqp.warm_up_numba()


# ------------------------------------------------------------------------ request checks
def _check_int(name: str, value, minimum: int, meaning: str) -> int:
    """``value`` as an int >= ``minimum``, or a TypeError / ValueError naming it."""
    message = f"{name} must be an integer >= {minimum} ({meaning}), got {value!r}"
    if not is_int(value):
        raise TypeError(message)
    if value < minimum:
        raise ValueError(message)
    return int(value)


def _check_n_random(n_random) -> int | None:
    """``n_random`` None (each task's planner option ``random_starts``) or an int >= 0, or a
    TypeError / ValueError naming it."""
    if n_random is None:
        return None
    return _check_int("n_random", n_random, 0, "random starts after the shaped ones, or "
                      "None for each task's planner option random_starts")


def _check_mapping(name: str, value, what: str):
    """``value`` None or a mapping with str keys, or a TypeError naming ``name``."""
    if value is None:
        return
    if not isinstance(value, Mapping):
        raise TypeError(f"{name} must be a mapping of {what} (or None), got "
                        f"{type(value).__name__} {value!r}")
    for key in value:
        if not isinstance(key, str):
            raise TypeError(f"{name} must be a mapping of {what}: its keys must be strings, "
                            f"got the key {key!r}")


def _check_request(n_random, options, workers, progress) -> int | None:
    """The checks of a planning request's common arguments: ``n_random`` (returned as an
    int, or None), ``options``, ``workers`` and ``progress``."""
    n_random = _check_n_random(n_random)
    _check_mapping("options", options, "planner options (option name -> value)")
    check_workers(workers)
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be a callable (called with each start's record) or "
                        f"None, got {progress!r}")
    return n_random


def _check_library(library):
    if not isinstance(library, Library):
        raise TypeError(f"library must be a Library (dynmanip_core.config.load_library()), "
                        f"got {type(library).__name__}")


def _lookup(library: Library, name: str):
    if name in library.tasks:
        return library.tasks[name]
    if name in library.sequences:
        return library.sequences[name]
    known = sorted(list(library.tasks) + list(library.sequences))
    raise KeyError(f"unknown task {name!r}; known: {', '.join(known)}")


_CACHE: dict = {}
_CACHE_SIZE = 32


def plan(library: Library, name: str, overrides: dict | None = None, progress=None,
         n_random: int | None = None, options: dict | None = None, cache: bool = True,
         workers: int = 1) -> Plan:
    """Plan task or sequence ``name`` of the library.

    Planning is deterministic (seeded starts), so an identical request (same task record
    after overrides, arm, object, starts and options) returns the memoised plan of an
    earlier call in this process (a copy of it) unless ``cache`` is False.

    ``workers`` > 1 solves the starts in that many processes, this one and helpers
    (:mod:`dynmanip_core.start_pool`); the plan is the same, to the last bit.

    The request is checked before anything is planned (a TypeError / ValueError names the
    argument): ``name`` a str, ``overrides`` None or a mapping of dotted field paths,
    ``n_random`` None or an int >= 0 (the random starts of every task planned, in place of
    each task's planner option ``random_starts``), ``options`` None or a mapping of planner
    options, ``workers`` an int >= 1, ``progress`` None or a callable."""
    _check_library(library)
    if not isinstance(name, str):
        raise TypeError(f"name must be the name (str) of a task or sequence of the library, "
                        f"got {name!r}")
    _check_mapping("overrides", overrides, "dotted task field paths to values, e.g. "
                                           "{'initial_theta': 0.1}")
    n_random = _check_request(n_random, options, workers, progress)
    item = _lookup(library, name)
    key = None
    if cache:
        key = repr((name, sorted((overrides or {}).items()), n_random,
                    sorted((options or {}).items()), library.arm, library.objects, item,
                    [library.tasks.get(s) for s in getattr(item, "steps", ())
                     if isinstance(s, str)]))
        if key in _CACHE:
            hit = Plan.from_dict(_CACHE[key])
            if progress is not None:  # say what the memoised plan's starts did
                for run in hit.solver.get("runs", []):
                    progress({**run, "check": {}})
            return hit
    result = _plan_uncached(library, name, item, overrides, progress, n_random, options,
                            workers)
    if cache and result.success:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = result.to_dict()
    return result


def _plan_uncached(library, name, item, overrides, progress, n_random, options,
                   workers) -> Plan:
    if isinstance(item, Task):
        return plan_task(library, apply_overrides(item, overrides), progress=progress,
                         n_random=n_random, options=options, workers=workers)
    if overrides:
        raise ValueError(f"{name!r} is a sequence; overrides apply to single tasks only")
    return plan_sequence(library, item, progress=progress, n_random=n_random, options=options,
                         workers=workers)


def plan_task(library: Library, task: Task, progress=None, n_random: int | None = None,
              options: dict | None = None, workers: int = 1) -> Plan:
    """Multi-start SQP for one primitive; the best re-checked start wins.

    BLAS runs on one thread while it plans.  SLSQP's subproblem and the restoration's least
    squares go through LAPACK, whose multi-threaded kernels split sums differently and so
    round differently; SQP amplifies the last bits into another path, and a task's answer
    would depend on the machine's thread count (the throw with and without its wind-back,
    the rolling throw at mu 1.23 or 1.00).  On matrices of a few hundred rows by a dozen
    columns one thread is no slower (bench/RESULTS.md, "BLAS threads").

    ``task`` is a Task record (``library.tasks[name]``, or one made from it); a task's name
    is refused with a TypeError pointing at :func:`plan`, which plans by name (with
    overrides and the memo).  The other arguments are checked as :func:`plan` checks them."""
    _check_library(library)
    if not isinstance(task, Task):
        if isinstance(task, str):
            raise TypeError(f"plan_task needs a Task record, e.g. library.tasks[{task!r}], "
                            f"got the name {task!r}; plan(library, {task!r}) plans a task or "
                            f"sequence by its name")
        if isinstance(task, Sequence):
            raise TypeError(f"plan_task needs a Task record, got the Sequence {task.name!r}; "
                            f"plan_sequence (or plan(library, {task.name!r})) plans it")
        raise TypeError(f"plan_task needs a Task record (e.g. library.tasks['carry']), got "
                        f"{type(task).__name__} {task!r}")
    n_random = _check_request(n_random, options, workers, progress)
    with threadpool_limits(limits=1, user_api="blas"):
        return _plan_tasks(library, [task], progress, n_random, options, workers)[0]


def make_problems(arm, obj, task: Task, options: dict | None):
    """The NLP of a task and, for a task with a catch, its relaxed first stage (or None)."""
    problem = ManipulationProblem(arm, obj, task, options).add_defaults()
    relaxed = None
    if problem.catch is not None and problem.opts["catch_impact"]:
        # a catch is solved in two stages: first without its touchdown constraints (impact,
        # pivot, settling), then the whole problem from there (a continuation: the
        # touchdown rows are stiff and mislead SQP from a far-off guess)
        relaxed = ManipulationProblem(arm, obj, task,
                                      {**(options or {}), "catch_impact": False})
        relaxed.add_defaults()
    return problem, relaxed


def run_start(problem: ManipulationProblem, relaxed, i: int, kind: str, z0) -> dict:
    """Start i of a multi-start (its two stages if ``relaxed``), re-checked: its record,
    which names its task (``task``).

    A first stage that ends infeasible with mu at its upper bound ends the start there: the
    whole problem has every row of the relaxed one, and the relaxed one could not be met even
    with the most friction allowed (its status then says so).  The first stage ends so after
    whichever of its rounds leaves it there (docs/design-notes.md, "Robust SQP")."""
    if relaxed is not None:
        def at_mu_max(z):
            return relaxed.mu_free and \
                float(relaxed.unpack(z)[2]) >= relaxed.task.mu_max * (1.0 - 1e-9)
        stage = solve_start(relaxed, z0, give_up=at_mu_max)
        mu = float(relaxed.unpack(stage["z"])[2])
        if stage["nlp_violation"] > FEASIBLE_TOL and at_mu_max(stage["z"]):
            run = dict(stage, status=11,
                       message=f"the first stage (no touchdown rows) ended infeasible (by "
                               f"{stage['nlp_violation']:.3g}) at mu_max {mu:g}: the whole "
                               f"problem was not tried",
                       objective=float(problem.objective_value(stage["z"])),
                       nlp_violation=nlp_violation(problem, stage["z"]))
        else:
            # touchdown_restore False: SLSQP at once from the first stage's end
            run = solve_start(problem, stage["z"],
                              restore_first=problem.opts["touchdown_restore"])
            run["iterations"] += stage["iterations"]
            run["evaluations"] += stage["evaluations"]
            run["time"] += stage["time"]
    else:
        run = solve_start(problem, z0)
    chk = recheck(problem, run["z"])
    run.update(task=problem.task.name, start=i, kind=kind, check=chk,
               feasible=chk["feasible"], mu=float(problem.unpack(run["z"])[2]))
    return run


class _MultiStart:
    """One task's multi-start while it is planned: its problems, its starts and their
    records so far."""

    def __init__(self, library, task, options, n_random):
        obj = _task_object(library, task)
        self.task = task
        self.problem, self.relaxed = make_problems(library.arm, obj, task, options)
        self.spec = pickle.dumps((library.arm, obj, task, options))
        # the request's count, or the task's own (planner option random_starts)
        self.n_random = self.problem.opts["random_starts"] if n_random is None else n_random
        self.starts = initial_guesses(self.problem, n_random=self.n_random)
        self.drawn = len(self.starts)  # of initial_guesses' starts (shaped, then random)
        self.pending = list(range(len(self.starts)))  # starts not yet solved
        self.runs = []
        self.batches = 1

    def retry(self, retry_batches: int):
        """While no start is feasible, up to ``retry_batches`` more batches, pending: each
        ``self.n_random`` random starts (the next draws of the same seeded stream), then a
        jittered copy of each shaped guess (:func:`jittered`, planner option
        ``retry_jitter``; none if 0)."""
        self.pending = []
        jitter = self.problem.opts["retry_jitter"]
        if any(r["feasible"] for r in self.runs) or self.batches > retry_batches \
                or (self.n_random == 0 and jitter == 0):
            return
        more = initial_guesses(self.problem,
                               n_random=self.n_random * (self.batches + 1))[self.drawn:]
        self.drawn += len(more)
        if jitter > 0:
            more += jittered(self.problem, [z for kind, z in self.starts if kind == "shaped"],
                             jitter, self.batches)
        self.pending = list(range(len(self.starts), len(self.starts) + len(more)))
        self.starts += more
        self.batches += 1


def jittered(problem: ManipulationProblem, starts, jitter: float, batch: int) -> list:
    """Starts near the given ones (a retry batch's copies of the shaped guesses): each
    entry of start i scaled by (1 + jitter N(0, 1)), seeded by (batch, i), and clipped to
    the NLP's bounds.  SQP from the task-shaped guesses is sensitive enough that a start a
    little off one that failed often plans (docs/design-notes.md, "Robust SQP")."""
    lo, hi = np.array(problem.bounds(), dtype=float).T
    out = []
    for i, z in enumerate(starts):
        rng = np.random.default_rng((batch, i))
        out.append(("jittered", np.clip(z * (1.0 + jitter * rng.standard_normal(z.size)),
                                        lo, hi)))
    return out


def _plan_tasks(library, tasks, progress, n_random, options, workers) -> list[Plan]:
    """Plan independent primitives (no one starting where another ends) together: with
    ``workers`` > 1 their starts share one queue, so that a helper never waits for one
    task's last start while another task has starts left.  Each plan is the one
    :func:`plan_task` gives the task alone, to the last bit; its ``time`` is then the sum
    of its starts' times, not a wall time of its own.  ``progress`` sees each start's record
    (with ``task``, the task's name) in the order of the queue: the first batch of each
    task, taken in turn a start of each (each task's in start order), then the retry
    batches of those with no feasible start likewise.  Taken in turn, the tasks' first
    starts (their shaped guesses, the dearest in the shipped sequence) come first and their
    cheaper starts fill in behind, so that two workers finish together (bench/RESULTS.md,
    "One shaped guess for four tasks")."""
    work = [_MultiStart(library, task, options, n_random) for task in tasks]
    t_start = time.perf_counter()  # the starts' time, as docs/plan-file.md gives it
    while True:
        jobs = [(k, ms.pending[j]) for j in range(max(len(ms.pending) for ms in work))
                for k, ms in enumerate(work) if j < len(ms.pending)]
        if not jobs:
            break

        def solve(j):
            k, i = jobs[j]
            ms = work[k]
            return run_start(ms.problem, ms.relaxed, i, *ms.starts[i])

        if workers > 1 and len(jobs) > 1:
            runs = run_jobs(solve, [(work[k].spec, i, *work[k].starts[i]) for k, i in jobs],
                            workers, progress)
        else:
            runs = []
            for j in range(len(jobs)):
                runs.append(solve(j))
                if progress is not None:
                    progress(runs[-1])
        for (k, _), run in zip(jobs, runs):
            work[k].runs.append(run)
        for ms in work:
            ms.retry(ms.problem.opts["retry_batches"])
    elapsed = time.perf_counter() - t_start
    return [_best_plan(ms, elapsed if len(work) == 1 else None) for ms in work]


def _best_plan(ms: _MultiStart, elapsed) -> Plan:
    """The plan of a finished multi-start: its best re-checked start, or a failure naming
    what the closest start could not meet.  ``elapsed`` None: the task was planned with
    others, and its time is the sum of its starts'."""
    task, problem, runs = ms.task, ms.problem, ms.runs
    best = None
    for run in runs:  # the first of the lowest objectives among the feasible starts
        if run["feasible"] and (best is None or run["objective"] < best["objective"]):
            best = run
    solver = {"starts": len(runs), "feasible_starts": sum(r["feasible"] for r in runs),
              "batches": ms.batches,
              "time": sum(r["time"] for r in runs) if elapsed is None else elapsed,
              "iterations": int(sum(r["iterations"] for r in runs)),
              "evaluations": int(sum(r["evaluations"] for r in runs)),
              "runs": [{k: r[k] for k in ("start", "kind", "iterations", "evaluations",
                                          "time", "status", "message", "objective", "mu",
                                          "feasible")} for r in runs]}
    if best is None:
        closest = min(runs, key=lambda r: sum(v["violation"] / v["tolerance"]
                                              for v in r["check"]["violations"]))
        reasons = "; ".join(f"{v['constraint']} violated by {v['violation']:.3g} "
                            f"({v['unit']}, tolerance {v['tolerance']:g})"
                            for v in closest["check"]["violations"][:4])
        return Plan(task=task.name, success=False,
                    message=f"no feasible plan in {len(runs)} starts; closest start "
                            f"{closest['start']}: {reasons}",
                    solver=solver, check=closest["check"], spec=task_spec(task))
    solver.update(best_start=best["start"], best_iterations=best["iterations"],
                  best_evaluations=best["evaluations"], best_time=best["time"],
                  max_violation=max(v["violation"] / v["tolerance"]
                                    for v in best["check"]["worst"]) if best["check"][
                      "worst"] else 0.0)
    return build_plan(problem, best["z"], solver, best["check"])


def verify_plan(library: Library, plan: Plan, density: int = 4) -> dict:
    """Re-check a plan (e.g. one read from a file) without trusting anything it claims: the
    task is taken from the library, the solution (knots, durations, mu) is re-checked densely
    (:func:`dynmanip_core.recheck.recheck`), and the plan's sampled arm trajectory must be
    the one its solution defines (so a trajectory edited after solving is rejected).

    ``density`` (an int >= 4: the re-check's samples per planner sample interval, 4 its
    least) and the plan's solution are checked first: a ValueError / TypeError names what
    is wrong, rather than a re-check that reads a solution of the wrong shape (the knots
    the task's count, a duration > 0 for each of its phases and none other, a finite mu
    where the task leaves mu free; and a spec's start state, initial_theta with
    initial_dtheta)."""
    _check_library(library)
    if not isinstance(plan, Plan):
        raise TypeError(f"plan must be a Plan (e.g. Plan.load(path)), got "
                        f"{type(plan).__name__}")
    _check_int("density", density, 4, "re-check samples per planner sample interval")
    if plan.task not in library.tasks:
        raise KeyError(f"plan task {plan.task!r} is not a task of the library (sequences are "
                       f"verified part by part)")
    task = library.tasks[plan.task]
    task = _spec_start(plan, task)
    problem = ManipulationProblem(library.arm, library.objects[task.object], task)
    problem.add_defaults()
    if not plan.success or plan.arm is None:
        return {"feasible": False, "violations": [{"constraint": "plan", "violation": 1.0,
                                                   "unit": "-", "tolerance": 0.0}]}
    _check_solution(plan, problem)
    z = list(plan.knots) + [plan.durations[k] for k in problem.phase_keys]
    if problem.mu_free:
        z.append(plan.mu)
    z = np.asarray(z, dtype=float)
    result = recheck(problem, z, density=density)
    # the whole sampled arm trajectory (contact phases, brake and catch, hold) must be the
    # one the solution defines
    rebuilt = build_plan(problem, z, {}, result).arm
    if len(rebuilt.t) != len(plan.arm.t) or not np.allclose(rebuilt.t, plan.arm.t,
                                                            atol=1e-9):
        dev = float("inf")
    else:
        peak = library.arm.motor.peak_torque
        dev = float(max(np.max(np.abs(rebuilt.theta - plan.arm.theta)),
                        np.max(np.abs(rebuilt.dtheta - plan.arm.dtheta)) * 1e-2,
                        np.max(np.abs(rebuilt.ddtheta - plan.arm.ddtheta)) * 1e-3,
                        np.max(np.abs(rebuilt.effort - plan.arm.effort)) / peak))
    entry = {"constraint": "trajectory_matches_solution", "violation": dev, "unit": "angle",
             "tolerance": 1e-6}
    result["worst"] = [entry] + result["worst"]
    if dev > 1e-6:
        result["feasible"] = False
        result["violations"] = [entry] + result["violations"]
    return result


def _spec_start(plan: Plan, task: Task) -> Task:
    """``task`` started where the plan's spec says it starts (initial_theta and
    initial_dtheta, both or neither), or a ValueError naming the spec's field."""
    spec = plan.spec
    if not isinstance(spec, Mapping):
        raise TypeError(f"plan {plan.task!r}: spec must be a mapping (the task spec it "
                        f"solved), got {type(spec).__name__}")
    keys = ("initial_theta", "initial_dtheta")
    given = [k for k in keys if spec.get(k) is not None]
    if not given:
        return task
    if len(given) == 1:
        missing = keys[1 - keys.index(given[0])]
        raise ValueError(f"plan {plan.task!r}: spec gives {given[0]} "
                         f"{spec[given[0]]!r} but no {missing} (a start state needs both)")
    for k in keys:
        v = spec[k]
        if not is_real(v) or not math.isfinite(v):
            raise ValueError(f"plan {plan.task!r}: spec {k} must be a finite number, got "
                             f"{v!r}")
    try:
        return apply_overrides(task, {k: spec[k] for k in keys})
    except ValueError as exc:
        raise ValueError(f"plan {plan.task!r}: its spec's start state does not fit the "
                         f"library's task: {exc}") from None


def _check_solution(plan: Plan, problem: ManipulationProblem):
    """Raise a ValueError / TypeError naming the field of ``plan``'s solution (knots,
    durations, mu) that does not fit ``problem``'s task: K finite knots, a finite duration
    > 0 for each phase and none other, and a finite mu if the task leaves mu free."""
    name = plan.task
    K = problem.K
    knots = plan.knots
    if isinstance(knots, (str, bytes, Mapping)) or not hasattr(knots, "__len__"):
        raise TypeError(f"plan {name!r}: knots must be a list of {K} numbers, got "
                        f"{type(knots).__name__}")
    if len(knots) != K:
        raise ValueError(f"plan {name!r}: expected {K} knots (task {problem.task.name!r} has "
                         f"knots: {K}), got {len(knots)}")
    for i, c in enumerate(knots):
        if not is_real(c):
            raise TypeError(f"plan {name!r}: knots[{i}] must be a number, got {c!r}")
        if not math.isfinite(c):
            raise ValueError(f"plan {name!r}: knots[{i}] must be finite, got {float(c)!r}")
    durations = plan.durations
    if not isinstance(durations, Mapping):
        raise TypeError(f"plan {name!r}: durations must be a mapping of phase -> duration "
                        f"(s), got {type(durations).__name__}")
    keys = problem.phase_keys
    missing = [k for k in keys if k not in durations]
    extra = [k for k in durations if k not in keys]
    if missing or extra:
        raise ValueError(f"plan {name!r}: durations must give exactly the task's phases "
                         f"{', '.join(keys)}; "
                         + "; ".join(p for p in (
                             f"missing {', '.join(map(repr, missing))}" if missing else "",
                             f"unknown {', '.join(map(repr, extra))}" if extra else "") if p)
                         + f" (got {dict(durations)!r})")
    for k in keys:
        d = durations[k]
        if not is_real(d):
            raise TypeError(f"plan {name!r}: durations[{k!r}] must be a number (s), got {d!r}")
        if not (math.isfinite(d) and d > 0):
            raise ValueError(f"plan {name!r}: durations[{k!r}] must be a finite duration > 0 "
                             f"(s), got {float(d)!r}")
    if problem.mu_free:
        mu = plan.mu
        if not is_real(mu):
            raise TypeError(f"plan {name!r}: mu must be a number (the task leaves mu free), "
                            f"got {mu!r}")
        if not math.isfinite(mu):
            raise ValueError(f"plan {name!r}: mu must be finite (the task leaves mu free), "
                             f"got {float(mu)!r}")


def task_spec(task: Task) -> dict:
    def plain(x):
        if dataclasses.is_dataclass(x):
            d = {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
            d["type"] = type(x).__name__
            return d
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, np.ndarray):
            return x.tolist()
        return x
    return plain(task)


# -------------------------------------------------------------------------- plan building
def build_plan(problem: ManipulationProblem, z, solver: dict, check: dict) -> Plan:
    """Sample the solution finely: the arm trajectory with feed-forward torque and phase,
    and the predicted object trajectory; the settled goal pose."""
    task, arm, obj = problem.task, problem.arm, problem.obj
    knots, dur, mu = problem.unpack(z)
    T = float(sum(dur[k] for k in problem.contact_phases))
    spline = UniformCubicBSpline(task.knots)
    surf = problem.surface
    t_all, th_all, dth_all, ddth_all, tau_all, phase_all = [], [], [], [], [], []
    o = {k: [] for k in ("t", "x", "y", "phi", "dx", "dy", "dphi", "mode")}
    phases = []
    start = 0.0
    release = None
    for key in problem.contact_phases:
        d = float(dur[key])
        n = max(2, int(math.ceil(d / SAMPLE_DT)) + 1)
        t = start + np.linspace(0.0, d, n)
        if t_all:
            t = t[1:]
        th, dth, ddth = spline.evaluate(knots, T, t)
        if key == "roll":
            r = problem.roll
            geom = RollGeometry.make(obj, surf, r["vertex"], r["s"])
            N = 2 * (n - 1)
            u_half = np.stack(spline.evaluate(knots, T, start + np.linspace(0.0, d, 2 * N + 1)),
                              -1)
            y = integrate_roll(geom, u_half, d / N, (r["psi0"], 0.0))[::2]
            if len(t) < len(y):
                y = y[1:]
            psi, dpsi = y[:, 0], y[:, 1]
            dyn = roll_dynamics(geom, th, dth, ddth, psi, dpsi)
            R = rot(th)
            cm_L = geom.cm_L(psi)
            x = np.einsum("nij,nj->ni", R, cm_L)
            F_W = np.einsum("nij,nj->ni", R, dyn["F_L"])
            tau_obj = object_torque(x, F_W, obj.inertia * dyn["alpha"])
            w = dth + dpsi
            r_W = np.einsum("nij,nj->ni", R, dyn["r_L"])
            vP = point_velocity(th, dth, geom.P)
            v = vP - w[:, None] * np.stack([-r_W[:, 1], r_W[:, 0]], -1)
            phi = th + geom.beta + psi
            release = ("roll", th[-1], dth[-1], psi[-1], dpsi[-1], geom)
            mode = "roll"
        else:
            g = problem.geom[key]
            c = g["c_L"]
            x = point_position(th, c)
            a = point_acceleration(th, dth, ddth, c)
            F_W = obj.mass * (a - np.array([0.0, -GRAVITY]))
            tau_obj = object_torque(x, F_W, obj.inertia * ddth)
            v = point_velocity(th, dth, c)
            phi = th + g["phi_L"]
            w = dth
            release = ("grasp", th[-1], dth[-1], g)
            mode = "grasp"
        tau = inverse_dynamics(arm, dth, ddth, tau_obj)
        t_all.append(t), th_all.append(th), dth_all.append(dth), ddth_all.append(ddth)
        tau_all.append(tau)
        phase_all += [key] * len(t)
        o["t"].append(t), o["x"].append(x[:, 0]), o["y"].append(x[:, 1]), o["phi"].append(phi)
        o["dx"].append(v[:, 0]), o["dy"].append(v[:, 1]), o["dphi"].append(w)
        o["mode"] += [mode] * len(t)
        phases.append({"name": key, "mode": mode, "start": start, "end": start + d,
                       "surface": surf.name})
        start += d

    goal = {}
    if problem.has_flight:
        tf = float(dur["flight"])
        th_r, dth_r = release[1], release[2]
        x0, v0, phi0, w0 = release_state(release)
        n = max(2, int(math.ceil(tf / SAMPLE_DT)) + 1)
        ts = np.linspace(0.0, tf, n)[1:]
        A = problem.opts["brake_fraction"] * arm.motor.peak_torque / arm.inertia
        # the arm brakes bang-bang to the catching angle, or without a catch to rest at its
        # stopping point
        target = (problem.catch["theta"] if problem.catch is not None
                  else th_r + dth_r * abs(dth_r) / (2 * A))
        t_bb, t_switch, _ = bang_bang(th_r, dth_r, target, A)
        steps = [b for b in (0.0, t_switch, t_bb) if 0.0 <= b < tf - BREAK_DT]
        ts = grid_with_steps(ts, [b + BREAK_DT for b in steps] + [b for b in steps if b > 0])
        th, dth, ddth = bang_bang_profile(th_r, dth_r, target, A, ts)
        tau = inverse_dynamics(arm, dth, ddth, 0.0)
        t_all.append(T + ts), th_all.append(th), dth_all.append(dth), ddth_all.append(ddth)
        tau_all.append(tau)
        phase_all += ["flight"] * len(ts)
        xs, vs, phis, ws = flight_state(x0, v0, phi0, w0, ts)
        o["t"].append(T + ts), o["x"].append(xs[:, 0]), o["y"].append(xs[:, 1])
        o["phi"].append(phis), o["dx"].append(vs[:, 0]), o["dy"].append(vs[:, 1])
        o["dphi"].append(ws)
        o["mode"] += ["flight"] * len(ts)
        phases.append({"name": "flight", "mode": "flight", "start": T, "end": T + tf})
        end = T + tf
        if problem.catch is not None:
            cg = task.goal
            cs = arm.surface(cg.surface)
            settle, side = settle_angle(obj, cg.vertex, cg.psi)
            c_L, phi_L = pose_on_surface(cs, obj.vertex(cg.vertex), cg.s, settle)
            xg = rot(cg.theta) @ c_L
            edge = cg.vertex if side == "lo" else (cg.vertex - 1) % obj.n_vertices
            s_edge = cg.s if side == "lo" else cg.s - obj.edge_length(edge)
            goal = {"pose": [float(xg[0]), float(xg[1]), float(cg.theta + phi_L)],
                    "theta": float(cg.theta),
                    "contact": {"surface": cs.name, "edge": int(edge), "s": float(s_edge)},
                    "touchdown": {"t": end, "x": float(xs[-1, 0]), "y": float(xs[-1, 1]),
                                  "phi": float(phis[-1])}}
        else:
            goal = {"pose": [float(xs[-1, 0]), float(xs[-1, 1]), float(phis[-1])],
                    "state": dict(problem.goal_values)}
        th_end = float(th[-1])
    else:
        end = T
        g = problem.geom[problem.contact_phases[-1]]
        th_end = float(th_all[-1][-1])
        xg = rot(th_end) @ g["c_L"]
        goal = {"pose": [float(xg[0]), float(xg[1]), float(th_end + g["phi_L"])],
                "theta": th_end,
                "contact": {"surface": surf.name, "edge": int(g["edge"]), "s": float(g["s"])}}
    # hold at rest
    th_hold = float(np.concatenate(th_all)[-1])
    th_hold = th_end
    ts = end + np.arange(1, int(HOLD / SAMPLE_DT) + 1) * SAMPLE_DT
    t_all.append(ts), th_all.append(np.full_like(ts, th_hold))
    dth_all.append(np.zeros_like(ts)), ddth_all.append(np.zeros_like(ts))
    # holding at rest, the motor carries the object's weight: at its last contact pose, or
    # at the caught pose after a catch (nothing after a flight to a free goal state)
    tau_hold = np.zeros_like(ts)
    weight = np.tile([0.0, obj.mass * GRAVITY], (len(ts), 1))
    if not problem.has_flight:
        g = problem.geom[problem.contact_phases[-1]]
        x = point_position(np.full_like(ts, th_hold), g["c_L"])
        tau_hold = object_torque(x, weight, 0.0)
    elif problem.catch is not None:
        x = np.tile(goal["pose"][:2], (len(ts), 1))
        tau_hold = object_torque(x, weight, 0.0)
    tau_all.append(tau_hold)
    phase_all += ["hold"] * len(ts)
    arm_traj = ArmTrajectory(np.concatenate(t_all), np.concatenate(th_all),
                             np.concatenate(dth_all), np.concatenate(ddth_all),
                             np.concatenate(tau_all), phase_all)
    obj_traj = ObjectTrajectory(**{k: np.concatenate(o[k]) for k in o if k != "mode"},
                                mode=o["mode"])
    phases.append({"name": "hold", "mode": "rest", "start": end, "end": end + HOLD})
    goal["settle_after"] = end
    return Plan(task=task.name, success=True,
                message=f"planned: mu {float(mu):.4f}, {len(problem.blocks)} constraint "
                        f"blocks, re-check worst "
                        f"{check['worst'][0]['constraint'] if check['worst'] else '-'}",
                mu=float(mu), knots=list(map(float, knots)),
                durations={k: float(v) for k, v in dur.items()}, phases=phases,
                solver=solver, check=check, arm=arm_traj, object=obj_traj,
                spec=task_spec(task), goal=goal)


# ------------------------------------------------------------------------------ sequences
def carry_trajectory(arm, obj, contact_geom, theta_a, theta_b, duration, t0):
    """Static-equilibrium carry: a minimum-jerk move from theta_a to theta_b."""
    n = max(2, int(math.ceil(duration / SAMPLE_DT)) + 1)
    s = np.linspace(0.0, 1.0, n)
    d = theta_b - theta_a
    th = theta_a + d * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    dth = d * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration
    ddth = d * (60 * s - 180 * s ** 2 + 120 * s ** 3) / duration ** 2
    return t0 + s * duration, th, dth, ddth


def _joined(chunks, chunk):
    """``chunk`` (t, theta, dtheta, ddtheta, effort, phase) to follow ``chunks``: its first
    sample is the previous chunk's last (the same instant and arm state).  Where the
    acceleration steps there (a carry ending at rest and a primitive starting to accelerate
    from rest), the first sample is kept as the step's second side, BREAK_DT later (the
    state carried on by its own acceleration), as the planner samples the steps inside a
    primitive; elsewhere it is dropped."""
    if not chunks:
        return chunk
    t, th, dth, ddth, tau, phase = chunk
    if abs(ddth[0] - chunks[-1][3][-1]) <= 1e-9 and abs(tau[0] - chunks[-1][4][-1]) <= 1e-9:
        return tuple(c[1:] for c in (t, th, dth, ddth, tau)) + (phase[1:],)
    h = BREAK_DT
    t, th, dth = (np.array(c, dtype=float) for c in (t, th, dth))
    t[0] += h
    th[0] += dth[0] * h + 0.5 * ddth[0] * h * h
    dth[0] += ddth[0] * h
    return t, th, dth, ddth, tau, phase


def plan_sequence(library: Library, seq, progress=None, n_random: int | None = None,
                  options: dict | None = None, workers: int = 1) -> Plan:
    """Plan a composed task: each primitive starts where the previous one ended, glued by
    static-equilibrium carries (minimum-jerk moves, checked against the grasp cone).

    A primitive after a carry starts at rest at the carry's angle, whatever the primitive
    before it did, so such primitives (and the first) are planned together
    (:func:`_plan_tasks`: with ``workers`` > 1 their starts share the helpers); one that
    follows another primitive directly is planned once that one's plan gives its start.
    The plans are those of planning step by step, to the last bit.  The arguments are
    checked as :func:`plan` checks them; ``seq`` must be a Sequence record."""
    from .contact import edge_contact, grasp_margins
    _check_library(library)
    if not isinstance(seq, Sequence):
        raise TypeError(f"plan_sequence needs a Sequence record (e.g. library.sequences"
                        f"['demo']), got {type(seq).__name__} {seq!r}")
    n_random = _check_request(n_random, options, workers, progress)
    obj = library.objects[seq.object]
    arm = library.arm
    steps = list(seq.steps)
    for i, step in enumerate(steps):
        if isinstance(step, Carry):
            if not any(isinstance(s, str) for s in steps[:i]):
                raise ValueError(f"sequence {seq.name!r}: step {i} is a carry before any task")
        elif library.tasks[step].object != seq.object:
            raise ValueError(f"sequence {seq.name!r}: task {step!r} uses object "
                             f"{library.tasks[step].object!r}, the sequence {seq.object!r}")
    t_start = time.perf_counter()
    plans: dict = {}  # step index -> its plan
    while True:
        ready = []  # the primitives whose start is known: (step index, task)
        for i, step in enumerate(steps):
            if isinstance(step, Carry) or i in plans:
                continue
            before = steps[i - 1] if i else None
            if before is None:
                ov = {}
            elif isinstance(before, Carry):
                ov = {"initial_theta": float(before.theta), "initial_dtheta": 0.0}
            elif i - 1 in plans and plans[i - 1].success:
                ov = {"initial_theta": float(plans[i - 1].goal["theta"]),
                      "initial_dtheta": 0.0}
            else:
                continue  # after a primitive not yet planned, or one that failed
            ready.append((i, apply_overrides(library.tasks[step], ov)))
        if not ready:
            break
        with threadpool_limits(limits=1, user_api="blas"):  # as plan_task pins it
            done = _plan_tasks(library, [task for _, task in ready], progress, n_random,
                               options, workers)
        plans.update((i, p) for (i, _), p in zip(ready, done))
    elapsed = time.perf_counter() - t_start

    parts = []
    theta = None
    contact = None
    t_offset = 0.0
    arm_chunks, obj_chunks, phases = [], [], []
    iters = sum(p.solver.get("iterations", 0) for p in plans.values())
    evals = sum(p.solver.get("evaluations", 0) for p in plans.values())
    mus = []
    for i, step in enumerate(steps):
        if isinstance(step, Carry):
            surf = arm.surface(contact.surface)
            ec = edge_contact(obj, surf, contact.edge, contact.s)
            t, th, dth, ddth = carry_trajectory(arm, obj, ec, theta, step.theta, step.duration,
                                                t_offset)
            x = point_position(th, ec["c_L"])
            a = point_acceleration(th, dth, ddth, ec["c_L"])
            F_W = obj.mass * (a - np.array([0.0, -GRAVITY]))
            F_S = np.einsum("nji,nj->ni", rot(th + surf.angle), F_W)
            need = np.max(np.abs(F_S[:, 0]) / np.maximum(F_S[:, 1], 1e-12))
            margins = grasp_margins(F_S, obj.inertia * ddth, ec["q1"], ec["length"], 10.0)
            if np.min(margins[:, :2]) < 0:
                return Plan(task=seq.name, success=False,
                            message=f"carry {i} to theta {step.theta:.3f} rad tips the object "
                                    f"off edge {contact.edge}", parts=parts)
            mus.append(float(need))
            tau = inverse_dynamics(arm, dth, ddth, object_torque(x, F_W, obj.inertia * ddth))
            v = point_velocity(th, dth, ec["c_L"])
            # the carry's first sample is the previous step's last one
            arm_chunks.append(_joined(arm_chunks, (t, th, dth, ddth, tau,
                                                   [f"carry{i}"] * len(t))))
            obj_chunks.append((t, x[:, 0], x[:, 1], th + ec["phi_L"], v[:, 0], v[:, 1], dth,
                               ["grasp"] * len(t)))
            phases.append({"name": f"carry{i}", "mode": "grasp", "start": t[0], "end": t[-1],
                           "surface": surf.name})
            parts.append(f"carry({step.theta:.3f})")
            t_offset = float(t[-1])
            theta = step.theta
            continue
        task = library.tasks[step]
        if contact is not None:
            if task.contact.kind != "line" or task.contact.surface != contact.surface \
                    or task.contact.edge != contact.edge \
                    or abs(task.contact.s - contact.s) > 1e-6:
                raise ValueError(f"sequence {seq.name!r}: task {step!r} starts with "
                                 f"{task.contact}, but the previous step ends with {contact}")
        p = plans[i]
        parts.append(step)
        if not p.success:
            return Plan(task=seq.name, success=False,
                        message=f"step {i} ({step}) failed: {p.message}", parts=parts,
                        solver={"time": elapsed, "iterations": iters,
                                "evaluations": evals})
        mus.append(p.mu)
        # append the primitive without its hold, shifted in time
        a = p.arm
        keep = np.array([ph != "hold" for ph in a.phase])
        if i == len(steps) - 1:
            keep[:] = True
        sel = np.nonzero(keep)[0]
        arm_chunks.append(_joined(arm_chunks, (
            a.t[sel] + t_offset, a.theta[sel], a.dtheta[sel], a.ddtheta[sel], a.effort[sel],
            [f"{step}:{a.phase[j]}" for j in sel])))
        ob = p.object
        obj_chunks.append((ob.t + t_offset, ob.x, ob.y, ob.phi, ob.dx, ob.dy, ob.dphi,
                           ob.mode))
        for ph in p.phases:
            if ph["name"] != "hold" or i == len(steps) - 1:
                phases.append({**ph, "name": f"{step}:{ph['name']}",
                               "start": ph["start"] + t_offset, "end": ph["end"] + t_offset})
        t_offset += p.goal["settle_after"]
        theta = p.goal["theta"]
        gc = p.goal["contact"]
        contact = Contact(surface=gc["surface"], s=gc["s"], edge=gc["edge"])
        goal = p.goal
    primitives = [plans[i] for i in sorted(plans)]
    arm_traj = ArmTrajectory(*[np.concatenate([c[k] for c in arm_chunks]) for k in range(5)],
                             phase=sum((c[5] for c in arm_chunks), []))
    # object samples may overlap at phase joints; keep increasing times
    ot = np.concatenate([c[0] for c in obj_chunks])
    order = np.concatenate([[True], np.diff(ot) > 0])
    obj_traj = ObjectTrajectory(*[np.concatenate([c[k] for c in obj_chunks])[order]
                                  for k in range(7)],
                                mode=[m for m, keep in zip(sum((c[7] for c in obj_chunks), []),
                                                           order) if keep])
    goal = dict(goal)
    goal["settle_after"] = t_offset
    return Plan(task=seq.name, success=True,
                message=f"planned {len(primitives)} primitives and "
                        f"{len(parts) - len(primitives)} carries",
                mu=float(max(mus)), phases=phases,
                solver={"time": elapsed, "iterations": iters, "evaluations": evals,
                        "primitives": [{"task": q.task, "mu": q.mu, "time": q.solver["time"],
                                        "iterations": q.solver["iterations"]}
                                       for q in primitives]},
                check={"feasible": all(q.check.get("feasible") for q in primitives),
                       "parts": [q.check for q in primitives]},
                arm=arm_traj, object=obj_traj, spec={"sequence": seq.name,
                                                     "steps": [str(s) for s in steps]},
                goal=goal, parts=parts)
