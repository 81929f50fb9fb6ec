"""Typed, immutable descriptions of the hardware, the objects and the tasks.

Every number that describes hardware, objects or tasks comes from ``config/*.yaml``
(:mod:`dynmanip_core.config` builds these records and validates them); nothing here holds
a default physical value.  Conventions (DESIGN section 2): SI units, radians, world frame W
with y up and gravity (0, -g); the link frame L turns with the arm angle ``theta``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

GRAVITY = 9.81
"""Standard gravity used by every model, m/s^2 (gravity vector is (0, -GRAVITY))."""


def rot(angle):
    """2x2 rotation matrix R(angle) (counter-clockwise), or a stack (..., 2, 2) for arrays."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def perp(v):
    """Rotate planar vectors by +90 degrees: (x, y) -> (-y, x); works on (..., 2)."""
    v = np.asarray(v)
    return np.stack([-v[..., 1], v[..., 0]], -1)


def cross2(a, b):
    """Scalar planar cross product a x b = a_x b_y - a_y b_x over the last axis."""
    a = np.asarray(a)
    b = np.asarray(b)
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _frozen_array(values, shape=None):
    arr = np.array(values, dtype=float)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"expected shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Surface:
    """A contact surface of the arm: a segment in the link frame L.

    The outward normal is the left normal of ``start -> end`` (the tangent turned +90 deg),
    i.e. the side where an object can touch it.  ``s`` coordinates run along the tangent from
    ``start`` (0) to ``end`` (``length``).
    """

    name: str
    start: np.ndarray  # (2,) m, in L
    end: np.ndarray  # (2,) m, in L

    def __post_init__(self):
        object.__setattr__(self, "start", _frozen_array(self.start, (2,)))
        object.__setattr__(self, "end", _frozen_array(self.end, (2,)))

    @property
    def length(self) -> float:
        return float(np.hypot(*(self.end - self.start)))

    @property
    def tangent(self) -> np.ndarray:
        return (self.end - self.start) / self.length

    @property
    def normal(self) -> np.ndarray:
        return perp(self.tangent)

    @property
    def angle(self) -> float:
        """beta: angle of the tangent in L, rad."""
        t = self.tangent
        return float(np.arctan2(t[1], t[0]))

    def point(self, s):
        """Link-frame point at arc length ``s`` (m) along the surface; (..., 2)."""
        s = np.asarray(s, dtype=float)
        return self.start + s[..., None] * self.tangent


@dataclass(frozen=True)
class Motor:
    """Direct-drive motor (NSK Megatorque class):
    tau = J theta'' + b theta' + tau_c sign(theta') + tau_obj.

    ``torque_lag`` is the time constant (s) of the first-order torque loop.
    """

    rotor_inertia: float  # kg m^2
    peak_torque: float  # N m (symmetric limit)
    max_speed: float  # rad/s (symmetric limit)
    viscous: float  # b, N m s/rad
    coulomb: float  # tau_c, N m
    torque_lag: float  # s


@dataclass(frozen=True)
class Arm:
    """The one-joint arm: link, surfaces, joint limits and motor."""

    name: str
    link_inertia: float  # kg m^2 about the joint axis (link, palm, foam)
    length: float  # m, whole link
    width: float  # m, square section side
    theta_limits: tuple  # (min, max) rad
    surfaces: tuple  # of Surface
    motor: Motor

    @property
    def inertia(self) -> float:
        """J_total: link plus rotor inertia about the joint axis, kg m^2."""
        return self.link_inertia + self.motor.rotor_inertia

    def surface(self, name: str) -> Surface:
        for s in self.surfaces:
            if s.name == name:
                return s
        raise KeyError(f"arm {self.name!r} has no surface {name!r}; "
                       f"known: {', '.join(s.name for s in self.surfaces)}")

    def outline(self) -> np.ndarray:
        """Corners of the link's rectangle in L, (4, 2), counter-clockwise."""
        h, w = self.length / 2, self.width / 2
        return np.array([[-h, -w], [h, -w], [h, w], [-h, w]])


@dataclass(frozen=True)
class RigidObject:
    """A convex polygonal object. ``vertices`` are counter-clockwise in the body frame B,
    whose origin is the centre of mass; I = mass * rho^2."""

    name: str
    vertices: np.ndarray  # (N, 2) m
    mass: float  # kg
    rho: float  # radius of gyration, m

    def __post_init__(self):
        object.__setattr__(self, "vertices", _frozen_array(self.vertices))

    @property
    def inertia(self) -> float:
        return self.mass * self.rho ** 2

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    def vertex(self, i: int) -> np.ndarray:
        return self.vertices[i % self.n_vertices]

    def edge(self, i: int) -> tuple:
        """Edge i runs from vertex i to vertex i+1 (counter-clockwise)."""
        return self.vertex(i), self.vertex(i + 1)

    def edge_length(self, i: int) -> float:
        a, b = self.edge(i)
        return float(np.hypot(*(b - a)))


