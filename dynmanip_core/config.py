"""Load ``config/*.yaml`` into the immutable records of :mod:`dynmanip_core.model`.

Four files, each with one top-level key (README.md "Config files" documents every key):

- ``arm.yaml`` (``arm:``): link, joint limits, surfaces, motor -> :class:`.model.Arm`;
- ``objects.yaml`` (``objects:``): convex polygons -> ``{name: RigidObject}``;
- ``tasks.yaml`` (``tasks:``, ``sequences:``) -> ``{name: Task}``, ``{name: Sequence}``;
- ``world.yaml`` (``world:``): what only the simulator knows -> :class:`.model.World`.

Everything is checked while it is read, and the first problem raises :class:`ConfigError`,
whose message names the file, the key path and what is wrong, e.g.::

    config/tasks.yaml: tasks.snatch.object: unknown object 'foo' (known: block, cube, frame)

Numbers may be written as integers or floats (``1`` or ``1.0``); strings, booleans, lists and
non-finite values are refused where a number is needed.  Unknown keys are refused, with the
list of allowed ones; a key given twice in one mapping is refused too.  Optional task keys
that are left out take the defaults of :class:`~dynmanip_core.model.Task`, the one defaults
table.

Example::

    >>> from dynmanip_core.config import load_library
    >>> lib = load_library()                      # doctest: +SKIP
    >>> lib.tasks["carry"].phases                 # doctest: +SKIP
    'g'
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import weakref
from pathlib import Path

import numpy as np
import yaml

from . import resources
from .checks import is_int, is_real
from .model import (Arm, CatchGoal, Carry, Contact, Library, Motor, Obstacle, RigidObject,
                    Sequence, StateGoal, Surface, Task, World)

__all__ = ["ConfigError", "load_library", "load_arm", "load_objects", "load_tasks",
           "load_world", "phase_keys", "FILES", "check_planner_option", "check_task",
           "checked_against"]

FILES = {"arm": "arm.yaml", "objects": "objects.yaml", "tasks": "tasks.yaml",
         "world": "world.yaml"}
"""The file of each part of the library inside the config folder."""

OBJECTIVES = ("min_mu", "impact_velocity", "mix")
STATE_KEYS = ("x", "y", "phi", "dx", "dy", "dphi")
PHASE_LETTERS = {"g": "grasp", "r": "roll", "f": "flight"}
NAME_PATTERN = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")

_LENGTH_TOL = 1e-9  # m: shorter segments and edges count as zero length


class ConfigError(ValueError):
    """A configuration file is malformed; ``path``, ``key`` (dotted key path, or None for the
    whole file) and ``problem`` say where and what."""

    def __init__(self, path, key, problem):
        self.path = str(path)
        self.key = key
        self.problem = problem
        where = f"{self.path}: {key}: " if key else f"{self.path}: "
        super().__init__(where + problem)


# ---------------------------------------------------------------------------------------------
# Reading YAML


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last)."""


def _construct_unique_mapping(loader, node, deep=False):
    seen = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            raise yaml.constructor.ConstructorError(
                None, None, "merge keys (<<) are not supported: write the keys out",
                key_node.start_mark)
        if not isinstance(key_node, yaml.ScalarNode):
            kind = "a list" if isinstance(key_node, yaml.SequenceNode) else "a mapping"
            raise yaml.constructor.ConstructorError(
                None, None, f"a mapping key must be a plain value (a name or a number), got "
                            f"{kind} (a complex key, '? ...')", key_node.start_mark)
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first given on line {seen[key] + 1})",
                key_node.start_mark)
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
                                 _construct_unique_mapping)


def _display(path) -> str:
    """The path as the user would write it: relative to the working folder when inside it."""
    path = Path(path)
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return rel if not rel.startswith("..") else str(path.resolve())


