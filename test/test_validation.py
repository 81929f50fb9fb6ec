"""Input validation across the three gates a task's inputs pass: the config loader
(config/*.yaml), the planner's options from Python (problem.check_options) and overridden task
fields (planner.apply_overrides, the CLI's ``--set``).  Bad input is refused with a message
naming the file, key or field, the value and what is allowed; nothing valid is refused."""
import dataclasses
import math
import re

import numpy as np
import pytest

from dynmanip_core import config
from dynmanip_core.config import ConfigError, check_task, load_library
from dynmanip_core.model import CatchGoal
from dynmanip_core.planner import apply_overrides
from dynmanip_core.problem import (PLANNER_DEFAULTS, PLANNER_RANGES, SUPPORTED_PHASES,
                                   ManipulationProblem, check_options)

from test_config import REPO_CONFIG, shipped_docs, write_docs  # test/, beside this file

LIB = load_library(REPO_CONFIG)


def refused(tmp_path, docs, stem, key, pattern):
    """load_library of ``docs`` raises ConfigError at file ``stem``, key ``key``."""
    folder = write_docs(tmp_path / "config", docs)
    with pytest.raises(ConfigError) as info:
        load_library(folder)
    error = info.value
    assert error.path == str((folder / f"{stem}.yaml").resolve()), str(error)
    assert error.key == key, str(error)
    assert re.search(pattern, error.problem), str(error)
    return error


def loads(tmp_path, docs):
    return load_library(write_docs(tmp_path / "config", docs))


def tasks(docs):
    return docs["tasks"]["tasks"]


# ---------------------------------------------------------------------------------------------
# 1. phase strings the planner does not support

@pytest.mark.parametrize("task,phases,drop", [
    ("demo_roll", "gr", ["g2"]),  # ends in a roll
    ("snatch", "r", ["g2"]),  # a roll alone
    ("rolling_throw", "grgf", []),  # a grasp between the roll and the flight
])
def test_unsupported_phases_are_refused(tmp_path, task, phases, drop):
    docs = shipped_docs()
    t = tasks(docs)[task]
    t["phases"] = phases
    for k in drop:
        del t["limits"]["durations"][k]
    if phases == "grgf":
        t["limits"]["durations"]["g2"] = [0.1, 1.0]
    refused(tmp_path, docs, "tasks", f"tasks.{task}.phases",
            rf"phase sequence '{phases}' is not supported \(supported: "
            + ", ".join(SUPPORTED_PHASES) + r"\)")


def test_roll_then_flight_is_refused(tmp_path):
    docs = shipped_docs()
    t = tasks(docs)["snatch"]
    t["phases"] = "rf"
    del t["limits"]["durations"]["g2"], t["end_at_rest"]
    t["limits"]["durations"]["flight"] = [0.1, 1.0]
    t["goal"] = {"catch": {"theta": 0.0, "surface": "top", "vertex": 2, "s": 0.8, "psi": 0.0}}
    refused(tmp_path, docs, "tasks", "tasks.snatch.phases",
            r"phase sequence 'rf' is not supported")


# ---------------------------------------------------------------------------------------------
# 2-4. keys that the task's phases or objective would ignore

@pytest.mark.parametrize("task,objective", [("carry", "impact_velocity"), ("throw", "mix")])
def test_impact_objective_without_a_roll_is_refused(tmp_path, task, objective):
    docs = shipped_docs()
    tasks(docs)[task]["objective"] = objective
    refused(tmp_path, docs, "tasks", f"tasks.{task}.objective",
            rf"objective '{objective}' needs a roll .*phases '{LIB.tasks[task].phases}' have "
            r"none")


@pytest.mark.parametrize("objective", [None, "min_mu", "impact_velocity"])
def test_objective_weight_without_mix_is_refused(tmp_path, objective):
    docs = shipped_docs()
    roll = tasks(docs)["roll"]
    roll.pop("objective")
    if objective is not None:
        roll["objective"] = objective
    roll["objective_weight"] = 2.0
    refused(tmp_path, docs, "tasks", "tasks.roll.objective_weight",
            rf"goes only with objective 'mix' .*the objective is '{objective or 'min_mu'}'")


