"""The e-stop as the OR of its sources (no ROS): who pressed, who released, who is still heard.

Every source keeps its own state. The e-stop is engaged while any source says pressed, or while
the required heartbeat is silent for longer than its timeout. A release clears only the source
it names; `release_all` (the operator's explicit release of everything) clears every source. A
source that pressed and went away (a one-shot `exo_estop --press`) therefore stays pressed until
a release naming it, or a release of all.

Two kinds of message feed it:

* anonymous: the plain `/estop` std_msgs/Bool (`ros2 topic pub`, a hardware button bridge). It
  carries no identity and no stamp: true presses the source "anonymous", false releases only
  that source, and it is never a heartbeat (a bag replaying /estop must not keep a deadman
  alive).
* identified (`SourceMessage`): a source id, pressed or released, the sender's wall-clock stamp
  and a per-source sequence number that increases with every message. A release, a release of
  all and a heartbeat count only when the message is fresh (stamp within `freshness` of the
  receiver's wall clock, neither older nor in the future) and in sequence (higher than the last
  one taken from that source; an equal one is the same message heard on a second subscription
  and is ignored). A press is always obeyed, whatever its stamp or sequence: a replayed or old
  press errs on the safe side. It still counts among the refused messages and is no heartbeat.

Presses are counted as edges (`press_count`), so a press and a release between two controller
ticks still reach the tick: `take_engaged` answers "engaged now, or pressed since the last call".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

#: The source id of the anonymous std_msgs/Bool /estop.
ANONYMOUS = "anonymous"
#: Shortest freshness bound for identified messages (s); the bound is max(this, timeout).
MIN_FRESHNESS = 0.5


class Refusal(Enum):
    """Why an identified message did not count as a release or a heartbeat."""

    STALE = "stale"  # its stamp is older than the freshness bound
    FUTURE = "future"  # its stamp is ahead of the receiver's clock by more than the bound
    REPLAYED = "replayed"  # its sequence number is lower than the last one taken
    MALFORMED = "malformed"  # no source id, or no sequence number


@dataclass(frozen=True)
class SourceMessage:
    """One identified e-stop message (as carried on /estop/sources)."""

    source: str
    pressed: bool
    stamp: float  # the sender's wall clock (s since the epoch)
    sequence: int | None  # per source, increasing; None = missing (malformed)
    release_all: bool = False  # the operator's release of every source


@dataclass
class SourceState:
    """What one source said last, and when it was heard."""

    pressed: bool = False
    heard_at: float = -math.inf  # receiver's monotonic clock, s
    sequence: int | None = None  # the last one taken (fresh, in sequence)
    identified: bool = False
    presses: int = 0  # press edges of this source


@dataclass
class Verdict:
    """What an identified message did: its refusal (None = fresh and in sequence), whether it
    changed `engaged`, and whether it was a duplicate (same sequence, ignored).
    """

    refusal: Refusal | None = None
    changed: bool = False
    duplicate: bool = False


@dataclass
class EstopSources:
    """Per-source e-stop states, combined; the heartbeat deadman. All times in s.

    `heartbeat_timeout` 0 turns the deadman off. `heartbeat_source` names the source that must
    be heard ("" = any identified source). Before the first heartbeat message the silence may
    last `first_message_grace` (DDS discovery of a running publisher takes 1-2 s on a loaded
    host) before it counts; the grace includes the timeout.
    """

    heartbeat_timeout: float = 0.0
    heartbeat_source: str = ""
    first_message_grace: float = 5.0
    start: float = 0.0  # monotonic time the listener started
    sources: dict[str, SourceState] = field(default_factory=dict)
    refused: dict[Refusal, int] = field(default_factory=lambda: {r: 0 for r in Refusal})
    press_count: int = 0  # press edges of every source, and heartbeat losses
    heartbeat_lost: bool = False
    heartbeat_heard: bool = False  # a fresh heartbeat message since the start
    received: bool = False  # any message (taken, anonymous or a press) since the start
    _last_heartbeat: float = field(init=False)
    _last_check: float = field(init=False)
    _taken: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self._last_heartbeat = self._last_check = self.start

    @property
    def freshness(self) -> float:
        """How far an identified message's stamp may be from the receiver's clock (s)."""
        return max(MIN_FRESHNESS, self.heartbeat_timeout)

    @property
    def pressed_sources(self) -> list[str]:
        """The sources that say pressed, sorted."""
        return sorted(name for name, s in self.sources.items() if s.pressed)

    @property
    def engaged(self) -> bool:
        """Any source pressed, or the required heartbeat lost."""
        return self.heartbeat_lost or any(s.pressed for s in self.sources.values())

    def take_engaged(self) -> bool:
        """For the controller's tick: engaged now, or a press since the last call (the edge is
        consumed, so a press released before the tick still latches it).
        """
        pressed_since = self.press_count != self._taken
        self._taken = self.press_count
        return pressed_since or self.engaged

    # ----- messages -----------------------------------------------------------------------

    def anonymous(self, pressed: bool, now: float) -> bool:
        """The plain /estop Bool: presses or releases "anonymous" only; never a heartbeat.
        Returns whether `engaged` changed.
        """
        before = self.engaged
        self.received = True
        self._set(ANONYMOUS, pressed, now, identified=False)
        return self.engaged != before

    def identified(self, msg: SourceMessage, now: float, wall_now: float) -> Verdict:
        """One identified message at monotonic `now` and wall clock `wall_now` (module doc)."""
        before = self.engaged
        refusal = self._check(msg, wall_now)
        state = self.sources.get(msg.source)
        if refusal is None and state is not None and state.sequence == msg.sequence:
            return Verdict(duplicate=True)  # the same message from the second subscription
        if refusal is not None:
            self.refused[refusal] += 1
            if msg.pressed and msg.source:
                self.received = True
                self._set(msg.source, True, now, identified=True)
            return Verdict(refusal, self.engaged != before)
        self.received = True
        if msg.release_all:
            for name in list(self.sources):
                self.sources[name].pressed = False
        self._set(msg.source, msg.pressed, now, identified=True)
        self.sources[msg.source].sequence = msg.sequence
        if self.heartbeat_timeout > 0.0 and self.heartbeat_source in ("", msg.source):
            self._last_heartbeat = now
            self.heartbeat_heard = True
            self.heartbeat_lost = False
        return Verdict(None, self.engaged != before)

    def release_all(self, now: float) -> bool:
        """Clear every source (the operator's explicit action); returns whether `engaged`
        changed. A lost heartbeat stays lost until the heartbeat is heard again.
        """
        before = self.engaged
        for state in self.sources.values():
            state.pressed = False
        return self.engaged != before

    def _check(self, msg: SourceMessage, wall_now: float) -> Refusal | None:
        if not msg.source or msg.sequence is None:
            return Refusal.MALFORMED
        age = wall_now - msg.stamp
        if not age <= self.freshness:  # NaN stamp → stale
            return Refusal.STALE
        if age < -self.freshness:
            return Refusal.FUTURE
        state = self.sources.get(msg.source)
        if state is not None and state.sequence is not None and msg.sequence < state.sequence:
            return Refusal.REPLAYED
        return None

    def _set(self, name: str, pressed: bool, now: float, identified: bool) -> None:
        state = self.sources.setdefault(name, SourceState())
        if pressed and not state.pressed:
            state.presses += 1
            self.press_count += 1
        state.pressed = pressed
        state.heard_at = now
        state.identified = state.identified or identified

    # ----- the deadman --------------------------------------------------------------------

    def check_heartbeat(self, now: float) -> bool:
        """The deadman (call it at 20 Hz): silence longer than the timeout is a press. Returns
        True when the heartbeat has just been declared lost.

        After a long pause of the caller (a blocking configure) messages may still be queued:
        silence counts only while the caller was running, so a check more than half a timeout
        after the previous one only notes the time.
        """
        blocked = now - self._last_check > 0.5 * self.heartbeat_timeout
        self._last_check = now
        if self.heartbeat_timeout <= 0.0 or self.heartbeat_lost or blocked:
            return False
        grace = 0.0 if self.heartbeat_heard else max(
            self.first_message_grace - self.heartbeat_timeout, 0.0)
        if now - self._last_heartbeat - grace > self.heartbeat_timeout:
            self.heartbeat_lost = True
            self.press_count += 1
            return True
        return False

    # ----- reporting ----------------------------------------------------------------------

    def heartbeat_name(self) -> str:
        """The heartbeat the deadman needs, in words."""
        return (f"source {self.heartbeat_source!r}" if self.heartbeat_source
                else "any identified source")

    def describe(self) -> str:
        """The combined state in one line, for logs and diagnostics."""
        parts = []
        if self.heartbeat_lost:
            if not self.heartbeat_heard:
                grace = max(self.first_message_grace, self.heartbeat_timeout)
                parts.append(f"no heartbeat ({self.heartbeat_name()} on /estop/sources) since "
                             f"the start ({grace:g} s)")
            else:
                parts.append(f"heartbeat lost: nothing from {self.heartbeat_name()} for "
                             f"{self.heartbeat_timeout:g} s")
        pressed = self.pressed_sources
        if pressed:
            parts.append("pressed by " + ", ".join(pressed))
        if parts:
            return "; ".join(parts)
        return "released" if self.received else "no e-stop message yet"

    def rows(self, now: float) -> dict[str, str]:
        """Diagnostics values: each source's state and age, the refused counts."""
        rows = {f"source.{name}": f"{'PRESSED' if s.pressed else 'released'}, "
                f"{now - s.heard_at:.2f} s ago" + ("" if s.identified else " (anonymous Bool)")
                for name, s in sorted(self.sources.items())}
        rows.update({f"refused.{r.value}": str(n) for r, n in self.refused.items()})
        rows["presses"] = str(self.press_count)
        return rows


def source_messages(array: Any) -> list[SourceMessage]:
    """The identified messages a diagnostic_msgs/DiagnosticArray carries (one per status,
    normally one), from rclpy's message or a bag reader's: the wire format of /estop/sources
    (exo_ros.nodes.estop_input). Any level but OK counts as pressed.
    """
    stamp = array.header.stamp.sec + array.header.stamp.nanosec * 1e-9
    out = []
    for status in array.status:
        values = {kv.key: kv.value for kv in status.values}
        try:
            sequence: int | None = int(values["sequence"])
        except (KeyError, ValueError):
            sequence = None
        level = status.level if isinstance(status.level, int) else int.from_bytes(
            bytes(status.level), "little")
        out.append(SourceMessage(
            source=status.name, pressed=level != 0, stamp=stamp, sequence=sequence,
            release_all=values.get("release_all", "").lower() == "true"))
    return out


__all__ = ["ANONYMOUS", "MIN_FRESHNESS", "EstopSources", "Refusal", "SourceMessage",
           "SourceState", "Verdict", "source_messages"]
