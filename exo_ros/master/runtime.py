"""The master leg's runtime without ROS: what `master_leg` publishes, when, and what it reports.

Built from a frozen `MasterConfig` (the node's declared parameters), the device and the patient,
it owns the source:

* ``trajectory``: the exercise from the exercises file, scaled (``rom_scale``, ``offset.*``) and
  checked against the patient's joint limits once, at construction (a violation is a
  ConfigError naming the sample). The sample for clock time ``s`` is
  ``exercise.sample(s - start - start_delay)``: deterministic, so a recorded stamp says which
  sample it carries.
* ``can``: the master frame's passive motors (`exo_ros.master.can_source`) on their own bus; the
  configuration refusals (a velocity cut-off at or over half the rate, ids that are the slave's
  motors on the slave's bus) are ConfigErrors here, before the bus opens.

It counts what went out (published, stale cycles, tick durations) and turns the counts into one
`exo_ros.diagnostics.DiagRecord` per diagnostics period. Not thread-safe (one loop).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from exo_ros.canbus.errors import CanbusError
from exo_ros.device import Device, config_path
from exo_ros.diagnostics import DiagRecord, Level
from exo_ros.master.trajectory import Exercise, check_limits, load_exercise
from exo_ros.master.velocity import VelocityFilterConfig
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.patient import Patient
from exo_ros.schema import ConfigError

if TYPE_CHECKING:  # python-can only for the can source: imported where it opens the bus
    from exo_ros.master.can_source import MasterReading, PassiveMasterReader

__all__ = ["DEFAULT_EXERCISE", "RECORD_NAME", "SOURCES", "MasterConfig", "MasterRuntime"]

SOURCES = ("trajectory", "can")
DEFAULT_EXERCISE = "knee_sine_20deg_0p5hz"
#: The master's status on /diagnostics.
RECORD_NAME = "master_leg"
#: Below this fraction of `rate_hz` the achieved publish rate is a warning.
RATE_WARN_FRACTION = 0.9


@dataclass(frozen=True, slots=True)
class MasterConfig:
    """The master's declared parameters (`exo_ros.nodes.master_leg.parameter_specs`)."""

    source: str
    rate_hz: float
    exercise: str = DEFAULT_EXERCISE
    exercises_file: str = ""  # "" = the shipped config/exercises.yaml
    rom_scale: float = 1.0
    start_delay: float = 1.0  # s
    stale_timeout: float = 0.05  # s
    velocity_cutoff_hz: float = 20.0
    bus_interface: str = ""
    bus_channel: str = ""
    offsets: tuple[float, float] = (0.0, 0.0)  # rad, (knee, ankle)
    directions: tuple[int, int] = (1, 1)
    master_ids: tuple[int, int] = (1, 2)

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ConfigError(f"master_leg: source {self.source!r}: one of {', '.join(SOURCES)}")

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> MasterConfig:
        """From the node's parameter values, by their declared names."""
        return cls(source=values["source"], rate_hz=float(values["rate_hz"]),
                   exercise=values["exercise"], exercises_file=values["exercises_file"],
                   rom_scale=float(values["rom_scale"]),
                   start_delay=float(values["start_delay"]),
                   stale_timeout=float(values["stale_timeout"]),
                   velocity_cutoff_hz=float(values["velocity_cutoff_hz"]),
                   bus_interface=values["master_bus.interface"],
                   bus_channel=values["master_bus.channel"],
                   offsets=(float(values["offset.knee"]), float(values["offset.ankle"])),
                   directions=(int(values["direction.knee"]), int(values["direction.ankle"])),
                   master_ids=(int(values["master_ids.knee"]), int(values["master_ids.ankle"])))


