"""``dynmanip plan``: plan a task (or a composed sequence) and write its plan file.

    dynmanip plan TASK [-o FILE] [--plot FILE] [--set KEY=VALUE ...]
                       [--option NAME=VALUE ...] [--starts N] [--workers N]

loads the planner's compiled kernels first (a line with their time, about a second; the
helper processes of --workers above 1 load theirs meanwhile), so that the starts' times are
their solving alone; prints one progress line per start (start, iterations, mu, feasible,
time) and a summary;
writes the plan file (JSON, docs/plan-file.md) to FILE (default out/TASK.plan.json); exit
status 0 if a feasible plan was found, 1 if not, 2 for a bad request.  A bad request (an
unknown task, a bad override or option, a plan file or figure that cannot be written there,
a figure format matplotlib does not write) is refused before planning starts.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

from . import UsageError


def register(subparsers):
    p = subparsers.add_parser("plan", help="plan a task and write its plan file",
                              description=__doc__.split("\n\n", 1)[1],
                              formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("task", metavar="TASK", help="task or sequence name from config/tasks.yaml")
    p.add_argument("-o", "--output", metavar="FILE", default=None,
                   help="plan file to write (default out/TASK.plan.json)")
    p.add_argument("--plot", metavar="FILE", default=None,
                   help="draw the plan to a figure, its format from the extension (.png, "
                        ".pdf, .svg, ...); not drawn if no feasible plan is found")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override a task field, e.g. --set goal.theta=-0.6 (repeatable)")
    p.add_argument("--option", metavar="NAME=VALUE", action="append", default=[],
                   help="a planner option over the task's own (names and types of "
                        "dynmanip_core.problem.PLANNER_DEFAULTS), e.g. --option slsqp=numba "
                        "(repeatable; for a sequence, over each step's)")
    p.add_argument("--starts", type=int, default=None, metavar="N",
                   help="random starts in addition to the task-shaped guesses, for every "
                        "task planned (default: each task's planner option random_starts)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="processes solving the starts, this one included (default: the "
                        "number of CPUs, %(default)s here); the plan is the same for any N")
    p.add_argument("--config", metavar="DIR", default=None, help="config folder")
    p.set_defaults(func=run)


def output_problem(path) -> str | None:
    """Why a file cannot be written at ``path``, or None: it is a folder, or not writable,
    or the nearest existing folder above it is not a folder or not writable (the folders in
    between are made when the file is written)."""
    from .resources import folder_problem
    path = Path(path)
    if path.is_dir():
        return "is a folder"
    if path.exists() or path.is_symlink():
        return None if os.access(path, os.W_OK) else "is not writable"
    return folder_problem(path.parent)


def check_output(flag: str, path):
    """UsageError naming ``flag`` and ``path`` unless a file can be written there."""
    reason = output_problem(path)
    if reason:
        raise UsageError(f"{flag} {path}: cannot write there: {reason}")


def plot_formats() -> dict:
    """The file formats matplotlib can save a figure in: extension -> description."""
    from matplotlib.backend_bases import FigureCanvasBase
    return FigureCanvasBase.get_supported_filetypes()


def check_plot(flag: str, path):
    """UsageError naming ``flag`` and ``path`` unless a figure can be saved there: a
    writable place (:func:`check_output`) with an extension matplotlib saves (.png, .pdf,
    .svg, ...)."""
    formats = plot_formats()
    ext = Path(path).suffix[1:].lower()
    if ext not in formats:
        what = (f"extension '.{ext}' is not a format matplotlib can write" if ext
                else "no extension to name the figure's format")
        raise UsageError(f"{flag} {path}: {what} (use one of "
                         f"{', '.join('.' + e for e in sorted(formats))})")
    check_output(flag, path)


def check_folder(flag: str, path):
    """UsageError naming ``flag`` unless ``path`` is an existing folder (a config folder)."""
    folder = Path(path)
    if not folder.is_dir():
        why = "does not exist" if not folder.exists() else "is not a folder"
        raise UsageError(f"{flag} {path}: {why}")


def error_text(exc) -> str:
    """An exception's message as given: a KeyError's str() is the repr of its argument
    (quoted), so its argument itself."""
    if isinstance(exc, KeyError) and len(exc.args) == 1:
        return str(exc.args[0])
    return str(exc)


def _assignments(items, flag, name, bare_words):
    """(key, value, item) of each ``flag NAME=VALUE`` item, the value parsed as JSON; a
    value that is not JSON is a usage error, or, with ``bare_words``, the text itself."""
    for item in items:
        if "=" not in item:
            raise UsageError(f"{flag} {item!r}: expected {name}=VALUE")
        key, text = item.split("=", 1)
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            if not bare_words:
                raise UsageError(f"{flag} {item!r}: {text!r} is not a number or JSON "
                                 f"value") from None
            value = text
        yield key.strip(), value, item


def parse_overrides(items) -> dict:
    out = {}
    for key, value, item in _assignments(items, "--set", "KEY", bare_words=False):
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"--set {item!r}: value must be finite")
        out[key] = value
    return out


def parse_options(items) -> dict:
    """``--option NAME=VALUE`` items as planner options: a JSON value, or a bare word as
    text (``slsqp=numba``), checked as a task's ``planner:`` mapping is."""
    from .config import ConfigError, planner_options
    raw = {key: value for key, value, _ in _assignments(items, "--option", "NAME",
                                                           bare_words=True)}
    try:
        return dict(planner_options("--option", raw))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


