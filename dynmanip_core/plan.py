"""Plan records and the plan file (JSON; schema in docs/plan-file.md).

A :class:`Plan` is what the planner returns: whether it succeeded and why, the solution
(knots, phase durations, mu), solver figures, the independent re-check, the arm trajectory
sampled finely (t, theta, dtheta, ddtheta, feed-forward torque, phase) and the predicted
object trajectory (t, x, y, phi, velocities, mode).  Plans are data: they never refer back
to the problem object that produced them.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .checks import is_real

SCHEMA = "dynmanip.plan/1"

ARM_FIELDS = ("t", "theta", "dtheta", "ddtheta", "effort")
OBJECT_FIELDS = ("t", "x", "y", "phi", "dx", "dy", "dphi")
STEP_GAP = 1e-5  # s: two samples closer than this are the two sides of a step


# ------------------------------------------------------------------------ argument checks
def _shown(x, limit=60) -> str:
    r = repr(x)
    return r if len(r) <= limit else r[:limit - 3] + "..."


def check_number(where: str, name: str, value, expected: str = "a finite number",
                 ok=None) -> float:
    """Refuse a scalar argument that is not a finite real number (TypeError for what is not
    a number at all: None, a string, a bool, an array; ValueError for NaN, +-inf, or a number
    ``ok(v)`` rejects), naming ``where``, the argument, its value and ``expected``.  Returns
    it as a float, for further checks; callers compute with the value they were given."""
    if not is_real(value, arrays=True):
        raise TypeError(f"{where}: {name} must be {expected}, got {_shown(value)} "
                        f"({type(value).__name__})")
    v = float(value)
    if not math.isfinite(v) or (ok is not None and not ok(v)):
        raise ValueError(f"{where}: {name} must be {expected}, got {_shown(value)}")
    return v


def _float_array(record: str, name: str, value) -> np.ndarray:
    """``value`` as the 1-D float array the record keeps (``np.asarray(value, float)``), or
    TypeError/ValueError naming the field: not a 1-D sequence of numbers, or not finite."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nesting
        raise TypeError(f"{record} {name}: expected a 1-D sequence of numbers ({exc})") \
            from None
    if a.ndim != 1:
        got = (f"{_shown(value)}" if a.ndim == 0 else f"an array of shape {a.shape}")
        raise TypeError(f"{record} {name}: expected a 1-D sequence of numbers, got {got}")
    if a.dtype.kind == "O":
        # ints beyond int64 are numbers; None (null in a file) reads as NaN, refused below
        bad = [v for v in a.tolist() if v is not None and not is_real(v)]
        if bad:
            raise TypeError(f"{record} {name}: expected a 1-D sequence of numbers, found "
                            f"{_shown(bad[0])} ({type(bad[0]).__name__})")
    elif a.dtype.kind not in "iuf":
        raise TypeError(f"{record} {name}: expected a 1-D sequence of numbers, got "
                        f"{a.dtype} values {_shown(value)}")
    out = np.asarray(value, dtype=float)
    finite = np.isfinite(out)
    if not finite.all():
        k = int(np.argmin(finite))
        raise ValueError(f"{record} {name}[{k}] is {out[k]} (null or not finite); expected "
                         f"finite numbers")
    return out


def _check_labels(record: str, name: str, labels, n: int, what: str):
    if not isinstance(labels, (list, tuple)):
        raise TypeError(f"{record} {name}: expected a list of {what} (strings), one per "
                        f"sample, got {_shown(labels)} ({type(labels).__name__})")
    if len(labels) != n:
        raise ValueError(f"{record} fields must all have the same length: {name} has "
                         f"{len(labels)} entries, t has {n}")
    for k, v in enumerate(labels):
        if not isinstance(v, str):
            raise TypeError(f"{record} {name}[{k}] is {_shown(v)} ({type(v).__name__}); "
                            f"expected a string")


def _check_times(record: str, t: np.ndarray, at_least: int):
    need = f"{record} times must be strictly increasing (>= {at_least} " \
           f"sample{'s' if at_least > 1 else ''})"
    if len(t) < at_least:
        raise ValueError(f"{need}: got {len(t)} sample{'' if len(t) == 1 else 's'}")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise ValueError(f"{need}: t[{k + 1}] = {float(t[k + 1])!r} follows "
                         f"t[{k}] = {float(t[k])!r}")


