"""Python bring-up: the three nodes in one process, where no launch tool exists.

``Bringup`` creates ``planner``, ``executor`` and ``nsk_driver`` (or a chosen subset) in their
own rclpy context, with the parameters of config/nodes.yaml plus any overrides, and spins them
on SingleThreadedExecutors in background threads: the executor and the driver share one
(:data:`SPIN_GROUPS`), the planner has its own, and nodes made with :meth:`create_node` (test
clients, the demo) a third.  One MultiThreadedExecutor for all was measured first: its Python
wait loop delayed 500 Hz setpoint messages by hundreds of milliseconds on a loaded 2-core
machine.  The planner stays responsive, and leaves the interpreter lock to the others,
because it plans in a worker process (planner_node, ``plan_process``).

``stop()`` shuts the executors down, joins their threads, destroys the nodes and shuts the
context down, in that order, so nothing is left running and rclpy prints no error at exit.
``Bringup`` is a context manager; the tests and ``dynmanip demo`` use it, and ``dynmanip
bringup`` runs it until Ctrl-C::

    with Bringup(params={"nsk_driver": {"mu_true": 0.5}}) as suite:
        client = suite.create_node("my_client")
        ...
"""
from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time
import traceback

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

NODE_NAMES = ("planner", "executor", "nsk_driver")
SPIN_GROUPS = (("executor", "nsk_driver"), ("planner",))
"""Nodes that share one executor thread.  The executor and the driver exchange 500
setpoints and 200 joint states a second: in one thread they never wait for each other's
hold on the interpreter lock, which, split over threads, delayed setpoints by up to
hundreds of milliseconds on a loaded 2-core machine."""


def _node_class(name):
    if name == "planner":
        from .planner_node import PlannerNode
        return PlannerNode
    if name == "executor":
        from .executor_node import ExecutorNode
        return ExecutorNode
    if name == "nsk_driver":
        from .nsk_driver_node import NskDriverNode
        return NskDriverNode
    raise ValueError(f"unknown node {name!r}; known: {', '.join(NODE_NAMES)}")


ROS_PARAMETERS = {"use_sim_time": bool}
"""Parameters every rclpy node declares itself (the nodes refuse use_sim_time true)."""


def parse_param_assignments(items, library=None) -> dict:
    """``['nsk_driver.mu_true=0.5', 'executor.feedforward=false']`` -> nested dict, values
    parsed as YAML scalars (so 0.5 is a float, 1 an int, false a bool).

    Each name must be a parameter of its node (:data:`dynmanip_ros.params.TABLES`, the
    planner's ``tasks.<task>.<field>`` overrides, ``use_sim_time``) and each value of its
    type and in its range, as the node will check it: so a bad assignment is refused here,
    before any node is brought up.  The planner's task parameters are checked against
    ``library`` (default: the package's config).  Raises ValueError naming the assignment.
    """
    import yaml
    out = {}
    tables = {}
    if library is None and any(item.replace(" ", "").startswith("planner.tasks.")
                               for item in items or ()):
        from dynmanip_core.config import load_library
        library = load_library()
    for item in items or ():
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ValueError(f"--param {item!r}: expected NODE.NAME=VALUE, e.g. "
                             "nsk_driver.mu_true=0.5")
        key, raw = item.split("=", 1)
        node, name = key.split(".", 1)
        node, name = node.strip(), name.strip()
        if node not in NODE_NAMES:
            raise ValueError(f"--param {item!r}: unknown node {node!r}; known: "
                             f"{', '.join(NODE_NAMES)}")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(f"--param {item!r}: {raw!r} is not a YAML value ({reason})") \
                from None
        if node not in tables:
            tables[node] = _param_table(node, library)
        out.setdefault(node, {})[name] = _checked_param(item, node, name, raw, value,
                                                        tables[node])
    if "planner" in out and any(k.startswith("tasks.") for k in out["planner"]):
        _check_task_overrides(out["planner"], library)
    return out


