"""Planner benchmark (issue 3): speed of the multi-start SQP planner on the paper's tasks.

    python bench/bench_planner.py [--repeat N] [--tasks NAME ...] [--quick] [--starts N]
                                  [--scaling-tasks NAME ...] [--scaling-repeat N]
                                  [--no-scaling] [--no-blas] [--json FILE] [--write FILE]

For each paper task (snatch, throw, roll, rolling_throw) and the composed ``demo`` sequence,
plans ``--repeat`` times (default 3) and reports medians of:

* one start: the wall time of the best (winning) start's ``solve_start`` (feasibility
  restoration + SLSQP; for the demo, the sum over its primitives' best starts), and, as the
  issue's "median time of one start" may also be read, the median over every start of
  every plan of the task;
* the whole plan: the wall time of ``plan()`` (every start, every re-check, the plan built);
* iterations and evaluations (one evaluation = every block and its Jacobian at one design
  vector) of the best start and of all starts;
* the planned mu;

beside the paper's figures (Lynch and Mason 1996, on a SPARC 20) and the issue's targets on a
2-core machine (one throw start <= 20 ms, one start of a task with a roll <= 150 ms, a whole
plan <= 1 s), with ratios measured / target (<= 1 meets the target).

Scaling: the time per start and per evaluation as the knots vary 7..15 and the samples per
phase 20..100, for the throw (gf) and the roll (grg) tasks (``apply_overrides`` on
``knots`` / ``samples``; the task-shaped starts only; ``--scaling-repeat`` runs, default 1).

Host probe: a fixed workload independent of this code (``bench_common.host_probe``), timed
before each task's plans and at the end, so that runs on the shared host, whose speed drifts,
can be compared (each run's times divided by its own probe).

BLAS threads: the first task-shaped start of the throw and the roll, each in a fresh process,
with the BLAS thread pool as inherited and limited to one thread (OPENBLAS_NUM_THREADS=1).

The planner's compiled kernels are loaded (``planner.warm_up``) before the first timed plan,
and the timed plans run unwrapped, as a user runs them.  Time spent evaluating the NLP is
measured by wrapping ``ManipulationProblem.objective`` and ``.constraint_values``
(``EvaluationClock``, two clock reads per call: about 5 % of a rolling throw's start) in one
more plan per task, whose times are not in the medians, and in the scaling study.  Prints
progress lines to stderr and the Markdown report to stdout; ``--json FILE`` writes every
run's raw figures; ``--write FILE`` also replaces the planner section of FILE (between
``<!-- planner:begin -->`` and ``<!-- planner:end -->``; appended with a heading if absent),
leaving other sections alone.
"""
from __future__ import annotations

import argparse
import datetime
import inspect
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy

from dynmanip_core.config import load_library
from dynmanip_core.planner import apply_overrides, plan, plan_task, warm_up
from dynmanip_core.problem import ManipulationProblem
from bench_common import host_probe, write_section  # bench/, beside this script

REPO = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- planner:begin -->", "<!-- planner:end -->"
HEADING = "## Planner (bench/bench_planner.py)"

PAPER_TASKS = ("snatch", "throw", "roll", "rolling_throw")
ALL_ITEMS = PAPER_TASKS + ("demo",)

# Lynch and Mason 1996, section 6: iterations and run time of one plan on a SPARC 20, and
# the planned friction coefficient (the roll task fixes mu at 1.5).
PAPER = {
    "snatch": {"iterations": 200, "time": 120.0, "mu": 0.609},
    "throw": {"iterations": 98, "time": 13.0, "mu": 0.156},
    "roll": {"iterations": 55, "time": 32.0, "mu": 1.5, "mu_fixed": True},
    "rolling_throw": {"iterations": 54, "time": 35.0, "mu": 1.011},
}

# issue 3 targets on a 2-core machine, seconds
TARGET_THROW_START = 0.020
TARGET_ROLL_START = 0.150
TARGET_PLAN = 1.0

SCALING_TASKS = ("throw", "roll")
SCALING_KNOTS = (7, 9, 11, 13, 15)
SCALING_SAMPLES = (20, 30, 50, 75, 100)
QUICK_KNOTS = (7, 11, 15)
QUICK_SAMPLES = (20, 50, 100)


