"""Simulated plant core: real frames on a python-can virtual bus, synthetic clock, no ROS."""

from __future__ import annotations

import contextlib
import math
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from exo_ros.calibration import load_device_file
from exo_ros.canbus.ak_mit import MitCommand, SpecialFrame, encode_command, special_frame_data
from exo_ros.canbus.joint_map import JointMotorMap, joint_to_motor_command, motor_to_joint_state
from exo_ros.canbus.protocol import AkMitProtocol, Feedback, Frame, to_message
from exo_ros.model.joint_space import JointSpaceLeg
from exo_ros.model.simulate import simulate_rk4
from exo_ros.patient import load_patient_file
from exo_ros.sim.plant import (
    PlantDivergedError,
    SimulatedPlant,
    StepScheduler,
    hanging_pose,
)

#: Not `from conftest import ...`: test/vm has a conftest too, and the name is ambiguous.
ROOT = Path(__file__).resolve().parent.parent
PATIENTS = ROOT / "config" / "patients"

DT = 1e-3
PATIENT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")
DEVICE = load_device_file(ROOT / "config" / "exoskeleton.yaml")
LEG = PATIENT.joint_space_leg()
#: A map with every term of the joint map in play: sign, zero, external gear, torque scale.
ODD_MOTORS = {
    "knee": JointMotorMap.from_model("AK70-10", joint="knee", can_id=5, direction=-1,
                                     zero_offset=0.3, joint_gear=2.0, torque_scale=1.25,
                                     torque_limit=40.0),
    "ankle": JointMotorMap.from_model("AK60-6", joint="ankle", can_id=7, direction=-1,
                                      zero_offset=-0.2, joint_gear=1.5, torque_scale=0.9,
                                      torque_limit=15.0),
}


class Host:
    """The test plays the CAN driver: real encoded frames out, replies decoded by the protocol."""

    def __init__(self, bus: can.BusABC, motors: dict[str, JointMotorMap]) -> None:
        self.bus = bus
        self.motors = motors
        self.proto = AkMitProtocol({m.can_id: m.spec for m in motors.values()})

    def send(self, frame: Frame) -> None:
        self.bus.send(to_message(frame))

    def enter(self, *joints: str) -> None:
        for j in joints or tuple(self.motors):
            self.send(self.proto.enable_frames(self.motors[j].can_id)[0])

    def exit(self, joint: str) -> None:
        self.send(self.proto.disable_frames(self.motors[joint].can_id)[0])

    def command(self, joint: str, position: float = 0.0, velocity: float = 0.0,
                effort: float = 0.0, kp: float = 0.0, kd: float = 0.0) -> MitCommand:
        """Joint-space impedance command through the project's joint map; returns the motor cmd."""
        m = self.motors[joint]
        cmd = joint_to_motor_command(m, position, velocity, effort, kp, kd)
        self.send(self.proto.command_frame(m.can_id, cmd).frame)
        return cmd

    def raw(self, arbitration_id: int, data: bytes, **kwargs: object) -> None:
        kwargs.setdefault("is_extended_id", False)  # python-can's default is extended
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, **kwargs))

    def replies(self) -> list[tuple[can.Message, Feedback]]:
        out = []
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            fb = self.proto.parse_feedback(msg.arbitration_id, msg.data, msg.is_extended_id)
            assert fb is not None, f"undecodable reply {msg}"
            out.append((msg, fb))
        return out

    def reply_ids(self) -> list[int]:
        return [fb.motor_id for _, fb in self.replies()]


@pytest.fixture
def channel() -> str:
    return f"sim-plant-{uuid.uuid4().hex}"


