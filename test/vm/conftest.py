"""pytest glue for the vcan test VM (see exo_vm.py).

Registers the ``vcan`` marker and provides the session fixture ``exo_vm``: the exo_vm module,
with the kernel and initramfs prepared, or a skip with the reason where qemu cannot run.
"""

from __future__ import annotations

import sys
from pathlib import Path
from types import ModuleType

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import exo_vm as _exo_vm  # found through the sys.path entry above

VCAN_MARKER = "vcan: needs SocketCAN/vcan0; runs inside the qemu test VM (test/vm/exo_vm.py)"


def pytest_configure(config: pytest.Config) -> None:
    """Register ``vcan`` unless pyproject/another conftest already did (no duplicates)."""
    if not any(line.split(":", 1)[0].strip() == "vcan" for line in config.getini("markers")):
        config.addinivalue_line("markers", VCAN_MARKER)


@pytest.fixture(scope="session", name="exo_vm")
def exo_vm_fixture() -> ModuleType:
    """The exo_vm module, ready to boot; skips where qemu/busybox/a kernel are missing."""
    ok, reason = _exo_vm.vm_available()
    if not ok:
        pytest.skip(f"test VM unavailable: {reason}")
    try:
        _exo_vm.prepare()
    except (RuntimeError, OSError) as exc:  # a real error, not a reason to skip
        pytest.fail(f"preparing the test VM failed: {exc}", pytrace=False)
    return _exo_vm
