"""Argument checks of the public Python entry points: the planner (plan, plan_task,
plan_sequence, verify_plan), the B-spline (UniformCubicBSpline), the flight helpers
(dynmanip_core.flight) and the roll integration (roll.integrate_roll).

A bad argument raises a ValueError or TypeError whose message names the argument, its value
and what is expected; nothing is clamped, truncated or defaulted in its place.  The checks
sit at the entry points only: the planner's per-evaluation path (bases_0123, RollRK4, the
compiled kernels) is left unchecked, and a valid request gives the same numbers as before.
"""
import copy
import math

import numpy as np
import pytest

from dynmanip_core import flight as F
from dynmanip_core import planner
from dynmanip_core.bspline import UniformCubicBSpline
from dynmanip_core.config import load_library
from dynmanip_core.model import RigidObject
from dynmanip_core.roll import RollGeometry, RollRK4, integrate_roll

LIB = load_library()
CARRY = LIB.tasks["carry"]


def cases(table, names="what,call,exc,pattern"):
    """Parametrize a test by a table of refusals, each row's first entry its id."""
    return pytest.mark.parametrize(names, table, ids=[row[0] for row in table])
NAN, INF = float("nan"), float("inf")


# ------------------------------------------------------------------------ 1. plan requests

BAD_PLAN_REQUESTS = [
    # (id, keyword arguments of plan(LIB, "carry", ...), exception, message pattern)
    ("n_random -1", {"n_random": -1}, ValueError, r"n_random must be an integer >= 0.*got -1"),
    ("n_random 2.5", {"n_random": 2.5}, TypeError, r"n_random must be an integer >= 0.*2\.5"),
    ("n_random '2'", {"n_random": "2"}, TypeError, r"n_random must be an integer.*'2'"),
    ("n_random True", {"n_random": True}, TypeError, r"n_random must be an integer.*True"),
    ("workers 0", {"workers": 0}, ValueError, r"workers must be an integer >= 1.*got 0"),
    ("workers 1.5", {"workers": 1.5}, ValueError, r"workers must be an integer >= 1"),
    ("overrides str", {"overrides": "x"}, TypeError, r"overrides must be a mapping.*got str 'x'"),
    ("overrides list", {"overrides": [("initial_theta", 0.1)]}, TypeError,
     r"overrides must be a mapping.*got list"),
    ("overrides key", {"overrides": {1: 0.1}}, TypeError,
     r"overrides must be a mapping.*keys must be strings, got the key 1"),
    ("options str", {"options": "x"}, TypeError, r"options must be a mapping.*got str 'x'"),
    ("options list", {"options": [("maxiter", 3)]}, TypeError,
     r"options must be a mapping.*got list"),
    ("progress", {"progress": "x"}, TypeError, r"progress must be a callable.*'x'"),
]


