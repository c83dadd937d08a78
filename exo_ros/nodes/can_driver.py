"""`can_driver`: lifecycle node around the motors of the slave leg, the wiring of the ROS-free
`exo_ros.canbus.supervisor.DriverSupervisor` (which owns the policy and documents it: the
refusals, the autostart, ~/reset, ~/zero) around `MotorDriver`.

configure  open the bus (kernel id filters on socketcan) and check every motor answers
activate   enter motor mode, read the state, re-check the homing, ramp torque in from zero
deactivate zero torque, then exit motor mode
cleanup    close the bus            shutdown / SIGINT / SIGTERM / SIGHUP / SIGQUIT / an exception
                                    in any callback or thread: zero torque, exit, close (an
                                    e-stop's controlled stop under way is finished first);
                                    Ctrl-Z refused (`run_node`)

Subscribes /slave/joint_commands (JointState: effort N·m, optional position/velocity for the
motor-side impedance with the configured gains; matched by joint name) and the e-stop:
/estop and /estop/sources (`exo_ros.nodes.estop_input`). A command is written to the bus as it
arrives, at most one write per motor per cycle period (`exo_ros.canbus.pacing`); the cycle
reads the replies, publishes them on /slave/joint_states at once, runs the watchdogs and
writes whatever the arrivals did not. Publishes /diagnostics (the supervisor's records).
Every timer runs on the steady clock, and `use_sim_time: true` is refused (start and run time):
a simulated /clock can neither stop the bus cycle and its watchdogs nor stamp its messages.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.canbus.driver import JointReading
from exo_ros.canbus.supervisor import COMMAND_TOPIC, DriverSupervisor, command_age
from exo_ros.device import Device
from exo_ros.nodes.can_driver_params import driver_params, optional_patient, supervisor_config
from exo_ros.nodes.clock import refuse_sim_time, steady_timer
from exo_ros.nodes.driver_part import DriverFacade, DriverPart
from exo_ros.nodes.estop_input import EstopInput
from exo_ros.nodes.params import DeclaredParameters
from exo_ros.nodes.patient_device import declare_device
from exo_ros.nodes.qos import STATE_QOS, publisher_names
from exo_ros.nodes.run import run_node
from exo_ros.patient import Patient

__all__ = ["COMMAND_TOPIC", "CanDriverNode", "driver_params", "main"]


class CanDriverNode(DriverFacade, LifecycleNode):
    """The slave leg's motors as a ROS 2 lifecycle node: wiring around `DriverSupervisor`
    (`exo_ros.nodes.driver_part.DriverPart`) and the /slave/joint_commands subscription.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("can_driver", **kwargs)
        refuse_sim_time(self)
        self.device: Device = declare_device(self)
        self.patient: Patient | None = optional_patient(self, self.device)
        self.params = p = DeclaredParameters(self, driver_params(self.device.joints))
        # From the start: the e-stop's state is reported while unconfigured too.
        self._diag_timer = steady_timer(self, 1.0 / p["diagnostics_rate_hz"],
                                        self._publish_diag)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(JointState, COMMAND_TOPIC, self._on_command_arrival,
                                 STATE_QOS)
        # Silent from the start: the start-up wait decides (no message in it = refuse).
        self.estop_input = EstopInput(self, self._on_estop, p["estop.heartbeat_timeout"],
                                      first_message_grace=p["estop.startup_wait_s"],
                                      heartbeat_source=p["estop.heartbeat_source"])
        config = supervisor_config(self, self.device, p.values)
        self.supervisor = DriverSupervisor(config, self.device, self.patient, self.estop_input,
                                           self.get_logger())
        self.bus = DriverPart(self, self.supervisor, self.estop_input,
                              autostart=p["autostart"],
                              startup_wait_s=p["estop.startup_wait_s"],
                              retry_s=p["autostart_retry_s"], publish_diag=self._publish_diag,
                              on_cycle=self._on_cycle)
        self.create_service(Trigger, "~/zero", self._on_zero)
        self.create_service(Trigger, "~/reset", self._on_reset)



    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus and check every motor answers (→ inactive, or stay unconfigured)."""
        if not self.bus.configure():
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Cleanup (→ unconfigured), shutdown (→ finalized), an exception in a transition
        (on_error): zero torque, exit motor mode, close the bus.
        """
        self.bus.teardown()
        return TransitionCallbackReturn.SUCCESS

    on_shutdown = on_error = on_cleanup

    def safe_stop(self) -> None:
        """Every exit path: the supervisor's safe stop (`DriverSupervisor.safe_stop`)."""
        self.supervisor.safe_stop()

    def _on_command_arrival(self, msg: JointState) -> None:
        """/slave/joint_commands: take it, write it at once within the frame budget."""
        if self._on_command(msg):
            self.supervisor.write_on_arrival()

    def _on_command(self, msg: JointState) -> bool:
        """Take a command message joint by joint; True if the driver accepted any of it."""
        if self.driver is None:
            return False
        if self.supervisor.source_check_due():
            self._check_command_source()
        clock = self.get_clock()
        stamp = Time.from_msg(msg.header.stamp, clock_type=clock.clock_type)
        return self.supervisor.command(msg.name, msg.effort, msg.position, msg.velocity,
                                       command_age(stamp.nanoseconds, clock.now().nanoseconds))

    def _check_command_source(self) -> None:
        """One publisher only on the command topic (`refuse_command_sources`)."""
        if not self.supervisor.source_check_wanted or self.count_publishers(COMMAND_TOPIC) <= 1:
            return
        if self.supervisor.refuse_command_sources(publisher_names(self, COMMAND_TOPIC)):
            self._publish_diag()

    def _on_estop(self, engaged: bool) -> None:
        self.bus.on_estop(engaged)

    def _on_zero(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Set every motor's zero at the current pose (`DriverSupervisor.zero`)."""
        outcome = self.bus.zero()
        response.success, response.message = outcome.ok, outcome.message
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """Clear a latched fault, or start what the e-stop refused (`DriverSupervisor.reset`)."""
        outcome = self.bus.reset()
        response.success, response.message = outcome.ok, outcome.message
        return response

    def _on_cycle(self) -> None:
        """The bus cycle: replies read and published at once, watchdogs, the writes left."""
        driver = self.driver
        if driver is None:
            return
        now = self.supervisor.note_cycle()
        before = driver.fault
        self._publish_states(self.supervisor.read(), self.get_clock().now().to_msg())
        self.supervisor.write_cycle(now)
        self.bus.log_new_fault(before)

    def _publish_states(self, fresh: Sequence[tuple[str, JointReading]], stamp: Any) -> None:
        self.bus.publish_states(fresh, stamp)

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        publishers = 0
        if self.driver is not None:
            self._check_command_source()
            publishers = self.count_publishers(COMMAND_TOPIC)
        arr.status.extend(self.bus.statuses(publishers))
        self._diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros can_driver`."""
    return run_node(CanDriverNode, args=args,
                    on_exit=lambda node: node.safe_stop())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())
