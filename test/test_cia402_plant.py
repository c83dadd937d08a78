"""MotorDriver and SimulatedPlant on CiA 402 drives, in one process on a virtual bus.

The shipped CiA 402 device (config/exoskeleton_cia402.yaml): the plant's drives are configured
over SDO by the driver, enabled from their statusword and hold the leg; a drive fault injected
at the plant latches and removes torque from both joints.
"""

import itertools
import math
import time

import can
import pytest
from can_fixtures import PlantThread
from paths import PATIENTS

from exo_ros.canbus.driver import DriverConfig, DriverFault, DriverState, MotorDriver
from exo_ros.device import config_path, read_device_file
from exo_ros.patient import load_patient_file

PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
SEATED_30 = (math.radians(30.0), 0.0)
_channels = itertools.count()


@pytest.fixture
def rig():
    channel = f"cia402-plant-{next(_channels)}"
    motors = read_device_file(config_path("exoskeleton_cia402.yaml")).motors
    plant = PlantThread(channel, PATIENT.joint_space_leg(), motors, SEATED_30)
    driver = MotorDriver(
        can.Bus(interface="virtual", channel=channel), motors, protocol="cia402",
        effort_limits={j: lim.max_effort for j, lim in PATIENT.limits.items()},
        gains={"knee": (0.0, 1.5), "ankle": (0.0, 0.2)},  # host-side damping on CiA 402
        gravity=PATIENT.joint_space_leg().gravity_by_joint,
        config=DriverConfig(reply_timeout=0.1, command_timeout=0.1, ramp_time=0.05))
    yield driver, plant
    driver.close()
    plant.close()


def hold(driver, seconds, pose, period=0.002):
    """The model's gravity torque at the measured pose plus a soft PD, as the host's loop."""
    leg = PATIENT.joint_space_leg()
    end = time.monotonic() + seconds
    while time.monotonic() < end and driver.state is DriverState.ENABLED:
        r = driver.readings()
        if all(math.isfinite(r[j].position) for j in r):
            tau = leg.gravity_torque(r["knee"].position, r["ankle"].position)
            for i, joint in enumerate(("knee", "ankle")):
                pd = 30.0 * (pose[i] - r[joint].position) - 1.0 * r[joint].velocity
                driver.set_command(joint, tau[i] + pd, velocity=0.0)
        driver.cycle()
        time.sleep(period)


def test_drives_hold_the_leg_then_a_drive_fault_drops_torque(rig):
    driver, plant = rig
    driver.check_motors()
    driver.enable()
    assert all(e.motor_mode for e in plant.plant.emulators.values())
    hold(driver, 1.5, SEATED_30)
    assert driver.fault is None, driver.fault_detail
    knee = plant.plant.state.position[0]
    assert knee == pytest.approx(SEATED_30[0], abs=math.radians(3.0))
    reading = driver.readings()
    assert reading["knee"].position == pytest.approx(knee, abs=math.radians(1.0))
    assert abs(plant.plant.state.effort[0]) > 1.0  # the drive holds the shank up
    plant.plant.set_fault("ankle", error_code=5)  # the drive's own fault: EMCY + FAULT
    hold(driver, 0.3, SEATED_30)
    assert driver.state is DriverState.FAULT and driver.fault is DriverFault.DRIVE_EMCY
    assert "0xFF05" in driver.fault_detail
    plant.thread_idle()
    assert not any(e.motor_mode for e in plant.plant.emulators.values())
    assert all(e.torque() == 0.0 for e in plant.plant.emulators.values())