def uncached(fun) -> dict:
    """Keyword arguments that make ``fun`` (plan, plan_task) solve afresh: the planner may
    memoise identical requests, and a benchmark must time the solve, not the memo."""
    return {"cache": False} if "cache" in inspect.signature(fun).parameters else {}


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------ machine

def machine_info() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()

    def git(*args):
        try:
            return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True,
                                  text=True, timeout=10).stdout.rstrip("\n")
        except (OSError, subprocess.SubprocessError):
            return ""
    commit = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--", "dynmanip_core", "config")
    return {"date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "load": load_average(), "nproc": usable, "cpu": cpu,
            "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__,
            "platform": platform.platform(),
            "blas_env": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS",
                                                          "OMP_NUM_THREADS")},
            "commit": commit + (f" + uncommitted changes ({changed(dirty)})" if dirty else "")}


def changed(porcelain: str) -> str:
    """'a.py, b.yaml (untracked)' from ``git status --porcelain`` lines (at most 6 named)."""
    names = [ln[3:] + (" (untracked)" if ln.startswith("??") else "")
             for ln in porcelain.splitlines()]
    return ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")


def load_average() -> str:
    try:
        return ", ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


# ------------------------------------------------------------------------- measurement

class EvaluationClock:
    """Time spent evaluating the NLP: wraps ManipulationProblem.objective and
    .constraint_values (the solver's and the restoration's only ways in), counting wall and
    CPU time of outermost calls.  Overhead: two clock reads per call."""

    def __init__(self):
        self.wall = 0.0
        self.cpu = 0.0
        self._depth = 0
        self._saved = {}

    def __enter__(self):
        for name in ("objective", "constraint_values"):
            original = getattr(ManipulationProblem, name)
            self._saved[name] = original
            setattr(ManipulationProblem, name, self._wrap(original))
        return self

    def __exit__(self, *exc):
        for name, original in self._saved.items():
            setattr(ManipulationProblem, name, original)

    def _wrap(self, fun):
        clock = self

        def timed(*args, **kwargs):
            if clock._depth:
                return fun(*args, **kwargs)
            clock._depth += 1
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                return fun(*args, **kwargs)
            finally:
                clock.wall += time.perf_counter() - w0
                clock.cpu += time.process_time() - c0
                clock._depth -= 1
        return timed

    def read(self):
        return self.wall, self.cpu


def best_of(runs):
    """The winning start as plan_task picks it: the feasible one with the least objective
    (the first of equals)."""
    best = None
    for r in runs:
        if r["feasible"] and (best is None or r["objective"] < best["objective"]):
            best = r
    return best


def _recording_progress(clock, runs, groups=None):
    """A progress callback that stores each run with the CPU time and the evaluation time
    spent since the previous one (the start's solve and re-check)."""
    last = {"cpu": time.process_time(), "eval": clock.read()}

    def progress(run):
        now, ev = time.process_time(), clock.read()
        run = dict(run, cpu=now - last["cpu"], eval_wall=ev[0] - last["eval"][0],
                   eval_cpu=ev[1] - last["eval"][1])
        last["cpu"], last["eval"] = now, ev
        if groups is not None:  # per primitive, by name: a primitive's retry batch runs
            groups.setdefault(run["task"], []).append(run)  # after the others' first
        runs.append(run)

    def reset():
        last["cpu"], last["eval"] = time.process_time(), clock.read()
    return progress, reset


