"""Planner robustness benchmark: do the plans survive a change in the last bits of their starts?

    python bench/bench_robustness.py [--tasks NAME ...] [--perturbations N] [--eps E]
                                     [--first-seed S] [--processes P] [--config DIR]
                                     [--json FILE] [--write FILE]

Planning is deterministic, so one machine always finds the same plan.  Another machine (a
different CPU, BLAS kernel or libm) rounds differently in the last bit, and SQP can amplify
that into another path.  This benchmark imitates that: it plans each task once as configured
and ``--perturbations`` more times (default 5) with every start multiplied by
(1 + eps N(0, 1)) per entry (``--eps``, default 1e-9: far below anything physical; seeded, so
the benchmark itself is repeatable; ``--first-seed S`` draws run k's noise from seed
1000 + S + k, another set of paths than the default 0's, on which no option was chosen), and
reports per task how many of the runs found a plan, their mu (min, median, max), their
feasible starts, their times and their evaluations, the winning start's too.  The plan as
configured is one of those paths: its winning start's evaluations beside their median say
whether its speed is typical or a lucky draw.  For the rolling throw it also counts the
plans whose mu is within 2 % of the geometric bound 1.0 (issue 3).

The starts are perturbed by wrapping ``dynmanip_core.planner.initial_guesses`` (clipped to the
bounds again afterwards).  Each start's noise is seeded by the run's number and by the start
itself (its unperturbed design vector), not by its place among the task's starts: a start gets
the same noise whichever other starts the task runs, so two start sets (planner options
``guesses``, ``random_starts``) compare run by run.  Runs go to ``--processes`` worker
processes (default 2), each planning with one start worker; ``--config`` plans from another
config folder (to compare settings).  Prints progress lines to stderr and the Markdown report
to stdout; ``--write FILE`` replaces the robustness section of FILE (between
``<!-- robustness:begin -->`` and ``<!-- robustness:end -->``, appended if absent).
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import datetime
import hashlib
import json
import statistics
import sys
import time
from pathlib import Path

from bench_common import ROOT, log, write_section  # bench/, beside this script

BEGIN, END = "<!-- robustness:begin -->", "<!-- robustness:end -->"
HEADING = "## Planner robustness (bench/bench_robustness.py)"
TASKS = ("snatch", "throw", "roll", "rolling_throw", "demo_throw", "demo_roll",
         "demo_rolling_throw")


def _run(job):
    """Plan one task with its starts perturbed by seed k (0: as configured), its noise
    drawn from seed 1000 + first_seed + k."""
    name, k, eps, config, first_seed = job
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import numpy as np
    from dynmanip_core import planner
    from dynmanip_core.config import load_library

    planner.warm_up()
    original = getattr(planner, "_bench_original_guesses", planner.initial_guesses)
    planner._bench_original_guesses = original

    def perturbed(problem, n_random=4, seed=0):
        starts = original(problem, n_random=n_random, seed=seed)
        if k == 0:
            return starts
        lo, hi = np.array(problem.bounds(), dtype=float).T
        out = []
        for kind, z in starts:  # seeded by the run and by the start itself
            key = hashlib.sha1(np.ascontiguousarray(z, dtype=float).tobytes()).digest()
            rng = np.random.default_rng([1000 + first_seed + k,
                                         int.from_bytes(key[:8], "little")])
            out.append((kind, np.clip(z * (1.0 + eps * rng.standard_normal(z.size)), lo, hi)))
        return out
    planner.initial_guesses = perturbed
    t0 = time.perf_counter()
    p = planner.plan(load_library(config), name, cache=False)
    s = p.solver
    objective = None
    if p.success and "runs" in s:  # the winning start's objective (a sequence has none)
        objective = float(next(r["objective"] for r in s["runs"]
                               if r["start"] == s["best_start"]))
    return {"task": name, "perturbation": k, "success": bool(p.success),
            "mu": float(p.mu) if p.success else None, "objective": objective,
            "time": time.perf_counter() - t0,
            "evaluations": int(s.get("evaluations", 0)),
            "best_evaluations": s.get("best_evaluations"), "best_time": s.get("best_time"),
            "feasible_starts": int(s.get("feasible_starts", 0)),
            "starts": int(s.get("starts", 0))}


def _winning(base, rs) -> str:
    """The winning start's evaluations as configured / their median over the runs that
    planned, and its time's median: the as-configured start is one draw of many paths."""
    won = [r for r in rs if r["success"] and r.get("best_evaluations") is not None]
    if not won:
        return "-"
    mine = base["best_evaluations"] if base["success"] else "-"
    return (f"{mine} / {statistics.median(r['best_evaluations'] for r in won):g} "
            f"({1e3 * statistics.median(r['best_time'] for r in won):.0f} ms)")


