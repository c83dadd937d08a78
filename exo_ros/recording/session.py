"""Read a session bag (ours, ``ros2 bag record``'s or rosbags') into arrays, with rosbags.

Everything the metrics need, nothing ROS: joint series per topic and joint, diagnostics status
samples, /estop samples, and the torque limits with where they came from. Times are kept twice:
the receive (log) time of the bag, and the header stamp; `metrics` chooses which to align on.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from exo_ros.errors import ExoError
from exo_ros.model.identify import IdentificationError, SlaveRecord
from exo_ros.recording.metadata import read_metadata
from exo_ros.safety.estop import ANONYMOUS, EstopSources, source_messages

MASTER, SLAVE, COMMANDS, SIM = (
    "/master/joint_states", "/slave/joint_states", "/slave/joint_commands", "/sim/joint_states")
#: The controller's estimate of the patient's own torque (effort only, N·m, stamped with the
#: slave state's stamp), and the simulated patient's true torque (ground truth, sim_plant).
PATIENT_EFFORT, SIM_PATIENT_EFFORT = "/slave/patient_effort", "/sim/patient_effort"
JOINT_TOPICS = (MASTER, SLAVE, COMMANDS, SIM, PATIENT_EFFORT, SIM_PATIENT_EFFORT)
DIAGNOSTICS, ESTOP, ESTOP_SOURCES = "/diagnostics", "/estop", "/estop/sources"
#: The operator console's actions (exo_console): one DiagnosticArray per action, status name
#: "exo_console: <action>", message = what was done, values `source` (who) and `time`.
CONSOLE_EVENTS = "/console/events"
JOINTS = ("knee", "ankle")
PATIENT_FILE = "patient.yaml"

#: Diagnostic status levels (diagnostic_msgs/DiagnosticStatus).
LEVEL_NAMES = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


class BagReadError(ExoError, RuntimeError):
    """The bag cannot be read (missing, truncated: run the recover command, ...)."""


@dataclass
class JointSeries:
    """One joint on one topic: samples in arrival order (NaN where a field was absent)."""

    log_ns: np.ndarray
    stamp_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __len__(self) -> int:
        return len(self.log_ns)


@dataclass(frozen=True)
class StatusSample:
    """One DiagnosticStatus as received."""

    log_ns: int
    name: str
    level: int
    message: str
    values: tuple[tuple[str, str], ...] = ()


@dataclass
class SessionData:
    """What a session bag holds, as plain arrays."""

    source: str
    start_ns: int
    end_ns: int
    series: dict[str, dict[str, JointSeries]] = field(default_factory=dict)
    statuses: list[StatusSample] = field(default_factory=list)
    #: The e-stop's combined level after each /estop or /estop/sources message (the OR of its
    #: sources, as the nodes combine them: `exo_ros.safety.estop`).
    estop: list[tuple[int, bool]] = field(default_factory=list)
    #: Who pressed: (log_ns, source id) at each press edge of a source.
    estop_presses: list[tuple[int, str]] = field(default_factory=list)
    limits: dict[str, float] | None = None
    limits_source: str = "none"
    patient_id: str | None = None
    topic_counts: dict[str, int] = field(default_factory=dict)
    #: The patient file stored with the bag (text) and where it was found, None if none.
    patient_yaml: str | None = None
    patient_source: str = "none"
    #: The console's actions (/console/events), each as a status sample, in log order.
    actions: list[StatusSample] = field(default_factory=list)

    def joint(self, topic: str, joint: str) -> JointSeries | None:
        """The series of `joint` on `topic`, None if never seen."""
        return self.series.get(topic, {}).get(joint)

    @property
    def joints(self) -> tuple[str, ...]:
        """Joints seen on any joint topic, knee and ankle first."""
        seen = {j for per in self.series.values() for j in per}
        return tuple([j for j in JOINTS if j in seen] + sorted(seen - set(JOINTS)))


class _SeriesBuilder:
    def __init__(self) -> None:
        self.cols: dict[str, list[list[float]]] = {}

    def add(self, log_ns: int, stamp_ns: int, names: Iterable[str], position: Any,
            velocity: Any, effort: Any) -> None:
        names = list(names)
        n = len(names)
        pos = list(position) if len(position) == n else [math.nan] * n
        vel = list(velocity) if len(velocity) == n else [math.nan] * n
        eff = list(effort) if len(effort) == n else [math.nan] * n
        for i, name in enumerate(names):
            col = self.cols.setdefault(name, [[], [], [], [], []])
            col[0].append(log_ns)
            col[1].append(stamp_ns)
            col[2].append(pos[i])
            col[3].append(vel[i])
            col[4].append(eff[i])

    def build(self) -> dict[str, JointSeries]:
        out = {}
        for name, (log, stamp, pos, vel, eff) in self.cols.items():
            out[name] = JointSeries(np.asarray(log, dtype=np.int64),
                                    np.asarray(stamp, dtype=np.int64),
                                    np.asarray(pos, dtype=float), np.asarray(vel, dtype=float),
                                    np.asarray(eff, dtype=float))
        return out


def limits_from_patient_text(text: str, source: str) -> dict[str, float] | None:
    """``joint_limits.<joint>.max_effort`` of a patient parameters YAML (N·m), None if absent."""
    import yaml

    from exo_ros.schema import flatten

    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError:
        return None
    if not isinstance(document, Mapping):
        return None
    block = document.get("/**", {})
    params = flatten(block.get("ros__parameters", {})) if isinstance(block, Mapping) else {}
    limits = {}
    for key, value in params.items():
        parts = key.split(".")
        if (len(parts) == 3 and parts[0] == "joint_limits" and parts[2] == "max_effort"
                and isinstance(value, (int, float)) and not isinstance(value, bool)
                and value > 0):
            limits[parts[1]] = float(value)
    return limits or None


def patient_id_from_text(text: str) -> str | None:
    """``patient.id`` of a patient file, if any."""
    import yaml

    try:
        document = yaml.safe_load(text)
        return str(document["/**"]["ros__parameters"]["patient"]["id"])
    except (yaml.YAMLError, KeyError, TypeError):
        return None


def limits_from_diagnostics(statuses: Iterable[StatusSample], joints: Iterable[str]
                            ) -> dict[str, float] | None:
    """Torque limits published in diagnostics: the last value of a limit key per joint.

    Keys recognised: ``<joint>_limit``, ``<joint>_max_effort``, ``<joint>_torque_limit`` (as
    `exo_controller: torque` publishes) in any status, and ``max_effort``, ``torque_limit``,
    ``effort_limit`` in a status whose name contains the joint (e.g. "can_driver: knee motor").
    """
    joints = list(joints)
    limits: dict[str, float] = {}
    for st in statuses:
        lowered = st.name.lower()
        for key, value in st.values:
            for joint in joints:
                if key in (f"{joint}_limit", f"{joint}_max_effort", f"{joint}_torque_limit") or (
                        key in ("max_effort", "torque_limit", "effort_limit")
                        and joint in lowered):
                    try:
                        number = float(value)
                    except ValueError:
                        continue
                    if math.isfinite(number) and number > 0:
                        limits[joint] = number
    return limits or None


def _patient_text(bag_dir: Path, info: Mapping[str, Any] | None) -> tuple[str, str] | None:
    """The stored patient file: BAG/patient.yaml, metadata custom_data, or an MCAP attachment."""
    path = bag_dir / PATIENT_FILE
    if path.is_file():
        return path.read_text(encoding="utf-8"), f"patient file {path.name} stored with the bag"
    custom = (info or {}).get("custom_data") or {}
    if custom.get("exo_ros.patient_yaml"):
        return str(custom["exo_ros.patient_yaml"]), "patient file in metadata custom_data"
    for mcap_path in sorted(bag_dir.glob("*.mcap")):
        try:
            from mcap.reader import make_reader

            with open(mcap_path, "rb") as f:
                for att in make_reader(f).iter_attachments():
                    if att.name == PATIENT_FILE:
                        return att.data.decode("utf-8"), "patient file attached to the MCAP"
        except Exception:  # attachments are optional, never fatal
            continue
    return None


class _EstopLevel:
    """The e-stop's level through a bag: its sources combined by the nodes' own core.

    Each identified message is taken at its own stamp (it was fresh when sent; freshness and
    replay are the nodes' concern, not the recording's), in the order the bag logged them.
    """

    def __init__(self) -> None:
        self._sources = EstopSources()
        self.levels: list[tuple[int, bool]] = []
        self.presses: list[tuple[int, str]] = []

    def anonymous(self, log_ns: int, pressed: bool) -> None:
        count = self._sources.press_count
        self._sources.anonymous(pressed, log_ns * 1e-9)
        self._note(log_ns, count, ANONYMOUS)

    def identified(self, log_ns: int, array: Any) -> None:
        for message in source_messages(array):
            count = self._sources.press_count
            self._sources.identified(message, log_ns * 1e-9, message.stamp)
            self._note(log_ns, count, message.source)

    def _note(self, log_ns: int, count_before: int, source: str) -> None:
        if self._sources.press_count != count_before:
            self.presses.append((log_ns, source))
        self.levels.append((log_ns, self._sources.engaged))


def load_session(bag: str | Path) -> SessionData:
    """Read a bag directory (or a single .mcap/.db3 file) with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2 import ReaderError
    from rosbags.typesys import Stores, get_typestore

    bag = Path(bag)
    if not bag.exists():
        raise BagReadError(f"{bag}: no such bag")
    bag_dir = bag if bag.is_dir() else bag.parent
    builders = {t: _SeriesBuilder() for t in JOINT_TOPICS}
    statuses: list[StatusSample] = []
    actions: list[StatusSample] = []
    estop = _EstopLevel()
    counts: dict[str, int] = {}
    try:
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            start, end = reader.start_time, reader.end_time
            wanted = [c for c in reader.connections
                      if c.topic in builders
                      or c.topic in (DIAGNOSTICS, ESTOP, ESTOP_SOURCES, CONSOLE_EVENTS)]
            for conn, log_ns, raw in reader.messages(connections=wanted):
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
                msg: Any = reader.deserialize(raw, conn.msgtype)  # the msgtype's dataclass
                if conn.topic in builders and conn.msgtype == "sensor_msgs/msg/JointState":
                    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                    builders[conn.topic].add(log_ns, stamp, msg.name, msg.position,
                                             msg.velocity, msg.effort)
                elif conn.topic in (DIAGNOSTICS, CONSOLE_EVENTS) and \
                        conn.msgtype == "diagnostic_msgs/msg/DiagnosticArray":
                    into = statuses if conn.topic == DIAGNOSTICS else actions
                    for st in msg.status:
                        level = st.level if isinstance(st.level, int) else int.from_bytes(
                            bytes(st.level), "little")
                        into.append(StatusSample(
                            log_ns, st.name, int(level), st.message,
                            tuple((kv.key, kv.value) for kv in st.values)))
                elif conn.topic == ESTOP and conn.msgtype == "std_msgs/msg/Bool":
                    estop.anonymous(log_ns, bool(msg.data))
                elif conn.topic == ESTOP_SOURCES and \
                        conn.msgtype == "diagnostic_msgs/msg/DiagnosticArray":
                    estop.identified(log_ns, msg)
    except (AnyReaderError, ReaderError) as exc:
        hint = ""
        if "magic" in str(exc).lower() or "footer" in str(exc).lower():
            hint = f" (an interrupted recording? run: exo_record --recover {bag_dir})"
        raise BagReadError(f"{bag}: {exc}{hint}") from None
    except FileNotFoundError as exc:
        raise BagReadError(f"{bag}: {exc} (run: exo_record --recover {bag_dir})") from None
    session = SessionData(source=str(bag), start_ns=int(start) if counts else 0,
                          end_ns=int(end) if counts else 0,
                          series={t: b.build() for t, b in builders.items() if b.cols},
                          statuses=statuses, estop=estop.levels,
                          estop_presses=estop.presses, topic_counts=counts, actions=actions)
    info = read_metadata(bag_dir)
    patient = _patient_text(bag_dir, info)
    if patient is not None:
        session.patient_yaml, session.patient_source = patient
        session.limits = limits_from_patient_text(patient[0], patient[1])
        session.patient_id = patient_id_from_text(patient[0])
        if session.limits:
            session.limits_source = patient[1]
    if not session.limits:
        session.limits = limits_from_diagnostics(statuses, session.joints or JOINTS)
        session.limits_source = "diagnostics" if session.limits else "none"
    return session


