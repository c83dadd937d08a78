"""MotorDriver against SimulatedPlant with V3 firmware motors, in one process on a python-can
virtual bus (real extended frames), and the wrong-profile error at start-up.

The V3 device is the shipped one with every motor on V3 as `exo_sim --firmware v3` builds it
(`session_firmware`): same joints and ids, V3 framing and ranges.
"""

import dataclasses
import itertools
import time

import can
import pytest
from can_fixtures import PlantThread, drive, shipped_device
from paths import PATIENTS

from exo_ros.canbus.driver import (
    DriverConfig,
    DriverFault,
    DriverState,
    MotorDriver,
    NoReplyError,
)
from exo_ros.patient import load_patient_file

PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
V3 = shipped_device("v3")
_channels = itertools.count()


def _rig(plant_motors, driver_motors, initial=(0.0, 0.0)):
    channel = f"inproc-v3-{next(_channels)}"
    plant = PlantThread(channel, PATIENT.joint_space_leg(), plant_motors, initial)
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


def test_v3_reply_silence_latches_the_watchdog(rig):
    """V3 commands go on (8 << 8) | id: the driver must still book them to the motor."""
    driver, plant = rig
    driver.enable()
    drive(driver, 0.3)
    plant.plant.set_fault("knee", drop_replies=True)
    drive(driver, 0.5)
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
    plant_dev, driver_dev = shipped_device(plant_fw), shipped_device(driver_fw)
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


def _with_unit(motors, joint, unit):
    return {**motors, joint: dataclasses.replace(
        motors[joint], spec=dataclasses.replace(motors[joint].spec, v3_speed_unit=unit))}


@pytest.mark.parametrize(("motor_unit", "driver_unit"), [("erpm10", "deg_s10"),
                                                         ("deg_s10", "erpm10")])
def test_a_v3_speed_unit_that_does_not_match_the_motor_latches_a_fault(motor_unit, driver_unit):
    """The emulated knee reports its speed in the other unit (35× apart for the AK70-10's
    gearing): as the released leg falls from straight, the driver compares the reported
    speed with d(position)/dt and latches V3_SPEED_UNIT naming the setting (issue 17); the
    motors end at zero torque, out of motor mode."""
    driver, plant = _rig(_with_unit(V3.motors, "knee", motor_unit),
                         _with_unit(V3.motors, "knee", driver_unit))
    try:
        driver.enable()
        drive(driver, 1.0, plant=plant)
        assert driver.state is DriverState.FAULT and driver.fault is DriverFault.V3_SPEED_UNIT
        assert (f"motors.knee.v3_speed_unit is '{driver_unit}'; the motor's looks like "
                f"'{motor_unit}' (") in driver.fault_detail
        plant.thread_idle()
        assert abs(plant.plant.emulators["knee"].torque(1.0, 0.0)) <= 0.05
    finally:
        driver.close()
        plant.close()


def test_a_matching_v3_speed_unit_is_verified_while_the_leg_moves():
    driver, plant = _rig(V3.motors, V3.motors)
    try:
        driver.enable()
        drive(driver, 1.0, plant=plant)
        assert driver.state is DriverState.ENABLED, driver.fault_detail
        assert driver.status["knee"].speed_verified > 0
        assert driver.status["knee"].speed_mismatch == ""
    finally:
        driver.close()
        plant.close()
