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
  the master at full torque with its engagement complete: level OK, mode follow, assist or
  mirror_gait (with a gait period), ramp and engage 1.00. In mirror_gait the reference is what
  the controller replays, the master half a gait period earlier: e = q_slave(t) −
  q_master(t − T/2), T the gait period in the latest control status before the sample (it is
  published about once a second and changes slowly). The whole-session RMS includes the
  engagement from the seated rest pose and every fault, which are not tracking, and is always
  against the master itself; NaN when the bag has no such diagnostics.
- frequency response (`exo_ros.recording.frequency`): per joint, the slave's measured
  position against the master's (interpolated at the slave's samples, as for the error) over
  the longest stretch of following (the whole overlap when the bag has no controller
  statuses): gain (dB) and phase (deg) against frequency, the −3 dB bandwidth and the peak.
  Only where the master sweeps at least two octaves (the `chirp` exercise); absent otherwise.
- torque: peak = max |τ|, RMS = sqrt(mean(τ²)) of the commanded effort.
- time in saturation: each command sample holds until the next one (at most `max_gap`, the last
  one the median period); summed where |τ| ≥ (1 − margin)·limit, margin = 1 % by default.
- events: a diagnostic status entering WARN, ERROR or STALE from another level (repeats at the
  same level are one event), and /estop becoming true. An event belongs to a joint when the
  status name contains the joint's name ("can_driver: knee motor"), otherwise to the system.
- repetitions: the exercise's cycles, from the master knee position q_m (receive time): the
  intervals between successive upward crossings of its mean over the recording (crossing times
  linearly interpolated). With hysteresis: a crossing counts only once q_m has been below
  mean − 10 % of its range (max − min) since the last one; a master knee moving less than 2°
  has no repetitions. Before the first and after the last crossing is no repetition.
- range of motion: the median over the repetitions of each one's max − min of the measured
  slave position; RMS over the repetitions: the median of each one's tracking-error RMS. The
  median is the typical repetition: one that holds the engagement from rest, or a fault's
  fall, does not move it. NaN without repetitions.
- participation (only when the bag has /slave/patient_effort, the controller's estimate of the
  patient's own torque τ_p): at each /slave/joint_states sample, the powers the patient and the
  device put into the joint, P_p = τ_p·q̇ and P_d = τ_m·q̇ (τ_m = the measured motor torque,
  /slave/joint_states effort; q̇ its velocity; τ_p linearly interpolated at the slave's
  samples, on the header stamps when both topics carry them). Positive work over an interval:
  W_p = ∫ max(P_p, 0) dt, W_d = ∫ max(P_d, 0) dt (each sample held until the next, at most
  `max_gap`); the patient's share = W_p / (W_p + W_d), NaN when both are 0. Negative work
  (braking) is left out of the share; the patient's is reported (W_brake = ∫ max(−P_p, 0) dt).
  Per joint: per repetition, over all repetitions together, and over the whole recording.
  Gravity's work belongs to neither. /sim/patient_effort (the simulated patient's true torque)
  gets the same figures, and the estimate's RMS error against it (N·m).
- assistance level: the `assist_kp.<joint>` values (N·m/rad) in the "exo_controller: control"
  statuses (present only while the controller is in assist mode): samples, mean, min, max.
