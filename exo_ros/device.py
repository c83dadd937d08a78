"""The exoskeleton device file: bus settings and the joint ↔ motor mapping, validated once.

Like patient files, device files are ROS 2 parameter YAMLs (``/**: ros__parameters:``) so the
nodes load them with ``--params-file``; `validate_device` turns the flat parameters into
`JointMotorMap`s and fails with one line naming the source and the key.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.joint_map import JointMotorMap, position_field_problem
from exo_ros.canbus.protocol import VALID_PROTOCOLS
from exo_ros.canbus.specs import FIRMWARE_SPECS, FIRMWARES, V3_SPEED_UNITS, VALID_MODELS, motor_spec
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.patient import ConfigError, read_parameters_file


@dataclass(frozen=True, slots=True)
class BusConfig:
    """python-can bus settings (`can.Bus(interface=..., channel=..., bitrate=...)`)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000


@dataclass(frozen=True, slots=True)
class Device:
    """A validated device: bus, protocol name and one motor per joint (ordered as `joints`)."""

    bus: BusConfig
    protocol: str
    joints: tuple[str, ...]
    motors: dict[str, JointMotorMap]
    source: str = "<parameters>"
    #: The calibration file whose zero offsets were applied (exo_ros.calibration), if any.
    calibration: str | None = None
    #: The device file says its zeros were homed (`calibration: required`): a missing
    #: calibration file is then an error, never a silent fall-back to the file's zero_offset.
    calibration_required: bool = False

    def torque_limits(self) -> dict[str, float]:
        """Joint torque the device can deliver per joint (N·m): for patient validation."""
        return {j: m.torque_limit for j, m in self.motors.items()}

    def to_parameters(self) -> dict[str, Any]:
        """Flat ROS parameter names → values (inverse of `validate_device`)."""
        out: dict[str, Any] = {
            "bus.interface": self.bus.interface,
            "bus.channel": self.bus.channel,
            "bus.bitrate": self.bus.bitrate,
            "protocol": self.protocol,
            "joints": list(self.joints),
        }
        if self.calibration_required:
            out["calibration"] = "required"
        for joint, m in self.motors.items():
            p = f"motors.{joint}."
            out.update({
                p + "can_id": m.can_id, p + "model": m.spec.model,
                p + "firmware": m.spec.firmware, p + "direction": m.direction,
                p + "zero_offset": m.zero_offset, p + "joint_gear": m.joint_gear,
                p + "torque_scale": m.torque_scale, p + "torque_limit": m.torque_limit,
                p + "temperature_offset_c": m.spec.temperature_offset_c,
            })
            if not m.temperature_reported:
                out[p + "temperature"] = "none"
            out.update(_explicit_ranges(m.spec, p))
            lo, hi = m.position_range
            if math.isfinite(lo):
                out[p + "position_min"] = lo
            if math.isfinite(hi):
                out[p + "position_max"] = hi
        return out


MOTOR_FIELDS = ("can_id", "model", "firmware", "direction", "zero_offset", "joint_gear",
                "torque_scale", "torque_limit", "temperature_offset_c", "temperature",
                "position_min", "position_max", "p_max", "v_max", "t_max", "v3_speed_unit")
#: `calibration` (top level): "optional" (default: the record beside the device file is applied
#: when it exists) or "required" (the zeros were homed with `exo_can zero`: no record = error).
CALIBRATION_CHOICES = ("optional", "required")
#: `motors.<joint>.temperature`: "reported" (default: the replies must carry it) or "none"
#: (6-byte replies accepted knowingly, without over-temperature protection).
TEMPERATURE_CHOICES = ("reported", "none")
#: Per-motor range overrides (symmetric: the field spans ±value) -> MotorSpec (min, max) fields.
RANGE_KEYS = {"p_max": ("p_min", "p_max"), "v_max": ("v_min", "v_max"),
              "t_max": ("t_min", "t_max")}


def _explicit_ranges(spec: Any, prefix: str) -> dict[str, Any]:
    """The range and speed-unit keys that differ from the registry (for `to_parameters`), so
    that a firmware changed on top of a device file is not pinned to the old firmware's ranges.
    """
    base = FIRMWARE_SPECS.get((spec.model, spec.firmware))
    out: dict[str, Any] = {}
    for key, (lo, hi) in RANGE_KEYS.items():
        if base is None or getattr(base, hi) != getattr(spec, hi) or (
                getattr(base, lo) != getattr(spec, lo)):
            out[prefix + key] = getattr(spec, hi)
    if spec.v3_speed_unit != "deg_s10":
        out[prefix + "v3_speed_unit"] = spec.v3_speed_unit
    return out


