"""Session metrics from a recorded bag, as a pure function of arrays (`compute_metrics`).

Per joint: tracking error of the slave (measured, /slave/joint_states) against the master
reference (/master/joint_states), commanded torque (/slave/joint_commands) peak and RMS, time in
saturation, and the watchdog/fault events. No ROS and no file access here: the session runner
calls `compute_metrics(load_session(bag))` and gets a dataclass back.

Definitions (SI units, angles in rad; the report shows degrees):

- error e = q_slave − q_master, with the master position linearly interpolated at each slave
  sample time. Times are the header stamps when both topics carry them (all non-zero, same
  clock), else the bag's receive times. Slave samples outside the master's time span, or inside
  a master gap longer than `max_gap`, are left out (a dropout is an event, not a tracking error).
- RMS = sqrt(mean(e²)), max = max |e| over the samples kept.
- RMS while following: the same over the samples at which exo_controller reported (its
  "exo_controller: control" diagnostics, before and after the sample) that it was following
  the master at full torque with its engagement complete: level OK, mode follow or assist,
  ramp and engage 1.00. The whole-session RMS includes the engagement from the seated rest pose and
  every fault, which are not tracking; NaN when the bag has no such diagnostics.
- torque: peak = max |τ|, RMS = sqrt(mean(τ²)) of the commanded effort.
- time in saturation: each command sample holds until the next one (at most `max_gap`, the last
  one the median period); summed where |τ| ≥ (1 − margin)·limit, margin = 1 % by default.
- events: a diagnostic status entering WARN, ERROR or STALE from another level (repeats at the
  same level are one event), and /estop becoming true. An event belongs to a joint when the
  status name contains the joint's name ("can_driver: knee motor"), otherwise to the system.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from exo_ros.recording.session import (
    COMMANDS,
    LEVEL_NAMES,
    MASTER,
    SLAVE,
    JointSeries,
    SessionData,
    StatusSample,
)

SATURATION_MARGIN = 0.01
MAX_GAP = 0.1  # s
CONTROL_STATUS = "exo_controller: control"


@dataclass(frozen=True)
class Event:
    """A watchdog/fault event: a status entering WARN/ERROR/STALE, or the e-stop."""

    time: float  # s since the start of the bag
    source: str  # diagnostic status name, or "/estop"
    level: str  # WARN, ERROR, STALE or ESTOP
    message: str
    joint: str | None = None


@dataclass(frozen=True)
class JointMetrics:
    """The numbers of one joint (rad, N·m, s). NaN where the bag has no data for them."""

    joint: str
    samples: int
    rms_error: float
    max_error: float
    max_error_time: float
    mean_error: float
    peak_torque: float
    rms_torque: float
    torque_limit: float | None
    saturation_time: float
    saturation_fraction: float
    events: tuple[Event, ...] = ()
    following_samples: int = 0
    following_rms_error: float = math.nan

    @property
    def rms_error_deg(self) -> float:
        """RMS tracking error in degrees."""
        return math.degrees(self.rms_error)

    @property
    def following_rms_error_deg(self) -> float:
        """RMS tracking error while following (engagement complete, no fault), degrees."""
        return math.degrees(self.following_rms_error)

    @property
    def max_error_deg(self) -> float:
        """Max tracking error in degrees."""
        return math.degrees(self.max_error)


@dataclass(frozen=True)
class SessionMetrics:
    """Everything `exo_report` tabulates; `to_dict` gives plain JSON-able values."""

    duration: float
    time_base: str
    joints: dict[str, JointMetrics]
    events: tuple[Event, ...]
    limits_source: str
    saturation_margin: float = SATURATION_MARGIN
    topic_counts: dict[str, int] = field(default_factory=dict)

    def event_counts(self) -> dict[str, int]:
        """Events per level."""
        out: dict[str, int] = {}
        for e in self.events:
            out[e.level] = out.get(e.level, 0) + 1
        return out

    def system_events(self) -> tuple[Event, ...]:
        """Events that name no joint (bus, controller, e-stop)."""
        return tuple(e for e in self.events if e.joint is None)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (NaN → None)."""
        def clean(value: Any) -> Any:
            if isinstance(value, float) and not math.isfinite(value):
                return None
            if isinstance(value, dict):
                return {k: clean(v) for k, v in value.items()}
            if isinstance(value, (list, tuple)):
                return [clean(v) for v in value]
            return value

        return clean(asdict(self))


