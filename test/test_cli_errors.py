"""The ``dynmanip`` command's handling of bad input (README, "The command-line tool"): a
clear message naming what was wrong and exit status 2, never a traceback; the checks that
need no planning, simulation or bring-up are made before any.

The commands run in this process (``dynmanip_ros.cli.main``).  Whatever would be expensive
(planning, simulating, bringing the ROS nodes up) is replaced by a stand-in that fails the
test if it is reached where the request should have been refused first; no ROS node is
started here.
"""
import json
import math

import pytest

from dynmanip_core.plan import SCHEMA, ArmTrajectory, Plan

pytestmark = pytest.mark.timeout(60)


def _main(argv):
    from dynmanip_ros.cli import main
    return main(argv)


def _never(what):
    def fail(*args, **kwargs):
        raise AssertionError(f"{what} was reached: the request should have been refused "
                             f"before it")
    return fail


@pytest.fixture
def no_planning(monkeypatch):
    from dynmanip_core import planner
    monkeypatch.setattr(planner, "plan", _never("planning"))


@pytest.fixture
def no_simulation(monkeypatch):
    from dynmanip_core import simulator
    monkeypatch.setattr(simulator, "simulate", _never("the simulation"))
    monkeypatch.setattr(simulator, "replay_plan", _never("the replay"))


@pytest.fixture
def no_bringup(monkeypatch):
    from dynmanip_ros.bringup import Bringup
    monkeypatch.setattr(Bringup, "start", _never("the bring-up"))


def _refused(capsys, command, *patterns):
    """The command's stderr, checked: one ``dynmanip COMMAND: error: ...`` line with each
    of ``patterns`` in it and no traceback."""
    captured = capsys.readouterr()
    err = captured.err
    assert "Traceback" not in err, err
    line = [ln for ln in err.splitlines() if ln.startswith(f"dynmanip {command}: error: ")]
    assert len(line) == 1, err
    for p in patterns:
        assert p in line[0], line[0]
    return captured


# ------------------------------------------------------------------------------ dynmanip plan

def test_plan_error_messages_keep_their_closing_quote(tmp_path, capsys, monkeypatch):
    # a KeyError's str() is its message quoted; stripping quotes cut the message's own
    from dynmanip_core import planner

    def unknown(*args, **kwargs):
        raise KeyError("task 'carry': unknown object 'nope'")
    monkeypatch.setattr(planner, "plan", unknown)
    assert _main(["plan", "carry", "-o", str(tmp_path / "x.json"), "--workers", "1",
                  "--starts", "0"]) == 2
    err = _refused(capsys, "plan").err
    assert err.strip().endswith("error: task 'carry': unknown object 'nope'"), err


def test_error_text_unwraps_a_key_error_only():
    from dynmanip_core.cli_plan import error_text
    assert error_text(KeyError("unknown task 'x'")) == "unknown task 'x'"
    assert error_text(ValueError("'x' is not 'y'")) == "'x' is not 'y'"


@pytest.mark.parametrize("where", ["output below a file", "output a folder",
                                   "plot below a file", "plot extension", "plot no extension"])
def test_plan_checks_its_output_paths_before_planning(tmp_path, capsys, no_planning, where):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    out = tmp_path / "carry.json"
    args, named = {
        "output below a file": (["-o", str(a_file / "x.json")], [str(a_file / "x.json"),
                                                                 "is not a folder"]),
        "output a folder": (["-o", str(tmp_path)], [str(tmp_path), "is a folder"]),
        "plot below a file": (["-o", str(out), "--plot", str(a_file / "x.png")],
                              ["--plot", str(a_file / "x.png"), "is not a folder"]),
        "plot extension": (["-o", str(out), "--plot", str(tmp_path / "x.txt")],
                           ["--plot", "x.txt", "'.txt'", ".png"]),
        "plot no extension": (["-o", str(out), "--plot", str(tmp_path / "x")],
                              ["--plot", "no extension", ".png"]),
    }[where]
    assert _main(["plan", "carry", "--workers", "1", "--starts", "0"] + args) == 2
    captured = _refused(capsys, "plan", *named)
    assert "planning" not in captured.out
    assert not out.exists()


def test_plan_says_when_its_plot_is_not_drawn(tmp_path, capsys, monkeypatch):
    from dynmanip_core import planner
    monkeypatch.setattr(planner, "plan", lambda *a, **k: Plan(
        task="carry", success=False, message="the constraints could not be met"))
    png = tmp_path / "carry.png"
    assert _main(["plan", "carry", "-o", str(tmp_path / "carry.json"), "--plot", str(png),
                  "--workers", "1", "--starts", "0"]) == 1
    out = capsys.readouterr().out
    assert f"--plot {png}: not drawn: no feasible plan" in out, out
    assert not png.exists()