def progress_line(run: dict, name: str | None = None) -> str:
    """A start's line; for a start of a sequence's primitive (its ``task`` is not ``name``),
    the primitive's name first."""
    task = run.get("task")
    where = f"{task} " if task is not None and task != name else ""
    kind = f"({run['kind']})"
    return (f"  {where}start {run['start']:2d} {kind:10s} "
            f"iterations {run['iterations']:4d}  "
            f"mu {run['mu']:.4f}  feasible {'yes' if run['feasible'] else 'no ':3s}  "
            f"{run['time']:6.2f} s")


def worst_checked(result) -> dict:
    """The re-check's worst entry (relative to its tolerance) of a plan; of a sequence, over
    its primitives, the constraint named ``step:constraint``; {} if there is none."""
    parts = result.check.get("parts")
    if parts is None:
        return (result.check.get("worst") or [{}])[0]
    steps = [q["task"] for q in result.solver["primitives"]]  # in the order of the parts
    entries = [{**c["worst"][0], "constraint": f"{step}:{c['worst'][0]['constraint']}"}
               for step, c in zip(steps, parts) if c.get("worst")]
    return max(entries, key=lambda e: e["violation"] / e["tolerance"] if e["tolerance"]
               else e["violation"], default={})


def preflight(library, name: str, overrides: dict, options: dict):
    """The checks the planner makes of a request before it solves anything, made here so
    that a bad request is refused before the (slow) planning starts: the task or sequence
    exists, overrides apply (to a task only), each task's object exists, and the problem
    can be set up with the options (dynmanip_core.problem.check_options and the task's
    geometry).  Raises UsageError."""
    from .planner import apply_overrides, check_task_setup
    try:
        if name in library.tasks:
            tasks = [apply_overrides(library.tasks[name], overrides)]
        elif name in library.sequences:
            if overrides:
                raise ValueError(f"{name!r} is a sequence; overrides apply to single tasks "
                                 f"only")
            tasks = [library.tasks[s] for s in library.sequences[name].steps
                     if isinstance(s, str) and s in library.tasks]
        else:
            known = sorted(list(library.tasks) + list(library.sequences))
            raise KeyError(f"unknown task {name!r}; known: {', '.join(known)}")
        for task in tasks:
            check_task_setup(library, task, options)
    except (KeyError, ValueError) as exc:  # ConfigError is a ValueError
        raise UsageError(error_text(exc)) from None


def run(args) -> int:
    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.starts is not None and args.starts < 0:
        raise UsageError("--starts must be >= 0")
    if args.config is not None:
        check_folder("--config", args.config)
    out = Path(args.output or f"out/{args.task}.plan.json")
    check_output("-o" if args.output else "plan file", out)
    if args.plot:
        check_plot("--plot", args.plot)
    from . import start_pool
    # the helpers import numpy and scipy and load the compiled kernels while we set up
    start_pool.warm(args.workers, kernels=True)
    from .config import ConfigError, load_library
    from .planner import plan, warm_up
    try:
        library = load_library(args.config)
    except (ConfigError, OSError) as exc:
        raise UsageError(str(exc)) from None
    overrides = parse_overrides(args.set)
    options = parse_options(args.option)
    preflight(library, args.task, overrides, options)
    kw = {} if args.starts is None else {"n_random": args.starts}
    if options:
        kw["options"] = options
    t0 = time.perf_counter()
    warm_up()  # the compiled kernels, before the first start rather than inside it
    print(f"loaded the planner's compiled kernels in {time.perf_counter() - t0:.2f} s",
          flush=True)
    print(f"planning {args.task} ...", flush=True)
    try:
        result = plan(library, args.task, overrides=overrides,
                      progress=lambda r: print(progress_line(r, args.task), flush=True),
                      workers=args.workers, **kw)
    except (KeyError, ValueError) as exc:  # a bad request (dynmanip_core.planner)
        raise UsageError(error_text(exc)) from None
    try:
        result.save(out)
    except OSError as exc:
        raise UsageError(f"cannot write plan file {out}: {exc}") from None
    s = result.solver
    if result.success:
        worst = worst_checked(result)
        print(f"{args.task}: feasible plan, mu {result.mu:.4f}, "
              f"{s.get('iterations', 0)} iterations, {s.get('evaluations', 0)} evaluations, "
              f"{s.get('time', 0.0):.2f} s"
              f"{f' ({args.workers} workers)' if args.workers > 1 else ''}; re-check worst "
              f"{worst.get('constraint', '-')} {worst.get('violation', 0.0):.2g}")
    else:
        print(f"{args.task}: no plan: {result.message}")
    print(f"wrote {out}")
    if args.plot and result.success:
        from .plan_figure import plot_plan
        try:
            print(f"wrote {plot_plan(result, library, args.plot)}")
        except OSError as exc:
            raise UsageError(f"--plot {args.plot}: cannot write it: {exc}") from None
    elif args.plot:
        print(f"--plot {args.plot}: not drawn: no feasible plan to draw")
    return 0 if result.success else 1
