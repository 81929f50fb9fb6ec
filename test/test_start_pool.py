"""Parallel starts (dynmanip_core.start_pool): a plan's starts solved by helper processes
beside the caller.

* The plan with helpers is the plan without them, bit for bit (every start's record but its
  clock time), and the progress records come in start order.
* A bad ``workers`` value is refused with an error naming it, before any planning.
* An error raised in a helper reaches the caller: a bad request with its own type, a helper
  that dies as a StartPoolError naming its exit code; the next call gets a new helper.
* A helper ends when the process that started it ends, and ends quietly when its caller
  has closed the socket (before it was ready, or while it solved a start).
"""
from __future__ import annotations

import os
import pickle
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection

import pytest

from dynmanip_core.planner import apply_overrides, initial_guesses, make_problems, plan
from dynmanip_core.start_pool import POOL, StartPoolError, _serve, check_workers

CLOCK = ("time", "best_time")


def _records(p):
    return [{k: v for k, v in r.items() if k not in CLOCK} for r in p.solver["runs"]]


def _serving():
    """A helper's loop (``_serve``) in a thread of this process, on one end of a socket
    pair: (the caller's end, the helper's end, the thread)."""
    ours, theirs = socket.socketpair()
    caller, helper = Connection(ours.detach()), Connection(theirs.detach())
    thread = threading.Thread(target=_serve, args=(helper,), daemon=True)
    thread.start()
    return caller, helper, thread


def _ready_helper():
    (helper,) = POOL.ensure(1)
    deadline = time.monotonic() + 30.0
    while not helper.poll_ready():
        assert time.monotonic() < deadline, "the helper did not start"
        time.sleep(0.05)
    return helper


def test_helpers_give_the_same_plan_in_start_order(library):
    seen = []
    serial = plan(library, "throw", cache=False, workers=1)
    _ready_helper()  # so that the helper takes part from the first start
    parallel = plan(library, "throw", cache=False, workers=2,
                    progress=lambda r: seen.append(r["start"]))
    assert serial.success and parallel.success
    assert parallel.knots == serial.knots and parallel.durations == serial.durations
    assert parallel.mu == serial.mu
    assert _records(parallel) == _records(serial)
    assert parallel.check == serial.check
    assert seen == list(range(serial.solver["starts"]))
    assert parallel.arm.theta.tolist() == serial.arm.theta.tolist()


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_bad_workers_are_refused_by_name(library, bad):
    with pytest.raises(ValueError, match="workers"):
        check_workers(bad)
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        plan(library, "throw", cache=False, workers=bad)


def _jobs(library, name="throw", options=None, overrides=None):
    """The pool's jobs for the first two shaped guesses of task ``name`` (its fields
    replaced by ``overrides``, as ``plan`` takes them), of all its kind's guesses (the
    rolling throw's config keeps one)."""
    task = apply_overrides(library.tasks[name], overrides)
    obj = library.objects[task.object]
    problem, _ = make_problems(library.arm, obj, task, {"guesses": None})
    spec = pickle.dumps((library.arm, obj, task, options))
    return [(spec, i, kind, z0) for i, (kind, z0) in
            enumerate(initial_guesses(problem, n_random=0)[:2])]


def test_a_helpers_bad_request_error_keeps_its_type(library):
    jobs = _jobs(library, options={"no_such_option": 1.0})
    helper = _ready_helper()

    def local(i):
        time.sleep(1.0)  # the helper gets the other start meanwhile, and fails at once
        return {"start": i}
    with pytest.raises(ValueError, match="unknown planner option 'no_such_option'"):
        POOL.run_jobs(local, jobs, 2)
    # the helper answered: it serves on, the same process
    jobs = _jobs(library)
    runs = POOL.run_jobs(lambda i: (time.sleep(1.0), {"start": i, "local": True})[1],
                         jobs, 2)
    assert POOL.ensure(1)[0] is helper
    assert [r["start"] for r in runs] == [0, 1]
    assert sum("local" not in r for r in runs) == 1  # the helper solved one of them


