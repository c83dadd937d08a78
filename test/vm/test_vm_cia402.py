"""The driver on two emulated CiA 402 drives over real SocketCAN (vcan0) inside the qemu VM.

One boot runs ``guest_cia402_session.py`` (its docstring lists the phases); the tests here read
its ``EXO_RESULT`` line and decode its ``candump -L`` capture on the host with ``exo_can decode
--json``, then check the controlword sequence on the wire frame by frame against the CiA 402
state table (written here from the standard, not from the project's encoder). Functional
checks only: the guest is emulated.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

pytestmark = [pytest.mark.vcan, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
GUEST = Path(__file__).with_name("guest_cia402_session.py")
#: CiA 402 controlword commands (bits 0-3 and 7): shutdown, switch on, enable operation.
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, FAULT_RESET_BIT = 0x06, 0x07, 0x0F, 0x80
RPDO1 = 0x200  # + node id: controlword (2 bytes) + target torque (2 bytes)


@pytest.fixture(scope="module")
def session(exo_vm: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Boot once, run the guest session; its result and the raw capture lines."""
    out = tmp_path_factory.mktemp("vm_cia402")
    res = exo_vm.run_in_vm(f"{sys.executable} {GUEST} {out}", timeout_s=600, cwd=str(ROOT),
                           env=exo_vm.venv_env())
    lines = [ln for ln in res.output.splitlines() if ln.startswith("EXO_RESULT ")]
    if not lines:
        pytest.fail(f"guest session gave no result (rc {res.returncode}, timed out "
                    f"{res.timed_out}):\n{res.output[-6000:]}", pytrace=False)
    capture = out / "candump.log"
    return {"vm": res, "result": json.loads(lines[-1].removeprefix("EXO_RESULT ")),
            "capture": capture.read_text().splitlines() if capture.exists() else []}


def rpdo1_controlwords(capture: list[str], node: int) -> list[int]:
    """The controlwords of node `node`'s RPDO1 frames, in wire order (``candump -L`` lines:
    ``(time) vcan0 ID#DATA``)."""
    words = []
    for line in capture:
        frame = line.split()[-1]
        can_id, _, data = frame.partition("#")
        if int(can_id, 16) == RPDO1 + node and len(data) >= 4:
            words.append(int(data[2:4] + data[0:2], 16))  # little-endian
    return words


def test_every_guest_check_passed(session: dict[str, Any]) -> None:
    result = session["result"]
    assert set(result["checks"]) >= {"configured_over_sdo", "operation_enabled",
                                     "torque_reaches_the_drives", "emcy_latches_every_drive_out",
                                     "no_fault_reset_unasked"}, result
    assert result["failed"] == [], json.dumps(result, indent=1)[:6000]
    assert session["vm"].returncode == 0, session["vm"].output[-3000:]


@pytest.mark.parametrize("node", [1, 2])
def test_the_controlword_sequence_on_the_wire_is_the_standard_one(session, node) -> None:
    """Shutdown -> switch on -> enable operation to reach OPERATION ENABLED (transitions 2, 3,
    4), then shutdown on the fault (transition 8), and never a fault reset unasked."""
    words = rpdo1_controlwords(session["capture"], node)
    assert words, "no RPDO1 frame captured"
    changes = [w for i, w in enumerate(words) if i == 0 or w != words[i - 1]]
    enabled_at = changes.index(ENABLE_OPERATION)
    assert changes[enabled_at - 2:enabled_at + 1] == [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION]
    assert changes[enabled_at + 1:] and changes[enabled_at + 1] == SHUTDOWN, changes
    assert not any(w & FAULT_RESET_BIT for w in words)


def test_the_capture_decodes_as_canopen(session: dict[str, Any], tmp_path: Path) -> None:
    """exo_can decode names the CANopen frames of a real SocketCAN capture."""
    capture = tmp_path / "candump.log"
    capture.write_text("\n".join(session["capture"]) + "\n")
    dec = subprocess.run([sys.executable, "-m", "exo_ros.cli.exo_can", "decode", str(capture),
                          "--json", "--exoskeleton", str(ROOT / "config" /
                                                         "exoskeleton_cia402.yaml")],
                         capture_output=True, text=True, cwd=ROOT, check=False)
    assert dec.returncode == 0, dec.stderr
    text = dec.stdout
    for kind in ("NMT", "SYNC", "SDO", "EMCY"):
        assert kind in text, (kind, text[:2000])