@cases(BAD_PLAN_REQUESTS, "what,kwargs,exc,pattern")
def test_plan_refuses_a_bad_request(what, kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        planner.plan(LIB, "carry", cache=False, **kwargs)


BAD_PLAN_TASK_REQUESTS = [b for b in BAD_PLAN_REQUESTS if "overrides" not in b[1]]


@cases(BAD_PLAN_TASK_REQUESTS, "what,kwargs,exc,pattern")
def test_plan_task_refuses_a_bad_request(what, kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        planner.plan_task(LIB, CARRY, **kwargs)


def test_plan_task_refuses_negative_n_random():
    # planned as n_random=0 before
    with pytest.raises(ValueError, match=r"n_random must be an integer >= 0.*got -3"):
        planner.plan_task(LIB, CARRY, n_random=-3)


def test_plan_task_wants_a_task_record_not_a_name():
    with pytest.raises(TypeError, match=r"plan_task needs a Task record, e\.g\. "
                                        r"library\.tasks\['carry'\], got the name 'carry'; "
                                        r"plan\(library, 'carry'\)"):
        planner.plan_task(LIB, "carry")
    with pytest.raises(TypeError, match=r"got the Sequence 'demo'; plan_sequence"):
        planner.plan_task(LIB, LIB.sequences["demo"])


def test_plan_sequence_checks_its_request():
    seq = LIB.sequences["demo"]
    with pytest.raises(ValueError, match=r"n_random must be an integer >= 0.*got -1"):
        planner.plan_sequence(LIB, seq, n_random=-1)
    with pytest.raises(TypeError, match=r"options must be a mapping"):
        planner.plan_sequence(LIB, seq, options="x")
    with pytest.raises(TypeError, match=r"plan_sequence needs a Sequence record.*'demo'"):
        planner.plan_sequence(LIB, "demo")


def test_plan_refuses_a_name_that_is_not_a_string():
    with pytest.raises(TypeError, match=r"name must be the name \(str\) of a task"):
        planner.plan(LIB, ["carry"])


def test_plan_accepts_a_numpy_integer_n_random_as_the_int():
    a = planner.plan(LIB, "carry", n_random=np.int64(0), cache=False)
    b = planner.plan(LIB, "carry", n_random=0, cache=False)
    assert a.success and np.array_equal(a.arm.theta, b.arm.theta)


# --------------------------------------------------------------------------- 2. verify_plan

@pytest.fixture(scope="module")
def carry_plan():
    p = planner.plan(LIB, "carry", n_random=0)
    assert p.success, p.message
    return p


@pytest.fixture(scope="module")
def throw_plan():
    p = planner.plan(LIB, "throw", n_random=0)
    assert p.success, p.message
    return p


def _altered(p, change):
    q = copy.deepcopy(p)
    change(q)
    return q


def _set_knot(i, v):
    return lambda q: q.knots.__setitem__(i, v)


def _set_duration(k, v):
    return lambda q: q.durations.__setitem__(k, v)


def _drop_dtheta(q):
    q.spec["initial_theta"] = 0.1
    q.spec.pop("initial_dtheta")


BAD_SOLUTIONS = [
    # (id, change to the carry plan, exception, message pattern)
    ("mu nan", lambda q: setattr(q, "mu", NAN), ValueError,
     r"plan 'carry': mu must be finite .*got nan"),
    ("mu str", lambda q: setattr(q, "mu", "0.3"), TypeError, r"plan 'carry': mu must be a number"),
    ("knot nan", _set_knot(2, NAN), ValueError,
     r"plan 'carry': knots\[2\] must be finite, got nan"),
    ("knot inf", _set_knot(0, INF), ValueError, r"knots\[0\] must be finite, got inf"),
    ("knot str", _set_knot(1, "a"), TypeError, r"knots\[1\] must be a number, got 'a'"),
    ("knot short", lambda q: q.knots.pop(), ValueError,
     r"plan 'carry': expected 7 knots \(task 'carry' has knots: 7\), got 6"),
    ("knot extra", lambda q: q.knots.append(0.1), ValueError, r"expected 7 knots .*got 8"),
    ("durations empty", lambda q: setattr(q, "durations", {}), ValueError,
     r"plan 'carry': durations must give exactly the task's phases g1; missing 'g1'"),
    ("durations extra", _set_duration("flight", 0.3), ValueError,
     r"durations must give exactly the task's phases g1; unknown 'flight'"),
    ("duration nan", _set_duration("g1", NAN), ValueError,
     r"plan 'carry': durations\['g1'\] must be a finite duration > 0 \(s\), got nan"),
    ("duration -1", _set_duration("g1", -1.0), ValueError,
     r"durations\['g1'\] must be a finite duration > 0 \(s\), got -1\.0"),
    ("duration 0", _set_duration("g1", 0.0), ValueError, r"durations\['g1'\] must be a finite"),
    ("duration None", _set_duration("g1", None), TypeError,
     r"durations\['g1'\] must be a number \(s\), got None"),
    ("spec without initial_dtheta", _drop_dtheta, ValueError,
     r"plan 'carry': spec gives initial_theta 0\.1 but no initial_dtheta"),
    ("spec initial_theta nan", lambda q: q.spec.__setitem__("initial_theta", NAN), ValueError,
     r"plan 'carry': spec initial_theta must be a finite number, got nan"),
]


@cases(BAD_SOLUTIONS, "what,change,exc,pattern")
def test_verify_plan_refuses_a_solution_that_does_not_fit_the_task(carry_plan, what, change,
                                                                    exc, pattern):
    with pytest.raises(exc, match=pattern):
        planner.verify_plan(LIB, _altered(carry_plan, change))


@pytest.mark.parametrize("value", [NAN, -1.0, 0.0])
def test_verify_plan_refuses_a_bad_flight_duration(throw_plan, value):
    with pytest.raises(ValueError, match=r"plan 'throw': durations\['flight'\] must be a "
                                         r"finite duration > 0"):
        planner.verify_plan(LIB, _altered(throw_plan, _set_duration("flight", value)))


@pytest.mark.parametrize("density,exc", [(4.5, TypeError), (NAN, TypeError), ("4", TypeError),
                                         (True, TypeError), (None, TypeError), (3, ValueError),
                                         (0, ValueError), (-4, ValueError)])
def test_verify_plan_refuses_a_bad_density(carry_plan, density, exc):
    with pytest.raises(exc, match=r"density must be an integer >= 4 \(re-check samples per "
                                  r"planner sample interval\), got " + repr(density)
                                  .replace(".", r"\.")):
        planner.verify_plan(LIB, carry_plan, density=density)


def test_verify_plan_refuses_what_is_not_a_plan():
    with pytest.raises(TypeError, match=r"plan must be a Plan"):
        planner.verify_plan(LIB, {"task": "carry"})


def test_verify_plan_still_verifies_a_good_plan(carry_plan, throw_plan):
    for p in (carry_plan, throw_plan):
        result = planner.verify_plan(LIB, p, density=np.int64(4))
        assert result["feasible"], result["violations"]
    assert planner.verify_plan(LIB, carry_plan, density=8)["feasible"]
    failed = planner.Plan(task="carry", success=False, message="no plan")
    assert not planner.verify_plan(LIB, failed)["feasible"]  # no solution: not checked


# ------------------------------------------------------------------------------ 3. B-spline

@pytest.mark.parametrize("n,exc", [(NAN, ValueError), (INF, ValueError), (None, TypeError),
                                   ("5", TypeError), (True, TypeError), (4.5, ValueError),
                                   (3, ValueError)])
def test_spline_constructor_refuses_a_bad_knot_count(n, exc):
    with pytest.raises(exc, match=r"n_knots must be an integer >= 4 .*got " +
                       repr(n).replace(".", r"\.")):
        UniformCubicBSpline(n)


def test_spline_constructor_keeps_integer_counts():
    assert UniformCubicBSpline(np.int64(5)).n_knots == 5
    assert UniformCubicBSpline(7).n_segments == 4


SPLINE = UniformCubicBSpline(7)
T3 = np.linspace(0.0, 1.0, 3)

BAD_SPLINE_CALLS = [
    # (id, call, exception, message pattern)
    ("bases_array T inf", lambda: SPLINE.bases_array(T3, INF), ValueError,
     r"duration T must be > 0 and finite \(s\), got inf"),
    ("bases T None", lambda: SPLINE.bases(T3, None), TypeError,
     r"duration T must be a real number > 0 \(s\), got None"),
    ("bases T str", lambda: SPLINE.bases(T3, "1"), TypeError, r"duration T must be a real number"),
    ("bases_array t None", lambda: SPLINE.bases_array(None, 1.0), TypeError,
     r"t must be a sample time or a 1-D array of sample times \(s\), got None"),
    ("bases_array t nan", lambda: SPLINE.bases_array(np.array([0.1, NAN]), 1.0), ValueError,
     r"t must be finite sample times \(s\), got nan at index 1"),
    ("bases_array t 2-D", lambda: SPLINE.bases_array(np.zeros((2, 2)), 1.0), ValueError,
     r"t must be a sample time or a 1-D array .*got an array of shape \(2, 2\)"),
    ("bases_array t str", lambda: SPLINE.bases_array("a", 1.0), TypeError,
     r"t must be a sample time"),
    ("orders 0.5", lambda: SPLINE.bases_array(T3, 1.0, (0.5,)), TypeError,
     r"derivative orders must be integers 0\.\.3, got \(0\.5,\)"),
    ("orders 1.0", lambda: SPLINE.bases(T3, 1.0, (0, 1.0)), TypeError,
     r"derivative orders must be integers 0\.\.3, got \(0, 1\.0\)"),
    ("orders True", lambda: SPLINE.bases(T3, 1.0, (True,)), TypeError,
     r"derivative orders must be integers 0\.\.3, got \(True,\)"),
    ("orders 4", lambda: SPLINE.bases(T3, 1.0, (4,)), ValueError,
     r"derivative orders must be 0\.\.3, got \(4,\)"),
    ("orders int", lambda: SPLINE.bases(T3, 1.0, 1), TypeError,
     r"orders must be a sequence of derivative orders .*got 1"),
    ("orders empty", lambda: SPLINE.evaluate(np.zeros(7), 1.0, T3, ()), ValueError,
     r"orders must name at least one derivative order"),
    ("basis order 1.9", lambda: SPLINE.basis(T3, 1.0, order=1.9), TypeError,
     r"order must be an integer 0\.\.3 \(the derivative order\), got 1\.9"),
    ("basis order 5", lambda: SPLINE.basis(T3, 1.0, order=5), ValueError,
     r"order must be an integer 0\.\.3.*got 5"),
    ("evaluate T inf", lambda: SPLINE.evaluate(np.zeros(7), INF, T3), ValueError,
     r"duration T must be > 0 and finite"),
    ("initial_knots theta0 nan", lambda: SPLINE.initial_knots(NAN, 0.0, 1.0), ValueError,
     r"theta0 must be a finite number, got nan"),
    ("initial_knots dtheta0 inf", lambda: SPLINE.initial_knots(0.0, INF, 1.0), ValueError,
     r"dtheta0 must be a finite number, got inf"),
    ("initial_knots theta0 None", lambda: SPLINE.initial_knots(None, 0.0, 1.0), TypeError,
     r"theta0 must be a finite number, got None"),
    ("initial_knots T inf", lambda: SPLINE.initial_knots(0.0, 0.0, INF), ValueError,
     r"duration T must be > 0 and finite \(s\), got inf"),
    ("initial_knots shape nan", lambda: SPLINE.initial_knots(0.0, 0.0, 1.0, np.full(7, NAN)),
     ValueError, r"shape must be finite"),
    ("duration_derivative T 0", lambda: SPLINE.duration_derivative(np.ones((3, 3)), T3, 0),
     ValueError, r"duration T must be > 0 and finite \(s\), got 0"),
    ("duration_derivative T inf", lambda: SPLINE.duration_derivative(np.ones((3, 3)), T3, INF),
     ValueError, r"duration T must be > 0 and finite"),
    ("duration_derivative shape", lambda: SPLINE.duration_derivative(np.ones((3, 4)), T3, 1.0),
     ValueError, r"values must have shape \(k_max \+ 2, 3\) .*got \(3, 4\)"),
    ("duration_derivative one order",
     lambda: SPLINE.duration_derivative(np.ones((1, 3)), T3, 1.0), ValueError,
     r"values must have shape \(k_max \+ 2, 3\)"),
]


@cases(BAD_SPLINE_CALLS)
def test_spline_refuses_bad_arguments(what, call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()


def test_spline_checks_leave_the_values_as_they_were():
    # the same numbers through the checked entry points and the unchecked hot path
    s = UniformCubicBSpline(9)
    t = np.linspace(0.0, 0.7, 41)
    B = s.bases_array(t, 0.7, (0, 1, 2, 3))
    assert np.array_equal(B, s.bases_0123(t, 0.7))
    assert np.array_equal(s.bases_array(list(t), np.float64(0.7), [0, 1, 2, 3]), B)
    assert np.array_equal(s.basis(t, 0.7, order=np.int64(2)), B[2])
    assert s.bases_array(0.35, 0.7, (0,)).shape == (1, 1, 9)  # a scalar time
    assert s.bases_array(np.array([]), 0.7, (0,)).shape == (1, 0, 9)  # no times


# -------------------------------------------------------------------------------- 4. flight

BAR = RigidObject("bar", [[-0.2, -0.01], [0.2, -0.01], [0.2, 0.01], [-0.2, 0.01]], 1.0, 0.1)
X0, V0 = np.array([0.0, 0.5]), np.array([0.0, 1.0])


def _landing(**kw):
    args = dict(obj=BAR, x0=X0, v0=V0, phi0=0.0, omega0=7.0, point=(0.0, 0.0),
                normal=(0.0, 1.0), t_max=2.0)
    args.update(kw)
    return F.polygon_landing_time(**args)


BAD_FLIGHT_CALLS = [
    ("bang_bang A -1", lambda: F.bang_bang(0, 0, 1, A=-1), ValueError,
     r"A must be a finite acceleration bound > 0 \(rad/s\^2\), got -1"),
    ("bang_bang A 0", lambda: F.bang_bang(0, 0, 1, A=0), ValueError, r"A must be .*got 0"),
    ("bang_bang A nan", lambda: F.bang_bang(0, 0, 1, A=NAN), ValueError, r"A must be .*got nan"),
    ("bang_bang A inf", lambda: F.bang_bang(0, 0, 1, A=INF), ValueError, r"A must be .*got inf"),
    ("bang_bang A None", lambda: F.bang_bang(0, 0, 1, A=None), TypeError,
     r"A must be a real number, got None"),
    ("bang_bang theta_c nan", lambda: F.bang_bang(0, 0, NAN, 10.0), ValueError,
     r"theta_c must be finite, got nan"),
    ("bang_bang_time_gradient A -1", lambda: F.bang_bang_time_gradient(0, 0, 1, -1),
     ValueError, r"A must be a finite acceleration bound > 0"),
    ("bang_bang_profile A -10",
     lambda: F.bang_bang_profile(0, 0, 1, -10, np.linspace(0, 1, 5)), ValueError,
     r"A must be a finite acceleration bound > 0 .*got -10"),
    ("bang_bang_profile t nan",
     lambda: F.bang_bang_profile(0, 0, 1, 10, np.array([0.1, NAN])), ValueError,
     r"t must be finite times >= 0 .*got nan at index \(1,\)"),
    ("bang_bang_profile t < 0", lambda: F.bang_bang_profile(0, 0, 1, 10, -0.5), ValueError,
     r"t must be finite times >= 0 .*got -0\.5"),
    ("landing t_max -1", lambda: _landing(t_max=-1), ValueError,
     r"t_max must be a finite time > 0 \(s\), got -1"),
    ("landing t_max nan", lambda: _landing(t_max=NAN), ValueError,
     r"t_max must be a finite time > 0 \(s\), got nan"),
    ("landing n_grid 0", lambda: _landing(n_grid=0), ValueError,
     r"n_grid must be an integer >= 1 \(grid intervals\), got 0"),
    ("landing n_grid -1", lambda: _landing(n_grid=-1), ValueError, r"n_grid must be .*got -1"),
    ("landing n_grid 2.5", lambda: _landing(n_grid=2.5), TypeError, r"n_grid must be .*got 2\.5"),
    ("landing normal zero", lambda: _landing(normal=(0.0, 0.0)), ValueError,
     r"normal must be a unit vector \(length 1 within 1e-09\), got \(0\.0, 0\.0\) of length 0"),
    ("landing normal long", lambda: _landing(normal=(0.0, 2.0)), ValueError,
     r"normal must be a unit vector .*of length 2"),
    ("landing x0 3-D", lambda: _landing(x0=(0.0, 0.5, 0.0)), ValueError,
     r"x0 must have shape \(2,\)"),
    ("landing phi0 nan", lambda: _landing(phi0=NAN), ValueError, r"phi0 must be finite"),
    ("landing obj", lambda: _landing(obj=None), TypeError, r"obj must be a RigidObject"),
    ("ballistic normal zero", lambda: F.ballistic_landing_time(X0, V0, (0, 0), (0, 0)),
     ValueError, r"normal must be a unit vector .*of length 0"),
    ("ballistic normal long", lambda: F.ballistic_landing_time(X0, V0, (0, 0), (0, 2)),
     ValueError, r"normal must be a unit vector .*of length 2"),
    ("ballistic normal 3-D", lambda: F.ballistic_landing_time(X0, V0, (0, 0), (0, 1, 0)),
     ValueError, r"normal must have shape \(2,\)"),
    ("ballistic v0 nan", lambda: F.ballistic_landing_time(X0, (NAN, 1.0), (0, 0), (0, 1)),
     ValueError, r"v0 must be finite"),
    ("ballistic point None", lambda: F.ballistic_landing_time(X0, V0, None, (0, 1)),
     TypeError, r"point must be a 2-vector"),
]


@cases(BAD_FLIGHT_CALLS)
def test_flight_refuses_bad_arguments(what, call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()


def test_flight_checks_leave_good_calls_as_they_were():
    t, k = _landing()
    assert 0 < t < 2.0 and k in range(4)
    assert _landing(n_grid=1, t_max=0.1) == (None, None)  # does not land by t_max
    n = (np.sin(0.3), np.cos(0.3))  # unit to rounding
    assert F.ballistic_landing_time((0.2, 0.5), (-0.5, 3.0), (0.0, 0.3), n) > 0
    assert F.bang_bang(0.0, 0.0, 1.0, 50.0) == pytest.approx((2 * math.sqrt(1 / 50), math.sqrt(
        1 / 50), 50.0))


# ---------------------------------------------------------------------------------- 5. roll

GEOM = RollGeometry(P=np.array([0.5, 0.05]), beta=0.0, vertex_B=np.array([0.03, -0.03]),
                    rho=0.02, mass=0.1, tangent=np.array([1.0, 0.0]),
                    normal=np.array([0.0, 1.0]))
U5 = np.zeros((5, 3))  # N = 2 steps
SENS = (np.zeros((5, 3, 2)), np.zeros(2), np.zeros((2, 2)))

BAD_ROLL_CALLS = [
    ("u_half (5, 2)", lambda: integrate_roll(GEOM, np.zeros((5, 2)), 0.01, (0.1, 0.0)),
     ValueError, r"u_half must have shape \(2N \+ 1, 3\).*got shape \(5, 2\)"),
    ("u_half (4, 3)", lambda: integrate_roll(GEOM, np.zeros((4, 3)), 0.01, (0.1, 0.0)),
     ValueError, r"u_half must have shape \(2N \+ 1, 3\).*odd number.*got shape \(4, 3\)"),
    ("u_half (0, 3)", lambda: integrate_roll(GEOM, np.zeros((0, 3)), 0.01, (0.1, 0.0)),
     ValueError, r"u_half must have shape \(2N \+ 1, 3\).*got shape \(0, 3\)"),
    ("u_half 1-D", lambda: integrate_roll(GEOM, np.zeros(3), 0.01, (0.1, 0.0)),
     ValueError, r"u_half must have shape \(2N \+ 1, 3\).*got shape \(3,\)"),
    ("u_half None", lambda: integrate_roll(GEOM, None, 0.01, (0.1, 0.0)), TypeError,
     r"u_half must be an array of numbers, got None"),
    ("y0 3 elements", lambda: integrate_roll(GEOM, U5, 0.01, (0.1, 0.0, 5.0)), ValueError,
     r"y0 must be \(psi0, dpsi0\), shape \(2,\), got shape \(3,\)"),
    ("y0 1 element", lambda: integrate_roll(GEOM, U5, 0.01, (0.1,)), ValueError,
     r"y0 must be \(psi0, dpsi0\), shape \(2,\), got shape \(1,\)"),
    ("y0 nan", lambda: integrate_roll(GEOM, U5, 0.01, (NAN, 0.0)), ValueError,
     r"y0 must be finite"),
    ("h nan", lambda: integrate_roll(GEOM, U5, NAN, (0.1, 0.0)), ValueError,
     r"h must be a finite step > 0 \(s\), got nan"),
    ("h 0", lambda: integrate_roll(GEOM, U5, 0.0, (0.1, 0.0)), ValueError,
     r"h must be a finite step > 0"),
    ("h None", lambda: integrate_roll(GEOM, U5, None, (0.1, 0.0)), TypeError,
     r"h must be a real number > 0"),
    ("du_half rows", lambda: integrate_roll(GEOM, U5, 0.01, (0.1, 0.0), np.zeros((3, 3, 2)),
                                            *SENS[1:]),
     ValueError, r"du_half must have shape \(5, 3, n\) .*got shape \(3, 3, 2\)"),
    ("du_half 2-D", lambda: integrate_roll(GEOM, U5, 0.01, (0.1, 0.0), np.zeros((5, 3)),
                                           *SENS[1:]),
     ValueError, r"du_half must have shape \(5, 3, n\)"),
    ("dh length", lambda: integrate_roll(GEOM, U5, 0.01, (0.1, 0.0), SENS[0], np.zeros(3),
                                         SENS[2]),
     ValueError, r"dh must have shape \(2,\) .*got shape \(3,\)"),
    ("dy0 shape", lambda: integrate_roll(GEOM, U5, 0.01, (0.1, 0.0), SENS[0], SENS[1],
                                         np.zeros((2, 3))),
     ValueError, r"dy0 must have shape \(2, 2\) .*got shape \(2, 3\)"),
    ("du_half without dh", lambda: integrate_roll(GEOM, U5, 0.01, (0.1, 0.0), SENS[0]),
     ValueError, r"sensitivities need du_half, dh and dy0 together; got du_half without dh, "
                 r"dy0"),
    ("dh without du_half", lambda: integrate_roll(GEOM, U5, 0.01, (0.1, 0.0), None, *SENS[1:]),
     ValueError, r"sensitivities need du_half, dh and dy0 together; got dh, dy0 without "
                 r"du_half"),
]


@cases(BAD_ROLL_CALLS)
def test_integrate_roll_refuses_bad_arguments(what, call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()


def test_integrate_roll_checks_leave_the_values_as_they_were():
    rng = np.random.default_rng(3)
    u = rng.normal(0.0, 0.5, (9, 3))
    du, dh, dy0 = rng.normal(size=(9, 3, 4)), rng.normal(size=4), rng.normal(size=(2, 4))
    y, dy = integrate_roll(GEOM, u, 0.01, (0.1, 0.2), du, dh, dy0)
    run = RollRK4(GEOM, u, 0.01, (0.1, 0.2))  # the planner's unchecked path
    assert np.array_equal(y, run.y) and y.shape == (5, 2)
    assert np.array_equal(dy, run.sensitivities(du, dh, dy0))
    assert np.array_equal(integrate_roll(GEOM, u[:1], 0.01, (0.1, 0.2)), [[0.1, 0.2]])  # N = 0