class NoClock:
    """EvaluationClock's interface without its wrappers: a plan timed as a user runs it
    (the clock's two clock reads per call cost a rolling throw's start about 5 %)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    @staticmethod
    def read():
        return float("nan"), float("nan")


def measure_item(lib, name: str, n_random, clocked: bool = False) -> dict:
    """Plan ``name`` once; its figures.  ``clocked``: with the EvaluationClock, for the time
    spent evaluating the NLP (otherwise NaN); its overhead then inflates every time."""
    runs = []  # every start, in order; for a sequence the primitives' starts concatenated
    groups = {}  # per primitive (its task's name), its runs
    kw = {} if n_random is None else {"n_random": n_random}
    with (EvaluationClock() if clocked else NoClock()) as clock:
        progress, reset = _recording_progress(clock, runs, groups)
        t0, c0 = time.perf_counter(), time.process_time()
        reset()
        p = plan(lib, name, progress=progress, **kw, **uncached(plan))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        eval_wall, eval_cpu = clock.read()
    if not runs:
        raise RuntimeError(f"plan({name!r}) returned without running a start (memoised?); "
                           f"the figures would be meaningless")
    bests = [best_of(g) for g in groups.values()]
    ok = p.success and all(b is not None for b in bests)

    def best_sum(key):
        return sum(b[key] for b in bests) if ok else float("nan")
    return {
        "name": name, "success": bool(p.success), "message": p.message, "mu": p.mu,
        "knots": p.knots, "durations": p.durations,
        "wall": wall, "cpu": cpu, "eval_wall": eval_wall, "eval_cpu": eval_cpu,
        "starts": len(runs), "feasible_starts": sum(r["feasible"] for r in runs),
        "primitives": len(groups),
        "best_time": best_sum("time"), "best_cpu": best_sum("cpu"),
        "best_iterations": best_sum("iterations"), "best_evaluations": best_sum("evaluations"),
        "iterations": sum(r["iterations"] for r in runs),
        "evaluations": sum(r["evaluations"] for r in runs),
        "runs": [{k: r[k] for k in ("start", "kind", "iterations", "evaluations", "time", "cpu",
                                    "eval_cpu", "feasible", "mu")} for r in runs],
    }


def measure_parallel(lib, name: str, n_random, workers: int) -> dict:
    """Plan ``name`` once with ``workers`` processes solving the starts (the pool warmed
    beforehand): wall time, and the plan's solution to compare with the serial one."""
    kw = {} if n_random is None else {"n_random": n_random}
    t0 = time.perf_counter()
    p = plan(lib, name, workers=workers, **kw, **uncached(plan))
    return {"wall": time.perf_counter() - t0, "success": bool(p.success), "mu": p.mu,
            "knots": p.knots, "durations": p.durations}


def eval_share(r) -> float:
    """The share of a clocked plan's CPU time spent evaluating the NLP."""
    return r["eval_cpu"] / r["cpu"] if r["cpu"] > 0 else float("nan")


def every_start(rs) -> float:
    """The median over every start of every plan in ``rs`` of its solve_start wall time."""
    return median([run["time"] for r in rs for run in r["runs"]])


def median(values):
    values = [v for v in values if v == v]  # drop NaN
    return statistics.median(values) if values else float("nan")


def measure_scaling(lib, task_name: str, knots: int, samples: int, repeat: int) -> dict:
    task = apply_overrides(lib.tasks[task_name], {"knots": knots, "samples": samples})
    problem = ManipulationProblem(lib.arm, lib.objects[task.object], task).add_defaults()
    rows = sum(b.size for b in problem.blocks)
    runs, walls, feas = [], [], []
    for _ in range(repeat):
        mine = []
        with EvaluationClock() as clock:
            progress, reset = _recording_progress(clock, mine)
            t0 = time.perf_counter()
            reset()
            p = plan_task(lib, task, progress=progress, n_random=0, **uncached(plan_task))
            walls.append(time.perf_counter() - t0)
        runs += mine
        feas.append(sum(r["feasible"] for r in mine))
    n_eval = sum(r["evaluations"] for r in runs)
    eval_cpu = sum(r["eval_cpu"] for r in runs)
    start_cpu = sum(r["cpu"] for r in runs)
    return {"task": task_name, "knots": knots, "samples": samples, "n": problem.n,
            "rows": rows, "start": median([r["time"] for r in runs]),
            "start_cpu": median([r["cpu"] for r in runs]),
            "evals_per_start": median([r["evaluations"] for r in runs]),
            "per_eval_cpu": eval_cpu / max(n_eval, 1),
            "eval_share": eval_cpu / max(start_cpu, 1e-12),
            "feasible": median(feas), "starts": len(runs) // repeat, "success": p.success,
            "plan": median(walls)}


