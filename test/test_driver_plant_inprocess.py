"""MotorDriver and SimulatedPlant in one process on a python-can virtual bus (real frames).

The plant runs in real time on its own thread, like the firmware would; the test is the
control loop. No ROS involved: this is the core of can_driver and sim_plant, end to end. The
closed-loop checks run with both firmware profiles (the V3 device is the shipped one with every
motor on V3, as `exo_sim --firmware v3` builds it); what only V3 has is in
test_driver_plant_v3.py.
"""

import itertools
import math
import time

import can
import pytest
from can_fixtures import PlantThread, drive, shipped_device
from paths import PATIENTS

from exo_ros.canbus.driver import DriverConfig, DriverState, MotorDriver
from exo_ros.model.dynamics import LegDynamics
from exo_ros.patient import load_patient_file

PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
_channels = itertools.count()


def make_driver(channel, motors, support=True):
    """A driver of `motors` for the plant on `channel`; `support`: the patient model's gravity
    support in the e-stop (as can_driver configures it), else pure damping (the peer)."""
    host = can.Bus(interface="virtual", channel=channel)
    return MotorDriver(host, motors, effort_limits={
        j: lim.max_effort for j, lim in PATIENT.limits.items()},
        gains={"knee": (0.0, 1.5), "ankle": (0.0, 0.2)},
        gravity=PATIENT.joint_space_leg().gravity_by_joint if support else None,
        config=DriverConfig(reply_timeout=0.1, command_timeout=0.1, ramp_time=0.2))


@pytest.fixture
def firmware():
    """Both sides' firmware profile (a test parametrizes it to run with each)."""
    return "legacy"


@pytest.fixture
def rig(request, firmware):
    """Driver + plant thread; `request.param`: the plant's initial pose."""
    initial = getattr(request, "param", (0.0, 0.0))
    channel = f"inproc-{next(_channels)}"
    motors = shipped_device(firmware).motors
    plant = PlantThread(channel, PATIENT.joint_space_leg(), motors, initial)
    driver = make_driver(channel, motors)
    yield driver, plant
    driver.close()
    plant.close()


@pytest.mark.parametrize("firmware", ["legacy", "v3"])
def test_zero_command_leg_falls_and_swings_to_hanging(rig, firmware):
    driver, plant = rig
    driver.check_motors()
    driver.enable()
    knees = drive(driver, 2.0)
    assert driver.state is DriverState.ENABLED
    assert {e.firmware for e in plant.plant.emulators.values()} == {firmware}
    assert plant.plant.counters.accepted > 100 and plant.plant.counters.malformed == 0
    assert knees[0] < 0.3  # straight at the start
    assert max(knees) > math.radians(90)  # fell through hanging
    # The driver's view is the plant's truth through the reply's position field: compared in
    # one lock-step exchange with the plant paused, as the swinging leg moves on between a
    # reply and a later look at the plant (4 ms of host lag at 5 rad/s is 0.02 rad).
    plant.pause()
    driver.write()
    assert plant.answer() == 2
    reading = driver.read()["knee"]
    knee = driver.motors["knee"]
    count = knee.spec.p_lsb if firmware == "legacy" else math.radians(0.1)  # the reply's field
    resolution = count / knee.joint_gear
    assert reading.fresh
    assert reading.position == pytest.approx(plant.plant.state.position[0], abs=resolution)


@pytest.mark.parametrize("firmware", ["legacy", "v3"])
def test_constant_torque_reaches_the_analytic_equilibrium(rig):
    driver, plant = rig
    driver.enable()
    tau_knee = -6.0
    # velocity 0: motor-side damping only; 6 s of plant time
    drive(driver, 6.0, (tau_knee, 0.0), velocity=0.0, plant=plant)
    leg = PATIENT.joint_space_leg()
    q1, q2 = LegDynamics(leg.model).equilibrium(-tau_knee, 0.0)
    knee_eq, ankle_eq = leg.frame.from_model(q1, q2)
    knee, ankle = plant.plant.state.position
    assert knee == pytest.approx(knee_eq, abs=math.radians(1.5))
    assert ankle == pytest.approx(ankle_eq, abs=math.radians(3.0))
    # At rest (so no host lag matters) the reply carries the plant's truth (V3: a 0.1° field),
    # and the torque read back (V3: the reply's current × the spec's Kt).
    reading = driver.readings()
    assert reading["knee"].position == pytest.approx(knee, abs=math.radians(0.5))
    assert reading["ankle"].position == pytest.approx(ankle, abs=math.radians(0.5))
    assert reading["knee"].effort == pytest.approx(tau_knee, abs=0.2)


