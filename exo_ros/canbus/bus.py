"""Opening the CAN bus from configuration, with errors a lab engineer can act on.

python-can does the work; this module only turns its many failure modes (missing interface,
unknown channel, no permission, a kernel without CAN) into one `BusOpenError` line.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import sys
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

from exo_ros.canbus.errors import CanbusError

if TYPE_CHECKING:
    import can

#: Interfaces that take no bitrate (python-can would warn or fail).
_NO_BITRATE = frozenset({"virtual", "udp_multicast", "socketcan"})


#: Linux's IP_MULTICAST_ALL / IPV6_MULTICAST_ALL (<linux/in.h>, <linux/in6.h>; not in Python's
#: socket module).
_IP_MULTICAST_ALL = 49
_IPV6_MULTICAST_ALL = 29

_log = logging.getLogger(__name__)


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
            bus = can.Bus(interface=interface, channel=channel,
                          can_filters=list(can_filters) if can_filters else None, **options)
        if interface == "udp_multicast":
            _own_group_only(bus)
        return bus
    except can.CanInterfaceNotImplementedError as exc:
        raise BusOpenError(f"CAN interface {interface!r} is not available: {exc}") from None
    except (OSError, can.CanError, ValueError) as exc:
        hint = ""
        if interface == "socketcan":
            hint = (f" (does {channel} exist and is it up? e.g. `ip link set {channel} up type "
                    f"can bitrate {bitrate}`, or for a simulation `ip link add dev {channel} "
                    "type vcan`)")
        raise BusOpenError(f"cannot open CAN bus {interface}:{channel}: {exc}{hint}") from None


def multicast_socket(bus: can.BusABC) -> socket.socket | None:
    """The UDP socket under a python-can udp_multicast bus (python-can keeps it private), or
    None when the bus has none or python-can's internals changed.
    """
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    return sock if isinstance(sock, socket.socket) else None


def _own_group_only(bus: can.BusABC) -> None:
    """Make a udp_multicast bus hear its own group only.

    python-can binds every udp_multicast socket to the same port (43113) on all addresses, and
    Linux delivers a datagram to each socket bound to its port that is in any group joined on
    the host (IP_MULTICAST_ALL defaults to 1): two simulated sessions on different groups would
    drive each other's motors. Turning the option off keeps a group one bus. Off Linux, or if
    python-can's internals change, the bus works as before and this says so.
    """
    sock = multicast_socket(bus)
    if sock is None or not sys.platform.startswith("linux"):
        _log.warning("udp_multicast bus %s: cannot limit it to its own group; buses on other "
                     "groups of this host may be heard", bus.channel_info)
        return
    if sock.family == socket.AF_INET6:
        sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
    else:
        sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
