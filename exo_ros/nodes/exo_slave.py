"""`exo_slave`: exo_controller and can_driver composed in one process, one loop.

One steady-clock timer at `rate_hz` runs, per cycle, the ROS-free `exo_ros.slave_cycle.
SlaveCycle`: the driver reads the motors' replies → the slave sample is updated from them
directly → `ControlCore.step` → the torque goes to the driver (stamped now) → the driver writes
the frames, with its own limits, ramp, watchdogs and e-stop stop. A measured state and the
command computed from it are on the bus in the same cycle: no second timer wait, no DDS hop.

The topics stay what the two nodes publish, for recording and monitoring: /slave/joint_states
(the replies read), /slave/joint_commands (what the controller commanded),
/slave/patient_effort (from complete slave samples), these three at most at `publish_rate_hz`
(every n-th cycle, the newest of each: `exo_ros.publish_rate`; the bus still gets one command
per motor every cycle), and /diagnostics with both nodes' statuses
under their usual names ("exo_controller: control", "can_driver: bus", ...). It subscribes
/master/joint_states and /estop like exo_controller and does not listen to
/slave/joint_commands.

A lifecycle node like can_driver (configure / activate / deactivate / cleanup / shutdown,
`autostart`); the controller's part runs whenever the bus is configured. `~/reset` clears the
controller's latched faults and the driver's (the driver's e-stop still needs deactivate /
activate, as in can_driver), `~/zero` as in can_driver. Parameters: the union of the two nodes'
(`slave_params`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from std_srvs.srv import Trigger

from exo_ros.canbus.driver import DriverState
from exo_ros.canbus.supervisor import driver_config
from exo_ros.nodes.can_driver import CanDriverNode, driver_params
from exo_ros.nodes.common import ParamSpec, declare_patient, frame_ranges, run_node
from exo_ros.nodes.exo_controller import ControlPart, controller_params
from exo_ros.patient import Patient
from exo_ros.publish_rate import (
    DEFAULT_PUBLISH_RATE_HZ,
    PUBLISH_RATE_RANGE,
    MonitorDecimator,
    decimation,
)
from exo_ros.schema import ConfigError
from exo_ros.slave_cycle import SlaveCycle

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


class ExoSlaveNode(ControlPart, CanDriverNode):
    """exo_controller's law in can_driver's bus cycle: one process, one loop."""

    NODE_NAME = "exo_slave"
    commands_from_topic = False

    def __init__(self, **kwargs: Any) -> None:
        self.slave_cycle: SlaveCycle | None = None
        self.monitor: MonitorDecimator[Any] | None = None
        super().__init__(**kwargs)
        try:  # shared stop_time: the driver's stop_support_time must stay below it
            driver_config(self._driver_values())
        except ValueError as exc:
            raise ConfigError(f"node {self.get_name()}: parameter {exc}") from None
        self._control_build(self.device.torque_limits())

    def _declare_patient(self) -> Patient:
        """Required here: the controller's model is the patient's."""
        return declare_patient(self, self.device.torque_limits(), frame_ranges(self.device))

    def _parameter_specs(self) -> list[ParamSpec]:
        model = self._control_model()  # the kd check needs the inertia and the period
        return slave_params(self.device.joints, model.kd_reason)

    def _driver_values(self) -> Mapping[str, Any]:
        return driver_values(self.params.values, self.device.joints)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """can_driver's configure; then the loop around its driver."""
        result = super().on_configure(state)
        if self.driver is not None:
            runtime = self.runtime
            self.slave_cycle = SlaveCycle(self.driver, runtime.core, runtime.master,
                                          runtime.slave)
            self.monitor = MonitorDecimator(decimation(self.params["rate_hz"],
                                                       self.params["publish_rate_hz"]))
        return result

    def _teardown(self) -> None:
        self.slave_cycle = None
        super()._teardown()

    def _on_cycle(self) -> None:
        """One cycle: replies read, the tick, frames written; then the topics."""
        cycle, monitor = self.slave_cycle, self.monitor
        if cycle is None or monitor is None or self.driver is None:
            return
        now = self.supervisor.note_cycle()
        stamp = self.get_clock().now()
        before = self.driver.fault
        self.runtime.before_tick(now, time.time())
        # The edge, not the level: a press released before this cycle still latches it.
        result = cycle.step(now, self.estop_input.take_engaged(),
                            stamp=stamp.nanoseconds * 1e-9)
        driver = self.driver
        self.runtime.set_driver(result.driver_ok, "" if result.driver_ok else (
            f"{driver.state.value} {driver.fault.name}" if driver.fault else driver.state.value))
        self.runtime.after_tick(now, result.tick)
        self._log_new_fault(before)
        due = monitor.offer(stamp, result.fresh, self.runtime.participation_estimate()
                            if result.sample_updated else None)
        if due is not None:  # every n-th cycle (publish_rate_hz), the newest since the last
            if due.states:
                self._publish_states(due.states, due.states_stamp.to_msg())
            self._publish_command(result.tick, stamp.to_msg())
            if due.effort is not None:
                self._publish_effort(due.effort, due.effort_stamp.to_msg())

    def _on_estop(self, engaged: bool) -> None:
        """The one e-stop input: the controller's controlled stop and the driver's."""
        ControlPart._on_estop(self, engaged)
        CanDriverNode._on_estop(self, engaged)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """One ~/reset for both: the controller's latched faults, then the driver's fault
        (or the start the e-stop refused), each as its own node's ~/reset does.
        """
        control = ControlPart._on_reset(self, request, Trigger.Response())
        ok, message = control.success, control.message
        driver = self.driver
        if self.autostart_refused or (driver is not None and driver.state is DriverState.FAULT):
            answer = CanDriverNode._on_reset(self, request, Trigger.Response())
            ok, message = ok and answer.success, f"controller: {message}; driver: " \
                f"{answer.message}"
        else:
            message = f"controller: {message}; driver: no fault"
        response.success, response.message = ok, message
        return response

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.extend(self._control_statuses(time.monotonic()))
        arr.status.extend(self._driver_statuses())
        self._diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros exo_slave`."""
    # attr-defined: run_node hands on_exit the node as a plain Node; it is this ExoSlaveNode.
    return run_node(ExoSlaveNode, args=args,
                    on_exit=lambda node: node.safe_stop())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())
