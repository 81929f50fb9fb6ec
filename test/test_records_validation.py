"""Bad arguments to the execution core, the motor model and the plan records are refused with
a ValueError/TypeError naming the argument (nothing clamped, ignored or defaulted, no hang),
and the plan file is never written in a form Plan.load refuses."""
import json
import math

import numpy as np
import pytest

from dynmanip_core.execution import (CommandSchedule, Setpoint, SetpointBuffer, brake_profile,
                                     hold_trajectory)
from dynmanip_core.model import Arm, Motor
from dynmanip_core.motor import MotorState, inverse_dynamics
from dynmanip_core.plan import SCHEMA, ArmTrajectory, ObjectTrajectory, Plan

NAN, INF = float("nan"), float("inf")
BAD = (ValueError, TypeError)
MOTOR = Motor(0.15, 150.0, 10.0, 0.3, 2.0, 0.004)
ARM = Arm("a", 0.6, 1.2, 0.1, (-3.0, 3.0), (), MOTOR)


def schedule():
    return CommandSchedule(0.0, brake_profile(ARM, 0.0, 5.0))


def arm_fields(**changes):
    d = dict(t=[0.0, 1.0, 2.0], theta=[0.0, 0.1, 0.2], dtheta=[0.0, 0.1, 0.0],
             ddtheta=[0.0, 0.0, 0.0], effort=[0.0, 1.0, 0.0], phase=["g1"] * 3)
    d.update(changes)
    return d


def object_fields(**changes):
    d = {k: [0.0, 0.5, 1.0] for k in ("t", "x", "y", "phi", "dx", "dy", "dphi")}
    d["mode"] = ["grasp"] * 3
    d.update(changes)
    return d


def good_plan(**changes):
    kw = dict(task="carry", success=True, message="hand-built", mu=0.5, knots=[0.0, 0.1],
              durations={"g1": 2.0}, phases=[{"name": "g1", "mode": "grasp", "start": 0.0,
                                               "end": 2.0}],
              arm=ArmTrajectory(**arm_fields()), object=ObjectTrajectory(**object_fields()),
              goal={"pose": [0.1, 0.2, 0.0]})
    kw.update(changes)
    return Plan(**kw)


# ------------------------------------------------------------------- CommandSchedule
@pytest.mark.timeout(10)  # period -0.002 looped forever
@pytest.mark.parametrize("period", [-0.002, 0.0, NAN, INF, None, "0.002"])
def test_setpoints_refuse_a_period_that_is_not_positive_and_finite(period):
    with pytest.raises(BAD, match=r"setpoints: period must be a finite number > 0 \(s\), "
                                  r"got " + (repr(period) if period is not None else "None")):
        schedule().setpoints(0.0, 0.05, period=period)


@pytest.mark.timeout(10)
def test_setpoints_refuse_a_period_that_would_build_without_end():
    with pytest.raises(ValueError, match=r"period=1e-300 s gives .* setpoints .*; at most"):
        schedule().setpoints(0.0, 0.05, period=1e-300)


@pytest.mark.parametrize("lag", [-0.01, NAN, INF, "0"])
def test_setpoints_refuse_a_lag_that_is_negative_or_not_finite(lag):
    with pytest.raises(BAD, match=r"lag must be a finite number >= 0 \(s\), got "):
        schedule().setpoints(0.0, 0.05, 0.002, lag=lag)


@pytest.mark.parametrize("name", ["t_from", "t_to"])
def test_setpoints_refuse_a_window_that_is_not_finite(name):
    kw = {"t_from": 0.0, "t_to": 0.05, name: NAN}
    with pytest.raises(ValueError, match=f"{name} must be a finite time"):
        schedule().setpoints(kw["t_from"], kw["t_to"], 0.002)


@pytest.mark.parametrize("t", [NAN, INF, -INF, None])
def test_a_schedule_refuses_times_that_are_not_finite(t):
    with pytest.raises(BAD, match="CommandSchedule: t0 must be a finite time"):
        CommandSchedule(t, brake_profile(ARM, 0.0, 5.0))
    sch = schedule()
    with pytest.raises(BAD, match="take_over: t_h must be a finite time"):
        sch.take_over(t, hold_trajectory(0.0), "hold")
    assert len(sch.segments) == 1  # the refused take-over dropped nothing
    with pytest.raises(BAD, match="t must be a finite time"):
        sch.sample(t)