def hold_by_gravity_compensation(driver, seconds, pose, period=0.002):
    """Hold `pose`: the model's gravity torque at the measured pose plus a soft PD (host)."""
    leg = PATIENT.joint_space_leg()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r = driver.readings()
        tau = leg.gravity_torque(r["knee"].position, r["ankle"].position)
        for i, joint in enumerate(("knee", "ankle")):
            pd = 30.0 * (pose[i] - r[joint].position) - 1.0 * r[joint].velocity
            driver.set_command(joint, tau[i] + pd, velocity=0.0)
        driver.cycle()
        time.sleep(period)


SEATED_30 = (math.radians(30.0), 0.0)


@pytest.mark.parametrize("rig", [SEATED_30], indirect=True)
def test_estop_is_a_controlled_stop_down_to_hanging(rig):
    """Category 1: from the knee held at 30°, the e-stop lowers the leg to hanging without
    swinging through it; then zero torque and exit motor mode.

    The knee's damping is capped by the AK kd field (5 N·m·s/rad at this joint_gear): pure
    damping let the knee fall at 1.84 rad/s (measured with this test and `make_driver(...,
    support=False)`; the free fall reaches about 4). The fading gravity support from the
    patient model keeps it under the review's 1.5 rad/s (0.85 measured in the same run).
    """
    from exo_ros.sim.plant import hanging_pose

    driver, plant = rig
    driver.enable()
    hold_by_gravity_compensation(driver, 1.5, SEATED_30)
    knee0 = plant.plant.state.position[0]
    assert knee0 == pytest.approx(SEATED_30[0], abs=math.radians(5))
    driver.estop()
    start = time.monotonic()
    knees, speeds, ended = [], [], None
    while time.monotonic() - start < 3.5:  # watch the whole stop (stop_time 3 s)
        driver.cycle()
        if ended is None and driver.state.value != "stopping":
            ended = time.monotonic() - start
        s = plant.plant.state
        knees.append(s.position[0])
        speeds.append(abs(s.velocity[0]))
        time.sleep(0.002)
    assert driver.state is DriverState.FAULT and driver.fault is not None
    assert driver.fault.name == "ESTOP"
    assert ended is not None and ended <= 3.1
    hanging = hanging_pose(PATIENT.joint_space_leg())[0]
    print(f"e-stop from 30°: peak knee speed {max(speeds):.2f} rad/s, ended after {ended:.2f} s,"
          f" final knee {math.degrees(knees[-1]):.1f}° (hanging {math.degrees(hanging):.1f}°)")
    assert max(knees) > hanging - math.radians(10)  # it was lowered, not held
    assert max(knees) - hanging < math.radians(5.0)  # never swung far past hanging
    assert max(speeds) < 1.5
    deadline = time.monotonic() + 1.0  # the plant thread handles the exit frames
    while any(e.motor_mode for e in plant.plant.emulators.values()):
        assert time.monotonic() < deadline, driver.fault_detail
        time.sleep(0.005)


@pytest.mark.parametrize("rig", [SEATED_30], indirect=True)
def test_category_0_fault_from_the_held_pose_is_zero_torque_within_one_cycle(rig):
    driver, plant = rig
    driver.enable()
    hold_by_gravity_compensation(driver, 1.5, SEATED_30)
    assert abs(plant.plant.emulators["knee"].target.t_ff) > 5.0
    plant.plant.set_fault("ankle", drop_replies=True)
    for _ in range(1000):
        driver.cycle()  # commands keep coming in the real loop; not needed for the check
        if driver.state is not DriverState.ENABLED:
            break
        time.sleep(0.002)
    assert driver.fault is not None and driver.fault.name == "REPLY_TIMEOUT"
    plant.thread_idle()  # the plant thread has handled the frames of that one cycle
    target = plant.plant.emulators["knee"].target
    assert (target.kp, target.kd) == (0.0, 0.0) and abs(target.t_ff) < 0.02