def test_objective_weight_with_mix_loads(tmp_path):
    docs = shipped_docs()
    tasks(docs)["roll"].update(objective="mix", objective_weight=0.5)
    roll = loads(tmp_path, docs).tasks["roll"]
    assert (roll.objective, roll.objective_weight) == ("mix", 0.5)


@pytest.mark.parametrize("value", [True, False])
def test_end_at_rest_after_a_flight_is_refused(tmp_path, value):
    docs = shipped_docs()
    tasks(docs)["throw"]["end_at_rest"] = value
    refused(tmp_path, docs, "tasks", "tasks.throw.end_at_rest",
            r"phases 'gf' end in flight.*end_at_rest goes only with phases that end in contact")


# ---------------------------------------------------------------------------------------------
# 5. planner option ranges, in tasks.yaml

def test_every_planner_option_has_a_range_its_default_meets():
    assert set(PLANNER_RANGES) == set(PLANNER_DEFAULTS)
    for name, default in PLANNER_DEFAULTS.items():
        assert config.check_planner_option(name, default) == default, name


OUT_OF_RANGE = [
    # (option, value, message)
    ("torque_fraction", 0.0, r"must be in \(0, 1\], got 0\.0"),
    ("torque_fraction", 1.2, r"must be in \(0, 1\], got 1\.2"),
    ("speed_fraction", 1.5, r"must be in \(0, 1\], got 1\.5"),
    ("speed_fraction", 0.0, r"must be in \(0, 1\]"),
    ("brake_fraction", 2.0, r"must be in \(0, 1\], got 2\.0"),
    ("brake_fraction", -0.5, r"must be in \(0, 1\]"),
    ("position_scale", 0.0, r"must be positive, got 0\.0"),
    ("impact_scale", 0.0, r"must be positive, got 0\.0"),
    ("clearance_scale", -0.05, r"must be positive, got -0\.05"),
    ("roll_rate_ramp", 0.0, r"must be positive, got 0\.0"),
    ("ftol", 0.0, r"must be positive, got 0\.0"),
    ("friction_reserve", 1.0, r"must be in \[0, 1\), got 1\.0"),
    ("friction_reserve", -0.1, r"must be in \[0, 1\)"),
    ("tip_on_margin", 1.0, r"must be in \[0, 1\), got 1\.0"),
    ("stall_violation", 1.0, r"must be in \[0, 1\), got 1\.0"),
    ("catch_margin", -0.01, r"must not be negative, got -0\.01"),
    ("cone_margin", -1.0, r"must not be negative"),
    ("tip_margin", -1.0, r"must not be negative"),
    ("stall_ftol", -1e-6, r"must not be negative"),
    ("restore_tol", -1e-6, r"must not be negative"),
    ("restore_tol", "off", r"expected a number or null \(off\), got str 'off'"),
    ("roll_rows_per_sample", 0, r"must be at least 1, got 0"),
    ("roll_rows_per_sample", 3, r"3 does not divide roll_substeps 4"),
    ("roll_substeps", 0, r"must be at least 1, got 0"),
    ("maxiter", 0, r"must be at least 1, got 0"),
    ("guesses", [], r"expected a non-empty list of names or null \(all\), got list"),
    ("guesses", "still", r"expected a non-empty list of names or null \(all\), got str"),
    ("guesses", ["still", 1], r"expected a non-empty list of names"),
    ("guesses", ["arc", "arc"], r"'arc' named more than once"),
    # the carry (phases g) has the guesses still and arc
    ("guesses", ["windback"], r"'windback' is not a shaped guess of a task with phases 'g'; "
                              r"its guesses: still, arc"),
]


@pytest.mark.parametrize("name,value,pattern", OUT_OF_RANGE,
                         ids=[f"{n}={v}" for n, v, _ in OUT_OF_RANGE])
