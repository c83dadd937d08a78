"""What the page shows live, gathered from the graph by the node and read by the web server.

The node calls the ``on_*`` methods from its subscriptions; the web server calls `snapshot`
from its own thread. A lock keeps the two apart; nothing here blocks for long.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from exo_ros.canbus.diagnostic_keys import BusKey
from exo_ros.console.words import (
    BUS_STATUS,
    CONTROL_STATUS,
    STATUS_STALE_S,
    StatusView,
    fault_texts,
    status_line,
)

JOINTS = ("knee", "ankle")
#: A joint sample older than this is shown as missing, s.
SAMPLE_STALE_S = 0.5
#: The driver's states (its "can_driver: bus" status) in which no motor is in motor mode.
MOTORS_OFF_STATES = ("fault", "connected", "closed")
#: The driver's fault name for its e-stop latch (canbus.driver.DriverFault.ESTOP).
ESTOP_FAULT = "ESTOP"


@dataclass(frozen=True, slots=True)
class ConsoleEvent:
    """One action the page took: when (wall clock, s), what, who asked, and its detail."""

    time: float
    action: str  # start | finish | stop | release | reset | refused
    source: str  # who: the client's address (and the token's holder when bound remotely)
    detail: str = ""

    def line(self) -> str:
        """The log line (and the bag event's message)."""
        stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.time))
        return f"{stamp} {self.action} by {self.source}" + (f": {self.detail}"
                                                             if self.detail else "")


@dataclass(slots=True)
class _Sample:
    position: tuple[float, ...] = (math.nan, math.nan)
    effort: tuple[float, ...] = (math.nan, math.nan)
    received: float = -math.inf


def _by_name(names: Sequence[str], values: Sequence[float]) -> tuple[float, ...]:
    table = dict(zip(names, values, strict=False))
    return tuple(float(table.get(j, math.nan)) for j in JOINTS)


def _num(x: float) -> float | None:
    return round(x, 4) if math.isfinite(x) else None


class LiveState:
    """The latest master and slave samples, statuses and e-stop level, for the page."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._master = _Sample()
        self._slave = _Sample()
        self._statuses: dict[str, StatusView] = {}
        self._estop_topic = False
        self.console_pressed = False
        self.limits: Mapping[str, Mapping[str, float]] = {}
        self.session: dict[str, Any] = {"state": "idle"}

    def on_master(self, names: Sequence[str], position: Sequence[float]) -> None:
        """A /master/joint_states sample."""
        with self._lock:
            self._master = _Sample(_by_name(names, position), (math.nan, math.nan),
                                   self._clock())

    def on_slave(self, names: Sequence[str], position: Sequence[float],
                 effort: Sequence[float]) -> None:
        """A /slave/joint_states sample (measured position and torque)."""
        with self._lock:
            self._slave = _Sample(_by_name(names, position), _by_name(names, effort),
                                  self._clock())

    def on_status(self, name: str, level: int, message: str,
                  values: Mapping[str, str]) -> None:
        """One status of a /diagnostics array."""
        with self._lock:
            self._statuses[name] = StatusView(level, message, dict(values), self._clock())

    def on_estop(self, pressed: bool) -> None:
        """The anonymous /estop source as last heard on the graph."""
        with self._lock:
            self._estop_topic = pressed

    def driver_estop_latched(self) -> bool:
        """Whether the driver's latest bus record shows its e-stop latch: pressed, or released
        and not yet re-activated. Only a deactivate / activate clears that latch (its ~/reset
        refuses), so the console's Reset decides from the driver's own record, not from the
        page's fault list: that hides the latch while any record still shows the e-stop
        pressed, which the driver's record does for up to one diagnostics period after a
        release.
        """
        with self._lock:
            bus = self._statuses.get(BUS_STATUS)
        return bus is not None and (bus.get(BusKey.FAULT) == ESTOP_FAULT
                                    or bus.get(BusKey.ESTOP) == "True")

    def snapshot(self) -> dict[str, Any]:
        """The page's live JSON: joints (deg, N·m), status line, faults, e-stop, session."""
        now = self._clock()
        with self._lock:
            statuses = dict(self._statuses)
            master, slave = self._master, self._slave
            pressed = self.console_pressed
            estop_topic = self._estop_topic
            session = dict(self.session)
            limits = self.limits
        master_ok = now - master.received < SAMPLE_STALE_S
        slave_ok = now - slave.received < SAMPLE_STALE_S
        bus = statuses.get(BUS_STATUS)
        # Out of motor mode (after a fault or an e-stop's stop) a motor makes no torque and
        # the driver stops publishing its replies: zero, not "unknown".
        motors_off = (bus is not None and now - bus.received < STATUS_STALE_S
                      and bus.get("state") in MOTORS_OFF_STATES)
        joints = {}
        for i, joint in enumerate(JOINTS):
            torque = _num(slave.effort[i]) if slave_ok else 0.0 if motors_off else None
            joints[joint] = {
                "master_deg": _num(math.degrees(master.position[i])) if master_ok else None,
                "slave_deg": _num(math.degrees(slave.position[i])) if slave_ok else None,
                "torque": torque,
                "limits": dict(limits.get(joint, {})),
            }
        control = statuses.get(CONTROL_STATUS)
        live = control is not None and now - control.received < STATUS_STALE_S
        return {
            "joints": joints,
            "status": status_line(statuses, now, pressed),
            "faults": [{"key": f.key, "level": f.level, "what": f.what, "next": f.next_step}
                       for f in fault_texts(statuses, now, pressed)],
            "mode": control.get("mode") if live and control else None,
            "engage": control.get("engage") if live and control else None,
            "estop": {"console": pressed, "topic": estop_topic,
                      "engaged": pressed or estop_topic or (
                          live and control is not None and control.get("estop") == "True")},
            "motors": ("off" if motors_off else bus.get("state") if bus is not None
                       and now - bus.received < STATUS_STALE_S else None),
            "session": session,
        }
