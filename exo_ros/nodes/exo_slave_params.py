"""exo_slave's parameter table (`exo_ros.nodes.exo_slave`): the union of exo_controller's and
can_driver's, each name declared once, and the driver's values by their can_driver names.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from exo_ros.nodes.can_driver_params import driver_params
from exo_ros.nodes.controller_params import controller_params
from exo_ros.nodes.params import ParamSpec
from exo_ros.publish_rate import DEFAULT_PUBLISH_RATE_HZ, PUBLISH_RATE_RANGE

__all__ = ["DRIVER_FIXED", "DRIVER_PREFIX", "SHARED", "driver_values", "slave_params"]

#: Parameters both nodes declare with the same meaning: declared once, used by both, with the
#: intersection of the two ranges (and this description where the two differ).
SHARED = {
    "rate_hz": "the loop's rate: each cycle reads the motors' replies, runs the controller's "
               "tick and writes one command per motor",
    "stop_time": "s: longest controlled stop before torque off: the controller's (tracking "
                 "fault, operator stop) and the driver's motor-side e-stop stop",
    "diagnostics_rate_hz": None,
    "estop.heartbeat_timeout": None,
    "estop.heartbeat_source": None,
}
#: The driver's parameters that mean something else than the controller's of the same name
#: (ramp after activation, the e-stop's motor-side damping) get this prefix.
DRIVER_PREFIX = "driver."
#: The driver's parameters that do not apply here, with the value the driver gets: the
#: commands are torques computed in the same cycle (no position: no motor-side impedance; never
#: stale, so no command timeout to set).
DRIVER_FIXED = {"command_timeout": 0.05}
#: exo_slave's own parameter: its topics only record what the cycle did (exo_ros.publish_rate).
PUBLISH_RATE = ParamSpec(
    "publish_rate_hz", DEFAULT_PUBLISH_RATE_HZ, "Hz: most often /slave/joint_states, "
    "/slave/joint_commands and /slave/patient_effort are published (every "
    "ceil(rate_hz / publish_rate_hz)-th cycle, with the newest reading of each joint and "
    "estimate since the last); the motors still get one command per cycle",
    PUBLISH_RATE_RANGE, read_only=True)


def _driver_only(name: str) -> bool:
    """A driver parameter that exo_slave does not declare (`DRIVER_FIXED`, the impedance gains)."""
    return name in DRIVER_FIXED or (name.startswith("gains.") and name.endswith((".kp", ".kd")))


def _intersect(a: ParamSpec, b: ParamSpec) -> ParamSpec:
    """One spec for a parameter both tables have: the controller's, within both ranges."""
    spec = a
    if a.range is not None and b.range is not None:
        spec = dataclasses.replace(a, range=(max(a.range[0], b.range[0]),
                                             min(a.range[1], b.range[1])))
    if SHARED.get(a.name):
        spec = dataclasses.replace(spec, description=SHARED[a.name])
    if spec.reason(spec.default):
        raise ValueError(f"{a.name}: default {spec.default!r} outside the shared range")
    return spec


def slave_params(joints: tuple[str, ...], kd_check: Callable[[int, float], str] | None = None
                 ) -> list[ParamSpec]:
    """exo_slave's table: the controller's parameters, then the driver's, each declared once.

    A name both declare is shared (`SHARED`) or, where the meaning differs, the driver's gets
    the `driver.` prefix; `_driver_only` ones are left out. Raises ValueError on a collision
    this does not resolve (a new parameter added to both tables).
    """
    control = controller_params(kd_check)
    specs = {s.name: s for s in control}
    for spec in driver_params(joints):
        if _driver_only(spec.name):
            continue
        twin = specs.get(spec.name)
        if twin is None:
            specs[spec.name] = spec
        elif spec.name in SHARED:
            specs[spec.name] = _intersect(twin, spec)
        else:
            name = DRIVER_PREFIX + spec.name
            if name in specs:
                raise ValueError(f"exo_slave parameters: {name} declared twice")
            specs[name] = dataclasses.replace(spec, name=name,
                                              description=f"driver: {spec.description}")
    if PUBLISH_RATE.name in specs:
        raise ValueError(f"exo_slave parameters: {PUBLISH_RATE.name} declared twice")
    specs[PUBLISH_RATE.name] = PUBLISH_RATE
    return list(specs.values())


def driver_values(values: Mapping[str, Any], joints: tuple[str, ...]) -> dict[str, Any]:
    """The driver's parameter values by their can_driver names, from exo_slave's."""
    out: dict[str, Any] = dict(DRIVER_FIXED)
    for spec in driver_params(joints):
        if spec.name in DRIVER_FIXED:
            continue
        if _driver_only(spec.name):
            out[spec.name] = 0.0  # torque-only commands: the impedance gains are unused
        elif DRIVER_PREFIX + spec.name in values:
            out[spec.name] = values[DRIVER_PREFIX + spec.name]
        else:
            out[spec.name] = values[spec.name]
    return out
