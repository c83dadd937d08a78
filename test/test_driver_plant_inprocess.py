"""MotorDriver and SimulatedPlant in one process on a python-can virtual bus (real frames).

The plant runs in real time on its own thread, like the firmware would; the test is the
control loop. No ROS involved: this is the core of can_driver and sim_plant, end to end.
"""

import itertools
import math
import threading
import time

import can
import pytest
from paths import PATIENTS, ROOT

from exo_ros.canbus.driver import DriverConfig, DriverState, MotorDriver
from exo_ros.device import load_device_file
from exo_ros.model.dynamics import LegDynamics
from exo_ros.patient import load_patient_file
from exo_ros.sim.plant import SimulatedPlant

PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
DEVICE = load_device_file(ROOT / "config" / "exoskeleton.yaml")
_channels = itertools.count()


class PlantThread:
    def __init__(self, channel, initial):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.plant = SimulatedPlant(PATIENT.joint_space_leg(), DEVICE.motors, self.bus,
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


@pytest.fixture
def rig(request):
    initial = getattr(request, "param", (0.0, 0.0))
    channel = f"inproc-{next(_channels)}"
    plant = PlantThread(channel, initial)
    host = can.Bus(interface="virtual", channel=channel)
    driver = MotorDriver(host, DEVICE.motors, effort_limits={
        j: lim.max_effort for j, lim in PATIENT.limits.items()},
        gains={"knee": (0.0, 1.5), "ankle": (0.0, 0.2)},
        config=DriverConfig(reply_timeout=0.1, command_timeout=0.1, ramp_time=0.2))
    yield driver, plant
    driver.close()
    plant.close()


def loop(driver, seconds, effort=(0.0, 0.0), velocity=None, period=0.002):
    end = time.monotonic() + seconds
    knees = []
    while time.monotonic() < end:
        driver.set_command("knee", effort[0], velocity=velocity)
        driver.set_command("ankle", effort[1], velocity=velocity)
        readings = driver.cycle()
        if readings["knee"].fresh:
            knees.append(readings["knee"].position)
        time.sleep(period)
    return knees


def test_zero_command_leg_falls_and_swings_to_hanging(rig):
    driver, plant = rig
    driver.check_motors()
    driver.enable()
    knees = loop(driver, 2.0)
    assert driver.state is DriverState.ENABLED
    assert knees[0] < 0.3  # straight at the start
    assert max(knees) > math.radians(90)  # fell through hanging
    # The driver's view is the plant's truth through the 16-bit position field.
    assert driver.readings()["knee"].position == pytest.approx(plant.plant.state.position[0],
                                                                abs=0.02)


def test_constant_torque_reaches_the_analytic_equilibrium(rig):
    driver, plant = rig
    driver.enable()
    tau_knee = -6.0
    loop(driver, 6.0, (tau_knee, 0.0), velocity=0.0)  # velocity 0: motor-side damping only
    leg = PATIENT.joint_space_leg()
    q1, q2 = LegDynamics(leg.model).equilibrium(-tau_knee, 0.0)
    knee_eq, ankle_eq = leg.frame.from_model(q1, q2)
    knee, ankle = plant.plant.state.position
    assert knee == pytest.approx(knee_eq, abs=math.radians(1.5))
    assert ankle == pytest.approx(ankle_eq, abs=math.radians(3.0))
    assert driver.readings()["knee"].effort == pytest.approx(tau_knee, abs=0.2)
