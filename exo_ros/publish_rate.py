"""The monitoring topics of a loop at their own rate: every n-th cycle, the newest of each.

A 1 kHz loop that publishes three topics every cycle spends about a fifth of its CPU on
serialisation and DDS (bench/README.md, "The loop's cost"), for topics that only record and
show what the loop did: the commands to the motors are the bus frames, one per motor every
cycle whatever is published. So the composed `exo_slave` publishes /slave/joint_states,
/slave/joint_commands and /slave/patient_effort every `decimation(rate_hz,
publish_rate_hz)`-th cycle (`publish_rate_hz`, default `DEFAULT_PUBLISH_RATE_HZ`).

Decimated, nothing is lost that a reader relies on: a joint that replied in a skipped cycle
goes out in the next publication with its newest reading (never an old one twice), and a
publication carries the stamp of the cycle that produced what it holds, not the cycle that
sent it. No ROS: the node hands over whatever its messages are made of (`MonitorDecimator`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

__all__ = ["DEFAULT_PUBLISH_RATE_HZ", "PUBLISH_RATE_RANGE", "Decimator", "MonitorDecimator",
           "Monitoring", "decimation"]

#: Hz: the monitoring topics' default rate. 250 Hz resolves every motion a knee and an ankle
#: make (their bandwidth is a few Hz) and the recorder's metrics, at a quarter of the
#: publications of a 1 kHz loop and half of a 500 Hz one.
DEFAULT_PUBLISH_RATE_HZ = 250.0
#: Hz: the accepted range (a publication per cycle is the top: the loop's rate limits it).
PUBLISH_RATE_RANGE = (1.0, 2000.0)

T = TypeVar("T")


def decimation(loop_rate_hz: float, publish_rate_hz: float) -> int:
    """Cycles per publication: the smallest n with loop_rate / n ≤ publish_rate (at least 1).

    >>> decimation(1000.0, 250.0), decimation(500.0, 250.0), decimation(500.0, 300.0)
    (4, 2, 2)
    >>> decimation(500.0, 1000.0)
    1
    """
    if not (loop_rate_hz > 0.0 and publish_rate_hz > 0.0):
        raise ValueError(f"decimation: rates must be positive, got loop {loop_rate_hz!r} Hz, "
                         f"publish {publish_rate_hz!r} Hz")
    # The tolerance keeps an exact ratio (1000 / 250) from rounding up to the next integer.
    return max(1, math.ceil(loop_rate_hz / publish_rate_hz - 1e-9))


class Decimator:
    """Every `every`-th call of `due` is True, the first one included (a loop's first cycle
    publishes, so a reader sees the loop at once).
    """

    __slots__ = ("_count", "every")

    def __init__(self, every: int) -> None:
        if every < 1:
            raise ValueError(f"Decimator: every must be at least 1, got {every!r}")
        self.every = every
        self._count = 0

    def due(self) -> bool:
        """Count one cycle; True when this cycle publishes."""
        due = self._count == 0
        self._count = self._count + 1 if self._count + 1 < self.every else 0
        return due


@dataclass(frozen=True, slots=True)
class Monitoring(Generic[T]):
    """What one publication carries: each part None when nothing new arrived for it since the
    previous publication, else with the stamp of the cycle that produced it.
    """

    #: (joint, reading), the newest reading of every joint that replied since the previous
    #: publication, in the order the joints first replied; empty when none did.
    states: tuple[tuple[str, T], ...]
    states_stamp: Any
    #: The newest patient-effort estimate since the previous publication (N·m per joint).
    effort: tuple[float, float] | None
    effort_stamp: Any


class MonitorDecimator(Generic[T]):
    """The composed loop's monitoring publications at one in `every` cycles.

    `offer` is called every cycle with what the cycle read (the joints that replied) and, when
    the slave sample was updated, the patient-effort estimate (the estimator itself sees every
    sample: it differentiates them). It returns None on a cycle that does not publish; on one
    that does, the newest of each since the previous publication. The command is not kept: a
    publication carries the command of the cycle that sends it (the current one).
    """

    __slots__ = ("_decimator", "_effort", "_effort_stamp", "_states", "_states_stamp")

    def __init__(self, every: int) -> None:
        self._decimator = Decimator(every)
        self._states: dict[str, T] = {}
        self._states_stamp: Any = None
        self._effort: tuple[float, float] | None = None
        self._effort_stamp: Any = None

    @property
    def every(self) -> int:
        """Cycles per publication."""
        return self._decimator.every

    def offer(self, stamp: Any, states: tuple[tuple[str, T], ...],
              effort: tuple[float, float] | None = None) -> Monitoring[T] | None:
        """One cycle's readings (and estimate) stamped `stamp`; the publication if it is due."""
        if states:
            self._states.update(states)
            self._states_stamp = stamp
        if effort is not None:
            self._effort, self._effort_stamp = effort, stamp
        if not self._decimator.due():
            return None
        out = Monitoring(tuple(self._states.items()), self._states_stamp, self._effort,
                         self._effort_stamp)
        self._states.clear()
        self._effort = self._states_stamp = self._effort_stamp = None
        return out
