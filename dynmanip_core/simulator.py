"""Hybrid simulator of the object on the moving arm (DESIGN section 6).

The simulator takes the arm's motion and the object's initial state and integrates the object
forward, choosing its contact mode from the physics alone: in each mode it computes the contact
forces the mode needs and leaves the mode when they leave the friction cone of the *true*
friction coefficient ``mu_true`` (a property of the world, not the planner's ``mu``); it
detects impacts on the arm's surfaces and landings on static world surfaces.  It never reads
what a planner predicted.

Modes
-----
``grasp``      an edge lies flush on an arm surface and moves with the link;
``slip``       the edge stays flush but slides along the surface (kinetic friction);
``roll``       one vertex is pinned to a point of the surface, the object turns about it;
``roll-slip``  the vertex slides along the surface while the object turns;
``flight``     no contact: the centre of mass follows a parabola, phi grows linearly;
``landed``     the object hit a static world surface (a table, the floor) and stopped there
               (a perfectly plastic stop; an unplanned landing fails a replay).

Contact coordinates (one description for the four contact modes)
----------------------------------------------------------------
A contact is a reference vertex v of the object at arc length ``s`` on a surface (origin o,
tangent t, normal n, angle beta in the link frame L), the object's angle ``psi`` relative to
the surface, and their rates ``ds``, ``dpsi``.  For a line contact (grasp, slip) v is the start
vertex of the flush edge and psi = psi_flush(edge), dpsi = 0.  With r = R(beta + psi) v_B the
vector from the centre of mass to the contact (link axes),

    c_L = o + s t - r,      phi = theta + beta + psi,      omega = dtheta + dpsi,

and the centre of mass accelerates, in link axes (rotating frame: transport, Coriolis and
relative terms),

    a_L - g_L = dds t - ddpsi perp(r) + k,
    k = (dpsi^2 + 2 dtheta dpsi) r + 2 dtheta ds n + ddtheta perp(c_L) - dtheta^2 c_L - g_L,

with g_L = (-g sin theta, -g cos theta).  Newton, F = m (a_L - g_L), and Euler, I alpha = M
(alpha = ddtheta + ddpsi, M the contact moment about the centre of mass), with components
along (t, n) written ( )_t, ( )_n, r = (r_t, r_n) and sigma the kinetic friction ratio
(F_t = sigma F_n, sigma = -mu_true sign(ds)), give each mode in closed form:

    grasp:      dds = ddpsi = 0,     F = m k,                          M = I ddtheta
    slip:       ddpsi = 0,           F_n = m k_n,   F_t = sigma F_n,   dds = sigma k_n - k_t
    roll:       dds = 0,             ddpsi = (m r x k - I ddtheta) / (I + m |r|^2),
                                     F = m (k - ddpsi perp(r)),        M = r x F
    roll-slip:  ddpsi = (m k_n (r_t - sigma r_n) - I ddtheta) / (I + m r_t (r_t - sigma r_n)),
                F_n = m (k_n - r_t ddpsi),   F_t = sigma F_n,   dds = F_t / m - r_n ddpsi - k_t

(roll is the paper's pin joint, :func:`dynmanip_core.roll.roll_dynamics`; slip is the 1-DOF
motion of a flush edge along the rotating surface, whose Coriolis term 2 dtheta ds presses
the object into (or off) the surface).  A line contact's force is split between its two
endpoints as in :func:`dynmanip_core.contact.line_contact_forces`.

Leaving a mode (guards)
-----------------------
Every mode has guard functions that must stay >= 0: the four grasp margins (endpoint normal
forces, mu_true F_n -+ F_t), slip endpoint forces and the sign of ds, roll F_n and friction
margins, the roll bounds psi_min <= psi <= psi_max, the vertex heights above the arm's
surfaces (flight) and above the world surfaces (all modes).  The arm moves with constant
ddtheta through a :meth:`ObjectSimulator.step`; inside it the object advances in fixed
substeps (RK4 for slip, roll and roll-slip; exact for grasp and flight).  When a guard goes
negative in a substep, the first crossing is located by bisection to ``event_tol`` (1e-9 s by
default) and the simulator stops there, on the violating side.

Choosing the next mode
----------------------
At a crossing, and at the start of every step (a new ddtheta may change everything, e.g. the
hard brake that releases a throw), the simulator checks that the current mode is consistent
with the forces and otherwise tries the contact modes that the geometry allows, in order,
taking the first consistent one:

- edge flush (grasp, slip, or roll at a roll bound): grasp; slip (direction from the friction
  margin that failed); roll about either endpoint vertex (roll-slip if it cannot stick); flight;
- one vertex touching: roll; roll-slip; flight.

A mode is consistent when its contact forces are admissible (normal forces >= 0, sticking
forces inside the cone, sliding with the friction ratio mu_true), a roll at a roll bound
turns away from the surface, and in flight no touching vertex accelerates into a surface.

Impacts (perfectly plastic, Coulomb friction)
---------------------------------------------
A vertex hitting a surface (flight, or an arm moving into the object) gets the impulse P that
makes its relative velocity zero: P = -K^-1 u, K = 1/m + perp(r) perp(r)^T / I; if P lies
outside the friction cone of mu_true the impulse lies on the cone's boundary (sliding,
direction of the sticking impulse) with its normal part making the normal relative velocity
zero; the object then rolls (or roll-slips) about the vertex.  An edge arriving flush (a roll
reaching its bound, or a flight touchdown within ``parallel_tol`` of flush) gets the line
impulse that stops all relative motion if its endpoint normal impulses are >= 0 and it is
inside the cone (the object is then in grasp), the sliding line impulse if only friction
fails, and otherwise (the old pivot would have to be pulled down: a tall block) the impulse
at the landing vertex alone, after which the object rocks about that vertex (Housner's
rocking-block impact).  A rock whose relative speed after impact is below ``rest_speed``
settles (grasp), so rocking cannot chatter forever.

Limitations: only object vertices against arm and world surfaces are checked (not arm corners
against object edges); contact with a second arm surface while in contact with one is not
detected; an edge tipping about the end of a surface, or landing with its leading end beyond
it (a pivot at the arm's corner, not at an object vertex), is released into flight with the
vertices that touched that surface ignored by it until they are clear of it (they may pass
through the corner); so is the rare contact with no consistent mode (Painlevé); a landed
object stays where it stopped, even if the arm then moves through it.

The arm's motion within a step is the caller's: ``step`` holds ddtheta constant, so a motion
whose acceleration changes within a step is seen as its piecewise-constant approximation
(:func:`simulate` uses each step's mean acceleration).  A step that would change mode more
than ``max_events_per_step`` times raises RuntimeError (chattering: a bug to report).

Example:

>>> import numpy as np
>>> from dynmanip_core.model import Arm, Motor, RigidObject, Surface, Contact
>>> arm = Arm('a', 0.6, 1.2, 0.1, (-3, 3), (Surface('top', (-0.6, 0.05), (0.6, 0.05)),),
...           Motor(0.15, 150.0, 10.0, 0.3, 2.0, 0.004))
>>> box = RigidObject('box', [[-0.04, -0.02], [0.04, -0.02], [0.04, 0.02], [-0.04, 0.02]],
...                   0.1, 0.026)
>>> res = simulate(arm, box, 0.5, Contact('top', 0.2, edge=0), lambda t: (0.0, 0.0, 0.0), 0.5)
>>> res.mode[-1], len(res.events)
('grasp', 0)
"""
from __future__ import annotations

import math
import types
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .checks import is_int, is_real
from .contact import flush_angle, roll_bounds
from .model import GRAVITY, Contact, Obstacle, Surface
from .plan import ArmTrajectory, ObjectTrajectory

MODES = ("grasp", "slip", "roll", "roll-slip", "flight", "landed")
CONTACT_MODES = ("grasp", "slip", "roll", "roll-slip")

# ---------------------------------------------------------------------------------------------
# Options of the simulator: one defaults table (STYLE item 7); unknown keys are refused.
SIM_DEFAULTS = {
    "max_substep": 1e-4,  # s: longest internal substep
    "event_tol": 1e-9,  # s: width of the bracket that locates a mode change
    "parallel_tol": 1e-3,  # rad: a touchdown this close to flush is an edge (line) impact
    "rest_speed": 1e-3,  # m/s: an edge impact leaving less relative speed than this settles
    "penetration_window": 1e-3,  # m: a vertex deeper than this under a surface line is
    #                              behind it (not a contact); shallower counts as a hit
    "max_events_per_step": 200,  # more mode changes than this in one step raise (chatter)
}

SIM_OPTION_RANGES = {  # name: (lowest, highest, unit, what it does and why these bounds)
    "max_substep": (1e-7, 1.0, "s",
                    "the longest internal substep; a step shorter than it is a single "
                    "substep (substeps never exceed the step), and below 1e-7 s a 1 ms step "
                    "would take more than 10^4 substeps"),
    "event_tol": (1e-12, 1e-6, "s",
                  "the width to which a mode change is located by bisection; at 0 or below "
                  "(or under the 1e-12 s time resolution of a step) the bisection never "
                  "ends, above 1e-6 s mode changes are misplaced; it must also be smaller "
                  "than max_substep"),
    "parallel_tol": (0.0, 0.1, "rad",
                     "a touchdown within this angle of flush is an edge impact; above 0.1 rad "
                     "a corner-first impact would be taken for a flat one"),
    "rest_speed": (1e-9, 0.1, "m/s",
                   "an edge impact leaving less relative speed than this settles flat; below "
                   "the 1e-9 m/s sticking threshold a rocking object never settles, above "
                   "0.1 m/s a visible rock is flattened"),
    "penetration_window": (1e-6, 0.1, "m",
                           "a vertex deeper than this under a surface line is behind it; "
                           "below 1e-6 m a vertex found just past a surface after an event "
                           "passes through it, above 0.1 m (an arm's section) a vertex on the "
                           "far side of the arm or floor counts as touching"),
    "max_events_per_step": (1, 1_000_000, "",
                            "more mode changes than this in one step raise RuntimeError "
                            "(chattering)"),
}
"""The accepted range (inclusive) of each option of :data:`SIM_DEFAULTS`, checked at
construction: a value outside it, NaN, or not a number raises, naming the option."""

MAX_SUBSTEPS_PER_STEP = 1_000_000
"""A step (dt) may span at most this many max_substep (beyond, it would take hours and
gigabytes: a misplaced unit)."""

MAX_SIM_STEPS = 10_000_000
""":func:`simulate` records every step: it refuses more steps than this ((t_end - t0) / dt),
which would hold 11 arrays of that many samples (0.9 GB) and take hours."""

_POINT_S_TOL = 1e-9  # m: a point contact this far past a surface's end is still on it (config)


# ---------------------------------------------------------------------------------------------
# argument checks (construction and the start of simulate; step keeps to scalar tests)

def _real(name, value, what="") -> float:
    """``value`` as a float, or TypeError naming ``name`` if it is not a real number."""
    if not is_real(value, arrays=True):
        raise TypeError(f"{name} must be a real number{' (' + what + ')' if what else ''}, "
                        f"got {value!r} of type {type(value).__name__}")
    return float(value)


def _finite(name, value, what="") -> float:
    """``value`` as a finite float; TypeError (not a number) or ValueError (inf, NaN)."""
    v = _real(name, value, what)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite{' (' + what + ')' if what else ''}, "
                         f"got {value!r}")
    return v


def _index(name, value, count, what) -> int:
    """An integer index 0 <= value < count (an int or numpy integer; not a bool or float)."""
    if not is_int(value):
        raise TypeError(f"{name} must be an integer {what} index (0..{count - 1}), got "
                        f"{value!r} of type {type(value).__name__}")
    return int(value)


