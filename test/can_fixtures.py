"""CAN fixtures on python-can's virtual bus: emulated AK motors (test_exo_can, ...), motors
that answer inside `send` (InlineMotors: no thread, no wall clock), a lock-step driver rig with
a fake clock on either, and a simulated plant answering in real time on a thread of its own."""

from __future__ import annotations

import collections
import itertools
import math
import threading
import time
from collections.abc import Mapping

import can

from exo_ros.canbus.ak_mit import MitCommand, decode_command
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.canbus.specs import MotorSpec


class EmulatedMotors:
    """Emulated motors answering on their own bus end, in a background thread.

    ``specs`` maps CAN id → motor spec. Every frame received is kept in ``received``; a motor
    answers standard-id frames to its id from ``positions[id]`` and ``velocities[id]`` (rad,
    rad/s). ``handled`` counts frames fully processed (reply sent): `wait_handled` lets a test
    with a fake clock step the driver in lock-step with the motors.
    """

    def __init__(self, channel: str, specs: Mapping[int, MotorSpec],
                 interface: str = "virtual") -> None:
        if interface == "udp_multicast":  # across processes (a node's bus), in the netns
            from exo_ros.canbus.bus import open_bus

            self.bus = open_bus(interface, channel)
        else:
            self.bus = can.Bus(interface=interface, channel=channel)
        self.emulators = {i: AkMotorEmulator(i, s) for i, s in specs.items()}
        self.positions = dict.fromkeys(self.emulators, 0.0)
        self.velocities = dict.fromkeys(self.emulators, 0.0)
        self.received: list[can.Message] = []
        self.handled = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.001)
            if msg is None:
                continue
            self.received.append(msg)
            emu = self.emulators.get(msg.arbitration_id)
            if emu is not None and not msg.is_extended_id:
                emu.set_state(self.positions[msg.arbitration_id],
                              self.velocities[msg.arbitration_id])
                reply = emu.handle(bytes(msg.data), time.monotonic())
                if reply is not None:
                    self.bus.send(can.Message(arbitration_id=emu.reply_arbitration_id,
                                              data=reply, is_extended_id=False))
            self.handled += 1

    def wait_handled(self, count: int, timeout: float = 5.0) -> None:
        """Wait until ``count`` frames have been processed (their replies are on the bus)."""
        deadline = time.monotonic() + timeout
        while self.handled < count:
            if time.monotonic() > deadline:
                raise TimeoutError(f"emulated motors handled {self.handled} of {count} frames")
            time.sleep(0.0002)

    def commands_to(self, can_id: int, since: int = 0) -> list[MitCommand]:
        """Every MIT command (special frames left out) received for ``can_id`` from index
        ``since`` of `received` on, decoded."""
        spec = self.emulators[can_id].spec
        return [decode_command(bytes(m.data), spec) for m in self.received[since:]
                if m.arbitration_id == can_id and bytes(m.data[:7]) != b"\xff" * 7]

    def frames_to(self, can_id: int) -> list[bytes]:
        """The data of every frame received for ``can_id``."""
        return [bytes(m.data) for m in self.received if m.arbitration_id == can_id]

    def last_command(self, can_id: int) -> MitCommand | None:
        """The latest MIT command (not a special frame) received for ``can_id``, decoded."""
        for msg in reversed(self.received):
            if msg.arbitration_id == can_id and bytes(msg.data[:7]) != b"\xff" * 7:
                return decode_command(bytes(msg.data), self.emulators[can_id].spec)
        return None

    def close(self) -> None:
        """Stop answering and shut the bus end down."""
        self._stop.set()
        self._thread.join(1)
        self.bus.shutdown()


