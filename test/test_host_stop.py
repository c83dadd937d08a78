"""Who stopped a session (`exo_ros.recording.host_stop`), from synthetic bags: a starved
thread's watchdog with the loops' own lateness beside it is the host's stop, not the patient's.

The host case is the soak of issue 21: at minute 8.5 the controller's thread starved ("slave
data stale: zero torque", its longest period 255 ms), the simulated leg kept moving and RANGE
latched a few seconds later.
"""

from __future__ import annotations

import pytest

from exo_ros.canbus.supervisor import BUS_RECORD, BusKey
from exo_ros.control.diagnostics import CONTROL_STATUS, DRIVER_STATUS, ControlKey
from exo_ros.recording.host_stop import HOST_STALL_S, LATENESS_KEYS, who_stopped
from exo_ros.recording.metrics import compute_metrics
from exo_ros.recording.report import make_report
from exo_ros.recording.session import StatusSample, load_session
from exo_ros.recording.synthetic import diagnostic_array, exercise_session, write_bag

T0 = 1_700_000_000 * 10**9
OK, WARN, ERROR = 0, 1, 2
PLANT_TIMING = "sim_plant: timing"


def control(level=OK, faults="none", warnings="none", max_period_ms=2.1, message="mode follow"):
    return (CONTROL_STATUS, level, message, {
        ControlKey.MODE: "follow", ControlKey.RAMP: "1.00", ControlKey.ENGAGE: "1.00",
        ControlKey.FAULTS: faults, ControlKey.WARNINGS: warnings,
        ControlKey.MAX_PERIOD_MS: f"{max_period_ms:.2f}"})


def bus(level=OK, fault="none", max_cycle_period_ms=2.2, message="enabled"):
    return (DRIVER_STATUS, level, message, {BusKey.FAULT.value: fault,
                                            BusKey.MAX_CYCLE_PERIOD_MS.value:
                                            f"{max_cycle_period_ms:.2f}"})


def plant(gap_ms=1.2):
    return (PLANT_TIMING, OK, "1000 steps/s", {"tick_gap_max_ms": f"{gap_ms:.1f}"})


def session(tmp_path, timeline, duration=12.0):
    """An exercise's topics with `timeline`: {t s: [statuses]} in place of its diagnostics,
    every 0.5 s; a time missing from it is all OK."""
    entries = [e for e in exercise_session(T0, duration=duration) if e[0] != "/diagnostics"]
    for tick in range(1, int(duration / 0.5)):
        t = tick * 0.5
        ns = T0 + round(t * 1e9)
        entries.append(("/diagnostics", ns, diagnostic_array(
            ns, timeline.get(t, [control(), bus(), plant()]))))
    return write_bag(tmp_path / "bag", entries)


def starved_controller(stall_ms=255.0):
    """The soak's failure: the controller's thread stalls at 8.5 s, RANGE latches at 10 s."""
    stale = "slave data stale: zero torque"
    timeline = {
        8.5: [control(ERROR, warnings="STATE_TIMEOUT", max_period_ms=stall_ms, message=stale),
              bus(), plant()],
        9.0: [control(ERROR, warnings="STATE_TIMEOUT", message=stale), bus(), plant()]}
    for t in (10.0, 10.5, 11.0, 11.5):
        timeline[t] = [control(ERROR, faults="RANGE", message="FAULT RANGE: zero torque; "
                               "~/reset to clear"), bus(), plant()]
    return timeline


def test_a_starved_controller_thread_is_reported_as_the_hosts_stop(tmp_path):
    report = make_report(session(tmp_path, starved_controller()), tmp_path / "report")
    stop = report.metrics.stop
    assert stop is not None and stop.host
    assert stop.time == pytest.approx(8.5, abs=0.01) and stop.reasons == ("STATE_TIMEOUT",)
    assert stop.longest_period == pytest.approx(0.255) and stop.longest_loop == "exo_controller"
    text = report.markdown.read_text()
    assert "## Who stopped the session" in text
    assert "Stopped by the host, not the patient: at 8.50 s" in text and "255 ms" in text
    assert report.metrics.to_dict()["stop"]["host"] is True  # metrics.json says it too