- master link: the age of the master sample at the tick that used it (wall clock − its header
  stamp: transport, the link and the wait for the tick), from the controller statuses' 1-s
  windows (`master_age_at_use_p50_ms` / `_p99_ms` / `_max_ms`): the median of their p50, the
  largest p99 and the largest max; and the fallbacks: entries into the master-stale fallback
  (a status with `master_stale` "true" or warning MASTER_TIMEOUT; in a bag recorded before
  the key existed, one saying "master data stale") after the master had been
  fresh once (waiting for the master at the start is not one). With the master on another
  host the age needs the two clocks synchronised (NTP/PTP); the fallback does not (it times
  the arrivals on the controller's steady clock).
- who stopped the session: its first fault, and whether the host (a starved thread, by the
  loops' own longest periods) rather than the patient or the device caused it
  (`exo_ros.recording.host_stop`).
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from exo_ros.control.diagnostics import CONTROL_STATUS, ControlKey
from exo_ros.recording.frequency import FrequencyResponse, frequency_response
from exo_ros.recording.host_stop import SessionStop, who_stopped
from exo_ros.recording.session import (
    COMMANDS,
    LEVEL_NAMES,
    MASTER,
    PATIENT_EFFORT,
    SIM_PATIENT_EFFORT,
    SLAVE,
    JointSeries,
    SessionData,
    StatusSample,
)

SATURATION_MARGIN = 0.01
MAX_GAP = 0.1  # s
ASSIST_KEY = ControlKey.ASSIST_KP_PREFIX
MASTER_AGE_KEYS = ControlKey.MASTER_AGE_AT_USE
#: Old bags only: recorded before the control status had `master_stale`, they say it in the
#: message alone.
OLD_BAG_STALE_MESSAGE = "master data stale"
#: Repetition segmentation: hysteresis as a fraction of the master knee's range, and the
#: smallest range that is an exercise at all (rad).
REPETITION_HYSTERESIS = 0.1
MIN_REPETITION_RANGE = math.radians(2.0)


@dataclass(frozen=True)
class Event:
    """A watchdog/fault event: a status entering WARN/ERROR/STALE, or the e-stop."""

    time: float  # s since the start of the bag
    source: str  # diagnostic status name, or "/estop"
    level: str  # WARN, ERROR, STALE or ESTOP
    message: str
    joint: str | None = None


@dataclass(frozen=True)
class Action:
    """An operator's action from the console (/console/events): who started, stopped or
    pressed STOP, and when.
    """

    time: float  # s since the start of the bag
    action: str  # start | finish | stop | release | reset | refused
    source: str  # who: the console's client
    message: str


def console_actions(samples: Iterable[StatusSample], start_ns: int) -> tuple[Action, ...]:
    """The console's action records, in time order."""
    out = []
    for st in sorted(samples, key=lambda s: s.log_ns):
        values = dict(st.values)
        out.append(Action((st.log_ns - start_ns) * 1e-9, st.name.removeprefix("exo_console: "),
                          values.get("source", "unknown"), st.message))
    return tuple(out)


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
    range_of_motion: float = math.nan
    repetition_rms_error: float = math.nan

    @property
    def range_of_motion_deg(self) -> float:
        """Range of motion used in the repetitions, degrees."""
        return math.degrees(self.range_of_motion)

    @property
    def repetition_rms_error_deg(self) -> float:
        """RMS tracking error over the repetitions, degrees."""
        return math.degrees(self.repetition_rms_error)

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
class Repetition:
    """One exercise cycle: between two successive upward crossings of the master knee's mean."""

    index: int  # 1, 2, ...
    start: float  # s since the start of the bag (receive time)
    end: float


@dataclass(frozen=True)
class WorkShare:
    """Positive mechanical work on one joint by the patient and by the device over an interval
    (J), and the patient's share of it (see the module docstring).
    """

    start: float  # s since the start of the bag
    end: float
    patient_work: float
    device_work: float
    share: float  # W_p / (W_p + W_d); NaN when both are 0
    patient_braking_work: float  # ∫ max(−τ_p·q̇, 0) dt: the patient resisting the motion


@dataclass(frozen=True)
class JointParticipation:
    """One joint's work shares: per repetition, all repetitions together, the whole recording."""

    joint: str
    samples: int  # slave samples with q̇, τ_m and τ_p
    session: WorkShare
    all_repetitions: WorkShare
    repetitions: tuple[WorkShare, ...] = ()


@dataclass(frozen=True)
class Participation:
    """The patient's participation from `source` (the estimate), with the simulated truth."""

    source: str
    joints: dict[str, JointParticipation]
    truth_source: str | None = None
    truth: dict[str, JointParticipation] = field(default_factory=dict)
    estimate_rms_error: dict[str, float] = field(default_factory=dict)  # N·m, vs the truth


@dataclass(frozen=True)
class AssistLevel:
    """The assist mode's stiffness for one joint over the statuses that carry it (N·m/rad)."""

    joint: str
    samples: int
    mean_kp: float
    min_kp: float
    max_kp: float


@dataclass(frozen=True)
class MasterLink:
    """The master samples' age at use (ms) over the controller statuses carrying it, and the
    master-stale fallbacks (see the module docstring).
    """

    statuses: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    fallbacks: int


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
    repetitions: tuple[Repetition, ...] = ()
    participation: Participation | None = None  # None: /slave/patient_effort not recorded
    assistance: dict[str, AssistLevel] = field(default_factory=dict)  # {}: not recorded
    master_link: MasterLink | None = None  # None: no master age in the diagnostics
    actions: tuple[Action, ...] = ()  # the console's actions; (): none recorded
    stop: SessionStop | None = None  # the first fault and who caused it (host_stop); None: none
    #: per joint; a joint is absent when its master swept no band (not a `chirp` session)
    frequency_response: dict[str, FrequencyResponse] = field(default_factory=dict)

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
                   max_gap: float = MAX_GAP, delay_ns: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(receive time ns of the measured samples kept, e = measured − reference in rad).

    `delay_ns`, one per measured sample: the reference is taken that much earlier
    (mirror_gait's half gait period, `reference_delay`).
    """
    def times(s: JointSeries) -> np.ndarray:
        return (s.stamp_ns if base == "stamp" else s.log_ns).astype(np.int64)

    rt, rq = _sorted_valid(times(reference), reference.position)
    mt_all = times(measured)
    if delay_ns is not None:
        mt_all = mt_all - np.asarray(delay_ns, dtype=np.int64)
    keep = np.isfinite(measured.position)
    mt, mq, mlog = mt_all[keep], measured.position[keep], measured.log_ns[keep]
    if len(rt) < 2 or len(mt) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    inside, ref = _interpolate(rt, rq, mt, max_gap)
    return mlog[inside], (mq - ref)[inside]


def _interpolate(rt: np.ndarray, ry: np.ndarray, t: np.ndarray, max_gap: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(usable, ry linearly interpolated at `t`): usable = inside the span of the sorted
    reference times `rt` (ns, at least two) and not inside a gap longer than `max_gap`, unless
    `t` is one of the reference times.
    """
    inside = (t >= rt[0]) & (t <= rt[-1])
    nxt = np.clip(np.searchsorted(rt, t, side="left"), 1, len(rt) - 1)
    gap = (rt[nxt] - rt[nxt - 1]) * 1e-9
    exact = rt[np.clip(np.searchsorted(rt, t), 0, len(rt) - 1)] == t
    inside &= (gap <= max_gap) | exact
    return inside, np.interp((t - rt[0]).astype(float), (rt - rt[0]).astype(float), ry)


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
                  start_ns: int, joints: Sequence[str],
                  presses: Iterable[tuple[int, str]] = ()) -> list[Event]:
    """Status transitions into WARN/ERROR/STALE and e-stop rising edges, in time order; an
    e-stop event names the source whose press engaged it (`presses`: (log_ns, source)).
    """
    events: list[Event] = []
    last: dict[str, int] = {}
    for st in sorted(statuses, key=lambda s: s.log_ns):
        before = last.get(st.name, 0)
        last[st.name] = st.level
        if st.level != before and st.level in (1, 2, 3):
            events.append(Event((st.log_ns - start_ns) * 1e-9, st.name,
                                LEVEL_NAMES.get(st.level, str(st.level)), st.message,
                                _joint_of(st.name, joints)))
    pressers = dict(sorted(presses, reverse=True))  # the first press logged at that time
    engaged = False
    for log_ns, data in sorted(estop):
        if data and not engaged:
            who = pressers.get(log_ns)
            events.append(Event((log_ns - start_ns) * 1e-9, "/estop", "ESTOP",
                                "e-stop engaged" + (f" (pressed by {who})" if who else "")))
        engaged = data
    events.sort(key=lambda e: e.time)
    return events


def _gait_period(values: Mapping[str, str]) -> float | None:
    """The gait period (s) a control status reports, None when it has none."""
    try:
        period = float(values.get(ControlKey.GAIT_PERIOD_S, "n/a"))
    except ValueError:
        return None
    return period if math.isfinite(period) and period > 0 else None


def _following(status: StatusSample) -> bool:
    values = dict(status.values)
    mode = values.get(ControlKey.MODE)
    tracking = mode in ("follow", "assist") or (
        mode == "mirror_gait" and _gait_period(values) is not None)
    return (status.level == 0 and tracking and values.get(ControlKey.RAMP) == "1.00"
            and values.get(ControlKey.ENGAGE, "1.00") == "1.00")


def reference_delay(statuses: Iterable[StatusSample], t_ns: np.ndarray) -> np.ndarray:
    """How far (ns) the controller's reference lay behind the master at the receive times
    `t_ns`: half the gait period of the latest control status before each time when that
    status was in mirror_gait, else 0.
    """
    control = sorted((st.log_ns, dict(st.values)) for st in statuses
                     if st.name == CONTROL_STATUS)
    out = np.zeros(len(t_ns), dtype=np.int64)
    if not control:
        return out
    times = np.array([c[0] for c in control], dtype=np.int64)
    delays = np.array([round(0.5e9 * (_gait_period(v) or 0.0))
                       if v.get(ControlKey.MODE) == "mirror_gait" else 0 for _, v in control],
                      dtype=np.int64)
    latest = np.searchsorted(times, t_ns, side="right") - 1
    out[latest >= 0] = delays[latest[latest >= 0]]
    return out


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


def _longest_run(mask: np.ndarray) -> slice:
    """The longest run of True in `mask` (an empty slice when there is none)."""
    best, start, best_len = slice(0, 0), None, 0
    for i, value in enumerate(itertools.chain(mask.tolist(), [False])):
        if value and start is None:
            start = i
        elif not value and start is not None:
            if i - start > best_len:
                best, best_len = slice(start, i), i - start
            start = None
    return best


def joint_frequency_response(session: SessionData, joint: str, *, max_gap: float = MAX_GAP
                             ) -> FrequencyResponse | None:
    """`joint`'s slave/master frequency response over the longest stretch of following (see
    the module docstring); None without both series or without a swept band.
    """
    ref, meas = session.joint(MASTER, joint), session.joint(SLAVE, joint)
    if ref is None or meas is None:
        return None
    base = time_base(ref, meas)

    def times(series: JointSeries) -> np.ndarray:
        return (series.stamp_ns if base == "stamp" else series.log_ns).astype(np.int64)

    rt, rq = _sorted_valid(times(ref), ref.position)
    mt, mq = _sorted_valid(times(meas), meas.position)
    order = np.argsort(times(meas), kind="stable")
    mlog = meas.log_ns[order][np.isfinite(meas.position[order])]
    if len(rt) < 2 or len(mt) == 0:
        return None
    inside, q_ref = _interpolate(rt, rq, mt, max_gap)
    control = any(st.name == CONTROL_STATUS for st in session.statuses)
    usable = inside & following_mask(session.statuses, mlog) if control else inside
    run = _longest_run(usable)
    t = (mt[run] - mt[0]) * 1e-9
    return frequency_response(joint, t, q_ref[run], mq[run])


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def _median(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


def _per_repetition(t_ns: np.ndarray, values: np.ndarray, bounds: Sequence[tuple[int, int]]
                    ) -> list[np.ndarray]:
    """The finite `values` received in each [start, end) of `bounds` (one sort, then slices)."""
    keep = np.isfinite(values)
    order = np.argsort(t_ns[keep], kind="stable")
    t_sorted, v_sorted = t_ns[keep][order], values[keep][order]
    return [v_sorted[slice(*np.searchsorted(t_sorted, (a, b), side="left"))] for a, b in bounds]


def _span(q: np.ndarray) -> float:
    return float(np.max(q) - np.min(q)) if len(q) else math.nan


def segment_repetitions(t: np.ndarray, q: np.ndarray, *,
                        hysteresis: float = REPETITION_HYSTERESIS,
                        min_range: float = MIN_REPETITION_RANGE) -> tuple[Repetition, ...]:
    """The cycles between successive upward crossings of the mean of `q` (see the module
    docstring); `t` in s, sorted.
    """
    keep = np.isfinite(q) & np.isfinite(t)
    t, q = t[keep], q[keep]
    if len(q) < 3:
        return ()
    span = float(np.max(q) - np.min(q))
    if span < min_range:
        return ()
    mean = float(np.mean(q))
    low = mean - hysteresis * span
    # below[:k] counted with a cumulative sum: the loop runs over candidate crossings only.
    below_before = np.concatenate(([0], np.cumsum(q <= low)))
    crossings: list[float] = []
    since = 0  # index from which q must have gone below `low` again
    for k in np.flatnonzero((q[:-1] < mean) & (q[1:] >= mean)) + 1:
        if below_before[k] - below_before[since] > 0:  # some q[since..k-1] ≤ low
            crossings.append(float(t[k - 1] + (mean - q[k - 1]) / (q[k] - q[k - 1])
                                   * (t[k] - t[k - 1])))
            since = int(k)
    return tuple(Repetition(i + 1, a, b) for i, (a, b) in
                 enumerate(itertools.pairwise(crossings)))


def session_repetitions(session: SessionData) -> tuple[Repetition, ...]:
    """`segment_repetitions` of the master knee (receive time, s since the start of the bag)."""
    master = session.joint(MASTER, "knee")
    if master is None:
        return ()
    order = np.argsort(master.log_ns, kind="stable")
    t = (master.log_ns[order] - session.start_ns) * 1e-9
    return segment_repetitions(t, master.position[order])


def joint_power(session: SessionData, joint: str, patient_topic: str = PATIENT_EFFORT, *,
                max_gap: float = MAX_GAP) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                    np.ndarray]:
    """(t s since the start, hold s, P_patient W, P_device W) at the slave's samples where
    q̇, τ_m and τ_p are all known (see the module docstring).
    """
    empty = np.zeros(0)
    slave, patient = session.joint(SLAVE, joint), session.joint(patient_topic, joint)
    if slave is None or patient is None:
        return empty, empty, empty, empty
    base = "stamp" if _stamps_usable(patient, slave) else "log"
    p_time = patient.stamp_ns if base == "stamp" else patient.log_ns
    pt, tau_p = _sorted_valid(p_time.astype(np.int64), patient.effort)
    order = np.argsort(slave.log_ns, kind="stable")
    s_log = slave.log_ns[order].astype(np.int64)
    s_time = (slave.stamp_ns if base == "stamp" else slave.log_ns)[order].astype(np.int64)
    qd, tau_m = slave.velocity[order], slave.effort[order]
    if len(pt) < 2 or len(s_log) == 0:
        return empty, empty, empty, empty
    usable, tau_p_at = _interpolate(pt, tau_p, s_time, max_gap)
    usable &= np.isfinite(qd) & np.isfinite(tau_m)
    s_log, qd, tau_m, tau_p_at = s_log[usable], qd[usable], tau_m[usable], tau_p_at[usable]
    return ((s_log - session.start_ns) * 1e-9, hold_durations(s_log, max_gap),
            tau_p_at * qd, tau_m * qd)


def work_share(t: np.ndarray, hold: np.ndarray, p_patient: np.ndarray, p_device: np.ndarray,
               start: float, end: float) -> WorkShare:
    """Positive work of each over the samples with start ≤ t < end (zero-order hold); `t`
    sorted, so that a session's repetitions cost one pass in all.
    """
    inside = slice(*np.searchsorted(t, (start, end), side="left"))
    dt = hold[inside]
    w_p = float(np.sum(np.maximum(p_patient[inside], 0.0) * dt))
    w_d = float(np.sum(np.maximum(p_device[inside], 0.0) * dt))
    brake = float(np.sum(np.maximum(-p_patient[inside], 0.0) * dt))
    total = w_p + w_d
    return WorkShare(start, end, w_p, w_d, w_p / total if total > 0 else math.nan, brake)


def joint_participation(session: SessionData, joint: str, repetitions: Sequence[Repetition],
                        patient_topic: str = PATIENT_EFFORT, *,
                        max_gap: float = MAX_GAP) -> JointParticipation:
    """The work shares of one joint from `patient_topic`."""
    t, hold, p_p, p_d = joint_power(session, joint, patient_topic, max_gap=max_gap)
    end = max(0, session.end_ns - session.start_ns) * 1e-9 + 1.0  # every sample
    first = repetitions[0].start if repetitions else 0.0
    last = repetitions[-1].end if repetitions else 0.0
    return JointParticipation(
        joint=joint, samples=len(t), session=work_share(t, hold, p_p, p_d, -1.0, end),
        all_repetitions=work_share(t, hold, p_p, p_d, first, last),
        repetitions=tuple(work_share(t, hold, p_p, p_d, r.start, r.end) for r in repetitions))


def _estimate_error(session: SessionData, joint: str, max_gap: float) -> float:
    """RMS of /slave/patient_effort − /sim/patient_effort (truth interpolated, receive time)."""
    est, truth = session.joint(PATIENT_EFFORT, joint), session.joint(SIM_PATIENT_EFFORT, joint)
    if est is None or truth is None:
        return math.nan
    tt, ty = _sorted_valid(truth.log_ns.astype(np.int64), truth.effort)
    et, ey = _sorted_valid(est.log_ns.astype(np.int64), est.effort)
    if len(tt) < 2 or len(et) == 0:
        return math.nan
    usable, ref = _interpolate(tt, ty, et, max_gap)
    return _rms((ey - ref)[usable])


def compute_participation(session: SessionData, repetitions: Sequence[Repetition], *,
                          max_gap: float = MAX_GAP) -> Participation | None:
    """Participation per joint, None when the bag has no /slave/patient_effort."""
    if not session.series.get(PATIENT_EFFORT):
        return None
    joints = [j for j in session.joints if session.joint(PATIENT_EFFORT, j) is not None]
    has_truth = bool(session.series.get(SIM_PATIENT_EFFORT))
    return Participation(
        source=PATIENT_EFFORT,
        joints={j: joint_participation(session, j, repetitions, max_gap=max_gap)
                for j in joints},
        truth_source=SIM_PATIENT_EFFORT if has_truth else None,
        truth={j: joint_participation(session, j, repetitions, SIM_PATIENT_EFFORT,
                                      max_gap=max_gap)
               for j in joints if session.joint(SIM_PATIENT_EFFORT, j) is not None},
        estimate_rms_error={j: _estimate_error(session, j, max_gap) for j in joints
                            if has_truth})


def assist_series(statuses: Iterable[StatusSample]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per joint (receive ns, kp N·m/rad) of the controller statuses carrying assist_kp.*."""
    out: dict[str, tuple[list[int], list[float]]] = {}
    for st in sorted((s for s in statuses if s.name == CONTROL_STATUS), key=lambda s: s.log_ns):
        for key, value in st.values:
            if not key.startswith(ASSIST_KEY):
                continue
            try:
                kp = float(value)
            except ValueError:
                continue
            if math.isfinite(kp):
                ts, ys = out.setdefault(key[len(ASSIST_KEY):], ([], []))
                ts.append(st.log_ns)
                ys.append(kp)
    return {j: (np.asarray(ts, dtype=np.int64), np.asarray(ys)) for j, (ts, ys) in out.items()}


def assistance_levels(statuses: Iterable[StatusSample]) -> dict[str, AssistLevel]:
    """Mean, min, max of each joint's assist_kp over the statuses that carry it."""
    return {j: AssistLevel(j, len(kp), float(np.mean(kp)), float(np.min(kp)),
                           float(np.max(kp)))
            for j, (_, kp) in assist_series(statuses).items()}


def _number(text: str | None) -> float:
    try:
        return float(text) if text is not None else math.nan
    except ValueError:
        return math.nan


def _master_stale(message: str, values: Mapping[str, str]) -> bool:
    """A control status says the master's data is stale: its `master_stale` key, or its
    warning MASTER_TIMEOUT.
    """
    if "MASTER_TIMEOUT" in values.get(ControlKey.WARNINGS, ""):
        return True
    if ControlKey.MASTER_STALE in values:
        return values[ControlKey.MASTER_STALE] == "true"
    # Old bags only (recorded before the key existed): the message is all they have.
    return message.startswith(OLD_BAG_STALE_MESSAGE)


def master_link(statuses: Iterable[StatusSample]) -> MasterLink | None:
    """The master link figures of the controller statuses, None when none has a master age."""
    ages: list[tuple[float, float, float]] = []
    fallbacks, fresh_once, stale_before = 0, False, False
    for st in sorted((s for s in statuses if s.name == CONTROL_STATUS), key=lambda s: s.log_ns):
        values = dict(st.values)
        p50_key, p99_key, max_key = MASTER_AGE_KEYS
        age = (_number(values.get(p50_key)), _number(values.get(p99_key)),
               _number(values.get(max_key)))
        stale = _master_stale(st.message, values)
        if stale and fresh_once and not stale_before:
            fallbacks += 1
        stale_before = stale
        if all(math.isfinite(a) for a in age):
            ages.append(age)
            fresh_once = fresh_once or not stale
    if not ages:
        return None
    p50, p99, top = (np.array(column) for column in zip(*ages, strict=True))
    return MasterLink(len(ages), float(np.median(p50)), float(np.max(p99)), float(np.max(top)),
                      fallbacks)


def compute_metrics(session: SessionData, *, saturation_margin: float = SATURATION_MARGIN,
                    max_gap: float = MAX_GAP,
                    limits: Mapping[str, float] | None = None) -> SessionMetrics:
    """The session's metrics (see the module docstring); `limits` overrides the bag's."""
    joints = session.joints
    limit_map = dict(limits) if limits is not None else dict(session.limits or {})
    limits_source = "given" if limits is not None else session.limits_source
    events = detect_events(session.statuses, session.estop, session.start_ns, joints,
                           session.estop_presses)
    repetitions = session_repetitions(session)
    bounds = [(session.start_ns + round(r.start * 1e9), session.start_ns + round(r.end * 1e9))
              for r in repetitions]
    bases = set()
    per_joint: dict[str, JointMetrics] = {}
    for joint in joints:
        ref, meas = session.joint(MASTER, joint), session.joint(SLAVE, joint)
        if ref is not None and meas is not None:
            base = time_base(ref, meas)
            bases.add(base)
            t_err, err = tracking_error(ref, meas, base=base, max_gap=max_gap)
            delay = reference_delay(session.statuses, meas.log_ns)
            t_follow, e_follow = (tracking_error(ref, meas, base=base, max_gap=max_gap,
                                                 delay_ns=delay)
                                  if delay.any() else (t_err, err))
        else:
            t_err, err = np.zeros(0, dtype=np.int64), np.zeros(0)
            t_follow, e_follow = t_err, err
        following = e_follow[following_mask(session.statuses, t_follow)]
        rep_rms = [_rms(e) for e in _per_repetition(t_err, err, bounds)]
        rep_rom = ([_span(q) for q in _per_repetition(meas.log_ns, meas.position, bounds)]
                   if meas is not None else [])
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
            following_samples=len(following), following_rms_error=_rms(following),
            range_of_motion=_median(rep_rom), repetition_rms_error=_median(rep_rms))
    base_name = {"stamp": "header stamps", "log": "receive time"}
    return SessionMetrics(
        duration=max(0, session.end_ns - session.start_ns) * 1e-9,
        time_base=" / ".join(base_name[b] for b in sorted(bases)) or "none",
        joints=per_joint, events=tuple(events), limits_source=limits_source,
        saturation_margin=saturation_margin, topic_counts=dict(session.topic_counts),
        repetitions=repetitions,
        participation=compute_participation(session, repetitions, max_gap=max_gap),
        assistance=assistance_levels(session.statuses),
        master_link=master_link(session.statuses),
        actions=console_actions(session.actions, session.start_ns),
        frequency_response={j: r for j in joints if (r := joint_frequency_response(
            session, j, max_gap=max_gap)) is not None},
        stop=who_stopped(session.statuses, session.start_ns))