def test_planner_option_out_of_range_is_refused_at_load(tmp_path, name, value, pattern):
    docs = shipped_docs()
    tasks(docs)["carry"]["planner"] = {name: value}
    refused(tmp_path, docs, "tasks", f"tasks.carry.planner.{name}", pattern)


@pytest.mark.parametrize("name,value", [
    ("torque_fraction", 1.0), ("speed_fraction", 1.0), ("brake_fraction", 1.0),
    ("friction_reserve", 0.0), ("tip_on_margin", 0.0), ("stall_violation", 0.0),
    ("roll_rows_per_sample", 4), ("roll_rows_per_sample", 1), ("restore_tol", 0.0),
    ("restore_tol", None), ("catch_margin", 0.0), ("roll_min_rate", 0.0),
])
def test_planner_option_at_the_edge_of_its_range_loads(tmp_path, name, value):
    docs = shipped_docs()
    tasks(docs)["carry"]["planner"] = {name: value}
    assert dict(loads(tmp_path, docs).tasks["carry"].planner) == {name: value}


@pytest.mark.parametrize("task,names", [("carry", ["arc"]), ("carry", ["arc", "still"]),
                                        ("roll", ["ramp", "windup"]), ("throw", None)])
def test_a_tasks_guesses_of_its_own_kind_load(tmp_path, task, names):
    docs = shipped_docs()
    tasks(docs)[task]["planner"] = {"guesses": names}
    got = dict(loads(tmp_path, docs).tasks[task].planner)["guesses"]
    assert got == (None if names is None else tuple(names))


def test_roll_rows_may_divide_the_tasks_own_substeps(tmp_path):
    docs = shipped_docs()
    tasks(docs)["carry"]["planner"] = {"roll_substeps": 6, "roll_rows_per_sample": 3}
    assert dict(loads(tmp_path, docs).tasks["carry"].planner) == {
        "roll_substeps": 6, "roll_rows_per_sample": 3}


def test_torque_fraction_that_leaves_no_torque_is_refused(tmp_path):
    docs = shipped_docs()
    tasks(docs)["carry"]["planner"] = {"torque_fraction": 0.01}  # 1.5 N m < 2 N m Coulomb
    refused(tmp_path, docs, "tasks", "tasks.carry.planner.torque_fraction",
            r"0\.01 of peak_torque 150\.0 N m is not above the Coulomb friction 2\.0 N m")
    docs = shipped_docs()
    docs["arm"]["arm"]["motor"]["coulomb"] = 140.0  # below the peak, above 0.9 of it
    refused(tmp_path, docs, "tasks", "tasks.carry.planner.torque_fraction",
            r"0\.9 \(the default\) of peak_torque")


# ---------------------------------------------------------------------------------------------
# 6. check_options: planner options from Python

BAD_OPTIONS = [
    ({"maxiter": "150"}, r"planner option maxiter: expected an integer, got str '150'"),
    ({"torque_fraction": math.nan},
     r"planner option torque_fraction: expected a finite number, got nan"),
    ({"roll_substeps": 4.7}, r"planner option roll_substeps: expected an integer, got float 4\.7"),
    ({"catch_impact": "no"}, r"planner option catch_impact: expected true or false, got str 'no'"),
    ({"restore_rounds": -3}, r"planner option restore_rounds: must be at least 1, got -3"),
    ({"feasible_stall_iterations": -1},
     r"planner option feasible_stall_iterations: must be at least 0, got -1"),
    ({"friction_reserve": None}, r"planner option friction_reserve: expected a number"),
    ({"speed_fraction": 1.5}, r"planner option speed_fraction: must be in \(0, 1\], got 1\.5"),
    ({"maxiter": True}, r"planner option maxiter: expected an integer, got bool True"),
    ({"roll_rows_per_sample": 3},
     r"planner option roll_rows_per_sample: 3 does not divide roll_substeps 4"),
]


