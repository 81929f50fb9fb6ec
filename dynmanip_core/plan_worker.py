"""Planning in a worker process, for callers that must stay responsive while a plan runs.

Planning is pure Python and numpy: in a thread it holds the interpreter lock for most of its
time, so a servo loop, a setpoint stream or a ROS executor in the same process stalls for
tenths of a second at a time.  :class:`PlanWorker` runs :func:`dynmanip_core.planner.plan` in
one long-lived child process instead (``python -m dynmanip_core.plan_worker``: a fresh
interpreter, never a fork of a process with threads, and unlike multiprocessing's ``spawn`` it
does not re-import the caller's main module), which loads the task library from the same
config folder and talks to its parent over a socket pair.
The child keeps the planner's memo between requests, so an identical request is answered at
once, as in process.  Its answers are the in-process ones: the same code on the same library
(BLAS pinned to one thread), so the plans are bit-identical (test/test_plan_worker.py).

One request at a time (:meth:`PlanWorker.plan` is not re-entrant; the planner node answers a
second request with "busy").  :meth:`PlanWorker.cancel` kills a running plan at once, from any
thread; the next request starts a new child.  A child that dies is reported as a
:class:`PlanWorkerError` naming its exit code, and replaced on the next request.
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import traceback
from multiprocessing.connection import Connection
from pathlib import Path

from .plan import Plan

#: the scalar fields of a start's record that go to the progress callback (the design
#: vector and the re-check's tables stay in the child)
PROGRESS_FIELDS = ("task", "start", "kind", "iterations", "evaluations", "time", "status",
                   "message", "objective", "mu", "feasible")
#: exceptions re-raised with their own type (bad requests); anything else is an internal error
PASSED_THROUGH = {"ValueError": ValueError, "KeyError": KeyError, "TypeError": TypeError}


class PlanWorkerError(RuntimeError):
    """The worker process failed: it died, or the planner raised an unexpected exception
    (``remote_traceback`` then holds the child's traceback)."""

    def __init__(self, message: str, remote_traceback: str = ""):
        super().__init__(message)
        self.remote_traceback = remote_traceback


class PlanCancelledError(RuntimeError):
    """The running plan was cancelled (:meth:`PlanWorker.cancel`)."""


class _ParentGone(Exception):
    """Raised by a child's progress callback when its parent has closed its end."""


def send_or_gone(conn, message) -> bool:
    """Send ``message`` to the parent; False, sending nothing, if it has closed its end (it
    stopped or went away): a child then has no one to answer and returns quietly."""
    try:
        conn.send(message)
    except OSError:
        return False
    return True


def _serve(conn, config_dir):
    """The child's loop: ("plan", name, overrides, n_random, options, workers) ->
    ("progress", run)*
    then ("done", plan dict) or ("error", type name, message, traceback); ("stop",) ends."""
    try:
        from .config import load_library
        from .planner import plan, warm_up
        library = load_library(config_dir)
        warm_up()  # the compiled kernels, before the first request rather than in it
    except Exception as exc:
        send_or_gone(conn, ("error", type(exc).__name__, str(exc), traceback.format_exc()))
        return
    if not send_or_gone(conn, ("ready",)):
        return  # the parent stopped before this child was ready: nothing to serve

    def progress(run):
        line = {k: run[k] for k in PROGRESS_FIELDS if k in run} if isinstance(run, dict) \
            else str(run)
        if not send_or_gone(conn, ("progress", line)):
            raise _ParentGone  # the plan ends here, after this start: no one waits for it

    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return  # the parent went away
        if request[0] == "stop":
            return
        _, name, overrides, n_random, options, workers = request
        try:
            result = plan(library, name, overrides, progress=progress, n_random=n_random,
                          options=options, workers=workers)
        except _ParentGone:
            return
        except Exception as exc:
            message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            reply = ("error", type(exc).__name__, str(message), traceback.format_exc())
        else:
            reply = ("done", result.to_dict())
        if not send_or_gone(conn, reply):
            return  # the parent went away during the plan


def spawn_child(module: str, *args: str):
    """Start ``python -m module FD *args``, a fresh interpreter that imports this very package
    (a worktree, a PYTHONPATH, an install) and talks over one end of a socket pair, FD.
    Returns (Popen, Connection to the child)."""
    ours, theirs = socket.socketpair()
    env = dict(os.environ)
    here = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([here] + [p for p in env.get(
        "PYTHONPATH", "").split(os.pathsep) if p])
    try:
        proc = subprocess.Popen([sys.executable, "-m", module, str(theirs.fileno()), *args],
                                pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL)
    finally:
        theirs.close()
    return proc, Connection(ours.detach())


class PlanWorker:
    """A planner in a child process; see the module's docstring.

    ``config_dir``: the config folder the child loads its library from (None: the package's
    own).  ``start`` launches the child at once (it takes a second or two to import numpy
    and scipy); otherwise the first :meth:`plan` does."""

    def __init__(self, config_dir=None, start: bool = True):
        self.config_dir = None if config_dir is None else str(Path(config_dir))
        self._lock = threading.Lock()  # guards the child handle, not a running plan
        self._proc = None
        self._conn = None
        self._ready = False
        self._cancelled = threading.Event()
        if start:
            self._ensure_started()

    # ------------------------------------------------------------------ the child
    @property
    def pid(self):
        proc = self._proc
        return proc.pid if proc is not None and proc.poll() is None else None

    def _ensure_started(self):
        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                return
            self._discard_locked()
            args = [] if self.config_dir is None else [self.config_dir]
            self._proc, self._conn = spawn_child("dynmanip_core.plan_worker", *args)
            self._ready = False

    def _discard_locked(self):
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        self._ready = False
        if conn is not None:
            try:
                conn.close()
            except OSError:
                pass
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass

    def _receive(self, conn, proc, cancel_check):
        """The child's next message; raises if it dies or the plan is cancelled."""
        while True:
            if self._cancelled.is_set():
                raise PlanCancelledError("the plan was cancelled")
            try:
                if conn.poll(0.05):
                    return conn.recv()
            except (EOFError, OSError):
                pass  # the child died (or was killed by cancel): reported below
            else:
                if proc.poll() is None:
                    if cancel_check is not None:
                        cancel_check()
                    continue
            if self._cancelled.is_set():
                raise PlanCancelledError("the plan was cancelled")
            try:
                proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
            raise PlanWorkerError(f"the planner's worker process (pid {proc.pid}) died "
                                  f"(exit code {proc.returncode})")

    # ------------------------------------------------------------------ requests
    def plan(self, name: str, overrides: dict | None = None, progress=None,
             n_random: int | None = None, options: dict | None = None, cancel_check=None,
             workers: int = 1) -> Plan:
        """:func:`dynmanip_core.planner.plan` in the child; same arguments and result.

        ``progress`` gets each start's scalar figures (:data:`PROGRESS_FIELDS`).
        ``cancel_check`` is called about every 50 ms while waiting; an exception it raises
        kills the running plan and propagates (as does one raised by ``progress``).  Bad
        requests raise what the planner raised (ValueError, KeyError, TypeError);
        anything else is a :class:`PlanWorkerError`."""
        self._cancelled.clear()
        self._ensure_started()
        proc, conn = self._proc, self._conn
        busy = True  # the child is starting or planning: its next messages are this call's
        try:
            if not self._ready:
                msg = self._receive(conn, proc, cancel_check)
                if msg[0] == "error":
                    busy = False
                    raise PlanWorkerError(f"the planner's worker could not start: "
                                          f"{msg[1]}: {msg[2]}", msg[3])
                self._ready = True
            conn.send(("plan", name, overrides, n_random, options, workers))
            while True:
                msg = self._receive(conn, proc, cancel_check)
                if msg[0] == "progress":
                    if progress is not None:
                        progress(msg[1])
                    continue
                busy = False
                if msg[0] == "done":
                    return Plan.from_dict(msg[1])
                _, kind, message, tb = msg
                if kind in PASSED_THROUGH:
                    raise PASSED_THROUGH[kind](message)
                raise PlanWorkerError(f"{kind}: {message}", tb)
        finally:
            if busy or proc.poll() is not None:
                # left mid-plan (cancelled, or a callback raised) or dead: replace the
                # child, so that the next request does not read this one's messages
                with self._lock:
                    if self._proc is proc:
                        self._discard_locked()

    def cancel(self):
        """Kill the running plan (if any) now; safe from any thread."""
        self._cancelled.set()
        with self._lock:
            proc = self._proc
            if proc is not None and proc.poll() is None:
                proc.kill()

    def close(self, timeout: float = 2.0):
        """Stop the child (asks it to exit, kills it after ``timeout``)."""
        with self._lock:
            proc, conn = self._proc, self._conn
            if proc is not None and proc.poll() is None and conn is not None:
                try:
                    conn.send(("stop",))
                    proc.wait(timeout=timeout)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            self._discard_locked()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()



def main(argv=None):
    """The child: ``python -m dynmanip_core.plan_worker FD [CONFIG_DIR]``."""
    argv = sys.argv[1:] if argv is None else argv
    conn = Connection(int(argv[0]))
    try:
        _serve(conn, argv[1] if len(argv) > 1 else None)
    finally:
        conn.close()


if __name__ == "__main__":
    main()
