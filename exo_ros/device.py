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
from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.canbus.protocol import VALID_PROTOCOLS
from exo_ros.canbus.specs import VALID_MODELS, motor_spec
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
        for joint, m in self.motors.items():
            p = f"motors.{joint}."
            out.update({
                p + "can_id": m.can_id, p + "model": m.spec.model, p + "direction": m.direction,
                p + "zero_offset": m.zero_offset, p + "joint_gear": m.joint_gear,
                p + "torque_scale": m.torque_scale, p + "torque_limit": m.torque_limit,
                p + "temperature_offset_c": m.spec.temperature_offset_c,
            })
            if not m.temperature_reported:
                out[p + "temperature"] = "none"
            lo, hi = m.position_range
            if math.isfinite(lo):
                out[p + "position_min"] = lo
            if math.isfinite(hi):
                out[p + "position_max"] = hi
        return out


MOTOR_FIELDS = ("can_id", "model", "direction", "zero_offset", "joint_gear", "torque_scale",
                "torque_limit", "temperature_offset_c", "temperature", "position_min",
                "position_max")
#: `motors.<joint>.temperature`: "reported" (default: the replies must carry it) or "none"
#: (6-byte replies accepted knowingly, without over-temperature protection).
TEMPERATURE_CHOICES = ("reported", "none")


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
        spec = motor_spec(model, temperature_offset_c=float(offset_c))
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
        # The frame's mechanical range (optional): within one turn of the joint either way.
        lo, hi = (float(_number(source, p + key, params[p + key], -2 * math.pi, 2 * math.pi))
                  if p + key in params else default
                  for key, default in (("position_min", -math.inf), ("position_max", math.inf)))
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
    ids = [m.can_id for m in motors.values()]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{source}: motors: CAN ids must be distinct, got {ids}")
    return Device(BusConfig(interface, channel, bitrate), protocol, joints, motors, source)


def load_device_file(path: str | Path, calibration: str | Path | None = None) -> Device:
    """Read and validate a device file, then apply its calibration file when there is one.

    The calibration (the zeros written by `exo_can zero`) is ``calibration`` or, by default,
    ``<device>.calibration.yaml`` beside the device file; its ``zero_offset`` replaces the
    device file's (see exo_ros.calibration for the precedence). An explicit ``calibration``
    path that does not exist is an error; a missing default file is not.
    """
    from exo_ros.calibration import apply_calibration, calibration_path_for, read_calibration

    device = validate_device(read_parameters_file(path), str(path))
    cal = Path(calibration) if calibration is not None else calibration_path_for(path)
    if not cal.exists():
        if calibration is not None:
            raise ConfigError(f"{cal}: calibration file not found")
        return device
    return apply_calibration(device, read_calibration(cal), str(cal))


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
