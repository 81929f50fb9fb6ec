"""Parameters of the three nodes: declared with descriptors from config/nodes.yaml, and bad
values refused with a reason while the node keeps its old value.  The nodes are created in
a private context and never spun (parameters need no graph)."""
import shutil

import pytest
import rclpy
import yaml
from rclpy.parameter import Parameter

from dynmanip_core import resources
from dynmanip_ros import params as P
from dynmanip_ros.executor_node import ExecutorNode
from dynmanip_ros.nsk_driver_node import NskDriverNode
from dynmanip_ros.planner_node import PlannerNode

CLASSES = {"planner": PlannerNode, "executor": ExecutorNode, "nsk_driver": NskDriverNode}


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    made = []
    yield ctx, made
    for node in made:
        node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def make(context, name, **kw):
    ctx, made = context
    node = CLASSES[name](context=ctx, **kw)
    made.append(node)
    return node


def test_nodes_yaml_matches_the_tables():
    folder = resources.config_dir()
    assert P.check_file(folder) == []
    for node, table in P.TABLES.items():
        values = P.load_node_defaults(node, folder)
        missing = [s.name for s in table if s.name not in values and s.name != "mu_true"]
        assert missing == [], f"{node}: nodes.yaml lacks {missing}"
        for spec in table:
            if spec.type is float and spec.name in values:
                assert isinstance(values[spec.name], float), \
                    f"{node}.{spec.name} must be written as a float in nodes.yaml"


@pytest.mark.parametrize("name", list(CLASSES))
def test_every_parameter_has_a_descriptor(context, name):
    node = make(context, name)
    for spec in P.TABLES[name]:
        d = node.describe_parameter(spec.name)
        assert d.description, spec.name
        if spec.range is not None and spec.type is float:
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == spec.range
        if spec.range is not None and spec.type is int:
            assert d.integer_range[0].from_value == spec.range[0]


def test_driver_mu_true_defaults_to_the_world(context):
    from dynmanip_core.config import load_library
    node = make(context, "nsk_driver")
    assert node.get_parameter("mu_true").value == load_library().world.mu_true


REFUSED = [
    ("executor", "rate", -5.0, "out of range"),
    ("executor", "lookahead", 2.0, "out of range"),
    ("executor", "rate", 500, "type"),  # an int for a float parameter
    ("executor", "feedforward", "yes", "type"),
    ("executor", "joint_name", "other", "read-only"),
    ("nsk_driver", "kp", float("nan"), ""),
    ("nsk_driver", "mu_true", -0.1, "out of range"),
    ("nsk_driver", "mu_true", 0.0, "mu_true must be > 0"),
    ("nsk_driver", "timer_period", 0.03, "out of range"),  # beyond a call's 20 ms
    ("nsk_driver", "use_sim_time", True, "simulated time is not supported"),
    ("executor", "use_sim_time", True, "simulated time is not supported"),
    ("nsk_driver", "servo_rate", 2000.0, "read-only"),
    ("planner", "trajectory_rate", 0.0, "out of range"),
    ("planner", "plan_workers", 0, "out of range"),
    ("planner", "plan_workers", 2.0, "type"),
    ("planner", "plan_process", False, "read-only"),
    ("planner", "tasks.carry.initial_theta", 5.0, "out of range"),
    ("planner", "tasks.carry.knots", 2, "out of range"),
    ("planner", "tasks.carry.contact.s", 3.0, "out of range"),
    # in range, but the block's edge then runs off the palm's end
    ("planner", "tasks.carry.contact.s", 1.15, "off surface 'top'"),
]


@pytest.mark.parametrize("node_name, param, value, reason", REFUSED)
def test_bad_parameter_values_are_refused(context, node_name, param, value, reason):
    node = make(context, node_name)
    before = node.get_parameter(param).value
    try:
        results = node.set_parameters([Parameter(param, value=value)])
    except Exception as exc:  # rclpy raises for some type errors instead of answering
        assert reason in str(exc).lower() or "type" in str(exc).lower(), exc
    else:
        assert not results[0].successful
        assert reason in results[0].reason.lower(), results[0].reason
    assert node.get_parameter(param).value == before  # node keeps serving the old value
    assert node.p[param] == before if param in node.p.values else True


def test_a_plan_dir_that_cannot_be_a_folder_is_refused(context, tmp_path):
    (tmp_path / "a_file").write_text("x")
    node = make(context, "planner")
    result = node.set_parameters([Parameter("plan_dir", value=str(tmp_path / "a_file" / "sub"))])
    assert not result[0].successful
    assert "is not a folder" in result[0].reason and "a_file" in result[0].reason
    assert node.p["plan_dir"] == ""
    ok = node.set_parameters([Parameter("plan_dir", value=str(tmp_path / "new" / "plans"))])
    assert ok[0].successful  # a folder that can be made is fine


