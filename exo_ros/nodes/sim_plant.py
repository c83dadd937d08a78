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
channel: it would answer in their place) unless `allow_real_bus`.

    ros2 run exo_ros sim_plant --ros-args -p bus.channel:=vcan0
        -p patient_file:=config/patients/subject2_65kg_170cm.yaml    (one line)
"""

from __future__ import annotations

import math
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import JointState

from exo_ros.canbus.bus import BusOpenError, open_bus
from exo_ros.control.tick import LatestJointState
from exo_ros.device import Device
from exo_ros.model.frames import JointFrame
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.nodes.clock import steady_timer
from exo_ros.nodes.exo_controller import take_joints
from exo_ros.nodes.params import DeclaredParameters, ParamSpec
from exo_ros.nodes.patient_device import declare_device, declare_patient, frame_ranges
from exo_ros.nodes.qos import STATE_QOS
from exo_ros.nodes.run import run_node
from exo_ros.patient import Patient
from exo_ros.schema import ConfigError
from exo_ros.sim.patient import (
    MAX_DELAY,
    MAX_PATIENT_TORQUE,
    PatientKind,
    PatientSettings,
    SimulatedPatient,
)
from exo_ros.sim.plant import PlantDivergedError, SimulatedPlant, rest_pose

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
#: Fault parameters per joint: name suffix -> SimulatedPlant.set_fault keyword.
FAULTS = ("drop_replies", "freeze_encoder", "temperature_c", "error_code", "latency_s",
          "reply_dlc")


def _dlc(value: Any) -> str:
    return "" if value in (6, 8) else f"reply_dlc must be 6 or 8, got {value!r}"


#: Passive (anatomical) range per joint, rad: knee −5°..150°, ankle −42°..+25°. The ankle's
#: stops lie inside exo_controller's RANGE fault (the patient's −40°..20° ± 10°): a simulated
#: foot that swings or drops onto its stop (and sags or bounces a few degrees into it) is a
#: passive pose, not a lost zero, and must not latch a fault.
PASSIVE_RANGE = {"knee": (math.radians(-5.0), math.radians(150.0)),
                 "ankle": (math.radians(-42.0), math.radians(25.0))}
#: Upper bounds of the simulated patient's per-joint settings (knee, ankle), as PatientSettings
#: accepts them: stiffness N·m/rad, damping N·m·s/rad, amplitude N·m.
PATIENT_BOUNDS = {"stiffness": (200.0, 100.0), "damping": (20.0, 5.0),
                  "amplitude": MAX_PATIENT_TORQUE}
#: Kinds that copy the master's motion (they need /master/joint_states).
INTENT_KINDS = (PatientKind.FRACTION, PatientKind.DELAYED)


def is_simulated_bus(interface: str, channel: str) -> bool:
    """A bus no real motor can be on: python-can virtual, udp_multicast, or a vcan channel."""
    return interface in ("virtual", "udp_multicast") or channel.startswith("vcan")


def plant_params(joints: tuple[str, ...], rest: tuple[float, float]) -> list[ParamSpec]:
    """The node's parameter table; descriptions are the documentation (`ros2 param describe`)."""
    specs = [
        ParamSpec("allow_real_bus", False, "answer as the motors on a bus that may carry real "
                  "ones (anything but virtual, udp_multicast or a vcan* channel): a bench with "
                  "no motors attached only", read_only=True),
        ParamSpec("rate_hz", 1000.0, "physics step and bus polling rate (dt = 1/rate_hz), Hz",
                  (50.0, 5000.0), read_only=True),
        ParamSpec("publish_rate_hz", 100.0, "rate of /sim/joint_states, Hz", (1.0, 1000.0),
                  read_only=True),
        ParamSpec("plant.mass_scale", 1.0, "plant masses and inertias / the patient file's: "
                  "model error against the controller", (0.5, 2.0), read_only=True),
        ParamSpec("plant.initial_knee", rest[0], "initial knee flexion, rad (default: "
                  "the leg at rest with zero torque)", (-math.pi, 1.5 * math.pi),
                  read_only=True),
        ParamSpec("plant.initial_ankle", rest[1], "initial ankle dorsiflexion, rad (default: "
                  "the relaxed foot on its passive stop, about −43°)", (-math.pi, math.pi),
                  read_only=True),
        ParamSpec("plant.encoder_noise_std", 0.0, "Gaussian noise on the reported position, "
                  "motor rad (std)", (0.0, 0.1), read_only=True),
        ParamSpec("plant.seed", 0, "seed of the encoder noise", (0, 2**31 - 1), read_only=True),
        ParamSpec("plant.coulomb_velocity", 0.05, "tanh smoothing velocity of the Coulomb "
                  "friction, rad/s (raised if needed for stability)", (1e-4, 1.0),
                  read_only=True),
        ParamSpec("plant.max_catch_up", 50, "most steps run in one timer callback after a "
                  "stall; the rest are skipped and counted", (1, 1000), read_only=True),
        ParamSpec("plant.latency_s", 0.0, "bus latency added to every reply, s (dynamic; "
                  "resolution 1/rate_hz)", (0.0, 0.5), dynamic=True),
    ]
    specs.append(ParamSpec("plant.passive_limits", True, "model the joints' anatomical stops "
                           "(plant.passive_min/max.<joint>): a relaxed foot hangs plantarflexed, "
                           "not in line with the shank", read_only=True))
    for joint in joints:
        specs.append(ParamSpec(f"plant.coulomb_friction.{joint}", 0.0,
                               f"{joint} Coulomb friction, N·m (smoothed)", (0.0, 10.0),
                               read_only=True))
        lo, hi = PASSIVE_RANGE[joint]
        specs += [
            ParamSpec(f"plant.passive_min.{joint}", lo, f"{joint} anatomical stop, rad",
                      (-math.pi, math.pi), read_only=True),
            ParamSpec(f"plant.passive_max.{joint}", hi, f"{joint} anatomical stop, rad",
                      (-math.pi, math.pi), read_only=True),
        ]
    specs += patient_params()
    for joint in joints:
        p = f"fault.{joint}."
        specs += [
            ParamSpec(p + "drop_replies", False, f"{joint} motor obeys but never replies",
                      dynamic=True),
            ParamSpec(p + "freeze_encoder", False, f"{joint} encoder stuck at its last "
                      "reading (the firmware's law sees the stale angle too)", dynamic=True),
            ParamSpec(p + "temperature_c", -1.0, f"{joint} reported temperature, °C; "
                      "negative = the thermal model", (-1.0, 250.0), dynamic=True),
            ParamSpec(p + "error_code", 0, f"{joint} error byte in replies (0 none, 1 over-"
                      "temperature, 2 over-current, ... 5 encoder); fatal codes remove torque",
                      (0, 255), dynamic=True),
            ParamSpec(p + "latency_s", 0.0, f"{joint} extra reply latency, s", (0.0, 0.5),
                      dynamic=True),
            ParamSpec(p + "reply_dlc", 8, f"{joint} reply length: 8, or 6 (legacy firmware "
                      "without temperature and error bytes; V3 replies are always 8)", (6, 8),
                      dynamic=True, check=_dlc),
        ]
    return specs