def _check_options(max_substep, options) -> dict:
    """The simulator's options (:data:`SIM_DEFAULTS` updated by ``options``), each checked
    against :data:`SIM_OPTION_RANGES`."""
    unknown = sorted(set(options) - set(SIM_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown simulator option(s) {', '.join(unknown)}; known: "
                         f"{', '.join(sorted(SIM_DEFAULTS))}")
    given = {**SIM_DEFAULTS, **options, "max_substep": max_substep}
    out = {}
    for name, value in given.items():
        lo, hi, unit, why = SIM_OPTION_RANGES[name]
        if name == "max_events_per_step":
            if not is_int(value):
                raise TypeError(f"max_events_per_step must be an integer from {lo} to {hi}, "
                                f"got {value!r} of type {type(value).__name__} ({why})")
            v = int(value)
            if not lo <= v <= hi:
                raise ValueError(f"max_events_per_step must be an integer from {lo} to {hi}, "
                                 f"got {value!r} ({why})")
        else:
            kind = "a positive finite number" if lo > 0 else "a finite number"
            if not is_real(value, arrays=True):
                raise TypeError(f"{name} must be {kind} from {lo:g} to {hi:g} {unit}, got "
                                f"{value!r} of type {type(value).__name__} ({why})")
            v = float(value)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be {kind} from {lo:g} to {hi:g} {unit}, got "
                                 f"{value!r} ({why})")
        out[name] = v
    if not out["event_tol"] < out["max_substep"]:
        raise ValueError(f"event_tol ({out['event_tol']!r} s) must be smaller than max_substep "
                         f"({out['max_substep']!r} s): a mode change is located by bisecting "
                         f"a substep to event_tol")
    return out


def _check_world_surfaces(world_surfaces) -> tuple:
    """``world_surfaces`` as a tuple of model.Surface / model.Obstacle, each checked."""
    if isinstance(world_surfaces, (Surface, Obstacle)):
        raise TypeError(f"world_surfaces must be a sequence of model.Surface or "
                        f"model.Obstacle, got a single {type(world_surfaces).__name__} "
                        f"{world_surfaces.name!r}: wrap it in a tuple, "
                        f"world_surfaces=(surface,)")
    if world_surfaces is None or isinstance(world_surfaces, (str, bytes, dict)):
        raise TypeError(f"world_surfaces must be a sequence of model.Surface or "
                        f"model.Obstacle (() for none), got {world_surfaces!r}")
    try:
        items = tuple(world_surfaces)
    except TypeError:
        raise TypeError(f"world_surfaces must be a sequence of model.Surface or "
                        f"model.Obstacle (() for none), got {world_surfaces!r} of type "
                        f"{type(world_surfaces).__name__}") from None
    for i, s in enumerate(items):
        if not isinstance(s, (Surface, Obstacle)):
            raise TypeError(f"world_surfaces[{i}] must be a model.Surface or model.Obstacle, "
                            f"got {s!r} of type {type(s).__name__}")
        if isinstance(s, Obstacle):
            t = s.thickness
            if not is_real(t, arrays=True) or not (math.isfinite(float(t)) and float(t) > 0):
                raise ValueError(f"world_surfaces[{i}] ({s.name!r}): obstacle thickness must "
                                 f"be a positive finite number of metres, got {t!r}")
            try:
                s = s.as_surface()
            except (TypeError, ValueError) as exc:
                raise ValueError(f"world_surfaces[{i}] ({s.name!r}): start and end must be "
                                 f"points (x, y) in m: {exc}") from None
        ends = np.concatenate([s.start, s.end])
        if not np.all(np.isfinite(ends)) or not s.length > 0:
            raise ValueError(f"world_surfaces[{i}] ({s.name!r}): start {s.start.tolist()} and "
                             f"end {s.end.tolist()} must be finite, distinct points (m)")
    return items

_EPS_V = 1e-9  # m/s, rad/s: relative velocities below this count as zero (sticking)
_EPS_H = 1e-12  # m: vertex heights
_EPS_PSI = 1e-12  # rad: roll bounds
_EPS_A = 1e-9  # m/s^2, rad/s^2: accelerations in consistency tests
_TOUCH = 1e-9  # m: a vertex this close to a surface line touches it


@dataclass(frozen=True)
class Event:
    """A change of contact mode at time ``t`` (s), with the physical reason ``why``, into
    contact with ``surface`` (its name; None in flight or where not known)."""

    t: float
    from_mode: str
    to_mode: str
    why: str
    surface: Optional[str] = None

    def __str__(self) -> str:
        return f"t={self.t:.6f} s  {self.from_mode} -> {self.to_mode}: {self.why}"


@dataclass(frozen=True)
class FreeState:
    """An object in free flight: pose (m, m, rad) and velocity (m/s, m/s, rad/s) in W.
    Pass it as ``contact`` to start a simulation in flight."""

    x: float
    y: float
    phi: float
    dx: float
    dy: float
    dphi: float


# ---------------------------------------------------------------------------------------------
# small scalar helpers (the inner loop runs on Python floats, not numpy)

def _arm_at(arm0, tau):
    """Arm state (theta, dtheta, ddtheta) a time tau into a step of arm0 = (theta, dtheta,
    ddtheta, jerk): the acceleration ddtheta + jerk tau."""
    th0, dth0, a, j = arm0
    return (th0 + dth0 * tau + tau * tau * (0.5 * a + j * tau / 6.0),
            dth0 + tau * (a + 0.5 * j * tau), a + j * tau)


def _rot(a, x, y):
    c, s = math.cos(a), math.sin(a)
    return c * x - s * y, s * x + c * y


class _Surf:
    """An arm surface (link frame) or a world surface (world frame) as plain floats.

    ``window``: how deep (m) below the surface line a vertex may be found and still count as
    touching it (deeper means it is behind the surface); an obstacle's ``thickness``."""

    __slots__ = ("name", "ox", "oy", "tx", "ty", "nx", "ny", "beta", "length", "window")

    def __init__(self, surface, window):
        self.window = float(window)
        if isinstance(surface, Obstacle):  # a static segment with a thickness
            self.window = float(surface.thickness)
            surface = surface.as_surface()
        self.name = surface.name
        self.ox, self.oy = float(surface.start[0]), float(surface.start[1])
        self.tx, self.ty = map(float, surface.tangent)
        self.nx, self.ny = -self.ty, self.tx
        self.length = float(surface.length)
        self.beta = math.atan2(self.ty, self.tx)

    def coords(self, px, py):
        """(s, h): arc length and height of a point above the surface line (same frame)."""
        dx, dy = px - self.ox, py - self.oy
        return dx * self.tx + dy * self.ty, dx * self.nx + dy * self.ny


@dataclass
class _Contact:
    """Contact state: reference vertex at arc length s, relative angle psi, and rates."""

    surf: _Surf
    vertex: int
    s: float
    psi: float
    ds: float = 0.0
    dpsi: float = 0.0
    edge: Optional[int] = None  # flush edge for line contact (grasp, slip)
    dir: float = 0.0  # sliding direction (+1 / -1) in slip and roll-slip


@dataclass
class _Dyn:
    """Accelerations and contact force of a contact mode at one instant (S axes)."""

    dds: float
    ddpsi: float
    Ft: float
    Fn: float
    M: float  # moment of the contact force about the centre of mass, N m
    rt: float
    rn: float


