"""Per-model MIT-mode ranges of CubeMars/T-motor AK actuators.

The ranges are the scaling of the CAN fields, not physical limits, and they differ between firmware
versions (e.g. AK80-9 V2 uses V = ±25.64 rad/s), so they are per-motor configuration: start from
:data:`MOTOR_SPECS` and override what your firmware reports, via :func:`motor_spec`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from types import MappingProxyType

from exo_ros.canbus.errors import UnknownModelError

__all__ = ["MOTOR_SPECS", "VALID_MODELS", "MotorSpec", "motor_spec"]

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

    def __post_init__(self) -> None:
        """Reject ranges that would make the codec divide by zero or encode garbage."""
        if not isinstance(self.model, str) or not self.model.strip():
            raise ValueError(f"MotorSpec.model must be a non-empty string, got {self.model!r}")
        for name in (*(n for pair in _RANGES for n in pair), "gear_ratio", "temperature_offset_c"):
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
        if self.gear_ratio <= 0:
            raise ValueError(f"MotorSpec({self.model}).gear_ratio must be > 0, "
                             f"got {self.gear_ratio}")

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


def _sym(model: str, p: float, v: float, t: float, gear: float) -> MotorSpec:
    return MotorSpec(model=model, p_min=-p, p_max=p, v_min=-v, v_max=v, t_min=-t, t_max=t,
                     gear_ratio=gear)


MOTOR_SPECS: Mapping[str, MotorSpec] = MappingProxyType({
    s.model: s
    for s in (
        _sym("AK60-6", 12.5, 45.0, 15.0, 6.0),
        _sym("AK70-10", 12.5, 50.0, 25.0, 10.0),
        _sym("AK80-9", 12.5, 50.0, 18.0, 9.0),
        _sym("AK10-9", 12.5, 50.0, 65.0, 9.0),
        _sym("AK80-64", 12.5, 8.0, 144.0, 64.0),
    )
})
"""Default MIT-mode ranges per model (AK manual V1.0.8 §5.3); read-only."""

VALID_MODELS: frozenset[str] = frozenset(MOTOR_SPECS)

_FIELDS = tuple(f.name for f in dataclasses.fields(MotorSpec))


def motor_spec(model: str, **overrides: float) -> MotorSpec:
    """Return the registry spec of ``model`` with per-motor ``overrides`` applied.

    The lookup ignores case and surrounding spaces; overrides are validated like any spec.

    Example:
        >>> motor_spec("ak80-9", v_min=-25.64, v_max=25.64).v_max
        25.64
    """
    key = model.strip().upper() if isinstance(model, str) else model
    try:
        base = MOTOR_SPECS[key]
    except (KeyError, TypeError):
        raise UnknownModelError(
            f"unknown motor model {model!r}; valid models: {', '.join(sorted(VALID_MODELS))}"
        ) from None
    unknown = sorted(set(overrides) - set(_FIELDS))
    if unknown:
        raise ValueError(
            f"unknown MotorSpec field(s) {', '.join(unknown)} for {base.model}; "
            f"valid fields: {', '.join(_FIELDS)}"
        )
    return dataclasses.replace(base, **overrides) if overrides else base
