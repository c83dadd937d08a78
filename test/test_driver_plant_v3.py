"""MotorDriver against SimulatedPlant with V3 firmware motors, in one process on a python-can
virtual bus (real extended frames), and the wrong-profile error at start-up.

The V3 device is the shipped one with every motor on V3 as `exo_sim --firmware v3` builds it
(`session_firmware`): same joints and ids, V3 framing and ranges.
"""

import itertools
import math
import threading
import time

import can
import pytest
from paths import PATIENTS, ROOT

from exo_ros.canbus.driver import DriverConfig, DriverState, MotorDriver, NoReplyError
from exo_ros.device import load_device_file, session_firmware, validate_device
from exo_ros.model.dynamics import LegDynamics
from exo_ros.patient import load_patient_file
from exo_ros.sim.plant import SimulatedPlant

PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
LEGACY = load_device_file(ROOT / "config" / "exoskeleton.yaml")


def _device(firmware):
    overrides, _ = session_firmware(LEGACY, firmware)
    return validate_device({**LEGACY.to_parameters(), **overrides}, "test")


V3 = _device("v3")
_channels = itertools.count()


class PlantThread:
    def __init__(self, channel, motors, initial=(0.0, 0.0)):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.plant = SimulatedPlant(PATIENT.joint_space_leg(), motors, self.bus,
                                    initial_position=initial)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            now = time.monotonic()
            self.plant.process_frames(now)
            self.plant.advance(now)
            time.sleep(0.0003)

    def close(self):
        self._stop.set()
        self.thread.join(2)
        self.bus.shutdown()


def _rig(plant_motors, driver_motors):
    channel = f"inproc-v3-{next(_channels)}"
    plant = PlantThread(channel, plant_motors)
    host = can.Bus(interface="virtual", channel=channel)
    driver = MotorDriver(host, driver_motors, effort_limits={
        j: lim.max_effort for j, lim in PATIENT.limits.items()},
        gains={"knee": (0.0, 1.5), "ankle": (0.0, 0.2)},
        # Watchdogs of exo_sim's size: host pauses on a loaded machine are not motor faults.
        config=DriverConfig(reply_timeout=0.25, command_timeout=0.25, ramp_time=0.2,
                            startup_timeout=0.3))
    return driver, plant


@pytest.fixture
def rig():
    driver, plant = _rig(V3.motors, V3.motors)
    yield driver, plant
    driver.close()
    plant.close()


def loop(driver, seconds, effort=(0.0, 0.0), velocity=None, period=0.002, plant=None):
    """Run the control loop for `seconds` of wall time, or of plant time when `plant` is given
    (a starved plant thread on a loaded host then gets the time it needs to settle)."""
    end = time.monotonic() + seconds
    if plant is not None:
        plant_end = plant.plant.state.time + seconds
        end = time.monotonic() + 10 * seconds  # only a cap
    knees = []
    while time.monotonic() < end and (plant is None or plant.plant.state.time < plant_end):
        driver.set_command("knee", effort[0], velocity=velocity)
        driver.set_command("ankle", effort[1], velocity=velocity)
        readings = driver.cycle()
        if readings["knee"].fresh:
            knees.append(readings["knee"].position)
        time.sleep(period)
    return knees



def test_v3_zero_command_leg_falls_and_swings_to_hanging(rig):
    driver, plant = rig
    driver.check_motors()
    driver.enable()
    knees = loop(driver, 2.0)
    assert driver.state is DriverState.ENABLED
    assert {e.firmware for e in plant.plant.emulators.values()} == {"v3"}
    assert plant.plant.counters.accepted > 100 and plant.plant.counters.malformed == 0
    assert knees[0] < 0.3
    assert max(knees) > math.radians(90)


def test_v3_constant_torque_reaches_the_analytic_equilibrium(rig):
    driver, plant = rig
    driver.enable()
    tau_knee = -6.0
    loop(driver, 6.0, (tau_knee, 0.0), velocity=0.0, plant=plant)
    leg = PATIENT.joint_space_leg()
    q1, q2 = LegDynamics(leg.model).equilibrium(-tau_knee, 0.0)
    knee_eq, ankle_eq = leg.frame.from_model(q1, q2)
    knee, ankle = plant.plant.state.position
    assert knee == pytest.approx(knee_eq, abs=math.radians(1.5))
    assert ankle == pytest.approx(ankle_eq, abs=math.radians(3.0))
    # At rest (so no host lag matters) the V3 reply's 0.1° position field carries the plant's
    # truth, and the torque is read back from the reply's current × the spec's Kt.
    reading = driver.readings()
    assert reading["knee"].position == pytest.approx(knee, abs=math.radians(0.5))
    assert reading["ankle"].position == pytest.approx(ankle, abs=math.radians(0.5))
    assert reading["knee"].effort == pytest.approx(tau_knee, abs=0.2)


def test_v3_reply_silence_latches_the_watchdog(rig):
    """V3 commands go on (8 << 8) | id: the driver must still book them to the motor."""
    driver, plant = rig
    driver.enable()
    loop(driver, 0.3)
    plant.plant.set_fault("knee", drop_replies=True)
    loop(driver, 0.5)
    assert driver.state is DriverState.FAULT
    assert "knee (id 1) silent" in driver.fault_detail


def test_v3_set_zero_reaches_the_motor(rig):
    """Set origin on (5 << 8) | id: the emulated firmware takes the zero (and goes quiet)."""
    driver, plant = rig
    driver.check_motors()
    emu = plant.plant.emulators["knee"]
    assert not emu.is_silent(time.monotonic())
    driver.zero("knee")
    deadline = time.monotonic() + 2.0
    while not emu.is_silent(time.monotonic()) and time.monotonic() < deadline:
        time.sleep(0.005)
    assert emu.is_silent(time.monotonic())
    assert not plant.plant.emulators["ankle"].is_silent(time.monotonic())


@pytest.mark.parametrize(("plant_fw", "driver_fw", "expected"), [
    ("v3", "legacy", "knee (id 1) answers with V3 frames; set motors.knee.firmware: v3"),
    ("legacy", "v3", "knee (id 1) answers with legacy frames; set motors.knee.firmware: legacy"),
])
def test_wrong_profile_is_named_at_start_up(plant_fw, driver_fw, expected):
    plant_dev, driver_dev = _device(plant_fw), _device(driver_fw)
    driver, plant = _rig(plant_dev.motors, driver_dev.motors)
    try:
        with pytest.raises(NoReplyError) as err:
            driver.check_motors()
        assert expected in str(err.value)
        assert "ankle (id 2) answers with" in str(err.value)
        with pytest.raises(NoReplyError, match="enable failed: ") as err:
            driver.enable()
        assert expected in str(err.value)
        # The probe left the motors without torque (a 12-bit field has no exact zero: at
        # most half an LSB is left).
        for emu in plant.plant.emulators.values():
            assert abs(emu.torque(0.3, 0.0)) <= emu.spec.t_lsb / 2 + 1e-9
    finally:
        driver.close()
        plant.close()


def test_a_silent_motor_is_still_reported_as_silent():
    driver, plant = _rig(V3.motors, V3.motors)
    try:
        plant.plant.set_fault("knee", drop_replies=True)
        with pytest.raises(NoReplyError, match=r"^no reply from knee \(id 1\) after enter"):
            driver.check_motors()
    finally:
        driver.close()
        plant.close()