def test_a_helper_that_dies_is_reported_and_replaced(library):
    # on 1000 samples per phase a rolling-throw start takes seconds, so the helper is still
    # solving when it is killed
    jobs = _jobs(library, "rolling_throw", overrides={"samples": 1000})
    helper = _ready_helper()

    def local(i):
        time.sleep(0.3)  # the helper is solving the other start by now
        helper.proc.kill()
        time.sleep(0.5)
        return {"start": i}
    with pytest.raises(StartPoolError, match=r"died \(exit code -9\)"):
        POOL.run_jobs(local, jobs, 2)
    assert not helper.alive()
    fresh = _ready_helper()
    assert fresh is not helper and fresh.alive()
    jobs = _jobs(library)
    runs = POOL.run_jobs(lambda i: (time.sleep(1.0), {"start": i, "local": True})[1],
                         jobs, 2)
    assert [r["start"] for r in runs] == [0, 1]
    (theirs,) = [r for r in runs if "local" not in r]  # the new helper solved one of them
    assert isinstance(theirs["feasible"], bool) and theirs["kind"] == "shaped"


def test_a_helper_ends_with_its_parent():
    code = ("import time, sys\n"
            "from dynmanip_core.start_pool import POOL\n"
            "(h,) = POOL.ensure(1)\n"
            "print(h.proc.pid, flush=True)\n"
            "import os; os._exit(0)\n")  # no atexit: the helper is left to notice alone
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    pytest.fail(f"helper {pid} still runs 10 s after its parent ended")


def test_a_helper_whose_caller_left_before_it_was_ready_ends_quietly():
    # a plan that ends before its helper has imported the planner, in a bring-up that then
    # shuts down, leaves the helper a closed socket to say "ready" into: it returns, where
    # it used to print a BrokenPipeError's traceback on its way out
    ours, theirs = socket.socketpair()
    ours.close()
    conn = Connection(theirs.detach())
    _serve(conn)  # returns; no BrokenPipeError
    conn.close()


def test_a_helper_whose_caller_left_mid_start_ends_quietly(library):
    # the caller closes its end while the helper solves: the answer has no one to go to,
    # and the helper returns rather than raise (a raise would end the thread too, but
    # threading.excepthook would see it)
    raised = []
    hook, threading.excepthook = threading.excepthook, raised.append
    try:
        caller, helper, thread = _serving()
        spec, i, kind, z0 = _jobs(library)[0]
        assert caller.recv() == ("ready",)
        caller.send(("start", spec, 0, i, kind, z0))
        caller.close()
        thread.join(timeout=60)
    finally:
        threading.excepthook = hook
    assert not thread.is_alive() and raised == []
    helper.close()


def test_a_warm_request_loads_the_kernels_and_answers_nothing(library):
    # ("warm",) (start_pool.warm(..., kernels=True), as `dynmanip plan` asks) has no answer:
    # the next message is the next start's record, solved as without it
    caller, helper, thread = _serving()
    assert caller.recv() == ("ready",)
    spec, i, kind, z0 = _jobs(library)[0]
    caller.send(("warm",))
    caller.send(("start", spec, 7, i, kind, z0))
    assert caller.poll(60), "no answer to the start after a warm request"
    tag, job, run = caller.recv()
    assert (tag, job) == ("done", 7) and run["start"] == i
    caller.send(("stop",))
    thread.join(timeout=60)
    assert not thread.is_alive()
    caller.close()
    helper.close()


def test_warm_with_kernels_asks_each_new_helper_once(library):
    from dynmanip_core import start_pool
    start_pool.warm(2, kernels=True)
    (h,) = POOL.ensure(1)
    assert h.warm_requested
    start_pool.warm(2, kernels=True)  # the same helper: not asked again
    assert POOL.ensure(1) == [h]
    serial = plan(library, "throw", cache=False, workers=1)
    parallel = plan(library, "throw", cache=False, workers=2)
    assert _records(parallel) == _records(serial)