class MasterRuntime:
    """The source, its samples and its counts; see the module."""

    def __init__(self, config: MasterConfig, device: Device, patient: Patient, *,
                 now: float, wall: float) -> None:
        """`now`: monotonic s (the diagnostics window starts there); `wall`: the CAN reader's
        start, system s. The trajectory's clock starts with `start`.
        """
        self.config = config
        self.device = device
        self.patient = patient
        self.start_ns = 0
        self.exercise: Exercise | None = None
        self.exercises_file = ""
        self.reader: PassiveMasterReader | None = None
        self.bus: Any = None
        self.published = 0
        self.stale_count = 0
        self.ticks = 0
        self.achieved_rate_hz = 0.0
        self._tick_sum = 0.0
        self._tick_max = 0.0
        self._window = (now, 0, 0, 0)  # time, published, stale, ticks
        if config.source == "trajectory":
            self._setup_trajectory()
        else:
            self._setup_can(wall)

    # ----- set-up -----------------------------------------------------------------------------

    def _setup_trajectory(self) -> None:
        c = self.config
        path = c.exercises_file or str(config_path("exercises.yaml"))
        exercise = load_exercise(path, c.exercise).scaled(c.rom_scale, c.offsets)
        check_limits(exercise, self.patient.limits,
                     f"patient {self.patient.id} ({self.patient.source})")
        self.exercise = exercise
        self.exercises_file = path

    def _setup_can(self, wall: float) -> None:
        from exo_ros.canbus.bus import open_bus
        from exo_ros.master.can_source import (
            PassiveMasterReader,
            master_joint_maps,
            master_protocol,
        )

        c, device = self.config, self.device
        if c.velocity_cutoff_hz >= 0.5 * c.rate_hz:
            raise ConfigError(f"node master_leg: parameter velocity_cutoff_hz: "
                              f"{c.velocity_cutoff_hz:g} Hz must be below rate_hz / 2 "
                              f"({0.5 * c.rate_hz:g} Hz)")
        ids = dict(zip(JOINT_NAMES, c.master_ids, strict=True))
        directions = dict(zip(JOINT_NAMES, c.directions, strict=True))
        try:
            maps = master_joint_maps(device, ids, directions)
            protocol = master_protocol(device, maps)
        except (ValueError, CanbusError) as exc:
            raise ConfigError(f"node master_leg: parameter master_ids: {exc}") from None
        interface, channel = c.bus_interface, c.bus_channel
        same_bus = (interface, channel) == (device.bus.interface, device.bus.channel)
        shared = sorted(set(ids.values()) & {m.can_id for m in device.motors.values()})
        if same_bus and shared:
            # Its zero-gain frames would interleave with can_driver's commands to the slave.
            raise ConfigError(
                f"node master_leg: parameter master_ids: ids {shared} are the slave leg's "
                f"motors on its bus {interface}:{channel}: the master frame would command the "
                "slave's motors; give it its own bus (master_bus.*) or ids (master_ids.*)")
        try:
            self.bus = open_bus(interface, channel, device.bus.bitrate, protocol.can_filters())
        except CanbusError as exc:
            raise ConfigError(f"node master_leg: {exc}") from None
        config = VelocityFilterConfig(c.velocity_cutoff_hz, c.stale_timeout)
        offsets = dict(zip(JOINT_NAMES, c.offsets, strict=True))
        self.reader = PassiveMasterReader(self.bus, protocol, maps, offsets, config)
        self.reader.start(wall)

    def start(self, start_ns: int) -> None:
        """The trajectory's time zero on the publishing clock (when the node's loop starts)."""
        self.start_ns = start_ns

    def start_line(self) -> str:
        """The node's first log line: the source and what it plays or reads."""
        c = self.config
        return (f"master_leg: source {c.source} at {c.rate_hz:g} Hz, "
                + (f"exercise {self.exercise.name} (rom_scale {c.rom_scale:g}, "
                   f"start_delay {c.start_delay:g} s)" if self.exercise is not None else
                   f"bus {c.bus_interface}:{c.bus_channel} ids "
                   f"{c.master_ids[0]}/{c.master_ids[1]}"))

    # ----- per tick (scalar work only) ---------------------------------------------------------

    def trajectory_sample(self, clock_ns: int) -> tuple[tuple[float, float], tuple[float, float]]:
        """(position, velocity) to publish stamped `clock_ns` (source trajectory)."""
        assert self.exercise is not None, "trajectory_sample: the source is can"
        t = (clock_ns - self.start_ns) * 1e-9 - self.config.start_delay
        sample = self.exercise.sample(t)
        self.published += 1
        return sample.position, sample.velocity

    def can_read(self, wall: float) -> MasterReading | None:
        """The master frame's replies read at `wall`: the reading to publish, or None when a
        joint is stale (counted; nothing is published).
        """
        assert self.reader is not None, "can_read: the source is trajectory"
        self.reader.poll(wall)
        reading = self.reader.read(wall)
        if not reading.valid:
            self.stale_count += 1
            return None
        self.published += 1
        return reading

    def can_command(self, wall: float) -> None:
        """The passive (zero-gain, zero-torque) command to each master motor, after the read."""
        assert self.reader is not None, "can_command: the source is trajectory"
        self.reader.command(wall)

    def account(self, took: float) -> None:
        """One tick that took `took` s (the loop's CPU budget is 1 / rate_hz)."""
        self.ticks += 1
        self._tick_sum += took
        if took > self._tick_max:
            self._tick_max = took

    # ----- diagnostics --------------------------------------------------------------------------

    def record(self, now: float, wall: float) -> DiagRecord:
        """The status since the last record: rates, counts, staleness (`now` monotonic s,
        `wall` system s). Starts the next window.
        """
        c = self.config
        t0, published0, stale0, ticks0 = self._window
        self._window = (now, self.published, self.stale_count, self.ticks)
        dt = max(now - t0, 1e-9)
        self.achieved_rate_hz = (self.published - published0) / dt
        stale_in_window = self.stale_count - stale0
        ticks = max(self.ticks - ticks0, 1)
        tick_mean_us, tick_max_us = 1e6 * self._tick_sum / ticks, 1e6 * self._tick_max
        self._tick_sum = self._tick_max = 0.0
        values = {
            "source": c.source,
            "rate_hz": f"{c.rate_hz:g}",
            "achieved_rate_hz": f"{self.achieved_rate_hz:.1f}",
            "published": str(self.published),
            "ticks": str(self.ticks),
            "tick_mean_us": f"{tick_mean_us:.0f}",
            "tick_max_us": f"{tick_max_us:.0f}",
            "stale_count": str(self.stale_count),
            "exercise": self.exercise.name if self.exercise is not None else "n/a",
            "patient": self.patient.id,
        }
        level, message = Level.OK, "publishing"
        if self.exercise is not None:
            values.update({
                "exercises_file": self.exercises_file,
                "trajectory_start_ns": str(self.start_ns),
                "start_delay_s": f"{c.start_delay:g}",
                "rom_scale": f"{c.rom_scale:g}",
                "offset.knee": f"{c.offsets[0]:g}",
                "offset.ankle": f"{c.offsets[1]:g}",
            })
        if self.reader is not None:
            values.update(self.reader.stats())
            silent = self.reader.silent(wall)
            if silent:
                message = "stale: " + "; ".join(silent)
                level = Level.ERROR if self.published == published0 else Level.WARN
            elif stale_in_window:
                level, message = Level.WARN, f"{stale_in_window} stale cycles"
        if level == Level.OK and self.achieved_rate_hz < RATE_WARN_FRACTION * c.rate_hz and \
                dt > 0.5 and published0 > 0:
            level, message = Level.WARN, (
                f"rate {self.achieved_rate_hz:.1f} Hz below {c.rate_hz:g} Hz")
        return DiagRecord(level, RECORD_NAME, message, f"master_leg/{c.source}",
                          tuple(values.items()))

    def close(self) -> None:
        """Take the master motors out of motor mode and close the bus (safe to call twice)."""
        try:
            if self.reader is not None:
                self.reader.stop()
        finally:
            if self.bus is not None:
                self.bus.shutdown()
                self.bus = None