def _param_table(node, library) -> dict:
    """name -> ParamSpec of the parameters ``node`` declares (with ``library``, for the
    planner, its tasks' override parameters too)."""
    from .params import TABLES
    table = {spec.name: spec for spec in TABLES[node]}
    if node == "planner" and library is not None:
        from .planner_node import override_specs
        for task in library.tasks.values():
            for spec, _, _ in override_specs(library, task):
                table[spec.name] = spec
    return table


def _checked_param(item, node, name, raw, value, table):
    """The value of one ``--param`` assignment as its node will take it; ValueError if the
    node would refuse it."""
    if name == "config_dir":
        raise ValueError(f"--param {item!r}: give the config folder with --config")
    if name in ROS_PARAMETERS:
        if not isinstance(value, ROS_PARAMETERS[name]):
            raise ValueError(f"--param {item!r}: {name} must be a "
                             f"{ROS_PARAMETERS[name].__name__}, got {value!r}")
        from . import params
        refusal = getattr(params, "SIM_TIME_REFUSAL", None)
        if name == "use_sim_time" and value is True and refusal:
            raise ValueError(f"--param {item!r}: {refusal}")
        return value
    spec = table.get(name)
    if spec is None:
        known = sorted(n for n in table if n != "config_dir")
        fixed = [n for n in known if not n.startswith("tasks.")]
        hint = (f"; and tasks.<task>.<field> ({len(known) - len(fixed)} of them, e.g. "
                f"{next(n for n in known if n.startswith('tasks.'))})"
                if len(fixed) < len(known) else "")
        raise ValueError(f"--param {item!r}: unknown parameter {name!r} of node {node!r}; "
                         f"known: {', '.join(fixed)}{hint}")
    if spec.type is str and not isinstance(value, str):
        value = raw.strip()  # a name or path that reads as a number is still text
    elif spec.type is float and isinstance(value, str):
        try:  # YAML 1.1 reads 1e3 as text; the node's type says it is a number
            value = float(value)
        except ValueError:
            pass
    value = spec.coerce(value, f"--param {item!r}")
    reason = spec.validate(value)
    if reason:
        raise ValueError(f"--param {item!r}: {reason}")
    if node == "planner" and name == "plan_dir":
        from . import planner_node
        problem = getattr(planner_node, "plan_dir_problem", None)
        reason = problem(value) if problem is not None else None
        if reason:
            raise ValueError(f"--param {item!r}: plan_dir: {reason}")
    return value


def _check_task_overrides(values: dict, library):
    """The planner's ``tasks.<task>.<field>`` parameters of each task together, applied to
    the task as the planner will apply them (its geometry set up, as its parameter check
    does); ValueError naming them."""
    from dynmanip_core.planner import apply_overrides, check_task_setup
    from .planner_node import override_specs, overrides_from
    for task in library.tasks.values():
        overrides = overrides_from([(spec.name, path, default) for spec, path, default
                                    in override_specs(library, task)], values)
        if not overrides:
            continue
        try:
            task = apply_overrides(task, overrides)
            check_task_setup(library, task)
        except (ValueError, KeyError) as exc:
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            names = ", ".join(f"planner.tasks.{task.name}.{p}" for p in overrides)
            raise ValueError(f"--param {names}: {msg}") from None


