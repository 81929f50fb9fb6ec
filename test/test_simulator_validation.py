"""Input validation of the hybrid simulator (dynmanip_core.simulator) and of the tracking-
tolerance study (dynmanip_core.robustness).

Every bad argument is refused with a ValueError (a bad value) or TypeError (not a number, or
the wrong kind of object) naming the argument and its value; none is clamped, ignored or
defaulted, and none hangs (the tests that once hung carry a short timeout).  The last tests
pin that valid input (numpy scalars, option values at the ends of their ranges) still runs.
"""
import dataclasses
import math
import re

import numpy as np
import pytest

from dynmanip_core.model import Arm, Contact, Motor, Obstacle, RigidObject, Surface
from dynmanip_core.plan import Plan
from dynmanip_core.robustness import disturbance, tracking_tolerance
from dynmanip_core.simulator import (SIM_DEFAULTS, SIM_OPTION_RANGES, FreeState,
                                     ObjectSimulator, replay_plan, simulate)
from test_simulator import swing_library, swing_plan as _swing_plan  # test/, beside this

MOTOR = Motor(rotor_inertia=0.15, peak_torque=150.0, max_speed=10.0, viscous=0.3, coulomb=2.0,
              torque_lag=0.004)
TOP_Y = 0.05
ARM = Arm("test_arm", 0.6, 1.22, 0.10, (-3.0, 3.0),
          (Surface("top", (-0.61, TOP_Y), (0.61, TOP_Y)),), MOTOR)  # top: 1.22 m long
HANG = pytest.mark.timeout(20)  # these once hung: fail fast if they do again


def re_repr(value):
    """repr(value) as a regular expression that matches it literally."""
    return re.escape(repr(value))


def box(half_w, half_h, mass=0.1, name="box"):
    return RigidObject(name, [[-half_w, -half_h], [half_w, -half_h], [half_w, half_h],
                              [-half_w, half_h]], mass, math.sqrt((half_w ** 2 + half_h ** 2) / 3))


BLOCK = box(0.038, 0.025, name="block")
ON_TOP = Contact("top", 0.61 + 0.2 - 0.038, edge=0)  # edge 0 flush, CM at link x = 0.2


def still(t):
    return 0.0, 0.0, 0.0


def sim(**kw):
    args = {"arm": ARM, "obj": BLOCK, "mu_true": 1.0, "contact": ON_TOP, "theta0": 0.0,
            "dtheta0": 0.0, **kw}
    return ObjectSimulator(**args)


def run(**kw):
    args = {"arm": ARM, "obj": BLOCK, "mu_true": 1.0, "contact": ON_TOP, "motion": still,
            "t_end": 0.05, **kw}
    return simulate(**args)


# --------------------------------------------------------------------------- 1. max_substep
@HANG
@pytest.mark.parametrize("value", [math.inf, 1e9, 2.0, math.nan, 1e-300, 0.0, -1e-4])
def test_max_substep_must_be_finite_and_in_range(value):
    with pytest.raises(ValueError, match=r"max_substep must be a positive finite number from "
                                         r"1e-07 to 1 s, got " + re_repr(value)):
        sim(max_substep=value)
    with pytest.raises(ValueError, match="max_substep"):
        run(max_substep=value)


@pytest.mark.parametrize("value", ["1e-4", True, None])
def test_max_substep_must_be_a_number(value):
    with pytest.raises(TypeError, match="max_substep must be .* got " + re_repr(value)):
        sim(max_substep=value)


@HANG
def test_a_step_shorter_than_a_billionth_of_max_substep_still_advances():
    """A remainder dt - tau above the loop's 1e-12 s but under max_substep * 1e-9 used to give
    zero substeps, and the step never advanced."""
    s = sim(max_substep=0.01)
    assert s.step(5e-12, 0.0, 0.0, 0.0) == []
    assert s.t == 5e-12 and s.mode == "grasp"


def test_max_substep_above_dt_is_one_substep_per_step():
    coarse = run(max_substep=1.0, dt=1e-3)
    exact = run(max_substep=1e-3, dt=1e-3)
    np.testing.assert_array_equal(coarse.x, exact.x)


