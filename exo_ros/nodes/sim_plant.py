"""`sim_plant`: the slave leg and its motors, simulated behind a real CAN bus.

Stands in for the hardware: `can_driver` talks to it exactly as to the AK motors (vcan0,
a virtual or a udp_multicast bus), each motor in its device-file firmware profile
(`motors.<joint>.firmware`: legacy or v3 framing), and the leg it moves is the patient model,
optionally heavier or lighter than the controller's (`plant.mass_scale`) so that model error
shows. Faults are
parameters that can be changed at run time (`ros2 param set /sim_plant fault.knee.drop_replies
true`), and so is a simulated patient's own torque (`patient_effort.*`, `exo_ros.sim.patient`:
passive, a fraction of what the master's motion needs, the same delayed, or a sine), which
copies /master/joint_states. Publishes the true state on /sim/joint_states, the patient's true
torque on /sim/patient_effort, and timing, traffic and faults on /diagnostics (1 Hz). It
refuses a bus that may carry real motors (anything but `virtual`, `udp_multicast` or a `vcan*`
channel: it would answer in their place) unless `allow_real_bus`. The node is wiring: the
plant, its faults, the patient and the records are `exo_ros.sim.runtime.SimPlantRuntime`'s, the
parameter table is `exo_ros.nodes.sim_plant_params`.

    ros2 run exo_ros sim_plant --ros-args -p bus.channel:=vcan0
        -p patient_file:=config/patients/subject2_65kg_170cm.yaml    (one line)
"""

from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import JointState

from exo_ros.canbus.bus import BusOpenError, open_bus
from exo_ros.device import Device
from exo_ros.model.frames import JointFrame
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.nodes.clock import steady_timer
from exo_ros.nodes.control_part import joint_values
from exo_ros.nodes.estop_input import diagnostic_status
from exo_ros.nodes.params import DeclaredParameters
from exo_ros.nodes.patient_device import declare_device, declare_patient, frame_ranges
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.nodes.run import run_node
from exo_ros.nodes.sim_plant_params import patient_params, plant_params
from exo_ros.patient import Patient
from exo_ros.schema import ConfigError
from exo_ros.sim.plant import rest_pose
from exo_ros.sim.runtime import (
    PASSIVE_RANGE,
    PlantConfig,
    SimPlantRuntime,
    is_simulated_bus,
    patient_settings,
)

# What tests, benches and exo_sim import from here (their home: sim_plant_params, sim.runtime).
__all__ = ["PASSIVE_RANGE", "SimPlantNode", "is_simulated_bus", "main", "patient_params",
           "patient_settings", "plant_params"]