def test_a_schedule_refuses_a_segment_that_is_not_a_trajectory():
    with pytest.raises(TypeError, match="must be a dynmanip_core.plan.ArmTrajectory, got dict"):
        CommandSchedule(0.0, {"t": [0, 1]})
    with pytest.raises(TypeError, match="label must be a string, got 3"):
        schedule().take_over(0.01, hold_trajectory(0.0), 3)


# ------------------------------------------------------------------- SetpointBuffer
@pytest.mark.parametrize("field", ["t", "theta", "dtheta", "ddtheta", "effort"])
@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_a_setpoint_with_a_field_not_finite_is_refused(field, value):
    kw = {**dict(t=0.5, theta=0.0, dtheta=1.0, ddtheta=0.0, effort=0.0), field: value}
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=f"Setpoint: {field} must be a finite number, got "):
        buf.push(Setpoint(**kw))
    assert len(buf) == 0 and all(math.isfinite(v) for v in buf.sample(0.6))


@pytest.mark.parametrize("sp", [None, (0.1, 0.0, 0.0, 0.0, 0.0), {"t": 0.1}])
def test_the_buffer_refuses_what_is_not_a_setpoint(sp):
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(TypeError, match="push: sp must be a dynmanip_core.execution.Setpoint"):
        buf.push(sp)
    with pytest.raises(TypeError, match="SetpointBuffer: hold must be a"):
        SetpointBuffer(sp)
    with pytest.raises(TypeError, match="clear: hold must be a"):
        buf.clear(sp)