class Bringup:
    """The dynmanip nodes in this process (see the module docstring)."""

    def __init__(self, nodes=NODE_NAMES, config_dir=None, params=None):
        for n in nodes:
            if n not in NODE_NAMES:
                raise ValueError(f"unknown node {n!r}; known: {', '.join(NODE_NAMES)}")
        self.node_names = tuple(nodes)
        self.config_dir = str(config_dir) if config_dir else ""
        self.params = params or {}
        for n in self.params:
            if n not in NODE_NAMES:
                raise ValueError(f"parameters for unknown node {n!r}; known: "
                                 f"{', '.join(NODE_NAMES)}")
        self.context = None
        self.nodes = {}
        self.spinners = []  # (executor, thread, nodes)
        self.client_executor = None
        self.errors = 0  # callbacks that raised

    def start(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            for name in self.node_names:
                overrides = [Parameter("config_dir", value=self.config_dir)]
                for key, value in self.params.get(name, {}).items():
                    if isinstance(value, int) and not isinstance(value, bool):
                        value = self._float_if_declared_float(name, key, value)
                    overrides.append(Parameter(key, value=value))
                node = _node_class(name)(context=self.context, parameter_overrides=overrides)
                self.nodes[name] = node
            for group in SPIN_GROUPS:
                members = [self.nodes[n] for n in group if n in self.nodes]
                if members:
                    self._spin(members, "+".join(n for n in group if n in self.nodes))
        except BaseException:
            self.stop()
            raise
        return self

    @staticmethod
    def _float_if_declared_float(node, key, value):
        from .params import TABLES
        for spec in TABLES[node]:
            if spec.name == key and spec.type is float:
                return float(value)
        return value

    def _spin(self, nodes, label):
        executor = SingleThreadedExecutor(context=self.context)
        for node in nodes:
            executor.add_node(node)
        thread = threading.Thread(target=self._spin_forever, args=(executor,),
                                  name=f"dynmanip-{label}", daemon=True)
        self.spinners.append((executor, thread, list(nodes)))
        thread.start()
        return executor

    def _spin_forever(self, executor):
        # A callback that raises would end rclpy's spin and with it every node of this
        # thread; report it and keep spinning, so the others (the servo loop) carry on.
        while True:
            try:
                executor.spin()
                return
            except Exception:
                if self.context is None or not self.context.ok() or executor._is_shutdown:
                    return
                self.errors += 1
                sys.stderr.write("dynmanip bringup: a callback raised (the node keeps "
                                 "running):\n" + traceback.format_exc())

    def create_node(self, name, **kwargs):
        """A plain node in the suite's context, spun in a thread of its own (shared by all
        nodes made here)."""
        node = rclpy.create_node(name, context=self.context, **kwargs)
        if self.client_executor is None:
            self.client_executor = self._spin([node], "clients")
        else:
            self.client_executor.add_node(node)
            for ex, _, nodes in self.spinners:
                if ex is self.client_executor:
                    nodes.append(node)
        return node

    def stop(self):
        for executor, _, _ in self.spinners:
            executor.shutdown(timeout_sec=10.0)
        for _, thread, _ in self.spinners:
            thread.join(timeout=10.0)
        for _, _, nodes in reversed(self.spinners):
            for node in nodes:
                try:
                    node.destroy_node()
                except Exception:
                    pass
        self.spinners.clear()
        self.nodes.clear()
        self.client_executor = None
        if self.context is not None:
            rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        return False

    def __getitem__(self, name):
        return self.nodes[name]


@contextlib.contextmanager
def started(suite: "Bringup"):
    """For the ``dynmanip`` command: ``with started(Bringup(...)) as suite``, as ``with
    Bringup(...)``, but a node's refusal of its parameters or config as it starts (the
    ValueError of :mod:`dynmanip_ros.params` and of the nodes' set-up, which names what was
    refused) is raised as :class:`dynmanip_core.UsageError`: the command says it in one line
    and exits with status 2.  The nodes already made are stopped first (``start`` does)."""
    from dynmanip_core import UsageError
    try:
        suite.start()
    except ValueError as exc:
        raise UsageError(f"the nodes could not be brought up: {exc}") from None
    try:
        yield suite
    finally:
        suite.stop()


def run_until_interrupted(config_dir=None, params=None, nodes=NODE_NAMES, duration=None):
    """``dynmanip bringup``: run the nodes until Ctrl-C (or SIGTERM, or ``duration`` s, a
    positive finite number)."""
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    stop = threading.Event()

    def handler(signum, frame):
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with started(Bringup(nodes=nodes, config_dir=config_dir, params=params)) as suite:
            names = ", ".join(suite.nodes)
            print(f"dynmanip bringup: {names} running (Ctrl-C to stop)", flush=True)
            deadline = None if duration is None else time.monotonic() + duration
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                stop.wait(0.2)
            print("dynmanip bringup: shutting down", flush=True)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0
