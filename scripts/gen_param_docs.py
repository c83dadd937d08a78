#!/usr/bin/env python3
"""Write docs/parameters.md from the nodes' own parameter tables (the single source of truth).

    python scripts/gen_param_docs.py          # rewrite docs/parameters.md
    python scripts/gen_param_docs.py --check  # exit 1 if it is out of date (a test runs this)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from exo_ros.calibration import load_device_file  # noqa: E402
from exo_ros.device import config_path, device_schema  # noqa: E402
from exo_ros.nodes.can_driver import driver_params  # noqa: E402
from exo_ros.nodes.exo_controller import controller_params  # noqa: E402
from exo_ros.nodes.exo_slave_params import (  # noqa: E402
    DRIVER_PREFIX,
    PUBLISH_RATE,
    SHARED,
    slave_params,
)
from exo_ros.nodes.exo_view import view_params  # noqa: E402
from exo_ros.nodes.master_leg import parameter_specs as master_params  # noqa: E402
from exo_ros.nodes.run import realtime_params  # noqa: E402
from exo_ros.nodes.sim_plant import plant_params  # noqa: E402
from exo_ros.patient import patient_schema  # noqa: E402
from exo_ros.schema import Field  # noqa: E402

HEADER = """# Node parameters

Generated from the nodes' parameter tables by `scripts/gen_param_docs.py` (a test checks it is
current). Every parameter is declared with this description and range, so `ros2 param describe
<node> <name>` shows the same; a `ros2 param set` outside the range, of the wrong type, or of a
parameter fixed while the node runs is refused with the reason. Every node also reads the
patient file (`--params-file PATIENT.yaml` or `-p patient_file:=PATIENT.yaml`) and the device
file (`-p exoskeleton_file:=...`, default the shipped `config/exoskeleton.yaml`, with `bus.*`
overridable: `-p bus.interface:=virtual -p bus.channel:=vcan0`); see the README.
"""


def table(title: str, specs: list) -> str:
    lines = [f"## {title}", "", "| parameter | default | allowed | run-time | description |",
             "|---|---|---|---|---|"]
    for s in specs:
        allowed = ", ".join(s.choices) if s.choices else s.field.allowed()
        default = f"{s.default:g}" if isinstance(s.default, float) else repr(s.default)
        when = "settable" if s.dynamic else "fixed"
        lines.append(f"| `{s.name}` | {default} | {allowed} | {when} | {s.description} |")
    return "\n".join(lines) + "\n"


def field_table(title: str, intro: str, fields: list[Field]) -> str:
    """A file's fields (exo_ros.schema), as every node declares them (read-only)."""
    lines = [f"## {title}", "", intro, "", "| parameter | default | allowed | description |",
             "|---|---|---|---|"]
    for f in fields:
        default = ("required" if f.required else "—" if f.default is None else
                   f"{f.default:g}" if isinstance(f.default, float) else repr(f.default))
        allowed = ", ".join(f.choices) if f.choices else f.allowed()
        lines.append(f"| `{f.name}` | {default} | {allowed} | {f.description} |")
    return "\n".join(lines) + "\n"


def slave_table(joints: tuple[str, ...]) -> str:
    """exo_slave: where its union differs from the two nodes' tables, and its own."""
    specs = [s for s in slave_params(joints)
             if s.name in SHARED or s.name.startswith(DRIVER_PREFIX)
             or s.name == PUBLISH_RATE.name]
    return table("exo_slave (exo_controller + can_driver in one loop)", specs) + (
        "\nEvery other parameter of exo_controller and can_driver above, once, under the same "
        "name, except can_driver's `gains.<joint>.kp/kd` (the commands are torques: no "
        "motor-side impedance) and `command_timeout` (each command is set in the cycle that "
        "writes it, so it is never stale).\n")


def render() -> str:
    device = load_device_file(config_path("exoskeleton.yaml"))
    joints = device.joints
    parts = [HEADER,
             table("can_driver", driver_params(joints)),
             table("sim_plant", plant_params(joints, (1.5707963267948966, -1.5707963267948966))),
             table("exo_controller", controller_params()),
             slave_table(joints),
             table("master_leg", master_params(device)),
             table("exo_view (read-only Foxglove bridge)", view_params()),
             table("every node: real-time hygiene (run_node; exo_ros/realtime.py)",
                   realtime_params()),
             field_table("every node: the patient file (exo_ros/patient.py)",
                         "Declared read-only with the validated values. The torque bounds "
                         "are the device's motors' (here the shipped config/exoskeleton.yaml).",
                         patient_schema(device.torque_limits())),
             field_table("every node: the device file (exo_ros/device.py)",
                         "Declared read-only with the values in use (after the homing record). "
                         "The zero offset's and the torque limit's bounds are each motor's (here "
                         "the shipped config/exoskeleton.yaml's); — = the model's and "
                         "firmware's table.", device_schema(device))]
    return "\n".join(parts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    path = ROOT / "docs" / "parameters.md"
    text = render()
    if args.check:
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            print(f"{path} is out of date: run python scripts/gen_param_docs.py")
            return 1
        return 0
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
