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
(`exo_ros.nodes.exo_slave_params`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from exo_ros.canbus.driver import DriverState, JointReading
from exo_ros.canbus.supervisor import COMMAND_TOPIC, DriverSupervisor, driver_config
from exo_ros.device import Device
from exo_ros.nodes.can_driver_params import supervisor_config
from exo_ros.nodes.clock import refuse_sim_time, steady_timer
from exo_ros.nodes.control_part import ControlPart, control_model
from exo_ros.nodes.driver_part import DriverFacade, DriverPart
from exo_ros.nodes.estop_input import EstopInput
from exo_ros.nodes.exo_slave_params import driver_values, slave_params
from exo_ros.nodes.params import DeclaredParameters
from exo_ros.nodes.patient_device import declare_device, declare_patient, frame_ranges
from exo_ros.nodes.run import run_node
from exo_ros.patient import Patient
from exo_ros.publish_rate import MonitorDecimator, decimation
from exo_ros.schema import ConfigError
from exo_ros.slave_cycle import SlaveCycle


class ExoSlaveNode(DriverFacade, LifecycleNode):
    """exo_controller's law in can_driver's bus cycle: one process, one loop.

    Composed, not inherited: a `DriverPart` (the supervisor's wiring, as in can_driver) and a
    `ControlPart` (the controller runtime's, as in exo_controller), joined by the ROS-free
    `SlaveCycle` that this node's bus cycle steps.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("exo_slave", **kwargs)
        refuse_sim_time(self)
        self.device: Device = declare_device(self)
        motor_limits = self.device.torque_limits()
        # Required here: the controller's model is the patient's.
        self.patient: Patient = declare_patient(self, motor_limits, frame_ranges(self.device))
        # The kd check of the table needs the inertia and the period.
        self.control_model = control_model(self, self.patient)
        self.params = p = DeclaredParameters(self, slave_params(
            self.device.joints, self.control_model.kd_reason))
        self.slave_cycle: SlaveCycle | None = None
        self.monitor: MonitorDecimator[Any] | None = None
        # From the start: the e-stop's state is reported while unconfigured too.
        self._diag_timer = steady_timer(self, 1.0 / p["diagnostics_rate_hz"],
                                        self._publish_diag)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # Silent from the start: the start-up wait decides (no message in it = refuse).
        self.estop_input = EstopInput(self, self._on_estop, p["estop.heartbeat_timeout"],
                                      first_message_grace=p["estop.startup_wait_s"],
                                      heartbeat_source=p["estop.heartbeat_source"])
        values = driver_values(p.values, self.device.joints)
        self.supervisor = DriverSupervisor(supervisor_config(self, self.device, values),
                                           self.device, self.patient, self.estop_input,
                                           self.get_logger())
        self.create_service(Trigger, "~/zero", self._on_zero)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.bus = DriverPart(self, self.supervisor, self.estop_input,
                              autostart=p["autostart"],
                              startup_wait_s=p["estop.startup_wait_s"],
                              retry_s=p["autostart_retry_s"], publish_diag=self._publish_diag,
                              on_cycle=self._on_cycle)
        try:  # shared stop_time: the driver's stop_support_time must stay below it
            driver_config(values)
        except ValueError as exc:
            raise ConfigError(f"node {self.get_name()}: parameter {exc}") from None
        self.control = ControlPart(self, p, self.patient, self.control_model, motor_limits,
                                   slave_from_topic=False)
        self.runtime = self.control.runtime
        self.control.subscribe_master(self._on_master)
        self.control.attach_estop(self.estop_input)


    @property
    def cmd_pub(self) -> Any:
        """/slave/joint_commands' publisher (the record of what each cycle commanded)."""
        return self.control.cmd_pub


    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """can_driver's configure; then the loop around its driver."""
        if not self.bus.configure():
            return TransitionCallbackReturn.FAILURE
        driver, runtime = self.driver, self.runtime
        if driver is not None:
            self.slave_cycle = SlaveCycle(driver, runtime.core, runtime.master, runtime.slave)
            self.monitor = MonitorDecimator(decimation(self.params["rate_hz"],
                                                       self.params["publish_rate_hz"]))
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Cleanup, shutdown, on_error: the loop gone; zero torque, exit, close the bus."""
        self.slave_cycle = None
        self.bus.teardown()
        return TransitionCallbackReturn.SUCCESS

    on_shutdown = on_error = on_cleanup

    def safe_stop(self) -> None:
        """Every exit path: the supervisor's safe stop (`DriverSupervisor.safe_stop`)."""
        self.supervisor.safe_stop()

    def fault_names(self) -> str:
        """The controller's latched faults as text (for tests and the session runner)."""
        return self.control.fault_names()

    def _on_master(self, msg: JointState) -> None:
        self.control.on_master(msg)

    def _on_cycle(self) -> None:
        """One cycle: replies read, the tick, frames written; then the topics."""
        cycle, driver, monitor = self.slave_cycle, self.driver, self.monitor
        if cycle is None or driver is None or monitor is None:
            return
        now = self.supervisor.note_cycle()
        stamp = self.get_clock().now()
        before = driver.fault
        self.runtime.before_tick(now, time.time())
        # The edge, not the level: a press released before this cycle still latches it.
        result = cycle.step(now, self.estop_input.take_engaged(),
                            stamp=stamp.nanoseconds * 1e-9)
        self.runtime.set_driver(result.driver_ok, "" if result.driver_ok else (
            f"{driver.state.value} {driver.fault.name}" if driver.fault else driver.state.value))
        self.runtime.after_tick(now, result.tick)
        self.bus.log_new_fault(before)
        due = monitor.offer(stamp, result.fresh, self.runtime.participation_estimate()
                            if result.sample_updated else None)
        if due is not None:  # every n-th cycle (publish_rate_hz), the newest since the last
            if due.states:
                self._publish_states(due.states, due.states_stamp.to_msg())
            self.control.publish_command(result.tick, stamp.to_msg())
            if due.effort is not None:
                self.control.publish_effort(due.effort, due.effort_stamp.to_msg())

    def _publish_states(self, fresh: Sequence[tuple[str, JointReading]], stamp: Any) -> None:
        self.bus.publish_states(fresh, stamp)

    def _on_estop(self, engaged: bool) -> None:
        """The one e-stop input: the controller's controlled stop and the driver's."""
        self.control.on_estop(engaged)
        self.bus.on_estop(engaged)

    def _on_zero(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Set every motor's zero at the current pose (`DriverSupervisor.zero`)."""
        outcome = self.bus.zero()
        response.success, response.message = outcome.ok, outcome.message
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """One ~/reset for both: the controller's latched faults, then the driver's fault
        (or the start the e-stop refused), each as its own node's ~/reset does.
        """
        ok, message = self.control.reset()
        driver = self.driver
        if self.autostart_refused or (driver is not None and driver.state is DriverState.FAULT):
            answer = self.bus.reset()
            ok, message = ok and answer.ok, f"controller: {message}; driver: " \
                f"{answer.message}"
        else:
            message = f"controller: {message}; driver: no fault"
        response.success, response.message = ok, message
        return response

    def _publish_diag(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.extend(self.control.statuses(time.monotonic()))
        publishers = self.count_publishers(COMMAND_TOPIC) if self.driver is not None else 0
        arr.status.extend(self.bus.statuses(publishers))
        self._diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    """`ros2 run exo_ros exo_slave`."""
    # attr-defined: run_node hands on_exit the node as a plain Node; it is this ExoSlaveNode.
    return run_node(ExoSlaveNode, args=args,
                    on_exit=lambda node: node.safe_stop())  # type: ignore[attr-defined]


if __name__ == "__main__":
    raise SystemExit(main())