@dataclass(frozen=True)
class Contact:
    """Where the object touches a surface.

    Line contact (grasp): ``edge`` lies flush on ``surface`` with its start vertex at arc
    length ``s``.  Point contact (roll): ``vertex`` is pinned at arc length ``s`` and the
    object makes angle ``psi`` with the surface (see :mod:`dynmanip_core.contact`).
    Exactly one of ``edge`` / ``vertex`` is set.
    """

    surface: str
    s: float
    edge: Optional[int] = None
    vertex: Optional[int] = None
    psi: Optional[float] = None

    @property
    def kind(self) -> str:
        return "line" if self.edge is not None else "point"


@dataclass(frozen=True)
class Obstacle:
    """A static segment in W (e.g. the top of the table an object starts on).  While one of
    the object's vertices is over it (its projection falls on the segment and it is less than
    ``thickness`` below it), the vertex must stay on the segment's outward side: the left
    normal of ``start -> end`` (up, for a segment drawn left to right)."""

    name: str
    start: tuple  # (2,) m, in W
    end: tuple  # (2,) m, in W
    thickness: float = 0.02  # m

    def as_surface(self) -> "Surface":
        return Surface(self.name, self.start, self.end)


@dataclass(frozen=True)
class CatchGoal:
    """Land the object on ``surface`` with the arm at rest at ``theta``: at touchdown the
    object's ``vertex`` is at arc length ``s`` and the object makes angle ``psi`` with the
    surface (the flush angle of an adjacent edge plus an over-rotation)."""

    theta: float
    surface: str
    vertex: int
    s: float
    psi: float


@dataclass(frozen=True)
class StateGoal:
    """Goal values for any subset of the object's world state at the end of flight
    (keys of ``x, y, phi, dx, dy, dphi``)."""

    values: tuple  # of (key, value)


@dataclass(frozen=True)
class Task:
    """One primitive: a phase sequence and everything the planner needs for it."""

    name: str
    object: str
    phases: str  # e.g. 'g', 'rg', 'gf', 'grg', 'grf'
    knots: int
    samples: int
    initial_theta: float
    initial_dtheta: float
    contact: Contact  # the object's contact at t = 0
    roll_to_edge: Optional[int] = None  # edge that lands at the end of the roll
    goal: Optional[object] = None  # CatchGoal, StateGoal, or None (rest after contact phases)
    objective: str = "min_mu"  # 'min_mu' | 'impact_velocity' | 'mix'
    objective_weight: float = 1.0  # weight of squared impact velocity in 'mix'
    mu_fixed: Optional[float] = None
    mu_max: float = 3.0
    theta_limits: Optional[tuple] = None  # overrides the arm's limits
    theta_end: Optional[tuple] = None  # (min, max) for the arm angle at the end of contact
    end_at_rest: bool = True  # contact phases end with the arm at rest (if no flight)
    durations: tuple = ()  # ((phase_key, (min, max)), ...) phase keys g1, roll, g2, flight
    obstacles: tuple = ()  # of Obstacle
    planner: tuple = ()  # ((option, value), ...): planner options this task sets (its rows)
    description: str = ""


@dataclass(frozen=True)
class Carry:
    """Static-equilibrium carry between primitives: move the arm slowly to ``theta``."""

    theta: float
    duration: float


@dataclass(frozen=True)
class Sequence:
    """A composed task: primitives glued by static-equilibrium carries."""

    name: str
    object: str
    steps: tuple  # of Task names and Carry records, in order
    description: str = ""


@dataclass(frozen=True)
class World:
    """Properties of the real world that the planner does not know: used by the simulator."""

    mu_true: float


@dataclass(frozen=True)
class Library:
    """Everything loaded from config/: the arm, the objects, the tasks and sequences, and the
    world (config/world.yaml) that only the simulator reads."""

    arm: Arm
    objects: dict = field(default_factory=dict)  # name -> RigidObject
    tasks: dict = field(default_factory=dict)  # name -> Task
    sequences: dict = field(default_factory=dict)  # name -> Sequence
    world: Optional[World] = None
