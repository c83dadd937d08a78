"""The controller's cycle cost, µs: this checkout's exo_controller against an earlier revision's,
in the same process, interleaved.

One cycle is what the node does per control period: a /master/joint_states sample through its
callback, a /slave/joint_states sample through its callback (with /slave/patient_effort), the
tick (`_tick`: the core, the safety layer, /slave/joint_commands); the diagnostics
(`_publish_diag`: four statuses, once per `diagnostics_rate_hz`) are timed apart. The earlier
revision's node module (`git show REV:exo_ros/nodes/exo_controller.py`, default: the merge
base with main) is loaded beside this one; both use this checkout's core. Both nodes are built
in one rclpy context and never spun: the callbacks are called directly with stamped messages
(a slow sine on the knee), so the figures are the Python work of a cycle, without DDS.

    scripts/in-netns.sh env ROS_DOMAIN_ID=57 python bench/bench_controller_tick.py [--rounds N]

Method: the two nodes alternate in blocks of `--block` cycles, `--rounds` times; per node the
best block's mean is kept (the machine is shared: the ratio in the same run is the figure to
read, the µs are for information).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import ROOT

PATIENT = ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml"


def load_before(rev: str, directory: Path) -> Any:
    """The node module of revision `rev` as `exo_controller_before`."""
    source = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:exo_ros/nodes/exo_controller.py"],
        check=True, capture_output=True, text=True).stdout
    path = directory / "exo_controller_before.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("exo_controller_before", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["exo_controller_before"] = module
    spec.loader.exec_module(module)
    return module


def joint_state(t: float, position: tuple[float, float], velocity: tuple[float, float]) -> Any:
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = int((t - int(t)) * 1e9)
    msg.name = ["knee", "ankle"]
    msg.position = list(position)
    msg.velocity = list(velocity)
    msg.effort = [0.0, 0.0]
    return msg


def cycle(node: Any, t: float) -> None:
    """One control period's callbacks at wall time `t`: master, slave, tick."""
    knee = math.radians(45.0) + math.radians(10.0) * math.sin(2.0 * math.pi * 0.5 * t)
    knee_v = math.radians(10.0) * math.pi * math.cos(2.0 * math.pi * 0.5 * t)
    node._on_master(joint_state(t, (knee, 0.0), (knee_v, 0.0)))
    node._on_slave(joint_state(t, (knee, 0.0), (knee_v, 0.0)))
    node._tick()


def diagnostics(node: Any) -> None:
    node._publish_diag()  # the statuses and the e-stop's, published


def best_block_us(node: Any, block: int, work: str) -> float:
    start = time.perf_counter()
    for _ in range(block):
        if work == "cycle":
            cycle(node, time.time())
        else:
            diagnostics(node)
    return (time.perf_counter() - start) / block * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--before", default=None, help="revision (default: merge base with main)")
    parser.add_argument("--block", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rev = args.before or subprocess.run(
        ["git", "-C", str(ROOT), "merge-base", "HEAD", "main"], check=True, capture_output=True,
        text=True).stdout.strip()

    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from exo_ros.nodes.exo_controller import ExoControllerNode

    with tempfile.TemporaryDirectory() as tmp:
        before_module = load_before(rev, Path(tmp))
        context = Context()
        rclpy.init(context=context)
        params = [Parameter("patient_file", value=str(PATIENT))]
        nodes = {
            "before": before_module.ExoControllerNode(context=context, namespace="before",
                                                      parameter_overrides=params),
            "after": ExoControllerNode(context=context, namespace="after",
                                       parameter_overrides=params),
        }
        results: dict[str, dict[str, float]] = {k: {} for k in nodes}
        try:
            for work in ("cycle", "diagnostics"):
                for node in nodes.values():  # warm-up: engage, ramp in, fill the windows
                    for _ in range(1500 if work == "cycle" else 50):
                        if work == "cycle":
                            cycle(node, time.time())
                        else:
                            diagnostics(node)
                best = {k: math.inf for k in nodes}
                for _ in range(args.rounds):
                    for label, node in nodes.items():
                        block = args.block if work == "cycle" else max(args.block // 10, 10)
                        best[label] = min(best[label], best_block_us(node, block, work))
                for label in nodes:
                    results[label][work] = best[label]
            faults = {k: node.fault_names() for k, node in nodes.items()}
        finally:
            for node in nodes.values():
                node.destroy_node()
            context.try_shutdown()
    ratio = {w: results["after"][w] / results["before"][w] for w in ("cycle", "diagnostics")}
    if args.json:
        print(json.dumps({"before": rev, "us": results, "ratio": ratio, "faults": faults}))
        return 0
    print(f"exo_controller cycle cost, µs (best block mean; before = {rev[:10]}):\n")
    print("| | before | after | after / before |")
    print("|---|---:|---:|---:|")
    for work, what in (("cycle", "master + slave callbacks + tick"),
                       ("diagnostics", "diagnostics (/diagnostics, 4 statuses)")):
        print(f"| {what} | {results['before'][work]:.1f} | {results['after'][work]:.1f} | "
              f"{ratio[work]:.3f} |")
    print(f"\nfaults after the run: {faults}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