class SimPlantNode(Node):
    """The simulated slave leg: emulated AK motors on the configured bus, RK4 at rate_hz; the
    wiring of a `SimPlantRuntime` (parameters, topics, timers, log lines).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_plant", **kwargs)
        try:
            self.device: Device = declare_device(self)
            self.patient: Patient = declare_patient(self, self.device.torque_limits(),
                                                    frame_ranges(self.device))
            joints = self.device.joints
            nominal = self.patient.joint_space_leg()
            self.params = DeclaredParameters(
                self, plant_params(joints, rest_pose(nominal, PASSIVE_RANGE)))
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            # rclpy checks type and range itself on declaration (-p rate_hz:=fast, :=3.0 for
            # plant.mass_scale, an unquoted y read as a bool): one line, not a traceback.
            raise ConfigError(f"node sim_plant: {exc}") from None
        v = self.params.values
        # The body, not the controller's identified corrections: a re-run meets the same leg.
        leg = JointSpaceLeg(self.patient.body_model().scaled(v["plant.mass_scale"]),
                            JointFrame(self.patient.thigh_pitch))
        bus_cfg = self.device.bus
        if not (v["allow_real_bus"] or is_simulated_bus(bus_cfg.interface, bus_cfg.channel)):
            raise ConfigError(
                f"node sim_plant: bus {bus_cfg.interface}:{bus_cfg.channel} may carry real "
                "motors and the plant would answer in their place: use bus.interface:=virtual "
                "or udp_multicast, or a vcan channel (bus.channel:=vcan0); -p "
                "allow_real_bus:=true only on a bench with no motors attached")
        try:
            self.bus = open_bus(bus_cfg.interface, bus_cfg.channel, bus_cfg.bitrate)
        except BusOpenError as exc:
            raise ConfigError(str(exc)) from None
        try:
            config = PlantConfig.from_values(v, joints, bus_cfg.interface, bus_cfg.channel)
            self.runtime = SimPlantRuntime(config, leg, self.device.motors, self.bus, v)
        except ValueError as exc:
            self.bus.shutdown()
            raise ConfigError(f"node sim_plant: {exc}") from None
        self.plant = self.runtime.plant
        self._intent_sub: Any = None
        self._subscribe_intent()
        self.params.on_change.append(self._on_change)
        self.joint_pub = self.create_publisher(JointState, "/sim/joint_states", STATE_QOS)
        self.patient_pub = self.create_publisher(JointState, "/sim/patient_effort", STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.step_timer = steady_timer(self, 1.0 / v["rate_hz"], self._tick)
        steady_timer(self, 1.0 / v["publish_rate_hz"], self._publish_state)
        steady_timer(self, 1.0, self._publish_diagnostics)
        settings = self.runtime.simulated_patient.settings
        self.get_logger().info(
            f"sim_plant on {bus_cfg.interface}:{bus_cfg.channel}, patient "
            f"{self.patient.id} (mass ×{v['plant.mass_scale']:g}), motors "
            + ", ".join(f"{j}=id {m.can_id} {m.spec.model} ({m.spec.firmware} firmware)"
                        for j, m in self.device.motors.items())
            + f", {v['rate_hz']:g} Hz"
            + (f", simulated patient {settings.kind.value}" if settings.active else ""))

    def _on_change(self, changed: dict[str, Any]) -> None:
        lines = self.runtime.apply(changed, self.params.values)
        self._subscribe_intent()
        logger = self.get_logger()
        for severity, text in lines:
            getattr(logger, severity)(text)

    def _tick(self) -> None:
        """One step of the real-time loop (`SimPlantRuntime.tick`); a diverged plant stops."""
        failed = self.runtime.tick()
        if failed:
            self.step_timer.cancel()
            self.get_logger().error(f"plant stopped: {failed}")

    def _publish_state(self) -> None:
        s = self.plant.state
        msg = JointState()
        stamp = self.get_clock().now().to_msg()
        msg.header.stamp = stamp
        msg.name = list(JOINT_NAMES)
        msg.position = list(s.position)
        msg.velocity = list(s.velocity)
        msg.effort = list(s.effort)
        self.joint_pub.publish(msg)
        joined = self.runtime.join_patient(s.time)
        if joined:
            self.get_logger().info(joined)
        truth = JointState()
        truth.header.stamp = stamp
        truth.name = list(JOINT_NAMES)
        truth.effort = list(self.runtime.patient_torque())
        self.patient_pub.publish(truth)

    def _subscribe_intent(self) -> None:
        """Listen to the master once a kind needs its motion (then for good: cheap)."""
        if self._intent_sub is None and self.runtime.needs_intent:
            self._intent_sub = self.create_subscription(
                JointState, "/master/joint_states", self._on_master, STATE_QOS)

    def _on_master(self, msg: JointState) -> None:
        values = joint_values(msg)
        if values is not None:
            self.runtime.take_intent(time.monotonic(), *values)

    def _publish_diagnostics(self) -> None:
        msg = DiagnosticArray()
        msg.status = [diagnostic_status(r) for r in self.runtime.diagnostics()]
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def close(self) -> None:
        """Release the bus (the motors are simulated: nothing else to stop); safe to call twice."""
        self.runtime.close()


def _close(node: Node) -> None:
    if isinstance(node, SimPlantNode):
        node.close()


def main(args: list[str] | None = None) -> int:
    """Console script `sim_plant`."""
    return run_node(SimPlantNode, args=args, on_exit=_close)


if __name__ == "__main__":
    raise SystemExit(main())