def test_the_same_stop_without_a_stalled_loop_is_the_sessions_own(tmp_path):
    m = compute_metrics(load_session(session(tmp_path, starved_controller(stall_ms=3.0))))
    assert m.stop is not None and not m.stop.host and m.stop.reasons == ("STATE_TIMEOUT",)
    assert m.stop.sentence().startswith("Stopped by the session itself: at 8.50 s")


def test_a_range_fault_with_a_fed_loop_is_not_blamed_on_the_host(tmp_path):
    """The patient pushed the leg out of range: RANGE first, every loop on time."""
    timeline = {t: [control(ERROR, faults="RANGE", message="FAULT RANGE"), bus(), plant()]
                for t in (6.0, 6.5, 7.0)}
    m = compute_metrics(load_session(session(tmp_path, timeline)))
    assert m.stop is not None and m.stop.reasons == ("RANGE",) and not m.stop.host
    assert m.stop.longest_period == pytest.approx(0.0022)  # the driver's 2.2 ms


def test_a_reply_timeout_beside_the_plants_stall_is_the_hosts(tmp_path):
    """The plant's thread starved (it answers for the motors): the driver's REPLY_TIMEOUT."""
    timeline = {5.0: [control(), bus(ERROR, "REPLY_TIMEOUT", message="FAULT REPLY_TIMEOUT"),
                      plant(gap_ms=180.0)],
                5.5: [control(ERROR, message="driver fault REPLY_TIMEOUT: zero torque"),
                      bus(ERROR, "REPLY_TIMEOUT", message="FAULT REPLY_TIMEOUT"), plant()]}
    m = compute_metrics(load_session(session(tmp_path, timeline)))
    assert m.stop is not None and m.stop.host and m.stop.source == DRIVER_STATUS
    assert m.stop.longest_loop == "sim_plant" and m.stop.longest_period == pytest.approx(0.18)


def test_a_session_without_a_fault_has_no_stop_and_the_start_up_wait_is_not_one(tmp_path):
    waiting = [control(ERROR, message="driver inactive: zero torque; re-engages ..."),
               bus(OK, message="inactive"), plant(gap_ms=400.0)]
    report = make_report(session(tmp_path, {0.5: waiting}), tmp_path / "report")
    assert report.metrics.stop is None
    assert "Nothing stopped it" in report.markdown.read_text()


def test_the_stall_threshold_is_inclusive_and_the_window_bounded():
    def at(t, *statuses):
        return [StatusSample(T0 + round(t * 1e9), name, level, message,
                             tuple((k, v) for k, v in values.items()))
                for name, level, message, values in statuses]

    stale = control(ERROR, warnings="STATE_TIMEOUT", message="slave data stale")
    edge = at(3.0, stale) + at(3.5, control(max_period_ms=HOST_STALL_S * 1e3))
    assert who_stopped(edge, T0).host
    far = at(3.0, stale) + at(6.0, control(max_period_ms=900.0))  # 3 s later: not this stop
    assert not who_stopped(far, T0).host
    assert who_stopped(at(1.0, control(), bus()), T0) is None


def test_the_lateness_keys_are_the_ones_the_nodes_publish():
    assert LATENESS_KEYS[DRIVER_STATUS] == BusKey.MAX_CYCLE_PERIOD_MS and BUS_RECORD == \
        DRIVER_STATUS
    assert LATENESS_KEYS[CONTROL_STATUS] == ControlKey.MAX_PERIOD_MS
    # The plant's: test_sim_runtime reads its key off the timing record the plant publishes.
    assert PLANT_TIMING in LATENESS_KEYS