def _check_record(record, label: str, fields, labels: str, what: str, at_least: int):
    """A trajectory record's fields made the float arrays it keeps and checked: each a 1-D
    sequence of finite numbers, all of one length (``fields[0]`` is t), ``labels`` a list of
    strings as long, t strictly increasing with at least ``at_least`` samples."""
    for name in fields:
        setattr(record, name, _float_array(label, name, getattr(record, name)))
    n = len(record.t)
    for k in fields[1:]:
        if len(getattr(record, k)) != n:
            raise ValueError(f"{label} fields must all have the same length: {k} has "
                             f"{len(getattr(record, k))} samples, t has {n}")
    _check_labels(label, labels, getattr(record, labels), n, what)
    _check_times(label, record.t, at_least)


@dataclass
class ArmTrajectory:
    """Arm motion sampled on a fine, increasing time grid (s, rad, rad/s, rad/s^2, N m)."""

    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    effort: np.ndarray
    phase: list  # phase name per sample

    def __post_init__(self):
        """Every field a 1-D sequence of finite numbers, all of one length, ``phase`` a list
        of strings as long; t strictly increasing, at least 2 samples.  TypeError or
        ValueError naming the field otherwise."""
        _check_record(self, "arm trajectory", ARM_FIELDS, "phase", "phase names", 2)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def steps(self) -> np.ndarray:
        """Times (s) at which the motion's acceleration (and torque) steps: the planner
        samples such a step on both sides, less than :data:`STEP_GAP` apart, so that
        interpolation keeps it a step; each pair is given by its first time."""
        k = np.nonzero(np.diff(self.t) < STEP_GAP)[0]
        return self.t[k]

    @property
    def step_sides(self) -> np.ndarray:
        """Both sample times of every step (see :attr:`steps`), in order."""
        k = np.nonzero(np.diff(self.t) < STEP_GAP)[0]
        return np.union1d(self.t[k], self.t[k + 1])

    def sample(self, t):
        """(theta, dtheta, ddtheta, effort) at time(s) t, held at the ends.

        Position uses cubic Hermite interpolation on (theta, dtheta); the rest are linear.
        """
        t = np.asarray(t, dtype=float)
        tc = np.clip(t, self.t[0], self.t[-1])
        k = np.clip(np.searchsorted(self.t, tc, side="right") - 1, 0, len(self.t) - 2)
        h = self.t[k + 1] - self.t[k]
        s = (tc - self.t[k]) / h
        h00 = 2 * s ** 3 - 3 * s ** 2 + 1
        h10 = s ** 3 - 2 * s ** 2 + s
        h01 = -2 * s ** 3 + 3 * s ** 2
        h11 = s ** 3 - s ** 2
        th = (h00 * self.theta[k] + h10 * h * self.dtheta[k] + h01 * self.theta[k + 1]
              + h11 * h * self.dtheta[k + 1])

        def lin(a):
            return a[k] + s * (a[k + 1] - a[k])
        return th, lin(self.dtheta), lin(self.ddtheta), lin(self.effort)

    def phase_at(self, t: float) -> str:
        k = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1))
        return self.phase[k]

    def to_dict(self) -> dict:
        d = {k: getattr(self, k).tolist() for k in ARM_FIELDS}
        d["phase"] = list(self.phase)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ArmTrajectory":
        return cls(**{k: d[k] for k in ARM_FIELDS}, phase=list(d["phase"]))


def grid_with_steps(grid, sides) -> np.ndarray:
    """The times ``grid`` with the step ``sides`` (both samples of each step) merged in.  A
    grid point closer to a side than :data:`STEP_GAP` is dropped, the step's own pair
    standing in for it: it would read as a step of its own (and may round onto the side in
    a message's nanoseconds)."""
    grid, sides = np.asarray(grid, dtype=float), np.asarray(sides, dtype=float)
    if not len(sides):
        return grid
    near = np.min(np.abs(grid[:, None] - sides[None, :]), axis=1) < STEP_GAP
    return np.union1d(grid[~near], sides)