def slave_record(session: SessionData) -> SlaveRecord:
    """The session's /slave/joint_states as the `SlaveRecord` that `exo_ros.model.identify`
    fits: the messages that carry both joints, on their header stamps (receive time if
    unstamped). IdentificationError when there is nothing to identify from.
    """
    knee, ankle = session.joint(SLAVE, "knee"), session.joint(SLAVE, "ankle")
    if knee is None or ankle is None or len(knee) == 0 or len(ankle) == 0:
        raise IdentificationError(
            f"{session.source}: no {SLAVE} with both knee and ankle: nothing to identify from")
    stamped = bool(np.all(knee.stamp_ns > 0) and np.all(ankle.stamp_ns > 0))
    tk = knee.stamp_ns if stamped else knee.log_ns
    ta = ankle.stamp_ns if stamped else ankle.log_ns
    common, ik, ia = np.intersect1d(tk, ta, assume_unique=False, return_indices=True)
    if not np.isfinite(knee.effort[ik]).any():
        raise IdentificationError(f"{session.source}: {SLAVE} carries no effort (the motors' "
                                  "measured torque): nothing to identify from")
    return SlaveRecord(
        t=(common - common[0]) * 1e-9 if len(common) else np.zeros(0),
        position=np.column_stack([knee.position[ik], ankle.position[ia]]),
        velocity=np.column_stack([knee.velocity[ik], ankle.velocity[ia]]),
        effort=np.column_stack([knee.effort[ik], ankle.effort[ia]]),
        source=session.source)