# ---------------------------------------------------------------------------------------------
class ObjectSimulator:
    """Hybrid simulator of one object on the arm (see the module docstring for the physics).

    Args:
        arm: the arm (its surfaces are where the object can touch it).
        obj: the object.
        mu_true: the true friction coefficient between the object and the arm (> 0).
        contact: the initial contact, a :class:`~dynmanip_core.model.Contact` (line contact
            -> grasp, point contact -> roll; the object moves with the link), or a
            :class:`FreeState` to start in flight.
        theta0, dtheta0: arm angle (rad) and rate (rad/s) at ``t0``.
        t0: start time, s.
        world_surfaces: static surfaces in W, each a :class:`~dynmanip_core.model.Surface`
            (a segment in world coordinates, outward normal on its left) or a
            :class:`~dynmanip_core.model.Obstacle` (the same, with a thickness: a vertex
            found deeper than that below it is behind it, not on it).
        max_substep: longest internal substep, s, from 1e-7 to 1 (a step shorter than it is
            one substep).
        ds0, dpsi0: initial relative rates (m/s, rad/s) for a contact start (slip / rolling;
            dpsi0 must be 0 for a line contact, both 0 for a :class:`FreeState`).
        **options: any other key of :data:`SIM_DEFAULTS`, within its
            :data:`SIM_OPTION_RANGES`.

    Every argument is checked here (numbers must be real numbers, not strings or bools, and
    finite; a point contact's vertex must be on its surface), so that :meth:`step` needs only
    scalar tests.

    Attributes:
        mode, surface, t: current contact mode, surface name (arm surface, or world surface
            when landed, None in flight), time (s).
        load_torque: tau_obj = x_cm x F + I alpha (N m), the torque the arm supplied to the
            object, averaged over the last step (0 in flight).
        events: every :class:`Event` so far.
    """

    def __init__(self, arm, obj, mu_true, contact, theta0, dtheta0, t0=0.0,
                 world_surfaces=(), max_substep=1e-4, *, ds0=0.0, dpsi0=0.0, **options):
        # read-only: the options were checked together, once (event_tol < max_substep)
        self.opts = types.MappingProxyType(_check_options(max_substep, options))
        mu = _real("mu_true", mu_true, "the true friction coefficient")
        if not (math.isfinite(mu) and mu > 0):
            raise ValueError(f"mu_true must be a positive finite number (the true friction "
                             f"coefficient), got {mu_true!r}")
        mu_true = mu
        for name, val, what in (("theta0", theta0, "rad"), ("dtheta0", dtheta0, "rad/s"),
                                ("t0", t0, "s")):
            _finite(name, val, what)
        ds0 = _finite("ds0", ds0, "initial sliding rate, m/s")
        dpsi0 = _finite("dpsi0", dpsi0, "initial relative turning rate, rad/s")
        world_surfaces = _check_world_surfaces(world_surfaces)
        if isinstance(contact, FreeState):
            for key in ("x", "y", "phi", "dx", "dy", "dphi"):
                _finite(f"contact.{key}", getattr(contact, key), "FreeState")
            if ds0 != 0.0 or dpsi0 != 0.0:
                raise ValueError(f"ds0 ({ds0!r}) and dpsi0 ({dpsi0!r}) apply to a contact "
                                 f"start; a FreeState gives the velocity itself (dx, dy, "
                                 f"dphi): leave them 0")
        self.arm, self.obj, self.mu = arm, obj, mu_true
        self.m, self.I = float(obj.mass), float(obj.inertia)  # noqa: E741 (the paper's I)
        self.V = [(float(x), float(y)) for x, y in obj.vertices]
        self.N = len(self.V)
        self._edge_len = [obj.edge_length(i) for i in range(self.N)]
        self._bounds = [tuple(map(float, roll_bounds(obj, i))) for i in range(self.N)]
        self._flush = [float(flush_angle(obj, i)) for i in range(self.N)]
        win = self.opts["penetration_window"]
        self.arm_surfaces = [_Surf(s, win) for s in arm.surfaces]
        self.world = [_Surf(s, win) for s in world_surfaces]
        self._eps_F = 1e-9 * self.m * GRAVITY
        self.t = float(t0)
        self._arm = (float(theta0), float(dtheta0), 0.0)
        self.events: list = []
        self.load_torque = 0.0
        self._c: Optional[_Contact] = None
        self._flight = None  # (t_start, x0, y0, vx0, vy0, phi0, w0)
        self._landed = None  # (x, y, phi)
        self._turns = 0.0  # phi = theta + beta + psi + turns in contact (keeps phi continuous)
        self._mask = set()  # (arm surface, vertex) pairs not checked in flight (see _guards)
        if isinstance(contact, FreeState):
            self._flight = (self.t, float(contact.x), float(contact.y), float(contact.dx),
                            float(contact.dy), float(contact.phi), float(contact.dphi))
            self.mode, self.surface = "flight", None
        elif isinstance(contact, Contact):
            self._init_contact(contact, ds0, dpsi0)
        else:
            raise ValueError(f"contact must be a model.Contact or a simulator.FreeState, "
                             f"got {type(contact).__name__}")

    @classmethod
    def in_flight(cls, arm, obj, mu_true, x, v, phi, omega, theta0, dtheta0, **kw):
        """A simulator whose object starts in flight at W position x (2,), velocity v (2,),
        angle phi and rate omega."""
        return cls(arm, obj, mu_true, FreeState(x[0], x[1], phi, v[0], v[1], omega),
                   theta0, dtheta0, **kw)

    def _init_contact(self, contact, ds0, dpsi0):
        try:
            surf = next(s for s in self.arm_surfaces if s.name == contact.surface)
        except StopIteration:
            raise ValueError(f"contact.surface: arm {self.arm.name!r} has no surface "
                             f"{contact.surface!r}; known: "
                             f"{', '.join(s.name for s in self.arm_surfaces)}") from None
        s = _finite("contact.s", contact.s, "arc length along the surface, m")
        if contact.kind == "line":
            e = _index("contact.edge", contact.edge, self.N, "edge")
            if not 0 <= e < self.N:
                raise ValueError(f"contact.edge {e} out of range for object "
                                 f"{self.obj.name!r} with {self.N} edges")
            if contact.vertex is not None or contact.psi is not None:
                raise ValueError(f"contact: a line contact (edge {e}) lies flush; it takes no "
                                 f"vertex ({contact.vertex!r}) or psi ({contact.psi!r}) (give "
                                 f"vertex and psi, without edge, for a point contact)")
            if dpsi0 != 0.0:
                raise ValueError(f"dpsi0 ({dpsi0!r} rad/s) must be 0 for a line contact (edge "
                                 f"{e} lies flush and cannot turn on the surface); start from "
                                 f"a point contact (vertex, psi) to roll")
            if s + self._edge_len[e] <= 0 or s >= surf.length:
                raise ValueError(f"contact.s {s} puts edge {e} off surface {surf.name!r} "
                                 f"(length {surf.length:.3f} m)")
            self._c = _Contact(surf, e, s, self._flush[e], ds=ds0, edge=e,
                               dir=math.copysign(1.0, ds0) if ds0 else 0.0)
            self.mode = "slip" if abs(ds0) > _EPS_V else "grasp"
        else:
            v = _index("contact.vertex", contact.vertex, self.N, "vertex")
            if not 0 <= v < self.N:
                raise ValueError(f"contact.vertex {v} out of range for object "
                                 f"{self.obj.name!r} with {self.N} vertices")
            if contact.psi is None:
                raise TypeError(f"contact.psi must be a real number (rad): a point contact "
                                f"(vertex {v}) needs the object's angle psi to the surface, "
                                f"got None")
            psi_given = _finite("contact.psi", contact.psi, "angle to the surface, rad")
            if s < 0.0 or s > surf.length + _POINT_S_TOL:
                raise ValueError(f"contact.s {s} puts vertex {v} off surface {surf.name!r} "
                                 f"(s from 0 to {surf.length:.6g} m)")
            lo, hi = self._bounds[v]
            psi = self._wrap_psi(psi_given, v)
            if psi is None:
                raise ValueError(f"contact.psi {contact.psi} is outside the roll bounds "
                                 f"[{lo:.4f}, {hi:.4f}] rad of vertex {v}: another vertex "
                                 f"would be inside surface {surf.name!r}")
            self._c = _Contact(surf, v, s, psi, ds=ds0, dpsi=dpsi0,
                               dir=math.copysign(1.0, ds0) if ds0 else 0.0)
            self.mode = "roll-slip" if abs(ds0) > _EPS_V else "roll"
        self.surface = surf.name

    # ------------------------------------------------------------------ geometry and dynamics
    def _wrap_psi(self, psi, v, tol=1e-9):
        """psi moved by whole turns into vertex v's roll bounds, or None if it is outside."""
        lo, hi = self._bounds[v]
        p = lo + ((psi - lo + tol) % (2 * math.pi)) - tol
        return p if p <= hi + tol else None

    def _geom(self, c: _Contact):
        """r (CM to contact) and c_L (CM), link axes."""
        S = c.surf
        vx, vy = self.V[c.vertex]
        rx, ry = _rot(S.beta + c.psi, vx, vy)
        return rx, ry, S.ox + c.s * S.tx - rx, S.oy + c.s * S.ty - ry

    def _dyn(self, kind, c: _Contact, th, dth, ddth, s, ds, psi, dpsi, sigma=0.0) -> _Dyn:
        """Accelerations and contact force of ``kind`` (module docstring, "Contact
        coordinates")."""
        S = c.surf
        vx, vy = self.V[c.vertex]
        rx, ry = _rot(S.beta + psi, vx, vy)
        cx, cy = S.ox + s * S.tx - rx, S.oy + s * S.ty - ry
        gx, gy = -GRAVITY * math.sin(th), -GRAVITY * math.cos(th)
        w2 = dpsi * dpsi + 2.0 * dth * dpsi
        cor = 2.0 * dth * ds
        dth2 = dth * dth
        kx = w2 * rx + cor * S.nx - ddth * cy - dth2 * cx - gx
        ky = w2 * ry + cor * S.ny + ddth * cx - dth2 * cy - gy
        kt, kn = kx * S.tx + ky * S.ty, kx * S.nx + ky * S.ny
        rt, rn = rx * S.tx + ry * S.ty, rx * S.nx + ry * S.ny
        m, I = self.m, self.I  # noqa: E741
        if kind == "grasp":
            return _Dyn(0.0, 0.0, m * kt, m * kn, I * ddth, rt, rn)
        if kind == "slip":
            Fn = m * kn
            return _Dyn(sigma * kn - kt, 0.0, sigma * Fn, Fn, I * ddth, rt, rn)
        if kind == "roll":
            ddpsi = (m * (rt * kn - rn * kt) - I * ddth) / (I + m * (rt * rt + rn * rn))
            Ft, Fn = m * (kt + rn * ddpsi), m * (kn - rt * ddpsi)
            return _Dyn(0.0, ddpsi, Ft, Fn, rt * Fn - rn * Ft, rt, rn)
        # roll-slip
        lever = rt - sigma * rn
        den = I + m * rt * lever
        if den <= 1e-12 * I:  # Painlevé: sliding has no solution; report a pulling force
            return _Dyn(0.0, 0.0, 0.0, -1.0, 0.0, rt, rn)
        ddpsi = (m * kn * lever - I * ddth) / den
        Fn = m * (kn - rt * ddpsi)
        return _Dyn(sigma * Fn / m - rn * ddpsi - kt, ddpsi, sigma * Fn, Fn, lever * Fn, rt, rn)

    def _endpoints(self, c: _Contact, d: _Dyn, s=None):
        """Normal forces (N) at the two ends of the flush edge's part on the surface
        (contact.line_contact_forces), and whether each end is an object vertex."""
        s = c.s if s is None else s
        L = self._edge_len[c.edge]
        lo, hi = max(s, 0.0), min(s + L, c.surf.length)
        length = hi - lo
        if length <= 0:
            return -1.0, -1.0, True, True
        q1t = d.rt + (lo - s)  # first end relative to the CM, S axes (q1n = rn)
        f2n = (d.M - (q1t * d.Fn - d.rn * d.Ft)) / length
        return d.Fn - f2n, f2n, lo == s, hi == s + L

    def _sigma(self, direction):
        return -self.mu * direction

    # ------------------------------------------------------------------ world state
    def _world_of_contact(self, c: _Contact, th, dth):
        rx, ry, cx, cy = self._geom(c)
        S = c.surf
        vrx = c.ds * S.tx + c.dpsi * ry  # ds t - dpsi perp(r)
        vry = c.ds * S.ty - c.dpsi * rx
        vLx, vLy = vrx - dth * cy, vry + dth * cx
        x, y = _rot(th, cx, cy)
        vx, vy = _rot(th, vLx, vLy)
        return x, y, th + S.beta + c.psi + self._turns, vx, vy, dth + c.dpsi

    def _world(self, th=None, dth=None):
        """(x, y, phi, dx, dy, dphi) in W at the current time."""
        if th is None:
            th, dth, _ = self._arm
        if self.mode == "flight":
            return self._flight_at(self.t)
        if self.mode == "landed":
            x, y, phi = self._landed
            return x, y, phi, 0.0, 0.0, 0.0
        return self._world_of_contact(self._c, th, dth)

    def _flight_at(self, t):
        t0, x0, y0, vx0, vy0, phi0, w0 = self._flight
        tau = t - t0
        return (x0 + vx0 * tau, y0 + vy0 * tau - 0.5 * GRAVITY * tau * tau, phi0 + w0 * tau,
                vx0, vy0 - GRAVITY * tau, w0)

    def _vertices_W(self, x, y, phi):
        c, s = math.cos(phi), math.sin(phi)
        return [(x + c * vx - s * vy, y + s * vx + c * vy) for vx, vy in self.V]

    def state(self) -> dict:
        """The object's state now: world pose and twist, mode, surface and contact details
        (``edge``/``vertex``, ``s``, ``psi``, ``ds``, ``dpsi``; None when not in contact), the
        arm state and the time."""
        x, y, phi, dx, dy, dphi = self._world()
        th, dth, ddth = self._arm
        out = {"t": self.t, "x": x, "y": y, "phi": phi, "dx": dx, "dy": dy, "dphi": dphi,
               "mode": self.mode, "surface": self.surface, "theta": th, "dtheta": dth,
               "edge": None, "vertex": None, "s": None, "psi": None, "ds": None,
               "dpsi": None}
        if self.mode in CONTACT_MODES:
            c = self._c
            out.update(vertex=c.vertex, s=c.s, psi=c.psi, ds=c.ds, dpsi=c.dpsi, edge=c.edge)
            if c.edge is not None:
                out["vertex"] = None
        return out

    def contact(self) -> Optional[Contact]:
        """The current contact as a :class:`~dynmanip_core.model.Contact` (None in flight or
        when landed)."""
        if self.mode not in CONTACT_MODES:
            return None
        c = self._c
        if c.edge is not None:
            return Contact(c.surf.name, c.s, edge=c.edge)
        return Contact(c.surf.name, c.s, vertex=c.vertex, psi=c.psi)

    # ------------------------------------------------------------------ mode switching
    def _event(self, to_mode, why, surface=None):
        ev = Event(self.t, self.mode, to_mode, why, surface)
        self.events.append(ev)
        self._step_events.append(ev)
        if len(self._step_events) > self.opts["max_events_per_step"]:
            raise RuntimeError(
                f"object simulator chattering: more than {self.opts['max_events_per_step']} "
                f"mode changes in one step at t={self.t:.6f} s; last: {ev}")
        return ev

    def _set_contact(self, mode, c: _Contact, why):
        """Switch to contact ``c`` in ``mode``, keeping the world angle continuous."""
        th, dth, _ = self._arm
        phi_now = self._world()[2]
        self._event(mode, why, c.surf.name)
        self.mode, self.surface, self._c = mode, c.surf.name, c
        self._flight = self._landed = None
        self._mask = set()
        self._turns = phi_now - (th + c.surf.beta + c.psi)
        self._turns = 2 * math.pi * round(self._turns / (2 * math.pi))

    def _set_flight(self, why):
        x, y, phi, dx, dy, dphi = self._world()
        self._event("flight", why)
        self.mode, self.surface, self._c = "flight", None, None
        self._flight = (self.t, x, y, dx, dy, phi, dphi)

    def _set_landed(self, surf, why):
        x, y, phi = self._world()[:3]
        # the stop is located just past the touch (event_tol): put the lowest vertex on it
        depth = min([0.0] + [h for s, h in (surf.coords(px, py)
                                            for px, py in self._vertices_W(x, y, phi))
                             if 0.0 <= s <= surf.length])
        x, y = x - depth * surf.nx, y - depth * surf.ny
        self._event("landed", why, surf.name)
        self.mode, self.surface, self._c, self._flight = "landed", surf.name, None, None
        self._landed = (x, y, phi)

    # A candidate is (mode, _Contact); _consistent says whether its forces are admissible.
    def _consistent(self, mode, c: _Contact):
        th, dth, ddth = self._arm
        eF = self._eps_F
        if mode == "grasp":
            d = self._dyn("grasp", c, th, dth, ddth, c.s, 0.0, c.psi, 0.0)
            f1, f2, _, _ = self._endpoints(c, d)
            return (f1 >= -eF and f2 >= -eF and self.mu * d.Fn - d.Ft >= -eF
                    and self.mu * d.Fn + d.Ft >= -eF), d
        if mode == "slip":
            d = self._dyn("slip", c, th, dth, ddth, c.s, c.ds, c.psi, 0.0, self._sigma(c.dir))
            f1, f2, _, _ = self._endpoints(c, d)
            ok = f1 >= -eF and f2 >= -eF
            if abs(c.ds) <= _EPS_V:
                ok = ok and d.dds * c.dir > _EPS_A
            return ok, d
        kind = mode
        sigma = self._sigma(c.dir) if mode == "roll-slip" else 0.0
        d = self._dyn(kind, c, th, dth, ddth, c.s, c.ds, c.psi, c.dpsi, sigma)
        ok = d.Fn >= -eF
        if mode == "roll":
            ok = ok and self.mu * d.Fn - d.Ft >= -eF and self.mu * d.Fn + d.Ft >= -eF
        else:
            if abs(c.ds) <= _EPS_V:
                ok = ok and d.dds * c.dir > _EPS_A
            ok = ok and 0.0 <= c.s <= c.surf.length
        lo, hi = self._bounds[c.vertex]
        if c.psi <= lo + _EPS_PSI:
            ok = ok and (c.dpsi > _EPS_V or (c.dpsi >= -_EPS_V and d.ddpsi >= -_EPS_A))
        if c.psi >= hi - _EPS_PSI:
            ok = ok and (c.dpsi < -_EPS_V or (c.dpsi <= _EPS_V and d.ddpsi <= _EPS_A))
        return ok, d

    def _free_separates(self, points):
        """True if, with no contact force, no touching point (surface, vertex) accelerates
        into its surface (flight is consistent)."""
        th, dth, ddth = self._arm
        x, y, phi, dx, dy, w = self._world()
        for S, k in points:
            un, an = self._relative_normal(S, k, th, dth, ddth, x, y, phi, dx, dy, w)
            if un < -_EPS_V or (un <= _EPS_V and an < -_EPS_A):
                return False
        return True

    def _relative_normal(self, S, k, th, dth, ddth, x, y, phi, dx, dy, w):
        """Normal velocity and free-flight normal acceleration of vertex k relative to arm
        surface S (rotating-frame kinematics)."""
        vx, vy = self.V[k]
        rWx, rWy = _rot(phi, vx, vy)
        pWx, pWy = x + rWx, y + rWy
        # object point: velocity v + w perp(r), acceleration g - w^2 r
        ux, uy = dx - w * rWy, dy + w * rWx
        ax, ay = -w * w * rWx, -GRAVITY - w * w * rWy
        # arm material point: dth perp(p), ddth perp(p) - dth^2 p
        urx, ury = ux + dth * pWy, uy - dth * pWx
        arx = ax - (-ddth * pWy - dth * dth * pWx)
        ary = ay - (ddth * pWx - dth * dth * pWy)
        # relative acceleration in the rotating frame: subtract Coriolis 2 dth perp(u_rel)
        arx, ary = arx + 2 * dth * ury, ary - 2 * dth * urx
        nWx, nWy = _rot(th, S.nx, S.ny)
        return urx * nWx + ury * nWy, arx * nWx + ary * nWy

    def _sliding_dirs(self, d: _Dyn):
        """Sliding directions to try after sticking failed: first the way the sticking force
        could not hold the object (it slides opposite to the required F_t), then the other."""
        first = -1.0 if d.Ft > 0 else 1.0
        return (first, -first)

    def _line_candidates(self, c: _Contact):
        """Contact modes an edge flush on a surface can take, most constrained first."""
        e = c.edge
        out = []
        if abs(c.ds) <= _EPS_V and abs(c.dpsi) <= _EPS_V:
            held = _Contact(c.surf, e, c.s, c.psi, edge=e)
            out.append(("grasp", held))
            d = self._consistent("grasp", held)[1]
            out += [("slip", _Contact(c.surf, e, c.s, c.psi, edge=e, dir=k))
                    for k in self._sliding_dirs(d)]
        elif abs(c.dpsi) <= _EPS_V:
            out.append(("slip", _Contact(c.surf, e, c.s, c.psi, ds=c.ds, edge=e,
                                         dir=math.copysign(1.0, c.ds))))
        e1 = (e + 1) % self.N
        pivots = [(e, c.s, self._bounds[e][0]), (e1, c.s + self._edge_len[e], self._bounds[e1][1])]
        for v, s, psi in pivots:
            if 0.0 <= s <= c.surf.length:  # an end over the end of the surface is no pivot
                out += self._point_candidates(_Contact(c.surf, v, s, psi, ds=c.ds, dpsi=c.dpsi))
        return out

    def _point_candidates(self, c: _Contact):
        """Contact modes of one touching vertex: roll, then roll-slip either way."""
        if abs(c.ds) > _EPS_V:
            return [("roll-slip", _Contact(c.surf, c.vertex, c.s, c.psi, ds=c.ds, dpsi=c.dpsi,
                                           dir=math.copysign(1.0, c.ds)))]
        rolled = _Contact(c.surf, c.vertex, c.s, c.psi, dpsi=c.dpsi)
        d = self._consistent("roll", rolled)[1]
        return [("roll", rolled)] + [
            ("roll-slip", _Contact(c.surf, c.vertex, c.s, c.psi, dpsi=c.dpsi, dir=k))
            for k in self._sliding_dirs(d)]

    def _at_line(self, c: _Contact):
        """The same contact as a flush edge if the object is at a roll bound, else None."""
        if c.edge is not None:
            return c
        lo, hi = self._bounds[c.vertex]
        if abs(c.psi - lo) <= _EPS_PSI:
            return _Contact(c.surf, c.vertex, c.s, lo, c.ds, c.dpsi, edge=c.vertex)
        if abs(c.psi - hi) <= _EPS_PSI:
            e = (c.vertex - 1) % self.N
            return _Contact(c.surf, e, c.s - self._edge_len[e], self._flush[e], c.ds, c.dpsi,
                            edge=e)
        return None

    def _touch_points(self, c: _Contact):
        """(surface, vertex) pairs touching in a contact state (for the flight test)."""
        if c.edge is not None:
            e1 = (c.edge + 1) % self.N
            return [(c.surf, c.edge), (c.surf, e1)]
        return [(c.surf, c.vertex)]

    def _why_leave(self, mode, c, d):
        """Say which force condition of the current mode failed."""
        mu = self.mu
        if mode == "grasp":
            f1, f2, _, _ = self._endpoints(c, d)
            e1 = (c.edge + 1) % self.N
            if d.Fn < 0 or (f1 < 0 and f2 < 0):
                return (f"normal force crossed zero (F_n = {d.Fn:.3g} N) at both ends of edge "
                        f"{c.edge}")
            if f1 < 0:
                return f"normal force at vertex {c.edge} crossed zero ({f1:.3g} N)"
            if f2 < 0:
                return f"normal force at vertex {e1} crossed zero ({f2:.3g} N)"
            return (f"required tangential force {d.Ft:.4g} N exceeds mu_true * F_n = "
                    f"{mu * d.Fn:.4g} N")
        if mode == "slip":
            f1, f2, _, _ = self._endpoints(c, d)
            if abs(c.ds) <= _EPS_V and d.dds * c.dir <= _EPS_A:
                return "slip stopped (ds crossed zero) and static friction holds"
            return (f"endpoint normal forces {f1:.3g} N, {f2:.3g} N of sliding edge {c.edge}: "
                    f"one crossed zero")
        lo, hi = self._bounds[c.vertex]
        if d.Fn < 0:
            return f"normal force at vertex {c.vertex} crossed zero ({d.Fn:.3g} N)"
        if mode == "roll" and abs(d.Ft) > mu * d.Fn:
            return (f"tangential force {d.Ft:.4g} N at vertex {c.vertex} exceeds mu_true * "
                    f"F_n = {mu * d.Fn:.4g} N")
        if mode == "roll-slip" and abs(c.ds) <= _EPS_V:
            return f"vertex {c.vertex} stopped sliding (ds crossed zero) and static friction holds"
        if c.psi <= lo + _EPS_PSI or c.psi >= hi - _EPS_PSI:
            return f"at roll bound of vertex {c.vertex}, turning onto the adjacent edge"
        return "contact no longer consistent"

    def _resolve(self):
        """Make the current mode consistent with the forces at this instant (see the module
        docstring, "Choosing the next mode")."""
        mode = self.mode
        if mode == "landed":
            return
        if mode == "flight":
            self._resolve_flight()
            return
        c = self._c
        ok, d = self._consistent(mode, c)
        if ok:
            return
        why = self._why_leave(mode, c, d)
        line = self._at_line(c)
        pts = self._touch_points(line if line is not None else c)
        if d.Fn <= self._eps_F and self._free_separates(pts):
            # the contact would have to pull: release (for a vanishing moment of inertia a
            # roll with F_n -> 0+ is also a solution; the release is the physical one)
            self._set_flight(why + ": released")
            self._mask = {(S.name, k) for S, k in pts}  # it leaves from here: not an impact
            return
        cands = self._line_candidates(line) if line is not None else []
        if line is None or mode in ("roll", "roll-slip"):
            cands += self._point_candidates(c)
        for cand_mode, cand in cands:
            if cand_mode == mode and _same_contact(cand, c):
                continue
            if self._consistent(cand_mode, cand)[0]:
                self._enter(cand_mode, cand, why)
                return
        if line is not None and mode in ("grasp", "slip"):
            L = self._edge_len[line.edge]
            if line.s < 0.0 or line.s + L > line.surf.length:
                # the pivot would be the end of the surface, not a vertex of the object
                self._set_flight(why + f": tips over the end of surface {line.surf.name} "
                                       f"(a pivot at the surface's end is not modelled; "
                                       f"released)")
                self._mask = {(line.surf.name, v) for _, v in pts}
                return
        if self._free_separates(pts):
            self._set_flight(why + ": released")
            # the contact it left is where it is: do not read the first millimetre of
            # separation (zero relative velocity, zero gap) as a new impact
            self._mask = {(S.name, k) for S, k in pts}
            return
        self._set_flight(why + "; no consistent contact mode (Painlevé-type), released")
        self._mask = {(S.name, k) for S, k in pts}  # do not fall straight back into it

    def _enter(self, mode, cand, why):
        if mode == "roll" or mode == "roll-slip":
            how = "rolls" if mode == "roll" else "rolls and slides"
            why += f": {how} about vertex {cand.vertex}"
        elif mode == "slip":
            why += f": slides toward {'+' if cand.dir > 0 else '-'}s"
        elif mode == "grasp":
            why += ": held in a dynamic grasp"
        self._set_contact(mode, cand, why)

    def _resolve_flight(self):
        """In flight, a vertex that touches a surface and accelerates into it makes contact."""
        th, dth, ddth = self._arm
        x, y, phi, dx, dy, w = self._world()
        P = self._vertices_W(x, y, phi)
        cos_t, sin_t = math.cos(th), math.sin(th)
        for S in self.arm_surfaces:
            touching = []
            for k, (px, py) in enumerate(P):
                pLx, pLy = cos_t * px + sin_t * py, -sin_t * px + cos_t * py
                s, h = S.coords(pLx, pLy)
                if abs(h) <= _TOUCH and 0.0 <= s <= S.length and (S.name, k) not in self._mask:
                    un, an = self._relative_normal(S, k, th, dth, ddth, x, y, phi, dx, dy, w)
                    if un < -_EPS_V:
                        self._impact(S, k, why=f"vertex {k} hit surface {S.name}")
                        return
                    if un <= _EPS_V and an < -_EPS_A:
                        touching.append(k)
            if touching:
                self._impact(S, touching[0], why=f"vertex {touching[0]} pressed into surface "
                                                 f"{S.name}")
                return

    # ------------------------------------------------------------------ impacts
    def _relative_contact(self, S, k):
        """Contact state of vertex k of the flying (or free) object on arm surface S."""
        th, dth, _ = self._arm
        x, y, phi, dx, dy, w = self._world()
        cLx, cLy = _rot(-th, x, y)
        vLx, vLy = _rot(-th, dx, dy)
        urx, ury = vLx + dth * cLy, vLy - dth * cLx  # CM velocity relative to the link
        vx, vy = self.V[k]
        rx, ry = _rot(phi - th, vx, vy)
        s, _ = S.coords(cLx + rx, cLy + ry)
        psi = self._wrap_psi(phi - th - S.beta, k, tol=1e-3)
        if psi is None:  # numerically outside the bounds: take the nearer bound
            lo, hi = self._bounds[k]
            p = lo + ((phi - th - S.beta - lo) % (2 * math.pi))
            psi = hi if p - hi < (2 * math.pi - p + lo) else lo
        else:
            psi = min(max(psi, self._bounds[k][0]), self._bounds[k][1])
        # CM velocity (S axes) and relative angular velocity
        u_t, u_n = urx * S.tx + ury * S.ty, urx * S.nx + ury * S.ny
        return s, psi, u_t, u_n, w - dth

    def _impact(self, S, k, why):
        """Plastic impact of vertex k (or its adjacent edge, if nearly flush) on surface S."""
        s, psi, u_t, u_n, w_r = self._relative_contact(S, k)
        lo, hi = self._bounds[k]
        tol = self.opts["parallel_tol"]
        if psi - lo <= tol:
            line = _Contact(S, k, s, lo, edge=k)
            self._line_impact(line, u_t, u_n, w_r, why + f" with edge {k} flush")
            return
        if hi - psi <= tol:
            e = (k - 1) % self.N
            line = _Contact(S, e, s - self._edge_len[e], self._flush[e], edge=e)
            self._line_impact(line, u_t, u_n, w_r, why + f" with edge {e} flush")
            return
        self._point_impact(_Contact(S, k, s, psi), u_t, u_n, w_r, why)

    def _point_impulse(self, c: _Contact, u_t, u_n, w_r):
        """Plastic point impact at c's vertex, given the CM relative velocity (u_t, u_n) (S
        axes) and the relative angular velocity w_r before it.  Returns (mode, contact after,
        normal impulse) or None if the vertex is not approaching."""
        m, I, mu = self.m, self.I, self.mu
        rx, ry, _, _ = self._geom(c)
        S = c.surf
        rt, rn = rx * S.tx + ry * S.ty, rx * S.nx + ry * S.ny
        # contact point relative velocity u = u_cm + w_r perp(r); K = 1/m + perp(r) perp(r)^T/I
        ct, cn = u_t - w_r * rn, u_n + w_r * rt
        K = np.array([[1 / m + rn * rn / I, -rn * rt / I], [-rn * rt / I, 1 / m + rt * rt / I]])
        Pt, Pn = (-np.linalg.solve(K, [ct, cn])).tolist()
        if Pn <= 0 or cn >= 0:  # touching without approaching: contact, no impulse
            mode = "roll" if abs(ct) <= _EPS_V else "roll-slip"
            slide_v = ct if mode == "roll-slip" else 0.0
            return mode, _Contact(S, c.vertex, c.s, c.psi, ds=slide_v, dpsi=w_r,
                                  dir=math.copysign(1.0, slide_v) if slide_v else 0.0), 0.0
        slide_v = 0.0
        if abs(Pt) > mu * Pn:  # outside the cone: impulse on its boundary
            sig = mu * math.copysign(1.0, Pt)
            Kd = K @ np.array([sig, 1.0])
            if Kd[1] > 1e-12:
                lam = -cn / Kd[1]
                Pt, Pn = sig * lam, lam
                slide_v = ct + float((K @ np.array([Pt, Pn]))[0])
                if slide_v * sig > 0:  # the slide would reverse: it sticks instead
                    slide_v = 0.0
        w_new = w_r + (rt * Pn - rn * Pt) / I
        mode = "roll-slip" if abs(slide_v) > _EPS_V else "roll"
        if mode == "roll":
            slide_v = 0.0
        c2 = _Contact(S, c.vertex, c.s, c.psi, ds=slide_v, dpsi=w_new,
                      dir=math.copysign(1.0, slide_v) if slide_v else 0.0)
        return mode, c2, Pn

    def _point_impact(self, c: _Contact, u_t, u_n, w_r, why):
        """Apply :meth:`_point_impulse` and continue in the mode the forces say."""
        got = self._point_impulse(c, u_t, u_n, w_r)
        if got is None:  # not approaching after all: no impact
            return
        mode, c2, Pn = got
        self._set_contact(mode, c2, why + f" (plastic impact, normal impulse {Pn:.3g} N s, "
                                          f"{'sliding' if mode == 'roll-slip' else 'sticking'})")
        self._resolve()

    def _line_impact(self, c: _Contact, u_t, u_n, w_r, why):
        """Plastic impact of the flush edge c.edge; pre-impact CM relative velocity (u_t, u_n)
        (S axes) and relative angular velocity w_r."""
        m, I, mu = self.m, self.I, self.mu
        S = c.surf
        rx, ry, _, _ = self._geom(c)
        rt, rn = rx * S.tx + ry * S.ty, rx * S.nx + ry * S.ny  # CM to vertex `edge`
        e, L = c.edge, self._edge_len[c.edge]
        lo, hi = max(c.s, 0.0), min(c.s + L, S.length)
        length = max(hi - lo, 1e-12)
        q1t = rt + (lo - c.s)
        q2t = q1t + length

        def split(Pt, Pn, H):  # endpoint normal impulses (contact.line_contact_forces)
            p2 = (H - (q1t * Pn - rn * Pt)) / length
            return Pn - p2, p2

        # 1. stop all relative motion: grasp
        Pt, Pn, H = -m * u_t, -m * u_n, -I * w_r
        p1, p2 = split(Pt, Pn, H)
        if p1 >= 0 and p2 >= 0 and abs(Pt) <= mu * Pn:
            self._set_contact("grasp", _Contact(S, e, c.s, c.psi, edge=e),
                              why + f" (plastic impact, normal impulse {Pn:.3g} N s, sticking)")
            self._resolve()
            return
        # 2. sliding line impact, F_t = sigma F_n on the cone boundary
        if p1 >= 0 and p2 >= 0:
            sig = mu * math.copysign(1.0, Pt)
            Pt = sig * Pn
            p1, p2 = split(Pt, Pn, H)
            if p1 >= 0 and p2 >= 0:
                v = u_t + Pt / m
                if v * sig > 0:
                    v = 0.0
                mode = "slip" if abs(v) > _EPS_V else "grasp"
                self._set_contact(mode, _Contact(S, e, c.s, c.psi, ds=v if mode == "slip"
                                                 else 0.0, edge=e,
                                                 dir=math.copysign(1.0, v) if v else 0.0),
                                  why + f" (plastic impact, normal impulse {Pn:.3g} N s, "
                                        f"sliding)")
                self._resolve()
                return
        # 3. the impulse at one end alone, the end approaching faster (Housner's rocking
        # block: the old pivot lifts and the object turns about the landing vertex)
        e1 = (e + 1) % self.N
        ends = []  # (normal velocity, contact) of the ends that are object vertices
        if lo == c.s:
            ends.append((u_n + w_r * q1t, _Contact(S, e, c.s, self._bounds[e][0])))
        if hi == c.s + L:
            ends.append((u_n + w_r * q2t, _Contact(S, e1, c.s + L, self._bounds[e1][1])))
        v_corner = min(u_n + w_r * q1t, u_n + w_r * q2t)
        if not ends or (v_corner < -_EPS_V and min(v for v, _ in ends) > v_corner + _EPS_V):
            # the end that lands is the end of the surface, not a vertex of the object
            self._set_flight(why + f": edge {e} meets the end of surface {S.name} (contact "
                                   f"with the surface's end is not modelled; released)")
            self._mask = {(S.name, e), (S.name, e1)}
            return
        pc = min(ends, key=lambda item: item[0])[1]
        got = self._point_impulse(pc, u_t, u_n, w_r)
        if got is None:
            return
        mode, c2, Pn = got
        if abs(c2.dpsi) * L < self.opts["rest_speed"]:
            # a rock that has (almost) died out settles flat (no endless rocking): the edge
            # lies flush, sliding on at the contact's tangential speed, and the forces decide
            v = c2.ds
            settled = _Contact(S, e, c.s, c.psi, ds=v, edge=e,
                               dir=math.copysign(1.0, v) if abs(v) > _EPS_V else 0.0)
            flat = "slip" if abs(v) > _EPS_V else "grasp"
            if abs(v) <= _EPS_V:
                settled.ds = 0.0
            self._set_contact(flat, settled,
                              why + f" (plastic impact; the residual rocking, "
                                    f"{abs(c2.dpsi) * L:.2g} m/s, is below rest_speed: lies flat)")
            self._resolve()
            return
        self._set_contact(mode, c2, why + f" (plastic impact at vertex {c2.vertex}, normal "
                                          f"impulse {Pn:.3g} N s; the other end lifts, "
                                          f"{'sliding' if mode == 'roll-slip' else 'sticking'})")
        self._resolve()

    # ------------------------------------------------------------------ guards
    def _guards(self, mode, c, y, arm_state, flight_t=None, h_start=None):
        """Guard values (>= 0 while the mode holds) with their labels, at a trial state."""
        th, dth, ddth = arm_state
        out = []
        if mode in CONTACT_MODES:
            s, ds, psi, dpsi = y
            tmp = _Contact(c.surf, c.vertex, s, psi, ds, dpsi, c.edge, c.dir)
            sigma = self._sigma(c.dir)
            eF = self._eps_F
            d = self._dyn(mode, c, th, dth, ddth, s, ds, psi, dpsi, sigma)
            if mode == "grasp":
                f1, f2, _, _ = self._endpoints(tmp, d)
                out += [(f1 + eF, "force"), (f2 + eF, "force"),
                        (self.mu * d.Fn - d.Ft + eF, "force"),
                        (self.mu * d.Fn + d.Ft + eF, "force")]
            elif mode == "slip":
                f1, f2, _, _ = self._endpoints(tmp, d, s)
                L = self._edge_len[c.edge]
                out += [(f1 + eF, "force"), (f2 + eF, "force"), (ds * c.dir + _EPS_V, "stop"),
                        (s + L, "off_end"), (c.surf.length - s, "off_end")]
            else:
                lo, hi = self._bounds[c.vertex]
                out += [(d.Fn + eF, "force"), (psi - lo + _EPS_PSI, "bound"),
                        (hi - psi + _EPS_PSI, "bound")]
                if mode == "roll":
                    out += [(self.mu * d.Fn - d.Ft + eF, "force"),
                            (self.mu * d.Fn + d.Ft + eF, "force")]
                else:
                    out += [(ds * c.dir + _EPS_V, "stop"), (s, "off_end"),
                            (c.surf.length - s, "off_end")]
            if self.world:
                x, y_, phi = self._world_of_contact(tmp, th, dth)[:3]
                out += self._world_guards(x, y_, phi, h_start)
        elif mode == "flight":
            x, y_, phi = self._flight_at(flight_t)[:3]
            P = self._vertices_W(x, y_, phi)
            cos_t, sin_t = math.cos(th), math.sin(th)
            i = 0
            for S in self.arm_surfaces:
                for k, (px, py) in enumerate(P):
                    s, h = S.coords(cos_t * px + sin_t * py, -sin_t * px + cos_t * py)
                    if ((h_start is None or h_start[i] > -S.window) and 0.0 <= s <= S.length
                            and (S.name, k) not in self._mask):
                        out.append((h + _EPS_H, ("arm", S, k)))
                    else:
                        out.append((math.inf, ("arm", S, k)))
                    i += 1
            out += self._world_guards(x, y_, phi, None if h_start is None else h_start[i:])
        return out

    def _world_guards(self, x, y, phi, h_start):
        out = []
        if not self.world:
            return out
        P = self._vertices_W(x, y, phi)
        j = 0
        for S in self.world:
            for k, (px, py) in enumerate(P):
                s, h = S.coords(px, py)
                if (h_start is None or h_start[j] > -S.window) and 0.0 <= s <= S.length:
                    out.append((h + _EPS_H, ("world", S, k)))
                else:
                    out.append((math.inf, ("world", S, k)))
                j += 1
        return out

    def _heights(self):
        """Vertex heights over the arm surfaces (flight) and world surfaces, in guard order."""
        th, dth, _ = self._arm
        x, y, phi = self._world()[:3]
        P = self._vertices_W(x, y, phi)
        out = []
        if self.mode == "flight":
            cos_t, sin_t = math.cos(th), math.sin(th)
            for S in self.arm_surfaces:
                for px, py in P:
                    out.append(S.coords(cos_t * px + sin_t * py, -sin_t * px + cos_t * py)[1])
        for S in self.world:
            for px, py in P:
                out.append(S.coords(px, py)[1])
        return out

    def _guards_vec(self, mode, c, arm0, tau, taus):
        """Guard values (n_guards, len(taus)) of the closed-form modes (grasp, flight) at the
        step times ``taus``, in the order of :meth:`_guards`, and the load torque there (None
        in flight).  The same formulas as the scalar code, on arrays."""
        th, dth, a = _arm_at(arm0, taus)
        ct, st = np.cos(th), np.sin(th)
        rows, torque = [], None
        win = self.opts["penetration_window"]
        if mode == "grasp":
            S = c.surf
            rx, ry, cx, cy = self._geom(c)
            gx, gy = -GRAVITY * st, -GRAVITY * ct
            kx = -a * cy - dth * dth * cx - gx
            ky = a * cx - dth * dth * cy - gy
            m, eF = self.m, self._eps_F
            Ft, Fn = m * (kx * S.tx + ky * S.ty), m * (kx * S.nx + ky * S.ny)
            M = self.I * a
            L = self._edge_len[c.edge]
            lo, hi = max(c.s, 0.0), min(c.s + L, S.length)
            rt, rn = rx * S.tx + ry * S.ty, rx * S.nx + ry * S.ny
            q1t = rt + (lo - c.s)
            f2 = (M - (q1t * Fn - rn * Ft)) / (hi - lo)
            rows += [Fn - f2 + eF, f2 + eF, self.mu * Fn - Ft + eF, self.mu * Fn + Ft + eF]
            # tau_obj = x_cm x F + I alpha with x_cm = R c_L, F = R F_L: c_L x F_L + I alpha
            FLx, FLy = Ft * S.tx + Fn * S.nx, Ft * S.ty + Fn * S.ny
            torque = cx * FLy - cy * FLx + M
            if self.world:
                phi_L = S.beta + c.psi
                P = [_rot(phi_L, vx, vy) for vx, vy in self.V]
                PW = [(ct * (cx + px) - st * (cy + py), st * (cx + px) + ct * (cy + py))
                      for px, py in P]
                rows += self._world_rows(PW, self._heights())
        else:
            t0, x0, y0, vx0, vy0, phi0, w0 = self._flight
            tf = self._t_step0 + taus - t0
            x = x0 + vx0 * tf
            y = y0 + vy0 * tf - 0.5 * GRAVITY * tf * tf
            phi = phi0 + w0 * tf
            cp, sp = np.cos(phi), np.sin(phi)
            PW = [(x + cp * vx - sp * vy, y + sp * vx + cp * vy) for vx, vy in self.V]
            h_now = self._heights()
            i = 0
            for S in self.arm_surfaces:
                for k, (px, py) in enumerate(PW):
                    pLx, pLy = ct * px + st * py, -st * px + ct * py
                    s, h = S.coords(pLx, pLy)
                    if (S.name, k) in self._mask:
                        rows.append(np.full(len(taus), np.inf))
                        if h_now[i] > win:  # clear of the surface again: check it from now on
                            self._mask.discard((S.name, k))
                        i += 1
                        continue
                    prev = np.concatenate([[h_now[i]], h[:-1]])
                    ok = (prev > -S.window) & (s >= 0.0) & (s <= S.length)
                    rows.append(np.where(ok, h + _EPS_H, np.inf))
                    i += 1
            rows += self._world_rows(PW, h_now[i:])
        return (np.array(rows) if rows else np.empty((0, len(taus)))), torque

    def _world_rows(self, PW, h_now):
        rows = []
        j = 0
        for S in self.world:
            for px, py in PW:
                s, h = S.coords(px, py)
                prev = np.concatenate([[h_now[j]], h[:-1]])
                ok = (prev > -S.window) & (s >= 0.0) & (s <= S.length)
                rows.append(np.where(ok, h + _EPS_H, np.inf))
                j += 1
        return rows

    # ------------------------------------------------------------------ integration
    def _rk4(self, mode, c, y, arm0, tau, h):
        """One RK4 step of (s, ds, psi, dpsi) from arm time tau to tau + h."""
        sigma = self._sigma(c.dir)

        def f(yy, a):
            d = self._dyn(mode, c, a[0], a[1], a[2], yy[0], yy[1], yy[2], yy[3], sigma)
            return (yy[1], d.dds, yy[3], d.ddpsi)

        a0, a1, a2 = _arm_at(arm0, tau), _arm_at(arm0, tau + 0.5 * h), _arm_at(arm0, tau + h)
        k1 = f(y, a0)
        k2 = f([y[i] + 0.5 * h * k1[i] for i in range(4)], a1)
        k3 = f([y[i] + 0.5 * h * k2[i] for i in range(4)], a1)
        k4 = f([y[i] + h * k3[i] for i in range(4)], a2)
        out = [y[i] + h / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(4)]
        if mode in ("grasp", "roll"):
            out[0], out[1] = y[0], 0.0  # pinned: exactly
        if mode in ("grasp", "slip"):
            out[2], out[3] = y[2], 0.0  # flush: exactly
        return out

    def _trial(self, mode, c, y0, arm0, tau, h, h_start):
        """State after h from (tau, y0) and its guard values."""
        arm1 = _arm_at(arm0, tau + h)
        if mode in CONTACT_MODES:
            y1 = y0 if mode == "grasp" else self._rk4(mode, c, y0, arm0, tau, h)
            return y1, self._guards(mode, c, y1, arm1, h_start=h_start)
        if mode == "flight":
            return None, self._guards(mode, None, None, arm1, flight_t=self._t_step0 + tau + h,
                                      h_start=h_start)
        return None, []

    def step(self, dt, theta, dtheta, ddtheta, jerk=0.0) -> list:
        """Advance the object by dt (s) while the arm moves from (theta, dtheta) with the
        acceleration ddtheta + jerk tau (constant by default) a time tau into the step.
        Returns the events of this step (also appended to :attr:`events`).  dt may span at
        most :data:`MAX_SUBSTEPS_PER_STEP` substeps of ``max_substep``."""
        if not (type(dt) is float and type(theta) is float and type(dtheta) is float
                and type(ddtheta) is float and type(jerk) is float):
            for name, v in (("dt", dt), ("theta", theta), ("dtheta", dtheta),
                            ("ddtheta", ddtheta), ("jerk", jerk)):
                if not is_real(v, arrays=True):
                    raise TypeError(f"step: {name} must be a real number, got {v!r} of type "
                                    f"{type(v).__name__}")
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        arm0 = (float(theta), float(dtheta), float(ddtheta), float(jerk))
        if not all(math.isfinite(v) for v in arm0):
            raise ValueError(f"arm state must be finite, got {arm0!r}")
        if dt > self.opts["max_substep"] * MAX_SUBSTEPS_PER_STEP:
            raise ValueError(f"step: dt {dt!r} s is more than {MAX_SUBSTEPS_PER_STEP:.0e} "
                             f"substeps of max_substep {self.opts['max_substep']!r} s: use "
                             f"shorter steps (or a longer max_substep)")
        self._step_events = []
        self._arm = arm0[:3]
        self._t_step0 = self.t
        self._resolve()  # the new acceleration may change the mode (e.g. a braking release)
        tau, torque, stalls = 0.0, 0.0, 0
        hmax, tol = self.opts["max_substep"], self.opts["event_tol"]
        while dt - tau > 1e-12:
            h = min(hmax, dt - tau)
            if self.mode == "landed":
                tau = dt
                break
            mode, c = self.mode, self._c
            if mode in ("grasp", "flight"):
                # closed-form modes: test every substep end of the rest of the step at once
                # and hand the first violated substep to the locating code below
                # at least one substep: a remainder dt - tau under hmax * 1e-9 (but above
                # the loop's 1e-12 s) would give none and never advance
                n = max(1, int(math.ceil((dt - tau) / hmax - 1e-9)))
                taus = np.minimum(tau + hmax * np.arange(1, n + 1), dt)
                G, tq = self._guards_vec(mode, c, arm0, tau, taus)
                bad_cols = np.nonzero((G < 0).any(axis=0))[0] if G.size else []
                j = int(bad_cols[0]) if len(bad_cols) else n
                if j > 0:
                    hs = np.diff(np.concatenate([[tau], taus[:j]]))
                    torque += float(tq[:j] @ hs) if tq is not None else 0.0
                    tau = float(taus[j - 1])
                    self._commit(mode, c, None, arm0, tau)
                if j == n:
                    continue
                h = min(hmax, dt - tau)
            y0 = (c.s, c.ds, c.psi, c.dpsi) if c is not None else None
            h_start = self._heights() if (self.mode == "flight" or self.world) else None
            y1, g = self._trial(mode, c, y0, arm0, tau, h, h_start)
            bad = [i for i, (v, _) in enumerate(g) if v < 0]
            if not bad:
                self._commit(mode, c, y1, arm0, tau + h)
                torque += self._torque() * h
                tau += h
                continue
            # locate the first crossing among the violated guards (bisection, keep the
            # violating end so the next mode sees the violation)
            best_t, best_i, best_y = None, None, None
            for i in bad:
                a, b = 0.0, h
                yb = y1
                while b - a > tol:
                    mid = 0.5 * (a + b)
                    ym, gm = self._trial(mode, c, y0, arm0, tau, mid, h_start)
                    if gm[i][0] < 0:
                        b, yb = mid, ym
                    else:
                        a = mid
                if best_t is None or b < best_t:
                    best_t, best_i, best_y = b, i, yb
            self._commit(mode, c, best_y, arm0, tau + best_t)
            torque += self._torque() * best_t
            tau += best_t
            n_events = len(self.events)
            label = g[best_i][1]
            self._handle(label, mode)
            if len(self.events) == n_events and best_t <= 10 * tol:
                stalls += 1  # the crossing changed nothing: do not creep forward forever
                if stalls > 20:
                    if isinstance(label, tuple) and label[0] == "arm":
                        self._mask.add((label[1].name, label[2]))
                        stalls = 0
                    else:
                        raise RuntimeError(f"object simulator stalled at t={self.t:.9f} s in "
                                           f"mode {self.mode}: guard {label!r} keeps crossing")
            else:
                stalls = 0
        self.t = self._t_step0 + dt
        self._arm = _arm_at(arm0, dt)
        self.load_torque = torque / dt
        return list(self._step_events)

    def _commit(self, mode, c, y, arm0, tau):
        self.t = self._t_step0 + tau
        self._arm = _arm_at(arm0, tau)
        if mode in CONTACT_MODES and mode != "grasp":
            c.s, c.ds, c.psi, c.dpsi = y

    def _torque(self):
        """tau_obj (N m) the arm supplies to the object now (motor.object_torque)."""
        if self.mode not in CONTACT_MODES:
            return 0.0
        c = self._c
        th, dth, ddth = self._arm
        d = self._dyn(self.mode, c, th, dth, ddth, c.s, c.ds, c.psi, c.dpsi, self._sigma(c.dir))
        S = c.surf
        FLx, FLy = d.Ft * S.tx + d.Fn * S.nx, d.Ft * S.ty + d.Fn * S.ny
        _, _, cx, cy = self._geom(c)
        # motor.object_torque, x_cm x F + I alpha, evaluated in link axes (the cross product
        # does not change under the rotation R(theta)); d.M = I alpha about the CM
        return cx * FLy - cy * FLx + d.M

    def _handle(self, label, mode):
        """Act on the guard that crossed first."""
        if isinstance(label, tuple):
            kind, S, k = label
            if kind == "world":
                self._set_landed(S, f"vertex {k} hit world surface {S.name}: landed (plastic "
                                    f"stop)")
                return
            self._impact(S, k, why=f"vertex {k} hit surface {S.name}")
            return
        c = self._c
        if label == "stop":
            c.ds = 0.0
            self._resolve()
            return
        if label == "off_end":
            where = "edge" if mode == "slip" else "vertex"
            self._set_flight(f"{where} slid off the end of surface {c.surf.name}")
            return
        if label == "bound":
            lo, hi = self._bounds[c.vertex]
            at_lo = c.psi - lo < hi - c.psi
            c.psi = lo if at_lo else hi
            line = self._at_line(c)
            approach = -c.dpsi if at_lo else c.dpsi
            if approach > _EPS_V:
                # relative velocity of the CM (S axes) of the object turning about the pivot
                rx, ry, _, _ = self._geom(c)
                S = c.surf
                vrx, vry = c.ds * S.tx + c.dpsi * ry, c.ds * S.ty - c.dpsi * rx
                u_t, u_n = vrx * S.tx + vry * S.ty, vrx * S.nx + vry * S.ny
                self._line_impact(line, u_t, u_n, c.dpsi,
                                  f"edge {line.edge} landed on surface {S.name} "
                                  f"(roll about vertex {c.vertex} reached its bound)")
                return
            self._resolve()
            return
        self._resolve()  # a force margin crossed zero


