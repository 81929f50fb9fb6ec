"""Parallel starts: helper processes that solve a multi-start plan's starts beside the caller.

A plan's starts are independent of one another (each is a restoration, SLSQP and a re-check
from its own initial guess), so with ``workers`` N > 1 the planner hands them out to N - 1
helper processes while the calling process solves starts too, each taking the next start in
order as it comes free.  The answer does not depend on who solved what: every start is the
same code on the same problem with BLAS pinned to one thread, so its figures are the ones the
caller would have computed, to the last bit, and the best start is chosen from the records in
start order as before (test/test_start_pool.py).  The primitives of a sequence that do not
start where another ends are planned together, their starts in one queue of jobs
(:meth:`StartPool.run_jobs`), so that no process waits on one task's last start while
another task has starts left.

The helpers are fresh interpreters (``python -m dynmanip_core.start_pool``, as
:mod:`dynmanip_core.plan_worker` starts its child, never a fork of a process with threads),
started on first use and kept for the life of the process: a helper takes about a second to
import numpy and scipy, so the first plan of a process gains less than the later ones
(:func:`warm` starts them ahead, and with ``kernels`` has them load the compiled kernels
too).  A helper keeps the problems it has built (a few, by request), so a start costs it
only the solve.  A helper that dies or raises is reported as a
:class:`StartPoolError` (the planner's bad-request errors pass through with their own type);
it is replaced on the next use.  A helper exits when its parent does (its socket closes, and a
watcher thread ends it within a fraction of a second even mid-start).
"""
from __future__ import annotations

import atexit
import os
import pickle
import sys
import threading
import time
import traceback
from collections import deque
from multiprocessing.connection import Connection, wait

from .plan_worker import PASSED_THROUGH, send_or_gone, spawn_child

#: problems a helper keeps built (keyed by request), the oldest dropped first
HELPER_PROBLEMS = 8


class StartPoolError(RuntimeError):
    """A helper process died, or raised an unexpected exception (``remote_traceback``)."""

    def __init__(self, message: str, remote_traceback: str = ""):
        super().__init__(message)
        self.remote_traceback = remote_traceback


def check_workers(workers) -> int:
    """``workers`` as an int >= 1, or a ValueError naming it."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (processes solving starts, the "
                         f"caller's included), got {workers!r}")
    return workers


# ------------------------------------------------------------------------------ the helper
def _watch_parent(ppid: int):
    """End this helper when its parent is gone, even in the middle of a start."""
    while True:
        time.sleep(0.2)
        if os.getppid() != ppid:
            os._exit(0)


def _serve(conn: Connection):
    """The helper's loop: ("start", spec, job, i, kind, z0) -> ("done", job, run) or
    ("error", job, type name, message, traceback), start i of the problem ``spec`` being the
    caller's job ``job``; ("warm",) loads every compiled kernel now, with no answer (the
    starts after it queue behind it); ("stop",) or a closed socket ends it."""
    try:
        from threadpoolctl import threadpool_limits

        from .planner import make_problems, run_start
        threadpool_limits(limits=1, user_api="blas")  # as plan_task pins it
        # (no problem.warm_up here: its 0.7 s would hold back a helper's first start of
        # every task; a start loads the compiled kernels itself, at the same cost)
    except Exception as exc:
        send_or_gone(conn, ("error", None, type(exc).__name__, str(exc),
                            traceback.format_exc()))
        return
    if not send_or_gone(conn, ("ready",)):
        return  # the caller stopped before this helper was ready: nothing to serve
    problems: dict = {}
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request[0] == "stop":
            return
        if request[0] == "warm":
            from .planner import warm_up
            warm_up()
            continue
        _, spec, job, i, kind, z0 = request
        try:
            if spec not in problems:  # spec: the pickled (arm, object, task, options)
                if len(problems) >= HELPER_PROBLEMS:
                    problems.pop(next(iter(problems)))
                problems[spec] = make_problems(*pickle.loads(spec))
            run = run_start(*problems[spec], i, kind, z0)
        except Exception as exc:
            message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            reply = ("error", job, type(exc).__name__, str(message), traceback.format_exc())
        else:
            reply = ("done", job, run)
        if not send_or_gone(conn, reply):
            return  # the caller went away mid-start: no one to answer


def main(argv=None):
    """The helper: ``python -m dynmanip_core.start_pool FD``."""
    argv = sys.argv[1:] if argv is None else argv
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    conn = Connection(int(argv[0]))
    try:
        _serve(conn)
    finally:
        conn.close()


# ------------------------------------------------------------------------------ the pool
class _Helper:
    def __init__(self):
        self.proc, self.conn = spawn_child("dynmanip_core.start_pool")
        self.ready = False
        self.warm_requested = False  # sent ("warm",) (start_pool.warm(..., kernels=True))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def poll_ready(self) -> bool:
        """True once the helper has said it is ready (never blocks)."""
        if not self.ready and self.conn.poll(0):
            msg = self._recv()
            if msg[0] != "ready":
                raise StartPoolError(f"a start helper could not start: {msg[2]}: {msg[3]}",
                                     msg[4])
            self.ready = True
        return self.ready

    def _recv(self):
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            try:
                self.proc.wait(timeout=1.0)
            except Exception:
                pass
            raise StartPoolError(f"a start helper process (pid {self.proc.pid}) died "
                                 f"(exit code {self.proc.returncode})") from None

    def kill(self):
        try:
            self.conn.close()
        except OSError:
            pass
        if self.proc.poll() is None:
            self.proc.kill()
        try:
            self.proc.wait(timeout=5.0)
        except Exception:
            pass


class _Run:
    """One call's shared state: the jobs not yet taken, the records, the first error (the
    caller's thread and the feeder thread share it under one condition)."""

    def __init__(self, n: int):
        self.n = n
        self.results = [None] * n
        self.queue = deque(range(n))
        self.inflight: dict = {}  # helper -> job index (the feeder's)
        self.error = None
        self.stop = False
        self.shown = 0
        self.cond = threading.Condition()

    def take(self):
        with self.cond:
            if self.error is not None:
                raise self.error
            return self.queue.popleft() if self.queue else None

    def queue_empty(self) -> bool:
        with self.cond:
            return not self.queue

    def put(self, i, record):
        with self.cond:
            self.results[i] = record
            self.cond.notify_all()

    def fail(self, exc):
        with self.cond:
            if self.error is None:
                self.error = exc
            self.cond.notify_all()

    def show(self, progress):
        while True:
            with self.cond:
                if self.shown >= self.n or self.results[self.shown] is None:
                    return
                record = self.results[self.shown]
                self.shown += 1
            if progress is not None:
                progress(record)

    def wait_all(self, progress):
        while True:
            self.show(progress)
            with self.cond:
                if self.error is not None:
                    raise self.error
                if self.shown >= self.n:
                    return
                if all(r is not None for r in self.results[self.shown:]):
                    continue
                self.cond.wait(0.5)


