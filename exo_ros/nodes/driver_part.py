"""The driver's ROS wiring, composed into a lifecycle node: `can_driver` and `exo_slave` each
hold one `DriverPart` around their `DriverSupervisor` (which owns the policy).

What it wires: the autostart's start-up wait and retry timers (as the supervisor wants them),
the bus cycle's steady timer and /slave/joint_states while configured, the lifecycle
transitions, ~/zero, and the supervisor's records as DiagnosticStatus. The host keeps what
differs: its parameter table, where the commands come from, its ~/reset and its cycle.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.timer import Timer
from sensor_msgs.msg import JointState

from exo_ros.canbus.diagnostic_keys import ESTOP_RECORD
from exo_ros.canbus.driver import DriverFault, JointReading, MotorDriver
from exo_ros.canbus.supervisor import DriverSupervisor, Outcome
from exo_ros.diagnostics import estop_record
from exo_ros.nodes.clock import steady_timer
from exo_ros.nodes.estop_input import EstopInput, diagnostic_status
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.nodes.run import make_executor

__all__ = ["DriverFacade", "DriverPart", "lifecycle_state"]


def lifecycle_state(node: LifecycleNode) -> str:
    """The node's current lifecycle state label (unconfigured, inactive, active, ...)."""
    return node._state_machine.current_state[1]


