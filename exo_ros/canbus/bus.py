"""Opening the CAN bus from configuration, with errors a lab engineer can act on.

python-can does the work; this module only turns its many failure modes (missing interface,
unknown channel, no permission, a kernel without CAN) into one `BusOpenError` line.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

from exo_ros.canbus.errors import CanbusError

if TYPE_CHECKING:
    import can

#: Interfaces that take no bitrate (python-can would warn or fail).
_NO_BITRATE = frozenset({"virtual", "udp_multicast", "socketcan"})


class BusOpenError(CanbusError):
    """The configured bus cannot be opened; the message says which and why."""


@contextlib.contextmanager
def _quiet_python_can() -> Iterator[None]:
    """python-can logs an open failure itself ("Could not access SocketCAN device can0") and
    then raises; the raised error becomes our one line, so its log record is a duplicate.
    """
    logger = logging.getLogger("can")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def open_bus(
    interface: str,
    channel: str,
    bitrate: int = 1_000_000,
    can_filters: Sequence[dict[str, Any]] | None = None,
    **kwargs: Any,
) -> can.BusABC:
    """A python-can bus; `can_filters` go to the kernel on socketcan (foreign traffic never
    reaches Python) and are applied in software elsewhere.

    socketcan's bitrate is set by `ip link` (the driver never runs it), so it is not passed.
    """
    import can

    options: dict[str, Any] = dict(kwargs)
    if interface not in _NO_BITRATE:
        options["bitrate"] = bitrate
    try:
        with _quiet_python_can():
            return can.Bus(interface=interface, channel=channel,
                           can_filters=list(can_filters) if can_filters else None, **options)
    except can.CanInterfaceNotImplementedError as exc:
        raise BusOpenError(f"CAN interface {interface!r} is not available: {exc}") from None
    except (OSError, can.CanError, ValueError) as exc:
        hint = ""
        if interface == "socketcan":
            hint = (f" (does {channel} exist and is it up? e.g. `ip link set {channel} up type "
                    f"can bitrate {bitrate}`, or for a simulation `ip link add dev {channel} "
                    "type vcan`)")
        raise BusOpenError(f"cannot open CAN bus {interface}:{channel}: {exc}{hint}") from None
