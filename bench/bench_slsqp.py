"""SLSQP backends benchmark: scipy's compiled routine against the numba one (planner option
``slsqp``), on the shipped tasks and on denser sampling.

    python bench/bench_slsqp.py [--repeat N] [--tasks NAME ...] [--samples P ...]
                                [--json FILE] [--write FILE]

For each task, and for the throw and the roll re-sampled at ``--samples`` points per phase,
plans ``--repeat`` times (default 3) with each backend in turn (alternating, one process,
one start worker, the plan cache off) and reports medians of: the whole plan's wall time,
the time inside the SLSQP routine itself (its QP subproblems, line-search bookkeeping and
BFGS update: everything but the evaluations), the number of calls of the routine and the
time per call, and the planned mu of each.  Where the two backends plan the same mu to 1e-6,
they followed the same path to rounding; where they do not, the QPs were ill-conditioned
enough for rounding to part them (docs/design-notes.md, "Two SLSQPs").

Prints progress lines to stderr and the Markdown report to stdout; ``--write FILE``
replaces the section of FILE between ``<!-- slsqp:begin -->`` and ``<!-- slsqp:end -->``.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import time

from bench_common import ROOT, log, write_section  # bench/, beside this script

BEGIN, END = "<!-- slsqp:begin -->", "<!-- slsqp:end -->"
HEADING = "## SLSQP backends (bench/bench_slsqp.py)"
TASKS = ("snatch", "throw", "roll", "rolling_throw", "demo_throw", "demo_roll",
         "demo_rolling_throw")
BACKENDS = ("scipy", "numba")


class RoutineClock:
    """Time spent inside each backend's SLSQP routine, and its calls."""

    def __init__(self):
        from dynmanip_core import slsqp
        from dynmanip_core.compiled import kernels
        self.total, self.calls = 0.0, 0
        self._slsqp, self._numba = slsqp, kernels("_slsqp_numba")
        scipy_routine, numba_routine = slsqp._compiled(), self._numba.slsqp

        def timed(routine):
            def run(*args):
                t = time.perf_counter()
                try:
                    return routine(*args)
                finally:
                    self.total += time.perf_counter() - t
                    self.calls += 1
            return run
        self._restore = (slsqp._compiled, numba_routine)
        slsqp._compiled = lambda: timed(scipy_routine)
        self._numba.slsqp = timed(numba_routine)

    def close(self):
        self._slsqp._compiled, self._numba.slsqp = self._restore


def code_version() -> str:
    """The commit the benchmark runs, marked when dynmanip_core or config differ from it."""
    def git(*args):
        try:
            return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True,
                                  text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""
    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    return commit + (" with local changes" if git("status", "--porcelain", "--",
                                                  "dynmanip_core", "config") else "")


def plan_once(lib, task, backend, clock):
    from dynmanip_core.planner import plan_task
    clock.total, clock.calls = 0.0, 0
    t0 = time.perf_counter()
    p = plan_task(lib, task, options={"slsqp": backend})
    return {"wall": time.perf_counter() - t0, "routine": clock.total, "calls": clock.calls,
            "success": bool(p.success), "mu": float(p.mu) if p.success else float("nan")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--samples", nargs="+", type=int, default=[50, 100],
                    help="points per phase for the throw and the roll (besides as configured)")
    ap.add_argument("--json", metavar="FILE", default=None)
    ap.add_argument("--write", metavar="FILE", default=None)
    args = ap.parse_args(argv)
    if args.repeat < 1 or any(p < 2 for p in args.samples):
        ap.error("--repeat must be >= 1 and --samples >= 2")
    import sys
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from dynmanip_core import slsqp
    from dynmanip_core.config import load_library
    from dynmanip_core.planner import apply_overrides, warm_up
    warm_up()
    slsqp.warm_up_numba()
    lib = load_library()
    cases = [(name, lib.tasks[name]) for name in args.tasks]
    for name in ("throw", "roll"):
        for p in args.samples:
            cases.append((f"{name}, p = {p}", apply_overrides(lib.tasks[name], {"samples": p})))
    clock = RoutineClock()
    rows, started = [], time.perf_counter()
    try:
        for label, task in cases:
            runs = {b: [] for b in BACKENDS}
            for k in range(args.repeat):
                for b in BACKENDS:
                    runs[b].append(plan_once(lib, task, b, clock))
                    r = runs[b][-1]
                    log(f"[{time.perf_counter() - started:6.1f} s] {label} {b} {k + 1}/"
                        f"{args.repeat}: {r['wall']:.2f} s, routine {r['routine']:.2f} s, "
                        f"mu {r['mu']:.4f}")
            rows.append({"task": label, "runs": runs})
    finally:
        clock.close()
    med = statistics.median
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    lines = [f"Measured {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, "
             f"code at {code_version()}, load average {load} at the end: medians of "
             f"{args.repeat} plans per backend (alternating, one process, one start "
             f"worker).  *routine*: the time inside the SLSQP routine (everything but the "
             f"evaluations); *per call*: that over its calls (a QP subproblem where it asks "
             f"for gradients, bookkeeping where it asks for values).  *mu*: the plan's, the "
             f"same in every run of a backend (planning is deterministic); *same* where the "
             f"backends agree to 1e-6.", "",
             "| task | whole plan, scipy / numba | ratio | routine, scipy / numba | ratio | "
             "per call, scipy / numba | mu, scipy / numba |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        s, n = row["runs"]["scipy"], row["runs"]["numba"]
        ws, wn = med(r["wall"] for r in s), med(r["wall"] for r in n)
        rs, rn = med(r["routine"] for r in s), med(r["routine"] for r in n)
        cs = med(r["routine"] / max(r["calls"], 1) for r in s)
        cn = med(r["routine"] / max(r["calls"], 1) for r in n)
        ms, mn = s[0]["mu"], n[0]["mu"]
        same = "same" if abs(ms - mn) <= 1e-6 * max(abs(ms), 1.0) else "differ"
        if len({repr(r["mu"]) for r in s}) > 1 or len({repr(r["mu"]) for r in n}) > 1:
            same += "; varies between runs"
        lines.append(f"| {row['task']} | {ws:.2f} s / {wn:.2f} s | {ws / wn:.2f}x | "
                     f"{rs:.3f} s / {rn:.3f} s | {rs / max(rn, 1e-12):.1f}x | "
                     f"{cs * 1e3:.2f} ms / {cn * 1e3:.2f} ms | {ms:.4f} / {mn:.4f} ({same}) |")
    body = "\n".join(lines)
    print(body)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    if args.write:
        write_section(args.write, BEGIN, END, HEADING, body)


if __name__ == "__main__":
    main()