def report(runs, tasks, n_pert, eps, first_seed=0) -> str:
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"Measured {now}: each task planned as configured and {n_pert} times with its "
             f"starts scaled by (1 + {eps:g} N(0, 1)) per entry (seeded by the run and "
             f"by the start itself"
             + (f"; run k from seed 1000 + {first_seed} + k" if first_seed else "")
             + ").", "",
             "| task | plans found | mu min / median / max | as configured | "
             "objective min / median / max | feasible starts (median) | time median | "
             "evaluations, as configured / median | winning start: evaluations, as "
             "configured / median (its time, median) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in tasks:
        rs = sorted((r for r in runs if r["task"] == name), key=lambda r: r["perturbation"])
        mus = [r["mu"] for r in rs if r["success"]]
        base = rs[0]
        span = (f"{min(mus):.4f} / {statistics.median(mus):.4f} / {max(mus):.4f}"
                if mus else "-")
        objs = [r["objective"] for r in rs if r.get("objective") is not None]
        o_span = (f"{min(objs):.4g} / {statistics.median(objs):.4g} / {max(objs):.4g}"
                  if objs else "-")
        lines.append(
            f"| {name} | {len(mus)} of {len(rs)} | {span} | "
            f"{'mu %.4f' % base['mu'] if base['success'] else 'no plan'} | {o_span} | "
            f"{statistics.median(r['feasible_starts'] for r in rs):g} of "
            f"{statistics.median(r['starts'] for r in rs):g} | "
            f"{statistics.median(r['time'] for r in rs):.2f} s | "
            f"{base['evaluations']} / {statistics.median(r['evaluations'] for r in rs):g} | "
            f"{_winning(base, rs)} |")
    rt = [r for r in runs if r["task"] == "rolling_throw"]
    if rt:
        near = sum(1 for r in rt if r["success"] and abs(r["mu"] - 1.0) <= 0.02)
        lines += ["", f"Rolling throw: {near} of {len(rt)} runs plan with mu within 2 % of "
                      f"the geometric bound 1.0."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--perturbations", type=int, default=5)
    ap.add_argument("--eps", type=float, default=1e-9)
    ap.add_argument("--first-seed", type=int, default=0, metavar="S",
                    help="run k's noise from seed 1000 + S + k (default 0)")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--config", metavar="DIR", default=None,
                    help="config folder (default: the package's)")
    ap.add_argument("--json", metavar="FILE", default=None)
    ap.add_argument("--write", metavar="FILE", default=None)
    args = ap.parse_args(argv)
    if args.perturbations < 0 or not args.eps > 0 or args.processes < 1 \
            or args.first_seed < 0:
        ap.error("--perturbations must be >= 0, --eps > 0, --first-seed >= 0 and "
                 "--processes >= 1")
    jobs = [(name, k, args.eps, args.config, args.first_seed) for name in args.tasks
            for k in range(args.perturbations + 1)]
    runs = []
    t0 = time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=args.processes) as pool:
        for r in pool.map(_run, jobs):
            runs.append(r)
            log(f"[{len(runs)}/{len(jobs)} {time.perf_counter() - t0:6.1f} s] {r['task']} "
                f"perturbation {r['perturbation']}: "
                + (f"mu {r['mu']:.4f}" if r["success"] else "no plan")
                + f", {r['feasible_starts']}/{r['starts']} starts feasible, "
                  f"{r['time']:.2f} s")
    body = report(runs, args.tasks, args.perturbations, args.eps, args.first_seed)
    print(body)
    if args.json:
        Path(args.json).write_text(json.dumps(runs, indent=1))
    if args.write:
        write_section(Path(args.write), BEGIN, END, HEADING, body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
