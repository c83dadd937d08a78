"""The one loop that drains a python-can bus without blocking and hands each frame on.

The driver, the passive master reader and the simulated plant all read the frames waiting on
their bus once per cycle; how each classifies a frame differs, how it drains the bus does not.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import can

__all__ = ["drain"]


def drain(
    bus: can.BusABC,
    handle: Callable[[can.Message], bool],
    *,
    limit: int | None = None,
    recv_errors: tuple[type[BaseException], ...] = (Exception,),
    on_recv_error: Callable[[BaseException], None] | None = None,
) -> int:
    """Read the frames waiting on `bus` (``recv(timeout=0)``) and pass each to `handle`.

    Returns how many frames `handle` accepted (returned True for). Stops when the bus is empty,
    after `limit` frames (so a flooded bus cannot stall a cycle), or at the first `recv` that
    raises one of `recv_errors` (reported to `on_recv_error`; the next cycle tries again).
    """
    accepted = 0
    received = 0
    while limit is None or received < limit:
        try:
            msg = bus.recv(timeout=0.0)
        except recv_errors as exc:
            if on_recv_error is not None:
                on_recv_error(exc)
            break
        if msg is None:
            break
        received += 1
        if handle(msg):
            accepted += 1
    return accepted
