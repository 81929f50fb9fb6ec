"""``dynmanip simulate``: run the hybrid simulator from the command line.

    dynmanip simulate PLAN.json [--mu-true MU] [--settle S] [--plot FILE]
        replay a plan file with the true friction coefficient and say whether the object
        reached the plan's goal as planned (exit status 0), or missed it, or reached it
        only after an event the plan did not foresee, a slip, an early roll or a flight
        (status 1: the plan failed, even where the object ends near its goal);
    dynmanip simulate PLAN.json --tolerance [--frequency F] [--amplitudes A,B,...]
        how much tracking error the plan tolerates: replay it with a smooth arm disturbance
        of growing amplitude (0.1 to 20 mrad, at F Hz, default 4) and report the largest at
        which the object still reaches the goal (dynmanip_core.robustness);
    dynmanip simulate [--swing ACCEL] [--object NAME] [--surface NAME] [--position S]
                      [--duration S] [--mu-true MU] [--plot FILE]
        swing the configured arm from rest at theta = 0 with constant angular acceleration
        ACCEL (rad/s^2) with the object lying on a surface, and print the mode changes and
        the final state.

The true friction coefficient defaults to config/world.yaml's ``mu_true``.  Bad input (a plan
file that is missing or malformed, an unknown object or surface) exits with status 2.
"""
from __future__ import annotations

import argparse
import math

from . import UsageError
from .cli_plan import check_folder, check_plot

DEFAULT_SWING = 3.0  # rad/s^2
DEFAULT_DURATION = 1.0  # s
MIN_DT = 1e-5  # s: the smallest --dt (the simulator records every step: 1e5 samples a second)


