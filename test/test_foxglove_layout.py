"""config/foxglove/exo_session.json names only what the suite publishes: every topic and
message path its panels reference exists (the field in the topic's message type, or an output
field of the layout's own script, whose inputs are suite topics), and its panels tree is whole."""

import json
import re

import pytest
from paths import PATIENTS, ROOT

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.patient import load_patient_file
from exo_ros.recording.schemas import SESSION_TOPICS
from exo_ros.urdf import leg_urdf
from exo_ros.view.leg_topics import LEG_TOPICS, typestore

LAYOUT = ROOT / "config" / "foxglove" / "exo_session.json"
SUITE_TOPICS = {**SESSION_TOPICS, **LEG_TOPICS}


@pytest.fixture(scope="module")
def layout():
    return json.loads(LAYOUT.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def script(layout):
    (node,) = layout["userNodes"].values()
    return node["sourceCode"]


def leaves(tree):
    if isinstance(tree, str):
        return [tree]
    return leaves(tree["first"]) + leaves(tree["second"])


def script_io(source):
    inputs = re.search(r"export const inputs = \[(.*?)\];", source, re.S).group(1)
    output = re.search(r'export const output = "([^"]+)";', source).group(1)
    fields = re.findall(r"(\w+): number;", re.search(r"type Output = \{(.*?)\};", source,
                                                     re.S).group(1))
    return re.findall(r'"([^"]+)"', inputs), output, set(fields)


def references(layout):
    """(panel, message path) of every panel: plots, the indicator, the 3D URDF layers, the
    diagnostics panel."""
    out = []
    for panel, config in layout["configById"].items():
        kind = panel.split("!")[0]
        if kind == "Plot":
            out += [(panel, p["value"]) for p in config["paths"]]
        elif kind == "Indicator":
            out.append((panel, config["path"]))
        elif kind == "3D":
            out += [(panel, layer["topic"]) for layer in config["layers"].values()
                    if layer["layerId"] == "foxglove.Urdf"]
            out += [(panel, topic) for topic in config["topics"]]
        elif kind == "DiagnosticSummary":
            out.append((panel, config["topicToRender"]))
        else:
            raise AssertionError(f"{panel}: a panel kind this test does not check")
    return out


def split_path(path, topics):
    topic = max((t for t in topics if path == t or path.startswith(t + ".")), key=len,
                default=None)
    assert topic is not None, f"{path}: no such topic"
    return topic, [f for f in path[len(topic) + 1:].split(".") if f]


def field_exists(msgtype, fields):
    store = typestore()
    for name in fields:
        name = re.sub(r"\[\d+\]$", "", name)
        known = {f[0]: f[1] for f in store.fielddefs[msgtype][1]}
        assert name in known, f"{msgtype} has no field {name}"
        kind = known[name]
        msgtype = kind[1] if kind[0] == 2 else (  # a nested message
            kind[1][0][1] if kind[0] in (3, 4) and kind[1][0][0] == 2 else None)


def test_panel_tree_is_whole(layout):
    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


def test_every_topic_and_path_exists(layout, script):
    _, output, fields = script_io(script)
    refs = references(layout)
    assert len(refs) > 10
    for panel, path in refs:
        topic, path_fields = split_path(path, [*SUITE_TOPICS, output])
        if topic == output:
            assert len(path_fields) == 1 and path_fields[0] in fields, (panel, path)
        else:
            field_exists(SUITE_TOPICS[topic], path_fields)


def test_the_layout_shows_what_the_issue_asks(layout):
    paths = {path for _, path in references(layout)}
    for joint in JOINT_NAMES:
        for what in ("master_deg", "slave_deg", "error_deg", "torque", "limit", "limit_neg"):
            assert f"/studio_script/exo_joints.{joint}_{what}" in paths
    assert {"/robot_description", "/master/robot_description", "/diagnostics",
            "/estop.data"} <= paths


def test_script_reads_suite_topics_and_names_every_output(script):
    inputs, output, fields = script_io(script)
    assert set(inputs) <= set(SUITE_TOPICS) and output.startswith("/studio_script/")
    joints = re.findall(r'"(\w+)"', re.search(r"const JOINTS = \[(.*?)\];", script).group(1))
    assert tuple(joints) == JOINT_NAMES
    made = {f"{j}_{suffix}" for j in joints
            for suffix in re.findall(r"out\[`\$\{j\}_(\w+)`\]", script)}
    assert made == fields


def test_script_finds_the_torque_limits_in_the_generated_urdf(script):
    """The script's regex (JavaScript, the same syntax in Python's re here) on the URDF."""
    pattern = re.search(r"const re = /(.*)/g;", script).group(1)
    patient = load_patient_file(PATIENTS / "subject1_90kg_190cm.yaml")
    limits = {m[0]: float(m[1]) for m in re.findall(pattern, leg_urdf(patient, (12.0, 9.0)))}
    assert limits == {"knee": pytest.approx(min(12.0, patient.limits["knee"].max_effort)),
                      "ankle": pytest.approx(min(9.0, patient.limits["ankle"].max_effort))}


def test_suite_topics_are_published_by_the_suite():
    """Each session topic the layout's paths use is a string in a node's source."""
    sources = "".join(p.read_text() for p in (ROOT / "exo_ros").rglob("*.py"))
    for topic in ("/master/joint_states", "/slave/joint_states", "/slave/joint_commands",
                  "/diagnostics", "/estop"):
        assert f'"{topic}"' in sources, topic
