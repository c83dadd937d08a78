"""Loop cost per cycle: this checkout's exo_slave (the composed loop) and can_driver against a
git revision's, in one process, cycles interleaved, so that both see the same machine.

    scripts/in-netns.sh python bench/bench_loop_cost.py                 # against main
    scripts/in-netns.sh python bench/bench_loop_cost.py --before HEAD~3 --cycles 8000 --json

The revision is exported (`git archive`) into a temporary directory with the package renamed
`exo_ros_before`; each node is built from both packages on its own python-can virtual channel
with emulated motors answering, configured and activated (autostart off, reply_timeout 1 s so a
stalled host never faults one side only), and `_on_cycle()` is called at ~1 kHz, alternating
which goes first. The number is this thread's CPU time per call (time.thread_time_ns: the
machine's other load does not count), median and mean over the cycles, and the ratio of the
medians (after / before). No spin: timers, diagnostics and DDS traffic are not in it.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import ROOT

PATIENT = ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml"
NODES = (("exo_slave", "ExoSlaveNode"), ("can_driver", "CanDriverNode"))
BEFORE = "exo_ros_before"


def export_before(rev: str, into: Path) -> None:
    """`rev`'s exo_ros as package `exo_ros_before` (and its config/) under `into`."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "exo_ros", "config"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    (into / "exo_ros").rename(into / BEFORE)
    pattern = re.compile(r"\bexo_ros(?=\.|\s+import|$)", re.M)
    for path in (into / BEFORE).rglob("*.py"):
        text = path.read_text()
        path.write_text(pattern.sub(BEFORE, text))


def build(pkg: str, node_module: str, cls_name: str, channel: str) -> tuple[Any, Any]:
    """An active node of `pkg` on `channel`, and the emulated motors answering it."""
    from can_fixtures import EmulatedMotors
    from rclpy.parameter import Parameter

    device_mod = importlib.import_module(f"{pkg}.device")
    device = device_mod.read_device_file(device_mod.config_path("exoskeleton.yaml"))
    motors = EmulatedMotors(channel, {m.can_id: m.spec for m in device.motors.values()})
    motors.positions.update({m.can_id: 0.7 if j == "knee" else 0.0
                             for j, m in device.motors.items()})
    cls = getattr(importlib.import_module(f"{pkg}.nodes.{node_module}"), cls_name)
    node = cls(parameter_overrides=[
        Parameter("patient_file", value=str(PATIENT)),
        Parameter("bus.interface", value="virtual"), Parameter("bus.channel", value=channel),
        Parameter("autostart", value=False), Parameter("reply_timeout", value=1.0)])
    node.trigger_configure()
    node.trigger_activate()
    if node.lifecycle_state() != "active":
        raise SystemExit(f"{pkg} {node_module} did not become active")
    return node, motors


def measure(node_module: str, cls_name: str, cycles: int, warmup: int = 200
            ) -> dict[str, float]:
    """µs per `_on_cycle` of both packages' node, interleaved."""
    built = {pkg: build(pkg, node_module, cls_name, f"loopcost-{os.getpid()}-{node_module}-{pkg}")
             for pkg in (BEFORE, "exo_ros")}
    costs: dict[str, list[float]] = {pkg: [] for pkg in built}
    order = list(built.items())
    try:
        for i in range(cycles + warmup):
            for pkg, (node, _) in (order if i % 2 else order[::-1]):
                t0 = time.thread_time_ns()
                node._on_cycle()
                t1 = time.thread_time_ns()
                if i >= warmup:
                    costs[pkg].append((t1 - t0) * 1e-3)
            time.sleep(0.001)
        faults = {pkg: node.driver.fault for pkg, (node, _) in built.items()
                  if node.driver.fault is not None}
        if faults:
            raise SystemExit(f"{node_module}: a driver faulted during the run: {faults}")
    finally:
        for node, motors in built.values():
            node.safe_stop()
            node.destroy_node()
            motors.close()
    before, after = (statistics.median(costs[p]) for p in (BEFORE, "exo_ros"))
    return {"before_median_us": before, "after_median_us": after,
            "before_mean_us": statistics.fmean(costs[BEFORE]),
            "after_mean_us": statistics.fmean(costs["exo_ros"]), "ratio": after / before}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", default="main", help="git revision to compare with (main)")
    p.add_argument("--cycles", type=int, default=4000, help="cycles per node (4000)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    args = p.parse_args(argv)
    if os.environ.get("EXO_IN_NETNS") != "1":
        raise SystemExit("run it in a network namespace: scripts/in-netns.sh python "
                         "bench/bench_loop_cost.py")
    import rclpy

    with tempfile.TemporaryDirectory(prefix="loopcost_") as tmp:
        export_before(args.before, Path(tmp))
        sys.path.insert(0, tmp)
        rclpy.init()
        try:
            results = {name: measure(name, cls, args.cycles) for name, cls in NODES}
        finally:
            rclpy.try_shutdown()
    if args.json:
        print(json.dumps({"before": args.before, "cycles": args.cycles, **results}))
        return 0
    print(f"| node | {args.before} µs/cycle (median, mean) | this checkout | ratio |")
    print("| --- | ---: | ---: | ---: |")
    for name, r in results.items():
        print(f"| {name} | {r['before_median_us']:.0f}, {r['before_mean_us']:.0f} "
              f"| {r['after_median_us']:.0f}, {r['after_mean_us']:.0f} | {r['ratio']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