class _Source:
    """One YAML file being read: its displayed name, for error messages."""

    def __init__(self, path):
        self.path = Path(path)
        self.name = _display(path)

    def error(self, key, problem) -> ConfigError:
        return ConfigError(self.name, key, problem)

    def read(self, top_key: str | tuple):
        """Parse the file; return the document, a mapping that has ``top_key`` (or all of
        the keys in a tuple) and no other key."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            raise self.error(None, "file not found") from None
        except IsADirectoryError:
            raise self.error(None, "is a folder, not a YAML file") from None
        except OSError as exc:
            raise self.error(None, f"cannot be read: {exc.strerror or exc}") from None
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = data.count(b"\n", 0, exc.start) + 1
            raise self.error(None, f"line {line}: not UTF-8 text (byte 0x{data[exc.start]:02x} "
                                   f"at offset {exc.start}); save the file as UTF-8") from None
        try:
            doc = yaml.load(text, Loader=_UniqueKeyLoader)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
            problem = getattr(exc, "problem", None) or str(exc)
            raise self.error(None, f"{where}invalid YAML: {problem}") from None
        keys = (top_key,) if isinstance(top_key, str) else top_key
        if doc is None:
            raise self.error(None, f"the file is empty (expected the key(s) {_listing(keys)})")
        return _mapping(self, None, doc, required=keys)


# ---------------------------------------------------------------------------------------------
# Checked accessors.  Each takes the source, the dotted key path and the value.


def _join(key, sub) -> str:
    if isinstance(sub, int):
        return f"{key}[{sub}]"
    return f"{key}.{sub}" if key else str(sub)


def _listing(names) -> str:
    return ", ".join(str(n) for n in names)


def _type_name(value) -> str:
    if value is None:
        return "nothing (null)"
    return f"{type(value).__name__} {value!r}"


def _mapping(src, key, value, required=(), optional=()) -> dict:
    """A mapping with all of ``required`` and only keys from ``required`` + ``optional``."""
    if not isinstance(value, dict):
        raise src.error(key, f"expected a mapping, got {_type_name(value)}")
    allowed = tuple(required) + tuple(optional)
    for k in value:
        if k not in allowed:
            raise src.error(_join(key, k) if isinstance(k, str) else key,
                            f"unknown key {k!r} (allowed: {_listing(sorted(allowed))})")
    for k in required:
        if k not in value:
            raise src.error(_join(key, k), "required key is missing")
    return value


def _named_mapping(src, key, value, what) -> dict:
    """A non-empty mapping from names (ROS-name-safe identifiers) to entries."""
    if not isinstance(value, dict):
        raise src.error(key, f"expected a mapping of {what} names, got {_type_name(value)}")
    if not value:
        raise src.error(key, f"no {what} given")
    for name in value:
        if not isinstance(name, str) or not NAME_PATTERN.match(name):
            raise src.error(key, f"bad {what} name {name!r}: use a letter followed by letters, "
                                 "digits or underscores (names become ROS names)")
    return value


def _number(src, key, value, *, positive=False, nonnegative=False) -> float:
    if not is_real(value):
        hint = ""
        if isinstance(value, str) and re.fullmatch(r"[-+]?\d+(\.\d*)?[eE][-+]?\d+", value):
            hint = " (YAML reads an exponent without a decimal point as text: write e.g. 1.0e-3)"
        raise src.error(key, f"expected a number, got {_type_name(value)}{hint}")
    value = float(value)
    if not math.isfinite(value):
        raise src.error(key, f"expected a finite number, got {value}")
    if positive and not value > 0.0:
        raise src.error(key, f"must be positive, got {value}")
    if nonnegative and value < 0.0:
        raise src.error(key, f"must not be negative, got {value}")
    return value


def _integer(src, key, value, *, minimum=None) -> int:
    if not is_int(value):
        raise src.error(key, f"expected an integer, got {_type_name(value)}")
    if minimum is not None and value < minimum:
        raise src.error(key, f"must be at least {minimum}, got {value}")
    return int(value)


def _index(src, key, value, count, what) -> int:
    index = _integer(src, key, value)
    if not 0 <= index < count:
        plural = {"vertex": "vertices"}.get(what, what + "s")
        raise src.error(key, f"{what} index {index} out of range (the object has {count} "
                             f"{plural}: 0..{count - 1})")
    return index


def _string(src, key, value) -> str:
    if not isinstance(value, str):
        raise src.error(key, f"expected a string, got {_type_name(value)}")
    return value


def _boolean(src, key, value) -> bool:
    if not isinstance(value, bool):  # (numpy booleans too are refused: true or false only)
        raise src.error(key, f"expected true or false, got {_type_name(value)}")
    return value


def _vector(src, key, value, size=2) -> tuple:
    if not isinstance(value, list) or len(value) != size:
        raise src.error(key, f"expected a list of {size} numbers, got {_type_name(value)}")
    return tuple(_number(src, _join(key, i), v) for i, v in enumerate(value))


def _interval(src, key, value, *, strict=False, positive=False) -> tuple:
    """[lo, hi] with lo <= hi (lo < hi if strict)."""
    if not isinstance(value, list) or len(value) != 2:
        raise src.error(key, f"expected [min, max], got {_type_name(value)}")
    lo, hi = (_number(src, _join(key, i), v, positive=positive) for i, v in enumerate(value))
    if lo > hi or (strict and lo == hi):
        raise src.error(key, f"min {lo} is {'not below' if strict else 'above'} max {hi}")
    return lo, hi


def _within(src, key, interval, bounds, bounds_name):
    lo, hi = interval
    if lo < bounds[0] or hi > bounds[1]:
        shown = f"{lo}" if lo == hi else f"[{lo}, {hi}]"
        raise src.error(key, f"{shown} lies outside {bounds_name} [{bounds[0]}, {bounds[1]}]")


def _known(src, key, name, known: dict, what):
    name = _string(src, key, name)
    if name not in known:
        raise src.error(key, f"unknown {what} {name!r} (known: {_listing(sorted(known))})")
    return name


# ---------------------------------------------------------------------------------------------
# arm.yaml

_MOTOR_KEYS = {  # key -> (must be positive, else non-negative)
    "rotor_inertia": True, "peak_torque": True, "max_speed": True,
    "viscous": False, "coulomb": False, "torque_lag": False,
}


def load_arm(path) -> Arm:
    """Read ``arm.yaml``: the link, its contact surfaces and its motor."""
    src = _Source(path)
    doc = src.read("arm")
    arm = _mapping(src, "arm", doc["arm"],
                   required=("name", "length", "width", "link_inertia", "theta_limits",
                             "surfaces", "motor"))
    name = _string(src, "arm.name", arm["name"])
    length = _number(src, "arm.length", arm["length"], positive=True)
    width = _number(src, "arm.width", arm["width"], positive=True)
    link_inertia = _number(src, "arm.link_inertia", arm["link_inertia"], positive=True)
    theta_limits = _interval(src, "arm.theta_limits", arm["theta_limits"], strict=True)

    surfaces = []
    raw = _named_mapping(src, "arm.surfaces", arm["surfaces"], "surface")
    for sname, entry in raw.items():
        key = _join("arm.surfaces", sname)
        entry = _mapping(src, key, entry, required=("start", "end"))
        start = _vector(src, _join(key, "start"), entry["start"])
        end = _vector(src, _join(key, "end"), entry["end"])
        if math.dist(start, end) <= _LENGTH_TOL:
            raise src.error(key, f"zero length: start and end are both {list(start)}")
        surfaces.append(Surface(name=sname, start=start, end=end))

    motor_raw = _mapping(src, "arm.motor", arm["motor"], required=tuple(_MOTOR_KEYS))
    motor = Motor(**{k: _number(src, _join("arm.motor", k), motor_raw[k], positive=pos,
                                nonnegative=not pos)
                     for k, pos in _MOTOR_KEYS.items()})
    if motor.coulomb >= motor.peak_torque:
        raise src.error("arm.motor.coulomb", f"Coulomb friction {motor.coulomb} N m is not below "
                                             f"peak_torque {motor.peak_torque} N m: the motor "
                                             "could not turn the arm")
    return Arm(name=name, link_inertia=link_inertia, length=length, width=width,
               theta_limits=theta_limits, surfaces=tuple(surfaces), motor=motor)


# ---------------------------------------------------------------------------------------------
# objects.yaml

def _polygon(src, key, value) -> np.ndarray:
    """Vertices of a convex polygon, counter-clockwise, with the origin (the centre of mass)
    strictly inside.

    With e_i = v_{i+1} - v_i, the polygon is counter-clockwise when its shoelace area
    sum(v_i x v_{i+1}) / 2 is positive, and convex when every turn e_i x e_{i+1} is positive
    and the turns add up to one revolution (which rules out star shapes); the origin is inside
    when e_i x (0 - v_i) > 0 for every edge.
    """
    if not isinstance(value, list):
        raise src.error(key, f"expected a list of [x, y] vertices, got {_type_name(value)}")
    if len(value) < 3:
        raise src.error(key, f"a polygon needs at least 3 vertices, got {len(value)}")
    v = np.array([_vector(src, _join(key, i), p) for i, p in enumerate(value)])
    n = len(v)
    e = np.roll(v, -1, axis=0) - v
    for i in range(n):
        if np.hypot(*e[i]) <= _LENGTH_TOL:
            raise src.error(key, f"edge {i} (vertex {i} to vertex {(i + 1) % n}) has zero length")
    area = 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
    scale = float(np.max(np.hypot(e[:, 0], e[:, 1])))
    if area < 0.0:
        raise src.error(key, f"vertices run clockwise (signed area {area:.6g} m^2); "
                             "list them counter-clockwise")
    e_next = np.roll(e, -1, axis=0)
    turn = e[:, 0] * e_next[:, 1] - e[:, 1] * e_next[:, 0]
    for i in range(n):
        if turn[i] <= 1e-12 * scale ** 2:
            j = (i + 1) % n
            shape = "collinear with its neighbours" if abs(turn[i]) <= 1e-12 * scale ** 2 \
                else "a reflex (clockwise) corner"
            raise src.error(key, f"not a convex polygon: vertex {j} is {shape}")
    winding = float(np.sum(np.arctan2(turn, np.sum(e * e_next, axis=1)))) / (2 * np.pi)
    if abs(winding - 1.0) > 1e-6:
        raise src.error(key, f"not a convex polygon: the boundary winds {winding:.0f} times "
                             "around (a star shape)")
    inside = e[:, 0] * (-v[:, 1]) - e[:, 1] * (-v[:, 0])
    if np.any(inside <= 0.0):
        raise src.error(key, "the centre of mass, the origin of the body frame, is not inside "
                             "the polygon: give the vertices relative to the centre of mass")
    return v


def load_objects(path) -> dict:
    """Read ``objects.yaml``: ``{name: RigidObject}``, in file order."""
    src = _Source(path)
    doc = src.read("objects")
    objects = {}
    for name, entry in _named_mapping(src, "objects", doc["objects"], "object").items():
        key = _join("objects", name)
        entry = _mapping(src, key, entry, required=("vertices", "mass", "rho"))
        vertices = _polygon(src, _join(key, "vertices"), entry["vertices"])
        mass = _number(src, _join(key, "mass"), entry["mass"], positive=True)
        rho = _number(src, _join(key, "rho"), entry["rho"], positive=True)
        # I = m rho^2 = integral of r^2 dm over the body, every r at most the farthest
        # vertex's distance R from the centre of mass (the polygon is convex): rho <= R
        reach = float(np.max(np.hypot(vertices[:, 0], vertices[:, 1])))
        if rho > reach:
            raise src.error(_join(key, "rho"), f"radius of gyration {rho} m exceeds the "
                                               f"largest distance of a vertex from the centre "
                                               f"of mass, {reach:.6g} m: no mass inside the "
                                               "polygon has it")
        objects[name] = RigidObject(name=name, vertices=vertices, mass=mass, rho=rho)
    return objects


# ---------------------------------------------------------------------------------------------
# tasks.yaml

def phase_keys(phases: str) -> tuple:
    """Duration keys of a phase string, in order: a grasp before the roll is ``g1``, one after
    it ``g2``, the roll ``roll``, the flight ``flight``; e.g. ``'grf'`` -> (g1, roll, flight)."""
    keys = []
    for letter in phases:
        if letter == "g":
            keys.append("g2" if "roll" in keys else "g1")
        elif letter == "r":
            keys.append("roll")
        elif letter == "f":
            keys.append("flight")
    return tuple(keys)


def _phases(src, key, value) -> str:
    """A phase string: letters g (grasp), r (roll), f (flight); at least one contact phase,
    f only last, no letter twice in a row, at most one roll (g, rg, gf, grg, grf, ...)."""
    phases = _string(src, key, value)
    if not phases:
        raise src.error(key, "empty phase string")
    for letter in phases:
        if letter not in PHASE_LETTERS:
            raise src.error(key, f"unknown phase letter {letter!r} in {phases!r} (allowed: "
                                 + ", ".join(f"{k} = {v}" for k, v in PHASE_LETTERS.items()) + ")")
    if "f" in phases[:-1]:
        raise src.error(key, f"{phases!r}: flight (f) can only be the last phase")
    if phases == "f":
        raise src.error(key, "'f': a task needs a contact phase (g or r) before the flight")
    for a, b in zip(phases, phases[1:]):
        if a == b:
            raise src.error(key, f"{phases!r}: phase {a!r} twice in a row (one phase is enough)")
    if phases.count("r") > 1:
        raise src.error(key, f"{phases!r}: at most one roll per task (compose rolls with "
                             "sequences)")
    from .problem import SUPPORTED_PHASES  # problem imports this module
    if phases not in SUPPORTED_PHASES:
        raise src.error(key, f"phase sequence {phases!r} is not supported (supported: "
                             f"{_listing(SUPPORTED_PHASES)})")
    return phases


def _contact(src, key, value, arm, obj, first_phase) -> Contact:
    raw = _mapping(src, key, value, required=("surface", "s"), optional=("edge", "vertex", "psi"))
    sname = _known(src, _join(key, "surface"), raw["surface"],
                   {s.name: s for s in arm.surfaces}, "surface")
    surface = arm.surface(sname)
    s = _number(src, _join(key, "s"), raw["s"])
    if ("edge" in raw) == ("vertex" in raw):
        raise src.error(key, "give exactly one of 'edge' (line contact) or 'vertex' (point "
                             "contact, with 'psi')")
    if "edge" in raw:
        if "psi" in raw:
            raise src.error(_join(key, "psi"), "psi goes only with 'vertex' (an edge lies flush)")
        if first_phase != "g":
            raise src.error(_join(key, "edge"), f"the first phase is {first_phase!r}: it starts "
                                                 "with a vertex on the surface, give 'vertex' "
                                                 "and 'psi'")
        edge = _index(src, _join(key, "edge"), raw["edge"], obj.n_vertices, "edge")
        span, what = obj.edge_length(edge), f"edge {edge}"
        vertex = psi = None
    else:
        if "psi" not in raw:
            raise src.error(_join(key, "psi"), "required key is missing (it goes with 'vertex')")
        if first_phase != "r":
            raise src.error(_join(key, "vertex"), f"the first phase is {first_phase!r}: it "
                                                   "starts with an edge flush, give 'edge'")
        vertex = _index(src, _join(key, "vertex"), raw["vertex"], obj.n_vertices, "vertex")
        psi = _number(src, _join(key, "psi"), raw["psi"])
        span, what, edge = 0.0, f"vertex {vertex}", None
    if s < 0.0 or s + span > surface.length + _LENGTH_TOL:
        if span > 0.0:
            problem = (f"{what} at s = {s} runs off surface {sname!r}: it spans s from {s} "
                       f"to {s + span:.6g} m, the surface from 0 to {surface.length:.6g} m")
        else:
            problem = (f"{what} at s = {s} is off surface {sname!r} (s from 0 to "
                       f"{surface.length:.6g} m)")
        raise src.error(_join(key, "s"), problem)
    return Contact(surface=sname, s=s, edge=edge, vertex=vertex, psi=psi)


def _goal(src, key, value, arm, obj, theta_limits):
    raw = _mapping(src, key, value, optional=("catch", "state"))
    if len(raw) != 1:
        raise src.error(key, "give exactly one of 'catch' or 'state'")
    if "catch" in raw:
        ckey = _join(key, "catch")
        c = _mapping(src, ckey, raw["catch"], required=("theta", "surface", "vertex", "s", "psi"))
        theta = _number(src, _join(ckey, "theta"), c["theta"])
        _within(src, _join(ckey, "theta"), (theta, theta), theta_limits, "the theta limits")
        sname = _known(src, _join(ckey, "surface"), c["surface"],
                       {s.name: s for s in arm.surfaces}, "surface")
        vertex = _index(src, _join(ckey, "vertex"), c["vertex"], obj.n_vertices, "vertex")
        s = _number(src, _join(ckey, "s"), c["s"])
        length = arm.surface(sname).length
        if not 0.0 <= s <= length + _LENGTH_TOL:
            raise src.error(_join(ckey, "s"), f"s = {s} is off surface {sname!r} (s from 0 to "
                                              f"{length:.6g} m)")
        psi = _number(src, _join(ckey, "psi"), c["psi"])
        return CatchGoal(theta=theta, surface=sname, vertex=vertex, s=s, psi=psi)
    skey = _join(key, "state")
    st = _mapping(src, skey, raw["state"], optional=STATE_KEYS)
    if not st:
        raise src.error(skey, f"give at least one of {_listing(STATE_KEYS)}")
    return StateGoal(values=tuple((k, _number(src, _join(skey, k), st[k]))
                                  for k in STATE_KEYS if k in st))


def _obstacles(src, key, value) -> tuple:
    if not isinstance(value, list):
        raise src.error(key, f"expected a list of obstacles, got {_type_name(value)}")
    obstacles, names = [], set()
    for i, entry in enumerate(value):
        okey = _join(key, i)
        entry = _mapping(src, okey, entry, required=("name", "start", "end"),
                         optional=("thickness",))
        name = _string(src, _join(okey, "name"), entry["name"])
        if name in names:
            raise src.error(_join(okey, "name"), f"obstacle name {name!r} used twice")
        names.add(name)
        start = _vector(src, _join(okey, "start"), entry["start"])
        end = _vector(src, _join(okey, "end"), entry["end"])
        if math.hypot(end[0] - start[0], end[1] - start[1]) <= _LENGTH_TOL:
            raise src.error(_join(okey, "end"), "zero-length obstacle: start and end coincide")
        extra = {}  # a missing thickness takes the model's default
        if "thickness" in entry:
            extra["thickness"] = _number(src, _join(okey, "thickness"), entry["thickness"],
                                         positive=True)
        obstacles.append(Obstacle(name=name, start=start, end=end, **extra))
    return tuple(obstacles)


_TASK_REQUIRED = ("object", "phases", "knots", "samples", "initial")
_TASK_OPTIONAL = ("description", "objective", "objective_weight", "mu", "mu_max", "roll",
                  "goal", "limits", "end_at_rest", "obstacles", "planner")


def _task(src, key, name, value, arm, objects) -> Task:
    """A task's entry of tasks.yaml."""
    raw = _mapping(src, key, value, required=_TASK_REQUIRED, optional=_TASK_OPTIONAL)
    oname = _known(src, _join(key, "object"), raw["object"], objects, "object")
    obj = objects[oname]
    phases = _phases(src, _join(key, "phases"), raw["phases"])
    kw = dict(name=name, object=oname, phases=phases,
              knots=_integer(src, _join(key, "knots"), raw["knots"], minimum=4),
              samples=_integer(src, _join(key, "samples"), raw["samples"], minimum=2))

    if "description" in raw:
        kw["description"] = _string(src, _join(key, "description"), raw["description"])
    objective = Task.objective
    if "objective" in raw:
        objective = _string(src, _join(key, "objective"), raw["objective"])
        if objective not in OBJECTIVES:
            raise src.error(_join(key, "objective"), f"unknown objective {objective!r} "
                                                     f"(allowed: {_listing(OBJECTIVES)})")
        if objective in ("impact_velocity", "mix") and "r" not in phases:
            raise src.error(_join(key, "objective"), f"objective {objective!r} needs a roll "
                                                     "(it is the impact velocity of the roll's "
                                                     f"landing): phases {phases!r} have none")
        kw["objective"] = objective
    if "objective_weight" in raw:
        if objective != "mix":
            raise src.error(_join(key, "objective_weight"),
                            f"goes only with objective 'mix' (the weight of its impact "
                            f"velocity term); the objective is {objective!r}")
        kw["objective_weight"] = _number(src, _join(key, "objective_weight"),
                                         raw["objective_weight"], nonnegative=True)
    if "mu_max" in raw:
        kw["mu_max"] = _number(src, _join(key, "mu_max"), raw["mu_max"], positive=True)
    if "mu" in raw:
        mu = _number(src, _join(key, "mu"), raw["mu"], positive=True)
        mu_max = kw.get("mu_max", Task.mu_max)
        if mu > mu_max:
            raise src.error(_join(key, "mu"), f"fixed mu {mu} exceeds mu_max {mu_max}")
        kw["mu_fixed"] = mu
    if "end_at_rest" in raw:
        if phases.endswith("f"):
            raise src.error(_join(key, "end_at_rest"),
                            f"phases {phases!r} end in flight, after which the arm brakes to "
                            "rest on its own: end_at_rest goes only with phases that end in "
                            "contact")
        kw["end_at_rest"] = _boolean(src, _join(key, "end_at_rest"), raw["end_at_rest"])

    # Limits first: the initial state and the goal are checked against them.
    theta_limits = arm.theta_limits
    if "limits" in raw:
        lkey = _join(key, "limits")
        lim = _mapping(src, lkey, raw["limits"], optional=("theta", "theta_end", "durations"))
        if "theta" in lim:
            theta_limits = _interval(src, _join(lkey, "theta"), lim["theta"])
            _within(src, _join(lkey, "theta"), theta_limits, arm.theta_limits,
                    "the arm's theta_limits")
            kw["theta_limits"] = theta_limits
        if "theta_end" in lim:
            theta_end = _interval(src, _join(lkey, "theta_end"), lim["theta_end"])
            _within(src, _join(lkey, "theta_end"), theta_end, theta_limits,
                    "the theta limits")
            kw["theta_end"] = theta_end
        if "durations" in lim:
            dkey = _join(lkey, "durations")
            keys = phase_keys(phases)
            durations = _mapping(src, dkey, lim["durations"], optional=keys)
            kw["durations"] = tuple(
                (k, _interval(src, _join(dkey, k), durations[k], positive=True))
                for k in keys if k in durations)

    ikey = _join(key, "initial")
    initial = _mapping(src, ikey, raw["initial"], required=("theta", "dtheta", "contact"))
    theta0 = _number(src, _join(ikey, "theta"), initial["theta"])
    _within(src, _join(ikey, "theta"), (theta0, theta0), theta_limits, "the theta limits")
    kw["initial_theta"] = theta0
    dtheta0 = _number(src, _join(ikey, "dtheta"), initial["dtheta"])
    if abs(dtheta0) > arm.motor.max_speed:
        raise src.error(_join(ikey, "dtheta"), f"|{dtheta0}| rad/s exceeds the motor's "
                                               f"max_speed {arm.motor.max_speed} rad/s")
    kw["initial_dtheta"] = dtheta0
    contact = _contact(src, _join(ikey, "contact"), initial["contact"], arm, obj, phases[0])
    kw["contact"] = contact

    if "r" in phases:
        if "roll" not in raw:
            raise src.error(_join(key, "roll"), f"required key is missing (phases {phases!r} "
                                                "have a roll: give roll.to_edge)")
        rkey = _join(key, "roll")
        roll = _mapping(src, rkey, raw["roll"], required=("to_edge",))
        to_edge = _index(src, _join(rkey, "to_edge"), roll["to_edge"], obj.n_vertices, "edge")
        # Rolling about vertex i turns the object from edge i flush to edge i-1 flush (or
        # back): from an edge e the roll lands e-1 or e+1; from a vertex v, edge v or v-1.
        n = obj.n_vertices
        if contact.edge is not None:
            start = f"edge {contact.edge}"
            landing = {(contact.edge - 1) % n, (contact.edge + 1) % n}
        else:
            start = f"vertex {contact.vertex}"
            landing = {contact.vertex, (contact.vertex - 1) % n}
        if to_edge not in landing:
            raise src.error(_join(rkey, "to_edge"),
                            f"edge {to_edge} cannot land by rolling from the initial contact "
                            f"({start}); possible: {_listing(sorted(landing))}")
        kw["roll_to_edge"] = to_edge
    elif "roll" in raw:
        raise src.error(_join(key, "roll"), f"phases {phases!r} have no roll (r)")

    if phases.endswith("f"):
        if "goal" not in raw:
            raise src.error(_join(key, "goal"), f"required key is missing (phases {phases!r} "
                                                "end in flight: give goal.catch or goal.state)")
        kw["goal"] = _goal(src, _join(key, "goal"), raw["goal"], arm, obj, theta_limits)
    elif "goal" in raw:
        raise src.error(_join(key, "goal"), f"phases {phases!r} end in contact, at rest: a goal "
                                            "goes only with a flight (f); bound the end angle "
                                            "with limits.theta_end")

    if "obstacles" in raw:
        kw["obstacles"] = _obstacles(src, _join(key, "obstacles"), raw["obstacles"])
    if "planner" in raw:
        kw["planner"] = _planner_options(src, _join(key, "planner"), raw["planner"])
    from .problem import PLANNER_DEFAULTS, guesses_problem
    given = dict(kw.get("planner", ()))
    problem = guesses_problem(phases, given.get("guesses"))
    if problem is not None:
        raise src.error(_join(key, "planner.guesses"), problem)
    fraction = given.get("torque_fraction", PLANNER_DEFAULTS["torque_fraction"])
    motor = arm.motor
    if fraction * motor.peak_torque <= motor.coulomb:
        raise src.error(_join(key, "planner.torque_fraction"),
                        f"{fraction}{'' if 'torque_fraction' in given else ' (the default)'} "
                        f"of peak_torque {motor.peak_torque} N m is not above the Coulomb "
                        f"friction {motor.coulomb} N m: no torque is left to move the object")
    return Task(**kw)