def _sorted_valid(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keep = np.isfinite(y)
    t, y = t[keep], y[keep]
    order = np.argsort(t, kind="stable")
    return t[order], y[order]


def _stamps_usable(*series: JointSeries) -> bool:
    """Header stamps all set and on the same clock (their offsets to receive time agree)."""
    offsets = []
    for s in series:
        if len(s) == 0 or np.any(s.stamp_ns <= 0):
            return False
        offsets.append(float(np.median(s.log_ns - s.stamp_ns)))
    return max(offsets) - min(offsets) < 1e9


def time_base(reference: JointSeries | None, measured: JointSeries | None) -> str:
    """"stamp" when both series have usable header stamps, else "log" (receive time)."""
    if reference is None or measured is None:
        return "log"
    return "stamp" if _stamps_usable(reference, measured) else "log"


def tracking_error(reference: JointSeries, measured: JointSeries, *, base: str = "log",
                   max_gap: float = MAX_GAP) -> tuple[np.ndarray, np.ndarray]:
    """(receive time ns of the measured samples kept, e = measured − reference in rad)."""
    def times(s: JointSeries) -> np.ndarray:
        return (s.stamp_ns if base == "stamp" else s.log_ns).astype(np.int64)

    rt, rq = _sorted_valid(times(reference), reference.position)
    mt_all = times(measured)
    keep = np.isfinite(measured.position)
    mt, mq, mlog = mt_all[keep], measured.position[keep], measured.log_ns[keep]
    if len(rt) < 2 or len(mt) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    inside = (mt >= rt[0]) & (mt <= rt[-1])
    nxt = np.clip(np.searchsorted(rt, mt, side="left"), 1, len(rt) - 1)
    gap = (rt[nxt] - rt[nxt - 1]) * 1e-9
    exact = rt[np.clip(np.searchsorted(rt, mt), 0, len(rt) - 1)] == mt
    inside &= (gap <= max_gap) | exact
    ref = np.interp((mt - rt[0]).astype(float), (rt - rt[0]).astype(float), rq)
    return mlog[inside], (mq - ref)[inside]


def hold_durations(t_ns: np.ndarray, max_gap: float = MAX_GAP) -> np.ndarray:
    """How long each sample holds (s): to the next sample, capped; the last gets the median."""
    if len(t_ns) == 0:
        return np.zeros(0)
    if len(t_ns) == 1:
        return np.zeros(1)
    dt = np.diff(t_ns.astype(np.int64)).astype(float) * 1e-9  # int first: ns since 1970
    dt = np.clip(dt, 0.0, max_gap)
    return np.append(dt, float(np.median(dt)))


def saturation_time(t_ns: np.ndarray, effort: np.ndarray, limit: float,
                    margin: float = SATURATION_MARGIN, max_gap: float = MAX_GAP) -> float:
    """Seconds with |effort| ≥ (1 − margin)·limit (zero-order hold between samples)."""
    order = np.argsort(t_ns, kind="stable")
    t_ns, effort = t_ns[order], effort[order]
    hold = hold_durations(t_ns, max_gap)
    saturated = np.abs(effort) >= (1.0 - margin) * limit
    return float(np.sum(hold[saturated & np.isfinite(effort)]))


def _joint_of(name: str, joints: Sequence[str]) -> str | None:
    for joint in joints:
        if re.search(rf"\b{re.escape(joint)}\b", name, re.IGNORECASE):
            return joint
    return None


def detect_events(statuses: Iterable[StatusSample], estop: Iterable[tuple[int, bool]],
                  start_ns: int, joints: Sequence[str]) -> list[Event]:
    """Status transitions into WARN/ERROR/STALE and /estop rising edges, in time order."""
    events: list[Event] = []
    last: dict[str, int] = {}
    for st in sorted(statuses, key=lambda s: s.log_ns):
        before = last.get(st.name, 0)
        last[st.name] = st.level
        if st.level != before and st.level in (1, 2, 3):
            events.append(Event((st.log_ns - start_ns) * 1e-9, st.name,
                                LEVEL_NAMES.get(st.level, str(st.level)), st.message,
                                _joint_of(st.name, joints)))
    engaged = False
    for log_ns, data in sorted(estop):
        if data and not engaged:
            events.append(Event((log_ns - start_ns) * 1e-9, "/estop", "ESTOP", "e-stop engaged"))
        engaged = data
    events.sort(key=lambda e: e.time)
    return events


def _following(status: StatusSample) -> bool:
    values = dict(status.values)
    return (status.level == 0 and values.get("mode") in ("follow", "assist")
            and values.get("ramp") == "1.00" and values.get("engage", "1.00") == "1.00")


def following_mask(statuses: Iterable[StatusSample], t_ns: np.ndarray) -> np.ndarray:
    """True at the times `t_ns` (receive ns) that lie between two consecutive controller
    statuses which both say it was following (see the module docstring).
    """
    control = sorted((st.log_ns, _following(st)) for st in statuses
                     if st.name == CONTROL_STATUS)
    if len(control) < 2 or len(t_ns) == 0:
        return np.zeros(len(t_ns), dtype=bool)
    times = np.array([c[0] for c in control], dtype=np.int64)
    ok = np.array([c[1] for c in control], dtype=bool)
    after = np.searchsorted(times, t_ns, side="left")  # first status at or after t
    inside = (after > 0) & (after < len(times))
    mask = np.zeros(len(t_ns), dtype=bool)
    mask[inside] = ok[after[inside] - 1] & ok[after[inside]]
    return mask


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def compute_metrics(session: SessionData, *, saturation_margin: float = SATURATION_MARGIN,
                    max_gap: float = MAX_GAP,
                    limits: Mapping[str, float] | None = None) -> SessionMetrics:
    """The session's metrics (see the module docstring); `limits` overrides the bag's."""
    joints = session.joints
    limit_map = dict(limits) if limits is not None else dict(session.limits or {})
    limits_source = "given" if limits is not None else session.limits_source
    events = detect_events(session.statuses, session.estop, session.start_ns, joints)
    bases = set()
    per_joint: dict[str, JointMetrics] = {}
    for joint in joints:
        ref, meas = session.joint(MASTER, joint), session.joint(SLAVE, joint)
        if ref is not None and meas is not None:
            base = time_base(ref, meas)
            bases.add(base)
            t_err, err = tracking_error(ref, meas, base=base, max_gap=max_gap)
        else:
            t_err, err = np.zeros(0, dtype=np.int64), np.zeros(0)
        following = err[following_mask(session.statuses, t_err)]
        if len(err):
            i_max = int(np.argmax(np.abs(err)))
            max_err, max_t = float(abs(err[i_max])), (int(t_err[i_max]) - session.start_ns) * 1e-9
        else:
            max_err, max_t = math.nan, math.nan
        cmd = session.joint(COMMANDS, joint)
        limit = limit_map.get(joint)
        if cmd is not None and np.isfinite(cmd.effort).any():
            keep = np.isfinite(cmd.effort)
            effort, t_cmd = cmd.effort[keep], cmd.log_ns[keep]
            peak, rms_tau = float(np.max(np.abs(effort))), _rms(effort)
            total = float(np.sum(hold_durations(np.sort(t_cmd), max_gap)))
            if limit:
                sat = saturation_time(t_cmd, effort, limit, saturation_margin, max_gap)
                frac = sat / total if total > 0 else math.nan
            else:
                sat = frac = math.nan
        else:
            peak = rms_tau = sat = frac = math.nan
        per_joint[joint] = JointMetrics(
            joint=joint, samples=len(err), rms_error=_rms(err), max_error=max_err,
            max_error_time=max_t, mean_error=float(np.mean(err)) if len(err) else math.nan,
            peak_torque=peak, rms_torque=rms_tau, torque_limit=limit, saturation_time=sat,
            saturation_fraction=frac, events=tuple(e for e in events if e.joint == joint),
            following_samples=len(following), following_rms_error=_rms(following))
    base_name = {"stamp": "header stamps", "log": "receive time"}
    return SessionMetrics(
        duration=max(0, session.end_ns - session.start_ns) * 1e-9,
        time_base=" / ".join(base_name[b] for b in sorted(bases)) or "none",
        joints=per_joint, events=tuple(events), limits_source=limits_source,
        saturation_margin=saturation_margin, topic_counts=dict(session.topic_counts))