BLAS_PROBE = r"""
import json, statistics, sys, time
from dynmanip_core.config import load_library
from dynmanip_core.planner import initial_guesses, solve_start
from dynmanip_core.problem import ManipulationProblem
lib = load_library()
out = {}
for name in sys.argv[1:]:
    t = lib.tasks[name]
    wall, cpu = [], []
    for _ in range(3):
        p = ManipulationProblem(lib.arm, lib.objects[t.object], t).add_defaults()
        z0 = initial_guesses(p, n_random=0)[0][1]
        w0, c0 = time.perf_counter(), time.process_time()
        r = solve_start(p, z0)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    out[name] = {"wall": statistics.median(wall), "cpu": statistics.median(cpu),
                 "iterations": r["iterations"], "evaluations": r["evaluations"]}
print(json.dumps(out))
"""
BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def measure_blas_threads(tasks) -> dict:
    """The first task-shaped start of each task (median of 3) in a fresh process, with the
    BLAS thread pool as inherited and limited to one thread."""
    out = {}
    for label, limit in (("inherited", None), ("1", "1")):
        env = dict(os.environ)
        if limit is not None:
            env.update({k: limit for k in BLAS_VARS})
        res = subprocess.run([sys.executable, "-c", BLAS_PROBE, *tasks], env=env,
                             capture_output=True, text=True, timeout=1800)
        if res.returncode != 0:
            raise RuntimeError(f"BLAS thread probe failed: {res.stderr[-2000:]}")
        out[label] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


# ------------------------------------------------------------------------------ report

def fmt_time(s: float) -> str:
    if s != s:
        return "-"
    if s < 1.0:
        return f"{1000 * s:.0f} ms" if s >= 0.0995 else f"{1000 * s:.1f} ms"
    return f"{s:.2f} s"


def fmt_num(x, digits=0) -> str:
    if x != x:
        return "-"
    return f"{x:.{digits}f}"


def spread(values) -> str:
    values = [v for v in values if v == v]
    if len(values) < 2:
        return ""
    return f" ({fmt_time(min(values))} to {fmt_time(max(values))})"


