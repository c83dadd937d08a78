"""sim_plant's runtime without ROS (exo_ros.sim.runtime.SimPlantRuntime): parameters -> the
plant and its faults, the simulated patient joining and copying the master, the loop's
bookkeeping and the diagnostics records; a plant without a bus, on a fake clock.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from exo_ros.calibration import load_device_file
from exo_ros.canbus.ak_mit import SpecialFrame, special_frame_data
from exo_ros.diagnostics import Level
from exo_ros.nodes.sim_plant_params import plant_params
from exo_ros.patient import load_patient_file
from exo_ros.recording.host_stop import LATENESS_KEYS
from exo_ros.sim.patient import PatientKind
from exo_ros.sim.plant import PlantDivergedError
from exo_ros.sim.runtime import PASSIVE_RANGE, PlantConfig, SimPlantRuntime

ROOT = Path(__file__).resolve().parent.parent
PATIENT = load_patient_file(ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml")
DEVICE = load_device_file(ROOT / "config" / "exoskeleton.yaml")
LEG = PATIENT.joint_space_leg()


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def defaults(**overrides: Any) -> dict[str, Any]:
    """The node's declared defaults (its own table), with `overrides` (dots as __)."""
    values = {s.name: s.default for s in plant_params(DEVICE.joints, (0.3, -0.7))}
    for key, value in overrides.items():
        name = key.replace("__", ".")
        assert name in values, name
        values[name] = value
    return values


def make(clock: FakeClock | None = None, **overrides: Any) -> SimPlantRuntime:
    values = defaults(**overrides)
    config = PlantConfig.from_values(values, DEVICE.joints, "virtual", "unit-bus")
    return SimPlantRuntime(config, LEG, DEVICE.motors, None, values, clock or FakeClock())


def enter_motor_mode(runtime: SimPlantRuntime, now: float) -> None:
    for emu in runtime.plant.emulators.values():
        emu.handle(special_frame_data(SpecialFrame.ENTER_MOTOR_MODE), now)
    assert all(e.motor_mode for e in runtime.plant.emulators.values())


def test_the_declared_values_become_the_plants_settings():
    runtime = make(rate_hz=500.0, plant__initial_knee=0.4, plant__initial_ankle=-0.2,
                   plant__coulomb_friction__knee=0.5, plant__latency_s=0.01)
    config = runtime.config
    assert config.passive_limits == PASSIVE_RANGE
    assert config.coulomb_friction == {"knee": 0.5, "ankle": 0.0}
    assert runtime.plant.dt == pytest.approx(0.002)
    assert runtime.plant.state.position == pytest.approx((0.4, -0.2))
    assert runtime.plant.latency_s == pytest.approx(0.01)
    assert make(plant__passive_limits=False).config.passive_limits is None


def test_a_setting_the_plant_refuses_is_a_value_error():
    with pytest.raises(ValueError):
        make(patient_effort__kind="fraction", patient_effort__fraction=9.0)


def test_fault_parameters_reach_the_emulators_at_start_and_on_change():
    runtime = make(fault__knee__drop_replies=True, fault__knee__temperature_c=80.0)
    assert runtime.plant.active_faults() == {"knee": {"drop_replies": True,
                                                      "temperature_c": 80.0}}
    values = defaults(fault__knee__drop_replies=True, fault__knee__temperature_c=80.0,
                      fault__ankle__error_code=2)
    lines = runtime.apply({"fault.ankle.error_code": 2, "plant.latency_s": 0.05}, values)
    assert runtime.plant.active_faults()["ankle"] == {"error_code": 2}
    assert runtime.plant.latency_s == pytest.approx(0.05)
    ((severity, text),) = lines
    assert severity == "warn" and text.startswith("fault injection changed: ")
    assert "'fault.ankle.error_code': 2" in text and "'error_code': 2" in text
    records = {r.name: r for r in runtime.diagnostics()}
    ankle = records["sim_plant: ankle motor"]
    assert ankle.level == Level.WARN and ankle.message == "injected: error_code"
    assert ankle.value("active_faults") == "error_code=2"
    assert records["sim_plant: knee motor"].message == "injected: drop_replies, temperature_c"


def test_a_patient_change_is_logged_and_a_refused_one_changes_nothing():
    runtime = make()
    values = defaults(patient_effort__kind="sine", patient_effort__amplitude__knee=4.0)
    lines = runtime.apply({"patient_effort.kind": "sine",
                           "patient_effort.amplitude.knee": 4.0}, values)
    assert lines == [("info", f"simulated patient: {runtime.simulated_patient.settings}")]
    assert runtime.simulated_patient.settings.kind == PatientKind.SINE
    refused = defaults(patient_effort__kind="fraction", patient_effort__fraction=9.0,
                       fault__knee__drop_replies=True)
    (line,) = runtime.apply({"patient_effort.fraction": 9.0,
                             "fault.knee.drop_replies": True}, refused)
    assert line[0] == "error" and line[1].startswith("simulated patient unchanged: ")
    assert runtime.simulated_patient.settings.kind == PatientKind.SINE
    assert runtime.plant.active_faults() == {}