def _same_contact(a: _Contact, b: _Contact):
    return a.vertex == b.vertex and a.edge == b.edge and a.dir == b.dir


# ---------------------------------------------------------------------------------------------
@dataclass
class SimResult:
    """A simulation sampled at the step times: object pose and twist in W, mode and surface
    per sample, the arm (theta, dtheta, ddtheta of each step), the load torque and every
    event."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    phi: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dphi: np.ndarray
    mode: list
    events: list
    surface: list = field(default_factory=list)
    theta: np.ndarray = None
    dtheta: np.ndarray = None
    ddtheta: np.ndarray = None
    load_torque: np.ndarray = None

    def to_object_trajectory(self) -> ObjectTrajectory:
        return ObjectTrajectory(self.t, self.x, self.y, self.phi, self.dx, self.dy, self.dphi,
                                list(self.mode))

    @property
    def final_pose(self) -> np.ndarray:
        """[x, y, phi] at the end, m and rad."""
        return np.array([self.x[-1], self.y[-1], self.phi[-1]])

    @property
    def final_mode(self) -> str:
        return self.mode[-1]

    def mode_intervals(self) -> list:
        """[(mode, t_start, t_end), ...]: maximal runs of one mode, split at the events."""
        out = []
        t0, mode = float(self.t[0]), self.mode[0]
        for ev in self.events:
            if ev.t > t0:
                out.append((mode, t0, ev.t))
                t0 = ev.t
            mode = ev.to_mode
        out.append((mode, t0, float(self.t[-1])))
        merged = []
        for m, a, b in out:
            if merged and merged[-1][0] == m:
                merged[-1] = (m, merged[-1][1], b)
            elif b > a:
                merged.append((m, a, b))
        return merged


def _arm_values(name, got, t, exact=False, what="(theta, dtheta, ddtheta)"):
    """The first three entries (``exact``: the only three) of what ``name`` (a motion or an
    arm offset) returned at time t, as floats: real and finite, or an error saying what it
    must return."""
    try:
        vals = (got[0], got[1], got[2])
        if exact and len(got) != 3:
            raise IndexError
    except (TypeError, IndexError, KeyError):
        raise TypeError(f"{name}(t) must return a sequence {what} of "
                        f"{'exactly ' if exact else ''}three numbers (rad, rad/s, rad/s^2); at "
                        f"t={t!r} it returned {got!r}") from None
    for v in vals:
        if not is_real(v, arrays=True):
            raise TypeError(f"{name}(t) must return {what} as real numbers; "
                            f"at t={t!r} it returned {got!r}, with {v!r} of type "
                            f"{type(v).__name__}")
        if not math.isfinite(v):
            raise ValueError(f"{name}(t) must return a finite {what}; at "
                             f"t={t!r} it returned {got!r}")
    return float(vals[0]), float(vals[1]), float(vals[2])


def _motion_function(motion):
    if isinstance(motion, ArmTrajectory):
        return lambda t: tuple(float(v) for v in motion.sample(t)[:3])
    if callable(motion):
        return lambda t: _arm_values("motion", motion(t), t)
    raise ValueError(f"motion must be a callable t -> (theta, dtheta, ddtheta) or a "
                     f"plan.ArmTrajectory, got {type(motion).__name__}")


BREAK_MIN = 1e-8  # s: a break closer than this to a step's ends does not split the step


def simulate(arm, obj, mu_true, contact, motion, t_end, dt=1e-3, theta0=None, dtheta0=None,
             world_surfaces=(), t0=0.0, breaks=None, **kw) -> SimResult:
    """Simulate the object from ``t0`` to ``t_end`` while the arm follows ``motion``.

    Args:
        arm, obj, mu_true, contact, world_surfaces: as :class:`ObjectSimulator` (``contact``
            may be a :class:`FreeState` to start in flight).
        motion: a callable t -> (theta, dtheta, ddtheta) (rad, rad/s, rad/s^2) or a
            :class:`~dynmanip_core.plan.ArmTrajectory`.
        t_end: end time, s; dt: step, s (the result is sampled every step).
        theta0, dtheta0: initial arm state (default: the motion at t0).
        breaks: times (s) at which the motion's acceleration may change abruptly or its
            constant pieces meet; default: none, or for an
            :class:`~dynmanip_core.plan.ArmTrajectory` its sample times.
        **kw: further :class:`ObjectSimulator` arguments (``max_substep``, ``ds0``, options).

    Each step starts from the motion's (theta, dtheta) and holds the mean acceleration of the
    step, (dtheta(t + dt) - dtheta(t)) / dt, so the arm's velocity is continuous across
    steps and the acceleration of a constant-acceleration motion is exact.  Given breaks,
    the motion's acceleration is taken to be continuous between them: a step is advanced
    piece by piece between the breaks inside it, each piece with the piece's mean
    acceleration and the slope of the motion's ddtheta across it (a linear acceleration; the
    result is still sampled every ``dt``, with the step's mean acceleration and load torque).
    An event caused by the arm's acceleration (a release at a braking step, a contact force
    reaching zero) is then located between the grid points, not at the start of the step that
    contains it, and a force that reaches zero with the arm's acceleration changing smoothly
    does not jump back at a grid point.  A sampled trajectory's velocity is linear between its
    samples, so with its sample times as breaks the arm keeps to its velocity exactly.
    """
    f = _motion_function(motion)
    dt_given, dt = dt, _real("dt", dt, "the step, s")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt_given!r}")
    _finite("t0", t0, "start time, s")
    _finite("t_end", t_end, "end time, s")
    if not t_end > t0:
        raise ValueError(f"t_end ({t_end}) must be after t0 ({t0})")
    steps = (t_end - t0) / dt
    if not steps <= MAX_SIM_STEPS:
        raise ValueError(f"(t_end - t0) / dt = ({t_end!r} - {t0!r}) / {dt!r} = {steps:.3g} "
                         f"steps, more than the {MAX_SIM_STEPS:.0e} simulate records (one "
                         f"sample per step): use a longer dt or a shorter time span")
    if breaks is not None:
        brk_in = np.asarray(breaks)
        if brk_in.dtype.kind not in "iuf":
            raise TypeError(f"breaks must be a sequence of times (s), real numbers, got "
                            f"{breaks!r}")
    th, dth, ddth = f(t0)
    th0 = th if theta0 is None else _real("theta0", theta0, "rad")
    dth0 = dth if dtheta0 is None else _real("dtheta0", dtheta0, "rad/s")
    sim = ObjectSimulator(arm, obj, mu_true, contact, th0, dth0, t0=t0,
                          world_surfaces=world_surfaces, **kw)
    n = max(1, int(math.ceil((t_end - t0) / dt - 1e-9)))
    rec = {k: np.empty(n + 1) for k in ("t", "x", "y", "phi", "dx", "dy", "dphi", "theta",
                                        "dtheta", "ddtheta", "load_torque")}
    modes, surfaces = [], []

    def record(i, th_i, dth_i, ddth_i):
        st = sim.state()
        for k in ("t", "x", "y", "phi", "dx", "dy", "dphi"):
            rec[k][i] = st[k]
        rec["theta"][i], rec["dtheta"][i], rec["ddtheta"][i] = th_i, dth_i, ddth_i
        rec["load_torque"][i] = sim.load_torque
        modes.append(sim.mode)
        surfaces.append(sim.surface)

    if breaks is None and isinstance(motion, ArmTrajectory):
        breaks = motion.t
    brk = np.unique(np.asarray([] if breaks is None else breaks, dtype=float).ravel())
    if not np.all(np.isfinite(brk)):
        raise ValueError("breaks must be finite times (s)")
    t = t0
    for i in range(n):
        h = min(dt, t_end - t) if i == n - 1 else dt
        th_i, dth_i = (th0, dth0) if i == 0 else f(t)[:2]
        th_e, dth_e, _ = f(t + h)
        a = (dth_e - dth_i) / h
        if i == 0:
            record(0, th_i, dth_i, a)
        if not brk.size:
            sim.step(h, th_i, dth_i, a)
        else:  # piece by piece between the breaks inside the step
            lo, hi = np.searchsorted(brk, [t + BREAK_MIN, t + h - BREAK_MIN])
            cuts = [t, *brk[lo:hi].tolist(), t + h]
            th_a, dth_a, torque = th_i, dth_i, 0.0
            for k in range(len(cuts) - 1):
                ta, tb = cuts[k], cuts[k + 1]
                hk = tb - ta
                th_b, dth_b, _ = (th_e, dth_e, None) if k == len(cuts) - 2 else f(tb)
                # the acceleration is continuous between breaks: linear through the
                # motion's own just inside the piece's ends, with the piece's mean; held
                # constant where those do not average to the mean (a step in acceleration
                # the breaks miss, as at a sequence's joints)
                eps = min(BREAK_MIN, 0.25 * hk)
                a0, a1 = f(ta + eps)[2], f(tb - eps)[2]
                mean = (dth_b - dth_a) / hk
                smooth = abs(0.5 * (a0 + a1) - mean) <= 0.05 * abs(a1 - a0) + 1e-6
                jerk = (a1 - a0) / (hk - 2 * eps) if smooth else 0.0
                sim.step(hk, th_a, dth_a, mean - 0.5 * jerk * hk, jerk)
                torque += sim.load_torque * hk
                th_a, dth_a = th_b, dth_b
            sim.load_torque = torque / h
        t = t0 + (i + 1) * dt if i < n - 1 else t_end
        record(i + 1, sim._arm[0], sim._arm[1], a)
    return SimResult(t=rec["t"], x=rec["x"], y=rec["y"], phi=rec["phi"], dx=rec["dx"],
                     dy=rec["dy"], dphi=rec["dphi"], mode=modes, events=list(sim.events),
                     surface=surfaces, theta=rec["theta"], dtheta=rec["dtheta"],
                     ddtheta=rec["ddtheta"], load_torque=rec["load_torque"])


# ---------------------------------------------------------------------------------------------
REPLAY_TOLERANCE = {"position": 0.01, "angle": math.radians(3.0), "speed": 1e-3,
                    "angular_speed": 1e-2}
"""A replay reaches its goal when the final object pose is within these of plan.goal['pose']
(m, rad) and the object is at rest (m/s, rad/s) in contact (grasp) with the arm."""


@dataclass
class ReplayResult:
    """How a plan fared in simulation with the true friction coefficient.

    ``reached`` judges the end state only (the goal pose, at rest in a grasp); ``failure`` is
    the first event the plan did not foresee (see :func:`_first_unplanned`), which may happen
    even when the object still ends on its goal; ``ok`` asks for both."""

    reached: bool
    position_error: float  # m, |(x, y) - goal|
    angle_error: float  # rad, |phi - goal| wrapped to [0, pi]
    events: list
    failure: Optional[Event]  # the first unplanned event, or None
    sim: SimResult
    message: str = ""

    @property
    def ok(self) -> bool:
        """Reached the goal with no unplanned event on the way."""
        return self.reached and self.failure is None


def _planned_modes(plan) -> list:
    """The plan's contact modes in order, [(mode, start time or None)], repeats merged."""
    modes = [(ph.get("mode"), ph.get("start")) for ph in plan.phases
             if ph.get("mode") in ("grasp", "roll", "flight")]
    if not modes:
        letters = {"g": "grasp", "r": "roll", "f": "flight"}
        modes = [(letters[ch], None) for ch in str(plan.spec.get("phases", "")) if ch in letters]
    out = []
    for m, t in modes:
        if not out or out[-1][0] != m:
            out.append((m, t))
    return out