def test_the_buffer_refuses_a_sample_time_that_is_not_finite():
    buf = SetpointBuffer(Setpoint(0.0, 0.0, 0.0, 0.0, 0.0))
    buf.push(Setpoint(0.1, 0.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"sample: t must be a finite time \(s\), got nan"):
        buf.sample(NAN)
    with pytest.raises(TypeError, match="sample: t must be a finite time"):
        buf.sample(None)


# ------------------------------------------------------------------- brake_profile
@pytest.mark.parametrize("kw, named", [
    (dict(dt=-0.002), r"dt must be a finite number > 0 \(s\), got -0.002"),
    (dict(dt=0.0), r"dt must be a finite number > 0 \(s\), got 0.0"),
    (dict(dt=INF), "dt must be a finite number > 0"),
    (dict(dt=NAN), "dt must be a finite number > 0"),
    (dict(theta0=NAN), r"theta0 must be a finite number \(rad\), got nan"),
    (dict(theta0=INF), "theta0 must be a finite number"),
    (dict(dtheta0=NAN), r"dtheta0 must be a finite number \(rad/s\), got nan"),
    (dict(dtheta0=INF), "dtheta0 must be a finite number"),
    (dict(tau_obj=INF), r"tau_obj must be a finite number \(N m\), got inf"),
    (dict(tau_obj=NAN), "tau_obj must be a finite number"),
    (dict(fraction="x"), r"fraction must be a number in \(0, 1\], got 'x'"),
    (dict(fraction=0.0), r"fraction must be a number in \(0, 1\], got 0.0"),
    (dict(fraction=1.5), r"fraction must be a number in \(0, 1\]"),
    (dict(fraction=NAN), r"fraction must be a number in \(0, 1\]"),
    (dict(theta0=None), "theta0 must be a finite number"),
])
def test_brake_profile_refuses_bad_arguments_naming_them(kw, named):
    args = dict(theta0=0.0, dtheta0=5.0, tau_obj=0.0, fraction=0.8, dt=0.002)
    args.update(kw)
    with pytest.raises(BAD, match="brake_profile: " + named):
        brake_profile(ARM, **args)


@pytest.mark.timeout(20)
def test_brake_profile_refuses_a_brake_of_too_many_samples():
    # 1e12 rad/s: a MemoryError (or minutes of work) before
    with pytest.raises(ValueError, match=r"takes .* s, more than \d+ samples of dt"):
        brake_profile(ARM, 0.0, 1e12)


def test_a_brake_shorter_than_dt_has_its_two_ends():
    """Documented: dt is the largest sample spacing."""
    b = brake_profile(ARM, 0.2, 5.0, fraction=0.8, dt=10.0)
    a_b = 0.8 * MOTOR.peak_torque / ARM.inertia
    assert len(b.t) == 2 and b.t[-1] == pytest.approx(5.0 / a_b)
    assert b.dtheta[-1] == 0.0 and b.phase == ["brake", "hold"]
    rest = brake_profile(ARM, 0.2, 0.0, dt=10.0)  # from rest: a hold of dt
    assert list(rest.t) == [0.0, 10.0] and np.all(rest.theta == 0.2)


def test_a_load_beyond_the_brakes_share_still_brakes_at_the_floor():
    """Documented, not refused: the executor and the drive pass what they measure."""
    f, peak = 0.5, MOTOR.peak_torque
    b = brake_profile(ARM, 0.0, 2.0, tau_obj=-1.2 * f * peak, fraction=f)
    assert b.ddtheta[0] == pytest.approx(-0.1 * f * peak / ARM.inertia)
    assert b.dtheta[-1] == 0.0 and np.all(np.isfinite(b.effort))


@pytest.mark.parametrize("kw, named", [(dict(theta=NAN), "theta"), (dict(dt=-1.0), "dt"),
                                       (dict(effort=INF), "effort")])
def test_hold_trajectory_refuses_bad_arguments(kw, named):
    with pytest.raises(ValueError, match=f"hold_trajectory: {named} must be"):
        hold_trajectory(**{"theta": 0.0, **kw})


# ------------------------------------------------------------------- MotorState
@pytest.mark.parametrize("inertia", [0.0, -1.0, NAN, INF, None, "1"])
def test_motor_state_refuses_an_inertia_that_is_not_positive_and_finite(inertia):
    with pytest.raises(BAD, match=r"MotorState: inertia must be a finite number > 0 "
                                  r"\(kg m\^2\), got "):
        MotorState(MOTOR, inertia)


def test_motor_state_refuses_a_bad_motor_or_start():
    with pytest.raises(TypeError, match="motor must be a dynmanip_core.model.Motor"):
        MotorState(None, 0.75)
    with pytest.raises(ValueError, match="motor.torque_lag must be a finite number >= 0"):
        MotorState(Motor(0.15, 150.0, 10.0, 0.3, 2.0, -0.004), 0.75)
    with pytest.raises(ValueError, match="theta must be a finite number"):
        MotorState(MOTOR, 0.75, theta=NAN)
    with pytest.raises(ValueError, match="dtheta must be a finite number"):
        MotorState(MOTOR, 0.75, dtheta=INF)


@pytest.mark.parametrize("args, named", [
    ((10.0, -0.001), r"dt must be a finite number > 0 \(s\), got -0.001"),
    ((10.0, 0.0), "dt must be a finite number > 0"),
    ((10.0, NAN), "dt must be a finite number > 0"),
    ((10.0, INF), "dt must be a finite number > 0"),
    ((10.0, None), "dt must be a finite number > 0"),
    ((NAN, 0.001), r"tau_cmd must be a finite number \(N m\), got nan"),
    ((INF, 0.001), "tau_cmd must be a finite number"),
    ((None, 0.001), "tau_cmd must be a finite number"),
    ((10.0, 0.001, NAN), r"tau_obj must be a finite number \(N m\), got nan"),
    ((10.0, 0.001, -INF), "tau_obj must be a finite number"),
])
def test_a_motor_step_refuses_bad_arguments_and_keeps_its_state(args, named):
    ms = MotorState(MOTOR, 0.75, 0.1, 0.5)
    ms.step(20.0, 0.001)
    before = (ms.theta, ms.dtheta, ms.tau_act)
    with pytest.raises(BAD, match="MotorState.step: " + named):
        ms.step(*args)
    assert (ms.theta, ms.dtheta, ms.tau_act) == before


def test_inverse_dynamics_names_mismatched_or_non_numeric_operands():
    with pytest.raises(ValueError, match=r"shapes do not match .*dtheta \(3,\), "
                                         r"ddtheta \(2,\)"):
        inverse_dynamics(ARM, [1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(ValueError, match=r"tau_obj \(4,\)"):
        inverse_dynamics(ARM, np.zeros(3), np.zeros(3), np.zeros(4))
    with pytest.raises(TypeError, match="dtheta must be a number or an array of numbers, "
                                        "got 'a'"):
        inverse_dynamics(ARM, "a", 1.0)
    with pytest.raises(TypeError, match="tau_obj must be a number"):
        inverse_dynamics(ARM, 1.0, 1.0, "3")
    with pytest.raises(TypeError, match="ddtheta must be a number"):
        inverse_dynamics(ARM, 1.0, None)


# ------------------------------------------------------------------- ArmTrajectory
@pytest.mark.parametrize("changes, error, named", [
    (dict(t=[0.0, NAN, 2.0]), ValueError, r"arm trajectory t\[1\] is nan"),
    (dict(t=[0.0, 1.0, INF]), ValueError, r"arm trajectory t\[2\] is inf"),
    (dict(theta=[0.0, NAN, 0.0]), ValueError, r"arm trajectory theta\[1\] is nan"),
    (dict(dtheta=[0.0, -INF, 0.0]), ValueError, r"arm trajectory dtheta\[1\] is -inf"),
    (dict(effort=[0.0, INF, 0.0]), ValueError, r"arm trajectory effort\[1\] is inf"),
    (dict(t=[[0.0, 1.0, 2.0]]), TypeError, r"arm trajectory t: expected a 1-D sequence of "
                                           r"numbers, got an array of shape \(1, 3\)"),
    (dict(phase="ggg"), TypeError, "arm trajectory phase: expected a list of phase names"),
    (dict(phase=[1, 2, 3]), TypeError, r"arm trajectory phase\[0\] is 1"),
    (dict(t=1.0), TypeError, "arm trajectory t: expected a 1-D sequence of numbers, got 1.0"),
    (dict(t=None), TypeError, "arm trajectory t: expected a 1-D sequence of numbers, got None"),
    (dict(theta=["a", "b", "c"]), TypeError, "arm trajectory theta: expected a 1-D sequence"),
    (dict(t=[0.0, 2.0, 1.0]), ValueError, r"strictly increasing .*: t\[2\] = 1.0 follows"),
    (dict(effort=[0.0, 1.0]), ValueError, "same length: effort has 2 samples, t has 3"),
    (dict(phase=["g1"]), ValueError, "same length: phase has 1 entries, t has 3"),
])
def test_an_arm_trajectory_refuses_bad_fields_naming_them(changes, error, named):
    with pytest.raises(error, match=named):
        ArmTrajectory(**arm_fields(**changes))


# ------------------------------------------------------------------- ObjectTrajectory
@pytest.mark.parametrize("changes, error, named", [
    (dict(x=[0.0, 0.0]), ValueError, "object trajectory fields must all have the same "
                                     "length: x has 2 samples, t has 3"),
    (dict(mode=["grasp"]), ValueError, "same length: mode has 1 entries"),
    (dict(t=[0.0, 1.0, 0.5]), ValueError, r"object trajectory times must be strictly "
                                          r"increasing .*: t\[2\] = 0.5 follows t\[1\] = 1.0"),
    (dict(t=[0.0, 1.0, 1.0]), ValueError, r"t\[2\] = 1.0 follows t\[1\] = 1.0"),
    ({k: [] for k in object_fields()}, ValueError, "got 0 samples"),
    (dict(phi=[0.0, NAN, 0.0]), ValueError, r"object trajectory phi\[1\] is nan"),
    (dict(mode="grasp"), TypeError, "object trajectory mode: expected a list"),
    (dict(dx=None), TypeError, "object trajectory dx: expected a 1-D sequence"),
])
def test_an_object_trajectory_refuses_bad_fields_naming_them(changes, error, named):
    with pytest.raises(error, match=named):
        ObjectTrajectory(**object_fields(**changes))


def test_a_one_sample_object_trajectory_has_a_final_pose():
    obj = ObjectTrajectory(**{k: [1.0] for k in ("t", "x", "y", "phi", "dx", "dy", "dphi")},
                           mode=["flight"])
    assert list(obj.final_pose) == [1.0, 1.0, 1.0]


# ------------------------------------------------------------------- Plan
@pytest.mark.parametrize("changes, error, named", [
    (dict(success="no"), TypeError, "plan success: expected True or False, got 'no'"),
    (dict(success=1), TypeError, "plan success: expected True or False, got 1"),
    (dict(task=None), TypeError, "plan task: expected a string, got None"),
    (dict(message=3), TypeError, "plan message: expected a string, got 3"),
    (dict(mu="big"), TypeError, "plan mu: expected a number"),
    (dict(mu=INF), ValueError, "plan mu: expected a finite number"),
    (dict(knots=[0.1, "a"]), TypeError, r"knots\[1\] must be a finite number"),
    (dict(knots=[0.1, NAN]), ValueError, r"knots\[1\] must be a finite number"),
    (dict(durations={"g1": "x"}), TypeError, r"durations\['g1'\] must be a finite number"),
    (dict(phases={"g1": 1}), TypeError, "plan phases: expected a list"),
    (dict(spec=None), TypeError, "plan spec: expected a dict"),
    (dict(parts=[1]), TypeError, r"plan parts\[0\]: expected a string"),
    (dict(arm={"t": [0, 1]}), TypeError, "plan arm: expected an ArmTrajectory or None"),
    (dict(object=[1]), TypeError, "plan object: expected an ObjectTrajectory or None"),
])
def test_a_plan_refuses_fields_of_the_wrong_type(changes, error, named):
    with pytest.raises(error, match=named):
        good_plan(**changes)


def test_valid_plans_save_and_load_as_before(tmp_path):
    p = good_plan(solver={"objective": np.float64(NAN), "runs": [{"x": (1, 2)}]})
    back = Plan.load(p.save(tmp_path / "p.json"))
    assert back.solver == {"objective": None, "runs": [{"x": [1, 2]}]}
    assert np.array_equal(back.arm.theta, p.arm.theta) and back.success is True
    assert np.array_equal(back.object.t, p.object.t) and back.mu == 0.5
    failed = Plan(task="carry", success=False, message="no plan")
    assert math.isnan(Plan.load(failed.save(tmp_path / "f.json")).mu)


def test_save_refuses_a_nan_that_load_would_refuse(tmp_path):
    p = good_plan()
    p.arm.theta[1] = NAN  # changed after the plan was made: written as null before
    path = tmp_path / "p.json"
    with pytest.raises(ValueError, match=r"cannot be saved: Plan.load would refuse the file: "
                                         r"'arm_trajectory.theta': expected a list of finite"):
        p.save(path)
    assert not path.exists()


def test_save_refuses_records_changed_into_what_load_refuses(tmp_path):
    p = good_plan()
    p.arm.t[2] = 0.5  # decreasing
    with pytest.raises(ValueError, match="cannot be saved: .*strictly increasing"):
        p.save(tmp_path / "a.json")
    p = good_plan()
    p.task, p.success, p.message = None, "yes", 3
    with pytest.raises(TypeError, match="plan task: expected a string"):
        p.save(tmp_path / "b.json")
    p = good_plan(phases=[{"name": "g1", "start": "0"}])
    with pytest.raises(ValueError, match=r"'phases\[0\].start': expected a number"):
        p.save(tmp_path / "c.json")
    p = good_plan(goal={"pose": [0.0, 1.0]})
    with pytest.raises(ValueError, match="'goal.pose'"):
        p.save(tmp_path / "d.json")
    assert not list(tmp_path.iterdir())


def test_save_names_a_value_in_spec_that_is_not_json(tmp_path):
    p = good_plan(spec={"name": "carry", "contact": {"s": {1, 2}}})
    with pytest.raises(TypeError, match=r"cannot be saved: spec.contact.s is \{1, 2\} \(set\), "
                                        r"which is not JSON data"):
        p.save(tmp_path / "p.json")
    p = good_plan(solver={"runs": [{"kind": object()}]})
    with pytest.raises(TypeError, match=r"solver.runs\[0\].kind is <object"):
        p.save(tmp_path / "q.json")
    assert not list(tmp_path.iterdir())


def _plan_file(tmp_path, **changes):
    d = good_plan().to_dict()
    d.update(changes)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(d))
    return path


def test_load_still_raises_value_error_for_records_the_constructors_refuse(tmp_path):
    obj = {**object_fields(), "x": [0.0, None, 1.0]}
    with pytest.raises(ValueError, match=r"object trajectory x\[1\] is nan"):
        Plan.load(_plan_file(tmp_path, object_trajectory=obj))
    with pytest.raises(ValueError, match=r"plan parts\[0\]: expected a string"):
        Plan.load(_plan_file(tmp_path, parts=[1, 2]))
    arm = {**arm_fields(), "t": [0.0, 2.0, 1.0]}
    with pytest.raises(ValueError, match="arm trajectory times must be strictly increasing"):
        Plan.load(_plan_file(tmp_path, arm_trajectory=arm))
    assert Plan.load(_plan_file(tmp_path)).task == "carry"
    assert json.loads(_plan_file(tmp_path).read_text())["schema"] == SCHEMA
