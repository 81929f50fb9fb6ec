"""Streaming benchmark (issue 4): setpoint stream rate, late setpoints, and tracking with and
without feed-forward, through the ROS nodes (executor + simulated NSK driver in one process,
as ``dynmanip bringup`` runs them).

    python bench/bench_streaming.py [--duration S] [--load N ...] [--lookahead L ...]
                                    [--plan FILE] [--repeat N] [--write FILE]

1. Stream: a ``--duration`` s (default 20) smooth motion of the arm (the carry task's block on
   the top face) is executed at the default 500 Hz, once per ``--lookahead`` (default 0.02,
   0.05 and 0.1 s, the last being the default of config/nodes.yaml) and per ``--load``
   (default 0, 1 and 2: that many extra processes spinning a CPU each).  Reported from the
   driver's /diagnostics: the rate at which setpoints arrived; how many arrived after their
   stamp by the clock, and how many only after the servo loop had stepped past their stamp
   (applied late); the 1st percentile and minimum of stamp minus arrival time; from the
   executor's result, the share it sent after their stamp.
2. Throw tracking: the throw (planned now, or ``--plan FILE``) is executed with the driver's
   true inertia, viscous and Coulomb friction and torque lag all 10 % above the nominal
   values the plan and the executor use; once with the plan's feed-forward, once with PD
   alone (``executor.feedforward`` false).  Reported: RMS and peak tracking error of each,
   and their ratio (issue 4: feed-forward at least 10 times smaller RMS error).  The
   tracking limit is raised so the PD-alone run is not aborted.  ``--repeat`` runs each
   (default 3) and keeps the median.

Prints the Markdown report to stdout; ``--write FILE`` replaces the streaming section of FILE
(between ``<!-- streaming:begin -->`` and ``<!-- streaming:end -->``; appended if absent).
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

from bench_common import isolate_ros, log, write_section  # bench/, beside this script

isolate_ros()

from rclpy.parameter import Parameter  # noqa: E402

from dynmanip_core.config import load_library  # noqa: E402
from dynmanip_core.motor import inverse_dynamics  # noqa: E402
from dynmanip_core.plan import ArmTrajectory, Plan  # noqa: E402
from dynmanip_ros.bringup import Bringup  # noqa: E402
from dynmanip_ros.client import SuiteClient  # noqa: E402

BEGIN, END = "<!-- streaming:begin -->", "<!-- streaming:end -->"
HEADING = "## Streaming and tracking (bench/bench_streaming.py)"
TRUE_OFF = {"inertia_scale": 1.1, "viscous_scale": 1.1, "coulomb_scale": 1.1,
            "torque_lag_scale": 1.1}


def sway(library, duration, amplitude=0.25, period=2.0, dt=1e-3):
    """theta = A sin^2(pi t / period): rest to rest, smooth, ``duration`` s long."""
    arm = library.arm
    n = int(round(duration / period))
    T = n * period
    t = np.arange(0.0, T + dt / 2, dt)
    w = np.pi / period
    th = amplitude * np.sin(w * t) ** 2
    dth = amplitude * w * np.sin(2 * w * t)
    ddth = 2 * amplitude * w ** 2 * np.cos(2 * w * t)
    traj = ArmTrajectory(t=t, theta=th, dtheta=dth, ddtheta=ddth,
                         effort=inverse_dynamics(arm, dth, ddth), phase=["g1"] * len(t))
    return Plan(task="carry", success=True, message="benchmark sway", arm=traj, goal={})


def driver_diag(client, after_t, mode=None):
    d = client.wait_diag("dynmanip/nsk_driver", lambda d: d[3].get("t", 0) > after_t and (
        mode is None or d[3].get("mode") in mode), 30.0)
    return d[3]


def set_params(suite, node, values):
    results = suite[node].set_parameters([Parameter(k, value=v) for k, v in values.items()])
    bad = [r.reason for r in results if not r.successful]
    if bad:
        raise RuntimeError(f"{node}: {bad}")


def start_load(n):
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def stop_load(procs):
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait(timeout=10)


def bench_stream(library, duration, lookaheads, loads):
    rows = []
    plan = sway(library, duration)
    for load, lookahead in [(n, la) for n in loads for la in lookaheads]:
        procs = start_load(load)
        try:
            params = {"executor": {"lookahead": lookahead,
                                   "start_delay": max(0.15, lookahead + 0.05)}}
            with Bringup(nodes=("executor", "nsk_driver"), params=params) as suite:
                client = SuiteClient(suite, name="bench_stream")
                client.wait_for(lambda: client.joint_states, 10.0)
                ok, _ = client.call("/nsk_driver/reset/carry")
                assert ok
                d0 = driver_diag(client, 0.0)
                stamp = client.publish_plan(plan)
                client.wait_executor_has(stamp, 20.0)
                ok, ex = client.call("/executor/execute")
                assert ok, ex
                t0 = time.monotonic()
                res = client.wait_result(ex["run"], ex["duration"] + 60.0)
                wall = time.monotonic() - t0
                d1 = driver_diag(client, d0["t"] + ex["duration"], mode=("hold", "fault_hold"))
        finally:
            stop_load(procs)
        received = d1["setpoints_received"] - d0["setpoints_received"]
        late = d1["setpoints_late"] - d0["setpoints_late"]
        late_wall = d1["setpoints_late_wall"] - d0["setpoints_late_wall"]
        rows.append({"lookahead": lookahead, "load": load, "duration": ex["duration"],
                     "received": received, "rate": received / ex["duration"],
                     "late": late, "late_share": late / max(received, 1),
                     "late_wall": late_wall, "late_wall_share": late_wall / max(received, 1),
                     "margin_p01": d1["arrival_margin_p01"],
                     "margin_min": d1["arrival_margin_min"],
                     "sent_late_share": res["setpoints"]["late_share"] if res else float("nan"),
                     "max_steps_per_tick": d1["max_steps_per_tick"],
                     "skipped": d1["skipped_time"], "wall": wall,
                     "success": bool(res and res["success"]),
                     "reason": res["reason"] if res else "no result"})
        log(f"stream lookahead {lookahead * 1e3:.0f} ms, load {load}: {received} setpoints "
            f"({received / ex['duration']:.1f}/s), late {late_wall} by the clock, {late} "
            f"after the servo step")
    return rows


def bench_tracking(library, plan, repeat):
    out = {}
    for feedforward in (True, False):
        rms, peak = [], []
        for _ in range(repeat):
            params = {"nsk_driver": dict(TRUE_OFF),
                      "executor": {"feedforward": feedforward, "tracking_error_limit": 3.0}}
            with Bringup(nodes=("executor", "nsk_driver"), params=params) as suite:
                client = SuiteClient(suite, name="bench_tracking")
                client.wait_for(lambda: client.joint_states, 10.0)
                ok, _ = client.call("/nsk_driver/reset/throw")
                assert ok
                stamp = client.publish_plan(plan)
                client.wait_executor_has(stamp, 20.0)
                ok, ex = client.call("/executor/execute")
                assert ok, ex
                res = client.wait_result(ex["run"], ex["duration"] + 30.0)
            rms.append(res["tracking_error"]["rms"])
            peak.append(res["tracking_error"]["peak"])
            log(f"throw, feedforward={feedforward}: rms {rms[-1] * 1e3:.3f} mrad, peak "
                f"{peak[-1] * 1e3:.3f} mrad; {res['reason']}")
        out[feedforward] = {"rms": statistics.median(rms), "peak": statistics.median(peak),
                            "runs": len(rms)}
    return out


def report(stream_rows, tracking, args, plan_mu):
    lines = []
    lines.append("Command: `python bench/bench_streaming.py " + " ".join(sys.argv[1:]) + "`.  "
                 f"Measured {datetime.date.today().isoformat()} on {platform.node()} "
                 f"({os.cpu_count()} CPUs, Python {platform.python_version()}, load average "
                 f"before the run {os.getloadavg()[0]:.2f}), executor + driver in one process "
                 f"(`dynmanip bringup` layout), 500 Hz setpoints, 1 kHz servo steps; "
                 "'extra load' = that many more processes spinning a CPU each during the "
                 "stream run.")
    lines += ["", "### Setpoint stream", "",
              "| lookahead | extra load | setpoints | rate /s | arrived after their stamp "
              "(clock) | share | applied after their stamp (servo) | stamp - arrival, "
              "1st pct / min | sent after their stamp | longest catch-up |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in stream_rows:
        lines.append(
            f"| {r['lookahead'] * 1e3:.0f} ms | {r['load']} | {r['received']} | "
            f"{r['rate']:.1f} | {r['late_wall']} | {r['late_wall_share']:.3%} | "
            f"{r['late']} ({r['late_share']:.3%}) | {r['margin_p01'] * 1e3:.1f} / "
            f"{r['margin_min'] * 1e3:.1f} ms | {r['sent_late_share']:.3%} | "
            f"{r['max_steps_per_tick']} steps |")
    notes = [f"- lookahead {r['lookahead'] * 1e3:.0f} ms, extra load {r['load']}: the run "
             f"failed: {r['reason']}" for r in stream_rows if not r["success"]]
    if notes:
        lines += [""] + notes
    lines += ["", "Target (issue 4): under 0.1 % late with the default lookahead "
              "(config/nodes.yaml `executor.lookahead`, 100 ms).  *Arrived after their "
              "stamp (clock)*: the driver took the setpoint when the clock had passed its "
              "stamp; *applied after their stamp (servo)*: its simulated servo loop had "
              "already stepped past it (the simulation catches up with the clock in fixed "
              "steps, so a setpoint can arrive late by the clock and still apply on time).",
              ""]
    if tracking:
        ff, pd = tracking[True], tracking[False]
        lines += ["### Throw tracking, driver's true parameters 10 % off nominal", "",
                  f"Throw plan mu {plan_mu:.3f}; true inertia, viscous and Coulomb friction "
                  "and torque lag all x1.1; median of "
                  f"{ff['runs']} runs each.", "",
                  "| control | RMS tracking error | peak tracking error |", "|---|---|---|",
                  f"| PD + feed-forward | {ff['rms'] * 1e3:.3f} mrad | "
                  f"{ff['peak'] * 1e3:.3f} mrad |",
                  f"| PD alone | {pd['rms'] * 1e3:.3f} mrad | {pd['peak'] * 1e3:.3f} mrad |",
                  "", f"RMS ratio PD alone / feed-forward: **{pd['rms'] / ff['rms']:.1f}** "
                  "(target: at least 10).", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--load", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--lookahead", type=float, nargs="+", default=[0.02, 0.05, 0.1])
    ap.add_argument("--plan", default=None, help="throw plan file (default: plan it now)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-tracking", action="store_true")
    ap.add_argument("--write", default=None)
    args = ap.parse_args(argv)
    library = load_library()
    stream_rows = bench_stream(library, args.duration, args.lookahead, args.load)
    tracking, mu = None, float("nan")
    if not args.no_tracking:
        if args.plan:
            plan = Plan.load(args.plan)
        else:
            from dynmanip_core.planner import plan as plan_task
            log("planning the throw ...")
            plan = plan_task(library, "throw")
            if not plan.success:
                raise SystemExit(f"the throw did not plan: {plan.message}")
        mu = plan.mu
        tracking = bench_tracking(library, plan, args.repeat)
    text = report(stream_rows, tracking, args, mu)
    print(text)
    if args.write:
        write_section(args.write, BEGIN, END, HEADING, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