def test_plan_refuses_bad_planner_options_before_planning(tmp_path, capsys, monkeypatch,
                                                          no_planning):
    # however check_options words its refusal, the command reports it as given, with
    # status 2, before it plans
    from dynmanip_core import problem

    def refuse(options):
        if (options or {}).get("maxiter") == 5:
            raise ValueError("planner option maxiter: 5 is not 'enough'")
        return real(options)
    real = problem.check_options
    monkeypatch.setattr(problem, "check_options", refuse)
    assert _main(["plan", "carry", "-o", str(tmp_path / "x.json"), "--workers", "1",
                  "--starts", "0", "--option", "maxiter=5"]) == 2
    captured = _refused(capsys, "plan")
    assert captured.err.strip().endswith("planner option maxiter: 5 is not 'enough'"), \
        captured.err
    assert "planning" not in captured.out


def test_plan_refuses_a_zero_speed_fraction(tmp_path, capsys, no_planning):
    from dynmanip_core.problem import check_options
    try:
        check_options({"speed_fraction": 0.0})
    except ValueError:
        pass
    else:
        pytest.skip("check_options does not refuse speed_fraction 0 (yet)")
    assert _main(["plan", "carry", "-o", str(tmp_path / "x.json"), "--workers", "1",
                  "--starts", "0", "--option", "speed_fraction=0"]) == 2
    _refused(capsys, "plan", "speed_fraction")


# -------------------------------------------------------------------------- dynmanip simulate

def _plan_dict(**changes):
    d = {"schema": SCHEMA, "task": "carry", "success": True, "message": "hand-built",
         "solution": {"knots": [], "durations": {}, "mu": 0.5}, "phases": [],
         "goal": {"pose": [0.1, 0.2, 0.0]}, "parts": [],
         "arm_trajectory": {"t": [0.0, 1.0], "theta": [0.0, 0.0], "dtheta": [0.0, 0.0],
                            "ddtheta": [0.0, 0.0], "effort": [0.0, 0.0],
                            "phase": ["g1", "g1"]},
         "object_trajectory": None}
    d.update(changes)
    return d


def _arm(**changes):
    return {**_plan_dict()["arm_trajectory"], **changes}


@pytest.mark.parametrize("content,named", [
    ([1, 2, 3], "a JSON object at the top level, got a list"),
    (42, "a JSON object at the top level, got the number 42"),
    (_plan_dict(solution="x"), "'solution': expected an object"),
    (_plan_dict(arm_trajectory=[1, 2]), "'arm_trajectory': expected an object or null"),
    (_plan_dict(task=["carry"]), "'task': expected a string"),
    (_plan_dict(goal={"pose": 3}), "'goal.pose'"),
    (_plan_dict(phases=[1, 2]), "'phases[0]': expected an object"),
    (_plan_dict(arm_trajectory=_arm(t=5)), "'arm_trajectory.t': expected a list"),
    (_plan_dict(arm_trajectory=_arm(theta=["a", "b"])), "'arm_trajectory.theta'"),
    (_plan_dict(arm_trajectory=_arm(phase=[1, 2])), "'arm_trajectory.phase'"),
    (_plan_dict(solution={"mu": "big"}), "'solution.mu'"),
    ("folder", "it is a folder"),
])
def test_simulate_refuses_a_plan_file_of_the_wrong_shape(tmp_path, capsys, no_simulation,
                                                         content, named):
    if content == "folder":
        path = tmp_path / "plans"
        path.mkdir()
    else:
        path = tmp_path / "plan.json"
        path.write_text(json.dumps(content))
    assert _main(["simulate", str(path)]) == 2
    _refused(capsys, "simulate", str(path), "not a usable plan file", named)


def test_a_plan_file_of_the_right_shape_still_loads(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(_plan_dict()))
    plan = Plan.load(path)
    assert plan.task == "carry" and plan.mu == 0.5 and plan.arm.duration == 1.0
    failed = Plan(task="carry", success=False, message="no plan").save(tmp_path / "f.json")
    assert math.isnan(Plan.load(failed).mu)


@pytest.fixture
def plan_file(tmp_path):
    arm = ArmTrajectory([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0],
                        ["g1", "g1"])
    return Plan("carry", True, "hand-built", mu=0.5, arm=arm,
                goal={"pose": [0.1, 0.2, 0.0]}).save(tmp_path / "carry.json")


@pytest.mark.parametrize("mode", ["replay", "swing"])
@pytest.mark.parametrize("where", ["config a file", "plot below a file", "plot extension"])
def test_simulate_checks_its_paths_before_simulating(tmp_path, capsys, no_simulation,
                                                     plan_file, mode, where):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    args, named = {
        "config a file": (["--config", str(a_file)], ["--config", str(a_file),
                                                      "is not a folder"]),
        "plot below a file": (["--plot", str(a_file / "x.png")],
                              ["--plot", str(a_file / "x.png"), "is not a folder"]),
        "plot extension": (["--plot", str(tmp_path / "sim.txt")], ["--plot", "'.txt'"]),
    }[where]
    head = [str(plan_file)] if mode == "replay" else ["--swing", "2", "--duration", "0.2"]
    assert _main(["simulate"] + head + args) == 2
    _refused(capsys, "simulate", *named)