@pytest.fixture
def buses(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    plant_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    yield plant_bus, host_bus
    plant_bus.shutdown()
    host_bus.shutdown()


def make(buses: tuple[can.BusABC, can.BusABC], motors: dict[str, JointMotorMap] | None = None,
         leg: JointSpaceLeg = LEG, **kwargs: object) -> tuple[SimulatedPlant, Host]:
    motors = motors or DEVICE.motors
    plant = SimulatedPlant(leg, motors, buses[0], dt=DT, **kwargs)  # type: ignore[arg-type]
    return plant, Host(buses[1], motors)


class Clock:
    """Synthetic monotonic clock: the plant runs as fast as Python allows."""

    def __init__(self, plant: SimulatedPlant, t: float = 100.0) -> None:
        self.plant = plant
        self.t = t
        self.plant.advance(t)  # starts the schedule

    def tick(self) -> None:
        """One timer callback, as the node does it: frames, the due steps, frames again."""
        self.t += DT
        self.plant.process_frames(self.t)
        if self.plant.advance(self.t):
            self.plant.process_frames(self.t)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.tick()


# ----- protocol behaviour ---------------------------------------------------------------------


def test_silent_before_enter_and_no_torque(buses) -> None:
    plant, host = make(buses)
    clock = Clock(plant)
    start = plant.state.position
    host.command("knee", effort=10.0)
    host.command("ankle", effort=5.0)
    clock.run(0.05)
    assert host.replies() == []
    assert plant.state.effort == (0.0, 0.0)
    assert plant.state.position == pytest.approx(start, abs=1e-9)  # resting, unpowered
    assert plant.counters.accepted == 2 and plant.counters.tx == 0
    host.enter()
    clock.tick()
    assert sorted(host.reply_ids()) == [1, 2]
    assert plant.counters.tx == 2


def test_default_pose_is_the_zero_torque_rest() -> None:
    knee, ankle = hanging_pose(LEG)
    assert (knee, ankle) == pytest.approx((math.pi / 2 + PATIENT.thigh_pitch, -math.pi / 2))
    assert LEG.gravity_torque(knee, ankle) == pytest.approx((0.0, 0.0), abs=1e-12)
    plant = SimulatedPlant(LEG, DEVICE.motors)
    assert plant.state.position == (knee, ankle)
    plant.integrate(2000)  # stays put with no torque
    assert plant.state.position == pytest.approx((knee, ankle), abs=1e-9)


def test_zero_torque_leg_falls_to_hanging(buses) -> None:
    """Released straight and horizontal, motors enabled with no command: it swings down.

    ENTER leaves the exact zero target. (An encoded "zero" command is not zero: 0 N·m sits
    between two codes of the 12-bit field and decodes to +t_lsb/2, 6 mN·m on the AK70-10.)
    """
    plant, host = make(buses, initial_position=(0.0, 0.0))
    clock = Clock(plant)
    host.enter()
    e0 = LEG.energy(plant.state.position, plant.state.velocity)
    clock.run(0.3)
    assert plant.state.position[0] > 0.5 and plant.state.velocity[0] > 1.0  # falling
    clock.run(9.7)
    # Step for step the model's own RK4 (model frame): same integrator, same physics.
    ref = simulate_rk4(LEG.model, 10.0, DT, initial=(*LEG.frame.to_model(0.0, 0.0), 0.0, 0.0),
                       record_every=10_000)
    assert plant.state.position == pytest.approx(LEG.frame.from_model(*ref.q[-1]), abs=1e-9)
    clock.run(30.0)
    s = plant.state
    assert s.time == pytest.approx(40.0)
    assert s.position == pytest.approx(hanging_pose(LEG), abs=1e-3)
    assert s.velocity == pytest.approx((0.0, 0.0), abs=1e-3)
    assert LEG.energy(s.position, s.velocity) < e0  # viscous friction dissipated it
    assert s.effort == (0.0, 0.0)


@pytest.mark.parametrize("motors", [DEVICE.motors, ODD_MOTORS], ids=["device", "odd-map"])
def test_constant_feedforward_settles_at_analytic_equilibrium(buses, motors) -> None:
    plant, host = make(buses, motors)
    clock = Clock(plant)
    host.enter()
    want = {"knee": 4.0, "ankle": 0.5}
    # Joint-side damping for a quick settle; at rest it adds nothing, so the equilibrium stays.
    for j, effort, kd in (("knee", 4.0, 2.0), ("ankle", 0.5, 0.1)):
        host.command(j, effort=effort, kd=kd)
    clock.run(8.0)
    # The equilibrium of the torque the driver decoded (12-bit fields): t_ff + kd·v_des at rest.
    effort = {}
    for j, m in motors.items():
        cmd = plant.emulators[j].target
        joint_torque = m.direction * m.joint_gear * m.torque_scale
        assert joint_torque * cmd.t_ff == pytest.approx(want[j], abs=m.spec.t_lsb * m.joint_gear
                                                        * m.torque_scale)
        assert cmd.kp == 0.0 and cmd.v_des != 0.0  # v_des = 0 is not representable either
        effort[j] = joint_torque * (cmd.t_ff + cmd.kd * cmd.v_des)
    frame = LEG.frame
    q1, q2 = LEG.dynamics.equilibrium(*frame.torque_to_model(effort["knee"], effort["ankle"]))
    expected = frame.from_model(q1, q2)
    s = plant.state
    assert s.position == pytest.approx(expected, abs=1e-5)
    assert s.velocity == pytest.approx((0.0, 0.0), abs=1e-5)
    assert s.effort == pytest.approx((effort["knee"], effort["ankle"]), abs=1e-5)
    assert LEG.gravity_torque(*s.position) == pytest.approx(s.effort, abs=1e-4)


@pytest.mark.parametrize("motors", [DEVICE.motors, ODD_MOTORS], ids=["device", "odd-map"])
def test_replies_decode_to_plant_state_within_quantisation(buses, motors) -> None:
    plant, host = make(buses, motors, initial_position=(1.0, 0.2), initial_velocity=(0.8, -1.5))
    clock = Clock(plant)
    host.enter()
    clock.tick()
    host.replies()
    for _ in range(50):
        host.command("knee", position=1.2, kp=20.0, kd=0.5, effort=1.0)
        host.command("ankle", position=0.0, kp=5.0, kd=0.1)
        clock.t += DT
        plant.advance(clock.t)  # step first, then answer: the reply is this very state
        plant.process_frames(clock.t)
        s = plant.state
        got = {fb.motor_id: fb for _, fb in host.replies()}
        assert sorted(got) == sorted(m.can_id for m in motors.values())
        for i, (j, m) in enumerate(motors.items()):
            q, w, tau = motor_to_joint_state(m, got[m.can_id])
            g, sc = m.joint_gear, m.torque_scale
            assert q == pytest.approx(s.position[i], abs=m.spec.p_lsb / 2 / g + 1e-12), j
            assert w == pytest.approx(s.velocity[i], abs=m.spec.v_lsb / 2 / g + 1e-12), j
            assert tau == pytest.approx(s.effort[i], abs=m.spec.t_lsb / 2 * g * sc + 1e-12), j
    assert any(abs(e) > 0.5 for e in plant.state.effort)  # the law really produced torque


def test_encoder_noise_is_seeded_and_on_position_only(channel) -> None:
    def positions(seed: int) -> list[float]:
        with can.Bus(interface="virtual", channel=channel + str(seed)) as pb, can.Bus(
                interface="virtual", channel=channel + str(seed)) as hb:
            plant, host = make((pb, hb), encoder_noise_std=0.02, seed=seed)
            clock = Clock(plant)
            out = []
            for _ in range(300):
                host.enter("knee")
                clock.tick()
                (_, fb), = host.replies()
                assert fb.velocity == pytest.approx(0.0, abs=DEVICE.motors["knee"].spec.v_lsb)
                out.append(fb.position - plant.state.position[0])
            return out

    a, b = positions(7), positions(7)
    assert a == b
    mean = sum(a) / len(a)
    std = math.sqrt(sum((x - mean) ** 2 for x in a) / (len(a) - 1))
    assert abs(mean) < 0.005 and 0.016 < std < 0.024
    assert positions(8) != a


# ----- faults ---------------------------------------------------------------------------------


def test_fault_drop_replies(buses) -> None:
    plant, host = make(buses)
    clock = Clock(plant)
    plant.set_fault("knee", drop_replies=True)
    host.enter()
    clock.tick()
    assert host.reply_ids() == [2]
    assert plant.counters.dropped == 1
    assert plant.emulators["knee"].motor_mode  # the motor obeyed; only its reply is lost
    assert plant.active_faults() == {"knee": {"drop_replies": True}}
    plant.set_fault("knee", drop_replies=False)
    host.enter("knee")
    clock.tick()
    assert host.reply_ids() == [1]
    assert plant.active_faults() == {}


def test_fault_freeze_encoder(buses) -> None:
    plant, host = make(buses, initial_position=(0.3, 0.0))
    clock = Clock(plant)
    host.enter()
    clock.tick()
    plant.set_fault("knee", freeze_encoder=True)
    first = {fb.motor_id: fb for _, fb in host.replies()}
    clock.run(0.2)  # the leg falls
    host.enter()
    clock.tick()
    later = {fb.motor_id: fb for _, fb in host.replies()}
    assert plant.state.position[0] > 0.5
    assert later[1].position == first[1].position
    assert later[1].velocity == pytest.approx(0.0, abs=DEVICE.motors["knee"].spec.v_lsb)
    assert later[2].position != first[2].position  # the ankle's encoder is live
    plant.clear_faults("knee")
    host.enter("knee")
    plant.process_frames(clock.t)  # no step in between: the reply is the current true angle
    (_, fb), = host.replies()
    assert fb.position == pytest.approx(plant.state.position[0],
                                        abs=DEVICE.motors["knee"].spec.p_lsb)


def test_fault_temperature_and_error_code_remove_torque(buses) -> None:
    plant, host = make(buses)
    clock = Clock(plant)
    host.enter()
    plant.set_fault("ankle", temperature_c=55.0)
    clock.tick()
    got = {fb.motor_id: fb for _, fb in host.replies()}
    assert got[2].temperature_c == 55.0 and got[2].error_code == 0
    assert got[1].temperature_c == 25.0  # the thermal model, at ambient
    plant.set_fault("ankle", temperature_c=95.0)  # above the firmware's limit: flag 1 (warning)
    host.enter("ankle")
    clock.tick()
    (_, fb), = host.replies()
    assert fb.error_code == 1 and fb.temperature_c == 95.0
    plant.set_fault("ankle", temperature_c=float("nan"))  # NaN / None / < 0: the model again
    assert plant.emulators["ankle"].temperature_override_c is None
    # A fatal code (2, over-current) is reported and the motor's torque is removed.
    host.command("knee", effort=5.0)
    clock.run(0.01)
    assert plant.state.effort[0] == pytest.approx(5.0, abs=0.02)
    plant.set_fault("knee", error_code=2)
    host.command("knee", effort=5.0)
    clock.tick()
    fbs = host.replies()
    assert fbs[-1][1].error_code == 2
    assert plant.state.effort[0] == 0.0
    with pytest.raises(ValueError, match="error_code"):
        plant.set_fault("knee", error_code=256)
    with pytest.raises(ValueError, match="unknown joint"):
        plant.set_fault("hip", drop_replies=True)


def test_fault_latency_orders_replies_by_due_time(buses) -> None:
    plant, host = make(buses, latency_s=0.002)
    clock = Clock(plant)
    plant.set_fault("knee", latency_s=0.003)  # knee: 5 ms in all, ankle: 2 ms
    host.enter()
    sent_at = clock.t + DT
    arrivals: list[tuple[float, int]] = []
    for _ in range(8):
        clock.tick()
        arrivals += [(round(clock.t - sent_at, 6), i) for i in host.reply_ids()]
    assert arrivals == [(0.002, 2), (0.005, 1)]
    assert plant.pending_replies == 0
    plant.latency_s = 0.0
    plant.clear_faults()
    host.enter()
    clock.tick()
    assert sorted(host.reply_ids()) == [1, 2]


def test_fault_reply_dlc6(buses) -> None:
    plant, host = make(buses)
    clock = Clock(plant)
    plant.set_fault("knee", reply_dlc=6)
    host.enter("knee")
    clock.tick()
    (msg, fb), = host.replies()
    assert msg.dlc == 6 and fb.temperature_c is None and fb.error_code is None


def test_exit_removes_torque_and_silences(buses) -> None:
    plant, host = make(buses)
    clock = Clock(plant)
    host.enter()
    host.command("knee", effort=3.0)
    clock.run(0.01)
    assert plant.state.effort[0] == pytest.approx(3.0, abs=0.02)
    host.replies()
    host.exit("knee")
    host.command("knee", effort=3.0)
    clock.run(0.01)
    assert plant.state.effort[0] == 0.0
    assert host.replies() == []


# ----- frames that are not ours ---------------------------------------------------------------


def test_foreign_and_malformed_frames_are_counted_and_ignored(buses) -> None:
    plant, host = make(buses)
    clock = Clock(plant)
    host.enter()
    clock.tick()
    host.replies()
    before = plant.state
    host.raw(0x55, special_frame_data(SpecialFrame.EXIT_MOTOR_MODE))  # another node's id
    host.raw(1, special_frame_data(SpecialFrame.EXIT_MOTOR_MODE), is_extended_id=True)
    host.raw(2, b"", is_remote_frame=True, dlc=8)
    host.raw(1, b"\x01\x02\x03\x04")  # our id, short: malformed
    host.raw(0, bytes(8))  # on the host's id: a reply-shaped frame, not for a motor
    clock.tick()
    c = plant.counters
    assert (c.foreign, c.malformed, c.host_bound) == (3, 1, 1)
    assert c.rx == c.accepted + c.foreign + c.malformed + c.host_bound
    assert host.replies() == []
    assert all(e.motor_mode for e in plant.emulators.values())  # nothing reached the drivers
    assert plant.state.position == pytest.approx(before.position, abs=1e-9)


class _FailingBus(can.BusABC):
    """Delivers queued frames and fails every send, like SocketCAN's ENOBUFS."""

    def __init__(self, frames: list[can.Message]) -> None:
        super().__init__(channel="failing")
        self.frames = frames

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.frames.pop(0) if self.frames else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("[Errno 105] No buffer space available")


def test_send_errors_are_counted_not_raised() -> None:
    enter = special_frame_data(SpecialFrame.ENTER_MOTOR_MODE)
    bus = _FailingBus([can.Message(arbitration_id=i, data=enter, is_extended_id=False)
                       for i in (1, 2)])
    plant = SimulatedPlant(LEG, DEVICE.motors, bus)
    assert plant.process_frames(0.0) == 2
    assert (plant.counters.send_errors, plant.counters.tx) == (2, 0)


@pytest.mark.parametrize("body_raises", [False, True])
def test_with_block_closes_the_bus(channel: str, body_raises: bool) -> None:
    bus = can.Bus(interface="virtual", channel=channel)
    with contextlib.suppress(RuntimeError), SimulatedPlant(LEG, DEVICE.motors, bus) as plant:
        plant.process_frames(0.0)
        if body_raises:
            raise RuntimeError("the caller failed mid-session")
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    plant.close()  # twice is harmless
    with SimulatedPlant(LEG, DEVICE.motors):  # no bus: nothing to close
        pass


def test_frames_per_call_are_bounded(buses) -> None:
    plant, host = make(buses, max_frames_per_call=5)
    for _ in range(12):
        host.raw(0x33, bytes(8))
    assert [plant.process_frames(0.0) for _ in range(4)] == [5, 5, 2, 0]


# ----- physics options ------------------------------------------------------------------------


def test_motor_torque_limit_clamps_produced_and_reported_torque(buses) -> None:
    plant, host = make(buses, motor_torque_limits={"knee": 2.0})
    clock = Clock(plant)
    host.enter()
    host.command("knee", effort=6.0)
    clock.run(0.01)
    assert plant.state.effort[0] == pytest.approx(2.0)
    host.replies()
    host.enter("knee")
    clock.tick()
    (_, fb), = host.replies()
    assert fb.torque == pytest.approx(2.0, abs=DEVICE.motors["knee"].spec.t_lsb)


def test_spec_clamps_torque() -> None:
    plant = SimulatedPlant(LEG, DEVICE.motors)
    emu = plant.emulators["ankle"]
    emu.handle(special_frame_data(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
    emu.handle(encode_command(MitCommand(0.0, 0.0, 0.0, 0.0, 99.0), emu.spec).data, 0.0)
    plant.integrate(1)
    assert plant.state.effort[1] == pytest.approx(emu.spec.t_max)


def _swing(coulomb: dict[str, float] | None, seconds: float = 3.0) -> SimulatedPlant:
    start = hanging_pose(LEG)
    plant = SimulatedPlant(LEG, DEVICE.motors, coulomb_friction=coulomb,
                           initial_position=(start[0] - 0.6, start[1] + 0.4))
    plant.integrate(round(seconds / DT))
    return plant


def test_coulomb_friction_dissipates_and_stays_stable() -> None:
    rest = hanging_pose(LEG)
    free = _swing(None)
    rubbed = _swing({"knee": 1.0, "ankle": 0.3})
    e_free = LEG.energy(free.state.position, free.state.velocity) - LEG.energy(rest, (0.0, 0.0))
    e_rub = LEG.energy(rubbed.state.position, rubbed.state.velocity) - LEG.energy(rest, (0, 0))
    assert e_rub < 0.2 * e_free
    # A stiff friction (large force, tiny smoothing) is made stable, not allowed to explode.
    harsh = SimulatedPlant(LEG, DEVICE.motors, coulomb_friction={"ankle": 8.0},
                           coulomb_velocity=1e-4, initial_position=(rest[0], rest[1] + 0.5))
    assert harsh.coulomb_velocities["ankle"] > 1e-4
    harsh.integrate(3000)
    assert all(math.isfinite(v) for v in harsh.state.position + harsh.state.velocity)
    assert abs(harsh.state.velocity[1]) < 0.05


def test_model_error_scaled_leg_needs_other_torque(buses) -> None:
    """The plant's leg may be heavier than the controller's: the same t_ff settles elsewhere."""
    heavy = JointSpaceLeg(PATIENT.leg_model().scaled(1.5), LEG.frame)
    results = []
    for leg in (LEG, heavy):
        plant = SimulatedPlant(leg, DEVICE.motors)
        for j, tau in (("knee", 4.0), ("ankle", 0.0)):
            emu = plant.emulators[j]
            emu.handle(special_frame_data(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
            emu.handle(encode_command(MitCommand(0.0, 0.0, 0.0, 0.5, tau), emu.spec).data, 0.0)
        plant.integrate(5000)
        results.append(plant.state.position[0])
    hang = hanging_pose(LEG)[0]
    assert results[1] - hang < 0.8 * (results[0] - hang)  # 4 N·m lifts a heavier shank less


class _BrokenLeg(JointSpaceLeg):
    def forward(self, position, velocity, torque):  # type: ignore[override]
        return math.inf, 0.0


def test_divergence_is_reported_not_published() -> None:
    plant = SimulatedPlant(_BrokenLeg(PATIENT.leg_model(), LEG.frame), DEVICE.motors)
    before = plant.state
    with pytest.raises(PlantDivergedError, match="not finite"):
        plant.integrate(3)
    assert plant.state == before  # the last finite state is kept


def test_construction_is_validated() -> None:
    with pytest.raises(ValueError, match="no motor for joint"):
        SimulatedPlant(LEG, {"knee": DEVICE.motors["knee"]})
    dup = dict(DEVICE.motors, ankle=JointMotorMap.from_model(
        "AK60-6", joint="ankle", can_id=1, torque_limit=10.0))
    with pytest.raises(ValueError, match="distinct"):
        SimulatedPlant(LEG, dup)
    with pytest.raises(ValueError, match="coulomb_friction"):
        SimulatedPlant(LEG, DEVICE.motors, coulomb_friction={"knee": -1.0})
    with pytest.raises(ValueError, match="unknown joint"):
        SimulatedPlant(LEG, DEVICE.motors, coulomb_friction={"hip": 1.0})
    with pytest.raises(ValueError, match="dt"):
        SimulatedPlant(LEG, DEVICE.motors, dt=0.0)
    with pytest.raises(ValueError, match="initial position"):
        SimulatedPlant(LEG, DEVICE.motors, initial_position=(math.nan, 0.0))
    with pytest.raises(ValueError, match="latency"):
        SimulatedPlant(LEG, DEVICE.motors, latency_s=-1.0)


# ----- scheduler ------------------------------------------------------------------------------


def test_scheduler_does_not_drift_under_jitter() -> None:
    import random

    rng = random.Random(3)
    sched = StepScheduler(DT, max_catch_up=10)
    t0 = 5000.123
    assert sched.due(t0) == 0 and sched.started
    total = 0
    for k in range(1, 100_001):
        now = t0 + k * DT + rng.uniform(0.0, 0.9 * DT)  # late timer, never a full period
        total += sched.due(now)
        # The plant's clock equals the wall clock to within one step, at every call.
        assert 0.0 <= sched.elapsed(now) - sched.sim_time < DT + 1e-9
    assert total == sched.steps == 100_000
    assert sched.skipped == 0
    assert sched.real_time_factor(t0 + 100.0) == pytest.approx(1.0, abs=1e-5)


def test_scheduler_exact_period_ticks() -> None:
    sched = StepScheduler(DT)
    sched.start(0.0)
    assert [sched.due(k * DT) for k in range(1, 1001)] == [1] * 1000
    assert sched.overruns == 0
    assert sched.due(1.0) == 0  # asking twice at the same time runs nothing more
    assert sched.next_due() == pytest.approx(1.001)


def test_scheduler_counts_overruns_and_skips_after_a_stall() -> None:
    sched = StepScheduler(DT, max_catch_up=10)
    sched.start(0.0)
    for k in range(1, 101):
        assert sched.due(k * DT) == 1
    assert sched.due(0.1 + 0.0025) == 2  # a 1.5-period-late tick: one step late
    assert (sched.late, sched.skipped) == (1, 0)
    assert sched.due(0.1025 + 0.050) == 10  # a 50 ms stall: 10 run, the rest skipped
    assert (sched.late, sched.skipped) == (10, 40)
    assert sched.overruns == 50
    # Afterwards the schedule is still on the wall clock: one step per period, no burst.
    assert [sched.due(0.1525 + k * DT) for k in range(1, 6)] == [1] * 5
    assert sched.steps == 117 and sched.sim_time == pytest.approx(0.117)
    assert sched.real_time_factor(0.1575) == pytest.approx(0.117 / 0.1575)


def test_scheduler_validation() -> None:
    with pytest.raises(ValueError):
        StepScheduler(0.0)
    with pytest.raises(ValueError):
        StepScheduler(DT, max_catch_up=0)
    assert math.isnan(StepScheduler(DT).real_time_factor(1.0))


def test_plant_advance_follows_the_scheduler(buses) -> None:
    plant, _ = make(buses, max_catch_up=4)
    assert plant.advance(10.0) == 0
    assert plant.advance(10.0105) == 4  # 10 due, 4 run, 6 skipped
    assert plant.scheduler.skipped == 6
    assert plant.state.time == pytest.approx(0.004)


def test_rest_pose_with_anatomical_stops_is_static():
    """From `rest_pose` with the stops on and no motor torque, the leg does not move."""
    from exo_ros.nodes.sim_plant import PASSIVE_RANGE
    from exo_ros.sim.plant import rest_pose

    leg = PATIENT.joint_space_leg()
    start = rest_pose(leg, PASSIVE_RANGE)
    assert PASSIVE_RANGE["ankle"][0] - 0.05 < start[1] < PASSIVE_RANGE["ankle"][0]
    plant = SimulatedPlant(leg, DEVICE.motors, None, initial_position=start,
                           passive_limits=PASSIVE_RANGE)
    plant.integrate(1000)
    end = plant.state
    assert end.position == pytest.approx(start, abs=1e-4)
    assert end.velocity == pytest.approx((0.0, 0.0), abs=1e-3)


def test_passive_stop_pushes_back():
    """A foot started in line with the shank (the paper's hanging pose) ends on its stop."""
    from exo_ros.nodes.sim_plant import PASSIVE_RANGE

    leg = PATIENT.joint_space_leg()
    plant = SimulatedPlant(leg, DEVICE.motors, None, initial_position=hanging_pose(leg),
                           passive_limits=PASSIVE_RANGE)
    plant.integrate(3000)
    assert plant.state.position[1] == pytest.approx(PASSIVE_RANGE["ankle"][0], abs=0.05)
