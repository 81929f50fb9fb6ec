"""The nonlinear program of Lynch and Mason's planner (paper section 5.1).

Design vector z = (knots c_0..c_{K-1}, phase durations, mu if free).  The contact phases
(g1, roll, g2) share one uniform cubic B-spline theta(t) on [0, T], T = sum of their
durations; a flight phase adds its duration t_flight.  Constraints are blocks added with
``add_*`` methods; each returns a :class:`Block` handle (name, kind, size, scale) so that a
solve can report *which* constraint failed and by how much.  Every block is written as
values scaled to order one, ``>= 0`` for inequalities and ``= 0`` for equalities.

Derivatives are exact:

* through the B-spline in closed form: d theta^(k)(t_j)/dz = B_k(t_j) dc
  + theta^(k+1) dt_j/dz - ((t_j/T) theta^(k+1) + k theta^(k)/T) dT/dz;
* through the RK4 roll integration by its discrete forward sensitivities
  (:func:`dynmanip_core.roll.integrate_roll`);
* through each per-sample function of a handful of scalars (the arm state, psi, mu, the
  release state) by complex-step differentiation, which is exact to rounding because no
  difference is taken (f'(x) = Im f(x + i h) / h with h = 1e-30).  The grasp, roll and
  roll-landing functions run compiled (numba, :mod:`dynmanip_core._sample_numba`), with the
  numbers of their numpy reference functions and :func:`complex_step` to the last bit
  (``COMPILED_SAMPLES``); so does the flight block's function of the release state
  (:mod:`dynmanip_core._flight_numba`).

One evaluation computes every block at an iterate and is memoised, so objective,
constraints and their Jacobians share it.  Where a solver asks for values alone (SLSQP's
line search, the restoration's residual), ``constraint_values(z, kind, jac=False)`` and
``objective_value`` skip the Jacobians: the blocks evaluate only the first complex-step copy
(whose real parts are the values) and the iterate leaves out its derivative entries (the
RK4 sensitivities above all) until something uses them.  The values are the same to the
last bit either way.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from .bspline import UniformCubicBSpline
from .compiled import kernels
from .config import check_planner_option, phase_keys
from .contact import edge_contact, flush_angle, pose_on_surface, roll_bounds
from .model import GRAVITY, Arm, CatchGoal, RigidObject, StateGoal, Task
from . import roll as roll_module  # its classes looked up at use (tests patch them)
from .slsqp import BACKENDS as SLSQP_BACKENDS  # planner option slsqp

CS_H = 1e-30
#: evaluate the grasp, roll and roll-landing blocks' per-sample mechanics with the compiled
#: kernels of :mod:`dynmanip_core._sample_numba` (False: with their numpy reference functions
#: and :func:`complex_step`; the same numbers to the last bit, test/test_sample_kernels.py)
COMPILED_SAMPLES = True
NO_PSI = np.zeros((0, 0))  # chain_partials' roll derivatives for a block without a roll
SETTLE_FRACTIONS = tuple(np.linspace(0.0, 0.999, 9)[1:])  # of the way to the flush edge
DEFAULT_DURATIONS = {"g1": (0.05, 1.5), "roll": (0.03, 1.0), "g2": (0.05, 1.5),
                     "flight": (0.08, 1.2)}

# ---------------------------------------------------------------------------------------
# Planner options: one defaults table, unknown keys refused (STYLE item 7).
PLANNER_DEFAULTS = {
    "torque_fraction": 0.9,  # plan within this fraction of the peak torque
    "speed_fraction": 0.95,  # ... and of the speed limit
    "brake_fraction": 0.8,  # bang-bang acceleration: this fraction of the peak torque / J
    "catch_margin": 0.05,  # s: the arm is at rest this long before the object lands
    "position_scale": 0.1,  # m: scale of goal position residuals
    "impact_scale": 1.0,  # m/s: scale of the impact velocity objective
    "clearance_scale": 0.05,  # m
    "cone_margin": 0.01,  # m g: contact forces keep this far inside the cone at samples, so
    #                      the cone also holds between them (the re-check samples 4x denser)
    "roll_substeps": 4,  # RK4 steps of the roll per sample interval
    "roll_rows_per_sample": 2,  # roll constraint rows per sample interval (its forces change
    #                             fast); must divide roll_substeps
    "friction_reserve": 0.02,  # friction rows use mu (1 - this): the reported mu keeps 2 %
    #                            in hand, so small model differences do not slip at once
    "tip_margin": 0.03,  # m g: the same for the end normal forces of a line contact, which
    #                     no friction margin protects (their sign alone decides a tip)
    "catch_impact": True,  # model the touchdown (impact, pivot, settling) of a catch
    "touchdown_restore": True,  # a catch's second stage (the whole problem, from where its
    #                             first stage ended) begins with a restoration (True) or with
    #                             SLSQP at once (False); docs/design-notes.md, "Robust SQP"
    "tip_on_margin": 0.2,  # a roll's landing: after the far vertex's impact the object's
    #                        kinetic energy stays below (1 - this) of the energy barrier to
    #                        tip on over that vertex (the row models the arm's motion at the
    #                        landing instant alone, hence a wide margin)
    "roll_exact_onset": False,  # a roll begins exactly as the lifting end's normal force
    #                              reaches zero (an equality at the last sample of g1)
    "handover_ramp": 1,  # sample intervals over which tip_margin falls to 0 at a handover
    #                      between a grasp and a roll (1: all of it at the handover's sample
    #                      alone); docs/design-notes.md, "The tip margin at a handover"
    "roll_min_rate": 0.0,  # rad/s (0: off): a roll turns at least this fast relative to the
    #                       arm once it is roll_rate_ramp into the roll, so it crosses its
    #                       tipping point (CM over the pivot) decisively rather than hanging
    #                       near that unstable balance, where small errors grow
    "roll_rate_ramp": 0.25,  # s: the least rate rises from 0 over this time, quadratically
    #                          (a roll that starts exactly at its onset starts from rest with
    #                          zero angular acceleration)
    "maxiter": 150,
    "ftol": 1e-10,
    "stall_iterations": 30,  # an SLSQP run stops when it has made no progress for this many
    #                          iterations (maxiter or more: not before maxiter): with a
    #                          feasible iterate, the best feasible objective fell by at most
    #                          stall_ftol (relative); without one, the least NLP violation
    #                          fell by less than stall_violation (relative).  Runs that
    #                          wander cost the multi-start most of its time
    #                          (docs/design-notes.md, "Robust SQP")
    "feasible_stall_iterations": 0,  # the window of the first rule (a feasible iterate in
    #                          hand) alone; 0: stall_iterations
    "random_starts": 4,  # seeded random starts after the task-shaped guesses (a request's
    #                      n_random, where given, overrides it); docs/design-notes.md,
    #                      "Random starts per task"
    "guesses": None,  # the shaped guesses a multi-start begins with, by name (None: every
    #                   one of the task's kind, SHAPED_GUESSES); docs/design-notes.md,
    #                   "Shaped guesses per task"
    "retry_batches": 1,  # when no start of a multi-start is feasible, up to this many more
    #                      batches of random_starts random starts each (the next draws of
    #                      the same seeded stream) and a jittered copy of each shaped
    #                      guess, until one is (0: none)
    "retry_jitter": 1e-3,  # a retry batch's copies of the shaped guesses: each entry scaled
    #                        by (1 + this N(0, 1)), seeded (0: no copies)
    "stall_ftol": 1e-6,
    "stall_violation": 0.01,
    "restore_rounds": 2,  # rounds of a start: restoration then SLSQP, again from where an
    #                       SLSQP run ends infeasible (docs/design-notes.md, "Robust SQP")
    "restore_max_nfev": 60,  # residual evaluations of one restoration's least squares at most
    "restore_stall_iterations": 0,  # a restoration also ends when its cost has fallen by less
    #                                 than stall_violation (relative) in this many steps
    #                                 (0: off)
    "slsqp": "scipy",  # who runs SLSQP's iteration: "scipy" (scipy's compiled routine, the
    #                    shipped plans' path), "numba" (dynmanip_core._slsqp_numba: the same
    #                    algorithm, its QP subproblems several times faster, rounded
    #                    otherwise) or "minimize" (scipy.optimize.minimize itself);
    #                    docs/design-notes.md, "Two SLSQPs"
    "restore_tol": None,  # stop the feasibility restoration once every NLP row is within
    #                       this (None: the least squares runs to its own convergence;
    #                       1e-6, SLSQP's feasible tolerance, saves evaluations but changes
    #                       plans, and gains little: README "Known gaps")
}


# What each planner option's value may be, from what the planner does with it; one table
# for a task's `planner:` in tasks.yaml, `dynmanip plan --option` and check_options (all
# checked by dynmanip_core.config.check_planner_option).  ("real", lo, hi, lo_open, hi_open):
# a finite number in that interval (hi inf: no upper bound); ("int", minimum); ("bool",);
# ("choice", values); ("real_or_none", ...): a number as "real", or None; ("names_or_none",):
# a non-empty list of distinct strings, or None.
PLANNER_RANGES = {
    # tau_lim = torque_fraction peak - coulomb, vmax = speed_fraction max_speed, the catch's
    # brake A = brake_fraction peak / J: a fraction of a limit, above 0 (0 allows no motion,
    # or divides by 0) and at most 1 (beyond it the plan leaves the motor's limits)
    "torque_fraction": ("real", 0.0, 1.0, True, False),
    "speed_fraction": ("real", 0.0, 1.0, True, False),
    "brake_fraction": ("real", 0.0, 1.0, True, False),
    "catch_margin": ("real", 0.0, np.inf, False, True),  # s
    # residuals are divided by these scales
    "position_scale": ("real", 0.0, np.inf, True, True),
    "impact_scale": ("real", 0.0, np.inf, True, True),
    "clearance_scale": ("real", 0.0, np.inf, True, True),
    "cone_margin": ("real", 0.0, np.inf, False, True),  # m g
    "roll_substeps": ("int", 1),
    "roll_rows_per_sample": ("int", 1),  # and it must divide roll_substeps
    # friction rows use mu (1 - friction_reserve): 1 leaves no friction at all
    "friction_reserve": ("real", 0.0, 1.0, False, True),
    "tip_margin": ("real", 0.0, np.inf, False, True),  # m g
    "catch_impact": ("bool",),
    "touchdown_restore": ("bool",),
    # the landing keeps the energy below (1 - tip_on_margin) of the barrier: 1 allows none
    "tip_on_margin": ("real", 0.0, 1.0, False, True),
    "roll_exact_onset": ("bool",),
    "handover_ramp": ("int", 1),
    "roll_min_rate": ("real", 0.0, np.inf, False, True),  # rad/s, 0: off
    "roll_rate_ramp": ("real", 0.0, np.inf, True, True),  # s, divides the time into the roll
    "maxiter": ("int", 1),
    # SLSQP's accuracy; its feasibility tolerance is 10 ftol: 0 never converges
    "ftol": ("real", 0.0, np.inf, True, True),
    "stall_iterations": ("int", 1),
    "feasible_stall_iterations": ("int", 0),  # 0: stall_iterations
    "random_starts": ("int", 0),
    "guesses": ("names_or_none",),  # a non-empty list of distinct names, or None: all
    "retry_batches": ("int", 0),
    "retry_jitter": ("real", 0.0, np.inf, False, True),  # relative, 0: no jittered copies
    "stall_ftol": ("real", 0.0, np.inf, False, True),  # relative
    # "fell by less than this fraction": 1 or more would call every run stalled
    "stall_violation": ("real", 0.0, 1.0, False, True),
    "restore_rounds": ("int", 1),
    "restore_max_nfev": ("int", 1),
    "restore_stall_iterations": ("int", 0),  # 0: off
    "slsqp": ("choice", SLSQP_BACKENDS),
    "restore_tol": ("real_or_none", 0.0, np.inf, False, True),  # None: off
}


def roll_rows_problem(opts: dict) -> str | None:
    """Why the options' roll_rows_per_sample and roll_substeps do not go together, or None:
    the roll's constraint rows fall on its RK4 steps, so the rows per sample interval must
    divide the steps per sample interval."""
    rows, sub = opts["roll_rows_per_sample"], opts["roll_substeps"]
    if sub % rows:
        return (f"{rows} does not divide roll_substeps {sub} (the roll's rows fall on its "
                f"RK4 steps: use a divisor of {sub})")
    return None


def check_options(options: dict | None) -> dict:
    """The planner options: PLANNER_DEFAULTS with ``options`` over them, each checked against
    PLANNER_RANGES (its type and range; the values themselves are kept as given).  Raises
    ValueError naming the option."""
    opts = dict(PLANNER_DEFAULTS)
    for key, value in (options or {}).items():
        if key not in PLANNER_DEFAULTS:
            raise ValueError(f"unknown planner option {key!r}; known: "
                             f"{', '.join(sorted(PLANNER_DEFAULTS))}")
        opts[key] = value
    if opts["slsqp"] not in SLSQP_BACKENDS:
        raise ValueError(f"planner option slsqp must be one of {', '.join(SLSQP_BACKENDS)}; "
                         f"got {opts['slsqp']!r}")
    for key, value in (options or {}).items():
        check_planner_option(key, value)
    problem = roll_rows_problem(opts)
    if problem is not None:
        raise ValueError(f"planner option roll_rows_per_sample: {problem}")
    return opts


def complex_step(fun, inputs, n_out_axis_first=True, values_only=False):
    """Values and partial derivatives of a vectorised function of several scalar inputs.

    ``fun(*inputs)`` -> array (m, ...) broadcasting over the inputs' shape; inputs are
    arrays of equal shape S.  Returns (values (m, *S), partials (m, *S, k)), or (values,
    None) if ``values_only``: then only the first perturbed copy is evaluated, whose real
    parts are the values in both cases.
    """
    k = len(inputs)
    nk = 1 if values_only else k
    stacked = []
    for i, x in enumerate(inputs):
        x = np.asarray(x)
        stacked.append(x[None] + _perturbation(nk, i, x.shape))  # (as a complex sum)
    out = np.asarray(fun(*stacked))  # (m, k, *S)
    values = out[:, 0].real
    if values_only:
        return values, None
    partials = np.moveaxis(out.imag / CS_H, 1, -1)
    return values, partials


_PERTURBATIONS: dict = {}
def warm_up():
    """Load the planner's compiled kernels now: those of the grasp, roll and roll-landing
    blocks (:mod:`dynmanip_core._sample_numba`) for every type signature the NLP passes
    them, and the roll's RK4 (:func:`dynmanip_core.roll.warm_up`), from numba's cache or by
    compiling them (once per machine and source change), so that the first evaluation of a
    process costs no more than the next; and the flight block's (:func:`warm_up_flight`).
    The planner's worker process calls it as it starts, before the first request."""
    from .roll import warm_up as warm_up_roll
    warm_up_roll()
    warm_up_flight()
    k = kernels("_sample_numba")
    u = np.ones((4, 7))[:3]  # a grasp's arm samples: rows of (4, m), C-contiguous
    y = np.ones((4, 2))  # the roll's states from RK4, psi and dpsi its strided columns
    vl, verts, obst = np.ones(4), np.ones((4, 2)), np.ones((1, 8))
    for full in (False, True):
        for uu in (u, u[:, -1:]):  # a grasp phase; the roll onset, its last sample (a view)
            k.grasp_rows(uu, 1.0, np.ones(len(k.GRASP_PARAMS)), vl, vl, obst, CS_H, full)
        k.roll_rows(u[:, ::2], y[:, 0], y[:, 1], 1.0, np.ones(len(k.ROLL_PARAMS)), verts,
                    obst, CS_H, full)  # the roll's samples: every other half-step, views
        k.landing_rows(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, np.ones(len(k.LANDING_PARAMS)), CS_H,
                       full)
    # the Jacobians' chain rule: the partials a transposed view; a grasp's du contiguous,
    # the roll's du and psi derivatives strided views of the RK4 half-step grid
    parts = np.ones((6, 4, 3)).transpose(0, 2, 1)
    k.chain_partials(parts, np.ones((3, 3, 5)), NO_PSI, NO_PSI, 4)
    grid = np.ones((3, 6, 5))[:, ::2]
    k.chain_partials_kept(parts, grid, grid[0], grid[1], -1, np.ones((6, 3), dtype=bool))


