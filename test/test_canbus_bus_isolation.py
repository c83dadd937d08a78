"""Two udp_multicast buses on different groups are two buses, not one.

python-can binds every udp_multicast socket to the same port on all addresses, and Linux
delivers a datagram to every socket bound to its port that is in *any* group joined on the
host (IP_MULTICAST_ALL is on by default). Two simulated sessions on different groups, or a
suite's own plant beside a shared one, then heard each other's motors: a set-zero frame of
one moved the other's zero (a shuffled CI run). `open_bus` turns that off on its sockets.
Runs inside an isolated network namespace (scripts/in-netns.sh).
"""

from __future__ import annotations

import can
import pytest
from rosproc import fresh_group, needs_netns

from exo_ros.canbus.bus import open_bus

pytestmark = [pytest.mark.netns, needs_netns]


def _received(bus: can.BusABC, timeout: float = 0.3) -> list[int]:
    ids = []
    while (msg := bus.recv(timeout)) is not None:
        ids.append(msg.arbitration_id)
    return ids


def test_a_frame_on_one_group_reaches_that_group_only():
    group_a, group_b = fresh_group(), fresh_group()
    with open_bus("udp_multicast", group_a) as sender, \
            open_bus("udp_multicast", group_a) as same, \
            open_bus("udp_multicast", group_b) as other:
        sender.send(can.Message(arbitration_id=0x1, data=b"\xff" * 7 + b"\xfe",
                                is_extended_id=False))
        assert _received(same) == [0x1]
        assert _received(other, timeout=0.5) == []
