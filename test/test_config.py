"""config/*.yaml and dynmanip_core.config: the shipped files load into the model records with
the values their comments derive, and every kind of bad configuration is refused with a
message that names the file, the key path and the problem."""
import copy
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from dynmanip_core import config, resources
from dynmanip_core.config import ConfigError, load_library
from dynmanip_core.model import CatchGoal, Carry, Library, Obstacle, StateGoal, Task
from dynmanip_core.problem import PLANNER_RANGES

REPO_CONFIG = Path(__file__).resolve().parent.parent / "config"
STEMS = ("arm", "objects", "tasks", "world")


def shipped_docs():
    return {stem: yaml.safe_load((REPO_CONFIG / f"{stem}.yaml").read_text()) for stem in STEMS}


def write_docs(folder, docs):
    folder.mkdir(parents=True, exist_ok=True)
    for stem, doc in docs.items():
        (folder / f"{stem}.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return folder


# ---------------------------------------------------------------------------------------------
# The shipped configuration

@pytest.fixture(scope="module")
def library():
    return load_library(REPO_CONFIG)


def test_shipped_config_loads_by_default():
    folder = resources.config_dir()
    assert (folder / "arm.yaml").is_file()
    lib = load_library()
    assert isinstance(lib, Library)
    assert set(lib.objects) == {"block", "frame", "cube"}
    # the paper's four tasks (section 6) and the composed demo are in the shipped library
    assert {"carry", "snatch", "throw", "roll", "rolling_throw"} <= set(lib.tasks)
    assert "demo" in lib.sequences
    for step in lib.sequences["demo"].steps:
        assert not isinstance(step, str) or step in lib.tasks
    assert lib.world.mu_true > 0.0


def test_load_library_is_its_parts(library):
    arm = config.load_arm(REPO_CONFIG / "arm.yaml")
    objects = config.load_objects(REPO_CONFIG / "objects.yaml")
    tasks, sequences = config.load_tasks(REPO_CONFIG / "tasks.yaml", arm, objects)
    assert arm.motor == library.arm.motor and arm.theta_limits == library.arm.theta_limits
    assert tasks == library.tasks and sequences == library.sequences
    assert config.load_world(REPO_CONFIG / "world.yaml") == library.world


def test_arm_geometry(library):
    arm = library.arm
    assert (arm.length, arm.width) == (1.22, 0.10)  # the paper's figures
    assert [s.name for s in arm.surfaces] == ["top", "palm"]
    top, palm = arm.surface("top"), arm.surface("palm")
    # top: the upper face plus 5 mm of foam, normal up.
    np.testing.assert_allclose(top.normal, [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose([top.start[1], top.end[1]], [arm.width / 2 + 0.005] * 2)
    # palm: 45 degrees to the top face, normal up and toward -x, meeting top where it ends.
    assert palm.angle == pytest.approx(math.pi / 4)
    np.testing.assert_allclose(palm.normal, [-math.sqrt(0.5), math.sqrt(0.5)])
    np.testing.assert_allclose(palm.start, top.end)
    assert palm.end[0] == pytest.approx(arm.length / 2)
    assert 0.09 < palm.length < 0.11
    lo, hi = arm.theta_limits
    assert lo < 0.0 < hi
    assert arm.inertia == pytest.approx(arm.link_inertia + arm.motor.rotor_inertia)


def test_link_inertia_matches_its_derivation(library):
    # The arithmetic in config/arm.yaml's comments, from the assumed dimensions.
    a, t, L, density = 0.10, 0.003, 1.22, 2700.0
    ai = a - 2 * t
    m_tube = density * (a ** 2 - ai ** 2) * L
    i_tube = m_tube * L ** 2 / 12 + density * L * (a ** 4 - ai ** 4) / 12
    palm = library.arm.surface("palm")
    n = palm.normal
    mid = (palm.start + palm.end) / 2
    m_plate = density * 0.10 * 0.10 * 0.006
    c_plate = mid - n * (0.005 + 0.003)
    i_plate = m_plate * (c_plate @ c_plate + 0.10 ** 2 / 12)
    m_top_foam = 30.0 * 1.15 * 0.10 * 0.005
    i_top_foam = m_top_foam * (1.15 ** 2 / 12 + 0.035 ** 2 + 0.0525 ** 2)
    m_palm_foam = 30.0 * palm.length * 0.10 * 0.005
    c_foam = mid - n * 0.0025
    i_palm_foam = m_palm_foam * (c_foam @ c_foam + palm.length ** 2 / 12)
    i_counterweight = i_plate + i_palm_foam
    i_hub = 1.0 * (0.10 ** 2 + 0.10 ** 2) / 12
    total = i_tube + i_plate + i_top_foam + i_palm_foam + i_counterweight + i_hub
    assert library.arm.link_inertia == pytest.approx(total, rel=1e-3)


def test_objects_match_their_closed_forms(library):
    block, frame, cube = (library.objects[k] for k in ("block", "frame", "cube"))
    for obj in (block, frame, cube):
        v = obj.vertices
        area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        assert area > 0.0  # counter-clockwise
        np.testing.assert_allclose(v.mean(axis=0), 0.0, atol=1e-12)  # centred on the CM
    # cube: 7.6 cm solid square, rho = a / sqrt(6)
    assert np.ptp(cube.vertices, axis=0) == pytest.approx([0.076, 0.076])
    assert cube.rho == pytest.approx(0.076 / math.sqrt(6), rel=1e-3)
    assert cube.mass == pytest.approx(600.0 * 0.076 ** 3, rel=1e-3)
    # frame: 27 cm hollow square, rho between the thin-frame values on its inner and outer
    # outline (a / sqrt(3)), and equal to sqrt((a_out^2 + a_in^2) / 6)
    assert np.ptp(frame.vertices, axis=0) == pytest.approx([0.27, 0.27])
    assert 0.24 / math.sqrt(3) < frame.rho < 0.27 / math.sqrt(3)
    assert frame.rho == pytest.approx(math.sqrt((0.27 ** 2 + 0.24 ** 2) / 6), rel=1e-3)
    # block: solid rectangle, rho = sqrt((w^2 + h^2) / 12)
    w, h = np.ptp(block.vertices, axis=0)
    assert block.rho == pytest.approx(math.sqrt((w ** 2 + h ** 2) / 12), rel=1e-3)


def test_carry_task(library):
    task = library.tasks["carry"]
    assert isinstance(task, Task)
    assert (task.object, task.phases, task.knots, task.samples) == ("block", "g", 7, 20)
    assert (task.initial_theta, task.initial_dtheta) == (0.0, 0.0)
    assert task.contact.kind == "line" and task.contact.surface == "top"
    assert task.goal is None and task.end_at_rest
    assert task.durations == (("g1", (0.5, 2.0)),)
    # The edge lies wholly on the surface.
    edge = library.objects["block"].edge_length(task.contact.edge)
    assert 0.0 <= task.contact.s and task.contact.s + edge <= library.arm.surface("top").length


INTEGER_KEYS = {"knots", "samples", "edge", "vertex", "to_edge"} | {
    name for name, spec in PLANNER_RANGES.items() if spec[0] == "int"}  # planner options


def _numbers(node, path=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _numbers(v, f"{path}.{k}" if path else str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        yield path, node


def test_shipped_floats_are_written_as_floats():
    # ROS parameter declaration is strict about int versus double: 1.0, not 1.
    for stem, doc in shipped_docs().items():
        for path, value in _numbers(doc):
            leaf = path.rsplit(".", 1)[-1].split("[")[0]
            expected = int if leaf in INTEGER_KEYS else float
            assert type(value) is expected, f"{stem}.yaml: {path} = {value!r}"


def test_integers_are_accepted_where_floats_are_expected(tmp_path):
    docs = shipped_docs()
    docs["objects"]["objects"]["block"]["mass"] = 1
    docs["arm"]["arm"]["theta_limits"] = [-3, 3]
    lib = load_library(write_docs(tmp_path / "config", docs))
    assert lib.objects["block"].mass == 1.0 and isinstance(lib.objects["block"].mass, float)
    assert lib.arm.theta_limits == (-3.0, 3.0)


def test_full_task_schema_maps_onto_the_model(tmp_path):
    docs = shipped_docs()
    docs["tasks"]["tasks"]["toss"] = {
        "description": "roll the cube over its vertex 1 and throw it",
        "object": "cube", "phases": "grf", "knots": 9, "samples": 30,
        "objective": "mix", "objective_weight": 0.5, "mu": 1.2, "mu_max": 2.0,
        "initial": {"theta": -0.5, "dtheta": 0.0,
                    "contact": {"surface": "top", "s": 0.9, "edge": 0}},
        "roll": {"to_edge": 1},
        "goal": {"catch": {"theta": 0.2, "surface": "top", "vertex": 2, "s": 0.9,
                           "psi": 0.1}},
        "limits": {"theta": [-1.5, 1.5], "theta_end": [-1.0, 1.0],
                   "durations": {"flight": [0.1, 0.8], "g1": [0.2, 1.0], "roll": [0.1, 0.5]}},
        "planner": {"roll_min_rate": 1, "roll_exact_onset": True, "roll_substeps": 8,
                    "slsqp": "numba"},
        "obstacles": [{"name": "table", "start": [0.2, -0.3], "end": [0.6, -0.3]},
                      {"name": "shelf", "start": [0.2, 0.3], "end": [0.4, 0.3],
                       "thickness": 0.03}],
    }
    docs["tasks"]["tasks"]["lob"] = {
        "object": "block", "phases": "gf", "knots": 7, "samples": 20,
        "initial": {"theta": 0.0, "dtheta": 0.0,
                    "contact": {"surface": "palm", "s": 0.0, "edge": 0}},
        "goal": {"state": {"dphi": 0.0, "x": 0.5}},
    }
    docs["tasks"]["tasks"]["grab"] = {
        "object": "block", "phases": "rg", "knots": 9, "samples": 20,
        "initial": {"theta": 0.0, "dtheta": 0.0,
                    "contact": {"surface": "palm", "s": 0.01, "vertex": 0, "psi": 0.3}},
        "roll": {"to_edge": 3},
        "end_at_rest": False,  # (a task ending in contact: after a flight it is refused)
    }
    docs["tasks"]["sequences"] = {
        # (not toss twice: the first lands the cube on its edge 1, the second starts on 0)
        "show": {"object": "cube", "description": "toss and carry back",
                 "steps": ["toss", {"carry": {"theta": -0.5, "duration": 2.0}}]}}
    lib = load_library(write_docs(tmp_path / "config", docs))
    toss = lib.tasks["toss"]
    assert (toss.objective, toss.objective_weight, toss.mu_fixed, toss.mu_max) == \
        ("mix", 0.5, 1.2, 2.0)
    assert toss.roll_to_edge == 1
    assert toss.goal == CatchGoal(theta=0.2, surface="top", vertex=2, s=0.9, psi=0.1)
    assert toss.theta_limits == (-1.5, 1.5) and toss.theta_end == (-1.0, 1.0)
    # durations in phase order, whatever the order in the file
    assert toss.durations == (("g1", (0.2, 1.0)), ("roll", (0.1, 0.5)), ("flight", (0.1, 0.8)))
    table, shelf = toss.obstacles
    assert (table.name, table.start, table.end) == ("table", (0.2, -0.3), (0.6, -0.3))
    assert table.thickness == Obstacle("x", (0.0, 0.0), (1.0, 0.0)).thickness  # the default
    assert shelf.thickness == 0.03
    # planner options, by name, each of its default's type
    assert toss.planner == (("roll_exact_onset", True), ("roll_min_rate", 1.0),
                            ("roll_substeps", 8), ("slsqp", "numba"))
    assert isinstance(toss.planner[1][1], float)
    assert lib.tasks["lob"].planner == ()
    assert lib.tasks["lob"].goal == StateGoal(values=(("x", 0.5), ("dphi", 0.0)))
    grab = lib.tasks["grab"]
    assert grab.contact.kind == "point" and (grab.contact.vertex, grab.contact.psi) == (0, 0.3)
    assert not grab.end_at_rest
    assert lib.sequences["show"].steps == ("toss", Carry(theta=-0.5, duration=2.0))
    assert list(lib.tasks)[-3:] == ["toss", "lob", "grab"]  # file order


@pytest.mark.parametrize("phases, keys", [
    ("g", ("g1",)), ("rg", ("roll", "g2")), ("gf", ("g1", "flight")),
    ("grg", ("g1", "roll", "g2")), ("grf", ("g1", "roll", "flight")),
])
def test_phase_keys(phases, keys):
    assert config.phase_keys(phases) == keys


# ---------------------------------------------------------------------------------------------
# Resource lookup order

def test_config_dir_prefers_ament_then_share_then_source(tmp_path, monkeypatch):
    ament = tmp_path / "ament"
    (ament / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (ament / "share" / "ament_index" / "resource_index" / "packages" / "dynmanip").touch()
    (ament / "share" / "dynmanip" / "config").mkdir(parents=True)
    prefix = tmp_path / "venv"
    (prefix / "share" / "dynmanip" / "config").mkdir(parents=True)
    source = Path(resources.__file__).resolve().parent.parent / "config"

    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'elsewhere'}:{ament}")
    monkeypatch.setattr(sys, "prefix", str(prefix))
    assert resources.config_dir() == ament / "share" / "dynmanip" / "config"
    monkeypatch.delenv("AMENT_PREFIX_PATH")
    assert resources.config_dir() == prefix / "share" / "dynmanip" / "config"
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "bare"))
    assert resources.config_dir() == source
    assert resources.config_candidates() == [tmp_path / "bare" / "share" / "dynmanip" / "config",
                                             source]


# ---------------------------------------------------------------------------------------------
# Bad configurations: each mutation of the shipped files, and the message it must give.

def put(path, value):
    """Mutator setting docs[stem][k1][k2]... = value; path 'stem:k1.k2.0.k3'."""
    def mutate(docs):
        node, last = _walk(docs, path)
        node[last] = copy.deepcopy(value)
    return mutate


def drop(path):
    def mutate(docs):
        node, last = _walk(docs, path)
        del node[last]
    return mutate


def _walk(docs, path):
    stem, keys = path.split(":")
    parts = [int(p) if p.isdigit() else p for p in keys.split(".")]
    node = docs[stem]
    for p in parts[:-1]:
        node = node[p]
    return node, parts[-1]


def both(*mutators):
    def mutate(docs):
        for m in mutators:
            m(docs)
    return mutate


CARRY = "tasks:tasks.carry"
CONTACT = CARRY + ".initial.contact"
SNATCH = {"object": "block", "phases": "rg", "knots": 9, "samples": 20,
          "initial": {"theta": 0.0, "dtheta": 0.0,
                      "contact": {"surface": "palm", "s": 0.01, "vertex": 0, "psi": 0.3}},
          "roll": {"to_edge": 3}}
THROW = {"object": "block", "phases": "gf", "knots": 7, "samples": 20,
         "initial": {"theta": 0.0, "dtheta": 0.0,
                     "contact": {"surface": "palm", "s": 0.0, "edge": 0}},
         "goal": {"catch": {"theta": 0.0, "surface": "palm", "vertex": 1, "s": 0.02,
                            "psi": 0.2}}}
SQ = 0.038
DENTED = [[-SQ, -SQ], [SQ, -SQ], [SQ, SQ], [0.0, 0.5 * SQ], [-SQ, SQ]]
PENTAGRAM = [[round(0.05 * math.cos(math.pi / 2 + 4 * math.pi * k / 5), 6),
              round(0.05 * math.sin(math.pi / 2 + 4 * math.pi * k / 5), 6)] for k in range(5)]

# (id, file, mutation, key path in the message, pattern of the problem)
BAD = [
    # arm.yaml
    ("missing-field", "arm", drop("arm:arm.motor.peak_torque"),
     "arm.motor.peak_torque", r"required key is missing"),
    ("string-for-number", "arm", put("arm:arm.length", "1.22"),
     "arm.length", r"expected a number, got str '1\.22'"),
    ("bool-for-number", "arm", put("arm:arm.motor.viscous", True),
     "arm.motor.viscous", r"expected a number, got bool True"),
    ("list-for-number", "arm", put("arm:arm.width", [0.1]),
     "arm.width", r"expected a number, got list \[0\.1\]"),
    ("exponent-as-text", "arm", put("arm:arm.motor.torque_lag", "4e-3"),
     "arm.motor.torque_lag", r"got str '4e-3' \(YAML reads an exponent .* 1\.0e-3\)"),
    ("infinite", "arm", put("arm:arm.link_inertia", float("inf")),
     "arm.link_inertia", r"expected a finite number, got inf"),
    ("nan", "arm", put("arm:arm.motor.coulomb", float("nan")),
     "arm.motor.coulomb", r"expected a finite number, got nan"),
    ("zero-inertia", "arm", put("arm:arm.link_inertia", 0.0),
     "arm.link_inertia", r"must be positive, got 0\.0"),
    ("negative-friction", "arm", put("arm:arm.motor.coulomb", -1.0),
     "arm.motor.coulomb", r"must not be negative, got -1\.0"),
    ("zero-length-surface", "arm", put("arm:arm.surfaces.palm.end", [0.54, 0.055]),
     "arm.surfaces.palm", r"zero length"),
    ("surface-point-size", "arm", put("arm:arm.surfaces.top.start", [0.0, 0.0, 0.0]),
     "arm.surfaces.top.start", r"expected a list of 2 numbers"),
    ("limits-reversed", "arm", put("arm:arm.theta_limits", [3.0, -3.0]),
     "arm.theta_limits", r"min 3\.0 is not below max -3\.0"),
    ("unknown-arm-key", "arm", put("arm:arm.colour", "silver"),
     "arm.colour", r"unknown key 'colour' \(allowed: length, link_inertia, motor, name, "
                   r"surfaces, theta_limits, width\)"),
    ("unknown-motor-key", "arm", put("arm:arm.motor.gear_ratio", 1.0),
     "arm.motor.gear_ratio", r"unknown key 'gear_ratio' \(allowed: coulomb, .*viscous\)"),
    ("bad-surface-name", "arm", put("arm:arm.surfaces", {"the palm": {"start": [0.0, 0.0],
                                                                      "end": [1.0, 0.0]}}),
     "arm.surfaces", r"bad surface name 'the palm'"),
    ("unknown-top-key", "arm", put("arm:robot", {}),
     "robot", r"unknown key 'robot' \(allowed: arm\)"),
    # objects.yaml
    ("clockwise", "objects", put("objects:objects.block.vertices",
                                 [[-SQ, -0.025], [-SQ, 0.025], [SQ, 0.025], [SQ, -0.025]]),
     "objects.block.vertices", r"vertices run clockwise .*list them counter-clockwise"),
    ("non-convex", "objects", put("objects:objects.cube.vertices", DENTED),
     "objects.cube.vertices", r"not a convex polygon: vertex 3 is a reflex"),
    ("collinear", "objects", put("objects:objects.cube.vertices",
                                 [[-SQ, -SQ], [0.0, -SQ], [SQ, -SQ], [SQ, SQ], [-SQ, SQ]]),
     "objects.cube.vertices", r"not a convex polygon: vertex 1 is collinear"),
    ("star", "objects", put("objects:objects.cube.vertices", PENTAGRAM),
     "objects.cube.vertices", r"winds 2 times"),
    ("two-vertices", "objects", put("objects:objects.cube.vertices", [[-SQ, 0.0], [SQ, 0.0]]),
     "objects.cube.vertices", r"at least 3 vertices, got 2"),
    ("repeated-vertex", "objects", put("objects:objects.cube.vertices",
                                       [[-SQ, -SQ], [-SQ, -SQ], [SQ, -SQ], [SQ, SQ], [-SQ, SQ]]),
     "objects.cube.vertices", r"edge 0 \(vertex 0 to vertex 1\) has zero length"),
    ("cm-outside", "objects", put("objects:objects.cube.vertices",
                                  [[0.1, -SQ], [0.2, -SQ], [0.2, SQ], [0.1, SQ]]),
     "objects.cube.vertices", r"centre of mass.*not inside"),
    ("vertex-not-a-pair", "objects", put("objects:objects.cube.vertices.2", [SQ, SQ, 0.0]),
     "objects.cube.vertices[2]", r"expected a list of 2 numbers"),
    ("zero-mass", "objects", put("objects:objects.frame.mass", 0.0),
     "objects.frame.mass", r"must be positive, got 0\.0"),
    ("negative-mass", "objects", put("objects:objects.frame.mass", -0.1),
     "objects.frame.mass", r"must be positive, got -0\.1"),
    ("zero-rho", "objects", put("objects:objects.block.rho", 0.0),
     "objects.block.rho", r"must be positive, got 0\.0"),
    ("missing-rho", "objects", drop("objects:objects.block.rho"),
     "objects.block.rho", r"required key is missing"),
    ("unknown-object-key", "objects", put("objects:objects.block.colour", "oak"),
     "objects.block.colour", r"unknown key 'colour' \(allowed: mass, rho, vertices\)"),
    # tasks.yaml
    ("unknown-object", "tasks", put(CARRY + ".object", "foo"),
     "tasks.carry.object", r"unknown object 'foo' \(known: block, cube, frame\)"),
    ("unknown-surface", "tasks", put(CONTACT + ".surface", "side"),
     "tasks.carry.initial.contact.surface", r"unknown surface 'side' \(known: palm, top\)"),
    ("edge-out-of-range", "tasks", put(CONTACT + ".edge", 4),
     "tasks.carry.initial.contact.edge", r"edge index 4 out of range .*0\.\.3"),
    ("vertex-out-of-range", "tasks",
     both(put("tasks:tasks.snatch", SNATCH), put("tasks:tasks.snatch.initial.contact.vertex", 7)),
     "tasks.snatch.initial.contact.vertex",
     r"vertex index 7 out of range \(the object has 4 vertices: 0\.\.3\)"),
    ("catch-vertex-out-of-range", "tasks",
     both(put("tasks:tasks.throw", THROW), put("tasks:tasks.throw.goal.catch.vertex", -1)),
     "tasks.throw.goal.catch.vertex", r"vertex index -1 out of range"),
    ("edge-and-vertex", "tasks", put(CONTACT + ".vertex", 1),
     "tasks.carry.initial.contact", r"exactly one of 'edge' .* or 'vertex'"),
    ("vertex-without-psi", "tasks",
     both(put("tasks:tasks.snatch", SNATCH), drop("tasks:tasks.snatch.initial.contact.psi")),
     "tasks.snatch.initial.contact.psi", r"required key is missing"),
    ("edge-for-roll-start", "tasks",
     both(put("tasks:tasks.snatch", SNATCH),
          put("tasks:tasks.snatch.initial.contact", {"surface": "palm", "s": 0.0, "edge": 0})),
     "tasks.snatch.initial.contact.edge", r"first phase is 'r'"),
    ("edge-off-surface", "tasks", put(CONTACT + ".s", 1.1),
     "tasks.carry.initial.contact.s", r"edge 0 at s = 1\.1 runs off surface 'top': it spans s "
                                      r"from 1\.1 to 1\.176 m, the surface from 0 to 1\.15 m"),
    ("few-knots", "tasks", put(CARRY + ".knots", 3),
     "tasks.carry.knots", r"must be at least 4, got 3"),
    ("few-samples", "tasks", put(CARRY + ".samples", 1),
     "tasks.carry.samples", r"must be at least 2, got 1"),
    ("float-knots", "tasks", put(CARRY + ".knots", 7.0),
     "tasks.carry.knots", r"expected an integer, got float 7\.0"),
    ("phase-letter", "tasks", put(CARRY + ".phases", "gx"),
     "tasks.carry.phases", r"unknown phase letter 'x' in 'gx' \(allowed: g = grasp, r = roll, "
                           r"f = flight\)"),
    ("flight-not-last", "tasks", put(CARRY + ".phases", "gfg"),
     "tasks.carry.phases", r"'gfg': flight \(f\) can only be the last phase"),
    ("repeated-phase", "tasks", put(CARRY + ".phases", "gg"),
     "tasks.carry.phases", r"'gg': phase 'g' twice in a row"),
    ("two-rolls", "tasks", put(CARRY + ".phases", "grgrg"),
     "tasks.carry.phases", r"at most one roll"),
    ("flight-only", "tasks", put(CARRY + ".phases", "f"),
     "tasks.carry.phases", r"needs a contact phase"),
    ("empty-phases", "tasks", put(CARRY + ".phases", ""),
     "tasks.carry.phases", r"empty phase string"),
    ("unknown-planner-option", "tasks", put(CARRY + ".planner", {"roll_speed": 1.0}),
     "tasks.carry.planner.roll_speed", r"unknown key 'roll_speed' \(allowed: .*roll_min_rate"),
    ("planner-option-text", "tasks", put(CARRY + ".planner", {"roll_exact_onset": "yes"}),
     "tasks.carry.planner.roll_exact_onset", r"expected true or false, got str 'yes'"),
    ("planner-option-negative", "tasks", put(CARRY + ".planner", {"roll_min_rate": -1.0}),
     "tasks.carry.planner.roll_min_rate", r"must not be negative, got -1\.0"),
    ("planner-slsqp-unknown", "tasks", put(CARRY + ".planner", {"slsqp": "fortran"}),
     "tasks.carry.planner.slsqp", r"unknown SLSQP backend 'fortran' \(known: .*numba"),
    ("planner-slsqp-not-text", "tasks", put(CARRY + ".planner", {"slsqp": 1}),
     "tasks.carry.planner.slsqp", r"expected a string, got int"),
    ("planner-stall-zero", "tasks", put(CARRY + ".planner", {"stall_iterations": 0}),
     "tasks.carry.planner.stall_iterations", r"must be at least 1, got 0"),
    ("planner-feasible-stall-negative", "tasks",
     put(CARRY + ".planner", {"feasible_stall_iterations": -1}),
     "tasks.carry.planner.feasible_stall_iterations", r"must be at least 0, got -1"),
    ("planner-retry-negative", "tasks", put(CARRY + ".planner", {"retry_batches": -1}),
     "tasks.carry.planner.retry_batches", r"must be at least 0, got -1"),
    ("planner-random-starts-negative", "tasks", put(CARRY + ".planner", {"random_starts": -1}),
     "tasks.carry.planner.random_starts", r"must be at least 0, got -1"),
    ("planner-random-starts-real", "tasks", put(CARRY + ".planner", {"random_starts": 1.5}),
     "tasks.carry.planner.random_starts", r"1\.5"),
    ("planner-touchdown-restore-text", "tasks",
     put(CARRY + ".planner", {"touchdown_restore": "no"}),
     "tasks.carry.planner.touchdown_restore", r"expected true or false, got str 'no'"),
    ("planner-restore-stall-negative", "tasks",
     put(CARRY + ".planner", {"restore_stall_iterations": -1}),
     "tasks.carry.planner.restore_stall_iterations", r"must be at least 0, got -1"),
    ("planner-rounds-zero", "tasks", put(CARRY + ".planner", {"restore_rounds": 0}),
     "tasks.carry.planner.restore_rounds", r"must be at least 1, got 0"),
    ("planner-nfev-float", "tasks", put(CARRY + ".planner", {"restore_max_nfev": 60.5}),
     "tasks.carry.planner.restore_max_nfev", r"integer"),
    ("unknown-task-key", "tasks", put(CARRY + ".speed", 1.0),
     "tasks.carry.speed", r"unknown key 'speed' \(allowed: .*description.*samples\)"),
    ("missing-initial", "tasks", drop(CARRY + ".initial"),
     "tasks.carry.initial", r"required key is missing"),
    ("missing-dtheta", "tasks", drop(CARRY + ".initial.dtheta"),
     "tasks.carry.initial.dtheta", r"required key is missing"),
    ("unknown-objective", "tasks", put(CARRY + ".objective", "fast"),
     "tasks.carry.objective", r"unknown objective 'fast' \(allowed: min_mu, impact_velocity, "
                              r"mix\)"),
    ("mu-above-max", "tasks", both(put(CARRY + ".mu", 2.0), put(CARRY + ".mu_max", 1.5)),
     "tasks.carry.mu", r"fixed mu 2\.0 exceeds mu_max 1\.5"),
    ("end-at-rest-text", "tasks", put(CARRY + ".end_at_rest", "yes"),
     "tasks.carry.end_at_rest", r"expected true or false, got str 'yes'"),
    ("theta-end-reversed", "tasks", put(CARRY + ".limits.theta_end", [0.5, 0.2]),
     "tasks.carry.limits.theta_end", r"min 0\.5 is above max 0\.2"),
    ("theta-limits-reversed", "tasks", put(CARRY + ".limits.theta", [1.0, -1.0]),
     "tasks.carry.limits.theta", r"min 1\.0 is above max -1\.0"),
    ("theta-limits-beyond-arm", "tasks", put(CARRY + ".limits.theta", [-4.0, 1.0]),
     "tasks.carry.limits.theta", r"\[-4\.0, 1\.0\] lies outside the arm's theta_limits"),
    ("initial-beyond-limits", "tasks", put(CARRY + ".limits.theta", [0.1, 1.0]),
     "tasks.carry.initial.theta", r"0\.0 lies outside the theta limits \[0\.1, 1\.0\]"),
    ("duration-reversed", "tasks", put(CARRY + ".limits.durations.g1", [2.0, 0.5]),
     "tasks.carry.limits.durations.g1", r"min 2\.0 is above max 0\.5"),
    ("duration-zero", "tasks", put(CARRY + ".limits.durations.g1", [0.0, 0.5]),
     "tasks.carry.limits.durations.g1[0]", r"must be positive, got 0\.0"),
    ("duration-of-absent-phase", "tasks", put(CARRY + ".limits.durations.roll", [0.1, 0.5]),
     "tasks.carry.limits.durations.roll", r"unknown key 'roll' \(allowed: g1\)"),
    ("goal-without-flight", "tasks", put(CARRY + ".goal", {"state": {"x": 0.0}}),
     "tasks.carry.goal", r"a goal goes only with a flight"),
    ("flight-without-goal", "tasks", both(put("tasks:tasks.throw", THROW),
                                          drop("tasks:tasks.throw.goal")),
     "tasks.throw.goal", r"required key is missing .*end in flight"),
    ("two-goals", "tasks", both(put("tasks:tasks.throw", THROW),
                                put("tasks:tasks.throw.goal.state", {"x": 0.0})),
     "tasks.throw.goal", r"exactly one of 'catch' or 'state'"),
    ("unknown-state-key", "tasks", both(put("tasks:tasks.throw", THROW),
                                        put("tasks:tasks.throw.goal", {"state": {"z": 0.0}})),
     "tasks.throw.goal.state.z", r"unknown key 'z' \(allowed: dphi, dx, dy, phi, x, y\)"),
    ("catch-off-surface", "tasks", both(put("tasks:tasks.throw", THROW),
                                        put("tasks:tasks.throw.goal.catch.s", 0.5)),
     "tasks.throw.goal.catch.s", r"s = 0\.5 is off surface 'palm'"),
    ("roll-missing", "tasks", both(put("tasks:tasks.snatch", SNATCH),
                                   drop("tasks:tasks.snatch.roll")),
     "tasks.snatch.roll", r"required key is missing .*give roll\.to_edge"),
    ("roll-without-r", "tasks", put(CARRY + ".roll", {"to_edge": 1}),
     "tasks.carry.roll", r"phases 'g' have no roll"),
    ("roll-to-far-edge", "tasks", both(put("tasks:tasks.snatch", SNATCH),
                                       put("tasks:tasks.snatch.roll.to_edge", 1)),
     "tasks.snatch.roll.to_edge", r"edge 1 cannot land .*\(vertex 0\); possible: 0, 3"),
    ("obstacle-zero-length", "tasks", put(CARRY + ".obstacles",
                                          [{"name": "table", "start": [0.3, 0.0],
                                            "end": [0.3, 0.0]}]),
     "tasks.carry.obstacles[0].end", r"zero-length obstacle"),
    ("obstacle-thin", "tasks", put(CARRY + ".obstacles",
                                   [{"name": "table", "start": [0.3, 0.0], "end": [0.5, 0.0],
                                     "thickness": 0.0}]),
     "tasks.carry.obstacles[0].thickness", r"must be positive, got 0\.0"),
    ("obstacle-old-schema", "tasks", put(CARRY + ".obstacles",
                                         [{"name": "table", "point": [0.3, 0.0],
                                           "normal": [0.0, 1.0]}]),
     "tasks.carry.obstacles[0].point", r"unknown key 'point' \(allowed: end, name, start, "
                                       r"thickness\)"),
    ("bad-task-name", "tasks", put("tasks:tasks.bad-name", SNATCH),
     "tasks", r"bad task name 'bad-name'"),
    ("no-sequences-key", "tasks", drop("tasks:sequences"),
     "sequences", r"required key is missing"),
    ("sequences-list", "tasks", put("tasks:sequences", []),
     "sequences", r"expected a mapping \(write \{\} for none\)"),
    ("sequence-unknown-task", "tasks",
     put("tasks:sequences", {"show": {"object": "block", "steps": ["carry", "juggle"]}}),
     "sequences.show.steps[1]", r"unknown task 'juggle' \(known: (\w+, )*carry(, \w+)*\)"),
    ("sequence-wrong-object", "tasks",
     put("tasks:sequences", {"show": {"object": "cube", "steps": ["carry"]}}),
     "sequences.show.steps[0]", r"task 'carry' handles object 'block', the sequence 'cube'"),
    ("sequence-bad-carry", "tasks",
     put("tasks:sequences", {"show": {"object": "block",
                                      "steps": [{"carry": {"theta": 0.5, "duration": -1.0}}]}}),
     "sequences.show.steps[0].carry.duration", r"must be positive, got -1\.0"),
    ("sequence-empty", "tasks", put("tasks:sequences", {"show": {"object": "block", "steps": []}}),
     "sequences.show.steps", r"non-empty list of steps"),
    ("sequence-named-as-task", "tasks",
     put("tasks:sequences", {"carry": {"object": "block", "steps": ["carry"]}}),
     "sequences.carry", r"a task has the same name"),
    # world.yaml
    ("world-missing", "world", drop("world:world.mu_true"),
     "world.mu_true", r"required key is missing"),
    ("world-text", "world", put("world:world.mu_true", "high"),
     "world.mu_true", r"expected a number, got str 'high'"),
    ("world-negative", "world", put("world:world.mu_true", -0.5),
     "world.mu_true", r"must be positive"),
]


@pytest.mark.parametrize("stem, mutate, key, problem", [c[1:] for c in BAD],
                         ids=[c[0] for c in BAD])
def test_bad_configuration_is_refused(tmp_path, stem, mutate, key, problem):
    docs = shipped_docs()
    mutate(docs)
    folder = write_docs(tmp_path / "config", docs)
    with pytest.raises(ConfigError) as info:
        load_library(folder)
    error = info.value
    message = str(error)
    path = str((folder / f"{stem}.yaml").resolve())
    assert message.startswith(f"{path}: {key}: "), message
    assert (error.path, error.key) == (path, key)
    assert re.search(problem, error.problem), message


def test_bad_case_ids_are_unique():
    ids = [c[0] for c in BAD]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("text, problem", [
    ("arm: {name: a, name: b}\n", r"line 1, column \d+: invalid YAML: duplicate key 'name'"),
    ("arm: [1.0,\n", r"invalid YAML"),
    ("", r"the file is empty"),
    ("- 1.0\n", r"expected a mapping, got list"),
])
def test_unreadable_file_is_refused(tmp_path, text, problem):
    path = tmp_path / "arm.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=problem) as info:
        config.load_arm(path)
    assert str(info.value).startswith(str(path.resolve()) + ": ")


def test_missing_file_is_refused(tmp_path):
    write_docs(tmp_path / "config", {k: v for k, v in shipped_docs().items() if k != "world"})
    with pytest.raises(ConfigError, match=r"world\.yaml: file not found"):
        load_library(tmp_path / "config")


def test_config_error_is_a_value_error_with_parts():
    error = ConfigError("config/tasks.yaml", "tasks.snatch.object", "unknown object 'foo'")
    assert isinstance(error, ValueError)
    assert str(error) == "config/tasks.yaml: tasks.snatch.object: unknown object 'foo'"
    assert str(ConfigError("config/arm.yaml", None, "file not found")) == \
        "config/arm.yaml: file not found"


def test_paths_inside_the_working_folder_are_shown_relative(tmp_path, monkeypatch):
    docs = shipped_docs()
    docs["tasks"]["tasks"]["carry"]["object"] = "foo"
    write_docs(tmp_path / "config", docs)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_library(Path("config"))
    assert str(info.value) == ("config/tasks.yaml: tasks.carry.object: unknown object 'foo' "
                               "(known: block, cube, frame)")