def test_step_refuses_a_dt_of_more_than_a_million_substeps():
    with pytest.raises(ValueError, match=r"step: dt 1000.0 s is more than 1e\+06 substeps of "
                                         r"max_substep 0.0001 s"):
        sim().step(1e3, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- 2. options
BAD_OPTIONS = [
    ("event_tol", 0), ("event_tol", -1e-9), ("event_tol", math.nan), ("event_tol", 1.0),
    ("event_tol", 1e-300), ("event_tol", math.inf),
    ("penetration_window", -1e-3), ("penetration_window", math.nan),
    ("penetration_window", 0.0), ("penetration_window", 1.0),
    ("rest_speed", -1.0), ("rest_speed", math.nan), ("rest_speed", 0.0), ("rest_speed", 100.0),
    ("parallel_tol", math.nan), ("parallel_tol", -1e-3), ("parallel_tol", 2.0),
    ("max_events_per_step", 0), ("max_events_per_step", -5), ("max_events_per_step", 10 ** 9),
]


@HANG
@pytest.mark.parametrize("name, value", BAD_OPTIONS)
def test_every_option_value_is_range_checked_at_construction(name, value):
    with pytest.raises(ValueError, match=f"{name} must be .* from .* to .*, got "
                                         f"{re_repr(value)}"):
        sim(**{name: value})


@pytest.mark.parametrize("name, value", [
    ("event_tol", "x"), ("event_tol", None), ("penetration_window", "1e-3"),
    ("rest_speed", True), ("parallel_tol", [0.1]), ("max_events_per_step", 1.5),
    ("max_events_per_step", True), ("max_events_per_step", "200"),
])
def test_every_option_value_is_type_checked_at_construction(name, value):
    with pytest.raises(TypeError, match=f"{name} must be .* got {re_repr(value)} of type"):
        sim(**{name: value})


def test_the_options_cannot_be_changed_past_their_checks():
    # they are checked together at construction (event_tol below max_substep); a later
    # assignment bypassed the checks (event_tol 0 hangs an event's bisection, see below)
    s = sim()
    with pytest.raises(TypeError):
        s.opts["event_tol"] = 0.0
    assert s.opts["event_tol"] > 0


@HANG
def test_option_checks_in_simulate_fail_before_stepping():
    """event_tol 0 used to hang the first bisection; NaN or 1.0 silently located every event
    at the end of its substep."""
    flat = box(0.04, 0.01)
    for bad in (0, math.nan, 1.0):
        with pytest.raises(ValueError, match="event_tol"):
            simulate(ARM, flat, 0.3, Contact("top", 0.87, edge=0),
                     lambda t: (0.25 + 0.1 * t, 0.1, 0.0), 0.8, event_tol=bad)


def test_event_tol_must_be_smaller_than_max_substep():
    with pytest.raises(ValueError, match=r"event_tol \(5e-07 s\) must be smaller than "
                                         r"max_substep \(2e-07 s\)"):
        sim(max_substep=2e-7, event_tol=5e-7)


def test_the_defaults_lie_in_their_ranges():
    assert set(SIM_OPTION_RANGES) == set(SIM_DEFAULTS)
    for name, value in SIM_DEFAULTS.items():
        lo, hi, _, _ = SIM_OPTION_RANGES[name]
        assert lo <= value <= hi, name


# --------------------------------------------------------------------------- 3. initial state
@pytest.mark.parametrize("contact, kw, error, message", [
    (Contact("top", math.nan, edge=0), {}, ValueError, r"contact.s must be finite .* got nan"),
    (Contact("top", math.nan, vertex=0, psi=0.3), {}, ValueError,
     r"contact.s must be finite .* got nan"),
    (Contact("top", 5.0, vertex=0, psi=0.3), {}, ValueError,
     r"contact.s 5.0 puts vertex 0 off surface 'top' \(s from 0 to 1.22 m\)"),
    (Contact("top", -5.0, vertex=0, psi=0.3), {}, ValueError,
     r"contact.s -5.0 puts vertex 0 off surface 'top'"),
    (Contact("top", 0.2, edge=1.7), {}, TypeError,
     r"contact.edge must be an integer edge index \(0..3\), got 1.7 of type float"),
    (Contact("top", 0.2, edge=True), {}, TypeError, r"contact.edge must be an integer .* bool"),
    (Contact("top", 0.2, vertex=0.5, psi=0.3), {}, TypeError,
     r"contact.vertex must be an integer vertex index \(0..3\), got 0.5"),
    (ON_TOP, {"ds0": math.inf}, ValueError, r"ds0 must be finite .* got inf"),
    (ON_TOP, {"ds0": math.nan}, ValueError, r"ds0 must be finite .* got nan"),
    (ON_TOP, {"ds0": "0.1"}, TypeError, r"ds0 must be a real number .* got '0.1'"),
    (Contact("top", 0.5, vertex=0, psi=0.3), {"dpsi0": math.nan}, ValueError,
     r"dpsi0 must be finite .* got nan"),
    (ON_TOP, {"dpsi0": 1.0}, ValueError,
     r"dpsi0 \(1.0 rad/s\) must be 0 for a line contact"),
    (Contact("top", 0.5, edge=0, psi=0.3), {}, ValueError,
     r"a line contact \(edge 0\) lies flush; it takes no vertex \(None\) or psi \(0.3\)"),
    (Contact("top", 0.5, vertex=0), {}, TypeError,
     r"contact.psi must be a real number \(rad\): a point contact \(vertex 0\) needs"),
    (Contact("top", 0.5, vertex=0, psi="0.3"), {}, TypeError,
     r"contact.psi must be a real number .* got '0.3' of type str"),
    (Contact("top", 0.5, vertex=0, psi=math.nan), {}, ValueError,
     r"contact.psi must be finite .* got nan"),
    (Contact("top", "0.5", edge=0), {}, TypeError, r"contact.s must be a real number"),
    (FreeState(math.nan, 0.3, 0.0, 0.0, 0.0, 0.0), {}, ValueError,
     r"contact.x must be finite \(FreeState\), got nan"),
    (FreeState(0.1, 0.3, 0.0, 0.0, math.inf, 0.0), {}, ValueError,
     r"contact.dy must be finite \(FreeState\), got inf"),
    (FreeState("0.1", 0.3, 0.0, 0.0, 0.0, 0.0), {}, TypeError,
     r"contact.x must be a real number \(FreeState\), got '0.1'"),
    (FreeState(0.1, 0.3, 0.0, 0.0, 0.0, 0.0), {"ds0": 0.2}, ValueError,
     r"ds0 \(0.2\) and dpsi0 \(0.0\) apply to a contact start; a FreeState gives"),
])
def test_initial_state_is_checked(contact, kw, error, message):
    with pytest.raises(error, match=message):
        sim(contact=contact, **kw)


def test_a_point_contact_at_either_end_of_the_surface_is_on_it():
    for s in (0.0, 1.22, 1.22 + 1e-10):  # the config's 1e-9 m tolerance
        assert sim(contact=Contact("top", s, vertex=0, psi=0.3)).mode == "roll"


# --------------------------------------------------------------------------- 4. type coercion
@pytest.mark.parametrize("value", ["0.5", True, None, "abc", np.bool_(True)])
def test_mu_true_must_be_a_number(value):
    with pytest.raises(TypeError, match=r"mu_true must be a real number .* got "
                                        + re_repr(value)):
        run(mu_true=value)


@pytest.mark.parametrize("kw, message", [
    ({"dt": "0.01"}, r"dt must be a real number \(the step, s\), got '0.01' of type str"),
    ({"dt": True}, r"dt must be a real number .* got True of type bool"),
    ({"theta0": "0.1"}, r"theta0 must be a real number \(rad\), got '0.1'"),
    ({"dtheta0": False}, r"dtheta0 must be a real number .* got False"),
])
def test_simulate_refuses_strings_and_bools_as_numbers(kw, message):
    with pytest.raises(TypeError, match=message):
        run(**kw)


@pytest.mark.parametrize("kw, message", [
    ({"theta0": "0.1"}, r"theta0 must be a real number \(rad\), got '0.1'"),
    ({"dtheta0": True}, r"dtheta0 must be a real number .* got True"),
    ({"t0": "0"}, r"t0 must be a real number \(s\), got '0'"),
])
def test_simulator_refuses_strings_and_bools_as_numbers(kw, message):
    with pytest.raises(TypeError, match=message):
        sim(**kw)


@pytest.mark.parametrize("name, value", [
    ("dt", "0.001"), ("dt", True), ("theta", "0"), ("dtheta", None), ("ddtheta", "1"),
    ("jerk", True),
])
def test_step_refuses_non_numbers(name, value):
    s = sim()
    args = {"dt": 1e-3, "theta": 0.0, "dtheta": 0.0, "ddtheta": 0.0, name: value}
    with pytest.raises(TypeError, match=f"step: {name} must be a real number, got "
                                        f"{re_repr(value)} of type"):
        s.step(**args)
    assert s.t == 0.0 and s.events == []  # refused before anything changed


# --------------------------------------------------------------------------- 5. simulate
@pytest.mark.parametrize("kw, error, message", [
    ({"t_end": math.inf}, ValueError, r"t_end must be finite \(end time, s\), got inf"),
    ({"t_end": math.nan}, ValueError, r"t_end must be finite .* got nan"),
    ({"t_end": None}, TypeError, r"t_end must be a real number .* got None"),
    ({"t_end": "1"}, TypeError, r"t_end must be a real number .* got '1'"),
    ({"t0": None}, TypeError, r"t0 must be a real number .* got None"),
    ({"t0": "0"}, TypeError, r"t0 must be a real number .* got '0'"),
    ({"t0": math.nan}, ValueError, r"t0 must be finite \(start time, s\), got nan"),
    ({"dt": 1e-12}, ValueError,
     r"\(t_end - t0\) / dt = \(0.05 - 0.0\) / 1e-12 = 5e\+10 steps, more than the 1e\+07"),
    ({"t_end": 1e300, "dt": 1e-3}, ValueError, r"steps, more than the 1e\+07"),
    ({"world_surfaces": [1]}, TypeError,
     r"world_surfaces\[0\] must be a model.Surface or model.Obstacle, got 1 of type int"),
    ({"world_surfaces": Surface("floor", (-1, -1), (1, -1))}, TypeError,
     r"world_surfaces must be a sequence .* got a single Surface 'floor': wrap it in a tuple"),
    ({"world_surfaces": "floor"}, TypeError, r"world_surfaces must be a sequence .* 'floor'"),
    ({"world_surfaces": None}, TypeError, r"world_surfaces must be a sequence .* got None"),
    ({"world_surfaces": 3}, TypeError, r"world_surfaces must be a sequence .* got 3 of type"),
    ({"world_surfaces": [Obstacle("table", (0, -1), (1, -1), thickness=-0.02)]}, ValueError,
     r"world_surfaces\[0\] \('table'\): obstacle thickness must be a positive finite"),
    ({"world_surfaces": [Surface("dot", (0, -1), (0, -1))]}, ValueError,
     r"world_surfaces\[0\] \('dot'\): start .* must be finite, distinct points"),
    ({"motion": lambda t: (0.0, 0.0)}, TypeError,
     r"motion\(t\) must return a sequence \(theta, dtheta, ddtheta\) of three numbers "
     r"\(rad, rad/s, rad/s\^2\); at t=0.0 it returned \(0.0, 0.0\)"),
    ({"motion": lambda t: 0.0}, TypeError, r"motion\(t\) must return a sequence"),
    ({"motion": lambda t: ("0", 0.0, 0.0)}, TypeError,
     r"motion\(t\) must return \(theta, dtheta, ddtheta\) as real numbers"),
    ({"motion": lambda t: (0.0, math.nan, 0.0)}, ValueError,
     r"motion\(t\) must return a finite \(theta, dtheta, ddtheta\); at t=0.0"),
    ({"breaks": ["a"]}, TypeError, r"breaks must be a sequence of times"),
    ({"breaks": ["0.01"]}, TypeError, r"breaks must be a sequence of times"),
])
def test_simulate_checks_its_arguments_first(kw, error, message):
    with pytest.raises(error, match=message):
        run(**kw)


def test_a_motion_that_goes_bad_later_is_named():
    def motion(t):
        return (0.0, 0.0, 0.0) if t < 0.02 else (0.0, 0.0)
    with pytest.raises(TypeError, match=r"motion\(t\) must return .* at t=0.02"):
        run(motion=motion)


# --------------------------------------------------------------------------- 6. replay
def swing_plan(success=True):
    """test_simulator's hand-built plan (the block held on the top while the arm swings 0 ->
    0.5 rad and holds), ``success`` as given."""
    return dataclasses.replace(_swing_plan(BLOCK, ON_TOP), success=success)


SWING_LIBRARY = swing_library(BLOCK, ON_TOP)


@pytest.mark.parametrize("settle", [-0.5, 0.0, math.inf, math.nan])
def test_replay_requires_a_positive_finite_settle(library, carry, settle):
    """settle <= 0 used to cut the replay short and judge the shortened run (a carry with
    settle -0.5 'reached' its goal), inf overflowed, NaN blamed t_end; the CLI refuses them."""
    with pytest.raises(ValueError, match=r"settle must be a positive finite number of "
                                         r"seconds .* got " + re_repr(settle)):
        replay_plan(carry, library, 1.6, settle=settle)


def test_replay_refuses_a_settle_that_is_not_a_number_or_too_long():
    with pytest.raises(TypeError, match=r"settle must be a real number .* got '1'"):
        replay_plan(swing_plan(), SWING_LIBRARY, 1.6, settle="1")
    with pytest.raises(ValueError, match=r"settle 1000000000.0 s after the plan's 1.5 s, at dt "
                                         r"0.001 s, is more than the 1e\+07 steps"):
        replay_plan(swing_plan(), SWING_LIBRARY, 1.6, settle=1e9)


@pytest.mark.parametrize("offset, error, message", [
    (5, TypeError, r"arm_offset must be None or a callable .* got 5 of type int"),
    (lambda t: (0.0, 0.0), TypeError,
     r"arm_offset\(t\) must return a sequence \(dtheta, d dtheta/dt, d2 dtheta/dt2\) of "
     r"exactly three numbers"),
    (lambda t: (0.0, 0.0, 0.0, 0.0), TypeError, r"exactly three numbers"),
    (lambda t: ("0", 0.0, 0.0), TypeError, r"arm_offset\(t\) must return .* as real numbers"),
    (lambda t: (math.nan, 0.0, 0.0), ValueError, r"arm_offset\(t\) must return a finite"),
])
def test_replay_checks_the_arm_offset(offset, error, message):
    with pytest.raises(error, match=message):
        replay_plan(swing_plan(), SWING_LIBRARY, 1.6, arm_offset=offset, settle=0.1)


@pytest.mark.parametrize("pose, error, message", [
    ("abc", ValueError, r"plan 'swing': goal has no 'pose' \[x, y, phi\] .* \(got 'abc'\)"),
    ([math.nan, 0.0, 0.0], ValueError, r"plan 'swing': goal pose x must be finite, got nan"),
    ([0.0, 0.0, math.inf], ValueError, r"goal pose phi must be finite, got inf"),
    (["a", 0.0, 0.0], TypeError, r"plan 'swing': goal pose x must be a real number, got 'a'"),
    (5, ValueError, r"goal has no 'pose' .* \(got 5\)"),
])
def test_replay_checks_the_goal_pose_before_simulating(pose, error, message):
    p = swing_plan()
    p.goal = {"pose": pose}
    with pytest.raises(error, match=message):
        replay_plan(p, SWING_LIBRARY, 1.6)


def test_replay_refuses_a_failed_plan():
    """A plan the planner failed has no arm trajectory; one marked failed that still carries
    a motion used to be replayed (and 'reach' its goal): neither is a plan to replay."""
    failed = dataclasses.replace(swing_plan(), success=False, message="pretend failure")
    with pytest.raises(ValueError, match=r"plan 'swing' failed \(success=False: pretend "
                                         r"failure\): a failed plan has no planned motion"):
        replay_plan(failed, SWING_LIBRARY, 1.6)
    with pytest.raises(ValueError, match=r"failed \(success=False: no plan\)"):
        replay_plan(Plan(task="swing", success=False, message="no plan"), SWING_LIBRARY, 1.6)


def test_replay_refuses_a_string_mu_true():
    with pytest.raises(TypeError, match=r"mu_true must be a real number .* got '1.6'"):
        replay_plan(swing_plan(), SWING_LIBRARY, "1.6")


# --------------------------------------------------------------------------- robustness
@pytest.mark.parametrize("kw, error, message", [
    ({"amplitudes": "0.001"}, TypeError, r"amplitudes must be a sequence of numbers \(rad\)"),
    ({"amplitudes": 1e-3}, TypeError, r"amplitudes must be a sequence of numbers .* got 0.001"),
    ({"amplitudes": (True,)}, TypeError, r"amplitudes must be .* with True of type bool"),
    ({"amplitudes": ("1e-3",)}, TypeError, r"amplitudes must be .* with '1e-3' of type str"),
    ({"phases": (math.nan,)}, ValueError, r"phases must be finite numbers \(rad\), got \[nan\]"),
    ({"phases": ("x",)}, TypeError, r"phases must be a sequence of numbers .* 'x' of type str"),
    ({"phases": 0.0}, TypeError, r"phases must be a sequence of numbers \(rad\), got 0.0"),
    ({"frequency": "x"}, TypeError, r"frequency must be a real number \(Hz\), got 'x'"),
    ({"frequency": True}, TypeError, r"frequency must be a real number .* got True"),
    ({"frequency": 0.0}, ValueError, r"frequency must be a positive finite number \(Hz\)"),
    ({"frequency": math.inf}, ValueError, r"frequency must be a positive finite number"),
    ({"progress": 5}, TypeError, r"progress must be None or a callable"),
    ({"stop_at_failure": "no"}, TypeError, r"stop_at_failure must be True or False, got 'no'"),
    ({"settle": -1.0}, ValueError, r"settle must be a positive finite number"),
])
def test_tracking_tolerance_checks_every_argument_before_replaying(kw, error, message):
    args = {"amplitudes": (1e-3,), "phases": (0.0,), **kw}
    with pytest.raises(error, match=message):
        tracking_tolerance(swing_plan(), SWING_LIBRARY, 1.6, **args)


@pytest.mark.parametrize("kw, name", [
    ({"amplitude": True}, "amplitude"), ({"frequency": "4"}, "frequency"),
    ({"duration": None}, "duration"), ({"phase": "x"}, "phase"), ({"t0": None}, "t0"),
])
def test_disturbance_refuses_non_numbers_by_name(kw, name):
    args = {"amplitude": 1e-3, "frequency": 4.0, "phase": 0.0, "t0": 0.0, "duration": 1.0, **kw}
    with pytest.raises(TypeError, match=f"{name} must be a real number, got "):
        disturbance(**args)


# --------------------------------------------------------------------------- valid input
def test_numpy_scalars_and_ints_are_numbers_and_give_the_same_result():
    a = simulate(ARM, BLOCK, 1.0, ON_TOP, lambda t: (0.5 * t * t, t, 1.0), 0.3, dt=1e-3)
    b = simulate(ARM, BLOCK, np.float32(1.0), Contact("top", np.float64(ON_TOP.s),
                                                      edge=np.int64(0)),
                 lambda t: (np.float64(0.5 * t * t), np.float64(t), 1), np.float64(0.3),
                 dt=np.float64(1e-3), t0=np.int64(0), max_substep=np.float64(1e-4),
                 max_events_per_step=np.int64(200), event_tol=np.float64(1e-9))
    for k in ("x", "y", "phi", "dx", "dy", "dphi", "load_torque"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def test_option_values_at_the_ends_of_their_ranges_are_accepted():
    for name, (lo, hi, _, _) in SIM_OPTION_RANGES.items():
        for value in (lo, hi):
            kw = {name: value}
            if name == "max_substep" and value == lo:
                kw["event_tol"] = 1e-9
            if name == "event_tol" and value == hi:
                kw["max_substep"] = 1e-4
            s = sim(**kw)
            s.step(1e-3, 0.0, 0.0, 0.0)
            assert s.mode == "grasp", (name, value)


def test_replay_of_a_valid_plan_still_reaches_its_goal():
    r = replay_plan(swing_plan(), SWING_LIBRARY, 1.6, settle=0.2)
    assert r.reached and r.failure is None and r.position_error < 1e-9