class _Named(_Source):
    """A source that is not a file (a command line), for the same error messages."""

    def __init__(self, name):
        self.name = name


# ---------------------------------------------------------------------------------------------
# Checking a Task record (an overridden one) by the rules of tasks.yaml

# id(task) -> (weak reference to the task, arm, objects): the arm and objects each Task that
# load_tasks built (or check_task passed) was checked against, so that a task changed later
# (planner.apply_overrides) is checked against the same ones
_CHECKED: dict = {}


def _remember(task: Task, arm: Arm, objects: dict):
    key = id(task)

    def forget(ref, key=key):  # the task is gone (its id may be reused)
        if _CHECKED.get(key, (None,))[0] is ref:
            _CHECKED.pop(key, None)
    _CHECKED[key] = (weakref.ref(task, forget), arm, objects)


def checked_against(task: Task):
    """``(arm, objects)`` a Task record was loaded from tasks.yaml with (or passed
    :func:`check_task` with), or None for a record made otherwise."""
    entry = _CHECKED.get(id(task))
    if entry is None or entry[0]() is not task:
        return None
    return entry[1], entry[2]


# key paths of tasks.yaml -> the Task fields they become (the rest keep their names)
_DOCUMENT_FIELDS = (("initial.theta", "initial_theta"), ("initial.dtheta", "initial_dtheta"),
                    ("initial.contact", "contact"), ("mu", "mu_fixed"),
                    ("roll.to_edge", "roll_to_edge"), ("roll", "roll_to_edge"),
                    ("goal.catch", "goal"), ("goal.state", "goal"),
                    ("limits.theta_end", "theta_end"), ("limits.theta", "theta_limits"),
                    ("limits.durations", "durations"))