def _perturbation(nk, i, shape):
    """The complex step of input i among nk perturbed copies: (nk, *shape) complex zeros
    with i h in copy i (if i < nk).  Memoised (the planner's few shapes); read-only."""
    key = (nk, i, shape)
    pert = _PERTURBATIONS.get(key)
    if pert is None:
        pert = np.zeros((nk,) + tuple(shape), dtype=complex)
        if i < nk:
            pert[i] = 1j * CS_H
        pert.flags.writeable = False
        if len(_PERTURBATIONS) < 256:
            _PERTURBATIONS[key] = pert
    return pert


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def settle_angle(obj, vertex, psi):
    """The flush angle an object standing on ``vertex`` at angle ``psi`` settles to: the
    nearer of the vertex's roll bounds, on psi's branch (psi +- 2 pi k).  Returns (angle,
    'lo' or 'hi')."""
    lo, hi = roll_bounds(obj, vertex)
    d_lo, d_hi = _wrap(psi - lo), _wrap(psi - hi)
    return (psi - d_lo, "lo") if abs(d_lo) <= abs(d_hi) else (psi - d_hi, "hi")


def _cmin(arrays):
    """Elementwise minimum by real part of complex-step arrays (the derivative follows the
    smallest term: a piecewise-smooth min).  ``arrays``: a sequence, or one array stacked
    along axis 0."""
    stack = arrays if isinstance(arrays, np.ndarray) else np.stack(arrays)
    k = np.argmin(stack.real, axis=0)
    # stack[k[i...], i...] for every index i... (take_along_axis, without its overhead)
    flat = stack.reshape(len(stack), -1)
    return flat[k.ravel(), np.arange(flat.shape[1])].reshape(k.shape)


def landing_spin(m, I, r_v, r_w, dpsi):
    """The spin relative to the arm, about the struck vertex w, that a roll's landing leaves
    (complex-safe): an object turning at dpsi about its pin P (relative to the arm) whose
    vertex w strikes and sticks (plastic) keeps its angular momentum about w, so
    omega_plus = dpsi (I + m (c - w).(c - P)) / (I + m |c - w|^2).  r_v = P - c, r_w = w - c
    (pairs of components in any one frame).  See ManipulationProblem._tip_on_row."""
    return dpsi * (I + m * (r_w[0] * r_v[0] + r_w[1] * r_v[1])) \
        / (I + m * (r_w[0] * r_w[0] + r_w[1] * r_w[1]))


def tip_on_barrier(m, up, r_w, sense):
    """The energy (J) an object pivoting on vertex w needs to tip on over it, turning in the
    sense ``sense`` (+1 counter-clockwise) in a uniform effective gravity -up (complex-safe;
    up, r_w = w - c as component pairs in one frame): the rise of m up.(c - w) from now to its
    top m |up| |c - w|, where c - w points along up; 0 if up lies behind c - w in that sense
    (the object is already past its top).  See ManipulationProblem._tip_on_row."""
    d0x, d0y = -r_w[0], -r_w[1]
    barrier = m * (np.sqrt(up[0] * up[0] + up[1] * up[1]) * np.sqrt(d0x * d0x + d0y * d0y)
                   - (up[0] * d0x + up[1] * d0y))
    ahead = (sense * (d0x * up[1] - d0y * up[0])).real > 0  # up lies ahead of c - w
    return np.where(ahead, barrier, 0.0 * barrier)


@dataclass(frozen=True)
class Block:
    """A named constraint block: ``size`` scaled values, ``kind`` 'ineq' (>= 0) or 'eq'."""

    name: str
    kind: str
    size: int
    scale: str  # what one unit of the scaled value means
    phase: str = ""


def _rot_c(a):
    """cos, sin of complex-safe angle."""
    return np.cos(a), np.sin(a)


SUPPORTED_PHASES = ("g", "rg", "gf", "grg", "grf", "rgf")

# The guesses shaped for each kind of task, by name, in the order planner.initial_guesses
# makes them (its docstring says what each is); a task's planner option ``guesses`` names
# those its multi-start begins with (None: all of them)
SHAPED_GUESSES = {
    "flight": ("swing", "pump", "arc", "windback"),  # gf, grf, rgf: swing through a release
    "snatch": ("sweep_medium", "sweep_short", "sweep_long"),  # rg: from rest into the object
    "roll": ("windup", "lift", "wave", "ramp"),  # grg: wind up, then swing
    "grasp": ("still", "arc"),  # g
}


def guess_family(phases: str) -> str:
    """The key of :data:`SHAPED_GUESSES` whose guesses a task of these phases starts from."""
    if phases.endswith("f"):
        return "flight"
    if phases.startswith("r"):
        return "snatch"
    return "roll" if "r" in phases else "grasp"


def guesses_problem(phases: str, names) -> str | None:
    """Why planner option ``guesses`` (``names``: None, or guess names) does not fit a task
    of these phases, or None."""
    if names is None:
        return None
    family = SHAPED_GUESSES[guess_family(phases)]
    unknown = [name for name in names if name not in family]
    if unknown:
        return (f"{', '.join(repr(n) for n in unknown)} is not a shaped guess of a task with "
                f"phases {phases!r}; its guesses: {', '.join(family)}")
    return None


def parse_phases(phases: str):
    """Phase keys of a phase string: 'grg' -> (['g1', 'roll', 'g2'], False);
    'gf' -> (['g1'], True).  A grasp after the roll is g2."""
    if phases not in SUPPORTED_PHASES:
        raise ValueError(f"phase sequence {phases!r} is not supported; use one of "
                         f"{', '.join(SUPPORTED_PHASES)}")
    keys = [k for k in phase_keys(phases) if k != "flight"]
    return keys, phases.endswith("f")


class _Iterate(dict):
    """An iterate's shared quantities (:meth:`ManipulationProblem.iterate`): a dict that
    can be referred to weakly.  Its phases complete it (:class:`_Phase`) through a weak
    reference, so that nothing in it refers back to it: an iterate is freed the moment the
    next one replaces it, with its arrays (hundreds of kB in all), rather than left in a
    reference cycle until the garbage collector finds it.  With the cycle, a
    rolling-throw plan left 30 600 objects to the collector, whose collections cost it
    tens of milliseconds (bench/RESULTS.md, "Iterates freed at once")."""

    __slots__ = ("__weakref__",)


class _Phase(dict):
    """A phase's shared quantities at an iterate.  Its derivative entries (du, dpsi_dz,
    ddpsi_dz) may be left out of a values-only iterate; the first use of one computes
    them all (so a block that does not know about values-only evaluation still works)."""

    DERIVATIVES = ("du", "dpsi_dz", "ddpsi_dz")

    def __init__(self, values, complete):
        super().__init__(values)
        self._complete = complete

    def __missing__(self, key):
        if key in self.DERIVATIVES and self._complete is not None:
            complete, self._complete = self._complete, None
            complete()
            return self[key]
        raise KeyError(key)

    def get(self, key, default=None):
        try:
            return self[key]
        except KeyError:
            return default


def sticking_impulse(rx, ry, vx, vy, m, I):
    """Impulse (Jx, Jy) of a plastic impact that stops the struck point at once: the point
    at r = (rx, ry) from the centre of mass of a free body (mass m, inertia I) moving at
    v = (vx, vy) gets J = -K^-1 v, K = I2 / m + perp(r) perp(r)^T / I.  Complex-safe
    (arrays of samples, complex-step perturbations)."""
    k11 = 1 / m + ry * ry / I
    k12 = -rx * ry / I
    k22 = 1 / m + rx * rx / I
    det = k11 * k22 - k12 * k12
    return -(k22 * vx - k12 * vy) / det, -(-k12 * vx + k11 * vy) / det