@pytest.mark.parametrize("options,pattern", BAD_OPTIONS, ids=[str(o) for o, _ in BAD_OPTIONS])
def test_check_options_refuses_bad_values(options, pattern):
    with pytest.raises(ValueError, match=pattern):
        check_options(options)


def test_check_options_checks_roll_rows_against_the_substeps_given():
    assert check_options({"roll_substeps": 6})["roll_substeps"] == 6  # 2 rows divide 6
    assert check_options({"roll_substeps": 6, "roll_rows_per_sample": 3})
    with pytest.raises(ValueError, match=r"planner option roll_rows_per_sample: 4 does not "
                                         r"divide roll_substeps 6"):
        check_options({"roll_substeps": 6, "roll_rows_per_sample": 4})


def test_check_options_keeps_valid_values_as_given():
    given = {"restore_tol": None, "roll_min_rate": 1, "maxiter": np.int64(20),
             "friction_reserve": np.float64(0.1), "slsqp": "numba", "catch_impact": False}
    opts = check_options(given)
    for k, v in given.items():
        assert opts[k] is v
    assert check_options({"restore_tol": 1e-6})["restore_tol"] == 1e-6
    assert check_options(None) == PLANNER_DEFAULTS


def test_the_problem_refuses_a_bad_option():
    t = LIB.tasks["carry"]
    with pytest.raises(ValueError, match=r"planner option torque_fraction: must be in \(0, 1\]"):
        ManipulationProblem(LIB.arm, LIB.objects[t.object], t, {"torque_fraction": 0.0})


def test_restore_tol_null_in_a_task_reaches_the_problem(tmp_path):
    docs = shipped_docs()
    tasks(docs)["carry"]["planner"] = {"restore_tol": None}
    lib = loads(tmp_path, docs)
    t = lib.tasks["carry"]
    assert t.planner == (("restore_tol", None),)
    assert ManipulationProblem(lib.arm, lib.objects[t.object], t).opts["restore_tol"] is None


def test_cli_option_restore_tol_null_is_accepted():
    from dynmanip_core.cli_plan import parse_options
    assert parse_options(["restore_tol=null"]) == {"restore_tol": None}
    # the CLI leaves roll_rows_per_sample against roll_substeps to the planner (over the
    # task's own options), but checks each value's range
    assert parse_options(["roll_rows_per_sample=3"]) == {"roll_rows_per_sample": 3}
    from dynmanip_core import UsageError
    with pytest.raises(UsageError, match=r"--option: tip_on_margin: must be in \[0, 1\)"):
        parse_options(["tip_on_margin=1.0"])


# ---------------------------------------------------------------------------------------------
# 7. apply_overrides: the overridden task passes the loader's checks

