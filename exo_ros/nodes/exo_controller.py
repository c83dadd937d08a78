"""`exo_controller`: gravity-compensated master–slave control of the slave leg.

Subscribes /master/joint_states (reference) and /slave/joint_states (measured), publishes
/slave/joint_commands (effort, N·m) at `rate_hz`, /slave/patient_effort (the patient's own
torque, estimated from every slave sample: `exo_ros.control.participation`) and /diagnostics.
The law is τ = f·Ĝ(q) + Kp(q_m − q) + Kd(q̇_m − q̇) [+ model feedforward] (`exo_ros.control`); every
torque then passes the safety layer (`exo_ros.safety`), which no parameter can switch off.
Mode `assist` is follow with the assist-as-needed stiffness (`exo_ros.control.assist`) between
`assist.kp_min.<joint>` and `assist.kp_max.<joint>`; diagnostics then report `assist_kp.<joint>`.
Mode `mirror_gait` follows the master half its gait period ago (`exo_ros.control.gait`), and
holds while its gait is not regular.
The patient's model is built once at start-up; changing patient means restarting the node.

Inputs are checked like the driver's commands (`exo_ros.control.inputs`): a master sample that
is not finite, unstamped or stamped more than `master_check.stamp_tolerance` from now, more
than `master_check.range_margin` outside the patient's range, or faster than
`master_check.max_velocity` / `max_acceleration`, and every master sample while the topic has
two publishers, is refused → `fallback_mode` (the slave's own feedback is still trusted); a
/slave/joint_states sample unstamped or stamped more than `state_timeout` from now is dropped
(counted: `slave_refused_stamps`), and a second publisher of it latches STATE_SOURCE (zero
torque, category 0: which source is the leg is not known). The driver's "can_driver: bus"
status (/diagnostics, published at once on each change) says whether it applies torque: while
it is in a fault or not enabled the controller commands zero, and after its reset or
re-activation it re-engages from the measured pose (never a HOLD target from before).
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.control.diagnostics import DRIVER_STATUS, ESTOP_STATUS
from exo_ros.control.runtime import (
    ASSIST_PARAMS,
    MASTER_TOPIC,
    MODES,
    SLAVE_TOPIC,
    ControllerConfig,
    ControllerRuntime,
    ControlModel,
    assist_settings_from,
)
from exo_ros.control.runtime import joint_values as _joint_values
from exo_ros.control.tick import LatestJointState, TickResult
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.common import (
    MASTER_QOS,
    STATE_QOS,
    DeclaredParameters,
    declare_device,
    declare_patient,
    frame_ranges,
    given_parameters,
    publisher_names,
    refuse_sim_time,
    run_node,
    steady_timer,
)
from exo_ros.nodes.controller_params import controller_params
from exo_ros.nodes.estop_input import EstopInput, diagnostic_status
from exo_ros.safety import Fault

#: How long the exit path waits for the driver to acknowledge the final zero command, s.
ZERO_ACK_TIMEOUT = 0.2


def joint_values(msg: JointState) -> tuple[list[float], list[float], list[float],
                                            float | None] | None:
    """A JointState's (position, velocity, effort, stamp s or None) of the knee and ankle by
    name; None when one of them (or its position) is missing.
    """
    stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
    return _joint_values(msg.name, msg.position, msg.velocity, msg.effort, stamp)


def take_joints(sample: LatestJointState, msg: JointState, now: float) -> bool:
    """Store a JointState's knee and ankle by name; a message missing one of them (or its
    position) changes nothing, so it does not refresh the sample's age either.
    """
    values = joint_values(msg)
    if values is None:
        return False
    position, velocity, effort, stamp = values
    sample.set(now, position, velocity, effort, stamp=stamp)
    return True


class ControlPart:
    """The controller's ROS wiring in a node: the runtime (`exo_ros.control.runtime`) between
    the master's subscription, /slave/joint_commands, /slave/patient_effort, the parameters and
    /diagnostics. `exo_controller` is this plus its own timer and the /slave/joint_states
    subscription; the composed `exo_slave` runs it in the driver's cycle.

    The host node declares `self.patient`, then `self.params` from a table that contains
    `controller_params(self._control_model().kd_reason)`, then calls `_control_build`.
    """

    #: The host reads the slave's state from /slave/joint_states (exo_slave: from its bus).
    slave_from_topic = False

    def _control_model(self) -> ControlModel:
        """The patient's leg model at the declared `rate_hz` (for the rate-aware kd check)."""
        value = given_parameters(self, ("rate_hz",)).get("rate_hz", 500.0)
        rate = float(value) if isinstance(value, (int, float)) and value > 0 else 500.0
        self.control_model = ControlModel.for_patient(self.patient, rate)
        return self.control_model

    def _control_build(self, motor_limits: dict[str, float]) -> None:
        """The runtime from the declared parameters; its topics and parameter callbacks."""
        config = ControllerConfig.from_values(self.params.values, self.get_name())
        self.runtime = ControllerRuntime(
            config, self.patient, motor_limits, self.control_model, emit=self._log,
            graph=self, slave_from_topic=self.slave_from_topic)
        self.params.on_change.append(self.runtime.apply_change)
        self.add_on_set_parameters_callback(self._check_change)
        self.cmd_pub = self.create_publisher(JointState, "/slave/joint_commands", STATE_QOS)
        self.patient_effort_pub = self.create_publisher(JointState, "/slave/patient_effort",
                                                        STATE_QOS)
        self.create_subscription(JointState, MASTER_TOPIC, self._on_master, MASTER_QOS)
        self.get_logger().info(self.runtime.start_line())

    def publisher_names(self, topic: str) -> list[str]:
        """The runtime's graph port (with `count_publishers`)."""
        return publisher_names(self, topic)

    def _check_change(self, params: list[Parameter]) -> SetParametersResult:
        why = self.runtime.check_change({p.name: p.value for p in params})
        return SetParametersResult(successful=not why, reason=why)

    def _clock_s(self) -> float:
        """The node clock's now, s (the clock the publishers stamp with)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_master(self, msg: JointState) -> None:
        now = time.monotonic()
        self.runtime.check_sources(now)
        values = joint_values(msg)
        if values is not None:
            position, velocity, _, stamp = values
            self.runtime.offer_master(now, self._clock_s(), position, velocity, stamp)

    def _publish_participation(self, stamp: Any) -> None:
        """The patient-effort estimate from the slave sample just taken, stamped `stamp` (the
        sample's header stamp; the clock's now when it had none).
        """
        estimate = self.runtime.participation_estimate()
        if estimate is not None:
            self._publish_effort(estimate, stamp)

    def _publish_effort(self, estimate: tuple[float, float], stamp: Any) -> None:
        """/slave/patient_effort: `estimate` (N·m), stamped `stamp` (now when unstamped)."""
        out = JointState()
        out.header.stamp = stamp if stamp.sec > 0 or stamp.nanosec > 0 else \
            self.get_clock().now().to_msg()
        out.name = list(JOINT_NAMES)
        out.effort = [estimate[0], estimate[1]]
        self.patient_effort_pub.publish(out)

    def _publish_command(self, result: TickResult, stamp: Any) -> None:
        """/slave/joint_commands: the tick's torque (the driver's input, or, composed, the
        record of what the cycle commanded).
        """
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = list(JOINT_NAMES)
        msg.effort = [result.torque[0], result.torque[1]]
        self.cmd_pub.publish(msg)

    def _on_estop(self, engaged: bool) -> None:
        self.runtime.on_estop(engaged, self.estop_input.describe())

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        response.success, response.message = self.runtime.reset()
        return response

    def _log(self, level: str, message: str) -> None:
        # One call site per severity: rclpy refuses a second severity from the same line.
        log = self.get_logger()
        if level == "error":
            log.error(message)
        elif level == "warning":
            log.warning(message)
        else:
            log.info(message)

    def _control_statuses(self, now: float) -> list[DiagnosticStatus]:
        """The controller's diagnostics and its e-stop's."""
        return [*map(diagnostic_status, self.runtime.statuses(now)),
                self.estop_input.status(ESTOP_STATUS)]

    def fault_names(self) -> str:
        """Latched faults as text (for tests and the session runner)."""
        return self.runtime.fault_names()


class ExoControllerNode(ControlPart, Node):
    """Master–slave controller with gravity compensation and the safety layer."""

    slave_from_topic = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("exo_controller", **kwargs)
        refuse_sim_time(self)
        device = declare_device(self)
        motor_limits = device.torque_limits()
        self.patient = declare_patient(self, motor_limits, frame_ranges(device))
        self.params = DeclaredParameters(self, controller_params(self._control_model().kd_reason))
        self._control_build(motor_limits)
        p = self.params
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(JointState, SLAVE_TOPIC, self._on_slave, STATE_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.estop_input = EstopInput(self, self._on_estop, p["estop.heartbeat_timeout"],
                                      heartbeat_source=p["estop.heartbeat_source"])
        self.create_service(Trigger, "~/reset", self._on_reset)
        steady_timer(self, self.control_model.period, self._tick)
        steady_timer(self, 1.0 / p["diagnostics_rate_hz"], self._publish_diag)

    def _on_slave(self, msg: JointState) -> None:
        now = time.monotonic()
        self.runtime.check_sources(now)
        values = joint_values(msg)
        if values is not None and self.runtime.offer_slave(now, self._clock_s(), *values):
            self._publish_participation(msg.header.stamp)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == DRIVER_STATUS:
                self.runtime.driver_status(status.message,
                                           {kv.key: kv.value for kv in status.values})

    def _tick(self) -> None:
        result = self.runtime.tick(time.monotonic(), time.time(),
                                   self.estop_input.take_engaged())
        self._publish_command(result, self.get_clock().now().to_msg())

    def send_zero(self) -> None:
        """A final zero-torque command (exit path): the driver must not hold the last one."""
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(JOINT_NAMES)
        msg.effort = [0.0, 0.0]
        self.cmd_pub.publish(msg)
        # The process exits next: give the reliable subscribers (the driver) a moment to
        # acknowledge it, or it can die in the send queue and the driver holds the last torque
        # until its command timeout.
        with contextlib.suppress(Exception):  # rclpy may already be shutting down
            self.cmd_pub.wait_for_all_acked(Duration(seconds=ZERO_ACK_TIMEOUT))

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.extend(self._control_statuses(time.monotonic()))
        self.diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros exo_controller`."""
    return run_node(ExoControllerNode, args=args,
                    on_exit=lambda node: node.send_zero())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["ASSIST_PARAMS", "MODES", "ExoControllerNode", "Fault", "assist_settings_from",
           "controller_params", "joint_values", "main", "take_joints"]
