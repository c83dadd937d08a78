"""Synthetic session bags (no ROS graph): for tests, demos and the session runner's checks.

Messages are built and CDR-serialized with rosbags' ROS 2 Jazzy typestore and written either by
rosbags' own rosbag2 writer (a stand-in for ``ros2 bag record``: a different writer of the same
format) or by `BagWriter`, the writer behind ``exo_record``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from exo_ros.canbus.diagnostic_keys import BUS_RECORD, ENABLED_STATE, FAULT_NONE, BusKey
from exo_ros.control.diagnostics import (
    CONTROL_STATUS,
    ControlKey,
    Level,
    assist_kp_key,
    flag,
)
from exo_ros.recording.metadata import TopicInfo, qos_dict
from exo_ros.recording.schemas import SESSION_TOPICS, definition, typestore

#: (topic, receive time ns, message object of the Jazzy typestore)
Entry = tuple[str, int, Any]


def _time(ns: int) -> Any:
    t = typestore().types["builtin_interfaces/msg/Time"]
    return t(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def joint_state(stamp_ns: int, names: Sequence[str], position: Sequence[float] = (),
                velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> Any:
    """A sensor_msgs/JointState (empty arrays where not given, as ROS allows)."""
    types = typestore().types
    header = types["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id="")
    return types["sensor_msgs/msg/JointState"](
        header=header, name=list(names), position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64))


def diagnostic_array(stamp_ns: int,
                     statuses: Iterable[tuple[str, int, str, Mapping[str, str]]]) -> Any:
    """A diagnostic_msgs/DiagnosticArray from (name, level, message, key/values)."""
    types = typestore().types
    status_t = types["diagnostic_msgs/msg/DiagnosticStatus"]
    kv_t = types["diagnostic_msgs/msg/KeyValue"]
    header = types["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id="")
    return types["diagnostic_msgs/msg/DiagnosticArray"](header=header, status=[
        status_t(level=int(level), name=name, message=message, hardware_id="synthetic",
                 values=[kv_t(key=k, value=str(v)) for k, v in values.items()])
        for name, level, message, values in statuses])


def bool_msg(value: bool) -> Any:
    """A std_msgs/Bool."""
    return typestore().types["std_msgs/msg/Bool"](data=bool(value))


def _type_of(topic: str, msg: Any) -> str:
    return SESSION_TOPICS.get(topic) or msg.__msgtype__


def write_bag(path: str | Path, entries: Iterable[Entry], *, writer: str = "rosbags",
              storage: str = "mcap", custom_data: Mapping[str, str] | None = None) -> Path:
    """Write `entries` into a new bag directory with the chosen writer ("rosbags" or "exo")."""
    path = Path(path)
    entries = sorted(entries, key=lambda e: e[1])
    store = typestore()
    if writer == "exo":
        from exo_ros.recording.bag import BagWriter

        bag = BagWriter(path, custom_data=custom_data)
        channels: dict[str, int] = {}
        for topic, log_ns, msg in entries:
            if topic not in channels:
                msgtype = _type_of(topic, msg)
                msgdef, type_hash = definition(msgtype)
                channels[topic] = bag.add_topic(TopicInfo(topic, msgtype, msgdef, type_hash,
                                                          [qos_dict()]))
            bag.write(channels[topic], log_ns, store.serialize_cdr(msg, msg.__msgtype__))
        bag.close()
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as rosbags_bag:
        for key, value in (custom_data or {}).items():
            rosbags_bag.set_custom_data(key, value)
        conns: dict[str, Any] = {}
        for topic, log_ns, msg in entries:
            if topic not in conns:
                conns[topic] = rosbags_bag.add_connection(topic, _type_of(topic, msg),
                                                          typestore=store)
            rosbags_bag.write(conns[topic], log_ns, store.serialize_cdr(msg, msg.__msgtype__))
    return path


def _per_joint(value: Any, joint: str) -> Any:
    return value[joint] if isinstance(value, Mapping) else value


def exercise_session(start_ns: int, *, duration: float = 12.0, rate: float = 200.0,
                     frequency: float = 0.5, centre: float = 0.6,
                     amplitude: float | Mapping[str, float] = 0.3,
                     tracking_offset: float | Mapping[str, float] = 0.02,
                     share: float | Sequence[float] | Mapping[str, Any] = 0.3,
                     damping: float = 4.0, stiffness: float = 10.0,
                     patient_effort: bool = True, truth_bias: float | None = None,
                     assist_kp: Mapping[str, float] | None = None, faults: int = 0,
                     joints: Sequence[str] = ("knee", "ankle")) -> list[Entry]:
    """A synthetic exercise whose report numbers are known by construction.

    Master, per joint: q_m = centre + amplitude·sin(2π·f·t), sampled half a sample period off
    the crossings (t = (n + ½)/rate), so repetition k (1-based) is the period [k/f, (k+1)/f).
    Slave: q_m + `tracking_offset` (RMS error = |offset|, range of motion ≈ 2·amplitude), with
    its velocity. The joint's total actuating torque is τ = damping·q̇ + stiffness·(q_m − centre);
    the patient does α·τ (`/slave/patient_effort`, stamped with the slave's stamp), the motor
    (1 − α)·τ (`/slave/joint_states` effort), so the patient's share of the positive work is α
    exactly; `share` is α, or one α per period (period 0 is before the first repetition).
    `amplitude`, `tracking_offset` and `share` may be given per joint (a mapping).
    `truth_bias`: also `/sim/patient_effort` = estimate − bias. `assist_kp`: the controller's
    status carries `assist_kp.<joint>` (mode assist) every 0.5 s. `faults`: that many ERROR
    transitions of the driver's bus record (`BUS_RECORD`, with its state and fault).
    """
    n = int(round(duration * rate))
    t = (np.arange(n) + 0.5) / rate
    w = 2.0 * np.pi * frequency
    names = list(joints)
    q_m, q_s, qd, tau_p, tau_m = (np.zeros((n, len(names))) for _ in range(5))
    for c, joint in enumerate(names):
        a = _per_joint(amplitude, joint)
        q_m[:, c] = centre + a * np.sin(w * t)
        qd[:, c] = a * w * np.cos(w * t)
        q_s[:, c] = q_m[:, c] + _per_joint(tracking_offset, joint)
        tau = damping * qd[:, c] + stiffness * (q_m[:, c] - centre)
        alphas = _per_joint(share, joint)
        alphas = [alphas] if isinstance(alphas, (int, float)) else list(alphas)
        alpha = np.asarray(alphas, dtype=float)[
            np.minimum((t * frequency).astype(int), len(alphas) - 1)]
        tau_p[:, c], tau_m[:, c] = alpha * tau, (1.0 - alpha) * tau
    entries: list[Entry] = []
    for i in range(n):
        ns = start_ns + round(t[i] * 1e9)
        entries.append(("/master/joint_states", ns, joint_state(ns, names, q_m[i], qd[i])))
        entries.append(("/slave/joint_states", ns + 200_000,
                        joint_state(ns, names, q_s[i], qd[i], tau_m[i])))
        entries.append(("/slave/joint_commands", ns + 300_000,
                        joint_state(ns, names, effort=tau_m[i])))
        if patient_effort:
            entries.append(("/slave/patient_effort", ns + 400_000,
                            joint_state(ns, names, effort=tau_p[i])))
        if truth_bias is not None:
            entries.append(("/sim/patient_effort", ns + 400_000,
                            joint_state(ns, names, effort=tau_p[i] - truth_bias)))
    fault_ticks = set(range(2, 2 + 2 * faults, 2))  # ERROR at these status ticks, OK between
    for tick in range(1, int(duration / 0.5)):
        mode = "assist" if assist_kp else "follow"
        values = {ControlKey.MODE: mode, ControlKey.RAMP: "1.00", ControlKey.ENGAGE: "1.00",
                  ControlKey.MASTER_STALE: flag(False)}
        values.update({assist_kp_key(j): f"{kp:.3f}" for j, kp in (assist_kp or {}).items()})
        faulted = tick in fault_ticks
        state, fault = ("fault", "NO_REPLY") if faulted else (ENABLED_STATE, FAULT_NONE)
        bus_values: dict[str, str] = {BusKey.STATE: state, BusKey.FAULT: fault}
        stamp = start_ns + round(tick * 0.5e9)
        entries.append(("/diagnostics", stamp, diagnostic_array(stamp, [
            (CONTROL_STATUS, int(Level.OK), f"mode {mode}", values),
            (BUS_RECORD, 2 if faulted else 0, f"FAULT {fault}" if faulted else state,
             bus_values)])))
    return entries