class InlineMotors(can.BusABC):
    """Emulated motors answering inside `send`, no thread: each frame the driver sends is
    handled at once (at the fake clock's time) and the reply waits for the driver's next read,
    so the driver and the motors go in lock step and a test takes no wall time. `specs` are
    what the motors really speak, whatever the driver is configured for; `positions`,
    `velocities` and `torques` are what they report (motor units), `silent` the ids that
    answer nothing. The same reading interface as `EmulatedMotors` (`received`,
    `commands_to`, `last_command`, ...).
    """

    def __init__(self, specs: Mapping[int, MotorSpec], clock) -> None:
        super().__init__(channel="inline")
        self.emulators = {i: AkMotorEmulator(i, s) for i, s in specs.items()}
        self.positions = dict.fromkeys(specs, 0.0)
        self.velocities = dict.fromkeys(specs, 0.0)
        self.torques = dict.fromkeys(specs, 0.0)  # what each motor reports it produces
        self.silent: set[int] = set()
        #: Frames someone else puts on the bus before each reply (error frames, ...).
        self.noise: list[can.Message] = []
        self.echo = False
        self.clock = clock
        self.received: list[can.Message] = []
        self._replies: collections.deque[can.Message] = collections.deque()

    def send(self, msg, timeout=None):
        self.received.append(msg)
        if self.echo:  # like udp_multicast: the sender reads its own frames too
            self._replies.append(msg)
        for i, emu in self.emulators.items():
            if i in self.silent or not emu.accepts(msg.arbitration_id, msg.is_extended_id):
                continue
            emu.set_state(self.positions[i], self.velocities[i], self.torques[i])
            reply = emu.handle(bytes(msg.data), self.clock.t, msg.arbitration_id)
            self._replies.extend(self.noise)
            if reply is not None:
                self._replies.append(can.Message(
                    arbitration_id=emu.reply_arbitration_id, data=reply,
                    is_extended_id=emu.reply_is_extended_id))

    def _recv_internal(self, timeout):
        return (self._replies.popleft() if self._replies else None), False

    def inject(self, msg: can.Message) -> None:
        """A frame from someone else on the bus, read after the pending replies."""
        self._replies.append(msg)

    def torque_free(self) -> bool:
        """No motor produces torque (out of motor mode, or a zero command: a 12-bit torque
        field has no exact zero, half an LSB may be left)."""
        return all(abs(e.torque(0.3, 0.0)) <= e.spec.t_lsb / 2 + 1e-9
                   for e in self.emulators.values())

    def commands_to(self, can_id: int, since: int = 0) -> list[MitCommand]:
        """Every MIT command (special frames left out) received for ``can_id`` from index
        ``since`` of `received` on, decoded."""
        spec = self.emulators[can_id].spec
        return [decode_command(bytes(m.data), spec) for m in self.received[since:]
                if m.arbitration_id == can_id and bytes(m.data[:7]) != b"\xff" * 7]

    def frames_to(self, can_id: int) -> list[bytes]:
        """The data of every frame received for ``can_id``."""
        return [bytes(m.data) for m in self.received if m.arbitration_id == can_id]

    def last_command(self, can_id: int) -> MitCommand | None:
        """The latest MIT command (not a special frame) received for ``can_id``, decoded."""
        spec = self.emulators[can_id].spec
        for msg in reversed(self.received):
            if msg.arbitration_id == can_id and bytes(msg.data[:7]) != b"\xff" * 7:
                return decode_command(bytes(msg.data), spec)
        return None

    def close(self) -> None:
        """Nothing runs: the same ending as `EmulatedMotors` for the rigs."""


