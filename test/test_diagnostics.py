"""exo_ros.diagnostics: the typed records, the e-stop's record, and a record as
diagnostic_msgs/DiagnosticStatus (`exo_ros.nodes.estop_input.diagnostic_status`)."""

from __future__ import annotations

import dataclasses

import pytest

from exo_ros.diagnostics import DiagRecord, EstopKey, Level, estop_record
from exo_ros.safety.estop import EstopSources, SourceMessage


def test_the_estop_record():
    sources = EstopSources(heartbeat_timeout=0.0, start=0.0)
    record = estop_record(sources, "can_driver: e-stop", 1.0)
    assert (record.level, record.message, record.hardware_id) == (
        Level.OK, "no e-stop message yet", "/estop, /estop/sources")
    assert [k for k, _ in record.values][:4] == [k.value for k in EstopKey]
    assert record.value(EstopKey.HEARTBEAT_SOURCE) == "(any identified)"
    sources.anonymous(True, 1.0)
    record = estop_record(sources, "n", 2.0)
    assert (record.level, record.message) == (Level.ERROR, "pressed by anonymous")
    assert record.value(EstopKey.ENGAGED) == "True"
    assert record.value("source.anonymous") == "PRESSED, 1.00 s ago (anonymous Bool)"
    deadman = EstopSources(heartbeat_timeout=0.5, heartbeat_source="op", start=0.0)
    assert estop_record(deadman, "n", 0.1).level == Level.WARN  # before the first heartbeat
    deadman.identified(SourceMessage("op", False, 10.0, 1), 0.2, 10.0)
    assert estop_record(deadman, "n", 0.3).level == Level.OK


def test_a_record_as_a_diagnostic_status():
    from diagnostic_msgs.msg import DiagnosticStatus

    from exo_ros.nodes.estop_input import diagnostic_status

    status = diagnostic_status(DiagRecord(Level.WARN, "can_driver: bus", "m", "virtual:ch",
                                          (("state", "enabled"), ("fault", "none"))))
    assert status.level == DiagnosticStatus.WARN and status.name == "can_driver: bus"
    assert (status.message, status.hardware_id) == ("m", "virtual:ch")
    assert [(kv.key, kv.value) for kv in status.values] == [("state", "enabled"),
                                                            ("fault", "none")]
    assert [diagnostic_status(DiagRecord(level, "n", "m")).level for level in Level] == [
        DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
        DiagnosticStatus.STALE]


def test_a_record_is_frozen():
    record = DiagRecord(Level.OK, "n", "m")
    with pytest.raises(dataclasses.FrozenInstanceError):
        record.level = Level.ERROR  # type: ignore[misc]
    with pytest.raises(KeyError):
        record.value("state")