class DriverPart:
    """A `DriverSupervisor` wired to its host lifecycle node.

    `publish_diag` is the host's /diagnostics publication (its statuses are more than the
    driver's in exo_slave), called at once on each change the controller must see; `on_cycle`
    is the host's bus cycle, run by a steady timer at the driver's period while configured.
    """

    def __init__(self, node: LifecycleNode, supervisor: DriverSupervisor,
                 estop_input: EstopInput, *, autostart: bool, startup_wait_s: float,
                 retry_s: float, publish_diag: Callable[[], None],
                 on_cycle: Callable[[], None]) -> None:
        self.node = node
        self.supervisor = supervisor
        self.estop_input = estop_input
        self._publish_diag = publish_diag
        self._on_cycle = on_cycle
        self._retry_s = retry_s
        self._timer: Timer | None = None
        self._retry_timer: Timer | None = None
        self._startup_timer: Timer | None = None
        self.states_pub: Any = None
        if autostart:
            # Not in the host's __init__: before the first spin no /estop message can have
            # arrived.
            self._startup_timer = steady_timer(node, 0.02, self.startup_step)
            node.get_logger().info(f"waiting up to {startup_wait_s:g} s for the /estop state "
                                   "before starting")

    @property
    def driver(self) -> MotorDriver | None:
        """The motors' driver while configured."""
        return self.supervisor.driver

    def complete_startup(self, timeout: float = 30.0) -> str:
        """Spin the host alone until the autostart has run (in-process sessions); the
        lifecycle state after it.
        """
        node = self.node
        executor = make_executor(False, node.context)
        executor.add_node(node)
        try:
            deadline = time.monotonic() + timeout
            while self.supervisor.waiting and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.remove_node(node)
        return lifecycle_state(node)

    def startup_step(self) -> None:
        """The start-up wait's tick (`DriverSupervisor.startup_step`)."""
        self.supervisor.startup_step(self.node)
        self.sync_timers()

    def autostart(self) -> None:
        """The retry's tick (`DriverSupervisor.autostart`)."""
        self.supervisor.autostart(self.node)
        self.sync_timers()

    def sync_timers(self) -> None:
        """The start-up wait's and the retry's timers, as the supervisor wants them."""
        node = self.node
        if not self.supervisor.waiting and self._startup_timer is not None:
            node.destroy_timer(self._startup_timer)
            self._startup_timer = None
        if self.supervisor.retrying and self._retry_timer is None:
            self._retry_timer = steady_timer(node, self._retry_s, self.autostart)
        elif not self.supervisor.retrying and self._retry_timer is not None:
            node.destroy_timer(self._retry_timer)
            self._retry_timer = None

    def configure(self) -> bool:
        """Open the bus and check every motor answers; then /slave/joint_states and the cycle."""
        if not self.supervisor.configure():
            return False
        self.states_pub = self.node.create_publisher(JointState, "/slave/joint_states",
                                                     STATE_QOS)
        self._timer = steady_timer(self.node, self.supervisor.config.period, self._on_cycle)
        return True

    def activate(self) -> bool:
        """Enter motor mode and ramp in; refused while the e-stop is engaged."""
        if not self.supervisor.activate():
            return False
        self._publish_diag()
        return True

    def deactivate(self) -> None:
        """Zero torque, exit motor mode."""
        if self.driver is not None:
            self.supervisor.deactivate()
            self._publish_diag()
        self.node.get_logger().info("inactive: zero torque, motor mode off")

    def teardown(self) -> None:
        """The cycle and /slave/joint_states gone; zero torque, exit motor mode, close."""
        node = self.node
        if self._timer is not None:
            node.destroy_timer(self._timer)
        self._timer = None
        if self.states_pub is not None:
            node.destroy_publisher(self.states_pub)
            self.states_pub = None
        self.supervisor.teardown()

    def on_estop(self, engaged: bool) -> None:
        """A press: the driver's controlled stop (`DriverSupervisor.on_estop`)."""
        self.supervisor.on_estop(engaged)
        self.sync_timers()

    def zero(self) -> Outcome:
        """Every motor's zero at the current pose (`DriverSupervisor.zero`)."""
        return self.supervisor.zero(lifecycle_state(self.node))

    def reset(self) -> Outcome:
        """Clear a latched fault, or start what the e-stop refused (`DriverSupervisor.reset`)."""
        outcome = self.supervisor.reset(self.node)
        self.sync_timers()
        if outcome.ok:
            self._publish_diag()  # the controller ramps in from the measured pose on this
        return outcome

    def log_new_fault(self, before: DriverFault | None) -> None:
        """A fault latched this cycle: logged, and /diagnostics at once (the controller
        re-engages after it: DRIVER_STATUS).
        """
        if self.supervisor.log_new_fault(before):
            self._publish_diag()

    def publish_states(self, fresh: Sequence[tuple[str, JointReading]], stamp: Any) -> None:
        """/slave/joint_states: only the joints with a reply since the last message."""
        if fresh and self.states_pub is not None:
            msg = JointState(name=[j for j, _ in fresh], position=[r.position for _, r in fresh],
                             velocity=[r.velocity for _, r in fresh],
                             effort=[r.effort for _, r in fresh])
            msg.header.stamp = stamp
            self.states_pub.publish(msg)

    def statuses(self, command_publishers: int) -> list[DiagnosticStatus]:
        """The driver's diagnostics: bus, e-stop, one per motor (unconfigured: the e-stop)."""
        estop = estop_record(self.estop_input.core, ESTOP_RECORD, time.monotonic())
        return [diagnostic_status(r)
                for r in self.supervisor.records(command_publishers, estop)]


class DriverFacade:
    """What a node holding a `DriverPart` shows of it, and its activate / deactivate transitions
    (can_driver and exo_slave alike; mixed in before LifecycleNode): the
    in-process sessions and the tests read these on the node. The node sets `supervisor`
    and `bus`.
    """

    supervisor: DriverSupervisor
    bus: DriverPart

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
        return lifecycle_state(self)  # mixed into a LifecycleNode

    @property
    def startup_pending(self) -> bool:
        """The autostart still waits for the e-stop state (its first step has not run)."""
        return self.supervisor.waiting

    def complete_startup(self, timeout: float = 30.0) -> str:
        """Spin alone until the autostart has run (in-process sessions); the state after it."""
        return self.bus.complete_startup(timeout)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enter motor mode and ramp in (→ active); refused while the e-stop is engaged."""
        if not self.bus.activate():
            return TransitionCallbackReturn.FAILURE
        return super().on_activate(state)  # LifecycleNode's

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Zero torque, exit motor mode (→ inactive)."""
        self.bus.deactivate()
        return super().on_deactivate(state)  # LifecycleNode's