class SetClock:
    """A clock that reads exactly what the test set: boundaries are hit exactly."""

    def __init__(self, t: float = 10.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class FakeClock:
    """Monotonic fake time for MotorDriver(clock=...): `advance` moves it; each read adds 1 µs
    so that it strictly increases.
    """

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def shipped_device(firmware: str = "legacy"):
    """config/exoskeleton.yaml with every motor on `firmware`, as `exo_sim --firmware` builds
    it: same joints and ids, that profile's framing and ranges."""
    from paths import ROOT

    from exo_ros.calibration import load_device_file
    from exo_ros.device import session_firmware, validate_device

    device = load_device_file(ROOT / "config" / "exoskeleton.yaml")
    overrides, _ = session_firmware(device, firmware)
    return validate_device({**device.to_parameters(), **overrides}, "test")


def knee_ankle_maps(knee_id: int = 1, ankle_id: int = 2) -> dict:
    """The shipped device's two motors (AK70-10 knee with its frame range, AK60-6 ankle)."""
    from exo_ros.canbus.joint_map import JointMotorMap

    return {
        "knee": JointMotorMap.from_model("AK70-10", joint="knee", can_id=knee_id,
                                         torque_limit=25.0, position_range=(-0.17, 2.79)),
        "ankle": JointMotorMap.from_model("AK60-6", joint="ankle", can_id=ankle_id,
                                          direction=-1, torque_limit=15.0),
    }


class LockstepDriver:
    """A MotorDriver on a virtual bus with the emulated motors and a fake clock, run in lock
    step: `step` advances the clock, runs one cycle and waits until the motors have handled its
    frames, so each cycle sees the replies to the previous one and nothing depends on
    wall-clock timing (test_canbus_driver_safety, test_canbus_driver_edges).

    `bus_wrapper` wraps the driver's bus (a bus that loses frames); `sniff` adds a second bus
    on the channel that sees every frame, the ones that need no reply included. `inline`: the
    motors answer inside `send` (InlineMotors) instead of on a thread: the same lock step with
    no wall time spent waiting (no sniffer then). The patient's knee limits (12 N·m, 0..120°)
    are the defaults of `effort_limits` and `position_limits`.
    """

    KNEE_LIMIT = 12.0
    KNEE_RANGE = (0.0, 2.0944)
    _channels = itertools.count()

    def __init__(self, maps: Mapping | None = None, bus_wrapper=None, sniff: bool = False,
                 config=None, inline: bool = False, **driver_kwargs) -> None:
        from exo_ros.canbus.driver import DriverConfig, MotorDriver

        self.maps = maps or knee_ankle_maps()
        specs = {m.can_id: m.spec for m in self.maps.values()}
        self.clock = FakeClock()
        if inline:
            if sniff:
                raise ValueError("the inline motors are the bus: there is nothing to sniff")
            self.motors: EmulatedMotors | InlineMotors = InlineMotors(specs, self.clock)
            self.sniffer = None
            bus: can.BusABC = self.motors
        else:
            channel = f"lockstep-{next(self._channels)}"
            self.motors = EmulatedMotors(channel, specs)
            self.sniffer = can.Bus(interface="virtual", channel=channel) if sniff else None
            bus = can.Bus(interface="virtual", channel=channel)
        if bus_wrapper is not None:
            bus = bus_wrapper(bus)
        # Inline motors answer before `send` returns: a silent one is known at once, and the
        # start-up wait (wall clock) need not be long.
        config = config or DriverConfig(reply_timeout=0.02, command_timeout=0.05,
                                        ramp_time=0.2, startup_timeout=0.05 if inline else 0.5)
        driver_kwargs.setdefault("effort_limits", {"knee": self.KNEE_LIMIT})
        driver_kwargs.setdefault("position_limits", {"knee": self.KNEE_RANGE})
        self.driver = MotorDriver(bus, self.maps, config=config, clock=self.clock,
                                  **driver_kwargs)

    def settle(self) -> None:
        if isinstance(self.motors, EmulatedMotors):  # inline motors have answered already
            self.motors.wait_handled(sum(st.sent for st in self.driver.status.values()))

    def enable(self) -> None:
        self.clock.advance(0.01)
        self.driver.enable()
        self.settle()

    def step(self, dt: float = 0.002, **commands) -> None:
        """Advance `dt`, set `commands` (joint=effort or joint=(effort, position, velocity)),
        run one cycle and wait for the motors to handle its frames."""
        self.clock.advance(dt)
        for joint, value in commands.items():
            effort, position, velocity = (value if isinstance(value, tuple)
                                          else (value, None, None))
            self.driver.set_command(joint, effort, position, velocity)
        self.driver.cycle()
        self.settle()

    def run(self, seconds: float, dt: float = 0.002, **commands) -> None:
        for _ in range(round(seconds / dt)):
            self.step(dt, **commands)

    def mark(self) -> int:
        """How many frames the motors have received so far."""
        return len(self.motors.received)

    def last(self, can_id: int) -> MitCommand | None:
        return self.motors.last_command(can_id)

    def sniffed(self) -> list[can.Message]:
        """Every frame on the bus since the last call (the driver's and the motors')."""
        out = []
        while (msg := self.sniffer.recv(timeout=0.0)) is not None:
            out.append(msg)
        return out

    def close(self) -> None:
        self.driver.close()
        self.motors.close()
        if self.sniffer is not None:
            self.sniffer.shutdown()


class PlantThread:
    """A SimulatedPlant answering on a virtual bus in real time on its own thread, as the
    motors' firmware would (test_driver_plant_inprocess, test_driver_plant_v3)."""

    def __init__(self, channel: str, leg, motors: Mapping, initial=(0.0, 0.0)) -> None:
        from exo_ros.sim.plant import SimulatedPlant

        self.bus = can.Bus(interface="virtual", channel=channel)
        self.plant = SimulatedPlant(leg, motors, self.bus, initial_position=initial)
        self._stop = threading.Event()
        self.loops = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            self.plant.process_frames(now)
            self.plant.advance(now)
            self.loops += 1
            time.sleep(0.0003)

    def thread_idle(self, loops: int = 3, timeout: float = 1.0) -> None:
        """Wait until the plant thread has run `loops` more loops (drained the bus)."""
        target = self.loops + loops
        deadline = time.monotonic() + timeout
        while self.loops < target and time.monotonic() < deadline:
            time.sleep(0.0005)

    def pause(self) -> None:
        """Stop the thread: the leg stays where it is and answers only through `answer`."""
        self._stop.set()
        self.thread.join(2)

    def answer(self) -> int:
        """Answer the frames on the bus from the paused plant's state, without stepping it."""
        return self.plant.process_frames(time.monotonic())

    def close(self) -> None:
        self.pause()
        self.bus.shutdown()


def drive(driver, seconds: float, effort=(0.0, 0.0), velocity=None, period: float = 0.002,
          plant: PlantThread | None = None) -> list[float]:
    """The host's control loop: constant `effort` for `seconds` of wall time, or of plant time
    when `plant` is given (a plant thread starved on a loaded host then gets the time it needs
    to settle; ten times `seconds` of wall time at most); the fresh knee readings."""
    end = time.monotonic() + (10 * seconds if plant is not None else seconds)
    plant_end = plant.plant.state.time + seconds if plant is not None else math.inf
    knees = []
    while time.monotonic() < end and (plant is None or plant.plant.state.time < plant_end):
        driver.set_command("knee", effort[0], velocity=velocity)
        driver.set_command("ankle", effort[1], velocity=velocity)
        readings = driver.cycle()
        if readings["knee"].fresh:
            knees.append(readings["knee"].position)
        time.sleep(period)
    return knees
