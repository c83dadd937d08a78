"""Per-model, per-firmware MIT-mode ranges of CubeMars/T-motor AK actuators.

The ranges are the scaling of the CAN fields, not physical limits, and they differ between firmware
versions (e.g. AK80-9 V2 uses V = ±25.64 rad/s, V3 ±65), so they are looked up per (model,
firmware) in :data:`FIRMWARE_SPECS` and can be overridden per motor via :func:`motor_spec`.
Two firmware profiles exist (reference: can-mit-mode.md, "Firmware generations"):

* ``legacy``: V1.x/V2.x MIT firmware, standard ids, ranges of the AK manual V1.0.8 §5.3;
* ``v3``: the combined servo/MIT firmware motors ship with today, extended ids, its own ranges
  (only where a V3 range has been reported; any other pair is an error, never a silent default).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from exo_ros.canbus.errors import UnknownModelError

__all__ = [
    "FIRMWARES",
    "FIRMWARE_SPECS",
    "MOTOR_SPECS",
    "V3_SPEED_UNITS",
    "VALID_MODELS",
    "MotorSpec",
    "motor_spec",
]

#: Firmware profiles a motor can speak (see the module docstring).
FIRMWARES: tuple[str, ...] = ("legacy", "v3")
#: What one LSB of the V3 reply's speed field is: 10 electrical RPM (divide by pole pairs and
#: gear ratio for the output) or 10 deg/s at the output. Disputed between public drivers.
V3_SPEED_UNITS: tuple[str, ...] = ("deg_s10", "erpm10")

_RANGES = (("p_min", "p_max"), ("v_min", "v_max"), ("t_min", "t_max"),
           ("kp_min", "kp_max"), ("kd_min", "kd_max"))


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class MotorSpec:
    """Field ranges of one AK motor in MIT mode (output side of the motor's own gearbox).

    Units: position rad, velocity rad/s, torque N·m, kp N·m/rad, kd N·m·s/rad. The reported
    temperature in °C is ``raw_byte - temperature_offset_c`` (some firmware adds +40).

    Example:
        >>> MotorSpec(model="X", p_min=-12.5, p_max=12.5, v_min=-50, v_max=50,
        ...           t_min=-18, t_max=18, gear_ratio=9).t_lsb
        0.008791208791208791
    """

    model: str
    p_min: float
    p_max: float
    v_min: float
    v_max: float
    t_min: float
    t_max: float
    gear_ratio: float
    kp_min: float = 0.0
    kp_max: float = 500.0
    kd_min: float = 0.0
    kd_max: float = 5.0
    temperature_offset_c: float = 0.0
    #: Firmware profile: selects the framing (``legacy`` or ``v3``), see :data:`FIRMWARES`.
    firmware: str = "legacy"
    #: Rotor pole pairs (nominal datasheet value): V3 speed in electrical RPM -> output speed.
    pole_pairs: int = 21
    #: Output-side torque constant, N·m per phase ampere (nominal: datasheet 1/Kv × gear ratio,
    #: not a calibration; real units differ by up to ~30 %). V3 replies report current, not torque.
    kt_nm_per_a: float = 1.0
    #: Unit of the V3 reply's speed field (see :data:`V3_SPEED_UNITS`); bring-up must confirm it
    #: against the derivative of the reported position.
    v3_speed_unit: str = "deg_s10"

    def __post_init__(self) -> None:
        """Reject ranges that would make the codec divide by zero or encode garbage."""
        if not isinstance(self.model, str) or not self.model.strip():
            raise ValueError(f"MotorSpec.model must be a non-empty string, got {self.model!r}")
        if self.firmware not in FIRMWARES:
            raise ValueError(f"MotorSpec({self.model}).firmware must be one of "
                             f"{', '.join(FIRMWARES)}, got {self.firmware!r}")
        if self.v3_speed_unit not in V3_SPEED_UNITS:
            raise ValueError(f"MotorSpec({self.model}).v3_speed_unit must be one of "
                             f"{', '.join(V3_SPEED_UNITS)}, got {self.v3_speed_unit!r}")
        if isinstance(self.pole_pairs, bool) or not isinstance(self.pole_pairs, int) or (
                self.pole_pairs < 1):
            raise ValueError(f"MotorSpec({self.model}).pole_pairs must be an int >= 1, "
                             f"got {self.pole_pairs!r}")
        for name in (*(n for pair in _RANGES for n in pair), "gear_ratio", "temperature_offset_c",
                     "kt_nm_per_a"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"MotorSpec({self.model}).{name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"MotorSpec({self.model}).{name} must be finite, got {value!r}")
        for lo, hi in _RANGES:
            if not getattr(self, lo) < getattr(self, hi):
                raise ValueError(
                    f"MotorSpec({self.model}): {lo} ({getattr(self, lo)}) must be < "
                    f"{hi} ({getattr(self, hi)})"
                )
        for name in ("kp_min", "kd_min"):
            if getattr(self, name) < 0:
                raise ValueError(f"MotorSpec({self.model}).{name} must be >= 0 (negative gains "
                                 f"are unstable), got {getattr(self, name)}")
        for name in ("gear_ratio", "kt_nm_per_a"):
            if getattr(self, name) <= 0:
                raise ValueError(f"MotorSpec({self.model}).{name} must be > 0, "
                                 f"got {getattr(self, name)}")

    @property
    def p_lsb(self) -> float:
        """Position resolution of the 16-bit field, rad."""
        return (self.p_max - self.p_min) / 0xFFFF

    @property
    def v_lsb(self) -> float:
        """Velocity resolution of the 12-bit field, rad/s."""
        return (self.v_max - self.v_min) / 0xFFF

    @property
    def t_lsb(self) -> float:
        """Torque resolution of the 12-bit field, N·m."""
        return (self.t_max - self.t_min) / 0xFFF

    @property
    def kp_lsb(self) -> float:
        """Kp resolution of the 12-bit field, N·m/rad."""
        return (self.kp_max - self.kp_min) / 0xFFF

    @property
    def kd_lsb(self) -> float:
        """Kd resolution of the 12-bit field, N·m·s/rad."""
        return (self.kd_max - self.kd_min) / 0xFFF

    @property
    def torque_abs_max(self) -> float:
        """Largest torque magnitude the motor can be asked for in both directions, N·m."""
        return min(-self.t_min, self.t_max)


@dataclasses.dataclass(frozen=True, slots=True)
class _Physical:
    """Firmware-independent constants of a model (nominal datasheet values)."""

    gear_ratio: float
    pole_pairs: int
    kt_motor: float  # motor-side torque constant, N·m/A (1/Kv, datasheet)


#: Nominal constants per model: gear, pole pairs, motor Kt (datasheet 1/Kv, as used by the
#: TMotorCANControl lineage). Nominal, not calibrated: the measured output Kt of an AK80-9 was
#: ~26 % above the datasheet's; calibrate with motors.<joint>.torque_scale.
_PHYSICAL: Mapping[str, _Physical] = MappingProxyType({
    "AK60-6": _Physical(6.0, 14, 0.068),
    "AK70-10": _Physical(10.0, 21, 0.095),
    "AK80-9": _Physical(9.0, 21, 0.091),
    "AK10-9": _Physical(9.0, 21, 0.16),
    "AK80-64": _Physical(64.0, 21, 0.119),
})

#: MIT ranges (P rad, V rad/s, T N·m; symmetric) per (model, firmware), as reported
#: (reference can-mit-mode.md): legacy = AK manual V1.0.8 §5.3; v3 = the values reported for V3
#: firmware. A pair missing here (e.g. AK70-10 on V3) has no reported range: an error.
_RANGE_TABLE: Mapping[tuple[str, str], tuple[float, float, float]] = MappingProxyType({
    ("AK60-6", "legacy"): (12.5, 45.0, 15.0),
    ("AK70-10", "legacy"): (12.5, 50.0, 25.0),
    ("AK80-9", "legacy"): (12.5, 50.0, 18.0),
    ("AK10-9", "legacy"): (12.5, 50.0, 65.0),
    ("AK80-64", "legacy"): (12.5, 8.0, 144.0),
    ("AK60-6", "v3"): (12.56, 60.0, 12.0),
    ("AK80-9", "v3"): (12.56, 65.0, 18.0),
    ("AK10-9", "v3"): (12.56, 28.0, 54.0),
})


def _build(model: str, firmware: str, p: float, v: float, t: float) -> MotorSpec:
    phys = _PHYSICAL[model]
    return MotorSpec(model=model, p_min=-p, p_max=p, v_min=-v, v_max=v, t_min=-t, t_max=t,
                     gear_ratio=phys.gear_ratio, firmware=firmware, pole_pairs=phys.pole_pairs,
                     kt_nm_per_a=phys.kt_motor * phys.gear_ratio)


FIRMWARE_SPECS: Mapping[tuple[str, str], MotorSpec] = MappingProxyType({
    key: _build(*key, *ranges) for key, ranges in _RANGE_TABLE.items()})
"""Registry per (model, firmware); read-only."""

MOTOR_SPECS: Mapping[str, MotorSpec] = MappingProxyType({
    model: spec for (model, firmware), spec in FIRMWARE_SPECS.items() if firmware == "legacy"})
"""Default (legacy firmware) MIT-mode ranges per model (AK manual V1.0.8 §5.3); read-only."""

VALID_MODELS: frozenset[str] = frozenset(MOTOR_SPECS)

_FIELDS = tuple(f.name for f in dataclasses.fields(MotorSpec))
_RANGE_FIELDS = frozenset(n for pair in _RANGES[:3] for n in pair)


def motor_spec(model: str, firmware: str = "legacy", **overrides: float | str) -> MotorSpec:
    """Return the registry spec of ``(model, firmware)`` with per-motor ``overrides`` applied.

    The lookup ignores case and surrounding spaces; overrides are validated like any spec. A pair
    without a reported range (e.g. AK70-10 on V3) is an :class:`UnknownModelError` naming both,
    unless the overrides give all six P/V/T ends (then the model's nominal constants are used).

    Example:
        >>> motor_spec("ak80-9", v_min=-25.64, v_max=25.64).v_max
        25.64
        >>> motor_spec("AK80-9", "v3").v_max
        65.0
    """
    key = model.strip().upper() if isinstance(model, str) else model
    if key not in _PHYSICAL:
        raise UnknownModelError(
            f"unknown motor model {model!r}; valid models: {', '.join(sorted(VALID_MODELS))}"
        )
    fw = firmware.strip().lower() if isinstance(firmware, str) else firmware
    if fw not in FIRMWARES:
        raise UnknownModelError(f"unknown firmware {firmware!r} for motor model {key}; valid "
                                f"firmware: {', '.join(FIRMWARES)}")
    unknown = sorted(set(overrides) - set(_FIELDS))
    if unknown:
        raise ValueError(
            f"unknown MotorSpec field(s) {', '.join(unknown)} for {key}; "
            f"valid fields: {', '.join(_FIELDS)}"
        )
    overrides.pop("firmware", None)
    base = FIRMWARE_SPECS.get((key, fw))
    if base is None:
        if not set(overrides) >= _RANGE_FIELDS:
            documented = sorted(m for m, f in FIRMWARE_SPECS if f == fw)
            raise UnknownModelError(
                f"motor model {key} with firmware {fw}: no reported MIT range for this pair "
                f"(documented for {fw}: {', '.join(documented)}); give the ranges explicitly "
                f"from the motor's manual")
        base = _build(key, fw, 1.0, 1.0, 1.0)
    changes: dict[str, Any] = overrides  # field by field; MotorSpec checks each value
    return dataclasses.replace(base, **changes) if changes else base