def task_field(key: str) -> str:
    """The Task field path of a key path of a task's entry in tasks.yaml, e.g.
    ``initial.contact.s`` -> ``contact.s``, ``goal.catch.vertex`` -> ``goal.vertex``,
    ``limits.durations.g1[0]`` -> ``durations.g1[0]``."""
    for prefix, field in _DOCUMENT_FIELDS:
        if key == prefix or key.startswith(prefix + ".") or key.startswith(prefix + "["):
            return field + key[len(prefix):]
    return key


def _listed(value):
    """Tuples (and numpy arrays) as lists, as YAML gives them; anything else as it is."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_listed(v) for v in value]
    return value


def _pairs(src, field, value, what) -> dict:
    """A Task field of (name, value) pairs (or a mapping, which the planner reads alike) as
    the mapping tasks.yaml writes."""
    try:
        pairs = list(value.items()) if isinstance(value, dict) else [(k, v) for k, v in value]
    except (TypeError, ValueError):
        raise src.error(field, f"expected (({what}), ...) pairs, got "
                               f"{_type_name(value)}") from None
    out = {}
    for k, v in pairs:
        if k in out:
            raise src.error(field, f"{k!r} given twice")
        out[k] = _listed(v)
    return out


def _task_document(src, task: Task, keep=()) -> dict:
    """A Task record as its entry of tasks.yaml would be written: the keys of the fields that
    differ from the Task defaults, and of the fields named in ``keep`` in any case."""
    defaults = {f.name: f.default for f in dataclasses.fields(Task)
                if f.default is not dataclasses.MISSING}

    def given(name):
        return name in keep or getattr(task, name) != defaults[name]

    doc = {"object": task.object, "phases": task.phases, "knots": task.knots,
           "samples": task.samples}
    for name in ("description", "objective", "objective_weight", "mu_max", "end_at_rest"):
        if given(name):
            doc[name] = getattr(task, name)
    if task.mu_fixed is not None:
        doc["mu"] = task.mu_fixed
    c = task.contact
    if isinstance(c, Contact):
        contact = {"surface": c.surface, "s": c.s}
        contact.update({k: getattr(c, k) for k in ("edge", "vertex", "psi")
                        if getattr(c, k) is not None})
    else:
        contact = c
    doc["initial"] = {"theta": task.initial_theta, "dtheta": task.initial_dtheta,
                      "contact": contact}
    if task.roll_to_edge is not None:
        doc["roll"] = {"to_edge": task.roll_to_edge}
    goal = task.goal
    if isinstance(goal, CatchGoal):
        doc["goal"] = {"catch": {f.name: getattr(goal, f.name)
                                 for f in dataclasses.fields(CatchGoal)}}
    elif isinstance(goal, StateGoal):
        doc["goal"] = {"state": _pairs(src, "goal.values", goal.values, "key, value")}
    elif goal is not None:
        doc["goal"] = goal
    limits = {}
    if task.theta_limits is not None:
        limits["theta"] = _listed(task.theta_limits)
    if task.theta_end is not None:
        limits["theta_end"] = _listed(task.theta_end)
    if given("durations"):
        limits["durations"] = _pairs(src, "durations", task.durations, "phase, (min, max)")
    if limits:
        doc["limits"] = limits
    if given("obstacles"):
        obstacles = task.obstacles
        if isinstance(obstacles, (tuple, list)):
            obstacles = [{"name": o.name, "start": _listed(o.start), "end": _listed(o.end),
                          "thickness": o.thickness} if isinstance(o, Obstacle) else o
                         for o in obstacles]
        doc["obstacles"] = obstacles
    if given("planner"):
        doc["planner"] = _pairs(src, "planner", task.planner, "option, value")
    return doc


def check_task(task: Task, arm: Arm, objects: dict, *, keep=()):
    """Check a Task record (e.g. one with fields overridden) by the rules ``load_tasks``
    applies to a task's entry of tasks.yaml, against ``arm`` and ``objects``.  Fields named in
    ``keep`` count as given even at their defaults (a default given explicitly is checked
    as given: objective_weight without objective 'mix' is refused).  Raises ConfigError
    whose ``key`` is the Task field path (``initial_theta``, ``goal.vertex``, ``contact.s``,
    ``durations.g1[0]``, ...).  A record that passes is remembered as checked against
    ``arm`` and ``objects`` (:func:`checked_against`)."""
    src = _Named(f"task {task.name!r}")
    try:
        doc = _task_document(src, task, keep)
        _task(src, "", task.name, doc, arm, objects)
    except ConfigError as exc:
        key = task_field(exc.key) if exc.key else exc.key
        raise ConfigError(exc.path, key, exc.problem) from None
    _remember(task, arm, objects)


def planner_options(where: str, value) -> tuple:
    """Planner options given outside a config file (``where`` names the source, e.g.
    ``"--option"``), checked as a task's ``planner:`` mapping is: names of
    PLANNER_DEFAULTS, each value as PLANNER_RANGES allows.  (Whether roll_rows_per_sample
    divides roll_substeps is left to the planner, which sees them over the task's own.)
    Raises ConfigError."""
    return _planner_options(_Named(where), "", value, combined=False)


def _planner_options(src, key, value, combined=True) -> tuple:
    """A task's planner options: names of dynmanip_core.problem.PLANNER_DEFAULTS, each value
    as PLANNER_RANGES allows; as sorted (name, value) pairs.  ``combined``: over the
    defaults, the options must also go together (roll_rows_per_sample and roll_substeps)."""
    from .problem import PLANNER_DEFAULTS, roll_rows_problem  # problem imports this module
    raw = _mapping(src, key, value, optional=tuple(PLANNER_DEFAULTS))
    out = tuple((name, _planner_option(src, _join(key, name), name, raw[name]))
                for name in sorted(raw))
    if combined:
        problem = roll_rows_problem({**PLANNER_DEFAULTS, **dict(out)})
        if problem is not None:
            raise src.error(_join(key, "roll_rows_per_sample"), problem)
    return out


def _interval_text(lo, hi, lo_open, hi_open) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _planner_option(src, key, name, value):
    """One planner option's value, checked against its entry of PLANNER_RANGES."""
    from .problem import PLANNER_RANGES
    rule = PLANNER_RANGES[name]
    kind = rule[0]
    if kind == "bool":
        return _boolean(src, key, value)
    if kind == "choice":
        what = "SLSQP backend" if name == "slsqp" else "value"
        return _known(src, key, value, dict.fromkeys(rule[1]), what)
    if kind == "int":
        return _integer(src, key, value, minimum=rule[1])
    if kind == "names_or_none":
        if value is None:
            return None
        if not isinstance(value, (list, tuple)) or not value \
                or not all(isinstance(v, str) and v for v in value):
            raise src.error(key, f"expected a non-empty list of names or null (all), got "
                                 f"{_type_name(value)}")
        repeated = sorted({v for v in value if list(value).count(v) > 1})
        if repeated:
            raise src.error(key, f"{', '.join(repr(v) for v in repeated)} named more than once")
        return tuple(value)
    if kind == "real_or_none":
        if value is None:
            return None
        if not is_real(value):
            raise src.error(key, f"expected a number or null (off), got {_type_name(value)}")
    lo, hi, lo_open, hi_open = rule[1:]
    if math.isinf(hi) and lo == 0.0:  # the accessor's own words
        return _number(src, key, value, positive=lo_open, nonnegative=not lo_open)
    v = _number(src, key, value)
    if v < lo or (lo_open and v == lo) or v > hi or (hi_open and v == hi):
        raise src.error(key, f"must be in {_interval_text(lo, hi, lo_open, hi_open)}, "
                             f"got {v}")
    return v


class _OptionSource:
    """Planner options given to the planner from Python (problem.check_options): a
    ValueError naming the option."""

    name = "planner options"

    def error(self, key, problem) -> ValueError:
        return ValueError(f"planner option {key}: {problem}")


def check_planner_option(name: str, value):
    """Check one planner option's value as a task's ``planner:`` mapping is checked (its
    type and range, PLANNER_RANGES); returns it converted as the loader does (an integer
    where a number is expected is a float).  Raises ValueError ``planner option NAME:
    ...``.  ``name`` must be a key of PLANNER_DEFAULTS."""
    return _planner_option(_OptionSource(), name, name, value)


def _sequence(src, key, name, value, tasks, objects, arm) -> Sequence:
    raw = _mapping(src, key, value, required=("object", "steps"), optional=("description",))
    oname = _known(src, _join(key, "object"), raw["object"], objects, "object")
    steps_raw = raw["steps"]
    skey = _join(key, "steps")
    if not isinstance(steps_raw, list) or not steps_raw:
        raise src.error(skey, f"expected a non-empty list of steps, got {_type_name(steps_raw)}")
    steps = []
    obj = objects[oname]
    # What planner.plan_sequence requires of consecutive steps, as far as the config alone
    # decides it: where the object lies after the step before (an edge on a surface), and
    # the arm angle the next task starts at when it is known (a carry's, a catch's).
    end = None  # (surface, edge, s, name of the step that left it)
    start_theta = None  # (theta, key of the value, what set it)
    for i, step in enumerate(steps_raw):
        k = _join(skey, i)
        if isinstance(step, str):
            tname = _known(src, k, step, tasks, "task")
            task = tasks[tname]
            if task.object != oname:
                raise src.error(k, f"task {tname!r} handles object {task.object!r}, "
                                   f"the sequence {oname!r}")
            if end is not None:
                c = task.contact
                surface, edge, s, before = end
                if (c.kind != "line" or c.surface != surface or c.edge != edge
                        or abs(c.s - s) > _JOIN_TOL):
                    starts = (f"edge {c.edge} on {c.surface!r} at s = {c.s:.6g} m"
                              if c.kind == "line" else
                              f"vertex {c.vertex} on {c.surface!r} at s = {c.s:.6g} m")
                    raise src.error(k, f"task {tname!r} starts with {starts}, but {before} "
                                       f"leaves the object with edge {edge} on {surface!r} "
                                       f"at s = {s:.6g} m")
            if start_theta is not None:
                theta, tkey, what = start_theta
                limits = task.theta_limits or arm.theta_limits
                if not limits[0] <= theta <= limits[1]:
                    raise src.error(tkey, f"{theta} lies outside the theta limits "
                                          f"[{limits[0]}, {limits[1]}] of task {tname!r}, "
                                          f"which starts at rest where {what} leaves the arm")
            end = _end_contact(task, obj)
            if end is None:
                raise src.error(k, f"task {tname!r} ends in a free flight (goal.state): the "
                                   "object lies on no surface after it, as a sequence's "
                                   "steps need")
            end = end + (f"task {tname!r}",)
            start_theta = ((task.goal.theta, k, f"task {tname!r} (its goal.catch.theta)")
                           if isinstance(task.goal, CatchGoal) else None)
            steps.append(tname)
        elif isinstance(step, dict):
            c = _mapping(src, k, step, required=("carry",))
            ckey = _join(k, "carry")
            carry = _mapping(src, ckey, c["carry"], required=("theta", "duration"))
            theta = _number(src, _join(ckey, "theta"), carry["theta"])
            _within(src, _join(ckey, "theta"), (theta, theta), arm.theta_limits,
                    "the arm's theta_limits")
            duration = _number(src, _join(ckey, "duration"), carry["duration"], positive=True)
            if end is None:
                raise src.error(k, "a carry before any task: a carry moves the object on from "
                                   "where a task leaves it, so a sequence starts with a task")
            end = end[:3] + (f"the carry of step {i}",)
            start_theta = (theta, _join(ckey, "theta"), f"the carry of step {i}")
            steps.append(Carry(theta=theta, duration=duration))
        else:
            raise src.error(k, f"expected a task name or {{carry: {{theta, duration}}}}, got "
                               f"{_type_name(step)}")
    description = _string(src, _join(key, "description"), raw.get("description", ""))
    return Sequence(name=name, object=oname, steps=tuple(steps), description=description)


_JOIN_TOL = 1e-6  # m: planner.plan_sequence's tolerance on where consecutive steps meet


def _end_contact(task: Task, obj: RigidObject):
    """(surface, edge, s) of the edge the object lies flush on after ``task``, as
    planner.build_plan finds it (its plan's goal contact); None after a free flight."""
    n = obj.n_vertices
    if task.phases.endswith("f"):
        goal = task.goal
        if not isinstance(goal, CatchGoal):
            return None
        from .problem import settle_angle  # problem imports this module
        _, side = settle_angle(obj, goal.vertex, goal.psi)
        edge = goal.vertex if side == "lo" else (goal.vertex - 1) % n
        s = goal.s if side == "lo" else goal.s - obj.edge_length(edge)
        return goal.surface, int(edge), float(s)
    c = task.contact
    if "r" not in task.phases:
        return c.surface, int(c.edge), float(c.s)
    # the roll: as ManipulationProblem._setup_geometry places the landed edge
    j = task.roll_to_edge % n
    if c.kind == "line":
        i = c.edge
        vertex, s_pin = (i, c.s) if j == (i - 1) % n else ((i + 1) % n,
                                                            c.s + obj.edge_length(i))
    else:
        vertex, s_pin = c.vertex, c.s
    s = s_pin if j == vertex % n else s_pin - obj.edge_length(j)
    return c.surface, int(j), float(s)


def load_tasks(path, arm: Arm, objects: dict) -> tuple:
    """Read ``tasks.yaml`` against ``arm`` and ``objects``; return ``(tasks, sequences)``,
    two dicts ``{name: Task}`` and ``{name: Sequence}`` in file order."""
    src = _Source(path)
    doc = src.read(("tasks", "sequences"))
    tasks = {}
    for name, entry in _named_mapping(src, "tasks", doc["tasks"], "task").items():
        tasks[name] = _task(src, _join("tasks", name), name, entry, arm, objects)
        _remember(tasks[name], arm, objects)
    sequences = {}
    raw = doc["sequences"]
    if not isinstance(raw, dict):
        raise src.error("sequences", f"expected a mapping (write {{}} for none), got "
                                     f"{_type_name(raw)}")
    if raw:
        for name, entry in _named_mapping(src, "sequences", raw, "sequence").items():
            if name in tasks:
                raise src.error(_join("sequences", name), "a task has the same name")
            sequences[name] = _sequence(src, _join("sequences", name), name, entry, tasks,
                                        objects, arm)
    return tasks, sequences


# ---------------------------------------------------------------------------------------------
# world.yaml and the whole library

def load_world(path) -> World:
    """Read ``world.yaml``: the properties only the simulator knows."""
    src = _Source(path)
    doc = src.read("world")
    world = _mapping(src, "world", doc["world"], required=("mu_true",))
    return World(mu_true=_number(src, "world.mu_true", world["mu_true"], positive=True))


def load_library(config_dir=None) -> Library:
    """Load the four files of ``config_dir`` (default :func:`dynmanip_core.resources.config_dir`:
    ament index, installed share folder, source tree) into one :class:`Library`."""
    folder = Path(config_dir) if config_dir is not None else resources.config_dir()
    arm = load_arm(folder / FILES["arm"])
    objects = load_objects(folder / FILES["objects"])
    tasks, sequences = load_tasks(folder / FILES["tasks"], arm, objects)
    world = load_world(folder / FILES["world"])
    return Library(arm=arm, objects=objects, tasks=tasks, sequences=sequences, world=world)
