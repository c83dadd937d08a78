"""The patient and the device of a node: read from their files or parameters through the
core's validators, then declared read-only with the schema's types, ranges and descriptions.
"""

from __future__ import annotations

from collections.abc import Mapping

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from exo_ros.calibration import calibrate
from exo_ros.device import Device, config_path, device_schema, read_device_file, validate_device
from exo_ros.nodes.params import declare_fields, given_parameters
from exo_ros.patient import (
    KNOWN_SECTIONS,
    Patient,
    load_patient_file,
    patient_schema,
    validate_patient,
)
from exo_ros.schema import ConfigError


def frame_ranges(device: Device) -> dict[str, tuple[float, float]]:
    """The device frame's mechanical range per joint (rad), for patient validation."""
    return {joint: motor.position_range for joint, motor in device.motors.items()}


def declare_patient(node: Node, motor_torque_limits: Mapping[str, float] | None,
                    position_ranges: Mapping[str, tuple[float, float]] | None = None
                    ) -> Patient:
    """The patient from `patient_file:=PATH` or from the `patient.*` etc. parameters, checked
    against the device (torque limits; the frame's mechanical range, `frame_ranges`).

    Every patient parameter is then declared read-only with its type, range and description
    from the one schema the file validation uses (`exo_ros.patient.patient_schema`), holding
    the validated value, so `ros2 param describe` / `ros2 param get` show the patient in use.
    The patient cannot change while the node runs (restart to change).
    """
    path = node.declare_parameter(
        "patient_file", "", ParameterDescriptor(
            description="patient YAML (alternative to --params-file)", read_only=True)).value
    if path:
        patient = load_patient_file(path, motor_torque_limits, position_ranges)
    else:
        params = given_parameters(node, KNOWN_SECTIONS)
        if not params:
            raise ConfigError("no patient given: pass --params-file PATIENT.yaml or "
                              "-p patient_file:=PATIENT.yaml")
        patient = validate_patient(params, "patient parameters", motor_torque_limits,
                                   position_ranges)
    declare_fields(node, patient_schema(motor_torque_limits), patient.to_parameters())
    return patient


#: The device's parameter names (a trailing "." for a tree), as `given_parameters` takes them.
DEVICE_PARAMETERS = ("bus.", "motors.", "protocol", "joints", "calibration")


def declare_device(node: Node) -> Device:
    """The device from `exoskeleton_file:=PATH`, `bus.*`/`motors.*` parameters, or the default.

    Given parameters override the file's (so `-p bus.interface:=virtual` always works). Every
    device parameter is then declared read-only with its type, range and description from the
    one schema the file validation uses (`exo_ros.device.device_schema`), holding the value in
    use (after the homing record), so `ros2 param describe` shows a range for each.
    """
    path = node.declare_parameter(
        "exoskeleton_file", "", ParameterDescriptor(
            description="device YAML; default: the shipped config/exoskeleton.yaml",
            read_only=True)).value
    # The file as written: its homing record is applied once, over the merged parameters.
    device_file = path
    base = (read_device_file(path) if path else None)
    params = given_parameters(node, DEVICE_PARAMETERS)
    if base is None and not any(k.startswith("motors.") for k in params):
        device_file = str(config_path("exoskeleton.yaml"))
        base = read_device_file(device_file)
    merged = dict(base.to_parameters()) if base is not None else {}
    merged.update(params)
    given = any(not k.startswith("bus.") for k in params)
    source = path or ("device parameters" if given else str(config_path("exoskeleton.yaml")))
    device = _calibrated(node, validate_device(merged, source), device_file)
    values = {f.name: f.default for f in device_schema(device) if not f.required}
    values.update(device.to_parameters())
    declare_fields(node, device_schema(device), values)
    return device


def _calibrated(node: Node, device: Device, device_file: str) -> Device:
    """The device with its homing record (`exo_can zero`) applied by the core's one lookup,
    `exo_ros.calibration.calibrate`: `calibration_file:=PATH`, else the record beside the
    device file. Its zero offsets win over the device parameters, which a launch file passes
    from the same device file (precedence: exo_ros/calibration.py).
    """
    explicit = node.declare_parameter(
        "calibration_file", "", ParameterDescriptor(
            description="homing record written by exo_can zero; default: "
                        "<exoskeleton_file>.calibration.yaml beside it, when present (required "
                        "when the device file says calibration: required)",
            read_only=True)).value
    return calibrate(device, device_file, explicit)