class _FlightKernel:
    """A problem's flight block compiled (:mod:`dynmanip_core._flight_numba`): the rows of
    :meth:`ManipulationProblem._release_fun_reference` at one release state, their values
    (:meth:`values`) or values and partials (:meth:`jacobian`). Built from plain Python
    constants; the kernels' arguments are packed (and numba imported) on first use, each
    array a fresh C-contiguous float64 one and each scalar a float, so that every problem
    calls the kernels with the one signature :func:`warm_up_flight` loads."""

    def __init__(self, params, goal, vertices, surfaces, fractions, settle, roll, touchdown):
        self._spec = (params, goal, vertices, surfaces, fractions, settle, roll, touchdown)
        self._args = None

    def _arguments(self):
        if self._args is None:
            self._args = kernels("_flight_numba").pack(*self._spec)
        return self._args

    def values(self, th, dth, psi, dpsi, tf, mu):
        """The rows' values (m,)."""
        args = self._arguments()
        return kernels("_flight_numba").flight_values(float(th), float(dth), float(psi),
                                                   float(dpsi), float(tf), float(mu), *args)

    def jacobian(self, th, dth, psi, dpsi, tf, mu):
        """The rows' values (m,), the same as :meth:`values`, and their partials (m, 6)
        w.r.t. (th, dth, psi, dpsi, tf, mu)."""
        args = self._arguments()
        return kernels("_flight_numba").flight_jacobian(float(th), float(dth), float(psi),
                                                     float(dpsi), float(tf), float(mu), *args)


def warm_up_flight():
    """Load the compiled flight kernels now (from numba's cache, or compile them, once per
    machine and source change), so that the first flight evaluation of a process costs no
    more than the next. One signature of each covers every problem (:class:`_FlightKernel`
    normalises its arguments). :func:`warm_up` calls it, with the other kernels' warm-ups
    (the planner's worker process, as it starts)."""
    kernel = _FlightKernel({"gravity": GRAVITY, "h": CS_H, "A": 1.0, "m": 1.0, "I": 1.0,
                            "mg": GRAVITY, "clearance_scale": 1.0, "L": 1.0},
                           [("x", 0.0, 1.0)], np.zeros((3, 2)), np.zeros((1, 7)),
                           np.array([0.5]), np.zeros((1, 2)), False, "vertex")
    kernel.values(0.0, 1.0, 0.0, 0.0, 0.5, 0.5)
    kernel.jacobian(0.0, 1.0, 0.0, 0.0, 0.5, 0.5)


