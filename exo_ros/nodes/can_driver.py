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

import time
from collections.abc import Mapping, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.canbus.driver import DriverFault, JointReading, MotorDriver
from exo_ros.canbus.supervisor import COMMAND_TOPIC, ESTOP_RECORD, DriverSupervisor, command_age
from exo_ros.device import Device
from exo_ros.diagnostics import estop_record
from exo_ros.nodes.can_driver_params import driver_params, optional_patient, supervisor_config
from exo_ros.nodes.clock import refuse_sim_time, steady_timer
from exo_ros.nodes.estop_input import EstopInput, diagnostic_status
from exo_ros.nodes.params import DeclaredParameters, ParamSpec
from exo_ros.nodes.patient_device import declare_device
from exo_ros.nodes.qos import STATE_QOS, publisher_names
from exo_ros.nodes.run import make_executor, run_node
from exo_ros.patient import Patient

__all__ = ["COMMAND_TOPIC", "CanDriverNode", "driver_params", "main"]


class CanDriverNode(LifecycleNode):
    """The slave leg's motors as a ROS 2 lifecycle node: wiring around `DriverSupervisor`."""

    NODE_NAME = "can_driver"
    #: Commands come from /slave/joint_commands (the composed exo_slave computes its own).
    commands_from_topic = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        refuse_sim_time(self)
        self.device: Device = declare_device(self)
        self.patient: Patient | None = self._declare_patient()
        self.params = DeclaredParameters(self, self._parameter_specs())
        self._timer = self._retry_timer = self._startup_timer = self._states_pub = None
        # From the start: the e-stop's state is reported while unconfigured too.
        self._diag_timer = steady_timer(self, 1.0 / self.params["diagnostics_rate_hz"],
                                        self._publish_diag)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        if self.commands_from_topic:
            self.create_subscription(JointState, COMMAND_TOPIC, self._on_command_arrival,
                                     STATE_QOS)
        # Silent from the start: the start-up wait decides (no message in it = refuse).
        self.estop_input = EstopInput(self, self._on_estop,
                                      self.params["estop.heartbeat_timeout"],
                                      first_message_grace=self.params["estop.startup_wait_s"],
                                      heartbeat_source=self.params["estop.heartbeat_source"])
        config = supervisor_config(self, self.device, self._driver_values())
        self.supervisor = DriverSupervisor(config, self.device, self.patient, self.estop_input,
                                           self.get_logger())
        self.create_service(Trigger, "~/zero", self._on_zero)
        self.create_service(Trigger, "~/reset", self._on_reset)
        if self.params["autostart"]:
            # Not here: before the first spin no /estop message can have arrived.
            self._startup_timer = steady_timer(self, 0.02, self._startup_step)
            self.get_logger().info(f"waiting up to {self.params['estop.startup_wait_s']:g} s "
                                   "for the /estop state before starting")

    def _declare_patient(self) -> Patient | None:
        """The patient file, optional here: without one the device's torque limits apply."""
        return optional_patient(self, self.device)

    def _parameter_specs(self) -> list[ParamSpec]:
        """This node's parameter table (the composed exo_slave declares a union)."""
        return driver_params(self.device.joints)

    def _driver_values(self) -> Mapping[str, Any]:
        """The driver's parameter values by their `driver_params` names."""
        return self.params.values

    @property
    def driver(self) -> MotorDriver | None:
        """The motors' driver while configured."""
        return self.supervisor.driver

    @property
    def autostart_refused(self) -> str:
        """Why the e-stop stopped the autostart ("" = it did not)."""
        return self.supervisor.autostart_refused

    def lifecycle_state(self) -> str:
        """The current lifecycle state label (unconfigured, inactive, active, ...)."""
        return self._state_machine.current_state[1]

    @property
    def startup_pending(self) -> bool:
        """The autostart still waits for the e-stop state (its first step has not run)."""
        return self.supervisor.waiting

    def complete_startup(self, timeout: float = 30.0) -> str:
        """Spin alone until the autostart has run (in-process sessions); the state after it."""
        executor = make_executor(False, self.context)
        executor.add_node(self)
        try:
            deadline = time.monotonic() + timeout
            while self.startup_pending and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.remove_node(self)
        return self.lifecycle_state()

    def _startup_step(self) -> None:
        self.supervisor.startup_step(self)
        self._sync_timers()

    def _autostart(self) -> None:
        self.supervisor.autostart(self)
        self._sync_timers()

    def _sync_timers(self) -> None:
        """The start-up wait's and the retry's timers, as the supervisor wants them."""
        if not self.supervisor.waiting and self._startup_timer is not None:
            self.destroy_timer(self._startup_timer)
            self._startup_timer = None
        if self.supervisor.retrying and self._retry_timer is None:
            self._retry_timer = steady_timer(self, self.params["autostart_retry_s"],
                                             self._autostart)
        elif not self.supervisor.retrying and self._retry_timer is not None:
            self.destroy_timer(self._retry_timer)
            self._retry_timer = None

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the bus and check every motor answers (→ inactive, or stay unconfigured)."""
        if not self.supervisor.configure():
            return TransitionCallbackReturn.FAILURE
        self._states_pub = self.create_publisher(JointState, "/slave/joint_states", STATE_QOS)
        self._timer = steady_timer(self, self.supervisor.config.period, self._on_cycle)
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enter motor mode and ramp in (→ active); refused while the e-stop is engaged."""
        if not self.supervisor.activate():
            return TransitionCallbackReturn.FAILURE
        self._publish_diag()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Zero torque, exit motor mode (→ inactive)."""
        if self.driver is not None:
            self.supervisor.deactivate()
            self._publish_diag()
        self.get_logger().info("inactive: zero torque, motor mode off")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Cleanup (→ unconfigured), shutdown (→ finalized), an exception in a transition
        (on_error): zero torque, exit motor mode, close the bus.
        """
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    on_shutdown = on_error = on_cleanup

    def _teardown(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = None
        if self._states_pub is not None:
            self.destroy_publisher(self._states_pub)
            self._states_pub = None
        self.supervisor.teardown()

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
        if not self.commands_from_topic or not self.supervisor.source_check_wanted or (
                self.count_publishers(COMMAND_TOPIC) <= 1):
            return
        if self.supervisor.refuse_command_sources(publisher_names(self, COMMAND_TOPIC)):
            self._publish_diag()

    def _on_estop(self, engaged: bool) -> None:
        """A press: the driver's controlled stop (`DriverSupervisor.on_estop`)."""
        self.supervisor.on_estop(engaged)
        self._sync_timers()

    def _on_zero(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Set every motor's zero at the current pose (`DriverSupervisor.zero`)."""
        outcome = self.supervisor.zero(self.lifecycle_state())
        response.success, response.message = outcome.ok, outcome.message
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """Clear a latched fault, or start what the e-stop refused (`DriverSupervisor.reset`)."""
        outcome = self.supervisor.reset(self)
        self._sync_timers()
        response.success, response.message = outcome.ok, outcome.message
        if outcome.ok:
            self._publish_diag()  # the controller ramps in from the measured pose on this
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
        self._log_new_fault(before)

    def _log_new_fault(self, before: DriverFault | None) -> None:
        if self.supervisor.log_new_fault(before):
            self._publish_diag()  # at once: the controller re-engages after it (DRIVER_STATUS)

    def _publish_states(self, fresh: Sequence[tuple[str, JointReading]], stamp: Any) -> None:
        """/slave/joint_states: only the joints with a reply since the last message."""
        if fresh and self._states_pub is not None:
            msg = JointState(name=[j for j, _ in fresh], position=[r.position for _, r in fresh],
                             velocity=[r.velocity for _, r in fresh],
                             effort=[r.effort for _, r in fresh])
            msg.header.stamp = stamp
            self._states_pub.publish(msg)

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.extend(self._driver_statuses())
        self._diag_pub.publish(arr)

    def _driver_statuses(self) -> list[DiagnosticStatus]:
        """The driver's diagnostics: bus, e-stop, one per motor (unconfigured: the e-stop)."""
        publishers = 0
        if self.driver is not None:
            self._check_command_source()
            publishers = self.count_publishers(COMMAND_TOPIC)
        estop = estop_record(self.estop_input.core, ESTOP_RECORD, time.monotonic())
        return [diagnostic_status(r) for r in self.supervisor.records(publishers, estop)]


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros can_driver`."""
    return run_node(CanDriverNode, args=args,
                    on_exit=lambda node: node.safe_stop())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())