BAD_OVERRIDES = [
    # (task, overrides, pattern of the message)
    ("carry", {"knots": 7.5}, r"override 'knots': n_knots must be an integer >= 4.*got 7\.5"),
    ("carry", {"knots": 7.0}, r"override 'knots': expected an integer, got float 7\.0"),
    ("carry", {"samples": 0}, r"override 'samples': samples must be an integer >= 2 per phase, "
                              r"got 0"),
    ("carry", {"mu_fixed": "abc"}, r"override 'mu_fixed': expected a number, got str 'abc'"),
    ("carry", {"mu_fixed": -1.0}, r"override 'mu_fixed': must be positive, got -1\.0"),
    ("carry", {"mu_fixed": 4.0}, r"override 'mu_fixed': fixed mu 4\.0 exceeds mu_max 3\.0"),
    ("carry", {"mu_max": -2.0}, r"override 'mu_max': must be positive, got -2\.0"),
    ("carry", {"initial_theta": 10.0},
     r"override 'initial_theta': 10\.0 lies outside the theta limits \[-3\.0, 3\.0\]"),
    ("carry", {"initial_dtheta": 11.0},
     r"override 'initial_dtheta': \|11\.0\| rad/s exceeds the motor's max_speed 10\.0 rad/s"),
    ("throw", {"goal.vertex": 9},
     r"override 'goal\.vertex': vertex index 9 out of range \(the object has 4 vertices"),
    ("throw", {"goal.surface": "nope"},
     r"override 'goal\.surface': unknown surface 'nope' \(known: palm, top\)"),
    ("throw", {"goal.theta": 4.0}, r"override 'goal\.theta': 4\.0 lies outside the theta "
                                   r"limits"),
    ("carry", {"contact.s": 5.0},
     r"override 'contact\.s': edge 0 at s = 5\.0 runs off surface 'top'"),
    ("carry", {"contact.edge": 7}, r"override 'contact\.edge': edge index 7 out of range"),
    ("snatch", {"contact.s": 0.2}, r"override 'contact\.s': vertex 3 at s = 0\.2 is off surface "
                                   r"'palm' \(s from 0 to 0\.0989949 m\)"),
    ("carry", {"object": "ball"},
     r"override 'object': unknown object 'ball' \(known: block, cube, frame\)"),
    ("carry", {"phases": "zzz"}, r"override 'phases': phase sequence 'zzz' is not supported"),
    ("carry", {"phases": "gf"},
     r"overrides 'phases': the task they leave is invalid at goal: required key is missing"),
    ("carry", {"end_at_rest": "no"},
     r"override 'end_at_rest': expected true or false, got str 'no'"),
    ("throw", {"end_at_rest": False}, r"override 'end_at_rest': phases 'gf' end in flight"),
    ("carry", {"objective": "fast"}, r"override 'objective': unknown objective 'fast'"),
    ("carry", {"objective": "mix"}, r"override 'objective': objective 'mix' needs a roll"),
    ("carry", {"objective_weight": 2.0},
     r"override 'objective_weight': goes only with objective 'mix'"),
    ("carry", {"theta_limits": (0.1, 1.0)},
     r"overrides 'theta_limits': the task they leave is invalid at initial_theta: 0\.0 lies "
     r"outside the theta limits \[0\.1, 1\.0\]"),
    ("carry", {"durations": (("g1", (0.0, 0.0)),)},
     r"override 'durations': duration bounds of phase g1 must satisfy 0 < min <= max"),
    ("carry", {"durations": (("roll", (0.1, 0.5)),)},
     r"override 'durations': durations\.roll: unknown key 'roll' \(allowed: g1\)"),
    ("carry", {"planner": (("speed_fraction", 1.5),)},
     r"override 'planner': planner\.speed_fraction: must be in \(0, 1\], got 1\.5"),
    ("roll", {"roll_to_edge": 2}, r"override 'roll_to_edge': edge 2 cannot land by rolling"),
    ("roll", {"roll_to_edge": None}, r"override 'roll_to_edge': required key is missing"),
]


@pytest.mark.parametrize("task,overrides,pattern", BAD_OVERRIDES,
                         ids=[f"{t}-{o}" for t, o, _ in BAD_OVERRIDES])
def test_bad_override_is_refused_naming_it(task, overrides, pattern):
    with pytest.raises(ValueError, match=rf"^task '{task}': .*" + pattern):
        apply_overrides(LIB.tasks[task], overrides)


def test_bad_override_is_refused_before_planning():
    from dynmanip_core.planner import plan
    with pytest.raises(ValueError, match=r"override 'goal\.vertex': vertex index 9"):
        plan(LIB, "throw", {"goal.vertex": 9}, n_random=0)