class ManipulationProblem:
    """The NLP for one task.  Build with :meth:`from_task`, then ``add_*`` blocks (the
    default set is added by :meth:`add_defaults`), then evaluate/solve."""

    def __init__(self, arm: Arm, obj: RigidObject, task: Task, options=None):
        self.arm, self.obj, self.task = arm, obj, task
        # the task's own options (its config's `planner:`), then the caller's
        self.opts = check_options({**dict(task.planner), **(options or {})})
        self.spline = UniformCubicBSpline(task.knots)
        if int(task.samples) != task.samples or task.samples < 2:
            raise ValueError(f"task {task.name!r}: samples must be an integer >= 2 per "
                             f"phase, got {task.samples!r}")
        self.contact_phases, self.has_flight = parse_phases(task.phases)
        problem = guesses_problem(task.phases, self.opts["guesses"])
        if problem is not None:
            raise ValueError(f"task {task.name!r}: planner option guesses: {problem}")
        self.phase_keys = self.contact_phases + (["flight"] if self.has_flight else [])
        self.p = task.samples
        rows = int(self.opts["roll_rows_per_sample"])
        if rows < 1 or int(self.opts["roll_substeps"]) % rows:
            raise ValueError(f"planner option roll_rows_per_sample ({rows}) must be >= 1 and "
                             f"divide roll_substeps ({self.opts['roll_substeps']})")
        self.p_roll = (self.p - 1) * rows + 1  # roll constraint samples
        self.K = task.knots
        self.mu_free = task.mu_fixed is None
        self.n = self.K + len(self.phase_keys) + (1 if self.mu_free else 0)
        self.i_dur = {k: self.K + i for i, k in enumerate(self.phase_keys)}
        self.i_mu = self.n - 1 if self.mu_free else None
        self.blocks: list[Block] = []
        self._block_funs = []
        self._funs_of_kind: dict = {}  # kind -> its blocks' functions (constraint_values)
        self._cache_key = None
        self._cache = None
        self._grid = None
        self._dt_dz, self._dT_dz = {}, None  # constant derivatives of the sample times
        self.n_evaluations = 0
        self._setup_geometry()
        for k in self.phase_keys:
            lo, hi = self.duration_bounds(k)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"task {task.name!r}: duration bounds of phase {k} must "
                                 f"satisfy 0 < min <= max, got [{lo}, {hi}]")

    # ----------------------------------------------------------------- geometry of phases
    def _setup_geometry(self):
        task, obj, arm = self.task, self.obj, self.arm
        c0 = task.contact
        surf = arm.surface(c0.surface)
        self.surface = surf
        self.geom = {}
        if c0.kind == "line":
            ec = edge_contact(obj, surf, c0.edge, c0.s)
            first_grasp = {"edge": c0.edge, "s": c0.s, **ec}
        else:
            first_grasp = None
        if "roll" in self.contact_phases:
            if task.roll_to_edge is None:
                raise ValueError(f"task {task.name!r}: a roll phase needs roll.to_edge")
            j = task.roll_to_edge % obj.n_vertices
            if c0.kind == "line":
                i = c0.edge
                if j == (i - 1) % obj.n_vertices:  # pivot about vertex i (its start), ccw
                    vertex, s_pin, psi0 = i, c0.s, flush_angle(obj, i)
                elif j == (i + 1) % obj.n_vertices:  # pivot about vertex i+1, cw
                    vertex, s_pin, psi0 = (i + 1) % obj.n_vertices, c0.s + obj.edge_length(i), \
                        flush_angle(obj, i)
                else:
                    raise ValueError(f"task {task.name!r}: roll.to_edge {j} is not adjacent to "
                                     f"the grasped edge {i}")
            else:
                vertex, s_pin, psi0 = c0.vertex, c0.s, c0.psi
                if j not in (vertex % obj.n_vertices, (vertex - 1) % obj.n_vertices):
                    raise ValueError(f"task {task.name!r}: roll.to_edge {j} is not adjacent "
                                     f"to the pinned vertex {vertex}")
            lo, hi = roll_bounds(obj, vertex)
            # unwrap psi0 into [lo - pi, hi + pi] near the bounds
            psi0 = lo + ((psi0 - lo + np.pi) % (2 * np.pi)) - np.pi
            if j == vertex % obj.n_vertices:
                psi_goal = lo
            else:
                psi_goal = hi
            if not (lo - 1e-9 <= psi0 <= hi + 1e-9):
                raise ValueError(f"task {task.name!r}: initial psi {psi0:.4f} rad is outside the "
                                 f"roll range [{lo:.4f}, {hi:.4f}] of vertex {vertex}")
            self.roll = {"vertex": vertex, "s": s_pin, "psi0": psi0, "psi_goal": psi_goal,
                         "lo": lo, "hi": hi, "P": surf.point(s_pin),
                         "v_B": obj.vertex(vertex), "land_edge": j}
            # after the roll edge j lies flush; its start vertex position along the surface
            if j == vertex % obj.n_vertices:
                s_edge = s_pin
            else:
                s_edge = s_pin - obj.edge_length(j)
            self.geom["g2"] = {"edge": j, "s": s_edge, **edge_contact(obj, surf, j, s_edge)}
        else:
            self.roll = None
        if first_grasp is not None:
            self.geom["g1"] = first_grasp
        for key in self.contact_phases:
            if key.startswith("g") and key not in self.geom:
                raise ValueError(f"task {task.name!r}: phase {key} has no grasp contact")
        for key, g in self.geom.items():
            lo = g["s"]
            hi = g["s"] + g["length"]
            if lo < -1e-9 or hi > surf.length + 1e-9:
                raise ValueError(f"task {task.name!r}: in phase {key} edge {g['edge']} spans "
                                 f"s in [{lo:.3f}, {hi:.3f}] m, off surface {surf.name!r} "
                                 f"(length {surf.length:.3f} m)")
        # goal
        self.catch = None
        if self.has_flight:
            goal = task.goal
            if isinstance(goal, CatchGoal):
                cs = arm.surface(goal.surface)
                c_L, phi_L = pose_on_surface(cs, obj.vertex(goal.vertex), goal.s, goal.psi)
                cth, sth = np.cos(goal.theta), np.sin(goal.theta)
                R = np.array([[cth, -sth], [sth, cth]])
                settle, _ = settle_angle(obj, goal.vertex, goal.psi)  # _ = 'lo' / 'hi'
                self.catch = {"theta": goal.theta, "surface": cs, "x": R @ c_L,
                              "phi": goal.theta + phi_L, "vertex": goal.vertex,
                              "n_W": R @ cs.normal, "t_W": R @ cs.tangent,
                              "v_B": obj.vertex(goal.vertex),
                              "turn": float(np.sign(settle - goal.psi)),
                              "psi": goal.psi, "settle": settle,
                              "phi_land": goal.theta + cs.angle + goal.psi,
                              "flush": bool(abs(settle - goal.psi) < 1e-6)}
                if self.catch["flush"]:  # the edge that lands flush, from the vertex side
                    edge = goal.vertex if _ == "lo" else (goal.vertex - 1) % obj.n_vertices
                    a_B, b_B = obj.edge(edge)
                    self.catch["edge_B"] = (a_B, b_B)
                self.goal_values = {"x": self.catch["x"][0], "y": self.catch["x"][1],
                                    "phi": self.catch["phi"]}
            elif isinstance(goal, StateGoal):
                self.goal_values = dict(goal.values)
            else:
                raise ValueError(f"task {task.name!r}: a flight phase needs a goal "
                                 f"(goal.catch or goal.state)")

    # ------------------------------------------------------------------- design vector
    def duration_bounds(self, key):
        d = dict(self.task.durations)
        return d.get(key, DEFAULT_DURATIONS[key])

    def unpack(self, z):
        z = np.asarray(z, dtype=float)
        knots = z[: self.K]
        dur = {k: z[self.i_dur[k]] for k in self.phase_keys}
        mu = z[self.i_mu] if self.mu_free else self.task.mu_fixed
        return knots, dur, mu

    def bounds(self):
        lo_t, hi_t = self.theta_limits()
        # A B-spline lies in the convex hull of its knots: knots within the joint limits
        # keep the whole motion within them (position constraint of paper section 5.1.2,
        # as bounds rather than 2p sampled rows per phase).
        b = [(lo_t, hi_t)] * self.K
        b += [self.duration_bounds(k) for k in self.phase_keys]
        if self.mu_free:
            b.append((0.0, self.task.mu_max))
        return b

    def theta_limits(self):
        return self.task.theta_limits or self.arm.theta_limits

    # ----------------------------------------------------------------- shared iterate
    def _arm_values(self, knots, T, t):
        """theta and its derivatives of orders 0..3 (4, m) at times t, with the bases."""
        B = self.spline.bases_0123(t, float(T))  # t: the iterate's own float64 times
        return B, B @ knots  # (4, m, K), (4, m)

    def _arm_derivatives(self, B, vals, T, t, dt_dz, dT_dz):
        """Total derivatives (3, m, n) of theta, dtheta, ddtheta at times t."""
        return kernels("_bspline_numba").arm_derivatives(B, vals, float(T), t, dt_dz, dT_dz)

    def _arm_samples(self, knots, T, t, dt_dz, dT_dz):
        """theta, dtheta, ddtheta (3, m) at times t and their total derivatives (3, m, n)."""
        B, vals = self._arm_values(knots, T, t)
        return vals[:3], self._arm_derivatives(B, vals, T, t, dt_dz, dT_dz)

    def _times(self, key, fractions, dur):
        """Sample times in phase ``key`` at the given fractions of it, with d t/dz (the
        same at every iterate: made once per phase, shared, never written; not flagged
        read-only, which would make numba compile the kernels anew for it)."""
        start = 0.0
        for k in self.contact_phases:
            if k == key:
                break
            start += dur[k]
        dt_dz = self._dt_dz.get(key)  # a phase has one grid (the roll's RK4 half-steps)
        if dt_dz is None or dt_dz.shape[0] != len(fractions):
            dt_dz = np.zeros((len(fractions), self.n))
            for k in self.contact_phases:
                if k == key:
                    break
                dt_dz[:, self.i_dur[k]] = 1.0
            dt_dz[:, self.i_dur[key]] = fractions
            self._dt_dz[key] = dt_dz
        return start + fractions * dur[key], dt_dz

    def _grids(self):
        """Constants of every iterate: sample fractions of a grasp phase and of the roll's
        RK4 half-steps, the roll's RK4 steps, and its geometry."""
        if self._grid is None:
            sub = int(self.opts["roll_substeps"])
            N = (self.p - 1) * sub
            geom = None
            if self.roll is not None:
                geom = roll_module.RollGeometry(
                    P=self.roll["P"], beta=self.surface.angle, vertex_B=self.roll["v_B"],
                    rho=self.obj.rho, mass=self.obj.mass, tangent=self.surface.tangent,
                    normal=self.surface.normal)
            self._grid = {"frac": np.linspace(0.0, 1.0, self.p),
                          "half": np.linspace(0.0, 1.0, 2 * N + 1), "N": N,
                          "cs": sub // int(self.opts["roll_rows_per_sample"]), "geom": geom}
        return self._grid

    def iterate(self, z, jac=True):
        """All shared quantities at z (memoised).  With ``jac`` False the derivative entries
        (a phase's du, dpsi_dz, ddpsi_dz: the RK4 sensitivities above all) are left out
        until first used; values are the same either way."""
        cache_key = np.asarray(z, dtype=float).tobytes()
        if cache_key == self._cache_key:
            if jac:
                self._derivatives(self._cache)
            return self._cache
        self.n_evaluations += 1
        knots, dur, mu = self.unpack(z)
        T = sum(dur[k] for k in self.contact_phases)
        dT_dz = self._dT_dz
        if dT_dz is None:  # the same at every iterate: made once, shared, never written
            dT_dz = np.zeros(self.n)
            for k in self.contact_phases:
                dT_dz[self.i_dur[k]] = 1.0
            self._dT_dz = dT_dz
        it = _Iterate({"z": np.asarray(z, dtype=float), "knots": knots, "dur": dur, "mu": mu,
                       "T": T, "dT_dz": dT_dz, "phase": {}, "has_jac": False,
                       "values_only": False, "_arm": {}})
        grid = self._grids()
        it_ref = weakref.ref(it)  # not ``it`` itself: its phases would hold it in a cycle

        def complete():
            owner = it_ref()
            if owner is None:
                raise RuntimeError("a phase's derivatives were asked for after its iterate "
                                   "was freed: keep the iterate, not its phase alone")
            self._derivatives(owner)
        for key in self.contact_phases:
            if key == "roll":
                N, cs = grid["N"], grid["cs"]
                t, dt_dz = self._times(key, grid["half"], dur)
                B, vals = self._arm_values(knots, T, t)
                u = vals[:3]
                geom = grid["geom"]
                h = dur[key] / N
                run = roll_module.RollRK4(geom, u.T, h, (self.roll["psi0"], 0.0))
                y = run.y
                st = 2 * cs
                it["phase"][key] = _Phase({"t": t[::st], "u": u[:, ::st],
                                           "psi": y[::cs, 0], "dpsi": y[::cs, 1],
                                           "geom": geom}, complete)
                it["_roll"] = run
            else:
                t, dt_dz = self._times(key, grid["frac"], dur)
                B, vals = self._arm_values(knots, T, t)
                it["phase"][key] = _Phase({"t": t, "u": vals[:3]}, complete)
            it["_arm"][key] = (B, vals, t, dt_dz)
        # arm state at t = 0 and at T: (values, derivatives), the derivatives None until
        # first used (:meth:`_derivatives`)
        it["_ends"] = {}
        for name, tt in (("start", 0.0), ("end", T)):
            B, vals = self._arm_values(knots, T, np.array([tt]))
            it[name] = (vals[:3, 0], None)
            it["_ends"][name] = (B, vals, tt)
        self._cache_key, self._cache = cache_key, it
        if jac:
            self._derivatives(it)
        return it

    def _derivatives(self, it):
        """Fill in an iterate's derivative entries (once)."""
        if it["has_jac"]:
            return
        it["has_jac"] = True
        T, dT_dz = it["T"], it["dT_dz"]
        for name, frac_T in (("start", 0.0), ("end", 1.0)):
            B, vals, tt = it["_ends"][name]
            du = self._arm_derivatives(B, vals, T, np.array([tt]), (dT_dz * frac_T)[None],
                                       dT_dz)
            it[name] = (it[name][0], du[:, 0])
        for key in self.contact_phases:
            ph = it["phase"][key]
            B, vals, t, dt_dz = it["_arm"][key]
            du = self._arm_derivatives(B, vals, it["T"], t, dt_dz, it["dT_dz"])
            if key == "roll":
                grid = self._grids()
                N, cs = grid["N"], grid["cs"]
                dh = np.zeros(self.n)
                dh[self.i_dur[key]] = 1.0 / N
                dy = it["_roll"].sensitivities(du.transpose(1, 0, 2), dh,  # moveaxis(du, 0, 1)
                                               np.zeros((2, self.n)))
                ph.update(du=du[:, ::2 * cs], dpsi_dz=dy[::cs, 0], ddpsi_dz=dy[::cs, 1])
            else:
                ph["du"] = du

    # ---------------------------------------------------------------- block machinery
    def _add(self, block: Block, fun):
        self.blocks.append(block)
        self._block_funs.append(fun)
        self._funs_of_kind = {}
        return block

    def _mu_grad(self, it, d_mu):
        """Scatter a derivative w.r.t. mu into the z Jacobian rows."""
        J = np.zeros((len(d_mu), self.n))
        if self.mu_free:
            J[:, self.i_mu] = d_mu
        return J

    # per-sample mechanics, complex-safe -------------------------------------------------
    def _obstacle_terms(self, th, vx, vy):
        """Scaled heights of the object's vertices above every task obstacle they are over;
        1 where not over one.  vx, vy: the vertices' link-frame coordinates, every vertex
        along a leading axis (each vertex's the shape of th)."""
        out = []
        ct, st = np.cos(th), np.sin(th)
        scale = self.opts["clearance_scale"]
        for a0, a1, tx, ty, nx, ny, L, thickness in self._obstacle_table():
            wx, wy = ct * vx - st * vy - a0, st * vx + ct * vy - a1
            along = wx * tx + wy * ty
            height = wx * nx + wy * ny
            over = (along.real >= 0) & (along.real <= L) & (height.real > -thickness)
            out.append(_cmin(np.where(over, height / scale, 1.0 + 0.0 * height)))  # the
            # lowest vertex over this obstacle
        return out

    @staticmethod
    def _vertices_along(VLX, VLY, th):
        """Fixed link-frame vertices (nv,) as arrays (nv, *th.shape) of th's type: x + 0 th."""
        zero = 0.0 * th
        ax = (slice(None),) + (None,) * np.ndim(th)
        return VLX[ax] + zero, VLY[ax] + zero

    def _obstacle_table(self):
        """The task's obstacles as rows (a0, a1, tx, ty, nx, ny, L, thickness): start, unit
        tangent and normal, length, thickness (:meth:`_obstacle_terms` and the compiled
        kernels read them)."""
        rows = []
        for ob in self.task.obstacles:
            a, b = np.asarray(ob.start, float), np.asarray(ob.end, float)
            L = float(np.hypot(*(b - a)))
            tx, ty = (b - a) / L
            nx, ny = -ty, tx
            rows.append((a[0], a[1], tx, ty, nx, ny, L, ob.thickness))
        return np.array(rows, dtype=float).reshape(-1, 8)

    def _grasp_vertices(self, g):
        """The object's vertices in link axes while grasped as ``g``: x (nv,), y (nv,)."""
        c = g["c_L"]
        cp, sp = np.cos(g["phi_L"]), np.sin(g["phi_L"])
        VL = [(c[0] + cp * v[0] - sp * v[1], c[1] + sp * v[0] + cp * v[1])
              for v in self.obj.vertices]
        return np.array([x for x, _ in VL]), np.array([y for _, y in VL])

    def _grasp_sample(self, g):
        """Complex-safe (theta, dtheta, ddtheta, mu) -> the grasp rows of a sample: the
        reference of :meth:`_grasp_kernel`."""
        obj, arm, opts = self.obj, self.arm, self.opts
        m, I = obj.mass, obj.inertia
        c = g["c_L"]
        q1, L = g["q1"], g["length"]
        t_s, n_s = self.surface.tangent, self.surface.normal
        tau_lim = opts["torque_fraction"] * arm.motor.peak_torque - arm.motor.coulomb
        mg = m * GRAVITY
        VLX, VLY = self._grasp_vertices(g)

        def fun(th, dth, ddth, mu):
            mu = mu * (1.0 - self.opts["friction_reserve"])
            st, ct = np.sin(th), np.cos(th)
            # CM acceleration minus gravity, link axes
            ax = -ddth * c[1] - dth ** 2 * c[0] + GRAVITY * st
            ay = ddth * c[0] - dth ** 2 * c[1] + GRAVITY * ct
            Fx, Fy = m * ax, m * ay
            Ft = Fx * t_s[0] + Fy * t_s[1]
            Fn = Fx * n_s[0] + Fy * n_s[1]
            Ia = I * ddth
            f2n = (Ia - (q1[0] * Fn - q1[1] * Ft)) / L
            f1n = Fn - f2n
            tau = arm.inertia * ddth + arm.motor.viscous * dth + (c[0] * Fy - c[1] * Fx) + Ia
            return np.stack([f1n / mg, f2n / mg, (mu * Fn - Ft) / mg,
                             (mu * Fn + Ft) / mg,
                             (tau_lim - tau) / arm.motor.peak_torque,
                             (tau_lim + tau) / arm.motor.peak_torque]
                            + (self._obstacle_terms(th, *self._vertices_along(VLX, VLY, th))
                               if self.task.obstacles else []))
        return fun

    def _grasp_kernel(self, g):
        """The compiled twin of :meth:`_grasp_sample` with :func:`complex_step`
        (:func:`dynmanip_core._sample_numba.grasp_rows`): (u (3, p), mu, values_only) ->
        values (m, p) and partials (m, p, 4) w.r.t. (theta, dtheta, ddtheta, mu), or None."""
        obj, arm, opts = self.obj, self.arm, self.opts
        m = obj.mass
        c, q1 = g["c_L"], g["q1"]
        t_s, n_s = self.surface.tangent, self.surface.normal
        tau_lim = opts["torque_fraction"] * arm.motor.peak_torque - arm.motor.coulomb
        par = np.array([1.0 - opts["friction_reserve"], c[0], c[1], t_s[0], t_s[1], n_s[0],
                        n_s[1], m, obj.inertia, q1[0], q1[1], g["length"], arm.inertia,
                        arm.motor.viscous, tau_lim, m * GRAVITY, arm.motor.peak_torque,
                        GRAVITY, opts["clearance_scale"]], dtype=float)
        VLX, VLY = (np.array(x, dtype=float) for x in self._grasp_vertices(g))
        obst = self._obstacle_table()

        def run(u, mu, values_only):
            vals, parts = kernels("_sample_numba").grasp_rows(u, mu, par, VLX, VLY, obst,
                                                              CS_H, not values_only)
            return vals, None if values_only else parts.transpose(0, 2, 1)
        return run

    def _roll_sample(self):
        """Complex-safe (theta, dtheta, ddtheta, psi, dpsi, mu) -> the roll rows of a sample:
        the reference of :meth:`_roll_kernel`."""
        obj, arm, opts = self.obj, self.arm, self.opts
        m, rho = obj.mass, obj.rho
        P, v = self.roll["P"], self.roll["v_B"]
        beta = self.surface.angle
        D = rho ** 2 + float(v @ v)
        t_s, n_s = self.surface.tangent, self.surface.normal
        tau_lim = opts["torque_fraction"] * arm.motor.peak_torque - arm.motor.coulomb
        lo, hi = self.roll["lo"], self.roll["hi"]
        mg = m * GRAVITY

        def fun(th, dth, ddth, psi, dpsi, mu):
            mu = mu * (1.0 - self.opts["friction_reserve"])
            cb, sb = np.cos(beta + psi), np.sin(beta + psi)
            rx = cb * v[0] - sb * v[1]
            ry = sb * v[0] + cb * v[1]
            st, ct = np.sin(th), np.cos(th)
            ax = -ddth * P[1] - dth ** 2 * P[0] + GRAVITY * st
            ay = ddth * P[0] - dth ** 2 * P[1] + GRAVITY * ct
            alpha = (rx * ay - ry * ax) / D
            w2 = (dth + dpsi) ** 2
            Fx = m * (ax + alpha * ry + w2 * rx)
            Fy = m * (ay - alpha * rx + w2 * ry)
            Ft = Fx * t_s[0] + Fy * t_s[1]
            Fn = Fx * n_s[0] + Fy * n_s[1]
            cx, cy = P[0] - rx, P[1] - ry
            tau = (arm.inertia * ddth + arm.motor.viscous * dth + (cx * Fy - cy * Fx)
                   + m * rho ** 2 * alpha)
            if self.task.obstacles:  # the vertices in link axes, along a leading axis
                ax = (slice(None),) + (None,) * np.ndim(th)
                VX, VY = obj.vertices[:, 0][ax], obj.vertices[:, 1][ax]
                VLX = cx + cb * VX - sb * VY
                VLY = cy + sb * VX + cb * VY
            e = opts["cone_margin"]
            return np.stack([(mu * Fn - Ft) / mg - e, (mu * Fn + Ft) / mg - e,
                             (tau_lim - tau) / arm.motor.peak_torque,
                             (tau_lim + tau) / arm.motor.peak_torque,
                             psi - lo, hi - psi]
                            + (self._obstacle_terms(th, VLX, VLY) if self.task.obstacles
                               else []))
        return fun

    def _roll_kernel(self):
        """The compiled twin of :meth:`_roll_sample` with :func:`complex_step`
        (:func:`dynmanip_core._sample_numba.roll_rows`): (u (3, p), psi, dpsi, mu,
        values_only) -> values (m, p) and partials (m, p, 6) w.r.t. (theta, dtheta, ddtheta,
        psi, dpsi, mu), or None."""
        obj, arm, opts = self.obj, self.arm, self.opts
        m, rho = obj.mass, obj.rho
        P, v = self.roll["P"], self.roll["v_B"]
        t_s, n_s = self.surface.tangent, self.surface.normal
        tau_lim = opts["torque_fraction"] * arm.motor.peak_torque - arm.motor.coulomb
        par = np.array([1.0 - opts["friction_reserve"], self.surface.angle, v[0], v[1], P[0],
                        P[1], rho ** 2 + float(v @ v), m, t_s[0], t_s[1], n_s[0], n_s[1],
                        arm.inertia, arm.motor.viscous, m * rho ** 2, tau_lim,
                        arm.motor.peak_torque, m * GRAVITY, opts["cone_margin"],
                        self.roll["lo"], self.roll["hi"], GRAVITY, opts["clearance_scale"]],
                       dtype=float)
        verts = np.array(obj.vertices, dtype=float)  # a writeable copy: one numba signature
        obst = self._obstacle_table()

        def run(u, psi, dpsi, mu, values_only):
            vals, parts = kernels("_sample_numba").roll_rows(u, psi, dpsi, mu, par, verts,
                                                             obst, CS_H, not values_only)
            return vals, None if values_only else parts.transpose(0, 2, 1)
        return run

    # ------------------------------------------------------------------ add_* blocks
    def add_initial_state(self):
        task = self.task

        def fun(it):
            (u, du) = it["start"]  # du None for values alone
            vals = np.array([u[0] - task.initial_theta, u[1] - task.initial_dtheta])
            return vals, None if du is None else du[:2]
        return self._add(Block("initial_state", "eq", 2, "rad, rad/s"), fun)

    def add_end_state(self):
        """The arm at rest at the motion's end (no speed, no acceleration)."""
        def fun_rest(it):
            (u, du) = it["end"]
            return np.array([u[1], u[2] / 10.0]), \
                None if du is None else np.stack([du[1], du[2] / 10.0])
        return self._add(Block("end_at_rest", "eq", 2, "rad/s, 10 rad/s^2"), fun_rest)

    def add_speed_limits(self):
        """|dtheta| <= vmax everywhere: the velocity is a quadratic B-spline whose control
        points are d_i = (c_{i+1} - c_i) M / T, so |d_i| <= vmax bounds it (convex hull)."""
        vmax = float(self.opts["speed_fraction"] * self.arm.motor.max_speed)
        M = self.spline.n_segments

        def fun(it):
            values_only = it["values_only"]
            vals, J = kernels("_bspline_numba").speed_rows(it["knots"], float(it["T"]), M,
                                                           vmax, it["dT_dz"], not values_only)
            return vals, None if values_only else J
        self._speed_rows_reference = self._speed_limits_reference(vmax)
        return self._add(Block("speed_limits", "ineq", 2 * (self.K - 1),
                               "fraction of the speed limit"), fun)

    def _speed_limits_reference(self, vmax):
        """The speed limits' rows in numpy, the compiled kernel's reference
        (:func:`dynmanip_core._bspline_numba.speed_rows`; test_sample_kernels.py)."""
        M, K = self.spline.n_segments, self.K
        D = (np.eye(K, k=1) - np.eye(K))[:-1]  # d(c_{i+1} - c_i) / dc

        def fun(it):
            c, T = it["knots"], it["T"]
            d = np.diff(c) * (M / T)
            vals = np.concatenate([(vmax - d) / vmax, (vmax + d) / vmax])
            if it["values_only"]:
                return vals, None
            J = np.zeros((K - 1, self.n))
            J[:, :K] = D * (M / T)
            J -= (d / T)[:, None] * it["dT_dz"][None, :]
            return vals, np.concatenate([-J / vmax, J / vmax])
        return fun

    def add_grasp(self, key):
        g = self.geom[key]
        sample = self._grasp_sample(g)
        kernel = self._grasp_kernel(g)

        def fun(it):
            ph = it["phase"][key]
            u = ph["u"]
            if COMPILED_SAMPLES:
                vals, parts = kernel(u, float(it["mu"]), it["values_only"])
            else:
                mu = np.full(u.shape[1], float(it["mu"]))
                vals, parts = complex_step(sample, [u[0], u[1], u[2], mu],
                                           values_only=it["values_only"])  # (6, p), (6, p, 4)
            vals = vals - margins
            if parts is None:
                return vals.reshape(-1), None
            if COMPILED_SAMPLES:
                jac = kernels("_sample_numba").chain_partials(parts, ph["du"], NO_PSI, NO_PSI,
                                                              i_mu)
            else:
                jac = np.einsum("mpk,kpn->mpn", parts[..., :3], ph["du"])
                if self.mu_free:
                    jac[..., self.i_mu] += parts[..., 3]
            return vals.reshape(-1), jac.reshape(-1, self.n)
        i_mu = self.i_mu if self.mu_free else -1
        # margins inside the cone at the samples: friction rows cone_margin, end normal
        # forces tip_margin -- except where the phase hands over to a roll (the last sample
        # of g1 before a roll, the first of g2 after one), where an end force must reach 0
        n_obs = len(self.task.obstacles)
        margins = np.zeros((6 + n_obs, self.p))
        margins[2:4] = self.opts["cone_margin"]
        margins[0:2] = self.opts["tip_margin"]
        # falling linearly to 0 over the last handover_ramp intervals (a force that goes to
        # 0 by design needs no margin against a dip between samples where it falls)
        ramp = np.minimum(np.arange(self.p) / int(self.opts["handover_ramp"]), 1.0)
        if key == "g1" and "roll" in self.contact_phases:
            margins[0:2] *= ramp[::-1]
        if key == "g2":
            margins[0:2] *= ramp
        block = self._add(Block(f"grasp[{key}]", "ineq", (6 + n_obs) * self.p,
                                "m g (cone: f1n, f2n, mu Fn -+ Ft); peak torque", key), fun)
        if key == "g1" and "roll" in self.contact_phases and self.opts["roll_exact_onset"]:
            return block, self._add_roll_onset(sample, kernel)
        return block

    def _add_roll_onset(self, sample, kernel):
        """The exact roll onset (planner option ``roll_exact_onset``): at the end of g1 the
        normal force at the end of the edge that lifts is zero, f_lift(t_roll) / (m g) = 0.

        The grasp rows alone ask f_lift >= 0 up to the onset, and the roll, which starts
        from rest flush, must then turn the right way; together they leave f_lift anywhere
        in [0, a few 1e-3 m g] at the planned onset, and an object that in truth starts to
        turn only once f_lift reaches zero starts late (ms).  The pivot is the edge's end
        vertex (i + 1) for a clockwise roll, so the start vertex (f1n) lifts, and the other
        way round."""
        lift = 0 if self.roll["vertex"] != self.task.contact.edge else 1

        def fun(it):
            ph = it["phase"]["g1"]
            u = ph["u"][:, -1:]
            if COMPILED_SAMPLES:
                vals, parts = kernel(u, float(it["mu"]), it["values_only"])
            else:
                mu = np.full(1, float(it["mu"]))
                vals, parts = complex_step(sample, [u[0], u[1], u[2], mu],
                                           values_only=it["values_only"])
            if parts is None:
                return vals[lift], None
            jac = parts[lift, 0, :3] @ ph["du"][:, -1]
            return vals[lift], jac[None]
        return self._add(Block("roll_onset", "eq", 1, "m g (normal force of the lifting end)",
                               "g1"), fun)

    def landing_can_tip_on(self):
        """Whether a roll's landing impact can leave the object turning on over the landing
        edge's far vertex w: I + m (c - w).(c - P) > 0, i.e. I + m w_B.v_B > 0 in body axes
        (CM at 0), so that omega_plus (:meth:`_tip_on_row`) keeps dpsi's sense."""
        obj = self.obj
        return obj.inertia + obj.mass * float(self._far_vertex() @ self.roll["v_B"]) > 0

    def _far_vertex(self):
        """The landing edge's far vertex (body axes): the vertex that strikes at a roll's
        landing."""
        obj = self.obj
        j, piv = self.roll["land_edge"], self.roll["vertex"]
        return obj.vertex(j + 1) if j == piv % obj.n_vertices else obj.vertex(j)

    def _tip_on_row(self, w_B):
        """Complex-safe (theta, dtheta, ddtheta, psi, dpsi) -> scaled tip-on row of a roll's
        landing (>= 0): after the far vertex w of the landing edge strikes, the object must
        not have the energy to tip on over w.

        Relative to the arm, the object turns at dpsi about the pin P before the impact.  The
        impulse acts at w alone, so the angular momentum about w is conserved through it; the
        arm's own motion (its velocity field is rigid, v_arm(x) = V + dtheta perp(x)) adds the
        same I dtheta + m (c - w) x v_arm(c) before and after, and cancels.  Before: the
        object's velocity is v_arm(x) + dpsi perp(x - P); after (w sticks): v_arm(x) +
        omega_plus perp(x - w).  With (c - w) x perp(c - P) = (c - w).(c - P):

            omega_plus = dpsi (I + m (c - w).(c - P)) / (I + m |c - w|^2)

        (for a rectangle of half sides a (along the edge) and b, Housner's
        1 - 3/2 a^2 / (a^2 + b^2)).  Afterwards it pivots on w.  Turning in dpsi's sense lifts
        P and tips it on over w; turning back (omega_plus against dpsi: when
        I + m (c - w).(c - P) < 0) presses P onto the surface, a rocking the line contact
        takes, and costs nothing here.  Where the geometry makes that so at every dpsi
        (:meth:`landing_can_tip_on` false: a rectangle landing on its long face) there is no
        row.

        To tip on, the CM must pass over w in the effective gravity of the arm frame at the
        landing instant, g_eff = g - a_w (link axes; a_w = ddtheta perp(w) - dtheta^2 w is the
        arm's acceleration at w, g_L = (-g sin theta, -g cos theta)).  With up = -g_eff and
        d0 = c - w, the potential m up.(c - w) rises from m up.d0 to its top m |up| r_w,
        r_w = |c - w|, where c - w points along up.  The barrier is
        E_tip = m (|up| r_w - up.d0); for up along the inward normal, |up| = g_n, this is
        m g_n (r_w - h), h the height of c above the edge.  The tangential part of up counts:
        it moves the top towards or away from the CM by up_t times the CM's offset along
        the edge from w (for the demo's block that is 2.5 cm against r_w - h = 0.75 cm).  If
        up lies behind d0 in the tipping sense, the standing object is already past its
        top and E_tip = 0.  (If up leaned beyond the next edge's flush direction the top
        would be there instead; no gravity that holds the landing edge flush does that.)
        The row is

            ((1 - tip_on_margin) E_tip - 0.5 (I + m r_w^2) omega_plus^2) / (m g r_w) >= 0

        with the kinetic energy counted only for omega_plus in dpsi's sense.  It takes the
        arm's motion at the landing instant as a uniform field: the arm keeps moving while
        the object pivots, so the margin is wide.
        """
        obj, surf = self.obj, self.surface
        m, I = obj.mass, obj.inertia
        v_B = self.roll["v_B"]
        P = self.roll["P"]
        beta = surf.angle
        sense, keep, scale = self._tip_on_constants(w_B)

        def row(th, dth, ddth, psi, dpsi):
            c, s_ = np.cos(beta + psi), np.sin(beta + psi)
            rv = (c * v_B[0] - s_ * v_B[1], s_ * v_B[0] + c * v_B[1])  # CM -> pin
            rw = (c * w_B[0] - s_ * w_B[1], s_ * w_B[0] + c * w_B[1])  # CM -> w
            rw2 = rw[0] * rw[0] + rw[1] * rw[1]
            w_plus = landing_spin(m, I, rv, rw, dpsi)
            ke = 0.5 * (I + m * rw2) * w_plus ** 2
            ke = np.where((sense * w_plus).real > 0, ke, 0.0 * ke)
            # w in link axes, the arm's acceleration there, up = a_w - g_L
            wx, wy = P[0] - rv[0] + rw[0], P[1] - rv[1] + rw[1]
            up = (-ddth * wy - dth ** 2 * wx + GRAVITY * np.sin(th),
                  ddth * wx - dth ** 2 * wy + GRAVITY * np.cos(th))
            barrier = tip_on_barrier(m, up, rw, sense)
            return (keep * barrier - ke) / scale
        return row

    def _tip_on_constants(self, w_B):
        """The tip-on row's (sense of the roll, 1 - tip_on_margin, scale m g |c - w|)."""
        sense = float(np.sign(self.roll["psi_goal"] - self.roll["psi0"]))
        r_flat = float(np.hypot(*w_B))  # |c - w|, the same at every psi
        return sense, 1.0 - self.opts["tip_on_margin"], self.obj.mass * GRAVITY * r_flat

    def _landing_sample(self, w_B, tip_on):
        """Complex-safe (theta, dtheta, ddtheta, psi, dpsi, mu) -> the rows of a roll's
        landing as the far vertex w (body axes ``w_B``) strikes: its sticking impulse in the
        friction cone, then the row ``tip_on`` (:meth:`_tip_on_row`) unless None.  The
        reference of :meth:`_landing_kernel`.

        A plastic impact at w that sticks needs its impulse J = -K^-1 v_w inside the
        friction cone, K = I2/m + perp(r_w) perp(r_w)^T / I: else the landing slides (the
        paper leaves this impact out of its model)."""
        obj, surf = self.obj, self.surface
        v_B = self.roll["v_B"]
        beta = surf.angle
        m, I = obj.mass, obj.inertia
        t_s, n_s = surf.tangent, surf.normal
        e = self.opts["cone_margin"]

        def landing(th, dth, ddth, psi, dpsi, mu):
            mu = mu * (1.0 - self.opts["friction_reserve"])
            c, s_ = np.cos(beta + psi), np.sin(beta + psi)
            rvx, rvy = c * v_B[0] - s_ * v_B[1], s_ * v_B[0] + c * v_B[1]  # CM -> pin
            rwx, rwy = c * w_B[0] - s_ * w_B[1], s_ * w_B[0] + c * w_B[1]  # CM -> w
            vx, vy = dpsi * rvy, -dpsi * rvx  # CM velocity relative to the arm: w x (c - P)
            vwx, vwy = vx - dpsi * rwy, vy + dpsi * rwx
            Jx, Jy = sticking_impulse(rwx, rwy, vwx, vwy, m, I)
            Jn = Jx * n_s[0] + Jy * n_s[1]
            Jt = Jx * t_s[0] + Jy * t_s[1]
            rows = [(mu * Jn - Jt) / m - e, (mu * Jn + Jt) / m - e]
            if tip_on is not None:
                rows.append(tip_on(th, dth, ddth, psi, dpsi))
            return np.stack(rows)
        return landing

    def _landing_kernel(self, w_B, tip_on):
        """The compiled twin of :meth:`_landing_sample` with :func:`complex_step`
        (:func:`dynmanip_core._sample_numba.landing_rows`; ``tip_on``: whether the tip-on row
        is there): (theta, dtheta, ddtheta, psi, dpsi, mu, values_only), scalars, -> values
        (m,) and partials (m, 6), or None."""
        obj, surf, opts = self.obj, self.surface, self.opts
        v_B, P = self.roll["v_B"], self.roll["P"]
        t_s, n_s = surf.tangent, surf.normal
        sense, keep, scale = self._tip_on_constants(w_B)
        par = np.array([1.0 - opts["friction_reserve"], surf.angle, v_B[0], v_B[1], w_B[0],
                        w_B[1], obj.mass, obj.inertia, t_s[0], t_s[1], n_s[0], n_s[1],
                        opts["cone_margin"], 1.0 if tip_on else 0.0, P[0], P[1], GRAVITY,
                        sense, keep, scale], dtype=float)

        def run(th, dth, ddth, psi, dpsi, mu, values_only):
            vals, parts = kernels("_sample_numba").landing_rows(
                th, dth, ddth, psi, dpsi, mu, par, CS_H, not values_only)
            return vals, None if values_only else parts
        return run

    def add_roll(self):
        sample = self._roll_sample()
        roll_kernel = self._roll_kernel()
        psi_goal = self.roll["psi_goal"]
        # the rows kept: cone and torque at every sample; psi bounds at interior samples
        # only; the obstacle rows at every sample but the first of a task that starts with
        # the roll: there the object is where the task puts it (theta(0) and psi0 are fixed
        # by the initial state), so the row is a constant of the request, and a constant
        # that rounding leaves a little below zero (the snatch's block rests on the table,
        # 4.6 nm into it) makes every QP's linearisation inconsistent (docs/design-notes.md,
        # "Consistent linearisations"); _check_initial_clearance refuses a real penetration
        n_obs = len(self.task.obstacles)
        keep = np.ones((6 + n_obs, self.p_roll), dtype=bool)
        keep[4:6, 0] = False
        keep[4:6, -1] = False
        if self.contact_phases[0] == "roll" and n_obs:
            keep[6:, 0] = False
            self._check_initial_clearance(sample)

        def fun(it):
            ph = it["phase"]["roll"]
            u = ph["u"]
            if COMPILED_SAMPLES:
                vals, parts = roll_kernel(u, ph["psi"], ph["dpsi"], float(it["mu"]),
                                          it["values_only"])
            else:
                mu = np.full(u.shape[1], float(it["mu"]))
                vals, parts = complex_step(sample, [u[0], u[1], u[2], ph["psi"], ph["dpsi"],
                                                    mu], values_only=it["values_only"])
            if parts is None:
                return vals[keep], None
            if COMPILED_SAMPLES:
                return vals[keep], kernels("_sample_numba").chain_partials_kept(
                    parts, ph["du"], ph["dpsi_dz"], ph["ddpsi_dz"], i_mu, keep)
            else:
                jac = np.einsum("mpk,kpn->mpn", parts[..., :3], ph["du"])
                jac += (parts[..., 3:4] * ph["dpsi_dz"][None]
                        + parts[..., 4:5] * ph["ddpsi_dz"][None])
                if self.mu_free:
                    jac[..., self.i_mu] += parts[..., 5]
            return vals[keep], jac[keep]
        i_mu = self.i_mu if self.mu_free else -1
        ineq = self._add(Block("roll", "ineq", int(keep.sum()),
                               "m g (cone); peak torque; rad (psi bounds)", "roll"), fun)

        rate = self._add_roll_min_rate()
        if "g2" not in self.contact_phases:  # a rolling throw releases mid-roll
            return (ineq,) + rate

        # The landing edge's far vertex w strikes the arm (relative to which the object turns
        # at dpsi about the pin P); the impact must stick (:meth:`_landing_sample`), and
        # after it the object must not tip on over w (see :meth:`_tip_on_row`).
        w_B = self._far_vertex()
        tip_on = self._tip_on_row(w_B) if self.landing_can_tip_on() else None
        landing = self._landing_sample(w_B, tip_on)
        land_kernel = self._landing_kernel(w_B, tip_on is not None)

        def fun_land(it):
            ph = it["phase"]["roll"]
            u = ph["u"]
            if COMPILED_SAMPLES:
                vals, parts = land_kernel(float(u[0, -1]), float(u[1, -1]), float(u[2, -1]),
                                          float(ph["psi"][-1]), float(ph["dpsi"][-1]),
                                          float(it["mu"]), it["values_only"])  # (m,), (m, 6)
            else:
                vals, parts = complex_step(landing, [np.array([u[0, -1]]),
                                                     np.array([u[1, -1]]),
                                                     np.array([u[2, -1]]),
                                                     np.array([ph["psi"][-1]]),
                                                     np.array([ph["dpsi"][-1]]),
                                                     np.array([float(it["mu"])])],
                                           values_only=it["values_only"])
                vals, parts = vals[:, 0], None if parts is None else parts[:, 0]
            if parts is None:
                return vals, None
            # the arm state at the roll's end (through the B-spline), psi and dpsi there
            # (through the RK4 sensitivities), mu
            jac = parts[:, 0:3] @ ph["du"][:, -1] \
                + parts[:, 3:4] * ph["dpsi_dz"][-1][None] \
                + parts[:, 4:5] * ph["ddpsi_dz"][-1][None]
            if self.mu_free:
                jac[:, self.i_mu] += parts[:, 5]
            return vals, jac
        land = self._add(Block("roll_landing", "ineq", 2 if tip_on is None else 3,
                               "m/s (impulse / m); m g |c - w| (tip-on energy)", "roll"),
                         fun_land)

        def fun_done(it):
            ph = it["phase"]["roll"]
            if it["values_only"]:
                return np.array([ph["psi"][-1] - psi_goal]), None
            return np.array([ph["psi"][-1] - psi_goal]), ph["dpsi_dz"][-1][None]
        eq = self._add(Block("roll_completed", "eq", 1, "rad", "roll"), fun_done)
        return (ineq,) + rate + (land, eq)

    def _check_initial_clearance(self, sample):
        """A task that starts with a roll: the object's start pose, which the planner cannot
        move, must not sink into an obstacle (by more than the re-check's clearance
        tolerance) -- the obstacle rows the roll block leaves out at its first sample."""
        from .recheck import TOLERANCES
        task = self.task
        rows = sample(np.array([task.initial_theta]), np.array([task.initial_dtheta]),
                      np.zeros(1), np.array([self.roll["psi0"]]), np.zeros(1),
                      np.ones(1))[6:, 0]
        depth = -float(np.min(rows)) * self.opts["clearance_scale"]
        if depth > TOLERANCES["clearance"]:
            names = [ob.name for ob in task.obstacles]
            raise ValueError(f"task {task.name!r}: the object's initial pose sinks "
                             f"{depth * 1e3:.3f} mm into obstacle "
                             f"{names[int(np.argmin(rows))]!r}")

    def _add_roll_min_rate(self):
        """The least roll rate (planner option ``roll_min_rate``, off at 0): at every roll
        sample k after the onset, in the roll's sense,

            sense dpsi_k >= w_min min(1, ((t_k - t_roll) / t_ramp)^2),

        scaled by w_min.  A roll that is slow where its CM passes over the pivot (an
        inverted pendulum there, whose errors grow about e^(14 t) for the block) hangs on
        the last bits of its energy: a late onset or a small model difference decides how
        long it balances and how fast it lands.  The ramp lets it start from rest."""
        w_min = float(self.opts["roll_min_rate"])
        if w_min <= 0:
            return ()
        ramp = float(self.opts["roll_rate_ramp"])
        if ramp <= 0:
            raise ValueError(f"planner option roll_rate_ramp must be > 0, got {ramp}")
        sense = float(np.sign(self.roll["psi_goal"] - self.roll["psi0"]))
        frac = np.linspace(0.0, 1.0, self.p_roll)[1:]
        i_roll = self.i_dur["roll"]

        def fun(it):
            ph = it["phase"]["roll"]
            d = float(it["dur"]["roll"])
            u = frac * d / ramp
            ramped = u < 1.0
            need = np.where(ramped, u * u, 1.0)
            vals = sense * ph["dpsi"][1:] / w_min - need
            if it["values_only"]:
                return vals, None
            jac = sense * ph["ddpsi_dz"][1:] / w_min
            jac[:, i_roll] -= np.where(ramped, 2.0 * u * frac / ramp, 0.0)
            return vals, jac
        return (self._add(Block("roll_min_rate", "ineq", self.p_roll - 1,
                                "roll_min_rate (rad/s)", "roll"), fun),)

    # flight ------------------------------------------------------------------------------
    def _catch_brake(self):
        """A: the arm's braking acceleration on its bang-bang path to the catch, rad/s^2."""
        arm = self.arm
        return self.opts["brake_fraction"] * arm.motor.peak_torque / arm.inertia

    def _surface_table(self):
        """(n_surfaces, 7): each arm surface's start (x, y), tangent, normal and length
        (Surface computes them per access)."""
        return np.array([[sf.start[0], sf.start[1], sf.tangent[0], sf.tangent[1],
                          sf.normal[0], sf.normal[1], sf.length] for sf in self.arm.surfaces],
                        dtype=float)

    def _settle_pivots(self):
        """(QX, QY) (len(SETTLE_FRACTIONS),): the pinned vertex of a vertex touchdown, in
        world axes, at each settling angle of the pivot on the resting arm (independent of
        the design vector)."""
        catch = self.catch
        angs = [catch["phi_land"] + frac * (catch["settle"] - catch["psi"])
                for frac in SETTLE_FRACTIONS]
        vB_ = catch["v_B"]
        QX = np.array([np.cos(a) * vB_[0] - np.sin(a) * vB_[1] for a in angs])
        QY = np.array([np.sin(a) * vB_[0] + np.cos(a) * vB_[1] for a in angs])
        return QX, QY

    def _release_fun_reference(self):
        """Complex-safe map (theta, dtheta, psi, dpsi, t_f, mu) -> flight block values, and
        the block's row counts (n_goal, n_catch).

        The numpy reference of the compiled kernels that the planner evaluates
        (:meth:`_release_kernel`, :mod:`dynmanip_core._flight_numba`):
        ``test/test_flight_kernel.py`` checks that they compute the same rows."""
        obj, arm, opts = self.obj, self.arm, self.opts
        last = self.contact_phases[-1]
        if last == "roll":
            P, v, beta = self.roll["P"], self.roll["v_B"], self.surface.angle
        else:
            g = self.geom[last]
            c, phi_L = g["c_L"], g["phi_L"]
        goal = self.goal_values
        A = self._catch_brake()
        pscale = opts["position_scale"]
        catch = self.catch
        nclear = self.p - 2
        fr = np.linspace(0.0, 1.0, self.p)[1:-1]
        verts = obj.vertices
        # per-evaluation constants, computed once: the vertices as a leading axis, each
        # surface's (start, tangent, normal, length)
        VX = verts[:, 0].reshape(-1, 1, 1, 1)
        VY = verts[:, 1].reshape(-1, 1, 1, 1)
        # (start, tangent, normal, length) along axis 1 (axis 0: the vertices), each
        # (n_surfaces, 1, 1, 1)
        SX, SY, STX, STY, SNX, SNY, SLEN = (col.reshape(-1, 1, 1, 1)
                                            for col in self._surface_table().T)
        if catch is not None and not catch["flush"]:
            # the settling angles' pivots, a leading axis over the fractions
            QX, QY = self._settle_pivots()

        def fun(th, dth, psi, dpsi, tf, mu):
            mu = mu * (1.0 - self.opts["friction_reserve"])
            ct, st = np.cos(th), np.sin(th)
            if last == "roll":
                cb, sb = np.cos(beta + psi), np.sin(beta + psi)
                rx = cb * v[0] - sb * v[1]
                ry = sb * v[0] + cb * v[1]
                w = dth + dpsi
                # world: x = R(P - r); v = dth perp(R P) - w perp(R r)
                PxW, PyW = ct * P[0] - st * P[1], st * P[0] + ct * P[1]
                rxW, ryW = ct * rx - st * ry, st * rx + ct * ry
                x0, y0 = PxW - rxW, PyW - ryW
                vx0 = -dth * PyW + w * ryW
                vy0 = dth * PxW - w * rxW
                phi0 = th + beta + psi
            else:
                x0, y0 = ct * c[0] - st * c[1], st * c[0] + ct * c[1]
                vx0, vy0 = -dth * y0, dth * x0
                w = dth + 0.0 * psi
                phi0 = th + phi_L
            xf = x0 + vx0 * tf
            yf = y0 + vy0 * tf - 0.5 * GRAVITY * tf ** 2
            phif = phi0 + w * tf
            state = {"x": xf, "y": yf, "phi": phif, "dx": vx0, "dy": vy0 - GRAVITY * tf,
                     "dphi": w}
            scales = {"x": pscale, "y": pscale, "phi": 1.0, "dx": 1.0, "dy": 1.0, "dphi": 1.0}
            out = [(state[k] - goal[k]) / scales[k] for k in ("x", "y", "phi", "dx", "dy",
                                                              "dphi") if k in goal]
            if catch is not None:
                thc = catch["theta"]
                # time-optimal bang-bang from (th, dth) to rest at thc; first arc must brake
                stop = dth * dth / (2 * A) * np.sign(dth.real)
                d = thc - th
                s = np.where((d - stop).real >= 0, 1.0, -1.0)
                q = s * A * d + 0.5 * dth ** 2
                vp = s * np.sqrt(q)
                tbb = (2 * vp - dth) / (s * A)
                out.append((tf - tbb - opts["catch_margin"]) / 0.1)
                out.append(np.sign(dth.real) * (th + stop - thc))  # braking first: rad
                m, I = obj.mass, obj.inertia
                nW, tW = catch["n_W"], catch["t_W"]
                e = opts["cone_margin"]
                mg = m * GRAVITY
                if not opts["catch_impact"]:
                    pass
                elif catch["flush"]:
                    # the edge lands flat: a plastic line impact stops the object on the
                    # resting arm at once.  The impulse (J = -m v, angular -I w) must be in
                    # the line contact's cone (the grasp cone with impulses for forces), and
                    # both ends of the edge must be approaching the surface.
                    cf, sf_ = np.cos(phif), np.sin(phif)
                    (ax_, ay_), (bx_, by_) = catch["edge_B"]
                    q1x, q1y = cf * ax_ - sf_ * ay_, sf_ * ax_ + cf * ay_
                    q2x, q2y = cf * bx_ - sf_ * by_, sf_ * bx_ + cf * by_
                    Jx, Jy = -m * state["dx"], -m * state["dy"]
                    Jn = Jx * nW[0] + Jy * nW[1]
                    Jt = Jx * tW[0] + Jy * tW[1]
                    q1n = q1x * nW[0] + q1y * nW[1]
                    q1t = q1x * tW[0] + q1y * tW[1]
                    L = float(np.hypot(bx_ - ax_, by_ - ay_))
                    Hang = -I * w
                    j2n = (Hang - (q1t * Jn - q1n * Jt)) / L
                    j1n = Jn - j2n
                    v1n = (state["dx"] - w * q1y) * nW[0] + (state["dy"] + w * q1x) * nW[1]
                    v2n = (state["dx"] - w * q2y) * nW[0] + (state["dy"] + w * q2x) * nW[1]
                    out += [j1n / m - e, j2n / m - e, (mu * Jn - Jt) / m - e,
                            (mu * Jn + Jt) / m - e, -v1n - e, -v2n - e]
                else:
                    # touchdown on the resting arm: a plastic impact at the landing vertex that
                    # sticks needs its impulse J = -K^-1 v_c inside the friction cone, with
                    # K = I2/m + perp(r) perp(r)^T / I; afterwards the object must turn about
                    # the vertex towards the edge it settles on (the paper's over-rotation
                    # "to counteract its angular velocity").
                    vB = catch["v_B"]
                    cf, sf_ = np.cos(phif), np.sin(phif)
                    rx = cf * vB[0] - sf_ * vB[1]
                    ry = sf_ * vB[0] + cf * vB[1]
                    vcx = state["dx"] - w * ry
                    vcy = state["dy"] + w * rx
                    Jx, Jy = sticking_impulse(rx, ry, vcx, vcy, m, I)
                    Jn = Jx * nW[0] + Jy * nW[1]
                    Jt = Jx * tW[0] + Jy * tW[1]
                    out.append((mu * Jn - Jt) / m - e)  # m/s
                    out.append((mu * Jn + Jt) / m - e)
                    w_after = (I * w + m * (-rx * state["dy"] + ry * state["dx"])) \
                        / (I + m * (rx * rx + ry * ry))
                    out.append(catch["turn"] * w_after)  # rad/s
                    # ... and the pivot on the resting arm must hold right after it: the pin
                    # force F = m (-g - alpha perp(r) + w'^2 r), alpha = r x (-g) / (rho^2 + r^2),
                    # inside the friction cone (else the object bounces off or slides)
                    alpha = (rx * GRAVITY) / (obj.rho ** 2 + rx * rx + ry * ry)
                    Fx = m * (alpha * ry + w_after ** 2 * rx)
                    Fy = m * (GRAVITY - alpha * rx + w_after ** 2 * ry)
                    Fn = Fx * nW[0] + Fy * nW[1]
                    Ft = Fx * tW[0] + Fy * tW[1]
                    mg = m * GRAVITY
                    out.append((mu * Fn - Ft) / mg - e)
                    out.append((mu * Fn + Ft) / mg - e)
                    # ... and all the way until the edge lands: on the resting arm the pivot
                    # conserves energy, 0.5 (I + m r^2) w^2 + m g y_cm = const, which gives w at
                    # each psi between touchdown and the settling angle
                    D = obj.rho ** 2 + rx * rx + ry * ry
                    yc0 = -ry
                    # at every settling fraction at once (axis 0), rows in the order
                    # (cone -, cone +, w2) per fraction
                    qx = QX.reshape((-1,) + (1,) * np.ndim(w_after))
                    qy = QY.reshape(qx.shape)
                    w2 = w_after ** 2 - 2 * GRAVITY * (-qy - yc0) / D
                    al = qx * GRAVITY / D
                    Fx = m * (al * qy + w2 * qx)
                    Fy = m * (GRAVITY - al * qx + w2 * qy)
                    Fn = Fx * nW[0] + Fy * nW[1]
                    Ft = Fx * tW[0] + Fy * tW[1]
                    settle_rows = np.stack([(mu * Fn - Ft) / mg - e, (mu * Fn + Ft) / mg - e,
                                            w2], 1)  # w2: rad^2/s^2, it keeps turning
                    out.extend(settle_rows.reshape((-1,) + settle_rows.shape[2:]))
                # clearance: every vertex stays on the outer side of every arm surface it
                # is over, at flight samples, with the arm on its bang-bang path
                t1 = (vp - dth) / (s * A)
                th1 = th + dth * t1 + 0.5 * s * A * t1 ** 2
                tt = tf[..., None] * fr  # (k, 1, p-2)
                t1e, tbbe = t1[..., None], tbb[..., None]
                the, dthe, se, vpe, th1e = (th[..., None], dth[..., None], s[..., None],
                                            vp[..., None], th1[..., None])
                tb = tt - t1e
                tha = np.where(tb.real <= 0, the + dthe * tt + 0.5 * se * A * tt ** 2,
                               np.where((tt - tbbe).real <= 0,
                                        th1e + vpe * tb - 0.5 * se * A * tb ** 2, thc))
                xo = x0[..., None] + vx0[..., None] * tt
                yo = y0[..., None] + vy0[..., None] * tt - 0.5 * GRAVITY * tt ** 2
                po = phi0[..., None] + w[..., None] * tt
                cp, sp = np.cos(po), np.sin(po)
                ca, sa = np.cos(tha), np.sin(tha)
                # every vertex at once (axis 0), every surface (axis 1): terms in the
                # order vertex 0 on each surface, vertex 1 on each, ...
                vxw = xo + cp * VX - sp * VY
                vyw = yo + sp * VX + cp * VY
                lx = ca * vxw + sa * vyw
                ly = -sa * vxw + ca * vyw
                # every surface at once (axis 1 after the vertices)
                rel_x, rel_y = lx[:, None] - SX, ly[:, None] - SY
                along = rel_x * STX + rel_y * STY
                height = rel_x * SNX + rel_y * SNY
                over = (along.real >= 0) & (along.real <= SLEN) & (height.real > -arm.width)
                clear = np.where(over, height / opts["clearance_scale"], 1.0 + 0.0 * height)
                clear = clear.reshape((-1,) + clear.shape[2:])
                clear = np.moveaxis(_cmin(clear), -1, 0)  # lowest vertex: (p - 2, k, 1)
                return np.concatenate([np.stack(out), clear])
            return np.stack(out)
        n_goal = len([k for k in ("x", "y", "phi", "dx", "dy", "dphi") if k in goal])
        n_touch = 0 if catch is None or not opts["catch_impact"] else (
            6 if catch["flush"] else 5 + 3 * len(SETTLE_FRACTIONS))
        n_catch = 0 if catch is None else n_touch + 2 + nclear
        return fun, n_goal, n_catch

    def _release_kernel(self):
        """The compiled flight block of this problem (:class:`_FlightKernel`): the constants
        of :meth:`_release_fun_reference`, computed by the same expressions, for the
        kernels of :mod:`dynmanip_core._flight_numba`."""
        obj, arm, opts = self.obj, self.arm, self.opts
        last = self.contact_phases[-1]
        prm = {"gravity": GRAVITY, "h": CS_H, "reserve": opts["friction_reserve"],
               "A": self._catch_brake(), "pscale": opts["position_scale"],
               "catch_margin": opts["catch_margin"], "cone": opts["cone_margin"],
               "clearance_scale": opts["clearance_scale"], "width": arm.width,
               "m": obj.mass, "I": obj.inertia, "rho2": obj.rho ** 2,
               "mg": obj.mass * GRAVITY}
        if last == "roll":
            P, v = self.roll["P"], self.roll["v_B"]
            prm.update(P0=P[0], P1=P[1], v0=v[0], v1=v[1], beta=self.surface.angle)
        else:
            g = self.geom[last]
            prm.update(c0=g["c_L"][0], c1=g["c_L"][1], phi_L=g["phi_L"])
        scale = {"x": opts["position_scale"], "y": opts["position_scale"]}
        goal = [(k, self.goal_values[k], scale.get(k, 1.0))
                for k in ("x", "y", "phi", "dx", "dy", "dphi") if k in self.goal_values]
        catch = self.catch
        settle = np.zeros((0, 2))
        if catch is None:
            touchdown = "none"
        else:
            prm.update(thc=catch["theta"], nW0=catch["n_W"][0], nW1=catch["n_W"][1],
                       tW0=catch["t_W"][0], tW1=catch["t_W"][1], turn=catch["turn"])
            if not opts["catch_impact"]:
                touchdown = "catch"
            elif catch["flush"]:
                touchdown = "flush"
                (ax_, ay_), (bx_, by_) = catch["edge_B"]
                prm.update(ax=ax_, ay=ay_, bx=bx_, by=by_,
                           L=float(np.hypot(bx_ - ax_, by_ - ay_)))
            else:
                touchdown = "vertex"
                prm.update(vB0=catch["v_B"][0], vB1=catch["v_B"][1])
                settle = np.stack(self._settle_pivots(), 1)
        return _FlightKernel(prm, goal, obj.vertices, self._surface_table(),
                             np.linspace(0.0, 1.0, self.p)[1:-1], settle, last == "roll",
                             touchdown)

    def add_flight(self):
        """The flight block: the release goal (eq) and, with a catch, the catch rows
        (ineq), functions of the release state (theta, dtheta, psi, dpsi at the end of the
        contact phases, t_flight, mu) evaluated by the compiled kernel
        (:meth:`_release_kernel`); :meth:`_flight_eval_reference` evaluates the numpy
        reference (:meth:`_release_fun_reference`) instead."""
        fun_r, n_goal, n_catch = self._release_fun_reference()
        kernel = self._release_kernel()
        last = self.contact_phases[-1]
        i_f = self.i_dur["flight"]

        def release_state(it):
            (u, du) = it["end"]
            if last == "roll":
                ph = it["phase"]["roll"]
                psi, dpsi = ph["psi"][-1], ph["dpsi"][-1]
            else:
                psi = dpsi = 0.0
            return u[0], u[1], psi, dpsi, it["dur"]["flight"], float(it["mu"])

        # d (release state) / dz: its constant rows (t_f, mu) made once; psi and dpsi are
        # constant (0) after a grasp
        dq0 = np.zeros((6, self.n))
        dq0[4, i_f] = 1.0
        if self.mu_free:
            dq0[5, self.i_mu] = 1.0

        def chain(it, parts):
            """The partials (m, 6) w.r.t. the release state -> the Jacobian (m, n)."""
            dq = dq0.copy()
            dq[0:2] = it["end"][1][0:2]
            if last == "roll":
                ph = it["phase"]["roll"]
                dq[2] = ph["dpsi_dz"][-1]
                dq[3] = ph["ddpsi_dz"][-1]
            return parts @ dq

        def evaluate(it):
            x = release_state(it)
            if it["values_only"]:
                return kernel.values(*x), None
            vals, parts = kernel.jacobian(*x)
            return vals, chain(it, parts)

        def evaluate_reference(it):
            vals, parts = complex_step(fun_r, [np.array([q]) for q in release_state(it)],
                                       values_only=it["values_only"])
            if parts is None:
                return vals[:, 0], None
            return vals[:, 0], chain(it, parts[:, 0])  # (m,), (m, 6) -> (m, n)
        self._flight_eval_reference = evaluate_reference
        self._flight_eval = evaluate
        eq = self._add(Block("release_goal", "eq", n_goal, "position_scale m; rad; m/s",
                             "flight"), lambda it: self._flight_part(it, 0, n_goal))
        blocks = [eq]
        if n_catch:
            blocks.append(self._add(Block("catch", "ineq", n_catch,
                                          "0.1 s (catch time); rad (brake first); "
                                          "clearance_scale m", "flight"),
                                    lambda it: self._flight_part(it, n_goal, n_goal + n_catch)))
        return blocks

    def _flight_part(self, it, a, b):
        key = "flight_values" if it["values_only"] else "flight_vals"
        if key not in it:
            if "flight_vals" in it:  # values wanted, and the full evaluation is at hand
                it[key] = (it["flight_vals"][0], None)
            else:
                it[key] = self._flight_eval(it)
        vals, jac = it[key]
        return vals[a:b], None if jac is None else jac[a:b]

    def add_defaults(self):
        """The constraint set of paper section 5.1.2 for this task's phases."""
        self.add_initial_state()
        self.add_speed_limits()
        for key in self.contact_phases:
            if key == "roll":
                self.add_roll()
            else:
                self.add_grasp(key)
        if self.has_flight:
            self.add_flight()
        elif self.task.end_at_rest:
            self.add_end_state()
        if self.task.theta_end is not None:
            self.add_end_angle()
        return self

    def add_end_angle(self):
        """The arm's angle at the motion's end within the task's ``theta_end``."""
        lo_hi = self.task.theta_end

        def fun_end(it):
            (u, du) = it["end"]
            return np.array([u[0] - lo_hi[0], lo_hi[1] - u[0]]), \
                None if du is None else np.stack([du[0], -du[0]])
        return self._add(Block("end_angle", "ineq", 2, "rad"), fun_end)

    # ------------------------------------------------------------------ evaluation
    def objective(self, z, jac=True):
        """(f, gradient) at z; (f, None) if not ``jac``."""
        it = self.iterate(z, jac=jac)
        task = self.task
        f = 0.0
        g = np.zeros(self.n) if jac else None
        if task.objective in ("min_mu", "mix") and self.mu_free:
            f += it["mu"]
            if jac:
                g[self.i_mu] = 1.0
        if task.objective in ("impact_velocity", "mix"):
            if self.roll is None:
                raise ValueError(f"task {task.name!r}: objective {task.objective!r} needs a roll")
            ph = it["phase"]["roll"]
            L = self.obj.edge_length(self.roll["land_edge"])
            vs = self.opts["impact_scale"]
            w = task.objective_weight if task.objective == "mix" else 1.0
            v_imp = L * ph["dpsi"][-1] / vs
            f += w * v_imp ** 2
            if jac:
                g += w * 2 * v_imp * L / vs * ph["ddpsi_dz"][-1]
        return f, g

    def objective_value(self, z):
        return self.objective(z, jac=False)[0]

    def objective_gradient(self, z):
        return self.objective(z)[1]

    def constraint_values(self, z, kind, jac=True):
        """Stacked values (m,) and Jacobian (m, n) of the blocks of ``kind`` at z; with
        ``jac`` False (values, None), skipping the derivatives (same values)."""
        it = self.iterate(z, jac=jac)
        key = "vals_" + kind
        funs = self._funs_of_kind.get(kind)
        if funs is None:  # the blocks of this kind, in order (made again after an _add)
            funs = self._funs_of_kind[kind] = [
                fun for block, fun in zip(self.blocks, self._block_funs) if block.kind == kind]
        if not jac:
            if key in it:
                return it[key][0], None
            vkey = "values_" + kind
            if vkey not in it:
                it["values_only"] = True
                try:
                    vals = [fun(it)[0] for fun in funs]
                finally:
                    it["values_only"] = False
                it[vkey] = np.concatenate(vals) if vals else np.zeros(0)
            return it[vkey], None
        if key not in it:
            vals, jacs = [], []
            for fun in funs:
                v, j = fun(it)
                vals.append(v)
                jacs.append(j)
            it[key] = (np.concatenate(vals) if vals else np.zeros(0),
                       np.concatenate(jacs) if jacs else np.zeros((0, self.n)))
        return it[key]

    def block_report(self, z):
        """Worst violation per block at z: list of (block, worst) with worst >= 0."""
        it = self.iterate(z)
        out = []
        for block, fun in zip(self.blocks, self._block_funs):
            v, _ = fun(it)
            worst = float(np.max(np.abs(v))) if block.kind == "eq" else \
                float(max(0.0, -np.min(v))) if len(v) else 0.0
            out.append((block, worst))
        return out
