"""``dynmanip bringup`` and ``dynmanip demo``: the ROS side of the ``dynmanip`` command.

``bringup`` runs the three nodes in one process until Ctrl-C (dynmanip_ros.bringup).
``demo`` brings the suite up and, through its ROS interfaces alone (service calls and
topics, via :class:`dynmanip_ros.client.SuiteClient`), runs the paper's four tasks, resetting
the drive before each, and then the composed ``demo`` sequence: it prints a table (planned mu,
planning time, execution result, final object error against the goal, peak tracking error)
and writes plots of planned versus executed arm and object angle to the output folder.
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

from dynmanip_core import UsageError
from dynmanip_core.cli_simulate import positive_number

PAPER_TASKS = ("snatch", "throw", "roll", "rolling_throw")
DEMO_SEQUENCE = "demo"


def register(subparsers):
    p = subparsers.add_parser(
        "bringup", help="run the planner, executor and simulated NSK driver until Ctrl-C",
        description="Run the three dynmanip nodes in this process (no ROS launch tool "
                    "needed) with the parameters of config/nodes.yaml; Ctrl-C stops them.")
    _common(p)
    p.add_argument("--nodes", default="planner,executor,nsk_driver",
                   help="comma-separated subset of the nodes to run (default: all three)")
    p.add_argument("--duration", type=positive_number, default=None, metavar="S",
                   help="stop after this many seconds (default: run until Ctrl-C)")
    p.set_defaults(func=run_bringup)

    d = subparsers.add_parser(
        "demo", help="run the paper's four tasks and the demo sequence through ROS",
        description="Bring the suite up and, through its ROS services and topics only, "
                    "reset, plan and execute the paper's four tasks (snatch, throw, roll, "
                    "rolling_throw) and then the composed demo sequence; print a table and "
                    "write plots of planned versus executed motion.")
    _common(d)
    d.add_argument("--tasks", default=",".join(PAPER_TASKS + (DEMO_SEQUENCE,)),
                   help="comma-separated tasks or sequences to run, in order (default: "
                        "%(default)s)")
    d.add_argument("--out", default="out", help="folder for the plots and demo.json "
                                                "(default: %(default)s)")
    d.add_argument("--no-plots", action="store_true", help="do not draw plots")
    # The demo sequence plans in about 9 s inside the bring-up (the planner's worker
    # process; README); the default leaves room for a machine loaded many times over.
    d.add_argument("--plan-timeout", type=positive_number, default=900.0, metavar="S",
                   help="longest wait for one plan, s (default: %(default)s)")
    d.set_defaults(func=run_demo)


def _common(p):
    p.add_argument("--config", default=None, help="config folder (default: the package's)")
    p.add_argument("--param", action="append", default=[], metavar="NODE.NAME=VALUE",
                   help="set a node parameter, e.g. nsk_driver.mu_true=1.2 (repeatable)")


def _params(args, library=None, nodes=None):
    """The ``--param`` assignments, each checked as its node will check it (and, with
    ``nodes``, only for nodes that are brought up)."""
    from .bringup import parse_param_assignments
    try:
        params = parse_param_assignments(args.param, library=library)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    idle = [n for n in params if nodes is not None and n not in nodes]
    if idle:
        raise UsageError(f"--param {idle[0]}.*: node {idle[0]!r} is not brought up "
                         f"(--nodes {','.join(nodes)})")
    return params


def _config(args):
    if args.config is None:
        return None
    folder = Path(args.config)
    if not folder.is_dir():
        raise UsageError(f"--config {args.config}: not a folder")
    return folder


def _library(config):
    """The task library and the nodes' parameter file of the config folder, checked before
    any node is brought up (the nodes load them as they start)."""
    from dynmanip_core import resources
    from dynmanip_core.config import ConfigError, load_library

    from .params import check_file
    try:
        library = load_library(config)
        problems = check_file(config if config is not None else resources.config_dir())
    except (ConfigError, ValueError, OSError) as exc:  # ConfigError is a ValueError
        raise UsageError(str(exc)) from None
    if problems:
        raise UsageError(problems[0])
    return library


def run_bringup(args):
    from .bringup import NODE_NAMES, run_until_interrupted
    nodes = tuple(n.strip() for n in args.nodes.split(",") if n.strip())
    unknown = [n for n in nodes if n not in NODE_NAMES]
    if unknown or not nodes:
        raise UsageError(f"--nodes {args.nodes!r}: unknown node(s) {', '.join(unknown)}; "
                         f"known: {', '.join(NODE_NAMES)}")
    config = _config(args)
    params = _params(args, _library(config), nodes)
    return run_until_interrupted(config_dir=config, params=params, nodes=nodes,
                                 duration=args.duration)


def _check_out_folder(flag, path):
    """UsageError unless ``path`` is a folder that can be written in, or can be made."""
    from dynmanip_core.cli_plan import check_output
    folder = Path(path)
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        why = "is not a folder" if probe == folder else f"{str(probe)!r} is not a folder"
        raise UsageError(f"{flag} {path}: {why}")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: folder {str(probe)!r} is not writable")
    check_output(flag, folder / "demo.json")


# ---------------------------------------------------------------------------------------
# the demo

def run_demo(args):
    from .bringup import Bringup, started
    from .client import SuiteClient

    # every check of the request before anything is brought up
    config = _config(args)
    names = [n.strip() for n in args.tasks.split(",") if n.strip()]
    if not names:
        raise UsageError("--tasks: give at least one task")
    library = _library(config)
    params = _params(args, library)
    known = set(library.tasks) | set(library.sequences)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise UsageError(f"--tasks: unknown task(s) {', '.join(map(repr, unknown))}; known: "
                         f"{', '.join(sorted(known))}")
    _check_out_folder("--out", args.out)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    print(f"dynmanip demo: bringing up planner, executor and nsk_driver "
          f"(true mu {params.get('nsk_driver', {}).get('mu_true', library.world.mu_true)})",
          flush=True)
    with started(Bringup(config_dir=config, params=params)) as suite:
        client = SuiteClient(suite, name="dynmanip_demo")
        if not client.wait_for(lambda: client.joint_states, 10.0):
            raise RuntimeError("no /joint_states from the driver within 10 s")
        for name in names:
            print(f"  {name}: reset, plan, execute ...", flush=True)
            t0 = time.monotonic()
            rec = client.run_task(name, plan_timeout=args.plan_timeout)
            rec["wall_time"] = time.monotonic() - t0
            records.append(rec)
            print(f"  {name}: {_verdict(rec)}", flush=True)
            if not args.no_plots and rec.get("execute"):
                time.sleep(0.1)
                try:
                    rec["plot"] = str(_plot(client, rec, out))
                except Exception as exc:  # a plot is a view: report, carry on
                    rec["plot_error"] = str(exc)
    print()
    print(format_table(records))
    summary = out / "demo.json"
    summary.write_text(json.dumps(records, indent=1, default=_plain_default))
    print(f"\nwrote {summary}" + ("" if args.no_plots else f" and plots in {out}/"))
    ok = all(r.get("result", {}) and r["result"].get("success") for r in records)
    return 0 if ok else 1


def _plain_default(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


def _verdict(rec):
    if rec.get("error"):
        return rec["error"]
    res = rec["result"]
    return ("success: " if res["success"] else "FAILED: ") + res["reason"]


def format_table(records) -> str:
    head = ("task", "planned mu", "plan time s", "result", "object error", "peak track mrad")
    rows = []
    for r in records:
        plan = r.get("plan") or {}
        res = r.get("result") or {}
        mu = plan.get("mu")
        err = (f"{r['position_error'] * 100:.2f} cm, {math.degrees(r['angle_error']):+.2f} deg"
               if r.get("position_error") is not None else "-")
        peak = res.get("tracking_error", {}).get("peak")
        if r.get("error"):
            result = r["error"]
        else:
            result = "success" if res.get("success") else f"FAILED: {res.get('reason', '')}"
        rows.append((r["task"], f"{mu:.3f}" if isinstance(mu, (int, float)) else "-",
                     f"{plan['plan_time']:.2f}" if plan.get("plan_time") is not None else "-",
                     result if len(result) <= 70 else result[:67] + "...", err,
                     f"{peak * 1e3:.2f}" if peak is not None else "-"))
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h)
              for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
    return "\n".join(lines)


def _plot(client, rec, out: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    stamp = rec["plan"]["stamp"]
    t_start = rec["execute"]["start_stamp"]
    planned = client.planned.get(stamp)
    path = client.paths.get(stamp)
    states = client.states_since(t_start - int(0.2e9))
    odom = client.odom_since(t_start - int(0.2e9))
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    if planned is not None:
        ax1.plot(planned["t"], planned["theta"], "k--", label="planned")
    if states:
        t = (np.array([s[0] for s in states]) - t_start) * 1e-9
        ax1.plot(t, [s[1] for s in states], "b", lw=1, label="executed (/joint_states)")
    ax1.set_ylabel("arm angle theta, rad")
    ax1.legend(loc="best")
    ax1.set_title(f"{rec['task']}: {_verdict(rec)[:80]}", fontsize=9)
    if path is not None:
        ax2.plot(path["t"], path["phi"], "k--", label="planned (/planner/object_path)")
    if odom:
        t = (np.array([o[0] for o in odom]) - t_start) * 1e-9
        phi = np.unwrap([o[1]["phi"] for o in odom])
        if path is not None and len(path["phi"]):
            phi += 2 * np.pi * np.round((path["phi"][0] - phi[0]) / (2 * np.pi))
        ax2.plot(t, phi, "r", lw=1, label="executed (/object/odom)")
    ax2.set_ylabel("object angle phi, rad")
    ax2.set_xlabel("time since the run's start, s")
    ax2.legend(loc="best")
    fig.tight_layout()
    file = out / f"{rec['task']}.png"
    fig.savefig(file, dpi=100)
    plt.close(fig)
    return file