def patient_params() -> list[ParamSpec]:
    """The simulated patient's parameters (all settable at run time)."""
    p = "patient_effort."
    specs = [
        ParamSpec(p + "kind", "passive", "the simulated patient's own torque: passive (none), "
                  "fraction (of what the master's motion needs on this leg), delayed (the same, "
                  "delay_s late), sine (amplitude.<joint> at frequency_hz)",
                  choices=tuple(k.value for k in PatientKind), dynamic=True),
        ParamSpec(p + "fraction", 0.0, "fraction / delayed: share of the torque the master's "
                  "motion needs (inverse dynamics of this leg)", (0.0, 1.5), dynamic=True),
        ParamSpec(p + "delay_s", 0.0, "delayed: how late the patient copies the master, s",
                  (0.0, MAX_DELAY), dynamic=True),
        ParamSpec(p + "frequency_hz", 0.5, "sine: frequency, Hz", (0.01, 5.0), dynamic=True),
        ParamSpec(p + "start_after_s", 3.0, "the patient pushes only once both motors have "
                  "been in motor mode this long, s (a sine at its next zero crossing): a leg "
                  "swung before the device holds it fails the driver's start-up checks",
                  (0.0, 600.0), dynamic=True),
    ]
    what = {"stiffness": ("fraction / delayed: pull towards the master's pose", "N·m/rad"),
            "damping": ("fraction / delayed: pull towards the master's velocity", "N·m·s/rad"),
            "amplitude": ("sine: amplitude", "N·m")}
    for name, (text, unit) in what.items():
        for i, joint in enumerate(JOINT_NAMES):
            specs.append(ParamSpec(f"{p}{name}.{joint}", 0.0, f"{text}, {joint}, {unit}",
                                   (0.0, PATIENT_BOUNDS[name][i]), dynamic=True))
    return specs


