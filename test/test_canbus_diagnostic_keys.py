"""The driver's diagnostic vocabulary (`exo_ros.canbus.diagnostic_keys`): one home for the bus
record's name and keys, which the supervisor writes, the controller reads and the synthetic bags
fake."""

from __future__ import annotations

import io
import tokenize

from paths import ROOT

from exo_ros.canbus.diagnostic_keys import (
    BUS_RECORD,
    ENABLED_STATE,
    FAULT_NONE,
    BusKey,
)
from exo_ros.canbus.driver import DriverState
from exo_ros.control.diagnostics import DRIVER_STATUS
from exo_ros.recording.synthetic import exercise_session


def _string_literals(path) -> list[tuple[int, str]]:
    """(line, value) of every plain string literal in a module (docstrings are whole strings)."""
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
        if tok.type == tokenize.STRING and tok.string[:1] in "\"'":
            out.append((tok.start[0], tok.string[1:-1]))
    return out


def test_no_module_but_the_keys_module_spells_the_bus_record():
    """Before this module the supervisor and control.diagnostics each had "can_driver: bus",
    and control.runtime read the keys "state" and "fault" by string."""
    home = ROOT / "exo_ros" / "canbus" / "diagnostic_keys.py"
    offenders = [f"{path.relative_to(ROOT)}:{line}: {value!r}"
                 for path in sorted((ROOT / "exo_ros").rglob("*.py")) if path != home
                 for line, value in _string_literals(path) if value == BUS_RECORD]
    assert not offenders, offenders
    runtime = ROOT / "exo_ros" / "control" / "runtime.py"
    assert not [v for _, v in _string_literals(runtime) if v in ("state", "fault")]


def test_the_controller_follows_the_record_the_supervisor_names():
    assert DRIVER_STATUS == BUS_RECORD == "can_driver: bus"
    # control may not import canbus.driver: the value the bus record carries for "enabled"
    # is held equal to the driver's state here.
    assert DriverState.ENABLED.value == ENABLED_STATE


def test_the_synthetic_bus_record_carries_the_keys_the_controller_reads():
    """exercise_session's bus statuses carry state and fault as a real record does: OK ones
    read as a driver that applies torque, the ERROR ones as a fault."""
    entries = exercise_session(0, duration=3.0, rate=50.0, faults=1)
    bus = [status for topic, _, msg in entries if topic == "/diagnostics"
           for status in msg.status if status.name == BUS_RECORD]
    assert bus
    read = [(s.level, {kv.key: kv.value for kv in s.values}) for s in bus]
    applying = [v[BusKey.STATE] == ENABLED_STATE and v[BusKey.FAULT] == FAULT_NONE
                for _, v in read]
    assert [level == 0 for level, _ in read] == applying
    assert applying.count(False) == 1
