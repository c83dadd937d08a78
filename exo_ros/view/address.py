"""Where exo_view listens: loopback unless told otherwise, and said once when told.

A live view of a patient's session is health data: by default it stays on this machine
(``ws://127.0.0.1:8765``); another address needs ``allow_remote:=true`` and the node says so in
one warning line (`remote_warning`).

Example:
    >>> check_address("127.0.0.1", allow_remote=False)   # None: loopback, nothing to say
    >>> check_address("0.0.0.0", allow_remote=False)
    Traceback (most recent call last):
    ConfigError: host '0.0.0.0' is not a loopback address: ...
"""

from __future__ import annotations

import ipaddress

from exo_ros.schema import ConfigError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def is_loopback(host: str) -> bool:
    """`host` is a loopback address (127.0.0.0/8, ::1) or ``localhost``."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_loopback
    except ValueError:
        return False  # a host name other than localhost may resolve anywhere


def remote_warning(host: str, port: int) -> str:
    """The one line a non-loopback bind logs."""
    return (f"exo_view serves ws://{host}:{port} beyond this machine (allow_remote): anyone "
            "who can reach it sees the session live (read-only)")


def check_address(host: str, *, allow_remote: bool, port: int = DEFAULT_PORT) -> str | None:
    """None for a loopback `host`; the warning line for another one if `allow_remote`;
    ConfigError (one line, with the remedy) otherwise.
    """
    if not host.strip():
        raise ConfigError("host is empty: give an address to listen on (default 127.0.0.1)")
    if is_loopback(host):
        return None
    if not allow_remote:
        raise ConfigError(f"host {host!r} is not a loopback address: a live view stays on "
                          "this machine unless -p allow_remote:=true is given as well")
    return remote_warning(host, port)
