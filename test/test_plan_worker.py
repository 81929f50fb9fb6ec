"""Planning in a worker process (dynmanip_core.plan_worker), as the planner node does.

* The worker's plan is the in-process plan, bit for bit (everything but the solver's clock
  times), and it keeps its memo between requests.
* Progress reaches the caller, one record of scalars per start.
* Bad requests raise what the planner raises (KeyError, ValueError), and the same worker
  serves the next request.
* A cancelled plan stops at once (PlanCancelledError); a worker that dies is reported
  (PlanWorkerError, with its exit code); either way the next request gets a new child.
* A config folder the child cannot load is reported when the first request waits for it.
* A child whose parent has closed its end, before it was ready or during a plan, returns
  quietly.
"""
from __future__ import annotations

import os
import signal

import pytest

from dynmanip_core.config import load_library
from dynmanip_core.plan_worker import PROGRESS_FIELDS, PlanCancelledError, PlanWorker, \
    PlanWorkerError
from dynmanip_core.planner import plan

CLOCK_FIELDS = ("time", "best_time")


def _without_clock(d: dict) -> dict:
    solver = {k: v for k, v in d["solver"].items() if k not in CLOCK_FIELDS}
    solver["runs"] = [{k: v for k, v in r.items() if k not in CLOCK_FIELDS}
                      for r in solver.get("runs", [])]
    return {**d, "solver": solver}


@pytest.fixture(scope="module")
def worker():
    with PlanWorker() as w:
        yield w


def test_worker_plan_is_the_in_process_plan(worker):
    runs = []
    remote = worker.plan("carry", progress=runs.append)
    local = plan(load_library(), "carry", cache=False)
    assert remote.success and local.success
    assert _without_clock(remote.to_dict()) == _without_clock(local.to_dict())
    assert worker.pid is not None and worker.pid != os.getpid()
    assert len(runs) == local.solver["starts"]
    assert all(set(r) <= set(PROGRESS_FIELDS) and {"start", "mu", "feasible"} <= set(r)
               for r in runs)


def test_worker_with_helpers_plans_the_same(worker):
    runs = []
    remote = worker.plan("throw", progress=runs.append, workers=2)
    local = plan(load_library(), "throw", cache=False)
    assert _without_clock(remote.to_dict()) == _without_clock(local.to_dict())
    assert [r["start"] for r in runs] == list(range(local.solver["starts"]))


def test_worker_keeps_its_memo(worker):
    first = worker.plan("carry")
    again = worker.plan("carry")
    # the memo returns the earlier plan's record, solver clock times included
    assert again.to_dict() == first.to_dict()


def test_bad_requests_raise_the_planners_errors_and_the_worker_serves_on(worker):
    pid = worker.pid
    with pytest.raises(KeyError, match="unknown task 'no_such_task'"):
        worker.plan("no_such_task")
    with pytest.raises(ValueError, match="knots"):
        worker.plan("carry", {"knots": 3})
    assert worker.pid == pid  # the same child
    assert worker.plan("carry").success


def test_cancel_stops_the_plan_and_the_next_request_gets_a_new_child():
    with PlanWorker() as w:
        old = None

        def progress(run):
            nonlocal old
            old = w.pid
            w.cancel()  # at the first start of eight

        with pytest.raises(PlanCancelledError):
            w.plan("throw", progress=progress)
        assert old is not None and w.pid is None
        assert w.plan("carry").success
        assert w.pid not in (None, old)


def test_a_dead_worker_is_reported_and_replaced():
    with PlanWorker() as w:
        def progress(run):
            os.kill(w.pid, signal.SIGKILL)

        with pytest.raises(PlanWorkerError, match=r"died \(exit code -9\)"):
            w.plan("throw", progress=progress)
        assert w.plan("carry").success


def test_a_config_folder_the_child_cannot_load_is_reported(tmp_path):
    with PlanWorker(tmp_path) as w:
        with pytest.raises(PlanWorkerError, match="could not start") as info:
            w.plan("carry")
        assert str(tmp_path) in str(info.value)


def test_a_child_whose_parent_left_before_it_was_ready_ends_quietly():
    import socket
    from multiprocessing.connection import Connection

    from dynmanip_core.plan_worker import _serve
    ours, theirs = socket.socketpair()
    ours.close()  # the parent is gone before the child says it is ready
    conn = Connection(theirs.detach())
    _serve(conn, None)  # returns; no BrokenPipeError
    conn.close()


def test_a_child_whose_parent_left_during_a_plan_ends_quietly():
    # the parent closes its end right after a request: the plan's first progress line finds
    # no one, the plan stops there, and the child returns rather than raise on its answer
    import socket
    import threading
    from multiprocessing.connection import Connection

    from dynmanip_core.plan_worker import _serve
    ours, theirs = socket.socketpair()
    parent, child = Connection(ours.detach()), Connection(theirs.detach())
    raised = []

    def serve():
        try:
            _serve(child, None)
        except BaseException as exc:  # what the thread would otherwise print and drop
            raised.append(exc)
    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert parent.recv() == ("ready",)
    parent.send(("plan", "throw", None, None, None, 1))
    parent.close()
    thread.join(timeout=120)
    assert not thread.is_alive() and raised == []
    child.close()
