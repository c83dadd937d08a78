"""`exo_controller`: gravity-compensated master–slave control of the slave leg.

Subscribes /master/joint_states (reference) and /slave/joint_states (measured), publishes
/slave/joint_commands (effort, N·m) at `rate_hz`, /slave/patient_effort (the patient's own
torque, estimated from every slave sample: `exo_ros.control.participation`) and /diagnostics.
The law is τ = f·Ĝ(q) + Kp(q_m − q) + Kd(q̇_m − q̇) [+ model feedforward] (`exo_ros.control`), in
follow mode plus a bounded integral of the error (`integral.*`: a model's static offset,
`exo_ros.control.integral`; diagnostics report `integral_nm`); every torque then passes the
safety layer (`exo_ros.safety`), which no parameter can switch off.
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

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.control.diagnostics import DRIVER_STATUS
from exo_ros.control.runtime import ASSIST_PARAMS, MODES, SLAVE_TOPIC, assist_settings_from
from exo_ros.control.tick import LatestJointState
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.clock import refuse_sim_time, steady_timer
from exo_ros.nodes.control_part import ControlPart, control_model, joint_values
from exo_ros.nodes.controller_params import controller_params
from exo_ros.nodes.estop_input import EstopInput
from exo_ros.nodes.params import DeclaredParameters
from exo_ros.nodes.patient_device import declare_device, declare_patient, frame_ranges
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.nodes.run import run_node
from exo_ros.safety import Fault

#: How long the exit path waits for the driver to acknowledge the final zero command, s.
ZERO_ACK_TIMEOUT = 0.2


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


class ExoControllerNode(Node):
    """Master–slave controller with gravity compensation and the safety layer: its timer and
    the /slave/joint_states and /diagnostics subscriptions around a `ControlPart`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("exo_controller", **kwargs)
        refuse_sim_time(self)
        device = declare_device(self)
        motor_limits = device.torque_limits()
        self.patient = declare_patient(self, motor_limits, frame_ranges(device))
        self.control_model = control_model(self, self.patient)
        self.params = p = DeclaredParameters(self, controller_params(
            self.control_model.kd_reason))
        self.control = ControlPart(self, p, self.patient, self.control_model, motor_limits,
                                   slave_from_topic=True)
        self.runtime = self.control.runtime
        self.control.subscribe_master(self._on_master)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(JointState, SLAVE_TOPIC, self._on_slave, STATE_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.estop_input = EstopInput(self, self.control.on_estop, p["estop.heartbeat_timeout"],
                                      heartbeat_source=p["estop.heartbeat_source"])
        self.control.attach_estop(self.estop_input)
        self.create_service(Trigger, "~/reset", self._on_reset)
        steady_timer(self, self.control_model.period, self._tick)
        steady_timer(self, 1.0 / p["diagnostics_rate_hz"], self._publish_diag)

    @property
    def cmd_pub(self) -> Any:
        """/slave/joint_commands' publisher."""
        return self.control.cmd_pub

    def _on_master(self, msg: JointState) -> None:
        self.control.on_master(msg)

    def _on_slave(self, msg: JointState) -> None:
        now = time.monotonic()
        self.runtime.check_sources(now)
        values = joint_values(msg)
        if values is not None and self.runtime.offer_slave(now, self.control.clock_s(),
                                                           *values):
            self.control.publish_participation(msg.header.stamp)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == DRIVER_STATUS:
                self.runtime.driver_status(status.message,
                                           {kv.key: kv.value for kv in status.values})

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        response.success, response.message = self.control.reset()
        return response

    def _tick(self) -> None:
        result = self.runtime.tick(time.monotonic(), time.time(),
                                   self.estop_input.take_engaged())
        self.control.publish_command(result, self.get_clock().now().to_msg())

    def fault_names(self) -> str:
        """Latched faults as text (for tests and the session runner)."""
        return self.control.fault_names()

    def send_zero(self) -> None:
        """A final zero-torque command (exit path): the driver must not hold the last one."""
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(JOINT_NAMES)
        msg.effort = [0.0, 0.0]
        cmd_pub = self.control.cmd_pub
        cmd_pub.publish(msg)
        # The process exits next: give the reliable subscribers (the driver) a moment to
        # acknowledge it, or it can die in the send queue and the driver holds the last torque
        # until its command timeout.
        with contextlib.suppress(Exception):  # rclpy may already be shutting down
            cmd_pub.wait_for_all_acked(Duration(seconds=ZERO_ACK_TIMEOUT))

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.extend(self.control.statuses(time.monotonic()))
        self.diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros exo_controller`."""
    return run_node(ExoControllerNode, args=args,
                    on_exit=lambda node: node.send_zero())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["ASSIST_PARAMS", "MODES", "ExoControllerNode", "Fault", "assist_settings_from",
           "controller_params", "joint_values", "main", "take_joints"]
