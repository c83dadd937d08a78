"""The console's status line and fault words (exo_ros.console.words, .live): pure functions of
the statuses the nodes publish, so every line a therapist reads is pinned here.
"""

import math

import pytest

from exo_ros.console.live import LiveState
from exo_ros.console.words import (
    BUS_STATUS,
    CONTROL_STATUS,
    CONTROLLER_FAULTS,
    DRIVER_FAULTS,
    ERROR,
    MODEL_STATUS,
    OK,
    STATUS_STALE_S,
    WARN,
    StatusView,
    fault_texts,
    status_line,
)
from exo_ros.safety.layer import Fault

NOW = 100.0


def control(level=OK, message="mode follow", received=NOW, **values):
    base = {"mode": "follow", "faults": "none", "stop": "none", "ramp": "1.00",
            "engage": "1.00", "estop": "False", "master_stale": "false",
            "master_refused_because": "-", "driver": "ok"}
    return StatusView(level, message, {**base, **values}, received)


def bus(level=OK, message="enabled", received=NOW, **values):
    return StatusView(level, message, {"state": "enabled", "fault": "none", "estop": "False",
                                       **values}, received)


def line(c=None, b=None, pressed=False, **others):
    statuses = {CONTROL_STATUS: c or control(), BUS_STATUS: b or bus(), **others}
    return status_line(statuses, NOW, pressed)


@pytest.mark.parametrize(("values", "expected"), [
    ({}, "following"),
    ({"mode": "assist"}, "assisting: following with adaptive help"),
    ({"mode": "mirror_gait"}, "mirroring the master's gait"),
    ({"mode": "gravity", "engage": "n/a"}, "gravity compensation: the patient moves freely"),
    ({"mode": "hold", "engage": "n/a"}, "holding the leg still"),
    ({"mode": "off"}, "off: no torque"),
    ({"master_stale": "true"}, "holding: master signal lost"),
    ({"master_refused_because": "NaN position"}, "holding: master signal refused"),
    ({"ramp": "0.40"}, "starting: torque ramping in"),
    ({"engage": "0.25"}, "engaging: moving onto the master leg (25%)"),
    ({"stop": "controlled"}, "stopping: lowering the leg under damping"),
    ({"faults": "TRACKING"}, "stopped: fault (tracking)"),
    ({"faults": "TRACKING|RANGE"}, "stopped: fault (tracking, range)"),
    ({"driver": "not enabled"}, "waiting: motors not enabled (not enabled)"),
    ({"estop": "True", "faults": "ESTOP"}, "stopped: e-stop pressed"),
])
def test_the_status_line_in_words(values, expected):
    assert line(control(**values)) == expected


def test_the_e_stop_wins_over_everything_and_is_seen_from_either_node():
    assert line(pressed=True) == "stopped: e-stop pressed"
    assert line(b=bus(estop="True")) == "stopped: e-stop pressed"
    assert line(control(master_stale="true"), pressed=True) == "stopped: e-stop pressed"


def test_a_driver_fault_is_said_with_its_cause():
    assert line(b=bus(ERROR, "FAULT REPLY_TIMEOUT", fault="REPLY_TIMEOUT")) == \
        "stopped: motors off (a motor stopped replying)"


def test_no_controller_or_an_old_status_is_not_running():
    assert status_line({}, NOW) == "not running: no controller on the graph"
    old = control(received=NOW - STATUS_STALE_S - 0.1)
    assert line(old) == "not running: no controller on the graph"
    # An old e-stop word is not the e-stop state either.
    assert line(control(estop="True", received=NOW - 10)) != "stopped: e-stop pressed"


def test_every_latched_fault_has_words_and_a_next_step():
    assert set(CONTROLLER_FAULTS) == {f.name for f in Fault if f.name != "NONE"}
    from exo_ros.canbus.driver import DriverFault

    assert set(DRIVER_FAULTS) == {f.name for f in DriverFault}
    for what, step in [*CONTROLLER_FAULTS.values(), *DRIVER_FAULTS.values()]:
        assert what.endswith(".") and step.endswith(".") and len(step) > 20


def keys(statuses, pressed=False):
    return [f.key for f in fault_texts(statuses, NOW, pressed)]


def test_fault_words_from_the_controller_and_the_driver_worst_first():
    statuses = {CONTROL_STATUS: control(ERROR, faults="TRACKING", master_stale="true"),
                BUS_STATUS: bus(ERROR, fault="MOTOR_ERROR"),
                "can_driver: knee motor": StatusView(WARN, "hot: torque derated to 50%",
                                                     {"temperature_c": "70.0"}, NOW)}
    found = fault_texts(statuses, NOW)
    assert [f.key for f in found] == ["controller.TRACKING", "driver.MOTOR_ERROR",
                                      "master.lost", "motor.knee.hot"]
    assert [f.level for f in found] == [ERROR, ERROR, WARN, WARN]
    hot = found[-1]
    assert hot.what == "The knee motor is hot (70.0 °C): its torque is reduced to 50 %."
    assert "pause" in hot.next_step