def patient_settings(values: dict[str, Any]) -> PatientSettings:
    """PatientSettings from the `patient_effort.*` parameter values."""
    p = "patient_effort."

    def pair(name: str) -> tuple[float, float]:
        return values[f"{p}{name}.knee"], values[f"{p}{name}.ankle"]

    return PatientSettings(
        kind=values[p + "kind"], fraction=values[p + "fraction"],
        delay_s=values[p + "delay_s"], stiffness=pair("stiffness"), damping=pair("damping"),
        amplitude=pair("amplitude"), frequency_hz=values[p + "frequency_hz"])


class SimPlantNode(Node):
    """The simulated slave leg: emulated AK motors on the configured bus, RK4 at rate_hz."""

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
            self.plant = SimulatedPlant(
                leg, self.device.motors, self.bus, dt=1.0 / v["rate_hz"],
                initial_position=(v["plant.initial_knee"], v["plant.initial_ankle"]),
                coulomb_friction={j: v[f"plant.coulomb_friction.{j}"] for j in joints},
                coulomb_velocity=v["plant.coulomb_velocity"],
                encoder_noise_std=v["plant.encoder_noise_std"], seed=v["plant.seed"],
                latency_s=v["plant.latency_s"], max_catch_up=v["plant.max_catch_up"],
                passive_limits={j: (v[f"plant.passive_min.{j}"], v[f"plant.passive_max.{j}"])
                                for j in joints} if v["plant.passive_limits"] else None)
        except ValueError as exc:
            self.bus.shutdown()
            raise ConfigError(f"node sim_plant: {exc}") from None
        for joint in joints:
            self._apply_faults(joint, v)
        try:
            settings = patient_settings(v)
        except ValueError as exc:
            self.plant.close()
            raise ConfigError(f"node sim_plant: {exc}") from None
        # The patient knows their own (the plant's) leg; it joins the plant once the device
        # holds the leg (`_join_patient`), until then the plant has none.
        self.simulated_patient = SimulatedPatient(leg, settings)
        self.patient_joined = False
        self._motor_mode_since = math.inf
        self._sine_sign = 0.0
        self._intent = LatestJointState()
        self._intent_sub: Any = None
        self._subscribe_intent()
        self.params.on_change.append(self._on_change)
        self._failed: str | None = None
        self._cost_sum = 0.0
        self._cost_max = 0.0
        self._ticks = 0
        # The longest wait between two ticks in a diagnostics window: how long the motors'
        # stand-in was held off (a driver's reply watchdog sees it as silent motors).
        self._last_tick: float | None = None
        self._gap_max = 0.0
        self._window: tuple[float, int, int, int] | None = None  # time, steps, overruns, skipped
        self.joint_pub = self.create_publisher(JointState, "/sim/joint_states", STATE_QOS)
        self.patient_pub = self.create_publisher(JointState, "/sim/patient_effort", STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.step_timer = steady_timer(self, 1.0 / v["rate_hz"], self._tick)
        steady_timer(self, 1.0 / v["publish_rate_hz"], self._publish_state)
        steady_timer(self, 1.0, self._publish_diagnostics)
        self.get_logger().info(
            f"sim_plant on {bus_cfg.interface}:{bus_cfg.channel}, patient "
            f"{self.patient.id} (mass ×{v['plant.mass_scale']:g}), motors "
            + ", ".join(f"{j}=id {m.can_id} {m.spec.model} ({m.spec.firmware} firmware)"
                        for j, m in self.device.motors.items())
            + f", {v['rate_hz']:g} Hz"
            + (f", simulated patient {settings.kind.value}" if settings.active else ""))

    # ----- parameters ---------------------------------------------------------------------

    def _apply_faults(self, joint: str, values: dict[str, Any]) -> None:
        p = f"fault.{joint}."
        self.plant.set_fault(joint, **{name: values[p + name] for name in FAULTS})

    def _on_change(self, changed: dict[str, Any]) -> None:
        if any(name.startswith("patient_effort.") for name in changed):
            try:
                self.simulated_patient.settings = patient_settings(self.params.values)
            except ValueError as exc:  # each value is in range; kept for a future rule
                self.get_logger().error(f"simulated patient unchanged: {exc}")
                return
            self._subscribe_intent()
            self._attach_patient()
            self.get_logger().info(f"simulated patient: {self.simulated_patient.settings}")
            changed = {k: val for k, val in changed.items()
                       if not k.startswith("patient_effort.")}
            if not changed:
                return
        if "plant.latency_s" in changed:
            self.plant.latency_s = changed["plant.latency_s"]
        for joint in {name.split(".")[1] for name in changed if name.startswith("fault.")}:
            self._apply_faults(joint, self.params.values)
        self.get_logger().warn(f"fault injection changed: {changed}; active: "
                               f"{self.plant.active_faults() or 'none'}")

    # ----- the real-time loop -------------------------------------------------------------

    def _tick(self) -> None:
        """One timer callback: frames first, then the due steps, then frames again.

        Replies carry the last step's state; the second pass answers frames that arrived while
        stepping and sends replies whose latency ran out.
        """
        if self._failed:
            return
        start = time.perf_counter()
        plant = self.plant
        now = time.monotonic()
        if self._last_tick is not None and now - self._last_tick > self._gap_max:
            self._gap_max = now - self._last_tick
        self._last_tick = now
        plant.process_frames(now)
        try:
            stepped = plant.advance(now)
        except PlantDivergedError as exc:
            self._failed = str(exc)
            self.step_timer.cancel()
            self.get_logger().error(f"plant stopped: {exc}")
            return
        if stepped or plant.pending_replies:
            plant.process_frames(time.monotonic())
        cost = time.perf_counter() - start
        self._cost_sum += cost
        self._ticks += 1
        if cost > self._cost_max:
            self._cost_max = cost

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
        if not self.patient_joined:
            self._join_patient(s.time)
        truth = JointState()
        truth.header.stamp = stamp
        truth.name = list(JOINT_NAMES)
        # Zero while the plant has no patient (not joined yet, or passive).
        truth.effort = list(self.simulated_patient.last_torque) if self.plant.patient is not None \
            else [0.0, 0.0]
        self.patient_pub.publish(truth)

    # ----- the simulated patient ----------------------------------------------------------

    def _subscribe_intent(self) -> None:
        """Listen to the master once a kind needs its motion (then for good: cheap)."""
        if self._intent_sub is None and self.simulated_patient.settings.kind in INTENT_KINDS:
            self._intent_sub = self.create_subscription(
                JointState, "/master/joint_states", self._on_master, STATE_QOS)

    def _on_master(self, msg: JointState) -> None:
        """The master's sample is the patient's intent, at the plant's clock on receipt; its
        acceleration is estimated from the stamped velocities (LatestJointState).
        """
        sample = self._intent
        if take_joints(sample, msg, time.monotonic()):
            self.simulated_patient.set_intent(self.plant.state.time, sample.position,
                                              sample.velocity, sample.acceleration)

    def _join_patient(self, plant_time: float) -> None:
        """Let the patient push once both motors have been in motor mode `start_after_s`
        (a sine at its next zero crossing, so its torque starts without a step).
        """
        now = time.monotonic()
        if not all(e.motor_mode for e in self.plant.emulators.values()):
            self._motor_mode_since = math.inf
            return
        self._motor_mode_since = min(self._motor_mode_since, now)
        if now - self._motor_mode_since < self.params["patient_effort.start_after_s"]:
            return
        settings = self.simulated_patient.settings
        if settings.kind == PatientKind.SINE:
            sign = math.copysign(1.0, math.sin(2.0 * math.pi * settings.frequency_hz
                                               * plant_time))
            crossed = self._sine_sign != 0.0 and sign != self._sine_sign
            self._sine_sign = sign
            if not crossed:
                return
        self.patient_joined = True
        self._attach_patient()
        if settings.active:
            self.get_logger().info(f"simulated patient joins: {settings}")

    def _attach_patient(self) -> None:
        """The plant adds the patient's torque once joined; a passive one is not evaluated."""
        active = self.patient_joined and self.simulated_patient.settings.kind != PatientKind.PASSIVE
        self.plant.patient = self.simulated_patient if active else None

    # ----- diagnostics --------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        plant = self.plant
        sched = plant.scheduler
        last = self._window or (now - sched.elapsed(now), 0, 0, 0)
        span = max(now - last[0], 1e-9)
        rate = (sched.steps - last[1]) / span
        new_overruns = sched.overruns - last[2]
        new_skipped = sched.skipped - last[3]
        self._window = (now, sched.steps, sched.overruns, sched.skipped)
        target = 1.0 / plant.dt
        mean_us = 1e6 * self._cost_sum / self._ticks if self._ticks else 0.0
        max_us = 1e6 * self._cost_max
        gap_ms = 1e3 * self._gap_max
        self._cost_sum = self._cost_max = self._gap_max = 0.0
        self._ticks = 0

        timing = DiagnosticStatus(name="sim_plant: timing", hardware_id="sim_plant")
        timing.values = _kv(
            step_rate_hz=f"{rate:.1f}", target_rate_hz=f"{target:g}",
            real_time_factor=f"{rate / target:.4f}",
            real_time_factor_total=f"{sched.real_time_factor(now):.4f}",
            steps=sched.steps, late_steps=sched.late, skipped_steps=sched.skipped,
            overruns=sched.overruns, overruns_last_window=new_overruns,
            tick_cost_mean_us=f"{mean_us:.1f}", tick_cost_max_us=f"{max_us:.1f}",
            tick_gap_max_ms=f"{gap_ms:.1f}",
            plant_time_s=f"{plant.state.time:.3f}")
        if self._failed:
            timing.level, timing.message = ERROR, self._failed
        elif rate < 0.95 * target or new_skipped:
            timing.level, timing.message = WARN, (
                f"{rate:.0f} of {target:g} steps/s, {new_skipped} steps skipped in the last "
                "window")
        else:
            timing.level, timing.message = OK, f"{rate:.0f} steps/s"

        c = plant.counters
        bus = DiagnosticStatus(name="sim_plant: bus", hardware_id=self.device.bus.channel)
        bus.values = _kv(interface=self.device.bus.interface, channel=self.device.bus.channel,
                         **c.as_dict(), replies_pending=plant.pending_replies,
                         latency_s=plant.latency_s)
        bad = c.malformed + c.send_errors + c.recv_errors
        bus.level = WARN if bad else OK
        bus.message = (f"rx {c.rx} tx {c.tx}, foreign {c.foreign}, malformed {c.malformed}, "
                       f"send errors {c.send_errors}")

        patient = DiagnosticStatus(name="sim_plant: patient", hardware_id="sim_plant")
        sim = self.simulated_patient
        tk, ta = sim.last_torque if self.plant.patient is not None else (0.0, 0.0)
        kind = sim.settings.kind.value
        patient.values = _kv(kind=kind, joined=self.patient_joined, knee_nm=f"{tk:.3f}",
                             ankle_nm=f"{ta:.3f}")
        patient.level = OK
        patient.message = (f"{kind}: knee {tk:+.2f} N·m, ankle {ta:+.2f} N·m"
                           if self.patient_joined else f"{kind}: waiting for motor mode")

        statuses = [timing, bus, patient]
        faults = plant.active_faults()
        s = plant.state
        for i, (joint, emu) in enumerate(plant.emulators.items()):
            st = DiagnosticStatus(name=f"sim_plant: {joint} motor",
                                  hardware_id=f"can id {emu.motor_id}")
            active = faults.get(joint, {})
            st.values = _kv(model=emu.spec.model, firmware=emu.firmware,
                            motor_mode=emu.motor_mode,
                            temperature_c=f"{emu.temperature_c:.1f}",
                            model_temperature_c=f"{emu.model_temperature_c:.1f}",
                            error_byte=emu.reported_error,
                            position_rad=f"{s.position[i]:.5f}",
                            velocity_rad_s=f"{s.velocity[i]:.5f}",
                            effort_nm=f"{s.effort[i]:.4f}",
                            active_faults=", ".join(f"{k}={v}" for k, v in active.items())
                            or "none")
            st.level = WARN if active else OK
            st.message = ("injected: " + ", ".join(active)) if active else (
                "motor mode" if emu.motor_mode else "idle (no motor mode)")
            statuses.append(st)
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = statuses
        self.diag_pub.publish(msg)

    def close(self) -> None:
        """Release the bus (the motors are simulated: nothing else to stop); safe to call twice."""
        self.plant.close()


def _kv(**values: Any) -> list[KeyValue]:
    return [KeyValue(key=k, value=str(v)) for k, v in values.items()]


def _close(node: Node) -> None:
    if isinstance(node, SimPlantNode):
        node.close()


def main(args: list[str] | None = None) -> int:
    """Console script `sim_plant`."""
    return run_node(SimPlantNode, args=args, on_exit=_close)


if __name__ == "__main__":
    raise SystemExit(main())
