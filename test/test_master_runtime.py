"""The master leg's runtime without ROS (`exo_ros.master.runtime.MasterRuntime`, what
`master_leg` wires): its trajectory samples, its CAN source against emulated motors on an
in-process virtual bus, its configuration refusals and its diagnostics record."""

from __future__ import annotations

import itertools

import can
import pytest
from paths import PATIENTS

from exo_ros.calibration import load_device_file
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.device import config_path
from exo_ros.diagnostics import Level
from exo_ros.master.can_source import master_joint_maps
from exo_ros.master.runtime import RECORD_NAME, MasterConfig, MasterRuntime
from exo_ros.master.trajectory import load_exercise
from exo_ros.patient import load_patient_file
from exo_ros.schema import ConfigError

DEVICE = load_device_file(config_path("exoskeleton.yaml"))
PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
EXERCISE = "knee_sine_20deg_0p5hz"
_channels = itertools.count()


def trajectory(**kwargs) -> MasterRuntime:
    config = MasterConfig("trajectory", 100.0, exercise=EXERCISE, start_delay=1.0, **kwargs)
    return MasterRuntime(config, DEVICE, PATIENT, now=0.0, wall=0.0)


def test_the_sample_stamped_s_is_the_exercise_at_s_minus_start_and_delay():
    runtime = trajectory(rom_scale=0.5, offsets=(0.1, 0.0))
    runtime.start(5_000_000_000)
    expected = load_exercise(config_path("exercises.yaml"), EXERCISE).scaled(0.5, (0.1, 0.0))
    for clock_s in (5.0, 5.5, 6.0, 6.25, 9.0):  # the hold, then the motion
        sample = expected.sample(clock_s - 5.0 - 1.0)
        position, velocity = runtime.trajectory_sample(round(clock_s * 1e9))
        assert [*position, *velocity] == pytest.approx([*sample.position, *sample.velocity])
    assert runtime.published == 5
    assert runtime.start_line() == (f"master_leg: source trajectory at 100 Hz, exercise "
                                    f"{EXERCISE} (rom_scale 0.5, start_delay 1 s)")


def test_an_exercise_outside_the_patients_limits_is_refused_at_construction():
    with pytest.raises(ConfigError, match="patient subject2"):
        trajectory(offsets=(3.0, 0.0))


def test_the_record_reports_the_window_and_warns_on_a_low_rate():
    runtime = trajectory()
    runtime.start(7)
    for i in range(100):
        runtime.trajectory_sample(i * 10_000_000)
        runtime.account(0.0001 if i else 0.0004)
    first = runtime.record(1.0, 0.0)
    values = first.value_map()
    assert (first.level, first.name, first.message, first.hardware_id) == (
        Level.OK, RECORD_NAME, "publishing", "master_leg/trajectory")
    assert values["achieved_rate_hz"] == "100.0" and values["published"] == "100"
    assert values["tick_max_us"] == "400" and values["tick_mean_us"] == "103"
    assert values["trajectory_start_ns"] == "7" and values["exercise"] == EXERCISE
    # The next second: 50 samples at 100 Hz is below 90 %: WARN.
    for i in range(50):
        runtime.trajectory_sample(i)
    second = runtime.record(2.0, 0.0)
    assert (second.level, second.message) == (Level.WARN, "rate 50.0 Hz below 100 Hz")
    assert second.value("tick_max_us") == "0"  # the window restarted


class Motors:
    """Two emulated master motors (knee id 5, ankle id 6) on a virtual channel."""

    def __init__(self, channel: str) -> None:
        maps = master_joint_maps(DEVICE, {"knee": 5, "ankle": 6}, {"knee": 1, "ankle": 1})
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.emus = {"knee": AkMotorEmulator(5, maps["knee"].spec),
                     "ankle": AkMotorEmulator(6, maps["ankle"].spec)}
        self.silent: set[str] = set()

    def pump(self, t: float) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            for joint, emu in self.emus.items():
                if joint not in self.silent and emu.accepts(msg.arbitration_id,
                                                            msg.is_extended_id):
                    reply = emu.handle(bytes(msg.data), t)
                    if reply is not None:
                        self.bus.send(can.Message(arbitration_id=emu.reply_arbitration_id,
                                                  data=reply, is_extended_id=False))


