"""Planning inside the one-process bring-up: what a plan costs the other nodes' loops.

    python bench/bench_bringup_planning.py [--tasks NAME ...] [--repeat N] [--write FILE]

The Python bring-up (``dynmanip bringup``, ``dynmanip demo``, the tests) runs the planner, the
executor and the simulated NSK driver in one interpreter.  For each task (default: snatch and
rolling_throw) and each way of planning (planner parameter ``plan_process`` true: in the
planner's worker process; false: in a thread of the bring-up's process; and the worker
process with ``plan_workers`` 2, a helper solving starts beside it), a fresh bring-up
plans the task once through ``/planner/plan/<task>`` while the driver holds the arm, and this
reports, medians over ``--repeat`` bring-ups (default 3):

* the plan's wall time (the Trigger answer's ``plan_time``; the bring-up's first request,
  so it includes what is left of the worker process's start) and the planner's own
  (``solver_time``);
* from the driver's diagnostics: ``max_behind``, the most the servo loop's simulation fell
  behind the clock (its timer is due every 2 ms; a loop starved of the interpreter lock falls
  behind by the length of the starvation), and ``skipped_time``, the simulated time it gave
  up on after stalls beyond ``max_catch_up`` (0.5 s).

Prints progress lines to stderr and the Markdown report to stdout; ``--write FILE`` replaces
the section between ``<!-- bringup-planning:begin -->`` and ``<!-- bringup-planning:end -->``
of FILE (appended with a heading if absent).
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys

from bench_common import ROOT, isolate_ros, log, write_section  # bench/, beside this script

isolate_ros()

from dynmanip_core import planner  # noqa: E402
from dynmanip_ros.bringup import Bringup  # noqa: E402
from dynmanip_ros.client import SuiteClient  # noqa: E402

BEGIN, END = "<!-- bringup-planning:begin -->", "<!-- bringup-planning:end -->"
HEADING = "## Planning inside the bring-up (bench/bench_bringup_planning.py)"


def driver_values(client):
    """The values of the driver's next diagnostics status (published after this call)."""
    with client.lock:
        n = len(client.diagnostics)
    d = client.wait_for(lambda: next((d for d in client.diagnostics[n:]
                                      if d[0] == "dynmanip/nsk_driver"), None), timeout=30.0)
    if d is None:
        raise SystemExit("no diagnostics from the driver")
    return d[3]


#: ways of planning: label -> planner parameters
MODES = {
    "the worker process": {"plan_process": True},
    "a thread of the bring-up": {"plan_process": False},
    "the worker process, plan_workers 2": {"plan_process": True, "plan_workers": 2},
}


def one_run(task, mode):
    planner._CACHE.clear()  # the thread planner's memo lives in this process
    with Bringup(params={"planner": dict(MODES[mode])}) as suite:
        client = SuiteClient(suite, name="bench_bringup_planning")
        before = driver_values(client)
        ok, answer = client.call(f"/planner/plan/{task}", timeout=1800.0)
        if not ok:
            raise SystemExit(f"{task}: {answer}")
        after = driver_values(client)
    return {"plan_time": float(answer["plan_time"]), "mu": float(answer["mu"]),
            "solver_time": float(answer["solver_time"]),
            "max_behind": float(after["max_behind"]),
            "max_behind_before": float(before["max_behind"]),
            "skipped_time": float(after["skipped_time"])}


def report(rows, args):
    la = os.getloadavg()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip() or "?"
    med = statistics.median
    lines = [
        f"Measured {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC on "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; code at {commit}; load "
        f"average {la[0]:.1f}, {la[1]:.1f}, {la[2]:.1f} at the end.  Command: `python "
        f"bench/bench_bringup_planning.py --repeat {args.repeat} --tasks "
        f"{' '.join(args.tasks)}`.  Medians over {args.repeat} fresh bring-ups per row; "
        "*servo loop behind* is the most the driver's 1 kHz simulation fell behind the clock "
        "during the bring-up's life (mostly while planning; at most "
        f"{max(r['max_behind_before'] for rs in rows.values() for r in rs) * 1e3:.0f} ms "
        "before the plan request), *skipped* the simulated time it gave up after stalls "
        "over 0.5 s.  *Plan time* is the answer's `plan_time`, from the request to the "
        "plan: the request is the bring-up's first, so it includes the worker process's "
        "own start (importing numpy and scipy, loading the compiled kernels) where that "
        "had not finished, and with `plan_workers` 2 its helper's start, which comes at "
        "the request.  *Solving* is the answer's `solver_time`, the planner's own.",
        "",
        "| task | planned in | plan time | solving | servo loop behind (max over runs) "
        "| skipped |",
        "|---|---|---|---|---|---|"]
    for (task, mode), rs in rows.items():
        lines.append(
            f"| {task} | {mode} | {med(r['plan_time'] for r in rs):.2f} s | "
            f"{med(r['solver_time'] for r in rs):.2f} s | "
            f"{med(r['max_behind'] for r in rs) * 1e3:.0f} ms "
            f"({max(r['max_behind'] for r in rs) * 1e3:.0f} ms) | "
            f"{med(r['skipped_time'] for r in rs):.2f} s |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=["snatch", "rolling_throw"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--write", default=None)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    rows = {}
    for task in args.tasks:
        for mode in MODES:
            key = (task, mode)
            rows[key] = []
            for i in range(args.repeat):
                r = one_run(task, mode)
                rows[key].append(r)
                log(f"{task}, {mode}, run {i + 1}/"
                    f"{args.repeat}: planned in {r['plan_time']:.2f} s (solving "
                    f"{r['solver_time']:.2f} s, mu {r['mu']:.4f}), "
                    f"servo loop behind by up to {r['max_behind'] * 1e3:.0f} ms, skipped "
                    f"{r['skipped_time']:.2f} s")
    text = report(rows, args)
    print(text)
    if args.write:
        write_section(args.write, BEGIN, END, HEADING, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