SETTLE_HOP = 2e-3  # s: while settling after a touchdown, a flight this short is a hop


def _first_unplanned(events, planned, sim_result):
    """The first event that the plan's phase sequence ``planned`` ([(mode, start)] or
    [mode]) does not contain.

    Slips, roll-slips and landings on world surfaces are never planned.  After the object
    touches down where the plan has it land (a catch, or the end of a roll), it may rock
    (roll <-> grasp about the landing edge's ends) until the next planned phase starts: the
    planner assumes no rebound, the simulator's plastic impacts let a tall object rock and
    settle, and whether it settles on the goal is judged by the final pose.  A touchdown
    planned flat meets the arm one corner first: if that corner lifts again and the object
    lands within :data:`SETTLE_HOP` (a hop onto its flat edge), that is settling too.
    """
    planned = [(p, None) if isinstance(p, str) else tuple(p) for p in planned]
    idx, settling = 0, False

    def next_start():
        return planned[idx + 1][1] if idx + 1 < len(planned) else None

    events = list(events)
    for k, ev in enumerate(events):
        if settling and (ev.from_mode, ev.to_mode) == ("roll", "flight") \
                and k + 1 < len(events) and events[k + 1].from_mode == "flight" \
                and events[k + 1].to_mode in ("roll", "grasp") \
                and events[k + 1].t - ev.t <= SETTLE_HOP:
            continue  # a hop; the landing that ends it is a touchdown (below)
        if ev.to_mode in ("slip", "roll-slip", "landed"):
            return ev
        nxt = planned[idx + 1][0] if idx + 1 < len(planned) else None
        if ev.to_mode == nxt and not (settling and ev.to_mode in ("roll", "grasp")
                                      and (next_start() is None or ev.t < next_start())):
            idx += 1
            settling = (nxt == "grasp" and ev.from_mode in ("roll", "flight"))
            continue
        here = planned[idx][0] if planned else None
        if here == "flight" and ev.from_mode == "flight" and ev.to_mode in ("roll", "grasp"):
            settling = True  # the catch: touchdown on the arm
            continue
        if here == "roll" and nxt == "grasp" and (ev.from_mode, ev.to_mode) == ("roll", "roll"):
            settling = True  # the roll's edge landed and the object rocks onto its other end
            continue
        if settling and ev.from_mode in ("roll", "grasp") and ev.to_mode in ("roll", "grasp"):
            if ev.to_mode == "grasp" and nxt == "grasp":
                idx += 1
            continue
        return ev
    final = sim_result.mode[-1]
    t_end = float(sim_result.t[-1])
    if final == "flight":
        return Event(t_end, "flight", "flight", "missed catch: the object is still in flight "
                                                "at the end of the replay")
    if final in ("roll", "roll-slip", "slip"):
        return Event(t_end, final, final, f"the object is still in {final} at the end of "
                                          f"the replay")
    return None


