"""The composed loop's cycle (`exo_ros.slave_cycle.SlaveCycle`, what `exo_slave` runs):
`MotorDriver` + `ControlCore` against `SimulatedPlant` on a python-can virtual bus, real frames,
in simulated time and lock-step (the plant answers the frames of one cycle before the next),
no ROS.
"""

from __future__ import annotations

import itertools
import math
import threading
import time

import can
import pytest
from leg_sim import PASSIVE_RANGE
from paths import PATIENTS, ROOT

from exo_ros.calibration import load_device_file
from exo_ros.canbus.driver import DriverConfig, DriverState, MotorDriver
from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.control.tick import ControlCore, ControlSettings, LatestJointState
from exo_ros.patient import load_patient_file
from exo_ros.safety import Fault, SafetyConfig, SafetyLayer
from exo_ros.sim.plant import SimulatedPlant
from exo_ros.slave_cycle import SlaveCycle

PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
DEVICE = load_device_file(ROOT / "config" / "exoskeleton.yaml")
LEG = PATIENT.joint_space_leg()
DT = 0.002  # the loop's period (500 Hz); the plant steps at 1 kHz
REST = (math.radians(90.0), math.radians(-40.0))  # knee hanging, the foot near its stop
_channels = itertools.count()


def knee_sine(t: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The master: knee 45° ± 20° at 0.5 Hz, ankle neutral (position, velocity)."""
    w = 2.0 * math.pi * 0.5
    amp = math.radians(20.0)
    return ((math.radians(45.0) + amp * math.sin(w * t), 0.0), (amp * w * math.cos(w * t), 0.0))


class Rig:
    """Driver, core and plant sharing one simulated clock `t`."""

    def __init__(self, driver_config: DriverConfig | None = None) -> None:
        self.t = 100.0
        channel = f"slave-cycle-{next(_channels)}"
        self.plant = SimulatedPlant(LEG, DEVICE.motors,
                                    can.Bus(interface="virtual", channel=channel),
                                    initial_position=REST, passive_limits=PASSIVE_RANGE)
        limits = {j: lim.max_effort for j, lim in PATIENT.limits.items()}
        self.driver = MotorDriver(
            can.Bus(interface="virtual", channel=channel), DEVICE.motors, effort_limits=limits,
            config=driver_config or DriverConfig(ramp_time=0.2), gravity=LEG.gravity_by_joint,
            clock=lambda: self.t)
        torque = DEVICE.torque_limits()
        layer = SafetyLayer.for_patient(PATIENT, [torque["knee"], torque["ankle"]],
                                        SafetyConfig(), period=DT)
        self.core = ControlCore(LEG, Controller(LEG, ControlGains(), PATIENT.limits), layer,
                                ControlSettings(period=DT))
        self.core.request_mode(Mode.FOLLOW)
        self.master, self.slave = LatestJointState(), LatestJointState()
        self.cycle = SlaveCycle(self.driver, self.core, self.master, self.slave)
        self._enable()

    def _enable(self) -> None:
        """`MotorDriver.enable` waits for replies in real time: the plant answers meanwhile."""
        self.with_plant_answering(self.driver.enable)

    def with_plant_answering(self, call) -> None:
        """Run `call` (enable, reset: they wait for replies) while the plant answers."""
        stop = threading.Event()

        def answer() -> None:
            while not stop.is_set():
                self.plant.process_frames(self.t)
                time.sleep(0.0002)

        thread = threading.Thread(target=answer, daemon=True)
        thread.start()
        try:
            call()
        finally:
            stop.set()
            thread.join(2)

    def step(self, master: bool = True, estop: bool = False):
        """One cycle: the plant takes the last frames and moves on, then the loop runs."""
        self.t += DT
        self.plant.process_frames(self.t)
        self.plant.integrate(2)
        if master:
            self.master.set(self.t, *knee_sine(self.t))
        return self.cycle.step(self.t, estop)

    def run(self, seconds: float, **kwargs):
        return [self.step(**kwargs) for _ in range(round(seconds / DT))]

    def close(self) -> None:
        self.driver.close()
        self.plant.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_the_cycle_commands_from_its_own_measurement_and_follows_the_master(rig):
    """Every cycle reads the replies, the core ticks on them and the frame of that torque is
    written in the same cycle; the leg follows the master's knee sine from hanging."""
    rig.run(4.0)  # ramp-in (1 s) and the engagement (2 s) from hanging onto the master
    errors = []
    for _ in range(round(4.0 / DT)):  # two periods of the sine
        sent = rig.driver.status["knee"].sent
        result = rig.step()
        knee = dict(result.fresh)["knee"]
        # the sample the core used is the reply this cycle read (no topic, no older sample)
        assert result.sample_updated and rig.slave.position[0] == knee.position
        assert rig.slave.received_at == rig.t
        # one frame per motor this cycle, carrying this cycle's torque (driver ramp done)
        assert rig.driver.status["knee"].sent == sent + 1
        assert rig.driver.status["knee"].commanded_torque == pytest.approx(
            result.tick.torque[0], abs=1e-9)
        errors.append(knee_sine(rig.t)[0][0] - rig.plant.state.position[0])
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    print(f"knee RMS tracking error {math.degrees(rms):.2f}°")
    assert rig.core.safety.faults == Fault.NONE and rig.driver.state is DriverState.ENABLED
    assert rms < math.radians(3.0)
    assert max(abs(e) for e in errors) < math.radians(6.0)


def test_a_stale_master_falls_back_to_hold_in_the_loop(rig):
    rig.run(4.0)
    pose = rig.plant.state.position[0]
    results = rig.run(1.5, master=False)
    assert results[-1].tick.mode is Mode.HOLD and rig.core.fallback_active
    assert abs(rig.plant.state.position[0] - pose) < math.radians(8.0)
    assert rig.driver.state is DriverState.ENABLED


def test_estop_the_driver_stops_the_motors_whatever_the_core_commands(rig):
    """The node presses the driver's e-stop on the input's edge; the core hears it every
    cycle. The driver's controlled stop ignores the core's torque, then zero torque and
    motor mode off within stop_time."""
    rig.run(3.0)
    assert abs(rig.plant.state.effort[0]) > 1.0
    rig.driver.estop()  # what CanDriverNode._on_estop does
    results = rig.run(DriverConfig().stop_time + 0.2, estop=True)
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault.name == "ESTOP"
    assert rig.core.safety.faults & Fault.ESTOP
    assert results[-1].tick.torque == (0.0, 0.0)
    rig.run(0.05, estop=True)
    assert not any(emu.motor_mode for emu in rig.plant.emulators.values())
    assert rig.plant.state.effort == (0.0, 0.0)


def test_a_silent_motor_stops_the_torque_and_the_slave_sample(rig):
    """A driver fault (reply timeout) zeroes every motor at once; the slave sample is no longer
    updated (no complete set of new replies), so the core's state watchdog zeroes its torque
    too."""
    rig.run(3.0)
    rig.plant.set_fault("ankle", drop_replies=True)
    results = rig.run(0.1)
    assert rig.driver.state is DriverState.FAULT and rig.driver.fault.name == "REPLY_TIMEOUT"
    assert not any(r.sample_updated for r in results[2:])
    assert results[-1].tick.torque == (0.0, 0.0)
    rig.run(0.01)
    # zero in the command's fixed-point torque field (one count off zero on this codec)
    assert all(abs(e) < 0.05 for e in rig.plant.state.effort)


def test_after_an_under_voltage_fault_and_its_reset_the_loop_re_engages_from_the_pose(rig):
    """Under-voltage keeps motor mode and the replies (the slave sample stays fresh): the core
    is told the driver is down, commands zero, and after the reset re-engages from the pose
    the leg sank to: the reference starts there, the torque ramps in from zero."""
    held = (math.radians(70.0), 0.0)  # a fall from higher would swing out of the range

    def run(seconds):
        out = []
        for _ in range(round(seconds / DT)):
            rig.master.set(rig.t + DT, held, (0.0, 0.0))
            out.append(rig.step(master=False))
        return out

    run(4.0)  # following a master at knee 70°
    assert abs(rig.plant.state.position[0] - held[0]) < math.radians(4.0)
    rig.plant.set_fault("knee", error_code=4)
    down = run(1.0)
    assert rig.driver.fault.name == "MOTOR_ERROR" and rig.driver.state is DriverState.FAULT
    assert all(r.sample_updated for r in down[5:])  # still read
    assert not down[-1].driver_ok and down[-1].tick.torque == (0.0, 0.0)
    assert not rig.core.safety.faults  # not the controller's fault: not latched there
    assert rig.plant.state.position[0] > held[0] + math.radians(10.0)  # it sank
    rig.plant.set_fault("knee", error_code=0)
    run(0.02)
    rig.with_plant_answering(rig.driver.reset)
    first = run(DT)[0]
    assert first.driver_ok and first.tick.q_ref == pytest.approx(rig.slave.position, abs=1e-9)
    assert first.tick.safety.ramp == 0.0
    back = run(4.0)
    assert rig.core.safety.faults == Fault.NONE and rig.driver.state is DriverState.ENABLED
    assert back[-1].tick.safety.ramp == 1.0 and abs(back[-1].tick.torque[0]) > 1.0


def test_a_driver_without_a_motor_for_a_joint_is_refused():
    channel = f"slave-cycle-{next(_channels)}"
    knee_only = {"knee": DEVICE.motors["knee"]}
    driver = MotorDriver(can.Bus(interface="virtual", channel=channel), knee_only)
    try:
        with pytest.raises(ValueError, match="no motor for ankle"):
            SlaveCycle(driver, None, LatestJointState(), LatestJointState())  # type: ignore[arg-type]
    finally:
        driver.close()
