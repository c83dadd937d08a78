"""The launch files, executed against a small stand-in for launch/launch_ros (not on PyPI):
each starts the right executables with the patient and device files and the bus overrides."""

import importlib.util
import sys
import types

import pytest
from paths import ROOT

SETUP_EXECUTABLES = (ROOT / "setup.py").read_text()


class Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def fake_launch_modules(monkeypatch):
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda actions: list(actions)
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = type("DeclareLaunchArgument", (Recorder,), {})
    subs = types.ModuleType("launch.substitutions")
    subs.LaunchConfiguration = lambda name: ("arg", name)
    subs.PathJoinSubstitution = lambda parts: ("join", tuple(parts))
    subs.Command = lambda parts: ("command", tuple(parts))
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = type("Node", (Recorder,), {})
    conditions = types.ModuleType("launch.conditions")
    conditions.IfCondition = type("IfCondition", (Recorder,), {})
    conditions.UnlessCondition = type("UnlessCondition", (Recorder,), {})
    ros_subs = types.ModuleType("launch_ros.substitutions")
    ros_subs.FindPackageShare = lambda pkg: ("share", pkg)
    descriptions = types.ModuleType("launch_ros.parameter_descriptions")
    descriptions.ParameterValue = type("ParameterValue", (Recorder,), {})
    for name, module in {"launch": launch, "launch.actions": actions,
                         "launch.substitutions": subs, "launch.conditions": conditions,
                         "launch_ros": launch_ros,
                         "launch_ros.actions": ros_actions,
                         "launch_ros.substitutions": ros_subs,
                         "launch_ros.parameter_descriptions": descriptions}.items():
        monkeypatch.setitem(sys.modules, name, module)


