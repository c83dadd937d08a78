"""The core runs without ROS: importing any of its modules loads no ROS 2 package.

One fresh interpreter imports every module of the core packages (found on disk, so a new
module is covered without editing this list) one after the other and reports, for each, the
ROS packages that its import brought in. The nodes (exo_ros.nodes), the bag recorder
node (exo_ros.recording.recorder) and the exo_sim launcher are the ROS side and exempt.
"""

from __future__ import annotations

import json
import subprocess
import sys

from paths import ROOT

#: Core packages and modules: each package is walked for all its submodules; `exo_ros` for
#: its top-level modules (device, patient, schema, calibration, realtime, ...).
CORE = ["exo_ros", "exo_ros.model", "exo_ros.control", "exo_ros.safety", "exo_ros.canbus",
        "exo_ros.sim", "exo_ros.master", "exo_ros.recording", "exo_ros.paper_report",
        "exo_ros.cli.exo_can", "exo_ros.cli.exo_model", "exo_ros.cli.exo_record",
        "exo_ros.cli.exo_report"]
#: The ROS side: these may import rclpy.
EXEMPT = {"exo_ros.recording.recorder"}
#: Top-level names of ROS 2 packages (the client library, its C bindings' helpers, messages).
ROS = ["rclpy", "rpyutils", "rosidl_runtime_py", "rosidl_parser", "rcl_interfaces",
       "builtin_interfaces", "sensor_msgs", "std_msgs", "diagnostic_msgs", "std_srvs",
       "lifecycle_msgs", "launch", "launch_ros"]

SCRIPT = """
import importlib, json, sys
names, ros = json.loads(sys.argv[1])
def loaded():
    return {m for m in sys.modules if m.split(".")[0] in ros}
found = {}
for name in names:
    before = loaded()
    importlib.import_module(name)
    if new := sorted(loaded() - before):
        found[name] = new
print(json.dumps(found))
"""


def core_modules() -> list[str]:
    """Every module of CORE, found on disk (nothing imported), EXEMPT left out."""
    names = []
    for name in CORE:
        path = ROOT.joinpath(*name.split("."))
        if path.is_dir():
            files = sorted(path.glob("*.py") if name == "exo_ros" else path.rglob("*.py"))
            names += [".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(
                ".__init__") for p in files]
        else:
            names.append(name)
    return [n for n in names if n not in EXEMPT]


def test_no_core_module_imports_ros() -> None:
    modules = core_modules()
    # The walk really covers the packages (not an empty list passing vacuously).
    for module in ("exo_ros.model.dynamics", "exo_ros.control.law", "exo_ros.safety.layer",
                   "exo_ros.canbus.driver", "exo_ros.sim.plant", "exo_ros.master.can_source",
                   "exo_ros.recording.bag", "exo_ros.device", "exo_ros.patient",
                   "exo_ros.calibration", "exo_ros.realtime", "exo_ros.schema"):
        assert module in modules
    proc = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps([modules, ROS])],
                          capture_output=True, text=True, cwd=ROOT, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = json.loads(proc.stdout.splitlines()[-1])
    assert found == {}, f"core modules that import ROS: {found}"


def test_the_check_names_the_module_that_imports_ros() -> None:
    """The same script on a node module: found, and attributed to it, not to what ran first."""
    names = ["exo_ros.model", "exo_ros.nodes.qos"]
    proc = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps([names, ROS])],
                          capture_output=True, text=True, cwd=ROOT, timeout=300, check=True)
    found = json.loads(proc.stdout.splitlines()[-1])
    assert list(found) == ["exo_ros.nodes.qos"] and "rclpy" in found["exo_ros.nodes.qos"]
