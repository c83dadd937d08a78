"""Smoke tests of the vcan test VM itself.

Boots are expensive (~5 s, Python ~15x slower inside), so all functional checks share one
boot (``probe``); only the timeout check needs a boot of its own. Checks function, never
timing.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from types import ModuleType
from typing import Any

import pytest

pytestmark = pytest.mark.vcan

PROBE = r"""
import json, os, sys
import can

res = {"executable": sys.executable, "cwd": os.getcwd(), "env": os.environ.get("EXO_VM_PROBE")}
res["vcan0_flags"] = int(open("/sys/class/net/vcan0/flags").read(), 16)
with can.Bus(interface="socketcan", channel="vcan0") as tx, \
        can.Bus(interface="socketcan", channel="vcan0") as rx:
    tx.send(can.Message(arbitration_id=0x123, data=[1, 2, 3, 4], is_extended_id=False))
    got = rx.recv(timeout=10)
res["frame"] = [got.arbitration_id, list(got.data)] if got else None
for d in ("/tmp", "/dev/shm"):
    path = os.path.join(d, f"exo_vm_probe_{os.getpid()}")
    with open(path, "w") as f:
        f.write("ok")
    res[d] = open(path).read()
    os.remove(path)
print("EXO_PROBE " + json.dumps(res))
"""


@pytest.fixture(scope="module")
def probe(exo_vm: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One boot: run the probe with the host's Python, then ``exit 3``."""
    cwd = str(tmp_path_factory.mktemp("vmcwd"))
    cmd = f"{shlex.quote(sys.executable)} -c {shlex.quote(PROBE)} && exit 3"
    res = exo_vm.run_in_vm(cmd, timeout_s=240, env=exo_vm.venv_env(EXO_VM_PROBE="x y"), cwd=cwd)
    lines = [ln for ln in res.output.splitlines() if ln.startswith("EXO_PROBE ")]
    data = json.loads(lines[0].removeprefix("EXO_PROBE ")) if lines else {}
    return {"result": res, "data": data, "cwd": cwd}


def test_probe_ran_cleanly(probe: dict[str, Any]) -> None:
    """The command's output is just its own: no kernel messages, no init chatter."""
    res = probe["result"]
    assert not res.timed_out, res.output
    assert res.output.startswith("EXO_PROBE "), res.output
    assert probe["data"]["executable"] == sys.executable
    assert probe["data"]["cwd"] == probe["cwd"]
    assert probe["data"]["env"] == "x y"


def test_vcan0_is_up(probe: dict[str, Any]) -> None:
    assert probe["data"]["vcan0_flags"] & 0x1, "IFF_UP not set on vcan0"


def test_socketcan_roundtrip(probe: dict[str, Any]) -> None:
    assert probe["data"]["frame"] == [0x123, [1, 2, 3, 4]]


def test_tmp_and_shm_writable(probe: dict[str, Any]) -> None:
    assert probe["data"]["/tmp"] == "ok"
    assert probe["data"]["/dev/shm"] == "ok"


def test_nonzero_exit_code_propagates(probe: dict[str, Any]) -> None:
    assert probe["result"].returncode == 3, probe["result"].output


def test_timeout_is_reported(exo_vm: ModuleType) -> None:
    """A command that outlives its timeout is killed and reported as timed out.

    The timeout covers the boot too, and the suite runs the VM at the lowest CPU priority
    beside the node processes (dev.sh): 40 s leaves a slow boot room to print."""
    t0 = time.monotonic()
    res = exo_vm.run_in_vm("echo started; sleep 600", timeout_s=40)
    assert res.timed_out
    assert res.returncode == 124
    assert "started" in res.output
    assert time.monotonic() - t0 < 120
