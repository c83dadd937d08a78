"""The simulated plant: the patient's leg, moved by emulated AK motors that sit on a real CAN bus.

Why: the CAN driver, the controller and the safety logic are exercised with the very frames they
will exchange with the real motors (same codec, same quantisation, same silence before ENTER, same
fault bytes), while the leg is the patient model they compensate. No ROS import: the tests run it
faster than real time on a python-can ``virtual`` bus with a synthetic clock.

Units are anatomical (knee flexion, ankle dorsiflexion; rad, rad/s, N·m) at the joints and
firmware units at the motors; `JointMotorMap` is the only conversion, applied in reverse here
(``motor = zero_offset + direction·joint_gear·joint``). The hot path is scalar ``math``.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from types import MappingProxyType
from typing import Any

import can

from exo_ros.canbus.cia402 import Cia402Spec
from exo_ros.canbus.emulator import AkMotorEmulator
from exo_ros.canbus.joint_map import JointMotorMap
from exo_ros.canbus.poll import drain
from exo_ros.errors import ExoError
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.model.simulate import rk4
from exo_ros.schema import Field
from exo_ros.sim.patient import SimulatedPatient

__all__ = [
    "FrameCounters",
    "PlantDivergedError",
    "PlantState",
    "SimulatedPlant",
    "StepScheduler",
    "hanging_pose",
]

HALF_PI = 0.5 * math.pi
#: "Leave this fault as it is" (for temperature, None already means "back to the model").
_KEEP: Any = object()


class PlantDivergedError(ExoError, RuntimeError):
    """The integrated state became non-finite (gains far too stiff for ``dt``)."""


def hanging_pose(leg: JointSpaceLeg) -> tuple[float, float]:
    """Static rest pose with zero torque: shank hanging, foot in line with it.

    In anatomical angles that is knee = thigh_pitch + π/2 (π/2 seated, 0 standing) and
    ankle = −π/2, which is outside any patient's range of motion: the model's foot is passive.
    """
    return leg.frame.from_model(-HALF_PI, 0.0)


def rest_pose(leg: JointSpaceLeg, passive_limits: Mapping[str, tuple[float, float]] | None,
              stiffness: float = 50.0) -> tuple[float, float]:
    """Static pose with zero motor torque, the anatomical stops included.

    Without stops it is `hanging_pose`. With them the foot rests on its stop (sagging into it
    by holding torque / stiffness) and the knee hangs where the whole leg's centre of mass is
    below it (zero knee gravity torque, found by bisection around the hanging knee angle).
    """
    knee, ankle = hanging_pose(leg)
    if not passive_limits:
        return knee, ankle
    lo, hi = passive_limits.get("ankle", (-math.inf, math.inf))
    stop = lo if ankle < lo else hi if ankle > hi else None
    if stop is not None:
        ankle = stop
    for _ in range(8):
        if stop is not None and stiffness:
            # The stop's spring carries the foot: k (stop − ankle) = holding torque at ankle.
            ankle = stop - leg.gravity_torque(knee, ankle)[1] / stiffness
        a, b = knee - 1.0, knee + 1.0
        ga = leg.gravity_torque(a, ankle)[0]
        for _ in range(60):
            mid = 0.5 * (a + b)
            gm = leg.gravity_torque(mid, ankle)[0]
            if (gm > 0.0) == (ga > 0.0):
                a, ga = mid, gm
            else:
                b = mid
        knee = 0.5 * (a + b)
    return knee, ankle


def _number(name: str, value: float, *, lo: float | None = None, positive: bool = False
            ) -> float:
    """`value` as a finite float, at least `lo` (above 0 when `positive`); else ConfigError
    (a ValueError) naming `name`, the value and the allowed range.
    """
    bound = 0.0 if positive else lo
    return float(Field(name, float, "", lo=bound, lo_open=positive).check(value))


class StepScheduler:
    """How many fixed steps are due at ``now``: step k is due at ``t0 + k·dt``.

    Why: counting from the start time instead of from the previous call keeps the plant's clock on
    the monotonic clock whatever the timer jitter, so it never drifts. After a stall it runs at
    most ``max_catch_up`` steps in one call and skips the rest (the plant then lags the wall
    clock by ``skipped·dt``, visible as a real-time factor below 1) rather than freezing the bus
    while it integrates a long backlog.

    Counters: ``steps`` run, ``late`` (run in a catch-up burst, i.e. after their own slot had
    passed by a full period), ``skipped`` (never run); ``overruns = late + skipped``.
    """

    __slots__ = ("_next", "_t0", "dt", "late", "max_catch_up", "skipped", "steps")

    def __init__(self, dt: float, max_catch_up: int = 50) -> None:
        self.dt = _number("dt", dt, positive=True)
        if isinstance(max_catch_up, bool) or not isinstance(max_catch_up, int) or max_catch_up < 1:
            raise ValueError(f"max_catch_up must be an int >= 1, got {max_catch_up!r}")
        self.max_catch_up = max_catch_up
        self._t0: float | None = None
        self._next = 0
        self.steps = 0
        self.late = 0
        self.skipped = 0

    def start(self, now: float) -> None:
        """(Re)start the schedule at ``now``; the first step is due one period later."""
        self._t0 = now
        self._next = 0
        self.steps = self.late = self.skipped = 0

    @property
    def started(self) -> bool:
        """Whether :meth:`start` (or a first :meth:`due`) has fixed t0."""
        return self._t0 is not None

    @property
    def overruns(self) -> int:
        """Steps that were late or skipped."""
        return self.late + self.skipped

    @property
    def sim_time(self) -> float:
        """Plant time integrated so far, s."""
        return self.steps * self.dt

    def elapsed(self, now: float) -> float:
        """Monotonic time since the start, s (0 before it)."""
        return 0.0 if self._t0 is None else now - self._t0

    def real_time_factor(self, now: float) -> float:
        """Integrated plant time / elapsed time since the start (NaN before one period)."""
        elapsed = self.elapsed(now)
        return self.sim_time / elapsed if elapsed > 0.0 else math.nan

    def next_due(self) -> float | None:
        """Monotonic time at which the next step is due (None before the start)."""
        return None if self._t0 is None else self._t0 + (self._next + 1) * self.dt

    def due(self, now: float) -> int:
        """Steps to run now (the caller runs exactly that many); the first call starts the clock."""
        t0 = self._t0
        if t0 is None:
            self.start(now)
            return 0
        # The 1e-6 of a step absorbs round-off in t0 + k·dt; it cannot accumulate.
        target = math.floor((now - t0) / self.dt + 1e-6)
        n = target - self._next
        if n <= 0:
            return 0
        self._next = target
        if n > self.max_catch_up:
            self.skipped += n - self.max_catch_up
            n = self.max_catch_up
        self.late += n - 1
        self.steps += n
        return n


@dataclass(frozen=True, slots=True)
class PlantState:
    """True plant state, anatomical (knee, ankle): what the sensors would see without errors.

    ``effort`` is the joint torque the motors produced, averaged over the last step (RK4
    weights), without friction; ``time`` is the integrated plant time (s), all steps counted.
    """

    time: float
    position: tuple[float, float]
    velocity: tuple[float, float]
    effort: tuple[float, float]


@dataclass(slots=True)
class FrameCounters:
    """Bus traffic as the plant saw it; every frame received lands in exactly one bucket."""

    rx: int = 0  # frames received
    accepted: int = 0  # addressed to one of our motors, 8 bytes, handed to its emulator
    foreign: int = 0  # other ids (incl. the other firmware's framing), remote and error frames
    malformed: int = 0  # one of our ids but not 8 data bytes
    host_bound: int = 0  # on a reply id: our own replies echoed (udp_multicast), other motors'
    tx: int = 0  # replies sent
    dropped: int = 0  # replies suppressed by the drop_replies fault
    send_errors: int = 0  # bus.send failed (e.g. ENOBUFS); the reply is lost, the plant goes on
    recv_errors: int = 0  # bus.recv raised; draining stops for this call

    def as_dict(self) -> dict[str, int]:
        """Plain dict (diagnostics, logs)."""
        return asdict(self)


class SimulatedPlant:
    """Patient leg + one `AkMotorEmulator` per joint, stepped by fixed-step RK4.

    The motors' impedance law is evaluated at every RK4 stage, as the firmware's current loop
    runs far faster than ``dt``; the reported torque is the RK4-weighted mean over the step.
    Viscous friction is the patient model's; Coulomb friction (smoothed with tanh) is optional.

    Example:
        >>> from exo_ros.canbus.joint_map import JointMotorMap
        >>> from exo_ros.model import JointSpaceLeg, LegModel
        >>> leg = JointSpaceLeg(LegModel.from_anthropometrics(65.0, 1.70))
        >>> maps = {j: JointMotorMap.from_model("AK70-10", joint=j, can_id=i, torque_limit=20.0)
        ...         for i, j in ((1, "knee"), (2, "ankle"))}
        >>> plant = SimulatedPlant(leg, maps, initial_position=(0.0, 0.0))
        >>> plant.integrate(1000)
        >>> plant.state.position[0] > 1.0  # the straight leg has fallen
        True
    """

    def __init__(
        self,
        leg: JointSpaceLeg,
        motors: Mapping[str, JointMotorMap],
        bus: can.BusABC | None = None,
        *,
        dt: float = 1e-3,
        initial_position: tuple[float, float] | None = None,
        initial_velocity: tuple[float, float] = (0.0, 0.0),
        coulomb_friction: Mapping[str, float] | None = None,
        coulomb_velocity: float = 0.05,
        motor_torque_limits: Mapping[str, float] | None = None,
        encoder_noise_std: float = 0.0,
        seed: int | None = None,
        latency_s: float = 0.0,
        max_catch_up: int = 50,
        master_id: int = 0,
        max_frames_per_call: int = 256,
        emulator_options: Mapping[str, Any] | None = None,
        passive_limits: Mapping[str, tuple[float, float]] | None = None,
        passive_stiffness: float = 50.0,
        passive_damping: float = 1.0,
        patient: SimulatedPatient | None = None,
    ) -> None:
        """Build the plant; ``bus=None`` gives the physics alone (no frames).

        ``passive_limits`` (rad per joint) model the joint's anatomical stops: beyond them a
        spring of ``passive_stiffness`` (N·m/rad) with ``passive_damping`` (N·m·s/rad) pushes
        back, so a relaxed foot hangs plantarflexed instead of in line with the shank (the
        paper's free pendulum, ankle −90°, which no real ankle reaches).

        ``coulomb_friction`` and ``motor_torque_limits`` are per joint (N·m; the latter at the
        motor, below the spec's range, e.g. a peak-current limit). ``encoder_noise_std`` is in
        motor rad on the reported position only (the firmware's own law sees the true angle).
        ``coulomb_velocity`` is the tanh smoothing (rad/s); it is raised where needed so that the
        friction's slope stays stable for RK4 at ``dt`` (see :attr:`coulomb_velocities`).
        ``patient`` adds a simulated patient's voluntary torque at the joints, evaluated once per
        step (`exo_ros.sim.patient`).
        """
        missing = [j for j in JOINT_NAMES if j not in motors]
        if missing:
            raise ValueError(f"no motor for joint(s) {', '.join(missing)}; got {sorted(motors)}")
        ids = [motors[j].can_id for j in JOINT_NAMES]
        if len(set(ids)) != len(ids):
            raise ValueError(f"motor CAN ids must be distinct, got {ids}")
        if master_id in ids:
            raise ValueError(f"master_id {master_id} is also a motor id")
        self._leg = leg
        self._bus = bus
        self._closed = False
        self._dt = _number("dt", dt, positive=True)
        self.scheduler = StepScheduler(self._dt, max_catch_up)
        self.counters = FrameCounters()
        self._master_id = master_id
        if isinstance(max_frames_per_call, bool) or not isinstance(max_frames_per_call, int) or (
                max_frames_per_call < 1):
            raise ValueError(f"max_frames_per_call must be an int >= 1, got {max_frames_per_call}")
        self._max_frames = max_frames_per_call
        self._maps = MappingProxyType({j: motors[j] for j in JOINT_NAMES})
        options = dict(emulator_options or {})
        #: CiA 402 drives (every motor's spec a Cia402Spec): CANopen frames, broadcast
        #: NMT/SYNC, several frames per answer (`exo_ros.sim.cia402_drive.PlantDrive`).
        self._canopen = all(isinstance(m.spec, Cia402Spec) for m in self._maps.values())
        #: AkMotorEmulator, or PlantDrive (the same attributes the plant and sim_plant read).
        self._emus: MappingProxyType[str, Any]
        if self._canopen:
            from exo_ros.sim.cia402_drive import PlantDrive

            drive_options = {k: v for k, v in options.items()
                             if k in ("over_temperature_c", "ambient_c")}
            self._emus = MappingProxyType({j: PlantDrive(m.can_id, m.spec, **drive_options)
                                           for j, m in self._maps.items()})
            self._routes = {}
            node_ids = [m.can_id for m in self._maps.values()]
            self._reply_ids = frozenset((base + i, False) for i in node_ids
                                        for base in (0x080, 0x180, 0x280, 0x580, 0x700))
            self._drive_rx = frozenset({0x000, 0x080} | {base + i for i in node_ids
                                                         for base in (0x200, 0x600)}
                                       | set(range(0x701, 0x780)) - {0x700 + i for i in node_ids})
        else:
            self._emus = MappingProxyType({
                j: AkMotorEmulator(m.can_id, m.spec, master_id=master_id, **options)
                for j, m in self._maps.items()})
            # Routing by (identifier, extended): each emulator listens in its firmware's framing.
            self._routes = {key: (j, e) for j, e in self._emus.items() for key in e.command_ids}
            self._reply_ids = frozenset({(master_id, False)} | {
                (e.reply_arbitration_id, e.reply_is_extended_id) for e in self._emus.values()})
        coulomb = dict(coulomb_friction or {})
        limits = dict(motor_torque_limits or {})
        for name, table in (("coulomb_friction", coulomb), ("motor_torque_limits", limits)):
            unknown = sorted(set(table) - set(JOINT_NAMES))
            if unknown:
                raise ValueError(f"{name}: unknown joint(s) {', '.join(unknown)}")
        for j in JOINT_NAMES:
            coulomb[j] = _number(f"coulomb_friction[{j}]", coulomb.get(j, 0.0), lo=0.0)
            if j in limits:
                limits[j] = _number(f"motor_torque_limits[{j}]", limits[j], positive=True)
        self._coulomb = coulomb
        inf = math.inf
        self._passive = {j: tuple(float(v) for v in (passive_limits or {}).get(j, (-inf, inf)))
                         for j in JOINT_NAMES}
        for j, (lo, hi) in self._passive.items():
            if not lo < hi:
                raise ValueError(f"passive limits of {j} must be increasing, got {(lo, hi)}")
        self._passive_gains = (_number("passive_stiffness", passive_stiffness, lo=0.0),
                               _number("passive_damping", passive_damping, lo=0.0))
        self._motor_limits = {j: limits.get(j, math.inf) for j in JOINT_NAMES}
        self._coulomb_velocity = self._stable_smoothing(
            _number("coulomb_velocity", coulomb_velocity, positive=True))
        self._noise_std = _number("encoder_noise_std", encoder_noise_std, lo=0.0)
        self._rng = random.Random(seed)
        self._latency = _number("latency_s", latency_s, lo=0.0)
        self._joint_latency = dict.fromkeys(JOINT_NAMES, 0.0)
        self._queue: list[tuple[float, int, int, bool, bytes]] = []
        self._seq = itertools.count()
        self._effort_motor = [0.0, 0.0]
        self.patient = patient
        self._qk = self._qa = self._wk = self._wa = 0.0
        self._time = 0.0
        self.reset(initial_position, initial_velocity)
        if self._canopen:
            for emu in self._emus.values():  # power-up: boot-up messages, pre-operational
                for arbitration_id, data in emu.boot():
                    self._send(arbitration_id, data)

    # ----- configuration and state --------------------------------------------------------

    @property
    def leg(self) -> JointSpaceLeg:
        """The plant's leg (may differ from the controller's: model error is the point)."""
        return self._leg

    @property
    def dt(self) -> float:
        """Integration step, s."""
        return self._dt

    @property
    def motors(self) -> Mapping[str, JointMotorMap]:
        """Joint → motor maps, ordered (knee, ankle)."""
        return self._maps

    @property
    def emulators(self) -> Mapping[str, AkMotorEmulator]:
        """Joint → emulated driver (read-only mapping; the drivers themselves are live)."""
        return self._emus

    @property
    def coulomb_velocities(self) -> dict[str, float]:
        """Effective tanh smoothing velocity per joint, rad/s."""
        return dict(self._coulomb_velocity)

    @property
    def latency_s(self) -> float:
        """Bus latency added to every reply, s (per-joint fault latency comes on top)."""
        return self._latency

    @latency_s.setter
    def latency_s(self, value: float) -> None:
        self._latency = _number("latency_s", value, lo=0.0)

    @property
    def encoder_noise_std(self) -> float:
        """Standard deviation of the Gaussian noise on the reported position, motor rad."""
        return self._noise_std

    @property
    def pending_replies(self) -> int:
        """Replies waiting in the latency queue."""
        return len(self._queue)

    @property
    def state(self) -> PlantState:
        """True joint state (anatomical) and the joint torques the motors produced."""
        mk, ma = self._effort_motor
        mapk, mapa = self._maps["knee"], self._maps["ankle"]
        return PlantState(
            self._time,
            (self._qk, self._qa),
            (self._wk, self._wa),
            (mapk.direction * mapk.joint_gear * mapk.torque_scale * mk,
             mapa.direction * mapa.joint_gear * mapa.torque_scale * ma),
        )

    def reset(self, position: tuple[float, float] | None = None,
              velocity: tuple[float, float] = (0.0, 0.0)) -> None:
        """Put the leg at ``position`` (default: hanging at rest) with ``velocity``."""
        if position is None:
            position = hanging_pose(self._leg)
        qk, qa = (_number(f"initial position {j}", v) for j, v in zip(JOINT_NAMES, position,
                                                                      strict=True))
        wk, wa = (_number(f"initial velocity {j}", v) for j, v in zip(JOINT_NAMES, velocity,
                                                                      strict=True))
        self._qk, self._qa, self._wk, self._wa = qk, qa, wk, wa
        self._effort_motor = [0.0, 0.0]
        self._sync_emulators()

    # ----- faults -------------------------------------------------------------------------

    def set_fault(
        self,
        joint: str,
        *,
        drop_replies: bool | None = None,
        freeze_encoder: bool | None = None,
        temperature_c: float | None = _KEEP,
        error_code: int | None = None,
        latency_s: float | None = None,
        reply_dlc: int | None = None,
    ) -> None:
        """Inject or clear faults on one joint's motor; arguments left out are unchanged.

        ``temperature_c``: reported temperature (°C); None, NaN or a negative value gives the
        thermal model back. ``error_code``: the reply's error byte (0 = none; a fatal code also
        removes torque, as the firmware does). ``latency_s``: extra delay of this motor's replies.
        ``reply_dlc``: 8, or 6 for firmware without temperature/error bytes.
        """
        emu = self._emulator(joint)
        if drop_replies is not None:
            emu.drop_replies = bool(drop_replies)
        if freeze_encoder is not None:
            thawed = emu.freeze_encoder and not freeze_encoder
            emu.freeze_encoder = bool(freeze_encoder)
            if thawed:
                self._sync_emulators()  # the encoder reads the true angle again from now on
        if temperature_c is not _KEEP:
            if temperature_c is None or temperature_c != temperature_c or temperature_c < 0.0:
                emu.temperature_override_c = None
            else:
                emu.temperature_override_c = _number("temperature_c", temperature_c)
        if error_code is not None:
            if isinstance(error_code, bool) or not isinstance(error_code, int) or not (
                    0 <= error_code <= 0xFF):
                raise ValueError(f"error_code must be an int in 0..255, got {error_code!r}")
            emu.error_code = error_code
        if latency_s is not None:
            self._joint_latency[joint] = _number("latency_s", latency_s, lo=0.0)
        if reply_dlc is not None:
            if reply_dlc not in (6, 8):
                raise ValueError(f"reply_dlc must be 6 or 8, got {reply_dlc!r}")
            emu.reply_dlc = reply_dlc

    def clear_faults(self, joint: str | None = None) -> None:
        """Back to a healthy motor (one joint, or all)."""
        for j in (JOINT_NAMES if joint is None else (joint,)):
            self.set_fault(j, drop_replies=False, freeze_encoder=False, temperature_c=None,
                           error_code=0, latency_s=0.0, reply_dlc=8)

    def active_faults(self) -> dict[str, dict[str, Any]]:
        """Joint → injected faults that differ from a healthy motor (empty when none)."""
        out: dict[str, dict[str, Any]] = {}
        for j, emu in self._emus.items():
            faults: dict[str, Any] = {}
            if emu.drop_replies:
                faults["drop_replies"] = True
            if emu.freeze_encoder:
                faults["freeze_encoder"] = True
            if emu.temperature_override_c is not None:
                faults["temperature_c"] = emu.temperature_override_c
            if emu.error_code:
                faults["error_code"] = emu.error_code
            if self._joint_latency[j]:
                faults["latency_s"] = self._joint_latency[j]
            if emu.reply_dlc != 8:
                faults["reply_dlc"] = emu.reply_dlc
            if faults:
                out[j] = faults
        return out

    def _emulator(self, joint: str) -> AkMotorEmulator:
        try:
            return self._emus[joint]
        except KeyError:
            raise ValueError(f"unknown joint {joint!r}; joints: {', '.join(JOINT_NAMES)}") from None

    def close(self) -> None:
        """Release the bus the plant answers on (nothing if ``bus=None``); safe to call twice."""
        if self._bus is not None and not self._closed:
            self._bus.shutdown()
        self._closed = True

    def __enter__(self) -> SimulatedPlant:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ----- frames -------------------------------------------------------------------------

    def process_frames(self, now: float) -> int:
        """Drain the bus without blocking, answer our motors' frames, send due replies.

        Returns the number of frames received. Replies carry the state of the last step; with a
        latency they leave at the first call at or after ``now + latency``.
        """
        bus = self._bus
        received = 0
        if bus is not None:

            def answer(msg: can.Message) -> bool:
                self._on_frame(msg, now)
                return True  # every frame received counts, ours or not

            received = drain(bus, answer, limit=self._max_frames,
                             recv_errors=(can.CanError, OSError),
                             on_recv_error=self._count_recv_error)
        if self._queue:
            self._flush(now)
        return received

    def _count_recv_error(self, exc: BaseException) -> None:
        self.counters.recv_errors += 1

    def _on_frame(self, msg: can.Message, now: float) -> None:
        c = self.counters
        c.rx += 1
        if msg.is_error_frame or msg.is_remote_frame:
            c.foreign += 1
            return
        if self._canopen:
            self._on_canopen_frame(msg, now)
            return
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        hit = self._routes.get(key)
        if hit is None:
            if key in self._reply_ids:
                c.host_bound += 1
            else:
                c.foreign += 1
            return
        data = msg.data
        if len(data) != 8:
            c.malformed += 1
            return
        c.accepted += 1
        joint, emu = hit
        reply = emu.handle(data, now, msg.arbitration_id)
        if reply is None:
            if emu.drop_replies and emu.motor_mode and not emu.is_silent(now):
                c.dropped += 1
            return
        latency = self._latency + self._joint_latency[joint]
        if latency > 0.0:
            heapq.heappush(self._queue, (now + latency, next(self._seq),
                                         emu.reply_arbitration_id, emu.reply_is_extended_id,
                                         reply))
        else:
            self._send(emu.reply_arbitration_id, reply, emu.reply_is_extended_id)

    def _on_canopen_frame(self, msg: can.Message, now: float) -> None:
        """Every drive sees every host frame (NMT and SYNC are broadcast); each answers with
        the frames it sends (SDO replies, TPDOs at SYNC), after the plant's latency.
        """
        c = self.counters
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        if key in self._reply_ids:
            c.host_bound += 1
            return
        if msg.is_extended_id or msg.arbitration_id not in self._drive_rx:
            c.foreign += 1
            return
        c.accepted += 1
        for joint, emu in self._emus.items():
            frames = emu.handle(msg.arbitration_id, msg.data, now)
            latency = self._latency + self._joint_latency[joint]
            for arbitration_id, data in frames:
                if latency > 0.0:
                    heapq.heappush(self._queue, (now + latency, next(self._seq),
                                                 arbitration_id, False, data))
                else:
                    self._send(arbitration_id, data)

    def _flush(self, now: float) -> None:
        queue = self._queue
        while queue and queue[0][0] <= now:
            _, _, arbitration_id, extended, data = heapq.heappop(queue)
            self._send(arbitration_id, data, extended)

    def _send(self, arbitration_id: int, data: bytes, extended: bool = False) -> None:
        bus = self._bus
        if bus is None:
            return
        try:
            bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                 is_extended_id=extended))
        except (can.CanError, OSError):
            self.counters.send_errors += 1
            return
        self.counters.tx += 1

    # ----- physics ------------------------------------------------------------------------

    def advance(self, now: float) -> int:
        """Run the steps the scheduler says are due at ``now``; returns how many ran."""
        n = self.scheduler.due(now)
        if n:
            self._run(n)
        for emu in self._emus.values():
            frames = emu.advance(now)  # thermal model; a CiA 402 drive's heartbeat
            if frames:
                for arbitration_id, data in frames:
                    self._send(arbitration_id, data)
        if n:
            self._sync_emulators()
        return n

    def integrate(self, steps: int) -> None:
        """Run ``steps`` steps now, outside the schedule (tests, benchmarks, warm-up)."""
        if steps > 0:
            self._run(steps)
            self._sync_emulators()

    def _run(self, n: int) -> None:
        """``n`` `rk4` steps; the motor law and friction are evaluated at every stage, and the
        reported motor torque is the last step's RK4-weighted mean of the stage torques.
        """
        forward = self._leg.forward
        tanh = math.tanh
        mk_map, ma_map = self._maps["knee"], self._maps["ankle"]
        torque_k = self._emus["knee"].torque
        torque_a = self._emus["ankle"].torque
        offk, offa = mk_map.zero_offset, ma_map.zero_offset
        dgk = mk_map.direction * mk_map.joint_gear
        dga = ma_map.direction * ma_map.joint_gear
        ck = dgk * mk_map.torque_scale
        ca = dga * ma_map.torque_scale
        limk, lima = self._motor_limits["knee"], self._motor_limits["ankle"]
        fck, fca = self._coulomb["knee"], self._coulomb["ankle"]
        vsk, vsa = self._coulomb_velocity["knee"], self._coulomb_velocity["ankle"]
        coulomb = fck > 0.0 or fca > 0.0
        plk, phk = self._passive["knee"]
        pla, pha = self._passive["ankle"]
        kps, kds = self._passive_gains

        patient = self.patient
        voluntary = [0.0, 0.0]
        # (knee, ankle) motor torque of each stage of the current step, in rk4's call order.
        stage_torques: list[tuple[float, float]] = []
        record, forget = stage_torques.append, stage_torques.clear

        def accel(q: tuple[float, float], w: tuple[float, float]) -> tuple[float, float]:
            qk, qa = q
            wk, wa = w
            mk = torque_k(offk + dgk * qk, dgk * wk)
            if mk > limk:
                mk = limk
            elif mk < -limk:
                mk = -limk
            ma = torque_a(offa + dga * qa, dga * wa)
            if ma > lima:
                ma = lima
            elif ma < -lima:
                ma = -lima
            tk = ck * mk + voluntary[0]
            ta = ca * ma + voluntary[1]
            if coulomb:
                tk -= fck * tanh(wk / vsk)
                ta -= fca * tanh(wa / vsa)
            if qk < plk:
                tk += kps * (plk - qk) - kds * wk
            elif qk > phk:
                tk += kps * (phk - qk) - kds * wk
            if qa < pla:
                ta += kps * (pla - qa) - kds * wa
            elif qa > pha:
                ta += kps * (pha - qa) - kds * wa
            record((mk, ma))
            return forward(q, w, (tk, ta))

        dt = self._dt
        q, w = (self._qk, self._qa), (self._wk, self._wa)
        t = self._time
        for _ in range(n):
            forget()
            if patient is not None:
                voluntary[0], voluntary[1] = patient.torque(t, q, w)
            q, w = rk4(accel, q, w, dt)
            t += dt
        (qk, qa), (wk, wa) = q, w
        m_k = m_a = 0.0
        if stage_torques:
            (m1k, m1a), (m2k, m2a), (m3k, m3a), (m4k, m4a) = stage_torques
            m_k = (m1k + 2.0 * (m2k + m3k) + m4k) / 6.0
            m_a = (m1a + 2.0 * (m2a + m3a) + m4a) / 6.0
        if not (math.isfinite(qk) and math.isfinite(qa) and math.isfinite(wk)
                and math.isfinite(wa)):
            raise PlantDivergedError(
                f"plant state is not finite after {n} step(s) of {dt:g} s (knee {qk}, ankle {qa}):"
                " motor gains too stiff for the step, or a bad torque")
        self._qk, self._qa, self._wk, self._wa = qk, qa, wk, wa
        self._effort_motor = [m_k, m_a]
        self._time += n * dt

    def _sync_emulators(self) -> None:
        """Hand the new motion to the drivers (encoder noise goes on the reported angle only)."""
        qs = (self._qk, self._qa)
        ws = (self._wk, self._wa)
        noise = self._noise_std
        gauss = self._rng.gauss
        for i, (joint, emu) in enumerate(self._emus.items()):
            m = self._maps[joint]
            dg = m.direction * m.joint_gear
            position = m.zero_offset + dg * qs[i]
            if noise:
                position += gauss(0.0, noise)
            emu.set_state(position, dg * ws[i], self._effort_motor[i])

    def _stable_smoothing(self, velocity: float) -> dict[str, float]:
        """Smoothing velocity per joint, raised so the friction slope F/v keeps RK4 stable at dt.

        The slope acts like a viscous gain on the lightest direction of the leg; keeping
        ``dt·F/(v·λmin(M))`` ≤ 1 leaves RK4 (stable up to about 2.8) a margin.
        """
        dyn = self._leg.dynamics
        lam_min = math.inf
        for i in range(33):
            (m11, m12), (_, m22) = dyn.mass_matrix(math.pi * i / 32)
            half_trace = 0.5 * (m11 + m22)
            lam_min = min(lam_min, half_trace - math.hypot(0.5 * (m11 - m22), m12))
        return {j: max(velocity, self._dt * self._coulomb[j] / lam_min) for j in JOINT_NAMES}
