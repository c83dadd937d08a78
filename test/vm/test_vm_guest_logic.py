"""The host-side and guest-side verdict logic of the VM sessions, without a VM.

The guest measures stalls (guest_lib.longest_silence, guest_can_session.Rig.fault_window) and
the host decides what they excuse (test_vm_can_driver.excused); the four-node session scores
tracking with a capped lag (guest_sim_session.tracking). All plain Python.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import guest_can_session
import guest_sim_session
import pytest
from guest_lib import longest_silence
from test_vm_can_driver import excused


def test_longest_silence_counts_overlapping_gaps_whole() -> None:
    times = [0.0, 0.1, 0.2, 1.5, 1.6, 3.0]
    assert longest_silence(times, 1.0, 1.1) == pytest.approx(1.3)  # 0.2 → 1.5, in full
    assert longest_silence(times, 1.55, 1.58) == pytest.approx(0.1)
    assert longest_silence(times, 1.7, 2.0) == pytest.approx(1.4)  # 1.6 → 3.0
    assert longest_silence([0.0, 0.1], 0.5, 2.0) == 0.0  # never resumed: a dead node
    assert longest_silence([], 0.0, 1.0) == 0.0


def _diag(state: str) -> SimpleNamespace:
    kv = [SimpleNamespace(key="state", value=state), SimpleNamespace(key="fault", value="x")]
    return SimpleNamespace(status=[SimpleNamespace(name=guest_can_session.BUS_STATUS,
                                                   values=kv, level=0, message="")])


def _rig(states: list[tuple[float, str]]) -> guest_can_session.Rig:
    rig = object.__new__(guest_can_session.Rig)  # no processes: only the probe's records
    rig.probe = SimpleNamespace(timed=lambda topic: [(t, _diag(s)) for t, s in states])
    return rig


def test_fault_window_starts_one_timeout_before_the_last_enabled_status() -> None:
    timeout = guest_can_session.REPLY_TIMEOUT
    states = [(1.0, "fault"), (2.0, "enabled"), (5.0, "enabled"), (5.5, "enabled"),
              (6.0, "fault"), (6.5, "fault")]
    assert _rig(states).fault_window() == pytest.approx((5.5 - timeout, 6.0))


def test_fault_window_not_before_the_enabled_run() -> None:
    states = [(1.0, "fault"), (5.2, "enabled"), (5.5, "enabled"), (6.0, "fault")]
    assert _rig(states).fault_window() == pytest.approx((5.2, 6.0))
    assert _rig([(1.0, "fault")]).fault_window() is None  # never enabled: no window


def _fault(kind: str, stall: float | None) -> dict:
    return {"before": "link", "bus": {"fault": kind, "state": "fault"}, "stall_s": stall,
            "stalls_s": {}}


@pytest.mark.parametrize(("kind", "stall", "ok"), [
    ("REPLY_TIMEOUT", 1.2, True),
    ("REPLY_TIMEOUT", 1.0, True),
    ("REPLY_TIMEOUT", 0.6, False),  # shorter than the reply_timeout: a real fault
    ("REPLY_TIMEOUT", None, False),  # nothing measured
    ("BUS_ERROR", 5.0, False),  # a stall does not explain a send error
])
def test_only_a_reply_timeout_during_a_long_stall_is_excused(kind: str, stall: float | None,
                                                             ok: bool) -> None:
    assert excused(_fault(kind, stall), 1.0) is ok


# ----- the four-node session's tracking check ----------------------------------------------


def _sine(lag: float, amplitude: float = math.radians(20.0)) -> list[tuple[float, float]]:
    """The master's 0.5 Hz knee sine sampled at 25 Hz for 10 s, delayed by `lag` s."""
    return [(k / 25.0, math.radians(45.0) + amplitude * math.sin(math.pi * (k / 25.0 - lag)))
            for k in range(250)]


def test_tracking_compensates_a_loop_delay() -> None:
    got = guest_sim_session.tracking(_sine(0.0), _sine(0.2))
    assert got["lag_s"] == pytest.approx(0.2) and not got["lag_at_cap"]
    assert got["rms"] < math.radians(0.5) and got["corr"] > 0.99


def test_tracking_does_not_excuse_a_response_out_of_phase() -> None:
    """180° out of phase (a 1 s lag at 0.5 Hz) must fail the session's bounds."""
    got = guest_sim_session.tracking(_sine(0.0), _sine(1.0))
    assert got["lag_s"] <= guest_sim_session.MAX_LAG_S and got["lag_at_cap"]
    assert got["rms"] > guest_sim_session.RMS_BOUND and got["corr"] < 0.9
