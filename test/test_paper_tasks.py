"""End to end, core only: the paper's four tasks and the composed demo are planned, pass the
independent re-check, and replayed in the hybrid simulator they reach their goals with the
true friction 5 % above the planned mu, while 10 % below it the replay detects the failure.

Planning is slow (seconds to a minute per task), so each task is planned once per session.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dynmanip_core.planner import plan, verify_plan
from dynmanip_core.simulator import replay_plan

PAPER_TASKS = ["snatch", "throw", "roll", "rolling_throw"]
PAPER_MU = {"snatch": 0.609, "throw": 0.156, "rolling_throw": 1.011}

pytestmark = pytest.mark.slow

_PLANS = {}


def planned(library, name):
    if name not in _PLANS:
        _PLANS[name] = plan(library, name)
    return _PLANS[name]


def friction_needed(p):
    """The friction the plan relies on: its mu, or for a task with mu fixed by the task (the
    roll: 1.5, more than it needs), the largest friction ratio the dense re-check found."""
    spec = p.spec if isinstance(p.spec, dict) else {}
    if spec.get("mu_fixed") is not None:
        return p.check["required_mu"]
    return p.mu


CATCH_WINDOW = 0.01  # s: a touchdown within this of the planned one is the planned catch


def unplanned_before_touchdown(p, replay):
    """The first unplanned event before the planned motion ends (touchdown / end of
    contact), less the catch window: after it, the object is left to settle on the resting
    arm."""
    f = replay.failure
    if f is not None and f.t <= p.goal["settle_after"] - CATCH_WINDOW:
        return f
    return None


SLIPS = ("slip", "roll-slip", "landed")


def slip_after_touchdown(p, replay):
    """The first slip (or landing off the arm) later than the catch window after the
    planned touchdown: the plan has the object pivot and settle without slipping (its
    settling rows), so a slip there is the catch failing even if the object ends near
    its goal."""
    t_td = p.goal["settle_after"]
    return next((e for e in replay.events
                 if e.to_mode in SLIPS and e.t > t_td + CATCH_WINDOW), None)


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_paper_task_plans_and_passes_recheck(library, name):
    p = planned(library, name)
    assert p.success, p.message
    assert p.check["feasible"]
    assert p.check["density"] >= 4
    # an independent second look from the plan record alone
    assert verify_plan(library, p)["feasible"]


def test_rolling_throw_mu_near_the_geometric_bound(library):
    """The paper: mu must exceed 1.0 to apply a clockwise torque through the rolling vertex
    of the cube (flush on its face, the contact force must lean 45 degrees from the normal).
    The bound binds only if that torque is needed while the face is still flush; the planner
    does not always find the bound (see README)."""
    p = planned(library, "rolling_throw")
    assert p.success, p.message
    assert abs(p.mu - 1.0) <= 0.02


# Whichever demo test runs first plans the whole sequence (snatch, throw, roll, rolling
# throw: about 3 to 6 minutes on a loaded 2-core machine), more than the default limit.
DEMO_TIME = pytest.mark.timeout(1200)


@pytest.mark.parametrize("name", ["snatch", "throw", "roll", "rolling_throw",
                                  pytest.param("demo", marks=DEMO_TIME)])
def test_replay_reaches_goal_with_mu_5_percent_above(library, name):
    p = planned(library, name)
    assert p.success, p.message
    r = replay_plan(p, library, mu_true=1.05 * p.mu)
    assert r.position_error <= 0.01, r.message
    assert r.angle_error <= math.radians(3.0), r.message
    assert r.reached, r.message
    assert unplanned_before_touchdown(p, r) is None, r.message
    assert slip_after_touchdown(p, r) is None, r.message


@pytest.mark.parametrize("name", PAPER_TASKS + [pytest.param("demo", marks=DEMO_TIME)])
def test_replay_detects_failure_with_mu_10_percent_below(library, name):
    p = planned(library, name)
    assert p.success, p.message
    r = replay_plan(p, library, mu_true=0.9 * friction_needed(p))
    assert (unplanned_before_touchdown(p, r) is not None or slip_after_touchdown(p, r)
            is not None or not r.reached), r.message
    assert r.failure is not None and r.failure.to_mode in ("slip", "roll-slip", "roll",
                                                           "flight", "landed", "grasp")


@DEMO_TIME
def test_demo_sequence_plans_every_step(library):
    p = planned(library, "demo")
    assert p.success, p.message
    assert p.parts[0] == "snatch" and p.parts[-1] == "demo_rolling_throw"
    assert p.check["feasible"]
    t = p.arm.t
    assert np.all(np.diff(t) > 0)


@DEMO_TIME
def test_demo_sequence_samples_the_steps_at_its_joints(library):
    """Where a carry and a primitive meet, the acceleration may step (a carry ends at rest,
    the primitive may start accelerating at once): the sequence samples such a step on both
    sides, as the planner samples the steps inside a primitive, so that interpolating the
    trajectory (the replay, the executor's setpoints) keeps it a step."""
    from dynmanip_core.planner import BREAK_DT
    a = planned(library, "demo").arm
    part = [ph.split(":")[0] for ph in a.phase]
    joints = [k for k in range(len(part) - 1) if part[k] != part[k + 1]]
    assert len(joints) == 6  # snatch, carry, throw, carry, roll, carry, rolling throw
    stepped = 0
    for k in joints:
        jump = abs(a.ddtheta[k + 1] - a.ddtheta[k])
        if jump > 1e-6:  # rad/s^2
            stepped += 1
            assert a.t[k + 1] - a.t[k] == pytest.approx(BREAK_DT, abs=1e-9), part[k + 1]
            assert a.t[k] in a.steps
    assert stepped >= 2  # at least the roll's and the rolling throw's starts


def _reversals(dtheta, eps=1e-2):
    signs = np.sign(dtheta[np.abs(dtheta) > eps])
    return int(np.sum(signs[1:] != signs[:-1]))


def test_throw_pumps_or_its_mu_is_set_by_the_catch(library):
    """The paper's throw "double pumps": the arm reverses before it releases, which is how a
    throw keeps its own friction low.  Ours may not: its minimum mu is set by the catch (the
    touchdown and the settling on the palm), and the throw itself needs clearly less, so
    the objective does not shape the throw's motion (README).  Either the plan winds back
    before the release, or the motion up to the release needs at most 80 % of the planned
    mu (the dense re-check's required mu covers the contact phases, not the catch)."""
    p = planned(library, "throw")
    a = p.arm
    g1 = np.array([ph == "g1" for ph in a.phase])
    release_sign = np.sign(a.dtheta[g1][-1])
    windback = np.max(-release_sign * (a.theta[g1] - a.theta[0]))
    if _reversals(a.dtheta[g1]) >= 1 and windback > 0.05:  # rad against the release
        return
    assert p.check["required_mu"] <= 0.8 * p.mu, (p.check["required_mu"], p.mu)


def test_roll_winds_up_first(library):
    """The paper's roll "winds up" before the roll: during the first grasp phase the arm
    turns against the direction it swings in while the object rolls, by a clear margin."""
    p = planned(library, "roll")
    a = p.arm
    g1 = np.array([ph == "g1" for ph in a.phase])
    roll = np.array([ph == "roll" for ph in a.phase])
    swing = np.sign(np.mean(a.dtheta[roll]))
    windup = np.max(-swing * (a.theta[g1] - a.theta[0]))
    assert windup > 0.1  # rad against the swing before the roll


def test_simulate_calls_a_replay_that_slips_a_failure_even_on_its_goal(library, tmp_path,
                                                                        capsys):
    # the throw at 0.9 x its mu: the catch slips as the block pivots onto its face, and the
    # block still ends 0.9 mm from its goal.  `dynmanip simulate` says both and exits 1: the
    # plan failed.  At 1.05 x the replay goes as planned and it exits 0
    from dynmanip_ros.cli import main
    p = planned(library, "throw")
    path = str(p.save(tmp_path / "throw.plan.json"))
    assert main(["simulate", path, "--mu-true", repr(0.9 * p.mu)]) == 1
    out = capsys.readouterr().out
    assert "reached the goal" in out and "first unplanned event" in out
    assert "not as planned" in out
    assert main(["simulate", path, "--mu-true", repr(1.05 * p.mu)]) == 0
    out = capsys.readouterr().out
    assert "reached the goal" in out and "not as planned" not in out