@pytest.mark.parametrize("task,overrides", [
    ("carry", {"initial_theta": 0.1, "initial_dtheta": 0.0}),
    ("carry", {"knots": 9, "samples": 31, "mu_fixed": 1.2, "mu_max": 2.0}),
    ("carry", {"initial_theta": 1}),  # an integer where a float is expected
    ("carry", {"durations": (("g1", (1.0, 1.0)),)}),
    ("throw", {"goal.surface": "top", "goal.s": 0.05, "goal.theta": -0.2}),
    ("snatch", {"contact.s": 0.09, "planner": (("slsqp", "scipy"),)}),
    ("roll", {"objective": "mix", "objective_weight": 0.5}),
    ("carry", {"theta_end": (0.5, 0.6)}),
    ("demo_throw", {"initial_theta": -0.7, "initial_dtheta": 0.0}),
])
def test_valid_override_is_applied_as_before(task, overrides):
    t = LIB.tasks[task]
    got = apply_overrides(t, overrides)
    want = t
    for path, value in overrides.items():  # the fields replaced, and nothing else
        head, _, rest = path.partition(".")
        if rest:
            value = dataclasses.replace(getattr(want, head), **{rest: value})
        elif isinstance(getattr(t, head), float):
            value = float(value)
        want = dataclasses.replace(want, **{head: value})
    assert got == want


def test_overrides_are_checked_against_the_tasks_own_library(tmp_path):
    docs = shipped_docs()
    docs["arm"]["arm"]["theta_limits"] = [-1.0, 1.0]
    tasks(docs)["snatch"]["limits"]["theta"] = [-1.0, 1.0]
    tasks(docs)["snatch"]["initial"]["theta"] = -1.0
    lib = loads(tmp_path, docs)
    with pytest.raises(ValueError, match=r"1\.5 lies outside the theta limits \[-1\.0, 1\.0\]"):
        apply_overrides(lib.tasks["carry"], {"initial_theta": 1.5})
    assert apply_overrides(LIB.tasks["carry"], {"initial_theta": 1.5}).initial_theta == 1.5
    # or against a library given
    with pytest.raises(ValueError, match=r"1\.5 lies outside the theta limits \[-1\.0, 1\.0\]"):
        apply_overrides(LIB.tasks["carry"], {"initial_theta": 1.5}, library=lib)


def test_an_overridden_task_is_checked_again_when_overridden_again():
    t = apply_overrides(LIB.tasks["throw"], {"goal.s": 0.03})
    assert config.checked_against(t) == (LIB.arm, LIB.objects)
    with pytest.raises(ValueError, match=r"override 'goal\.vertex'"):
        apply_overrides(t, {"goal.vertex": 9})


def test_a_task_made_by_hand_gets_the_planners_checks():
    t = dataclasses.replace(LIB.tasks["carry"])
    assert config.checked_against(t) is None
    with pytest.raises(ValueError, match=r"override 'knots': n_knots must be an integer >= 4"):
        apply_overrides(t, {"knots": 3})
    assert apply_overrides(t, {"initial_theta": 10.0}).initial_theta == 10.0  # no arm known


def test_shipped_tasks_pass_check_task_as_they_are():
    for task in LIB.tasks.values():
        check_task(task, LIB.arm, LIB.objects)
        assert config._task_document(config._Named("x"), task) is not None


def test_check_task_names_task_fields():
    t = dataclasses.replace(LIB.tasks["throw"],
                            goal=dataclasses.replace(LIB.tasks["throw"].goal, s=0.5))
    with pytest.raises(ConfigError) as info:
        check_task(t, LIB.arm, LIB.objects)
    assert info.value.key == "goal.s" and "is off surface 'palm'" in info.value.problem


@pytest.mark.parametrize("key,field", [
    ("initial.theta", "initial_theta"), ("initial.contact.s", "contact.s"),
    ("goal.catch.vertex", "goal.vertex"), ("limits.durations.g1[0]", "durations.g1[0]"),
    ("limits.theta_end", "theta_end"), ("limits.theta", "theta_limits"), ("mu", "mu_fixed"),
    ("roll.to_edge", "roll_to_edge"), ("obstacles[0].name", "obstacles[0].name"),
    ("planner.maxiter", "planner.maxiter"), ("knots", "knots"),
])
def test_task_field_of_a_config_key(key, field):
    assert config.task_field(key) == field


# ---------------------------------------------------------------------------------------------
# 8-9. physical consistency

