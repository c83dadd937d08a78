"""The simulated slave leg's runtime without ROS: what `sim_plant` does between its topics.

`SimPlantRuntime` owns the plant (`SimulatedPlant`: the emulated motors on a bus, each in its
device-file protocol, and the leg they move), the fault injection (parameter values -> the
emulators' settings), the simulated patient and when it joins, the real-time loop's bookkeeping
(cost, gaps, the scheduler's window) and the diagnostics as typed records
(`exo_ros.diagnostics.DiagRecord`). The node (`exo_ros.nodes.sim_plant`) declares the
parameters, opens the bus, and turns calls into topics, log lines and DiagnosticStatus; so
everything here runs in a unit test on a plant without a bus, with a fake clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import can

from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.control.tick import LatestJointState
from exo_ros.diagnostics import DiagRecord, Level, values_of
from exo_ros.model.joint_space import JointSpaceLeg
from exo_ros.sim.patient import (
    MAX_PATIENT_TORQUE,
    PatientKind,
    PatientSettings,
    SimulatedPatient,
)
from exo_ros.sim.plant import PlantDivergedError, SimulatedPlant

#: Fault parameters per joint: name suffix (`fault.<joint>.<suffix>`) -> SimulatedPlant.set_fault
#: keyword.
FAULTS = ("drop_replies", "freeze_encoder", "temperature_c", "error_code", "latency_s",
          "reply_dlc")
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
PATIENT_PREFIX = "patient_effort."

#: A line for the node's log: (severity, text).
LogLine = tuple[Literal["info", "warn", "error"], str]


def is_simulated_bus(interface: str, channel: str) -> bool:
    """A bus no real motor can be on: python-can virtual, udp_multicast, or a vcan channel."""
    return interface in ("virtual", "udp_multicast") or channel.startswith("vcan")


def patient_settings(values: Mapping[str, Any]) -> PatientSettings:
    """PatientSettings from the `patient_effort.*` parameter values."""
    p = PATIENT_PREFIX

    def pair(name: str) -> tuple[float, float]:
        return values[f"{p}{name}.knee"], values[f"{p}{name}.ankle"]

    return PatientSettings(
        kind=values[p + "kind"], fraction=values[p + "fraction"],
        delay_s=values[p + "delay_s"], stiffness=pair("stiffness"), damping=pair("damping"),
        amplitude=pair("amplitude"), frequency_hz=values[p + "frequency_hz"])


def fault_settings(joint: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """The `fault.<joint>.*` values as SimulatedPlant.set_fault keywords."""
    return {name: values[f"fault.{joint}.{name}"] for name in FAULTS}


@dataclass(frozen=True, slots=True)
class PlantConfig:
    """What sim_plant fixes at start-up (its read-only parameters and the bus it answers on)."""

    rate_hz: float
    mass_scale: float
    initial_position: tuple[float, float]
    coulomb_friction: Mapping[str, float]
    coulomb_velocity: float
    encoder_noise_std: float
    seed: int
    latency_s: float
    max_catch_up: int
    passive_limits: Mapping[str, tuple[float, float]] | None
    bus_interface: str = "virtual"
    bus_channel: str = ""

    @classmethod
    def from_values(cls, values: Mapping[str, Any], joints: Sequence[str],
                    bus_interface: str = "virtual", bus_channel: str = "") -> PlantConfig:
        """The configuration from the declared parameter values (`plant_params`' names)."""
        return cls(
            rate_hz=values["rate_hz"], mass_scale=values["plant.mass_scale"],
            initial_position=(values["plant.initial_knee"], values["plant.initial_ankle"]),
            coulomb_friction={j: values[f"plant.coulomb_friction.{j}"] for j in joints},
            coulomb_velocity=values["plant.coulomb_velocity"],
            encoder_noise_std=values["plant.encoder_noise_std"], seed=values["plant.seed"],
            latency_s=values["plant.latency_s"], max_catch_up=values["plant.max_catch_up"],
            passive_limits={j: (values[f"plant.passive_min.{j}"],
                                values[f"plant.passive_max.{j}"]) for j in joints}
            if values["plant.passive_limits"] else None,
            bus_interface=bus_interface, bus_channel=bus_channel)


class SimPlantRuntime:
    """The plant, its faults, the simulated patient and the loop's bookkeeping.

    `leg` is the plant's (the patient's body, scaled): the simulated patient knows their own
    leg. `values` are all parameter values (the dynamic ones: faults, patient); `clock` is the
    monotonic clock the plant steps on (a fake one in tests). Raises ValueError for settings
    the plant or the patient refuses, before anything holds the bus.
    """

    def __init__(self, config: PlantConfig, leg: JointSpaceLeg,
                 motors: Mapping[str, JointMotorMap], bus: can.BusABC | None,
                 values: Mapping[str, Any], clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.clock = clock
        settings = patient_settings(values)
        self.plant = SimulatedPlant(
            leg, motors, bus, dt=1.0 / config.rate_hz, initial_position=config.initial_position,
            coulomb_friction=config.coulomb_friction, coulomb_velocity=config.coulomb_velocity,
            encoder_noise_std=config.encoder_noise_std, seed=config.seed,
            latency_s=config.latency_s, max_catch_up=config.max_catch_up,
            passive_limits=config.passive_limits)
        for joint in motors:
            self.plant.set_fault(joint, **fault_settings(joint, values))
        # It joins the plant once the device holds the leg (`join_patient`); until then the
        # plant has none.
        self.simulated_patient = SimulatedPatient(leg, settings)
        self.start_after_s: float = values[PATIENT_PREFIX + "start_after_s"]
        self.patient_joined = False
        self._motor_mode_since = math.inf
        self._sine_sign = 0.0
        self.intent = LatestJointState()
        self.failed: str | None = None
        self._cost_sum = 0.0
        self._cost_max = 0.0
        self._ticks = 0
        # The longest wait between two ticks in a diagnostics window: how long the motors'
        # stand-in was held off (a driver's reply watchdog sees it as silent motors).
        self._last_tick: float | None = None
        self._gap_max = 0.0
        self._window: tuple[float, int, int, int] | None = None  # time, steps, overruns, skipped

    @property
    def needs_intent(self) -> bool:
        """The patient's kind copies the master's motion (/master/joint_states)."""
        return self.simulated_patient.settings.kind in INTENT_KINDS

    def patient_torque(self) -> tuple[float, float]:
        """The patient's true torque (zero while the plant has none: not joined, or passive)."""
        if self.plant.patient is None:
            return 0.0, 0.0
        return self.simulated_patient.last_torque

    # ----- parameters ---------------------------------------------------------------------

    def apply(self, changed: Mapping[str, Any], values: Mapping[str, Any]) -> list[LogLine]:
        """Take changed dynamic parameters (`values`: all of them, after the change); the
        lines say what changed. A refused patient leaves everything unchanged.
        """
        lines: list[LogLine] = []
        if any(name.startswith(PATIENT_PREFIX) for name in changed):
            self.start_after_s = values[PATIENT_PREFIX + "start_after_s"]
            try:
                self.simulated_patient.settings = patient_settings(values)
            except ValueError as exc:  # each value is in range; kept for a future rule
                return [("error", f"simulated patient unchanged: {exc}")]
            self._attach_patient()
            lines.append(("info", f"simulated patient: {self.simulated_patient.settings}"))
            changed = {k: v for k, v in changed.items() if not k.startswith(PATIENT_PREFIX)}
            if not changed:
                return lines
        if "plant.latency_s" in changed:
            self.plant.latency_s = changed["plant.latency_s"]
        for joint in {name.split(".")[1] for name in changed if name.startswith("fault.")}:
            self.plant.set_fault(joint, **fault_settings(joint, values))
        lines.append(("warn", f"fault injection changed: {dict(changed)}; active: "
                              f"{self.plant.active_faults() or 'none'}"))
        return lines

    # ----- the real-time loop -------------------------------------------------------------

    def tick(self) -> str | None:
        """One timer callback: frames first, then the due steps, then frames again (replies
        carry the last step's state; the second pass answers frames that arrived while stepping
        and sends replies whose latency ran out). Returns why the plant stopped, once, when it
        diverges; after that it does nothing.
        """
        if self.failed:
            return None
        start = time.perf_counter()
        plant = self.plant
        now = self.clock()
        if self._last_tick is not None and now - self._last_tick > self._gap_max:
            self._gap_max = now - self._last_tick
        self._last_tick = now
        plant.process_frames(now)
        try:
            stepped = plant.advance(now)
        except PlantDivergedError as exc:
            self.failed = str(exc)
            return self.failed
        if stepped or plant.pending_replies:
            plant.process_frames(self.clock())
        cost = time.perf_counter() - start
        self._cost_sum += cost
        self._ticks += 1
        if cost > self._cost_max:
            self._cost_max = cost
        return None

    # ----- the simulated patient ----------------------------------------------------------

    def take_intent(self, now: float, position: Sequence[float], velocity: Sequence[float],
                    effort: Sequence[float] | None = None, stamp: float | None = None) -> None:
        """The master's sample is the patient's intent, at the plant's clock on receipt; its
        acceleration is estimated from the stamped velocities (LatestJointState).
        """
        sample = self.intent
        sample.set(now, position, velocity, effort, stamp=stamp)
        self.simulated_patient.set_intent(self.plant.state.time, sample.position,
                                          sample.velocity, sample.acceleration)

    def join_patient(self, plant_time: float) -> str | None:
        """Let the patient push once both motors have been in motor mode `start_after_s` (a
        sine at its next zero crossing, so its torque starts without a step); the log line
        when an active one joins.
        """
        if self.patient_joined:
            return None
        now = self.clock()
        if not all(e.motor_mode for e in self.plant.emulators.values()):
            self._motor_mode_since = math.inf
            return None
        self._motor_mode_since = min(self._motor_mode_since, now)
        if now - self._motor_mode_since < self.start_after_s:
            return None
        settings = self.simulated_patient.settings
        if settings.kind == PatientKind.SINE:
            sign = math.copysign(1.0, math.sin(2.0 * math.pi * settings.frequency_hz
                                               * plant_time))
            crossed = self._sine_sign != 0.0 and sign != self._sine_sign
            self._sine_sign = sign
            if not crossed:
                return None
        self.patient_joined = True
        self._attach_patient()
        return f"simulated patient joins: {settings}" if settings.active else None

    def _attach_patient(self) -> None:
        """The plant adds the patient's torque once joined; a passive one is not evaluated."""
        active = self.patient_joined and self.simulated_patient.settings.kind != PatientKind.PASSIVE
        self.plant.patient = self.simulated_patient if active else None

    # ----- diagnostics --------------------------------------------------------------------

    def diagnostics(self) -> list[DiagRecord]:
        """The 1 Hz records: timing (over the window since the last call), bus, patient and
        one per motor; starts a new window.
        """
        now = self.clock()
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

        timing_values = values_of(dict(
            step_rate_hz=f"{rate:.1f}", target_rate_hz=f"{target:g}",
            real_time_factor=f"{rate / target:.4f}",
            real_time_factor_total=f"{sched.real_time_factor(now):.4f}",
            steps=sched.steps, late_steps=sched.late, skipped_steps=sched.skipped,
            overruns=sched.overruns, overruns_last_window=new_overruns,
            tick_cost_mean_us=f"{mean_us:.1f}", tick_cost_max_us=f"{max_us:.1f}",
            tick_gap_max_ms=f"{gap_ms:.1f}",
            plant_time_s=f"{plant.state.time:.3f}"))
        if self.failed:
            level, message = Level.ERROR, self.failed
        elif rate < 0.95 * target or new_skipped:
            level, message = Level.WARN, (
                f"{rate:.0f} of {target:g} steps/s, {new_skipped} steps skipped in the last "
                "window")
        else:
            level, message = Level.OK, f"{rate:.0f} steps/s"
        records = [DiagRecord(level, "sim_plant: timing", message, "sim_plant", timing_values)]

        c = plant.counters
        cfg = self.config
        bad = c.malformed + c.send_errors + c.recv_errors
        records.append(DiagRecord(
            Level.WARN if bad else Level.OK, "sim_plant: bus",
            f"rx {c.rx} tx {c.tx}, foreign {c.foreign}, malformed {c.malformed}, "
            f"send errors {c.send_errors}", cfg.bus_channel,
            values_of(dict(interface=cfg.bus_interface, channel=cfg.bus_channel,
                           **c.as_dict(), replies_pending=plant.pending_replies,
                           latency_s=plant.latency_s))))

        tk, ta = self.patient_torque()
        kind = self.simulated_patient.settings.kind.value
        records.append(DiagRecord(
            Level.OK, "sim_plant: patient",
            f"{kind}: knee {tk:+.2f} N·m, ankle {ta:+.2f} N·m" if self.patient_joined
            else f"{kind}: waiting for motor mode", "sim_plant",
            values_of(dict(kind=kind, joined=self.patient_joined, knee_nm=f"{tk:.3f}",
                           ankle_nm=f"{ta:.3f}"))))

        faults = plant.active_faults()
        s = plant.state
        for i, (joint, emu) in enumerate(plant.emulators.items()):
            active = faults.get(joint, {})
            records.append(DiagRecord(
                Level.WARN if active else Level.OK, f"sim_plant: {joint} motor",
                ("injected: " + ", ".join(active)) if active else (
                    "motor mode" if emu.motor_mode else "idle (no motor mode)"),
                f"can id {emu.motor_id}",
                values_of(dict(model=emu.spec.model, firmware=emu.firmware,
                               motor_mode=emu.motor_mode,
                               temperature_c=f"{emu.temperature_c:.1f}",
                               model_temperature_c=f"{emu.model_temperature_c:.1f}",
                               error_byte=emu.reported_error,
                               position_rad=f"{s.position[i]:.5f}",
                               velocity_rad_s=f"{s.velocity[i]:.5f}",
                               effort_nm=f"{s.effort[i]:.4f}",
                               active_faults=", ".join(f"{k}={v}" for k, v in active.items())
                               or "none"))))
        return records

    def close(self) -> None:
        """Release the bus (the motors are simulated: nothing else to stop); safe to call twice."""
        self.plant.close()


__all__ = ["FAULTS", "INTENT_KINDS", "PASSIVE_RANGE", "PATIENT_BOUNDS", "LogLine", "PlantConfig",
           "SimPlantRuntime", "fault_settings", "is_simulated_bus", "patient_settings"]
