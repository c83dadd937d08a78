"""can_driver's declarations (`exo_ros.nodes.can_driver`): its parameter table (exo_slave
declares a union with exo_controller's; the descriptions are `docs/parameters.md`), the optional
patient file, and the supervisor's configuration from the declared values.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rclpy.node import Node

from exo_ros.canbus.driver import DEFAULT_STOP_DAMPING, MIN_RAMP_TIME, TEMPERATURE_LOST_DERATE_MAX
from exo_ros.canbus.homing import pose_path_for
from exo_ros.canbus.supervisor import SupervisorConfig, zero_record_target
from exo_ros.device import Device
from exo_ros.nodes.params import ParamSpec, estop_params
from exo_ros.nodes.patient_device import declare_patient, frame_ranges
from exo_ros.patient import Patient
from exo_ros.schema import ConfigError


def driver_params(joints: tuple[str, ...]) -> list[ParamSpec]:
    """The driver's parameter table (documentation is the description)."""
    specs = [
        ParamSpec("autostart", True, "configure and activate on start-up", read_only=True),
        ParamSpec("homing.check", True, "with exoskeleton_file: record the pose at every clean "
                  "stop and refuse a configure or activate that reads a whole number of motor "
                  "revolutions away from it (lost zero); false for a simulated plant, whose "
                  "start pose is not the last session's", read_only=True),
        ParamSpec("autostart_retry_s", 1.0, "with autostart: retry a failed configure every this "
                  "many s (motors not powered yet); 0 = give up", (0.0, 60.0), read_only=True),
        ParamSpec("estop.startup_wait_s", 2.0, "with autostart: s to wait for the /estop state "
                  "before starting (pressed, or silent with the deadman on: no start); ends "
                  "with the first message; DDS discovery takes 1-2 s on a loaded host",
                  (0.0, 30.0), read_only=True),
        ParamSpec("rate_hz", 500.0, "bus cycle rate: one command and one reply per motor",
                  (10.0, 1900.0), read_only=True),
        ParamSpec("command_timeout", 0.05, "s without a fresh command → zero torque (WARN)",
                  (0.005, 1.0), read_only=True),
        ParamSpec("reply_timeout", 0.02, "s without a motor reply → ERROR, all motors off",
                  (0.002, 1.0), read_only=True),
        ParamSpec("startup_timeout", 0.5, "s to wait for each motor at configure/activate",
                  (0.05, 2.0), read_only=True),
        ParamSpec("cia402.heartbeat_timeout", 0.15, "protocol cia402: s without a drive's "
                  "heartbeat (produced every 50 ms) → ERROR, all drives off",
                  (0.06, 2.0), read_only=True),
        ParamSpec("cia402.host_timeout", 0.15, "protocol cia402: the drives' own timeout of "
                  "the host's heartbeat (0x1016; sent every 50 ms): on it they fault (0x6007)",
                  (0.06, 2.0), read_only=True),
        ParamSpec("ramp_time", 0.5, "s to ramp torque in after every activation and every "
                  "command gap; 0 is refused (it would step the torque on)",
                  (MIN_RAMP_TIME, 5.0), read_only=True),
        ParamSpec("temperature_soft_c", 60.0, "°C where torque derating starts",
                  (20.0, 120.0), read_only=True),
        ParamSpec("temperature_hard_c", 80.0, "°C where the driver faults",
                  (25.0, 130.0), read_only=True),
        ParamSpec("temperature_lost_derate", 0.5, "torque fraction left to a motor that "
                  "reported its temperature and then replies without it (6-byte replies: no "
                  "temperature, no error code): WARN, latched until re-activation; 0 = zero "
                  "torque", (0.0, TEMPERATURE_LOST_DERATE_MAX), read_only=True),
        ParamSpec("diagnostics_rate_hz", 2.0, "rate of /diagnostics", (0.1, 50.0),
                  read_only=True),
        ParamSpec("temperature_startup_min_c", 5.0, "°C: a motor colder than this at configure "
                  "is refused (room-temperature plausibility: a firmware offset?)",
                  (-20.0, 30.0), read_only=True),
        ParamSpec("temperature_startup_max_c", 50.0, "°C: a motor warmer than this at configure "
                  "is refused (a +40 °C firmware offset, or a motor still hot)",
                  (25.0, 80.0), read_only=True),
        ParamSpec("stop_time", 3.0, "s: longest e-stop controlled stop (motor-side damping) "
                  "before zero torque and exit motor mode", (0.1, 5.0), read_only=True),
        ParamSpec("stop_support_time", 2.0, "s: during the e-stop's stop, the patient model's "
                  "gravity support fades from full to zero over this long (the motors' kd field "
                  "alone lets a knee fall too fast); 0 = pure damping; below stop_time",
                  (0.0, 4.9), read_only=True),
        *estop_params(),
    ]
    for joint in joints:
        specs += [
            ParamSpec(f"gains.{joint}.kp", 0.0, f"{joint} motor-side stiffness, N·m/rad, used "
                      "only with a commanded position", (0.0, 200.0), read_only=True),
            ParamSpec(f"gains.{joint}.kd", 0.0, f"{joint} motor-side damping, N·m·s/rad, used "
                      "only with a commanded position/velocity", (0.0, 5.0), read_only=True),
            ParamSpec(f"stop_damping.{joint}", DEFAULT_STOP_DAMPING.get(joint, 1.0),
                      f"{joint} motor-side damping during the e-stop's controlled stop, "
                      "N·m·s/rad (clipped to what the motor's kd field can carry)",
                      (0.0, 20.0), read_only=True),
        ]
    return specs


def optional_patient(node: Node, device: Device) -> Patient | None:
    """The patient file, optional for the driver: without one the device's torque limits
    apply (and the e-stop's controlled stop has no gravity support).
    """
    try:
        return declare_patient(node, device.torque_limits(), frame_ranges(device))
    except ConfigError as exc:
        if "no patient given" not in str(exc):
            raise
        node.get_logger().warning("no patient file: torques limited by the device only")
        return None


def supervisor_config(node: Node, device: Device, values: Mapping[str, Any]
                      ) -> SupervisorConfig:
    """The driver's values (by `driver_params` name) with the last clean stop's pose file (the
    homing check, beside a known device file) and where ~/zero records.
    """
    device_file = node.get_parameter("exoskeleton_file").value
    pose = pose_path_for(device_file) if device_file and values["homing.check"] else None
    zero = zero_record_target(node.get_parameter("calibration_file").value, device_file)
    return SupervisorConfig(device.joints, dict(values), pose, zero)