def report(info, args, results, scaling, tasks, blas=None, parallel=None,
           clocked=None) -> str:
    out = []
    w = out.append
    w(f"Measured {info['date']} on {info['nproc']} cores ({info['cpu']}), Python "
      f"{info['python']}, numpy {info['numpy']}, scipy {info['scipy']}, {info['platform']}; "
      f"code at {info['commit']}.  Load average (1, 5, 15 min) {info['load']} at the start "
      f"and {info['load_end']} at the end: other processes shared the cores, so wall times "
      f"are upper bounds on what an idle machine gives.  CPU times are this process's own, "
      f"summed over its threads: BLAS threads that spin while they wait can make them "
      f"exceed wall time (see *BLAS threads* below).")
    w("")
    pr = info.get("probes") or []
    if pr:
        w(f"Host probe (`bench_common.host_probe`: a fixed workload independent of this code, "
          f"40 SVDs of a 500 x 13 matrix and a 100 000-step Python loop, median of 9): "
          f"{fmt_time(median(pr))} (median of {len(pr)} samples, before each task's plans "
          f"and at the end; {fmt_time(min(pr))} to {fmt_time(max(pr))}).  The shared host's "
          f"speed drifts by tens of percent within an hour: to compare two runs, divide each "
          f"one's times by its own probe.")
        w("")
    cmd = "python bench/bench_planner.py " + " ".join(args.argv)
    w(f"Command: `{cmd.strip()}`.  Medians over {args.repeat} plan(s) per task, each "
      + ("with its task's own starts (task-shaped guesses plus the seeded random ones of "
         "its planner option `random_starts`: 4 where config/tasks.yaml gives none).  "
         if args.starts is None else
         f"with the task-shaped guesses plus {args.starts} seeded random ones (`--starts`).  ")
      + "*One start* is the winning start's `solve_start` (restoration + SLSQP) in wall time, "
      "and the CPU time from the previous start's end to its own (so including its "
      "re-check); *every start* is the median of `solve_start`'s wall time over all the "
      "starts of all the plans (the other reading of the issue's \"median time of one "
      "start\"); *whole plan* is `plan()` (every start, its dense re-check, the plan "
      "record); *in evaluations* is the share of the whole plan's CPU time spent evaluating "
      "the NLP (every block and its Jacobian at a design vector: one *evaluation*), the rest "
      "being SLSQP, the restoration's least squares, the re-checks and the plan record.  "
      "The timed plans run as a user runs them, after the compiled kernels' first load; the "
      "share comes from one more plan per task whose NLP evaluations are clocked (two clock "
      "reads per call, which would add about 5 % to a start).  For "
      "a sequence (`demo`: its primitives glued by carries) one start is the sum of the "
      "primitives' winning starts, and the paper has no figure.")
    w("")
    if results:
        w("### Paper tasks and the demo sequence")
        w("")
        w("| task | phases, K, p | one start | one start, CPU | every start | "
          "whole plan (range) | "
          "whole plan, CPU | in evaluations | iterations best / all | evaluations best / all "
          "| starts (feasible) | mu | paper: iterations, time (SPARC 20), mu |")
        w("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for name, rs in results.items():
            ok = all(r["success"] for r in rs)
            if name in tasks:
                t = tasks[name]
                shape = f"{t.phases}, {t.knots}, {t.samples}"
            else:
                shape = "sequence"
            paper = PAPER.get(name)
            ptxt = "-" if paper is None else (
                f"{paper['iterations']}, {paper['time']:.0f} s, "
                f"{paper['mu']}{' (fixed)' if paper.get('mu_fixed') else ''}")
            mus = [r["mu"] for r in rs if r["success"]]
            mu = f"{median(mus):.4f}" if mus else "-"
            if name in tasks and tasks[name].mu_fixed is not None and mus:
                mu += " (fixed)"
            if not ok:
                mu += f" ({sum(not r['success'] for r in rs)} of {len(rs)} failed)"
            share = eval_share(clocked[name]) if clocked and name in clocked else \
                float("nan")
            w(f"| {name} | {shape} | {fmt_time(median([r['best_time'] for r in rs]))} | "
              f"{fmt_time(median([r['best_cpu'] for r in rs]))} | "
              f"{fmt_time(every_start(rs))} | "
              f"{fmt_time(median([r['wall'] for r in rs]))}{spread([r['wall'] for r in rs])} | "
              f"{fmt_time(median([r['cpu'] for r in rs]))} | {100 * share:.0f}% | "
              f"{fmt_num(median([r['best_iterations'] for r in rs]))} / "
              f"{fmt_num(median([r['iterations'] for r in rs]))} | "
              f"{fmt_num(median([r['best_evaluations'] for r in rs]))} / "
              f"{fmt_num(median([r['evaluations'] for r in rs]))} | "
              f"{fmt_num(median([r['starts'] for r in rs]))} "
              f"({fmt_num(median([r['feasible_starts'] for r in rs]))}) | {mu} | {ptxt} |")
        w("")
        w("### Against the targets (2 cores) and the paper")
        w("")
        w("Ratio = measured / target: at most 1 meets the target.  The paper's times are for a "
          "SPARC 20 (1994) and its own implementation (CFSQP), so the last column compares "
          "machines as much as methods.")
        w("")
        w("*Fastest* is the least of the runs (the host's noise only ever adds time).")
        w("")
        w("| figure | measured (median) | fastest | target | ratio | ratio on CPU time | "
          "paper | paper / measured |")
        w("|---|---|---|---|---|---|---|---|")
        for name, rs in results.items():
            if name not in tasks:
                continue
            has_roll = "r" in tasks[name].phases
            target = TARGET_THROW_START if name == "throw" else \
                TARGET_ROLL_START if has_roll else None
            b = median([r["best_time"] for r in rs])
            bc = median([r["best_cpu"] for r in rs])
            if target is not None:
                kind = "the throw" if name == "throw" else "a task with a roll"
                fastest = min(r["best_time"] for r in rs)
                w(f"| one start, {name} ({kind}) | {fmt_time(b)} | {fmt_time(fastest)} | "
                  f"{fmt_time(target)} | {b / target:.2f} | {bc / target:.2f} | - | - |")
                e = every_start(rs)
                ec = median([run["cpu"] for r in rs for run in r["runs"]])
                w(f"| every start (median), {name} | {fmt_time(e)} | - | {fmt_time(target)} | "
                  f"{e / target:.2f} | {ec / target:.2f} | - | - |")
        for name, rs in results.items():
            wall = median([r["wall"] for r in rs])
            wc = median([r["cpu"] for r in rs])
            paper = PAPER.get(name)
            pt = "-" if paper is None else f"{paper['time']:.0f} s"
            sp = "-" if paper is None else f"{paper['time'] / wall:.1f}x"
            fastest = min(r["wall"] for r in rs)
            w(f"| whole plan, {name} | {fmt_time(wall)} | {fmt_time(fastest)} | "
              f"{fmt_time(TARGET_PLAN)} | {wall / TARGET_PLAN:.2f} | {wc / TARGET_PLAN:.2f} | "
              f"{pt} | {sp} |")
        for name, rs in results.items():
            paper = PAPER.get(name)
            if paper is None:
                continue
            it = median([r["best_iterations"] for r in rs])
            ratio = "-" if not it or it != it else f"{paper['iterations'] / it:.1f}x"
            w(f"| iterations of the winning start, {name} | {fmt_num(it)} | - | - | - | - | "
              f"{paper['iterations']} | {ratio} |")
        w("")
        failures = {}
        for n, rs in results.items():
            for r in rs:
                if not r["success"]:
                    failures.setdefault((n, r["message"]), 0)
                    failures[(n, r["message"])] += 1
        if failures:
            w("Failed plans:")
            w("")
            for (n, msg), count in failures.items():
                w(f"- {n} ({count} of {len(results[n])}): {msg}")
            w("")
    if parallel:
        w(f"### Parallel starts ({args.parallel} workers)")
        w("")
        w(f"`plan(..., workers={args.parallel})`: the starts solved by this process and "
          f"{args.parallel - 1} helper process(es) (`dynmanip_core.start_pool`), each taking "
          f"the next start as it comes free; the helpers were started and had imported the "
          f"planner before the first timed plan (a cold helper takes about a second to "
          f"import numpy and scipy), and one untimed plan with the workers loaded the "
          f"helpers' compiled kernels.  Medians of {args.repeat} plan(s), against the serial "
          f"whole plans above.  *Same plan*: the mu, knots and durations equal the serial "
          f"plan's, bit for bit.")
        w("")
        w("| task | whole plan, 1 worker | whole plan, "
          f"{args.parallel} workers (range) | speed-up | target | ratio | same plan |")
        w("|---|---|---|---|---|---|---|")
        for name, ps in parallel.items():
            serial = median([r["wall"] for r in results[name]])
            wall = median([q["wall"] for q in ps])
            ref = results[name][0]
            same = all(q["mu"] == ref["mu"] and q["knots"] == ref["knots"]
                       and q["durations"] == ref["durations"] for q in ps)
            w(f"| {name} | {fmt_time(serial)} | {fmt_time(wall)}"
              f"{spread([q['wall'] for q in ps])} | {serial / wall:.2f}x | "
              f"{fmt_time(TARGET_PLAN)} | {wall / TARGET_PLAN:.2f} | "
              f"{'yes' if same else 'NO'} |")
        w("")
    if scaling:
        w("### Scaling with knots and samples")
        w("")
        w(f"{', '.join(sorted({s['task'] for s in scaling}))} with `knots` and `samples` "
          f"overridden, the task-shaped starts only, {args.scaling_repeat} plan(s) per point.  "
          f"*Per start*: median over the starts of a start's wall time (CPU time in "
          f"parentheses, with its re-check); *per evaluation*: CPU time spent evaluating the "
          f"NLP / evaluations; *in evaluations*: that time's share of the starts' CPU time.  "
          f"n = design variables, rows = constraint rows (both kinds).")
        w("")
        w("| task | knots | samples | n | rows | per start (CPU) | evaluations per start | "
          "per evaluation | in evaluations | feasible starts | whole plan |")
        w("|---|---|---|---|---|---|---|---|---|---|---|")
        for s in scaling:
            w(f"| {s['task']} | {s['knots']} | {s['samples']} | {s['n']} | {s['rows']} | "
              f"{fmt_time(s['start'])} ({fmt_time(s['start_cpu'])}) | "
              f"{fmt_num(s['evals_per_start'])} | {fmt_time(s['per_eval_cpu'])} | "
              f"{100 * s['eval_share']:.0f}% | "
              f"{fmt_num(s['feasible'])} of {s['starts']} | {fmt_time(s['plan'])} |")
        w("")
    if blas:
        inherited = {k: os.environ.get(k, "unset") for k in BLAS_VARS}
        w("### BLAS threads")
        w("")
        w("SLSQP's subproblem and the restoration's least squares call LAPACK/BLAS "
          "(OpenBLAS here) on matrices of a few hundred rows by about ten columns; this "
          "measures what BLAS threads cost or gain there.  (`planner.plan_task` pins BLAS "
          "to one thread, for answers that do not depend on the thread count; this probe "
          "calls `solve_start` directly, outside that pin.)  The first task-shaped start of "
          "each task, "
          "median of 3, each in a fresh process, with the BLAS threads as inherited ("
          + ", ".join(f"{k}={v}" for k, v in inherited.items()) + ") and limited to one:")
        w("")
        w("| task | iterations / evaluations | wall, inherited | CPU, inherited | wall, 1 thread "
          "| CPU, 1 thread | wall speed-up |")
        w("|---|---|---|---|---|---|---|")
        for name, a in blas["inherited"].items():
            b = blas["1"][name]
            w(f"| {name} | {a['iterations']} / {a['evaluations']} | {fmt_time(a['wall'])} | "
              f"{fmt_time(a['cpu'])} | {fmt_time(b['wall'])} | {fmt_time(b['cpu'])} | "
              f"{a['wall'] / b['wall']:.2f}x |")
        w("")
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="plans per task (default 3)")
    ap.add_argument("--tasks", nargs="+", default=list(ALL_ITEMS), metavar="NAME",
                    help=f"tasks or sequences (default: {' '.join(ALL_ITEMS)})")
    ap.add_argument("--quick", action="store_true",
                    help="one plan per task and three scaling points per axis")
    ap.add_argument("--starts", type=int, default=None, metavar="N",
                    help="random starts per plan (default: the planner's)")
    ap.add_argument("--scaling-repeat", type=int, default=1, metavar="N",
                    help="plans per scaling point (default 1)")
    ap.add_argument("--scaling-tasks", nargs="+", default=list(SCALING_TASKS), metavar="NAME",
                    help=f"tasks of the scaling study (default: {' '.join(SCALING_TASKS)})")
    ap.add_argument("--no-scaling", action="store_true", help="skip the scaling study")
    ap.add_argument("--parallel", type=int, default=2, metavar="N",
                    help="also time each whole plan with N workers (default 2, the target "
                         "machine's cores; 0 or 1 skips it)")
    ap.add_argument("--no-blas", action="store_true",
                    help="skip the BLAS thread comparison")
    ap.add_argument("--json", metavar="FILE", default=None,
                    help="also write the raw figures (every run) as JSON")
    ap.add_argument("--write", metavar="FILE", default=None,
                    help="replace the planner section of FILE (e.g. bench/RESULTS.md)")
    args = ap.parse_args(argv)
    args.argv = argv
    if args.quick:
        args.repeat = 1
    if args.repeat < 1 or args.scaling_repeat < 1:
        ap.error("--repeat and --scaling-repeat must be >= 1")
    lib = load_library()
    for name in args.scaling_tasks:
        if name not in lib.tasks:
            ap.error(f"unknown scaling task {name!r}; known: {', '.join(sorted(lib.tasks))}")
    for name in args.tasks:
        if name not in lib.tasks and name not in lib.sequences:
            ap.error(f"unknown task {name!r}; known: "
                     f"{', '.join(sorted(list(lib.tasks) + list(lib.sequences)))}")
    info = machine_info()
    log(f"{info['nproc']} cores, Python {info['python']}, numpy {info['numpy']}, scipy "
        f"{info['scipy']}, code {info['commit']}")
    t_all = time.perf_counter()
    results = {}
    clocked = {}  # per task, one more plan with the EvaluationClock: the evaluations' share
    probes = []  # the host probe before each task's plans and at the end
    t_warm = time.perf_counter()
    warm_up()  # the compiled kernels' first load, not in the first plan's times
    log(f"loaded the planner's compiled kernels in {time.perf_counter() - t_warm:.2f} s")
    for name in args.tasks:
        probes.append(host_probe())
        log(f"host probe {fmt_time(probes[-1])}")
        results[name] = []
        for k in range(args.repeat):
            r = measure_item(lib, name, args.starts)
            results[name].append(r)
            log(f"{name} {k + 1}/{args.repeat}: {'ok' if r['success'] else 'FAILED'}, mu "
                f"{r['mu']:.4f}, whole plan {r['wall']:.2f} s, best start "
                f"{fmt_time(r['best_time'])} ({fmt_num(r['best_iterations'])} iterations), "
                f"{r['feasible_starts']}/{r['starts']} starts feasible")
        clocked[name] = measure_item(lib, name, args.starts, clocked=True)
        log(f"{name}, clocked: {100 * eval_share(clocked[name]):.0f}% of its CPU time in "
            f"evaluations")
    parallel = {}
    if args.parallel > 1:
        from dynmanip_core import start_pool
        start_pool.warm(args.parallel)
        for h in start_pool.POOL.ensure(args.parallel - 1):
            while not h.poll_ready():
                time.sleep(0.05)
        # one untimed plan first: the helpers load their compiled kernels at their first
        # start, as the serial plans' process did before its first timed plan
        t_warm = time.perf_counter()
        measure_parallel(lib, args.tasks[0], args.starts, args.parallel)
        log(f"untimed plan of {args.tasks[0]} with {args.parallel} workers (the helpers' "
            f"kernels): {time.perf_counter() - t_warm:.2f} s")
        for name in args.tasks:
            parallel[name] = []
            for k in range(args.repeat):
                q = measure_parallel(lib, name, args.starts, args.parallel)
                parallel[name].append(q)
                log(f"{name} with {args.parallel} workers {k + 1}/{args.repeat}: whole plan "
                    f"{q['wall']:.2f} s, mu {q['mu']:.4f}")
    scaling = []
    if not args.no_scaling:
        knots = QUICK_KNOTS if args.quick else SCALING_KNOTS
        samples = QUICK_SAMPLES if args.quick else SCALING_SAMPLES
        for task in args.scaling_tasks:
            base = lib.tasks[task]
            points = [(k, base.samples) for k in knots] + \
                [(base.knots, p) for p in samples if p != base.samples or
                 base.knots not in knots]
            for k, p in points:
                s = measure_scaling(lib, task, k, p, args.scaling_repeat)
                scaling.append(s)
                log(f"scaling {task} knots {k} samples {p}: per start {fmt_time(s['start'])}, "
                    f"per evaluation {fmt_time(s['per_eval_cpu'])} CPU, "
                    f"{fmt_num(s['feasible'])}/{s['starts']} feasible")
    blas = None
    if not args.no_blas:
        names = [t for t in ("throw", "roll") if t in lib.tasks]
        log(f"BLAS threads: first start of {', '.join(names)}, inherited and 1 thread")
        blas = measure_blas_threads(names)
    probes.append(host_probe())
    log(f"done in {time.perf_counter() - t_all:.0f} s; host probe {fmt_time(probes[-1])}")
    info["load_end"] = load_average()
    info["probes"] = probes
    body = report(info, args, results, scaling, lib.tasks, blas, parallel, clocked)
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"machine": info, "argv": argv, "results": results, "scaling": scaling,
             "blas": blas, "parallel": parallel, "clocked": clocked},
            indent=1, default=float))
        log(f"wrote the raw figures to {args.json}")
    print(body)
    if args.write:
        write_section(Path(args.write), BEGIN, END, HEADING, body)
        log(f"wrote the planner section of {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
