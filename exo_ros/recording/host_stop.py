"""Who stopped a session: the host (a starved thread) or the session itself, from the bag alone.

A simulated session runs every node on the host's CPUs. When the host does not run a loop for
a while (other work on the cores, no real-time priority), a watchdog trips exactly as if the
leg's data had stopped: "slave data stale: zero torque" (STATE_TIMEOUT, then STATE_LOST), the
driver's REPLY_TIMEOUT, and what follows from the lost torque (a simulated leg that keeps
moving reaches RANGE). Read as a session result, that looks like the patient or the device
stopped it. The loops' own lateness statistics say otherwise: every status carries its loop's
longest period since the previous one (the controller's `max_period_ms`, the driver's
`max_cycle_period_ms`, the plant's `tick_gap_max_ms`). A loop that is fed never pauses for
tens of periods; one that did was not run by the host.

Rule (`who_stopped`): the session's stop is its first status at ERROR that names a fault or a
torque-stopping warning (the controller's, the driver's bus; a controller at ERROR only because
the driver is not enabled yet, at the start, is not one). It is the host's when that stop is a
starvation kind (`STARVATION_FAULTS`, `STARVATION_WARNINGS`) and some loop's longest period in
the statuses around it (`WINDOW_S` either side: the statuses are about 0.5 s apart and each
covers the time since the last) was at least `HOST_STALL_S`; otherwise the session's own.
No ROS here; `compute_metrics` calls it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from exo_ros.control.diagnostics import CONTROL_STATUS, DRIVER_STATUS, ControlKey
from exo_ros.recording.session import StatusSample

__all__ = ["HOST_STALL_S", "LATENESS_KEYS", "STARVATION_FAULTS", "STARVATION_WARNINGS",
           "WINDOW_S", "SessionStop", "stop_markdown", "who_stopped"]

#: s: a loop's longest period from which the host, not the loop's inputs, is to blame: the
#: slave-state watchdog's default (`state_timeout` 0.05 s), 25–50 periods at 500 Hz–1 kHz and
#: over twice the driver's reply watchdog (20 ms): no fed loop pauses that long, and a pause
#: that long trips the watchdogs.
HOST_STALL_S = 0.05
#: s either side of the stop in which the loops' statuses are read.
WINDOW_S = 1.5
#: ERROR level of a DiagnosticStatus.
ERROR = 2
#: Status name → the value key of its loop's longest period (ms) since its previous status.
#: The driver's key is `canbus.supervisor.BusKey.MAX_CYCLE_PERIOD_MS` (a layer above this one;
#: test/test_host_stop.py checks the spelling).
LATENESS_KEYS: Mapping[str, str] = {CONTROL_STATUS: ControlKey.MAX_PERIOD_MS,
                                    DRIVER_STATUS: "max_cycle_period_ms",
                                    "sim_plant: timing": "tick_gap_max_ms"}
#: Latched faults a starved thread causes: the controller's STATE_LOST (slave data stale too
#: long), the driver's REPLY_TIMEOUT (no reply read in time).
STARVATION_FAULTS = frozenset({"STATE_LOST", "REPLY_TIMEOUT"})
#: The controller's warnings that stop the torque when a thread starves: STATE_TIMEOUT (slave
#: data stale) and CLOCK (a tick later than the tick law accepts).
STARVATION_WARNINGS = frozenset({"STATE_TIMEOUT", "CLOCK"})
#: The driver bus status's fault key (`BusKey.FAULT`).
DRIVER_FAULT_KEY = "fault"


@dataclass(frozen=True)
class SessionStop:
    """The session's first stop and who caused it."""

    #: s from the session's start.
    time: float
    #: The status that stopped (controller or driver) and what it said.
    source: str
    message: str
    #: The faults / warnings it named ("STATE_TIMEOUT", "REPLY_TIMEOUT", "RANGE", ...).
    reasons: tuple[str, ...]
    #: True: the host stopped it (a starvation stop with a stalled loop beside it).
    host: bool
    #: The longest loop period around the stop (s) and whose ("" when none was recorded).
    longest_period: float
    longest_loop: str

    def sentence(self) -> str:
        """One line for the report."""
        at = f"at {self.time:.2f} s, {self.source}: {self.message} ({', '.join(self.reasons)})"
        period = (f"the {self.longest_loop} loop's longest period around it was "
                  f"{self.longest_period * 1e3:.0f} ms" if self.longest_loop else
                  "no loop lateness was recorded around it")
        if self.host:
            return (f"Stopped by the host, not the patient: {at}; {period} (CPU starvation: "
                    f"the host did not run the loop for over {HOST_STALL_S * 1e3:.0f} ms, so its "
                    "watchdog stopped the torque; what followed is its consequence).")
        return f"Stopped by the session itself: {at}; {period}."


def _names(text: str) -> tuple[str, ...]:
    """A flag value as names: "STATE_TIMEOUT|RAMPING" → ("STATE_TIMEOUT", "RAMPING")."""
    return tuple(n for n in text.replace(",", "|").split("|") if n and n != "none")


def _reasons(st: StatusSample) -> tuple[str, ...]:
    values = dict(st.values)
    if st.name == DRIVER_STATUS:
        return _names(values.get(DRIVER_FAULT_KEY, ""))
    return (_names(values.get(ControlKey.FAULTS, ""))
            + tuple(w for w in _names(values.get(ControlKey.WARNINGS, ""))
                    if w in STARVATION_WARNINGS))


def _period_s(st: StatusSample) -> float:
    key = LATENESS_KEYS.get(st.name)
    if key is None:
        return math.nan
    try:
        value = float(dict(st.values).get(key, "nan")) * 1e-3
    except ValueError:
        return math.nan
    return value if math.isfinite(value) else math.nan


def who_stopped(statuses: Iterable[StatusSample], start_ns: int, *,
                stall_s: float = HOST_STALL_S, window_s: float = WINDOW_S
                ) -> SessionStop | None:
    """The session's first stop and whether the host caused it; None when nothing stopped."""
    ordered = sorted(statuses, key=lambda s: s.log_ns)
    stop = next((st for st in ordered if st.name in (CONTROL_STATUS, DRIVER_STATUS)
                 and st.level >= ERROR and _reasons(st)), None)
    if stop is None:
        return None
    window_ns = round(window_s * 1e9)
    longest, loop = 0.0, ""
    for st in ordered:
        if abs(st.log_ns - stop.log_ns) <= window_ns:
            period = _period_s(st)
            if period > longest:  # NaN compares false
                longest, loop = period, st.name.split(":")[0]
    reasons = _reasons(stop)
    starved = any(r in STARVATION_FAULTS or r in STARVATION_WARNINGS for r in reasons)
    return SessionStop(time=(stop.log_ns - start_ns) * 1e-9, source=stop.name,
                       message=stop.message, reasons=reasons,
                       host=starved and longest >= stall_s, longest_period=longest,
                       longest_loop=loop)


def stop_markdown(stop: SessionStop | None) -> list[str]:
    """The report's "Who stopped the session" section."""
    lines = ["", "## Who stopped the session", ""]
    if stop is None:
        return [*lines, "Nothing stopped it: no controller or driver status named a fault."]
    kinds = ", ".join(sorted(STARVATION_FAULTS | STARVATION_WARNINGS))
    return [*lines, stop.sentence(), "",
            f"The rule: a stop by a watchdog that a starved thread trips ({kinds}) is the "
            "host's when a loop's own longest period (controller, driver, plant) within "
            f"{WINDOW_S:g} s of it reached {HOST_STALL_S * 1e3:.0f} ms."]
