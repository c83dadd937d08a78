"""The controller's ROS wiring, composed into a node: `exo_controller` and `exo_slave` each hold
one `ControlPart` around their `ControllerRuntime` (`exo_ros.control.runtime`, which owns the
policy).

What it wires: the runtime from the declared parameters (and its parameter-change check), the
/master/joint_states subscription, /slave/joint_commands and /slave/patient_effort, the
runtime's log lines and its records as DiagnosticStatus. The host keeps its own timer and where
the slave's state comes from (/slave/joint_states, or exo_slave's bus).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from exo_ros.control.diagnostics import ESTOP_STATUS
from exo_ros.control.runtime import MASTER_TOPIC, ControllerConfig, ControllerRuntime, ControlModel
from exo_ros.control.runtime import joint_values as _joint_values
from exo_ros.control.tick import TickResult
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.estop_input import EstopInput, diagnostic_status
from exo_ros.nodes.params import DeclaredParameters, given_parameters
from exo_ros.nodes.qos import MASTER_QOS, STATE_QOS, publisher_names
from exo_ros.patient import Patient

__all__ = ["ControlPart", "control_model", "joint_values"]


def joint_values(msg: JointState) -> tuple[list[float], list[float], list[float],
                                            float | None] | None:
    """A JointState's (position, velocity, effort, stamp s or None) of the knee and ankle by
    name; None when one of them (or its position) is missing.
    """
    stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
    return _joint_values(msg.name, msg.position, msg.velocity, msg.effort, stamp)


def control_model(node: Node, patient: Patient) -> ControlModel:
    """The patient's leg model at the `rate_hz` given to `node` (read before the parameters
    are declared: the rate-aware kd check of the parameter table needs it).
    """
    value = given_parameters(node, ("rate_hz",)).get("rate_hz", 500.0)
    rate = float(value) if isinstance(value, (int, float)) and value > 0 else 500.0
    return ControlModel.for_patient(patient, rate)


class ControlPart:
    """A `ControllerRuntime` wired to its host node.

    Built after the host declared `params` from a table that contains
    `controller_params(model.kd_reason)`; `estop` is the host's one e-stop input, taken when
    it is built (`attach_estop`: it is made after the runtime).
    """

    def __init__(self, node: Node, params: DeclaredParameters, patient: Patient,
                 model: ControlModel, motor_limits: dict[str, float], *,
                 slave_from_topic: bool) -> None:
        self.node = node
        self.model = model
        self.estop_input: EstopInput | None = None
        config = ControllerConfig.from_values(params.values, node.get_name())
        self.runtime = ControllerRuntime(
            config, patient, motor_limits, model, emit=self._log, graph=self,
            slave_from_topic=slave_from_topic)
        params.on_change.append(self.runtime.apply_change)
        node.add_on_set_parameters_callback(self._check_change)
        self.cmd_pub = node.create_publisher(JointState, "/slave/joint_commands", STATE_QOS)
        self.patient_effort_pub = node.create_publisher(JointState, "/slave/patient_effort",
                                                        STATE_QOS)
        node.get_logger().info(self.runtime.start_line())

    def subscribe_master(self, callback: Callable[[JointState], None]) -> None:
        """/master/joint_states into `callback` (the host's, normally `on_master`)."""
        self.node.create_subscription(JointState, MASTER_TOPIC, callback, MASTER_QOS)

    def attach_estop(self, estop_input: EstopInput) -> None:
        """The host's e-stop input (its descriptions and its diagnostic status)."""
        self.estop_input = estop_input

    def count_publishers(self, topic: str) -> int:
        """The runtime's graph port (with `publisher_names`)."""
        return self.node.count_publishers(topic)

    def publisher_names(self, topic: str) -> list[str]:
        """The runtime's graph port (with `count_publishers`)."""
        return publisher_names(self.node, topic)

    def _check_change(self, params: list[Parameter]) -> SetParametersResult:
        why = self.runtime.check_change({p.name: p.value for p in params})
        return SetParametersResult(successful=not why, reason=why)

    def clock_s(self) -> float:
        """The node clock's now, s (the clock the publishers stamp with)."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def on_master(self, msg: JointState) -> None:
        """A /master/joint_states sample offered to the runtime (which checks it)."""
        now = time.monotonic()
        self.runtime.check_sources(now)
        values = joint_values(msg)
        if values is not None:
            position, velocity, _, stamp = values
            self.runtime.offer_master(now, self.clock_s(), position, velocity, stamp)

    def publish_participation(self, stamp: Any) -> None:
        """The patient-effort estimate from the slave sample just taken, stamped `stamp` (the
        sample's header stamp; the clock's now when it had none).
        """
        estimate = self.runtime.participation_estimate()
        if estimate is not None:
            self.publish_effort(estimate, stamp)

    def publish_effort(self, estimate: tuple[float, float], stamp: Any) -> None:
        """/slave/patient_effort: `estimate` (N·m), stamped `stamp` (now when unstamped)."""
        out = JointState()
        out.header.stamp = stamp if stamp.sec > 0 or stamp.nanosec > 0 else \
            self.node.get_clock().now().to_msg()
        out.name = list(JOINT_NAMES)
        out.effort = [estimate[0], estimate[1]]
        self.patient_effort_pub.publish(out)

    def publish_command(self, result: TickResult, stamp: Any) -> None:
        """/slave/joint_commands: the tick's torque (the driver's input, or, composed, the
        record of what the cycle commanded).
        """
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = list(JOINT_NAMES)
        msg.effort = [result.torque[0], result.torque[1]]
        self.cmd_pub.publish(msg)

    def on_estop(self, engaged: bool) -> None:
        """A press or release: the controller's controlled stop (`ControllerRuntime.on_estop`)."""
        describe = self.estop_input.describe() if self.estop_input is not None else ""
        self.runtime.on_estop(engaged, describe)

    def reset(self) -> tuple[bool, str]:
        """~/reset's answer for the controller's latched faults (`ControllerRuntime.reset`)."""
        return self.runtime.reset()

    def _log(self, level: str, message: str) -> None:
        # One call site per severity: rclpy refuses a second severity from the same line.
        log = self.node.get_logger()
        if level == "error":
            log.error(message)
        elif level == "warning":
            log.warning(message)
        else:
            log.info(message)

    def statuses(self, now: float) -> list[DiagnosticStatus]:
        """The controller's diagnostics and its e-stop's."""
        statuses = list(map(diagnostic_status, self.runtime.statuses(now)))
        if self.estop_input is not None:
            statuses.append(self.estop_input.status(ESTOP_STATUS))
        return statuses

    def fault_names(self) -> str:
        """Latched faults as text (for tests and the session runner)."""
        return self.runtime.fault_names()
