"""`drain`, the one non-blocking read loop of the driver, the master reader and the plant."""

from __future__ import annotations

import can
import pytest

from exo_ros.canbus.poll import drain


class ScriptedBus:
    """`recv` returns (or raises) the scripted items in turn, then None (empty bus)."""

    def __init__(self, items: list[can.Message | BaseException]) -> None:
        self.items = list(items)
        self.calls = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        assert timeout == 0.0  # never blocks the cycle
        self.calls += 1
        if not self.items:
            return None
        item = self.items.pop(0)
        if isinstance(item, BaseException):
            raise item
        return item


def frames(n: int) -> list[can.Message]:
    return [can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False) for i in range(n)]


def test_drains_until_empty_and_counts_the_accepted() -> None:
    bus = ScriptedBus(frames(5))
    seen = []
    assert drain(bus, lambda m: seen.append(m.arbitration_id) or m.arbitration_id % 2 == 0) == 3
    assert seen == [0, 1, 2, 3, 4] and bus.calls == 6


def test_limit_bounds_the_frames_read_per_call() -> None:
    bus = ScriptedBus(frames(12))
    assert [drain(bus, lambda m: True, limit=5) for _ in range(4)] == [5, 5, 2, 0]


def test_a_recv_error_ends_the_drain_and_is_reported() -> None:
    error = can.CanOperationError("[Errno 100] Network is down")
    bus = ScriptedBus([*frames(2), error, *frames(1)])
    errors: list[BaseException] = []
    assert drain(bus, lambda m: True, recv_errors=(can.CanError, OSError),
                 on_recv_error=errors.append) == 2
    assert errors == [error]
    assert drain(bus, lambda m: True) == 1  # the next cycle reads on


def test_an_error_outside_recv_errors_propagates() -> None:
    bus = ScriptedBus([RuntimeError("a bug, not a bus condition")])
    with pytest.raises(RuntimeError):
        drain(bus, lambda m: True, recv_errors=(can.CanError, OSError))
    assert drain(ScriptedBus([RuntimeError("any")]), lambda m: True) == 0  # default: any error