def load(monkeypatch, name):
    fake_launch_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location(name, ROOT / "launch" / f"{name}.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


#: The optional viewers (`view:=true`, `rviz:=true`): no control loop among them.
VIEWERS = ("exo_view", "robot_state_publisher", "static_transform_publisher", "rviz2")


def nodes_of(description, viewers=False):
    """executable → Node kwargs; the viewers only if asked for."""
    return {a.kwargs["executable"]: a.kwargs for a in description
            if type(a).__name__ == "Node" and (viewers or a.kwargs["executable"] not in VIEWERS)}


def args_of(description):
    return {a.args[0]: a.kwargs for a in description
            if type(a).__name__ == "DeclareLaunchArgument"}


@pytest.mark.parametrize("name,executables", [
    ("sim", {"sim_plant", "can_driver", "exo_controller", "master_leg"}),
    ("hardware", {"can_driver", "exo_controller", "master_leg", "exo_slave"}),
])
def test_launch_starts_the_suite(monkeypatch, name, executables):
    description = load(monkeypatch, name)
    nodes = nodes_of(description)
    assert set(nodes) == executables
    assert {"patient", "exoskeleton"} <= set(args_of(description))
    for exe, kwargs in nodes.items():
        assert kwargs["package"] == "exo_ros"
        assert f'"{exe}"' in SETUP_EXECUTABLES  # a console script of that name exists
        files = kwargs["parameters"][:2]
        assert files == [("arg", "patient"), ("arg", "exoskeleton")]


def test_sim_launch_uses_socketcan_vcan0(monkeypatch):
    description = load(monkeypatch, "sim")
    assert args_of(description)["channel"]["default_value"] == "vcan0"
    for exe in ("sim_plant", "can_driver"):
        overrides = nodes_of(description)[exe]["parameters"][-1]
        assert overrides == {"bus.interface": "socketcan", "bus.channel": ("arg", "channel")}
    # A simulated plant has no zero to lose: no homing check, no pose file beside the device.
    assert {"homing.check": False} in nodes_of(description)["can_driver"]["parameters"]


def test_hardware_master_reads_its_own_frame_passively(monkeypatch):
    master = nodes_of(load(monkeypatch, "hardware"))["master_leg"]
    assert master["parameters"][-1]["source"] == "can"


def test_hardware_turns_the_estop_deadman_on(monkeypatch):
    from exo_ros.nodes.params import heartbeat_param

    nodes = nodes_of(load(monkeypatch, "hardware"))
    for exe in ("can_driver", "exo_controller", "exo_slave"):
        timeout = nodes[exe]["parameters"][-1]["estop.heartbeat_timeout"]
        assert timeout > 0.0 and heartbeat_param().reason(timeout) == ""


def test_hardware_turns_real_time_hygiene_on_for_every_node(monkeypatch):
    """Every hardware node asks for SCHED_FIFO, locked memory and the frozen GC, with values
    its declared parameters accept; the simulation launch leaves them off (the defaults)."""
    from exo_ros.nodes.run import realtime_params

    specs = {spec.name: spec for spec in realtime_params()}
    nodes = nodes_of(load(monkeypatch, "hardware"))
    for exe, kwargs in nodes.items():
        overrides = kwargs["parameters"][-1]
        assert overrides["realtime.priority"] > 0, exe
        assert overrides["realtime.lock_memory"] is True, exe
        assert overrides["realtime.gc"] == "freeze", exe
        for name, value in overrides.items():
            if name.startswith("realtime."):
                assert specs[name].reason(value) == "", (exe, name)
    for driving in ("can_driver", "exo_slave"):
        assert nodes[driving]["parameters"][-1]["realtime.priority"] > max(
            nodes[exe]["parameters"][-1]["realtime.priority"]
            for exe in ("exo_controller", "master_leg"))
    for kwargs in nodes_of(load(monkeypatch, "sim")).values():
        assert not any(name.startswith("realtime.") for params in kwargs["parameters"]
                       if isinstance(params, dict) for name in params)


def test_hardware_composed_option_swaps_the_two_nodes_for_exo_slave(monkeypatch):
    """`composed:=true` (the default: the arrangement that holds its rate, at 1 kHz) starts
    exo_slave instead of can_driver + exo_controller; exo_slave gets the driver's device
    file, the controller's start mode and the launch's rate, and master_leg runs either way."""
    description = load(monkeypatch, "hardware")
    args = args_of(description)
    assert args["composed"]["default_value"] == "true"
    assert float(args["rate_hz"]["default_value"]) == 1000.0
    nodes = nodes_of(description)

    def condition(exe):
        c = nodes[exe].get("condition")
        return None if c is None else (type(c).__name__, c.args[0])

    assert condition("exo_slave") == ("IfCondition", ("arg", "composed"))
    assert condition("can_driver") == condition("exo_controller") == (
        "UnlessCondition", ("arg", "composed"))
    assert condition("master_leg") is None
    overrides = nodes["exo_slave"]["parameters"][-1]
    assert overrides["rate_hz"] == ("arg", "rate_hz")
    assert not any("rate_hz" in p for exe in ("can_driver", "exo_controller")
                   for p in nodes[exe]["parameters"] if isinstance(p, dict))
    assert overrides["exoskeleton_file"] == ("arg", "exoskeleton")
    assert overrides["mode"] == ("arg", "mode")


@pytest.mark.parametrize("name", ["sim", "hardware"])
def test_view_and_rviz_are_off_by_default_and_start_the_viewers(monkeypatch, name):
    """`view:=true` starts exo_view with the session's files; `rviz:=true` RViz with two
    robot_state_publishers on the patient's generated URDF (the leg on /slave/joint_states,
    the ghost under master/ on /master/joint_states), the ghost's root and RViz's config."""
    description = load(monkeypatch, name)
    args = args_of(description)
    assert args["view"]["default_value"] == args["rviz"]["default_value"] == "false"
    nodes = [a.kwargs for a in description if type(a).__name__ == "Node"]
    viewers = [n for n in nodes if n["executable"] in VIEWERS]
    assert {n["executable"] for n in viewers} == set(VIEWERS)
    for node in viewers:
        want = ("arg", "view") if node["executable"] == "exo_view" else ("arg", "rviz")
        assert type(node["condition"]).__name__ == "IfCondition"
        assert node["condition"].args[0] == want, node
    view = next(n for n in viewers if n["executable"] == "exo_view")
    assert view["package"] == "exo_ros" and '"exo_view"' in SETUP_EXECUTABLES
    assert view["parameters"] == [("arg", "patient"), ("arg", "exoskeleton")]
    publishers = [n for n in viewers if n["executable"] == "robot_state_publisher"]
    remaps = sorted(dict(n["remappings"])["joint_states"] for n in publishers)
    assert remaps == ["/master/joint_states", "/slave/joint_states"]
    for node in publishers:
        urdf = node["parameters"][0]["robot_description"]
        assert urdf.args[0] == ("command", ("exo_model urdf --patient ", ("arg", "patient")))
    ghost = next(n for n in publishers if n["name"] == "master_state_publisher")
    assert ghost["parameters"][0]["frame_prefix"] == "master/"
    rviz = next(n for n in viewers if n["executable"] == "rviz2")
    assert rviz["arguments"][0] == "-d"
    assert rviz["arguments"][1] == ("join", (("share", "exo_ros"), "config", "rviz",
                                             "exo.rviz"))


def test_rviz_config_shows_the_leg_and_its_ghost():
    """config/rviz/exo.rviz: fixed frame the URDF's root, the two descriptions the
    robot_state_publishers of `rviz:=true` publish (latched), the ghost translucent."""
    import yaml
    from paths import PATIENTS

    from exo_ros.patient import load_patient_file
    from exo_ros.urdf import leg_urdf
    from exo_ros.view.kinematics import LegKinematics

    doc = yaml.safe_load((ROOT / "config" / "rviz" / "exo.rviz").read_text())
    manager = doc["Visualization Manager"]
    legs = LegKinematics.from_urdf(leg_urdf(load_patient_file(
        PATIENTS / "subject2_65kg_170cm.yaml")))
    assert manager["Global Options"]["Fixed Frame"] == legs.static()[0].parent == "base_link"
    models = {d["Description Topic"]["Value"]: d for d in manager["Displays"]
              if d["Class"] == "rviz_default_plugins/RobotModel"}
    assert set(models) == {"/robot_description", "/master/robot_description"}
    for model in models.values():
        assert model["Description Topic"]["Durability Policy"] == "Transient Local"
    assert models["/master/robot_description"]["TF Prefix"] == "master"
    assert models["/master/robot_description"]["Alpha"] < 1.0