def test_initial_speed_above_the_motors_is_refused(tmp_path):
    docs = shipped_docs()
    tasks(docs)["carry"]["initial"]["dtheta"] = -10.5
    refused(tmp_path, docs, "tasks", "tasks.carry.initial.dtheta",
            r"\|-10\.5\| rad/s exceeds the motor's max_speed 10\.0 rad/s")
    docs = shipped_docs()
    tasks(docs)["carry"]["initial"]["dtheta"] = 10.0  # at the limit
    assert loads(tmp_path, docs).tasks["carry"].initial_dtheta == 10.0


@pytest.mark.parametrize("coulomb", [150.0, 200.0])
def test_coulomb_friction_at_or_above_the_peak_torque_is_refused(tmp_path, coulomb):
    docs = shipped_docs()
    docs["arm"]["arm"]["motor"]["coulomb"] = coulomb
    refused(tmp_path, docs, "arm", "arm.motor.coulomb",
            rf"Coulomb friction {coulomb} N m is not below peak_torque 150\.0 N m")


def test_radius_of_gyration_beyond_the_polygon_is_refused(tmp_path):
    docs = shipped_docs()
    docs["objects"]["objects"]["block"]["rho"] = 0.05  # the corners are 0.04549 m out
    refused(tmp_path, docs, "objects", "objects.block.rho",
            r"radius of gyration 0\.05 m exceeds the largest distance of a vertex from the "
            r"centre of mass, 0\.0454863 m")
    docs = shipped_docs()
    docs["objects"]["objects"]["block"]["rho"] = 0.045  # all mass near the corners: possible
    assert loads(tmp_path, docs).objects["block"].rho == 0.045


# ---------------------------------------------------------------------------------------------
# 10. files that are not plain YAML mappings

@pytest.mark.parametrize("content,pattern", [
    (b"world:\n  ? [1, 2]\n  : 3\n",
     r"line 2, column 5: invalid YAML: a mapping key must be a plain value .*got a list"),
    (b"world:\n  ? {a: 1}\n  : 3\n", r"a mapping key must be a plain value .*got a mapping"),
    (b"world:\n  mu_true: 1.8  # \xff\n",
     r"line 2: not UTF-8 text \(byte 0xff at offset 25\); save the file as UTF-8"),
    (b"base: &b {mu_true: 1.8}\nworld:\n  <<: *b\n",
     r"line 3, column 3: invalid YAML: merge keys \(<<\) are not supported"),
])
def test_unusual_yaml_is_a_config_error(tmp_path, content, pattern):
    folder = write_docs(tmp_path / "config", shipped_docs())
    (folder / "world.yaml").write_bytes(content)
    with pytest.raises(ConfigError) as info:
        load_library(folder)
    assert info.value.path == str((folder / "world.yaml").resolve())
    assert info.value.key is None
    assert re.search(pattern, info.value.problem), str(info.value)


def test_a_folder_in_place_of_a_file_is_a_config_error(tmp_path):
    folder = write_docs(tmp_path / "config", shipped_docs())
    (folder / "objects.yaml").unlink()
    (folder / "objects.yaml").mkdir()
    with pytest.raises(ConfigError, match=r"objects\.yaml: is a folder, not a YAML file"):
        load_library(folder)


# ---------------------------------------------------------------------------------------------
# 11. sequences whose steps cannot follow each other

def demo_steps(docs):
    return docs["tasks"]["sequences"]["demo"]["steps"]


def test_a_sequence_starting_with_a_carry_is_refused(tmp_path):
    docs = shipped_docs()
    demo_steps(docs).insert(0, {"carry": {"theta": 0.0, "duration": 1.0}})
    refused(tmp_path, docs, "tasks", "sequences.demo.steps[0]", r"a carry before any task")