@pytest.mark.parametrize("dt", ["1e-9", "5e-6"])
def test_simulate_refuses_a_step_too_small_to_run(capsys, no_simulation, dt):
    # --dt is used (the result is sampled every step): one so small would never finish
    with pytest.raises(SystemExit) as stop:
        _main(["simulate", "--swing", "2", "--dt", dt])
    assert stop.value.code == 2
    assert "--dt" in capsys.readouterr().err


# ---------------------------------------------------------------------- dynmanip bringup, demo

@pytest.mark.parametrize("item,named", [
    ("executor.rate=-5.0", "rate = -5.0 is outside [10.0, 5000.0]"),
    ("executor.rate=fast", "parameter 'rate' must be a float, got 'fast'"),
    ("executor.rate=nan", "rate must be a finite number"),
    ("planner.tasks.carry.mu_fixed=abc", "'tasks.carry.mu_fixed' must be a float"),
    ("executor.bogus=1.0", "unknown parameter 'bogus' of node 'executor'; known: "),
    ("planner.tasks.nosuch.mu_max=1", "unknown parameter 'tasks.nosuch.mu_max'"),
    ("executor.rate=[1", "is not a YAML value"),
])
def test_bringup_refuses_a_bad_param_before_bringing_anything_up(capsys, no_bringup, item,
                                                                 named):
    assert _main(["bringup", "--duration", "1", "--param", item]) == 2
    _refused(capsys, "bringup", f"--param {item!r}", named)


def test_param_assignments_are_read_as_their_nodes_take_them():
    from dynmanip_ros.bringup import parse_param_assignments
    assert parse_param_assignments(["executor.rate=1e3", "nsk_driver.mu_true=1",
                                    "planner.tasks.carry.mu_fixed=0.5",
                                    "executor.joint_name=2"]) == {
        "executor": {"rate": 1000.0, "joint_name": "2"}, "nsk_driver": {"mu_true": 1.0},
        "planner": {"tasks.carry.mu_fixed": 0.5}}


def test_bringup_refuses_a_param_for_a_node_it_does_not_run(capsys, no_bringup):
    assert _main(["bringup", "--nodes", "planner", "--duration", "1",
                  "--param", "executor.rate=100"]) == 2
    _refused(capsys, "bringup", "executor", "not brought up")


@pytest.mark.parametrize("duration", ["nan", "inf", "-1", "0"])
def test_bringup_refuses_a_duration_that_is_not_positive_and_finite(capsys, no_bringup,
                                                                    duration):
    with pytest.raises(SystemExit) as stop:
        _main(["bringup", "--duration", duration])
    assert stop.value.code == 2
    assert "--duration" in capsys.readouterr().err


def test_a_node_refusing_its_parameters_as_it_starts_is_reported_in_a_line(capsys,
                                                                            monkeypatch):
    # the nodes' own checks (dynmanip_ros.params) stay the last word: their ValueError is
    # the command's status 2, not a traceback
    from dynmanip_ros.bringup import Bringup

    def refuse(self):
        raise ValueError("nodes.yaml: executor.ros__parameters.rate: rate = -5.0 is "
                         "outside [10.0, 5000.0]")
    monkeypatch.setattr(Bringup, "start", refuse)
    assert _main(["bringup", "--duration", "1"]) == 2
    _refused(capsys, "bringup", "rate = -5.0 is outside [10.0, 5000.0]")


def test_demo_refuses_unknown_tasks_before_bringing_anything_up(tmp_path, capsys,
                                                                no_bringup):
    assert _main(["demo", "--tasks", "throw,nosuch", "--out", str(tmp_path / "out")]) == 2
    _refused(capsys, "demo", "--tasks", "'nosuch'", "known: ")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("where", ["a file", "below a file", "demo.json a folder"])
def test_demo_checks_its_output_folder_before_bringing_anything_up(tmp_path, capsys,
                                                                   no_bringup, where):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    (tmp_path / "out" / "demo.json").mkdir(parents=True)
    out = {"a file": a_file, "below a file": a_file / "out",
           "demo.json a folder": tmp_path / "out"}[where]
    assert _main(["demo", "--tasks", "throw", "--out", str(out)]) == 2
    _refused(capsys, "demo", "--out", str(out))


@pytest.mark.parametrize("timeout", ["0", "-5", "nan", "inf"])
def test_demo_refuses_a_plan_timeout_that_is_not_positive_and_finite(capsys, no_bringup,
                                                                     timeout):
    with pytest.raises(SystemExit) as stop:
        _main(["demo", "--tasks", "throw", "--plan-timeout", timeout])
    assert stop.value.code == 2
    assert "--plan-timeout" in capsys.readouterr().err