def positive_number(text):
    """An argparse type: a positive finite number (also the ROS commands' seconds)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def _finite(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return value


def _step(text):
    value = positive_number(text)
    if value < MIN_DT:
        raise argparse.ArgumentTypeError(f"{text!r} is below the smallest step, {MIN_DT:g} s")
    return value


def _amplitudes(text):
    values = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item!r} in {text!r} is not a number") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"{item!r} in {text!r} must be a positive "
                                             f"number of mrad")
        values.append(value * 1e-3)
    if values != sorted(values):
        raise argparse.ArgumentTypeError(f"amplitudes {text!r} must be in ascending order")
    return tuple(values)


def register(subparsers):
    p = subparsers.add_parser(
        "simulate", help="replay a plan, or swing the arm with an object, in the simulator",
        description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("plan", nargs="?", metavar="PLAN", help="plan file (JSON) to replay")
    p.add_argument("--swing", type=_finite, metavar="ACCEL", default=None,
                   help=f"without PLAN: constant arm acceleration, rad/s^2 (default "
                        f"{DEFAULT_SWING})")
    p.add_argument("--mu-true", type=positive_number, metavar="MU", default=None,
                   help="true friction coefficient (default: config/world.yaml)")
    p.add_argument("--object", metavar="NAME", default=None,
                   help="without PLAN: object from config/objects.yaml (default: block, or "
                        "the first)")
    p.add_argument("--surface", metavar="NAME", default="top",
                   help="without PLAN: arm surface the object lies on (default: top)")
    p.add_argument("--position", type=_finite, metavar="S", default=None,
                   help="without PLAN: arc length (m) of the object's centre along the "
                        "surface (default: 3/4 of its length)")
    p.add_argument("--duration", type=positive_number, metavar="S", default=None,
                   help=f"without PLAN: simulated time, s (default {DEFAULT_DURATION})")
    p.add_argument("--settle", type=positive_number, metavar="S", default=1.0,
                   help="with PLAN: time the arm is held after the plan ends, s (default 1)")
    p.add_argument("--dt", type=_step, metavar="S", default=1e-3,
                   help=f"simulator step, s: the result is sampled every step (a mode "
                        f"change is located inside a step, whatever its length); at least "
                        f"{MIN_DT:g} (default 0.001)")
    p.add_argument("--tolerance", action="store_true",
                   help="with PLAN: find the largest tracking error (a smooth arm "
                        "disturbance) at which the object still reaches the goal")
    p.add_argument("--frequency", type=positive_number, metavar="F", default=None,
                   help="with --tolerance: frequency of the disturbance, Hz (default 4)")
    p.add_argument("--amplitudes", type=_amplitudes, metavar="A,B,...", default=None,
                   help="with --tolerance: peak disturbances to try, mrad, ascending "
                        "(default 0.1,0.2,0.5,1,2,5,10,20)")
    p.add_argument("--plot", metavar="FILE", default=None, help="write a PNG figure")
    p.add_argument("--config", metavar="DIR", default=None,
                   help="config folder (default: the package's config/)")
    p.set_defaults(func=run)
    return p


def _library(config_dir):
    from .config import ConfigError, load_library
    try:
        return load_library(config_dir)
    except (ConfigError, OSError) as exc:
        raise UsageError(str(exc)) from None


def _mu_true(args, library):
    if args.mu_true is not None:
        return args.mu_true
    world = getattr(library, "world", None)
    if world is None:
        raise UsageError("no true friction coefficient: give --mu-true or config/world.yaml")
    return float(world.mu_true)


def _print_events(events):
    if not events:
        print("events: none")
        return
    print("events:")
    for ev in events:
        print(f"  t={ev.t:9.5f} s  {ev.from_mode:>9} -> {ev.to_mode:<9}  {ev.why}")


def _print_final(res):
    i = -1
    print(f"final state (t={res.t[i]:.3f} s): mode {res.mode[i]}"
          f"{' on ' + res.surface[i] if res.surface and res.surface[i] else ''}, "
          f"x {res.x[i]:+.4f} m, y {res.y[i]:+.4f} m, phi {res.phi[i]:+.4f} rad, "
          f"dx {res.dx[i]:+.3f} m/s, dy {res.dy[i]:+.3f} m/s, dphi {res.dphi[i]:+.3f} rad/s")


def run(args) -> int:
    # checks of the request that need no simulation, before any
    if args.config is not None:
        check_folder("--config", args.config)
    if args.plan is not None:
        for flag in ("swing", "object", "position", "duration"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag} applies to the built-in swing, not to a plan replay")
        for flag in ("frequency", "amplitudes"):
            if getattr(args, flag) is not None and not args.tolerance:
                raise UsageError(f"--{flag} applies to --tolerance")
        if args.tolerance:
            if args.plot:
                raise UsageError("--plot applies to a plain replay, not to --tolerance")
            return _run_tolerance(args)
        if args.plot:
            check_plot("--plot", args.plot)
        return _run_plan(args)
    for flag in ("tolerance", "frequency", "amplitudes"):
        if getattr(args, flag) not in (None, False):
            raise UsageError(f"--{flag} needs a PLAN to replay")
    if args.plot:
        check_plot("--plot", args.plot)
    return _run_swing(args)


def _load_plan(args):
    from .cli_plan import error_text
    from .plan import Plan
    try:
        plan = Plan.load(args.plan)
    except FileNotFoundError:
        raise UsageError(f"plan file {args.plan!r} not found") from None
    except IsADirectoryError:
        raise UsageError(f"{args.plan}: not a usable plan file (it is a folder)") from None
    except OSError as exc:
        raise UsageError(f"{args.plan}: cannot read it ({exc.strerror or exc})") from None
    except (ValueError, KeyError) as exc:
        raise UsageError(f"{args.plan}: not a usable plan file ({error_text(exc)})") from None
    if plan.arm is None:
        raise UsageError(f"{args.plan}: the plan has no arm trajectory ({plan.message})")
    return _library(args.config), plan


def _run_tolerance(args) -> int:
    import time

    from .robustness import DEFAULT_AMPLITUDES, DEFAULT_FREQUENCY, tracking_tolerance
    library, plan = _load_plan(args)
    mu_true = _mu_true(args, library)
    freq = DEFAULT_FREQUENCY if args.frequency is None else args.frequency
    print(f"plan {plan.task!r} (planned mu {plan.mu:.4g}): tracking tolerance with mu_true "
          f"{mu_true:g}, disturbance at {freq:g} Hz")
    t_start = time.perf_counter()

    def progress(row):
        worst = max(row, key=lambda r: (not r.reached, r.position_error))
        print(f"  {row[0].amplitude * 1e3:6.2f} mrad: {sum(r.reached for r in row)} of "
              f"{len(row)} phases reach the goal; worst position error "
              f"{worst.position_error * 1e3:.1f} mm, angle error "
              f"{math.degrees(worst.angle_error):.2f} deg  "
              f"({time.perf_counter() - t_start:.1f} s)", flush=True)

    try:
        result = tracking_tolerance(plan, library, mu_true, amplitudes=args.amplitudes
                                    or DEFAULT_AMPLITUDES, frequency=freq,
                                    progress=progress, settle=args.settle, dt=args.dt)
    except ValueError as exc:
        raise UsageError(f"{args.plan}: {exc}") from None
    print(result.summary())
    return 0 if result.tolerated is not None else 1


def _run_plan(args) -> int:
    from .simulator import replay_plan
    library, plan = _load_plan(args)
    mu_true = _mu_true(args, library)
    try:
        result = replay_plan(plan, library, mu_true, settle=args.settle, dt=args.dt)
    except ValueError as exc:
        raise UsageError(f"{args.plan}: {exc}") from None
    print(f"plan {plan.task!r} (planned mu {plan.mu:.4g}) replayed with mu_true {mu_true:g}")
    _print_events(result.events)
    _print_final(result.sim)
    print(result.message)
    if result.reached and not result.ok:
        print("not as planned: the object ends on its goal, but after an event the plan did "
              "not foresee (exit status 1)")
    if args.plot:
        from .plotting import plot_simulation
        try:
            path = plot_simulation(result.sim, args.plot, arm_motion=plan.arm,
                                   title=f"replay of {plan.task} (mu_true {mu_true:g})")
        except OSError as exc:
            raise UsageError(f"--plot {args.plot}: cannot write it: {exc}") from None
        print(f"wrote {path}")
    return 0 if result.ok else 1


def resting_edge(obj) -> int:
    """The edge a convex object rests on most stably: the one nearest its centre of mass."""
    best, best_d = 0, math.inf
    for i in range(obj.n_vertices):
        a, b = obj.edge(i)
        ex, ey = b - a
        d = abs(a[0] * ey - a[1] * ex) / math.hypot(ex, ey)  # distance from CM to the line
        if d < best_d:
            best, best_d = i, d
    return best


def _run_swing(args) -> int:
    from .model import Contact
    from .simulator import simulate
    library = _library(args.config)
    objects = library.objects
    if not objects:
        raise UsageError("config/objects.yaml defines no object")
    name = args.object or ("block" if "block" in objects else next(iter(objects)))
    if name not in objects:
        raise UsageError(f"unknown object {name!r}; known: {', '.join(sorted(objects))}")
    obj = objects[name]
    arm = library.arm
    try:
        surface = arm.surface(args.surface)
    except KeyError:
        raise UsageError(f"unknown surface {args.surface!r}; known: "
                         f"{', '.join(s.name for s in arm.surfaces)}") from None
    edge = resting_edge(obj)
    length = obj.edge_length(edge)
    centre = 0.75 * surface.length if args.position is None else args.position
    s = centre - 0.5 * length
    if s < 0 or s + length > surface.length:
        raise UsageError(f"--position {centre:g} puts the {length:.3f} m edge of {name!r} "
                         f"off surface {surface.name!r} (0 .. {surface.length:.3f} m)")
    accel = DEFAULT_SWING if args.swing is None else args.swing
    duration = DEFAULT_DURATION if args.duration is None else args.duration
    mu_true = _mu_true(args, library)

    def motion(t):
        return 0.5 * accel * t * t, accel * t, accel

    lo, hi = arm.theta_limits
    theta_end = 0.5 * accel * duration ** 2
    print(f"swing: {name!r} on {surface.name!r} (edge {edge} at s {s:.3f} m), arm from rest at "
          f"0 rad with {accel:g} rad/s^2 for {duration:g} s, mu_true {mu_true:g}")
    if not lo <= theta_end <= hi:
        print(f"note: the arm passes its joint limits [{lo:g}, {hi:g}] rad (reaches "
              f"{theta_end:.2f} rad); simulated anyway")
    res = simulate(arm, obj, mu_true, Contact(surface.name, s, edge=edge), motion, duration,
                   dt=args.dt)
    _print_events(res.events)
    _print_final(res)
    if args.plot:
        from .plotting import plot_simulation
        try:
            path = plot_simulation(res, args.plot,
                                   title=f"{name} on {surface.name}: swing {accel:g} "
                                         f"rad/s^2, mu_true {mu_true:g}")
        except OSError as exc:
            raise UsageError(f"--plot {args.plot}: cannot write it: {exc}") from None
        print(f"wrote {path}")
    return 0