@pytest.mark.parametrize("steps,at,pattern", [
    (["snatch", "demo_roll"], 1,
     r"task 'demo_roll' starts with edge 0 on 'top' at s = 0\.85 m, but task 'snatch' leaves "
     r"the object with edge 2 on 'palm' at s = 0\.022 m"),
    (["snatch", {"carry": {"theta": -0.7, "duration": 1.0}}, "demo_roll"], 2,
     r"task 'demo_roll' starts with edge 0 on 'top'.*but the carry of step 1 leaves the "
     r"object with edge 2 on 'palm'"),
    (["demo_throw", "demo_rolling_throw"], 1,
     r"starts with edge 1 on 'top' at s = 0\.926 m, but task 'demo_throw' leaves the object "
     r"with edge 0 on 'top' at s = 0\.85 m"),
    (["demo_roll", "snatch"], 1, r"task 'snatch' starts with vertex 3 on 'palm'"),
])
def test_a_sequence_whose_contacts_do_not_join_is_refused(tmp_path, steps, at, pattern):
    docs = shipped_docs()
    docs["tasks"]["sequences"]["demo"]["steps"] = steps
    refused(tmp_path, docs, "tasks", f"sequences.demo.steps[{at}]", pattern)


def test_a_carry_outside_the_next_tasks_limits_is_refused(tmp_path):
    docs = shipped_docs()
    demo_steps(docs)[1] = {"carry": {"theta": -1.2, "duration": 1.0}}
    tasks(docs)["demo_throw"]["limits"]["theta"] = [-1.0, 1.0]
    refused(tmp_path, docs, "tasks", "sequences.demo.steps[1].carry.theta",
            r"-1\.2 lies outside the theta limits \[-1\.0, 1\.0\] of task 'demo_throw', which "
            r"starts at rest where the carry of step 1 leaves the arm")


def test_a_catch_outside_the_next_tasks_limits_is_refused(tmp_path):
    docs = shipped_docs()
    docs["tasks"]["sequences"]["demo"]["steps"] = ["demo_throw", "demo_roll"]
    roll = tasks(docs)["demo_roll"]
    roll["limits"]["theta"] = [0.0, 1.0]
    del roll["limits"]["theta_end"]
    refused(tmp_path, docs, "tasks", "sequences.demo.steps[0]",
            r"-0\.2 lies outside the theta limits \[0\.0, 1\.0\] of task 'demo_roll'.*"
            r"'demo_throw' \(its goal\.catch\.theta\)")


def test_a_free_flight_in_a_sequence_is_refused(tmp_path):
    docs = shipped_docs()
    tasks(docs)["lob"] = {
        "object": "block", "phases": "gf", "knots": 7, "samples": 20,
        "initial": {"theta": 0.0, "dtheta": 0.0,
                    "contact": {"surface": "palm", "s": 0.0, "edge": 0}},
        "goal": {"state": {"dphi": 0.0, "x": 0.5}}}
    docs["tasks"]["sequences"] = {"toss": {"object": "block", "steps": ["lob"]}}
    refused(tmp_path, docs, "tasks", "sequences.toss.steps[0]",
            r"task 'lob' ends in a free flight \(goal\.state\)")


def test_end_contacts_are_where_the_planner_puts_them():
    # a task ending in contact: its last grasp's edge and s, as the problem sets them up
    # (planner.build_plan's goal contact); the shipped demo's joins hold
    for task in LIB.tasks.values():
        obj = LIB.objects[task.object]
        end = config._end_contact(task, obj)
        if task.phases.endswith("f"):
            assert isinstance(task.goal, CatchGoal) and end[0] == task.goal.surface
            continue
        problem = ManipulationProblem(LIB.arm, obj, task)
        g = problem.geom[problem.contact_phases[-1]]
        assert end == (problem.surface.name, g["edge"], g["s"]), task.name
    ends = {name: config._end_contact(LIB.tasks[name], LIB.objects["block"])
            for name in ("snatch", "demo_throw", "demo_roll")}
    assert ends == {"snatch": ("palm", 2, pytest.approx(0.022)),
                    "demo_throw": ("top", 0, 0.85),
                    "demo_roll": ("top", 1, pytest.approx(0.926))}


def test_the_shipped_library_still_loads():
    lib = load_library()
    assert set(lib.tasks) == set(LIB.tasks) and lib.sequences == LIB.sequences
