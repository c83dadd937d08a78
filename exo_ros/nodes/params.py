"""Declared parameters: a schema field as ROS declares it (`ParamSpec`), a node's table
(`DeclaredParameters`), and the parameters several nodes declare alike (the e-stop's).

Nodes declare parameters from a table, with descriptors and ranges, so `ros2 param describe`
documents them and an invalid `ros2 param set` is refused with a reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from exo_ros.schema import ConfigError, Field

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: a schema field (`exo_ros.schema.Field`) as ROS declares it.

    `default` is the declared value; its type is the field's. The ROS descriptor carries the
    field's range (FloatingPointRange / IntegerRange, inclusive: an open bound is enforced by
    `reason`) or its choices; `reason` is the field's check plus `check`, for start-up values
    and `ros2 param set` alike.
    """

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    dynamic: bool = False  # may be changed at run time (validated by `check`)
    check: Callable[[Any], str] | None = field(default=None, compare=False)
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""

    @classmethod
    def of(cls, schema_field: Field, value: Any = None, *, read_only: bool = True,
           dynamic: bool = False, check: Callable[[Any], str] | None = None) -> ParamSpec:
        """`schema_field` declared with `value` (default: the field's default)."""
        value = schema_field.default if value is None else value
        return cls(schema_field.name, schema_field.convert(value), schema_field.description,
                   range=schema_field.range, choices=schema_field.choices,
                   read_only=read_only, dynamic=dynamic, check=check,
                   lo_open=schema_field.lo_open, hi_open=schema_field.hi_open,
                   unit=schema_field.unit)

    @property
    def field(self) -> Field:
        """The schema field this parameter declares."""
        kind = list if isinstance(self.default, list | tuple) else type(self.default)
        lo, hi = self.range if self.range is not None else (None, None)
        return Field(self.name, kind, self.description, self.default, unit=self.unit,
                     lo=lo, hi=hi, lo_open=self.lo_open, hi_open=self.hi_open,
                     choices=self.choices)

    def descriptor(self) -> ParameterDescriptor:
        """The rcl descriptor, with the range where ROS can enforce one."""
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        kind = type(self.default)
        if kind in _TYPES:
            d.type = _TYPES[kind]
        elif isinstance(self.default, list):
            d.type = ParameterType.PARAMETER_STRING_ARRAY if all(
                isinstance(v, str) for v in self.default) else ParameterType.PARAMETER_DOUBLE_ARRAY
        if self.range is not None and all(map(math.isfinite, self.range)):
            lo, hi = self.range
            if kind is int:
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            elif kind is float:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                             to_value=float(hi), step=0.0)]
        if self.choices:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        elif self.range is not None:
            d.additional_constraints = "in " + self.field.allowed()
        return d

    def reason(self, value: Any) -> str:
        """Empty when the value is acceptable, else why not (shown to `ros2 param set`)."""
        problem = self.field.problem(value)
        if problem:
            return f"{self.name}: {problem}"
        if self.check is not None:
            return self.check(self.field.convert(value))
        return ""


class DeclaredParameters:
    """A node's parameter table: declares, validates start-up values and run-time changes.

    `values` is a plain dict snapshot the node's loop reads; `on_change` callbacks run after an
    accepted `ros2 param set`.
    """

    def __init__(self, node: Node, specs: Iterable[ParamSpec]) -> None:
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.values: dict[str, Any] = {}
        self.on_change: list[Callable[[dict[str, Any]], None]] = []
        problems = []
        for spec in self.specs.values():
            value = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
            if isinstance(spec.default, float) and isinstance(value, int):
                value = float(value)
            reason = spec.reason(value)
            if reason:
                problems.append(reason)
            self.values[spec.name] = value
        if problems:
            raise ConfigError(f"node {node.get_name()}: parameter " + "; ".join(problems))
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def _validate(self, params: Sequence[Parameter]) -> SetParametersResult:
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:
                continue
            if not spec.dynamic:
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} is fixed while the node runs")
            reason = spec.reason(p.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply(self, params: Sequence[Parameter]) -> None:
        changed = {}
        for p in params:
            if p.name in self.specs:
                spec = self.specs[p.name]
                value = float(p.value) if isinstance(spec.default, float) else p.value
                self.values[p.name] = value
                changed[p.name] = value
        if changed:
            for callback in self.on_change:
                callback(changed)


def given_parameters(node: Node, names: Iterable[str]) -> dict[str, Any]:
    """The values given to `node` (``--params-file``, ``-p``) for every name in `names` or, for
    a name ending in ".", under it ("motors."), whether declared or not.

    The one read of rclpy's overrides (it has no public one): the names are needed before they
    are declared, so that a misspelt device key in a params file is refused (`validate_device`)
    instead of silently leaving a default in use, and so that a parameter's range may depend on
    another (the controller's damping check on `rate_hz`).
    """
    wanted = tuple(names)
    return {name: param.value for name, param in node._parameter_overrides.items()
            if any(name.startswith(w) if w.endswith(".") else name == w for w in wanted)}


def declare_fields(node: Node, fields: Iterable[Field], values: Mapping[str, Any]) -> None:
    """Declare each schema field with its value in `values` (validated already; fields
    without one are skipped), read-only, with its type, range and description: the declared
    value is the one in use, whatever was given (`ignore_override`).
    """
    for schema_field in fields:
        if values.get(schema_field.name) is None:
            continue
        spec = ParamSpec.of(schema_field, values[schema_field.name])
        node.declare_parameter(spec.name, spec.default, spec.descriptor(), ignore_override=True)


#: Shortest heartbeat timeout accepted (the deadman check runs at 20 Hz).
MIN_HEARTBEAT_TIMEOUT = 0.1


def _heartbeat_check(value: float) -> str:
    if 0.0 < value < MIN_HEARTBEAT_TIMEOUT:
        return (f"estop.heartbeat_timeout: {value:g} s: 0 (off) or at least "
                f"{MIN_HEARTBEAT_TIMEOUT:g} s")
    return ""


def heartbeat_param() -> ParamSpec:
    """`estop.heartbeat_timeout`, the same in every node that listens to /estop."""
    return ParamSpec("estop.heartbeat_timeout", 0.0, "s without a fresh message from the "
                     "heartbeat source (estop.heartbeat_source) on /estop/sources → treated as "
                     "pressed (deadman: run `exo_estop --heartbeat`; the anonymous /estop Bool "
                     "is never a heartbeat); 0 = off", (0.0, 10.0),
                     read_only=True, check=_heartbeat_check)


def estop_params() -> list[ParamSpec]:
    """`estop.heartbeat_timeout` and `estop.heartbeat_source`, the same in every node that
    listens to the e-stop (`EstopInput`).
    """
    return [heartbeat_param(), ParamSpec(
        "estop.heartbeat_source", "", "the /estop/sources source id the deadman must hear "
        "(`exo_estop --heartbeat` sends as 'heartbeat'); '' = any identified source",
        read_only=True)]
