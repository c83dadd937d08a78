"""pytest plugin: test layers that may skip locally but are required under CI.

Three layers need something a developer's machine may lack, and their tests skip without it:

* ``netns``   — the node process tests (marker ``netns``): an isolated network namespace,
  i.e. running through scripts/in-netns.sh (test/rosproc.py `needs_netns`);
* ``vcan``    — the VM tests (marker ``vcan``): qemu, a kernel and busybox (test/vm/conftest.py);
* ``engines`` — the rigid-body cross-checks (marker ``engines``): Pinocchio and MuJoCo.

A skip of such a test becomes a failure, with the skip's reason, when the layer is required:
``CI=true`` requires all three, ``EXO_REQUIRE_NETNS=1`` / ``EXO_REQUIRE_VM=1`` /
``EXO_REQUIRE_ENGINES=1`` one each. Otherwise the skips stand, and the end of the run says in
one line what did not run. (xfail is not a skip and is left alone.) The layer tests must skip at
set-up or in the test (skipif markers, fixtures, importorskip inside the test), not while their
module is collected: a module-level skip would hide the items this hook looks at.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import pytest


@dataclass(frozen=True)
class Layer:
    """A test layer: its marker, the variable requiring it, and what it is."""

    marker: str
    env: str
    what: str


LAYERS = (
    Layer("netns", "EXO_REQUIRE_NETNS", "network-namespace process tests"),
    Layer("vcan", "EXO_REQUIRE_VM", "VM tests (qemu, SocketCAN)"),
    Layer("engines", "EXO_REQUIRE_ENGINES", "engine cross-checks (Pinocchio, MuJoCo)"),
)

MARKERS = {
    "netns": "needs an isolated network namespace (unshare -n), i.e. root",
    "vcan": "needs SocketCAN/vcan0; runs inside the qemu test VM (test/vm/exo_vm.py)",
    "engines": "needs the rigid-body engines Pinocchio and MuJoCo (requirements-dev.txt)",
}

#: config.stash key: {layer marker: [(nodeid, reason), ...]} of layer tests that skipped.
SKIPPED = pytest.StashKey[dict]()
#: config.stash key: [(nodeid, layer marker, reason)] of skips turned into failures.
FAILED = pytest.StashKey[list]()


def _truthy(value: str | None) -> bool:
    return (value or "").strip().lower() in ("1", "true", "yes", "on")


def required_by(layer: Layer) -> str | None:
    """What requires `layer` here ("CI=true", "EXO_REQUIRE_VM=1"), or None."""
    if _truthy(os.environ.get("CI")):
        return "CI=true"
    if _truthy(os.environ.get(layer.env)):
        return f"{layer.env}=1"
    return None


def layer_of(item: pytest.Item) -> Layer | None:
    """The first layer whose marker `item` carries."""
    for layer in LAYERS:
        if item.get_closest_marker(layer.marker) is not None:
            return layer
    return None


def _skip_reason(report: pytest.TestReport) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        reason = str(longrepr[2])
        return reason.removeprefix("Skipped: ")
    return str(longrepr)


def pytest_configure(config: pytest.Config) -> None:
    """Register the layer markers not registered yet, and the stashes."""
    known = {line.split(":", 1)[0].strip() for line in config.getini("markers")}
    for name, text in MARKERS.items():
        if name not in known:
            config.addinivalue_line("markers", f"{name}: {text}")
    config.stash[SKIPPED] = {}
    config.stash[FAILED] = []


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo
                              ) -> pytest.TestReport:
    """A skipped layer test: a failure with the reason where required, else noted."""
    report: pytest.TestReport = yield
    if not report.skipped or hasattr(report, "wasxfail"):
        return report
    layer = layer_of(item)
    if layer is None:
        return report
    reason = _skip_reason(report)
    by = required_by(layer)
    if by is None:
        item.config.stash[SKIPPED].setdefault(layer.marker, []).append((item.nodeid, reason))
        return report
    report.outcome = "failed"
    report.longrepr = (f"required layer {layer.marker!r} ({layer.what}) did not run, but "
                       f"{by} requires it: {reason}")
    item.config.stash[FAILED].append((item.nodeid, layer.marker, reason))
    return report


def summary_line(skipped: dict[str, list[tuple[str, str]]]) -> str:
    """One line naming each layer that did not run, how many tests and the first reason."""
    parts = []
    for layer in LAYERS:
        entries = skipped.get(layer.marker)
        if entries:
            reasons = sorted({r for _, r in entries})
            more = f" (+{len(reasons) - 1} other reasons)" if len(reasons) > 1 else ""
            parts.append(f"{layer.marker}: {len(entries)} tests ({reasons[0]}{more})")
    return ("exo_ros: NOT RUN here — " + "; ".join(parts)
            + " — CI=true or EXO_REQUIRE_NETNS/VM/ENGINES=1 make these failures")


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    """Say loudly, in one line, which layers did not run (or were required and failed)."""
    skipped = config.stash.get(SKIPPED, {})
    failed = config.stash.get(FAILED, [])
    if skipped or failed:
        terminalreporter.write_sep("=", "exo_ros: test layers", yellow=True)
    if skipped:
        terminalreporter.write_line(summary_line(skipped), yellow=True, bold=True)
    if failed:
        layers = sorted({marker for _, marker, _ in failed})
        terminalreporter.write_line(
            f"exo_ros: {len(failed)} required tests did not run ({', '.join(layers)}): "
            "reported as failures", red=True, bold=True)