def test_the_master_sample_is_the_patients_intent_on_the_plants_clock():
    """A fraction patient copies the master: its torque is the share of what the master's
    motion (position, velocity, acceleration estimated from the stamped velocities) needs."""
    runtime = make(patient_effort__kind="fraction", patient_effort__fraction=0.5)
    assert runtime.needs_intent and not make().needs_intent
    for k in range(20):
        runtime.plant.integrate(2)  # the plant's clock, 2 ms a sample, not the stamps'
        runtime.take_intent(50.0 + 0.002 * k, (0.5, 0.1), (1.0 + 0.004 * k, 0.0),
                            stamp=1000.0 + 0.002 * k)
    assert runtime.plant.state.time == pytest.approx(0.04)
    acceleration = runtime.intent.acceleration
    assert acceleration is not None and acceleration[0] == pytest.approx(2.0, rel=0.01)
    need = LEG.inverse((0.5, 0.1), (1.0 + 0.004 * 19, 0.0), acceleration)
    t = runtime.plant.state.time
    assert runtime.simulated_patient.torque(t, (0.5, 0.1), (1.076, 0.0)) == pytest.approx(
        (0.5 * need[0], 0.5 * need[1]))


def test_the_patient_joins_after_motor_mode_and_a_sine_at_a_zero_crossing():
    clock = FakeClock()
    runtime = make(clock, patient_effort__kind="sine", patient_effort__amplitude__knee=6.0,
                   patient_effort__amplitude__ankle=1.5, patient_effort__frequency_hz=0.5,
                   patient_effort__start_after_s=0.0)
    assert runtime.join_patient(0.3) is None and not runtime.patient_joined  # no motor mode
    enter_motor_mode(runtime, clock.t)
    for t in (0.3, 0.6, 0.9):  # sin(πt) > 0 throughout: no crossing yet
        assert runtime.join_patient(t) is None
        assert not runtime.patient_joined and runtime.plant.patient is None
    line = runtime.join_patient(1.01)  # crossed zero at 1.0 s
    assert runtime.patient_joined and runtime.plant.patient is runtime.simulated_patient
    assert line == f"simulated patient joins: {runtime.simulated_patient.settings}"
    assert runtime.join_patient(1.5) is None  # once


def test_the_patient_waits_start_after_s_of_motor_mode():
    clock = FakeClock()
    runtime = make(clock, patient_effort__kind="fraction", patient_effort__fraction=0.5,
                   patient_effort__start_after_s=30.0)
    enter_motor_mode(runtime, clock.t)
    runtime.join_patient(0.0)
    clock.t += 29.0
    runtime.join_patient(0.0)
    assert not runtime.patient_joined and runtime.patient_torque() == (0.0, 0.0)
    records = {r.name: r for r in runtime.diagnostics()}
    assert records["sim_plant: patient"].message == "fraction: waiting for motor mode"
    clock.t += 1.0
    runtime.join_patient(0.0)
    assert runtime.patient_joined and runtime.plant.patient is runtime.simulated_patient
    # A passive patient is never evaluated by the plant.
    runtime.apply({"patient_effort.kind": "passive"}, defaults(patient_effort__fraction=0.5,
                                                                patient_effort__start_after_s=30.0))
    assert runtime.plant.patient is None and runtime.patient_torque() == (0.0, 0.0)
    assert runtime.simulated_patient.settings.kind == PatientKind.PASSIVE


def test_ticks_step_the_plant_and_the_timing_record_counts_the_window():
    clock = FakeClock()
    runtime = make(clock, rate_hz=1000.0)
    assert runtime.tick() is None  # starts the schedule
    for _ in range(100):
        clock.t += 0.001
        assert runtime.tick() is None
    records = runtime.diagnostics()
    assert [r.name for r in records] == ["sim_plant: timing", "sim_plant: bus",
                                         "sim_plant: patient", "sim_plant: knee motor",
                                         "sim_plant: ankle motor"]
    timing = records[0]
    assert timing.level == Level.OK and timing.hardware_id == "sim_plant"
    assert int(timing.value("steps")) == runtime.plant.scheduler.steps >= 99
    assert timing.value("target_rate_hz") == "1000"
    bus = records[1]
    assert bus.hardware_id == "unit-bus" and bus.value("interface") == "virtual"
    assert records[3].message == "idle (no motor mode)"
    clock.t += 1.0  # a stalled second: no tick in the window
    timing = runtime.diagnostics()[0]
    assert timing.level == Level.WARN and "steps/s" in timing.message
    assert timing.value("tick_gap_max_ms") == "0.0"
    # What the report's host-stop verdict reads as the plant's lateness (recording.host_stop).
    assert LATENESS_KEYS[timing.name] == "tick_gap_max_ms"


def test_a_diverged_plant_stops_once_and_reports_an_error(monkeypatch):
    clock = FakeClock()
    runtime = make(clock)

    def diverge(now: float) -> int:
        raise PlantDivergedError("state not finite at t=1.000 s")

    monkeypatch.setattr(runtime.plant, "advance", diverge)
    assert runtime.tick() == "state not finite at t=1.000 s"
    assert runtime.tick() is None  # stopped: nothing more
    timing = runtime.diagnostics()[0]
    assert timing.level == Level.ERROR and timing.message == "state not finite at t=1.000 s"
