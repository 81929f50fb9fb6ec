"""How much tracking error a plan tolerates: replays with a smooth arm disturbance.

An executed plan never follows its arm trajectory exactly: the drive's servo leaves a
tracking error of a few milliradians where the torque changes fast (a brake, a reversal).
Open loop, that error is all the object sees.  This study adds to the planned motion

    e(t) = A w(t) sin(omega u + phase),   u = t - t0,   omega = 2 pi f,
    w(t) = sin^2(pi u / T),

(t0 and T the plan's start and duration, so e, e' and e'' vanish at both ends and the
object starts and ends as planned), replays the plan in the hybrid simulator
(:func:`~dynmanip_core.simulator.replay_plan`) for each amplitude A of a ladder and each
phase, and reports the largest A at which every replay still reaches the goal.  |e| <= A, so
A compares directly with an executed run's peak tracking error.

The rates are exact:

    e'  = A (w' g + w g'),          w'  = (pi / T) sin(2 pi u / T),
    e'' = A (w'' g + 2 w' g' + w g''),  w'' = 2 (pi / T)^2 cos(2 pi u / T),
    g = sin(omega u + phase),  g' = omega cos(omega u + phase),  g'' = -omega^2 g.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .checks import is_real
from .simulator import replay_plan

# rad: peak disturbances tried, smallest first (0.1 mrad to 20 mrad)
DEFAULT_AMPLITUDES = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2)
DEFAULT_FREQUENCY = 4.0  # Hz: a quarter-second wave, the time scale of the paper's phases
DEFAULT_PHASES = (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)


def disturbance(amplitude: float, frequency: float, phase: float, t0: float, duration: float):
    """The callable t -> (e, e', e'') of the module docstring (rad, rad/s, rad/s^2)."""
    for name, value in (("amplitude", amplitude), ("frequency", frequency),
                        ("duration", duration), ("phase", phase), ("t0", t0)):
        if not is_real(value, arrays=True):
            raise TypeError(f"{name} must be a real number, got {value!r} of type "
                            f"{type(value).__name__}")
    for name, value in (("amplitude", amplitude), ("frequency", frequency),
                        ("duration", duration)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if not frequency > 0:
        raise ValueError(f"frequency must be positive (Hz), got {frequency!r}")
    if not duration > 0:
        raise ValueError(f"duration must be positive (s), got {duration!r}")
    if not math.isfinite(phase) or not math.isfinite(t0):
        raise ValueError(f"phase and t0 must be finite, got {phase!r}, {t0!r}")
    A, omega, k = float(amplitude), 2.0 * math.pi * float(frequency), math.pi / duration

    def offset(t):
        u = t - t0
        if u <= 0.0 or u >= duration:
            return 0.0, 0.0, 0.0
        w = math.sin(k * u) ** 2
        w1 = k * math.sin(2.0 * k * u)
        w2 = 2.0 * k * k * math.cos(2.0 * k * u)
        g = math.sin(omega * u + phase)
        g1 = omega * math.cos(omega * u + phase)
        g2 = -omega * omega * g
        return A * w * g, A * (w1 * g + w * g1), A * (w2 * g + 2.0 * w1 * g1 + w * g2)

    return offset


def _numbers(name, values, unit) -> list:
    """The entries of ``values`` (a sequence of real numbers) as a list; TypeError naming
    ``name`` for a string, a single number or an entry that is not a real number."""
    if isinstance(values, (str, bytes)) or is_real(values, arrays=True):
        raise TypeError(f"{name} must be a sequence of numbers ({unit}), got {values!r}")
    try:
        items = list(values)
    except TypeError:
        raise TypeError(f"{name} must be a sequence of numbers ({unit}), got {values!r} of "
                        f"type {type(values).__name__}") from None
    for v in items:
        if not is_real(v, arrays=True):
            raise TypeError(f"{name} must be a sequence of numbers ({unit}), got {values!r} "
                            f"with {v!r} of type {type(v).__name__}")
    return items


@dataclass
class Trial:
    amplitude: float  # rad
    phase: float  # rad
    reached: bool
    position_error: float  # m
    angle_error: float  # rad
    message: str


@dataclass
class Tolerance:
    """The study's outcome.  ``tolerated`` is the largest amplitude (rad) at which every
    phase reached the goal, with every smaller amplitude also passing (0.0 if the smallest
    already fails, None if the undisturbed replay itself misses); ``failure`` is the first
    trial that missed."""

    task: str
    mu_true: float
    frequency: float
    nominal: Trial
    trials: list = field(default_factory=list)
    tolerated: float | None = None
    failure: Trial | None = None

    def summary(self) -> str:
        if self.tolerated is None:
            return (f"{self.task}: the undisturbed replay already misses the goal "
                    f"({self.nominal.message})")
        head = (f"{self.task}: reaches the goal with tracking errors up to "
                f"{self.tolerated * 1e3:.2f} mrad at {self.frequency:g} Hz")
        if self.failure is None:
            return head + " (every amplitude tried)"
        f = self.failure
        return (head + f"; misses at {f.amplitude * 1e3:.2f} mrad (phase "
                f"{math.degrees(f.phase):.0f} deg: {f.message})")


def tracking_tolerance(plan, library, mu_true: float, amplitudes=DEFAULT_AMPLITUDES,
                       frequency: float = DEFAULT_FREQUENCY, phases=DEFAULT_PHASES,
                       progress=None, stop_at_failure: bool = True, **replay_kw) -> Tolerance:
    """Replay ``plan`` disturbed by :func:`disturbance` for each amplitude (ascending) and
    phase; see :class:`Tolerance`.  ``progress`` is called with each amplitude's trials.
    With ``stop_at_failure`` the ladder stops at the first amplitude that misses.  Every
    argument is checked before the first replay: amplitudes positive finite numbers (rad) in
    ascending order, phases finite numbers (rad), frequency a positive finite number (Hz)."""
    amps = [float(a) for a in _numbers("amplitudes", amplitudes, "rad")]
    if not amps or any(not (math.isfinite(a) and a > 0) for a in amps):
        raise ValueError(f"amplitudes must be positive finite numbers (rad), got "
                         f"{list(amplitudes)!r}")
    if amps != sorted(amps):
        raise ValueError(f"amplitudes must be in ascending order, got {amps!r}")
    phs = _numbers("phases", phases, "rad")
    if not phs:
        raise ValueError("phases must not be empty")
    if not all(math.isfinite(p) for p in phs):
        raise ValueError(f"phases must be finite numbers (rad), got {list(phases)!r}")
    if not is_real(frequency, arrays=True):
        raise TypeError(f"frequency must be a real number (Hz), got {frequency!r} of type "
                        f"{type(frequency).__name__}")
    if not (math.isfinite(frequency) and frequency > 0):
        raise ValueError(f"frequency must be a positive finite number (Hz), got {frequency!r}")
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be None or a callable taking each amplitude's trials, "
                        f"got {progress!r} of type {type(progress).__name__}")
    if not isinstance(stop_at_failure, (bool, np.bool_)):
        raise TypeError(f"stop_at_failure must be True or False, got {stop_at_failure!r} of "
                        f"type {type(stop_at_failure).__name__}")
    if plan.arm is None:
        raise ValueError(f"plan {plan.task!r} has no arm trajectory ({plan.message})")
    t0, duration = float(plan.arm.t[0]), float(plan.arm.duration)

    def trial(a, ph):
        off = None if a == 0.0 else disturbance(a, frequency, ph, t0, duration)
        r = replay_plan(plan, library, mu_true, arm_offset=off, **replay_kw)
        return Trial(a, ph, r.reached, r.position_error, r.angle_error, r.message)

    out = Tolerance(plan.task, float(mu_true), float(frequency), nominal=trial(0.0, 0.0))
    if not out.nominal.reached:
        return out
    out.tolerated = 0.0
    passing = True
    for a in amps:
        row = [trial(a, ph) for ph in phs]
        out.trials.extend(row)
        if progress is not None:
            progress(row)
        missed = [t for t in row if not t.reached]
        if missed and out.failure is None:
            out.failure = missed[0]
        if missed:
            passing = False
            if stop_at_failure:
                break
        elif passing:
            out.tolerated = a
    return out
