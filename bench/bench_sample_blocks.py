"""Per-block and per-evaluation CPU time of the NLP, and whole plans (branch sample-numba).

    python bench/bench_sample_blocks.py [--reps N] [--plan-repeat N] [--tasks NAME ...]
                                        [--no-plans] [--reference] [--json FILE]

Blocks: for each task, at its first start (``planner.initial_guesses``) perturbed afresh for
every call (``ManipulationProblem.iterate`` memoises on z), every block function of the
problem on a fresh iterate, full (``jac=True``) and values alone; the CPU time of the calling
thread (``time.thread_time_ns``), median over ``--reps`` calls.  One evaluation: ``objective``
and ``constraint_values`` of both kinds at a fresh z, as the solver asks for them.

Plans: ``plan(lib, task, workers=1, cache=False)``, ``--plan-repeat`` times (median wall
and CPU time), with the planned mu, feasibility, winning start, iterations and evaluations
(and every start's); ``--demo`` plans the demo sequence too (once).

``--reference`` evaluates the per-sample blocks with the numpy reference functions and
complex_step instead of the compiled kernels (``problem.COMPILED_SAMPLES = False``), where the
module has that switch.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from dynmanip_core import problem as problem_module
from dynmanip_core.config import load_library
from dynmanip_core.planner import initial_guesses, make_problems, plan

BLOCK_TASKS = ("snatch", "throw", "roll", "rolling_throw", "demo_roll")
PLAN_TASKS = ("snatch", "throw", "roll", "rolling_throw")


def fresh(z0, rng):
    return z0 + rng.normal(0.0, 1e-4, len(z0))


def block_times(lib, name, reps, seed=0):
    task = lib.tasks[name]
    problem, _ = make_problems(lib.arm, lib.objects[task.object], task, None)
    z0 = initial_guesses(problem)[0][1]
    rng = np.random.default_rng(seed)
    out = {"blocks": {}, "evaluation": {}}
    for jac in (True, False):
        for _ in range(5):  # warm the memo of perturbations, numba, ...
            it = problem.iterate(fresh(z0, rng), jac=jac)
            it["values_only"] = not jac
            for fun in problem._block_funs:
                fun(it)
        t = np.zeros((reps, len(problem.blocks)))
        for r in range(reps):
            it = problem.iterate(fresh(z0, rng), jac=jac)
            it["values_only"] = not jac
            for b, fun in enumerate(problem._block_funs):
                t0 = time.thread_time_ns()
                fun(it)
                t[r, b] = time.thread_time_ns() - t0
        for b, block in enumerate(problem.blocks):
            out["blocks"].setdefault(block.name, {})["jac" if jac else "values"] = \
                float(np.median(t[:, b])) / 1e6
        ev = []
        for r in range(reps):
            z = fresh(z0, rng)
            t0 = time.thread_time_ns()
            problem.objective(z, jac=jac)
            problem.constraint_values(z, "eq", jac=jac)
            problem.constraint_values(z, "ineq", jac=jac)
            ev.append(time.thread_time_ns() - t0)
        out["evaluation"]["jac" if jac else "values"] = float(np.median(ev)) / 1e6
    return out


def plan_record(p):
    s = p.solver
    return {"success": p.success, "mu": p.mu, "feasible": bool(p.check.get("feasible")),
            "primitives": s.get("primitives"),
            "best_start": s.get("best_start"), "iterations": s.get("iterations"),
            "evaluations": s.get("evaluations"), "best_iterations": s.get("best_iterations"),
            "best_evaluations": s.get("best_evaluations"), "time": s.get("time"),
            "runs": [(r["start"], r["iterations"], r["evaluations"], r["feasible"],
                      r["mu"], r["objective"]) for r in s.get("runs", [])]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--plan-repeat", type=int, default=3)
    ap.add_argument("--tasks", nargs="*")
    ap.add_argument("--no-plans", action="store_true")
    ap.add_argument("--no-blocks", action="store_true")
    ap.add_argument("--reference", action="store_true")
    ap.add_argument("--demo", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args()
    if args.reference:
        problem_module.COMPILED_SAMPLES = False
    lib = load_library()
    from dynmanip_core import roll
    roll.warm_up()
    if hasattr(problem_module, "warm_up"):
        problem_module.warm_up()
    result = {"compiled": getattr(problem_module, "COMPILED_SAMPLES", False),
              "load_before": os.getloadavg(), "blocks": {}, "plans": {}}
    with threadpool_limits(limits=1, user_api="blas"):
        if not args.no_blocks:
            for name in args.tasks or BLOCK_TASKS:
                if name not in lib.tasks:
                    continue
                r = block_times(lib, name, args.reps)
                result["blocks"][name] = r
                print(f"{name}: evaluation {r['evaluation']['jac']:.3f} ms full, "
                      f"{r['evaluation']['values']:.3f} ms values", file=sys.stderr)
                for b, d in r["blocks"].items():
                    print(f"    {b:20s} {d['jac']:.4f} ms full  {d['values']:.4f} ms values",
                          file=sys.stderr)
    if not args.no_plans:
        for name in list(args.tasks or PLAN_TASKS) + (["demo"] if args.demo else []):
            times, cpu, rec = [], [], None
            for _ in range(1 if name == "demo" else args.plan_repeat):
                t0, c0 = time.perf_counter(), time.process_time()
                p = plan(lib, name, workers=1, cache=False)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                r = plan_record(p)
                if rec is not None and r["runs"] != rec["runs"]:
                    print(f"{name}: plan differs between repeats", file=sys.stderr)
                rec = r
            rec["wall"], rec["cpu"] = times, cpu
            rec["wall_median"] = statistics.median(times)
            rec["cpu_median"] = statistics.median(cpu)
            rec["load"] = os.getloadavg()
            result["plans"][name] = rec
            print(f"{name}: plan {rec['wall_median']:.2f} s wall (median of {len(times)}: "
                  f"{', '.join(f'{x:.2f}' for x in times)}), {rec['cpu_median']:.2f} s CPU, "
                  f"mu {rec['mu']!r}, feasible {rec['feasible']}, best start "
                  f"{rec['best_start']}, iterations {rec['iterations']}, evaluations "
                  f"{rec['evaluations']}, load "
                  f"{rec['load'][0]:.2f}", file=sys.stderr)
    result["load_after"] = os.getloadavg()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