def test_a_plan_that_cannot_be_saved_is_answered_and_says_so(context, tmp_path):
    node = make(context, "planner", parameter_overrides=[
        Parameter("plan_process", value=False), Parameter("plan_dir", value=str(tmp_path / "p"))])
    (tmp_path / "p").write_text("now a file")  # made unusable after it was accepted
    from std_srvs.srv import Trigger
    import json
    response = node._plan("carry", Trigger.Response())
    answer = json.loads(response.message)
    assert response.success and answer["plan_file"] is None
    assert answer["plan_file_error"].startswith("not saved to plan_dir: ")


def test_a_sequence_names_the_step_overrides_it_does_not_apply(context):
    node = make(context, "planner")
    assert node._step_overrides("demo") == {}
    assert node.set_parameters([Parameter("tasks.demo_roll.mu_max", value=2.5)])[0].successful
    assert node._step_overrides("demo") == {"demo_roll": {"mu_max": 2.5}}
    assert node._step_overrides("demo_roll") == {}  # planned alone, it applies them


def test_a_new_diagnostics_period_takes_effect(context):
    node = make(context, "planner")
    assert node.set_parameters([Parameter("diagnostics_period", value=0.25)])[0].successful
    assert node.diag_timer.timer_period_ns == 250_000_000


def test_a_node_started_on_simulated_time_is_refused(context):
    with pytest.raises(ValueError, match="use_sim_time is true; .*simulated time is not "
                                         "supported"):
        make(context, "executor", parameter_overrides=[Parameter("use_sim_time", value=True)])


def test_good_values_reach_the_node(context):
    ex = make(context, "executor")
    assert ex.set_parameters([Parameter("tracking_error_limit", value=0.2)])[0].successful
    assert ex.p["tracking_error_limit"] == 0.2
    pl = make(context, "planner")
    assert pl.set_parameters([Parameter("plan_workers", value=2)])[0].successful
    assert pl.p["plan_workers"] == 2  # read by the next plan request
    drv = make(context, "nsk_driver")
    assert drv.set_parameters([Parameter("inertia_scale", value=1.1)])[0].successful
    assert drv.arm.inertia == pytest.approx(drv.library.arm.inertia * 1.1)
    assert drv.motor.inertia == pytest.approx(drv.arm.inertia)


def test_planner_override_parameters_follow_the_config(context):
    from dynmanip_core.config import load_library
    node = make(context, "planner")
    lib = load_library()
    for task in lib.tasks.values():
        assert node.get_parameter(f"tasks.{task.name}.initial_theta").value == \
            pytest.approx(task.initial_theta)
    assert node._overrides("carry") == {}
    assert node.set_parameters([Parameter("tasks.carry.initial_theta",
                                          value=0.1)])[0].successful
    assert node._overrides("carry") == {"initial_theta": 0.1}
    assert node.set_parameters([Parameter("tasks.carry.mu_fixed", value=0.5)])[0].successful
    assert node._overrides("carry") == {"initial_theta": 0.1, "mu_fixed": 0.5}


def copy_config(tmp_path):
    folder = tmp_path / "config"
    shutil.copytree(resources.config_dir(), folder)
    return folder


def edit_nodes(folder, node, key, value):
    path = folder / "nodes.yaml"
    data = yaml.safe_load(path.read_text())
    data[node]["ros__parameters"][key] = value
    path.write_text(yaml.safe_dump(data))


@pytest.mark.parametrize("node_name, key, value, message", [
    ("executor", "no_such_param", 1.0, "executor.ros__parameters.no_such_param: unknown "
                                       "parameter"),
    ("nsk_driver", "kp", "stiff", "parameter 'kp' must be a float, got 'stiff'"),
    ("executor", "rate", -1.0, "executor.ros__parameters.rate: rate = -1.0 is outside "
                                "[10.0, 5000.0]"),
])
def test_bad_nodes_yaml_is_refused_naming_the_key(context, tmp_path, node_name, key, value,
                                                  message):
    folder = copy_config(tmp_path)
    edit_nodes(folder, node_name, key, value)
    with pytest.raises(ValueError) as err:
        make(context, node_name,
             parameter_overrides=[Parameter("config_dir", value=str(folder))])
    assert message in str(err.value)


def test_an_int_in_nodes_yaml_for_a_float_parameter_is_accepted(context, tmp_path):
    folder = copy_config(tmp_path)
    edit_nodes(folder, "executor", "rate", 250)
    node = make(context, "executor",
                parameter_overrides=[Parameter("config_dir", value=str(folder))])
    assert node.p["rate"] == 250.0 and isinstance(node.p["rate"], float)