def _number(source: str, key: str, value: Any, lo: float, hi: float, integer: bool = False
            ) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: {key}: expected a number, got {value!r}")
    if integer and int(value) != value:
        raise ConfigError(f"{source}: {key}: expected an integer, got {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise ConfigError(f"{source}: {key}: {value!r} outside the allowed range [{lo:g}, {hi:g}]")
    return value


def validate_device(params: Mapping[str, Any], source: str = "<parameters>") -> Device:
    """Validate flat device parameters; raise ConfigError naming source, key and range."""
    def get(key: str, default: Any = None) -> Any:
        if key in params:
            return params[key]
        if default is None:
            raise ConfigError(f"{source}: {key}: missing")
        return default

    interface = get("bus.interface", "socketcan")
    channel = get("bus.channel", "can0")
    for key, value in (("bus.interface", interface), ("bus.channel", channel)):
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{source}: {key}: expected a non-empty string, got {value!r}")
    bitrate = int(_number(source, "bus.bitrate", get("bus.bitrate", 1_000_000), 10_000,
                          8_000_000, integer=True))
    protocol = get("protocol", "ak_mit")
    if protocol not in VALID_PROTOCOLS:
        raise ConfigError(f"{source}: protocol: {protocol!r} is not one of "
                          f"{', '.join(sorted(VALID_PROTOCOLS))}")
    joints = tuple(get("joints", list(JOINT_NAMES)))
    if sorted(joints) != sorted(JOINT_NAMES):
        raise ConfigError(f"{source}: joints: expected {list(JOINT_NAMES)}, got {list(joints)}")
    motors: dict[str, JointMotorMap] = {}
    for joint in joints:
        p = f"motors.{joint}."
        for key in params:
            if key.startswith(p) and key[len(p):] not in MOTOR_FIELDS:
                raise ConfigError(f"{source}: {key}: unknown key (check the spelling)")
        model = get(p + "model")
        if not isinstance(model, str) or model.upper() not in {m.upper() for m in VALID_MODELS}:
            raise ConfigError(f"{source}: {p}model: {model!r} is not one of "
                              f"{', '.join(sorted(VALID_MODELS))}")
        offset_c = _number(source, p + "temperature_offset_c", get(p + "temperature_offset_c", 0.0),
                           -100.0, 100.0)
        firmware = get(p + "firmware", "legacy")
        if firmware not in FIRMWARES:
            raise ConfigError(f"{source}: {p}firmware: {firmware!r} is not one of "
                              f"{', '.join(FIRMWARES)}")
        overrides: dict[str, Any] = {"temperature_offset_c": float(offset_c)}
        for key, (lo_name, hi_name) in RANGE_KEYS.items():
            if p + key in params:
                value = float(_number(source, p + key, params[p + key], 0.01, 1e4))
                overrides.update({lo_name: -value, hi_name: value})
        if p + "v3_speed_unit" in params:
            unit = params[p + "v3_speed_unit"]
            if unit not in V3_SPEED_UNITS:
                raise ConfigError(f"{source}: {p}v3_speed_unit: {unit!r} is not one of "
                                  f"{', '.join(V3_SPEED_UNITS)}")
            overrides["v3_speed_unit"] = unit
        try:
            spec = motor_spec(model, firmware, **overrides)
        except CanbusError as exc:
            raise ConfigError(f"{source}: {p}firmware: {exc} ({p}p_max, v_max, t_max)") from None
        can_id = int(_number(source, p + "can_id", get(p + "can_id"), 1, 0x7F, integer=True))
        direction = get(p + "direction", 1)
        if direction not in (1, -1) or isinstance(direction, bool):
            raise ConfigError(f"{source}: {p}direction: must be 1 or -1, got {direction!r}")
        gear = float(_number(source, p + "joint_gear", get(p + "joint_gear", 1.0), 0.01, 100.0))
        scale = float(_number(source, p + "torque_scale", get(p + "torque_scale", 1.0), 0.1, 10.0))
        ceiling = spec.torque_abs_max * gear * scale
        limit = float(_number(source, p + "torque_limit", get(p + "torque_limit"), 0.0, ceiling))
        if limit <= 0.0:
            raise ConfigError(f"{source}: {p}torque_limit: must be positive")
        zero = float(_number(source, p + "zero_offset", get(p + "zero_offset", 0.0),
                             spec.p_min, spec.p_max))
        # The frame's mechanical range (required: no silent ±inf): within one turn either way.
        for key in ("position_min", "position_max"):
            if p + key not in params:
                raise ConfigError(
                    f"{source}: {p}{key}: missing: give the frame's mechanical range at the "
                    "joint in rad (e.g. position_min: -0.1745, position_max: 2.7925); a reading "
                    "outside it at start-up is refused, and the driver cuts torque past it")
        lo, hi = (float(_number(source, p + key, params[p + key], -2 * math.pi, 2 * math.pi))
                  for key in ("position_min", "position_max"))
        if not lo < hi:
            raise ConfigError(f"{source}: {p}position_min: {lo:g} must be below "
                              f"position_max {hi:g}")
        temperature = get(p + "temperature", "reported")
        if temperature not in TEMPERATURE_CHOICES:
            raise ConfigError(f"{source}: {p}temperature: {temperature!r} is not one of "
                              f"{', '.join(TEMPERATURE_CHOICES)}")
        try:
            motors[joint] = JointMotorMap(joint=joint, can_id=can_id, spec=spec,
                                          torque_limit=limit, direction=int(direction),
                                          zero_offset=zero, joint_gear=gear, torque_scale=scale,
                                          position_range=(lo, hi),
                                          temperature_reported=temperature == "reported")
        except (ValueError, TypeError, CanbusError) as exc:
            raise ConfigError(f"{source}: motors.{joint}: {exc}") from None
        problem = position_field_problem(motors[joint])
        if problem:
            raise ConfigError(f"{source}: {p}zero_offset: {problem}")
    ids = [m.can_id for m in motors.values()]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{source}: motors: CAN ids must be distinct, got {ids}")
    calibration = get("calibration", "optional")
    if calibration not in CALIBRATION_CHOICES:
        raise ConfigError(f"{source}: calibration: {calibration!r} is not one of "
                          f"{', '.join(CALIBRATION_CHOICES)}")
    return Device(BusConfig(interface, channel, bitrate), protocol, joints, motors, source,
                  calibration_required=calibration == "required")


def read_device_file(path: str | Path) -> Device:
    """Read and validate a device file as it is written, its own ``zero_offset``s included.

    What the nodes and tools run on is the device with its homing record applied:
    `exo_ros.calibration.load_device_file` (the one place the record is looked up).
    """
    return validate_device(read_parameters_file(path), str(path))


def session_firmware(device: Device, firmware: str) -> tuple[dict[str, Any], list[str]]:
    """Parameter overrides that make every motor of ``device`` speak ``firmware`` (exo_sim's
    ``--firmware``), and one note per motor whose ranges had to be substituted.

    A motor keeps its model's ranges for that firmware when they are documented and can express
    its torque_limit, and any explicit range of the device file. Otherwise (AK70-10 has no
    reported V3 range; an AK60-6 on V3 tops out at 12 N·m, below a 15 N·m limit) the session
    uses the smallest documented range of that firmware that covers the torque_limit, and the
    note says so: a simulation may substitute, hardware must not (set the ranges from the
    motor's manual). Raises ConfigError when no documented range covers the limit.
    """
    if firmware not in FIRMWARES:
        raise ConfigError(f"firmware {firmware!r} is not one of {', '.join(FIRMWARES)}")
    params = device.to_parameters()
    overrides: dict[str, Any] = {}
    notes: list[str] = []
    for joint, m in device.motors.items():
        p = f"motors.{joint}."
        overrides[p + "firmware"] = firmware
        if any(p + key in params for key in RANGE_KEYS):
            continue  # explicit ranges in the device file win
        needed = m.torque_limit / (m.joint_gear * m.torque_scale)
        own = FIRMWARE_SPECS.get((m.spec.model, firmware))
        if own is not None and own.torque_abs_max >= needed:
            continue
        fits = sorted((s for (_, fw), s in FIRMWARE_SPECS.items()
                       if fw == firmware and s.torque_abs_max >= needed),
                      key=lambda s: s.torque_abs_max)
        if not fits:
            raise ConfigError(f"{device.source}: {p}torque_limit {m.torque_limit:g} N·m: no "
                              f"documented {firmware} range can express it")
        sub = fits[0]
        overrides.update({p + "p_max": sub.p_max, p + "v_max": sub.v_max, p + "t_max": sub.t_max})
        if own is None:
            why = f"has no reported {firmware} range"
            fix = f"set {p}p_max, v_max and t_max from the motor's manual"
        else:
            why = (f"on {firmware} spans only ±{own.t_max:g} N·m, below its torque_limit "
                   f"{m.torque_limit:g} N·m")
            fix = (f"lower {p}torque_limit (and the patient's max_effort) to "
                   f"{own.torque_abs_max * m.joint_gear * m.torque_scale:g} N·m or use a "
                   "motor with a larger range")
        notes.append(f"{joint}: {m.spec.model} {why}; this simulated session uses the "
                     f"{sub.model} {firmware} ranges (P ±{sub.p_max:g} rad, V ±{sub.v_max:g} "
                     f"rad/s, T ±{sub.t_max:g} N·m). On hardware {fix}.")
    return overrides, notes




def config_path(name: str) -> Path:
    """A shipped config file: the ament share dir, the pip prefix, or this checkout.

    Raises ConfigError listing where it looked.
    """
    candidates = [Path(p) / "share" / "exo_ros" / "config" / name
                  for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    candidates.append(Path(sys.prefix) / "share" / "exo_ros" / "config" / name)
    candidates.append(Path(__file__).resolve().parent.parent / "config" / name)
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(f"config file {name} not found (looked in "
                      f"{', '.join(str(c.parent) for c in candidates)})")