def test_the_e_stop_is_said_once_whoever_pressed():
    pressed = {CONTROL_STATUS: control(ERROR, faults="ESTOP", estop="True"),
               BUS_STATUS: bus(ERROR, fault="ESTOP", estop="True")}
    assert keys(pressed) == ["estop"]
    assert keys(pressed, pressed=True) == ["estop.console"]
    assert "Release STOP" in fault_texts(pressed, NOW, True)[0].next_step


def test_lost_data_after_the_motors_stopped_is_no_second_fault():
    lost = control(ERROR, "slave data stale: zero torque", faults="STATE_LOST")
    assert keys({CONTROL_STATUS: lost, BUS_STATUS: bus()}) == ["controller.STATE_LOST",
                                                               "slave.stale"]
    assert keys({CONTROL_STATUS: lost, BUS_STATUS: bus(ERROR, fault="REPLY_TIMEOUT")}) == [
        "driver.REPLY_TIMEOUT"]
    assert keys({CONTROL_STATUS: lost, BUS_STATUS: bus()}, pressed=True) == ["estop.console"]


@pytest.mark.parametrize(("message", "key"), [
    ("no reply", "motor.ankle.silent"),
    ("error code 3", "motor.ankle.error"),
    ("at or beyond its hard range: outward torque cut", "motor.ankle.range"),
    ("temperature not reported: no thermal protection", "motor.ankle.temperature"),
    ("something new", "motor.ankle"),
])
def test_motor_statuses_in_words(message, key):
    statuses = {CONTROL_STATUS: control(),
                "can_driver: ankle motor": StatusView(ERROR, message, {}, NOW)}
    assert keys(statuses) == [key]


def test_fine_and_old_statuses_say_nothing_and_a_missing_controller_is_said():
    statuses = {CONTROL_STATUS: control(), BUS_STATUS: bus(),
                "can_driver: knee motor": StatusView(OK, "ok", {}, NOW),
                "can_driver: ankle motor": StatusView(ERROR, "no reply", {}, NOW - 10),
                MODEL_STATUS: StatusView(OK, "ok", {}, NOW)}
    assert keys(statuses) == []
    assert keys({}) == ["controller.missing"]
    statuses[MODEL_STATUS] = StatusView(WARN, "gravity model off by 20 %", {}, NOW)
    assert keys(statuses) == ["model"]


def test_the_live_snapshot_degrees_staleness_and_motors_off():
    t = [NOW]
    live = LiveState(clock=lambda: t[0])
    live.limits = {"knee": {"min_deg": 0.0, "max_deg": 120.0, "max_effort": 15.0}}
    live.on_master(["ankle", "knee"], [0.1, math.radians(30)])
    live.on_slave(["knee", "ankle"], [math.radians(29), 0.0], [-11.5, float("nan")])
    live.on_status(CONTROL_STATUS, OK, "mode follow", dict(control().values))
    s = live.snapshot()
    assert s["joints"]["knee"] == {"master_deg": 30.0, "slave_deg": 29.0, "torque": -11.5,
                                   "limits": {"min_deg": 0.0, "max_deg": 120.0,
                                              "max_effort": 15.0}}
    assert s["joints"]["ankle"]["torque"] is None  # NaN is no number on the page
    assert s["status"] == "following" and s["mode"] == "follow" and s["faults"] == []
    assert s["estop"] == {"console": False, "topic": False, "engaged": False}
    t[0] += 1.0  # the samples are old: shown as missing, not as their last value
    assert s["joints"]["knee"]["slave_deg"] == 29.0
    s = live.snapshot()
    assert s["joints"]["knee"]["slave_deg"] is None and s["joints"]["knee"]["torque"] is None
    live.on_status(BUS_STATUS, ERROR, "FAULT ESTOP", dict(bus(fault="ESTOP", state="fault")
                                                          .values))
    s = live.snapshot()  # out of motor mode: zero torque, not unknown
    assert s["joints"]["knee"]["torque"] == 0.0 and s["motors"] == "off"
    live.on_estop(True)
    assert live.snapshot()["estop"]["engaged"] is True


def test_the_driver_s_e_stop_latch_is_read_from_its_own_record():
    """Reset re-activates the driver when its record shows the latch, even while the page's
    fault list hides it (a record from before the release still shows the e-stop pressed)."""
    live = LiveState(clock=lambda: NOW)
    assert not live.driver_estop_latched()  # no driver heard yet
    live.on_status(BUS_STATUS, OK, "enabled", dict(bus().values))
    assert not live.driver_estop_latched()
    live.on_status(BUS_STATUS, ERROR, "FAULT ESTOP", dict(bus(fault="ESTOP", state="fault",
                                                              estop="True").values))
    live.on_status(CONTROL_STATUS, OK, "mode follow", dict(control(estop="False").values))
    assert live.driver_estop_latched()
    assert "driver.ESTOP" not in [f["key"] for f in live.snapshot()["faults"]]  # hidden there
    live.on_status(BUS_STATUS, ERROR, "FAULT ESTOP", dict(bus(fault="ESTOP", state="fault",
                                                              estop="False").values))
    assert live.driver_estop_latched()  # released, not yet re-activated
    live.on_status(BUS_STATUS, ERROR, "FAULT REPLY_TIMEOUT", dict(bus(
        fault="REPLY_TIMEOUT", state="fault").values))
    assert not live.driver_estop_latched()  # another fault: the driver's ~/reset clears it