@dataclass
class ObjectTrajectory:
    """Predicted (or simulated) object motion in W with the contact mode per sample."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    phi: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dphi: np.ndarray
    mode: list

    def __post_init__(self):
        """Every field a 1-D sequence of finite numbers, all of one length, ``mode`` a list of
        strings as long; t strictly increasing, at least 1 sample.  TypeError or ValueError
        naming the field otherwise."""
        _check_record(self, "object trajectory", OBJECT_FIELDS, "mode", "contact modes", 1)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k).tolist() for k in OBJECT_FIELDS}
        d["mode"] = list(self.mode)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ObjectTrajectory":
        return cls(**{k: d[k] for k in OBJECT_FIELDS}, mode=list(d["mode"]))

    @property
    def final_pose(self) -> np.ndarray:
        return np.array([self.x[-1], self.y[-1], self.phi[-1]])


@dataclass
class Plan:
    """The result of planning one task (or a composed sequence)."""

    task: str
    success: bool
    message: str
    mu: float = float("nan")
    knots: list = field(default_factory=list)
    durations: dict = field(default_factory=dict)  # phase key -> s
    phases: list = field(default_factory=list)  # [{name, mode, start, end}]
    solver: dict = field(default_factory=dict)  # iterations, evaluations, time, starts, ...
    check: dict = field(default_factory=dict)  # feasible, tolerance, worst, violations
    arm: ArmTrajectory | None = None
    object: ObjectTrajectory | None = None
    spec: dict = field(default_factory=dict)  # the task spec it solved (plain data)
    goal: dict = field(default_factory=dict)  # goal pose etc. for judging execution
    parts: list = field(default_factory=list)  # for sequences: the primitive plans' names

    def __post_init__(self):
        """The fields' types (TypeError or ValueError naming the field): ``task`` and
        ``message`` strings, ``success`` a bool, ``mu`` a number (NaN when there is no
        solution; not +-inf), ``knots`` a list of finite numbers, ``durations`` a dict of
        finite numbers, ``phases`` and ``parts`` lists (``parts`` of strings), ``solver``,
        ``check``, ``spec`` and ``goal`` dicts, ``arm`` and ``object`` trajectories or None.
        What they hold is checked by :meth:`save` (the plan file's rules)."""
        self._check_fields()

    def _check_fields(self):
        for key in ("task", "message"):
            v = getattr(self, key)
            if not isinstance(v, str):
                raise TypeError(f"plan {key}: expected a string, got {_shown(v)} "
                                f"({type(v).__name__})")
        if not isinstance(self.success, (bool, np.bool_)):
            raise TypeError(f"plan success: expected True or False, got {_shown(self.success)} "
                            f"({type(self.success).__name__})")
        if not is_real(self.mu):
            raise TypeError(f"plan mu: expected a number (NaN without a solution), got "
                            f"{_shown(self.mu)} ({type(self.mu).__name__})")
        if math.isinf(self.mu):
            raise ValueError(f"plan mu: expected a finite number (NaN without a solution), "
                             f"got {self.mu!r}")
        knots = self.knots.tolist() if isinstance(self.knots, np.ndarray) \
            and self.knots.ndim == 1 else self.knots
        if not isinstance(knots, (list, tuple)):
            raise TypeError(f"plan knots: expected a list of numbers, got {_shown(self.knots)} "
                            f"({type(self.knots).__name__})")
        for k, v in enumerate(knots):
            check_number("plan", f"knots[{k}]", v)
        if not isinstance(self.durations, dict):
            raise TypeError(f"plan durations: expected a dict of phase key -> s, got "
                            f"{_shown(self.durations)} ({type(self.durations).__name__})")
        for k, v in self.durations.items():
            check_number("plan", f"durations[{k!r}]", v)
        for key, typ, what in (("phases", (list, tuple), "a list"),
                               ("parts", (list, tuple), "a list"),
                               ("solver", dict, "a dict"), ("check", dict, "a dict"),
                               ("spec", dict, "a dict"), ("goal", dict, "a dict")):
            v = getattr(self, key)
            if not isinstance(v, typ):
                raise TypeError(f"plan {key}: expected {what}, got {_shown(v)} "
                                f"({type(v).__name__})")
        for k, v in enumerate(self.parts):
            if not isinstance(v, str):
                raise TypeError(f"plan parts[{k}]: expected a string, got {_shown(v)} "
                                f"({type(v).__name__})")
        for key, typ in (("arm", ArmTrajectory), ("object", ObjectTrajectory)):
            v = getattr(self, key)
            if v is not None and not isinstance(v, typ):
                raise TypeError(f"plan {key}: expected an {typ.__name__} or None, got "
                                f"{_shown(v)} ({type(v).__name__})")

    def to_dict(self) -> dict:
        return {
            "schema": SCHEMA,
            "task": self.task,
            "success": bool(self.success),
            "message": self.message,
            "spec": self.spec,
            "solution": {"knots": list(map(float, self.knots)),
                         "durations": {k: float(v) for k, v in self.durations.items()},
                         "mu": float(self.mu)},
            "phases": self.phases,
            "solver": self.solver,
            "check": self.check,
            "goal": self.goal,
            "parts": self.parts,
            "arm_trajectory": self.arm.to_dict() if self.arm is not None else None,
            "object_trajectory": self.object.to_dict() if self.object is not None else None,
        }

    def save(self, path) -> Path:
        """Write the plan file.  A plan :meth:`load` would refuse is refused here, before
        anything is written: the fields are checked again (they may have changed since the
        plan was made), every value must be JSON data (TypeError naming where one is not),
        and the file's text is read back with load's own checks (ValueError naming what
        load would refuse, e.g. a NaN in the arm trajectory, which would be written null)."""
        path = Path(path)
        text = self._file_text()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path

    def _file_text(self) -> str:
        self._check_fields()
        d = plain(self.to_dict())
        try:
            text = json.dumps(d, indent=1, allow_nan=False)
        except (TypeError, ValueError):
            where, x = _not_json(d)
            raise TypeError(f"plan {self.task!r} cannot be saved: {where} is {_shown(x)} "
                            f"({type(x).__name__}), which is not JSON data (null, true or "
                            f"false, a number, a string, a list or an object)") from None
        try:
            Plan._from_file_dict(json.loads(text))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"plan {self.task!r} cannot be saved: Plan.load would refuse "
                             f"the file: {exc}") from None
        return text

    @classmethod
    def from_dict(cls, d: dict) -> "Plan":
        if d.get("schema") != SCHEMA:
            raise ValueError(f"not a dynmanip plan file: schema {d.get('schema')!r}, "
                             f"expected {SCHEMA!r}")
        sol = d.get("solution", {})
        arm = d.get("arm_trajectory")
        obj = d.get("object_trajectory")
        return cls(task=d["task"], success=d["success"], message=d["message"],
                   mu=float("nan") if sol.get("mu") is None else sol["mu"],
                   knots=sol.get("knots", []),
                   durations=sol.get("durations", {}), phases=d.get("phases", []),
                   solver=d.get("solver", {}), check=d.get("check", {}),
                   arm=ArmTrajectory.from_dict(arm) if arm else None,
                   object=ObjectTrajectory.from_dict(obj) if obj else None,
                   spec=d.get("spec", {}), goal=d.get("goal", {}), parts=d.get("parts", []))

    @classmethod
    def load(cls, path) -> "Plan":
        """Read a plan file.  A file that is not JSON, not a ``dynmanip.plan/1`` object, or
        whose keys do not have the types docs/plan-file.md gives them, or whose records the
        constructors refuse (e.g. decreasing times), raises ValueError naming what is wrong
        (OSError if it cannot be read at all)."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not a text file ({exc})") from None
        return cls._from_file_dict(d)

    @classmethod
    def _from_file_dict(cls, d) -> "Plan":
        """The plan in a plan file's parsed JSON, with the file's checks (load and save)."""
        if not isinstance(d, dict):
            raise ValueError(f"expected a JSON object at the top level, got "
                             f"{_json_type(d)}")
        if d.get("schema") == SCHEMA:  # another schema: from_dict names it
            _check_plan_dict(d)
        try:
            return cls.from_dict(d)
        except TypeError as exc:  # a record's constructor: still a file of the wrong shape
            raise ValueError(str(exc)) from None


def _not_json(x, where="plan"):
    """(where, value) of the first value in ``x`` (plain data from :func:`plain`) that JSON
    cannot hold; (where, x) if none is found below x itself."""
    if isinstance(x, dict):
        for k, v in x.items():
            if not isinstance(k, str):
                return f"a key of {where}", k
            found = _not_json(v, f"{k}" if where == "plan" else f"{where}.{k}")
            if found is not None:
                return found
        return None if where != "plan" else (where, x)
    if isinstance(x, list):
        for i, v in enumerate(x):
            found = _not_json(v, f"{where}[{i}]")
            if found is not None:
                return found
        return None
    if x is None or isinstance(x, (bool, str, int)):
        return None
    if isinstance(x, float) and math.isfinite(x):
        return None
    return where, x


def _json_type(x) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, (int, float)):
        return f"the number {x!r}"
    if isinstance(x, str):
        return f"the string {x[:40]!r}"
    return {list: "a list", dict: "an object"}.get(type(x), type(x).__name__)


def _is_number(x, null=False) -> bool:
    return (x is None and null) or (isinstance(x, (int, float)) and not isinstance(x, bool))


def _check_plan_dict(d: dict):
    """Raise ValueError unless ``d`` (a file's JSON, schema ``dynmanip.plan/1``) has the
    shape docs/plan-file.md describes, as far as reading and replaying it relies on it: the
    required keys, the type of every key present, and the trajectories' lists."""
    for key, typ, what in (("task", str, "a string"), ("success", bool, "true or false"),
                           ("message", str, "a string")):
        if key not in d:
            raise ValueError(f"missing key {key!r}")
        if not isinstance(d[key], typ):
            raise ValueError(f"{key!r}: expected {what}, got {_json_type(d[key])}")
    for key, typ, what in (("spec", dict, "an object"), ("solution", dict, "an object"),
                           ("phases", list, "a list"), ("solver", dict, "an object"),
                           ("check", dict, "an object"), ("goal", dict, "an object"),
                           ("parts", list, "a list")):
        if key in d and not isinstance(d[key], typ):
            raise ValueError(f"{key!r}: expected {what}, got {_json_type(d[key])}")
    sol = d.get("solution", {})
    if "mu" in sol and not _is_number(sol["mu"], null=True):
        raise ValueError(f"'solution.mu': expected a number or null, got "
                         f"{_json_type(sol['mu'])}")
    if "knots" in sol and not (isinstance(sol["knots"], list)
                               and all(_is_number(v) for v in sol["knots"])):
        raise ValueError("'solution.knots': expected a list of numbers")
    if "durations" in sol and not (isinstance(sol["durations"], dict)
                                   and all(_is_number(v) for v in sol["durations"].values())):
        raise ValueError("'solution.durations': expected an object of numbers")
    for i, ph in enumerate(d.get("phases", [])):
        if not isinstance(ph, dict):
            raise ValueError(f"'phases[{i}]': expected an object, got {_json_type(ph)}")
        for k in ("name", "mode", "surface"):
            if k in ph and not isinstance(ph[k], str) and ph[k] is not None:
                raise ValueError(f"'phases[{i}].{k}': expected a string, got "
                                 f"{_json_type(ph[k])}")
        for k in ("start", "end"):
            if k in ph and not _is_number(ph[k]):
                raise ValueError(f"'phases[{i}].{k}': expected a number, got "
                                 f"{_json_type(ph[k])}")
    pose = d.get("goal", {}).get("pose")
    if pose is not None and not (isinstance(pose, list) and len(pose) == 3
                                 and all(_is_number(v) for v in pose)):
        got = f"{pose!r}"[:60] if isinstance(pose, list) else _json_type(pose)
        raise ValueError(f"'goal.pose': expected [x, y, phi], three numbers, got {got}")
    for key, fields, labels, null in (("arm_trajectory", ARM_FIELDS, "phase", False),
                                      ("object_trajectory", OBJECT_FIELDS, "mode", True)):
        traj = d.get(key)
        if traj is None:
            continue
        if not isinstance(traj, dict):
            raise ValueError(f"{key!r}: expected an object or null, got {_json_type(traj)}")
        for k in fields + (labels,):
            if k not in traj:
                raise ValueError(f"'{key}.{k}': missing")
            values = traj[k]
            if not isinstance(values, list):
                raise ValueError(f"'{key}.{k}': expected a list, got {_json_type(values)}")
            if k == labels:
                bad = [v for v in values if not isinstance(v, str)]
                if bad:
                    raise ValueError(f"'{key}.{k}': expected a list of strings, found "
                                     f"{_json_type(bad[0])}")
                continue
            bad = [v for v in values if not _is_number(v, null=null)
                   or not (null or math.isfinite(v))]
            if bad:
                raise ValueError(f"'{key}.{k}': expected a list of "
                                 f"{'numbers' if null else 'finite numbers'}, found "
                                 f"{_json_type(bad[0])}")


def plain(x, digits=None):
    """Make numpy scalars/arrays JSON-serialisable; NaN and inf become null; floats are
    rounded to ``digits`` decimals if given (compact one-line messages)."""
    if isinstance(x, dict):
        return {str(k): plain(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v, digits) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist(), digits)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        if not np.isfinite(v):
            return None
        return v if digits is None else round(v, digits)
    return x