class StartPool:
    """The helpers of one process (module-level :data:`POOL`)."""

    def __init__(self):
        self._helpers: list[_Helper] = []
        self._lock = threading.Lock()  # one multi-start at a time uses the helpers

    def ensure(self, n: int) -> list:
        """At least ``n`` live helpers (started now if needed; not waited for)."""
        for h in [h for h in self._helpers if not h.alive()]:
            self._drop(h)
        while len(self._helpers) < n:
            self._helpers.append(_Helper())
        return self._helpers[:n]

    def _drop(self, helper: _Helper):
        helper.kill()
        if helper in self._helpers:
            self._helpers.remove(helper)

    def run_jobs(self, local, jobs, workers: int, progress=None) -> list:
        """Every job's record, in job order: ``jobs[j]`` = (spec, i, kind, z0) is start i,
        (kind, z0), of the problem ``spec`` (the pickled (arm, object, task, options)), so
        that the starts of several problems share the helpers; ``local(j)`` solves job j
        here; ``progress`` sees each record in job order as soon as it and all before it
        are in (in this thread).

        A thread of this call feeds the helpers and takes their answers while this thread
        solves, so that a helper is given its next job as soon as it is done (within the
        interpreter's switch interval), not when this thread's own job ends."""
        n = len(jobs)
        with self._lock:
            helpers = self.ensure(min(workers - 1, n))
            state = _Run(n)
            feeder = threading.Thread(target=self._feed, args=(helpers, jobs, state),
                                      name="start-pool-feeder", daemon=True)
            feeder.start()
            try:
                while True:
                    j = state.take()
                    if j is None:
                        break
                    state.put(j, local(j))
                    state.show(progress)
                state.wait_all(progress)
            finally:
                state.stop = True
                feeder.join()
                for h in state.inflight:  # busy with this call: it would answer the next one
                    self._drop(h)
                for h in helpers:
                    if not h.alive():
                        self._drop(h)
        return state.results

    @staticmethod
    def _feed(helpers, jobs, state):
        """The feeder thread: hands the next job to each idle ready helper, stores what
        they answer; records the first error in ``state``."""
        try:
            while not state.stop:
                for h in helpers:
                    if h not in state.inflight and h.alive() and h.poll_ready():
                        j = state.take()
                        if j is None:
                            break
                        spec, i, kind, z0 = jobs[j]
                        h.conn.send(("start", spec, j, i, kind, z0))
                        state.inflight[h] = j
                if not state.inflight and state.queue_empty():
                    return
                watched = [h.conn for h in state.inflight] or [
                    h.conn for h in helpers if not h.ready and h.alive()]
                if not watched:  # every helper gone: the caller's thread does the rest
                    time.sleep(0.05)
                for conn in wait(watched, 0.05) if watched else ():
                    h = next((h for h in state.inflight if h.conn is conn), None)
                    if h is None:
                        continue  # a helper not yet ready: read by poll_ready above
                    msg = h._recv()
                    del state.inflight[h]
                    if msg[0] == "error":
                        _, j, kind, message, tb = msg
                        if kind in PASSED_THROUGH:
                            raise PASSED_THROUGH[kind](message)
                        raise StartPoolError(f"start {jobs[j][1]}: {kind}: {message}", tb)
                    state.put(msg[1], msg[2])
        except BaseException as exc:
            state.fail(exc)

    def close(self):
        for h in self._helpers:
            try:
                if h.alive():
                    h.conn.send(("stop",))
            except OSError:
                pass
        for h in self._helpers:
            try:
                h.proc.wait(timeout=2.0)
            except Exception:
                pass
            h.kill()
        self._helpers = []


POOL = StartPool()
atexit.register(POOL.close)


def warm(workers: int, kernels: bool = False):
    """Start the helpers ``workers`` (>= 1) will use, without waiting: their imports then
    overlap with the caller's own set-up.  With ``kernels`` each helper not yet asked also
    loads every compiled kernel once it is up (``planner.warm_up``, about a second, also without
    waiting), so that its first start is its solving alone; without, a helper loads what a
    start needs in that start (the planner node's helpers, started at a request)."""
    helpers = POOL.ensure(check_workers(workers) - 1)
    if kernels:
        for h in helpers:
            if not h.warm_requested:
                h.conn.send(("warm",))
                h.warm_requested = True


def run_jobs(local, jobs, workers: int, progress=None) -> list:
    """:meth:`StartPool.run_jobs` on the process's pool."""
    return POOL.run_jobs(local, jobs, check_workers(workers), progress)


if __name__ == "__main__":
    main()