def can_config(channel: str, **kwargs) -> MasterConfig:
    return MasterConfig("can", 500.0, bus_interface="virtual", bus_channel=channel,
                        master_ids=(5, 6), **kwargs)


@pytest.fixture
def can_rig():
    channel = f"master_runtime_{next(_channels)}"
    motors = Motors(channel)  # on the channel first: the reader's start frames reach it
    runtime = MasterRuntime(can_config(channel), DEVICE, PATIENT, now=0.0, wall=1000.0)
    motors.pump(1000.0)
    yield runtime, motors
    runtime.close()
    motors.bus.shutdown()


def test_the_can_source_publishes_fresh_readings_and_counts_stale_cycles(can_rig):
    runtime, motors = can_rig
    motors.emus["knee"].set_state(0.4, 0.0)
    t = 1000.0
    readings = []
    for _ in range(50):
        t += 0.002
        readings.append(runtime.can_read(t))
        runtime.can_command(t)
        motors.pump(t)
    assert readings[-1] is not None and readings[-1].position[0] == pytest.approx(0.4, abs=0.01)
    published, stale = runtime.published, runtime.stale_count
    motors.silent.add("knee")
    silent = []
    for _ in range(100):  # 0.2 s: past the 0.05 s stale timeout
        t += 0.002
        silent.append(runtime.can_read(t))
        runtime.can_command(t)
        motors.pump(t)
    # Fresh until the knee's last reply is stale_timeout old, then nothing, each cycle counted.
    first_stale = silent.index(None)
    assert 0 < first_stale <= 30 and silent[first_stale:] == [None] * (100 - first_stale)
    assert runtime.published - published == first_stale
    assert runtime.stale_count - stale == 100 - first_stale
    record = runtime.record(1.0, t)
    assert record.level in (Level.WARN, Level.ERROR) and record.message.startswith("stale: ")
    assert record.hardware_id == "master_leg/can" and record.value("stale_count") == str(
        runtime.stale_count)


def test_a_velocity_cutoff_at_half_the_rate_is_refused():
    with pytest.raises(ConfigError, match="velocity_cutoff_hz: 250 Hz must be below rate_hz"):
        MasterRuntime(can_config("unused", velocity_cutoff_hz=250.0), DEVICE, PATIENT, now=0.0,
                      wall=0.0)


def test_the_slaves_ids_on_the_slaves_bus_are_refused():
    bus = DEVICE.bus
    slave_ids = tuple(m.can_id for m in DEVICE.motors.values())
    config = MasterConfig("can", 500.0, bus_interface=bus.interface, bus_channel=bus.channel,
                          master_ids=slave_ids)
    with pytest.raises(ConfigError, match="are the slave leg's motors on its bus"):
        MasterRuntime(config, DEVICE, PATIENT, now=0.0, wall=0.0)


def test_close_is_safe_twice(can_rig):
    runtime, _ = can_rig
    runtime.close()
    runtime.close()
    assert runtime.bus is None


def test_an_unknown_source_is_refused():
    with pytest.raises(ConfigError, match="source 'file'"):
        MasterConfig("file", 100.0)


def test_the_nodes_declared_defaults_build_the_config_the_runtime_takes():
    """Every name MasterConfig.from_values reads is one master_leg declares (no drift between
    the node's table and the runtime): the declared defaults build the default trajectory."""
    from exo_ros.nodes.master_leg import parameter_specs

    values = {spec.name: spec.default for spec in parameter_specs(DEVICE)}
    config = MasterConfig.from_values(values)
    ids = tuple(DEVICE.motors[j].can_id for j in ("knee", "ankle"))
    assert config == MasterConfig("trajectory", 500.0, bus_interface=DEVICE.bus.interface,
                                  bus_channel=DEVICE.bus.channel, master_ids=ids)
    runtime = MasterRuntime(config, DEVICE, PATIENT, now=0.0, wall=0.0)
    assert runtime.exercise is not None and runtime.exercise.name == EXERCISE