def replay_plan(plan, library, mu_true, settle=1.0, dt=1e-3, world_surfaces=None,
                arm_offset=None, **kw) -> ReplayResult:
    """Replay ``plan.arm`` in the simulator with the true friction coefficient and judge it.

    The arm follows the plan and is then held at its last angle, at rest, for ``settle`` s.
    The object starts from the task's initial contact (``library.tasks[plan.task].contact``;
    for a sequence, the first task step's).  The result compares the final object pose with
    ``plan.goal['pose']`` ([x, y, phi] in W) within :data:`REPLAY_TOLERANCE`, and names the
    first unplanned event: a slip, an unexpected flight or roll, a landing on a world surface,
    a missed catch.  ``world_surfaces`` default to the task's obstacles (e.g. the table a
    snatched object starts on) and those of ``library.world``, if it has any.
    ``arm_offset``, a callable t -> (dtheta, d dtheta/dt, d2 dtheta/dt2) in rad, rad/s,
    rad/s^2, is added to the planned arm motion while it runs (a tracking error; see
    :mod:`dynmanip_core.robustness`); it should vanish at the plan's ends.  The replay steps
    the simulator every ``dt`` and, inside a step, at the trajectory's sample times
    (:func:`simulate`'s ``breaks``).  ``settle`` must be a positive finite number of
    seconds (as the CLI's ``--settle``); a failed plan (``success`` False) is refused: there
    is no planned motion to replay.
    """
    if not plan.success:
        raise ValueError(f"plan {plan.task!r} failed (success=False: {plan.message}): a "
                         f"failed plan has no planned motion to replay")
    if plan.arm is None:
        raise ValueError(f"plan {plan.task!r} has no arm trajectory (planning failed: "
                         f"{plan.message})")
    pose = plan.goal.get("pose") if isinstance(plan.goal, dict) else None
    if pose is None or isinstance(pose, (str, bytes)) or not hasattr(pose, "__len__") \
            or len(pose) != 3:
        raise ValueError(f"plan {plan.task!r}: goal has no 'pose' [x, y, phi] to compare with"
                         + ("" if pose is None else f" (got {pose!r})"))
    for name, v in zip(("x", "y", "phi"), pose):
        if not is_real(v, arrays=True):
            raise TypeError(f"plan {plan.task!r}: goal pose {name} must be a real number, got "
                            f"{v!r} of type {type(v).__name__} (pose {pose!r})")
        if not math.isfinite(v):
            raise ValueError(f"plan {plan.task!r}: goal pose {name} must be finite, got {v!r} "
                             f"(pose {pose!r})")
    settle_given, settle = settle, _real("settle", settle, "s the arm is held after the plan ends")
    if not (math.isfinite(settle) and settle > 0):
        raise ValueError(f"settle must be a positive finite number of seconds (the time the "
                         f"arm is held after the plan ends), got {settle_given!r}")
    if arm_offset is not None and not callable(arm_offset):
        raise TypeError(f"arm_offset must be None or a callable t -> (dtheta, d dtheta/dt, "
                        f"d2 dtheta/dt2) in rad, rad/s, rad/s^2, got {arm_offset!r} of type "
                        f"{type(arm_offset).__name__}")
    if plan.task in library.tasks:
        task = library.tasks[plan.task]
    elif plan.task in library.sequences:
        seq = library.sequences[plan.task]
        names = [s for s in seq.steps if isinstance(s, str)]
        if not names:
            raise ValueError(f"sequence {plan.task!r} has no task step")
        task = library.tasks[names[0]]
    else:
        raise ValueError(f"plan task {plan.task!r} is neither a task nor a sequence of the "
                         f"library (tasks: {', '.join(sorted(library.tasks))})")
    obj = library.objects[task.object]
    if world_surfaces is None:  # the task's static obstacles (a table) and the world's
        world_surfaces = tuple(task.obstacles) + tuple(
            getattr(library.world, "surfaces", ()) or ())
    traj = plan.arm
    t0, t_last = float(traj.t[0]), float(traj.t[-1])
    th_last = float(traj.theta[-1])
    if is_real(dt, arrays=True) and float(dt) > 0 \
            and not (t_last + settle - t0) / float(dt) <= MAX_SIM_STEPS:
        raise ValueError(f"settle {settle_given!r} s after the plan's {t_last - t0:.3g} s, at dt "
                         f"{dt!r} s, is more than the {MAX_SIM_STEPS:.0e} steps a replay may "
                         f"take: use a shorter settle (or a longer dt)")

    def motion(t):
        if t >= t_last:
            return th_last, 0.0, 0.0
        th, dth, ddth, _ = traj.sample(t)
        if arm_offset is not None:
            d0, d1, d2 = _arm_values("arm_offset", arm_offset(t), t, exact=True,
                                     what="(dtheta, d dtheta/dt, d2 dtheta/dt2)")
            return float(th) + d0, float(dth) + d1, float(ddth) + d2
        return float(th), float(dth), float(ddth)

    # the trajectory's samples as breaks: its velocity is linear between them, so the replay
    # follows it exactly and locates a release at its braking step within the grid's step
    res = simulate(library.arm, obj, mu_true, task.contact, motion, t_last + settle, dt=dt,
                   t0=t0, world_surfaces=world_surfaces, breaks=traj.t, **kw)
    x, y, phi = res.final_pose
    gx, gy, gphi = map(float, pose)
    pos_err = float(math.hypot(x - gx, y - gy))
    ang_err = float(abs((phi - gphi + math.pi) % (2 * math.pi) - math.pi))
    tol = REPLAY_TOLERANCE
    at_rest = (res.mode[-1] == "grasp" and math.hypot(res.dx[-1], res.dy[-1]) <= tol["speed"]
               and abs(res.dphi[-1]) <= tol["angular_speed"])
    reached = bool(pos_err <= tol["position"] and ang_err <= tol["angle"] and at_rest)
    failure = _first_unplanned(res.events, _planned_modes(plan), res)
    msg = (f"{'reached' if reached else 'missed'} the goal: position error "
           f"{pos_err * 1000:.1f} mm, angle error {math.degrees(ang_err):.2f} deg, final mode "
           f"{res.mode[-1]}")
    if failure is not None:
        msg += f"; first unplanned event: {failure}"
    return ReplayResult(reached=reached, position_error=pos_err, angle_error=ang_err,
                        events=list(res.events), failure=failure, sim=res, message=msg)
