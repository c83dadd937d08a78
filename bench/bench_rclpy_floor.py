"""What rclpy itself costs at the loop's rate: the floor under exo_slave's CPU (issue 21).

    scripts/in-netns.sh python bench/bench_rclpy_floor.py                  # 1 kHz, ~2 min
    scripts/in-netns.sh python bench/bench_rclpy_floor.py --rates 500,1000 --seconds 10 --json

A publisher process sends /master/joint_states (two joints, as master_leg does, the same QoS)
at the rate; one subscriber process at a time, each with empty callbacks, runs one of:

* ``sub``          the master subscription alone;
* ``timer``        a steady timer at the rate alone (exo_slave's bus cycle is one);
* ``sub+timer``    both: what exo_slave's executor carries before its cycle does any work;
* ``sub+thread``   the subscription, and the rate paced by a Python thread sleeping to an
                   absolute deadline instead of the executor's timer;
* ``thread``       that thread alone;
* ``sub+paced``    the subscription, and the rate paced by the spinning thread itself: it
                   ticks at each deadline and spins the executor (``spin_once``) until the
                   next one, so callbacks and ticks share one thread as with the timer.

Every process uses exo_ros's own executor (`exo_ros.nodes.run.make_executor`, the
EventsExecutor) spun as `run_node` spins it. The number is the subscriber process's CPU (user +
system, `os.times`, every thread: executor, DDS) over the window, as a percentage of one core,
with the messages and ticks it got per second. Compare rows of one run only: the machine's
other load moves them all.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from typing import Any

import _common  # noqa: F401  (exo_ros from this checkout)

VARIANTS = ("sub", "timer", "sub+timer", "sub+thread", "thread", "sub+paced")
TOPIC = "/master/joint_states"


def publisher(rate: float) -> None:
    """Publish the master's message at `rate` until killed."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from exo_ros.nodes.clock import steady_timer
    from exo_ros.nodes.qos import STATE_QOS
    from exo_ros.nodes.run import make_executor

    rclpy.init()
    node = Node("floor_master")
    pub = node.create_publisher(JointState, TOPIC, STATE_QOS)
    msg = JointState(name=["knee", "ankle"], position=[0.7, 0.05], velocity=[0.2, -0.1],
                     effort=[0.0, 0.0])

    def send() -> None:
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)

    steady_timer(node, 1.0 / rate, send)
    executor = make_executor()
    executor.add_node(node)
    while True:
        executor.spin_once(timeout_sec=0.1)


def subscriber(variant: str, rate: float, warmup: float, seconds: float) -> dict[str, Any]:
    """One variant's CPU over `seconds` after `warmup`; returned as a row."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from exo_ros.nodes.clock import steady_timer
    from exo_ros.nodes.qos import MASTER_QOS
    from exo_ros.nodes.run import make_executor

    rclpy.init()
    node = Node("floor_subscriber")
    counts = {"msgs": 0, "ticks": 0}

    def on_master(_msg: JointState) -> None:
        counts["msgs"] += 1

    def tick() -> None:
        counts["ticks"] += 1

    parts = variant.split("+")
    if "sub" in parts:
        node.create_subscription(JointState, TOPIC, on_master, MASTER_QOS)
    if "timer" in parts:
        steady_timer(node, 1.0 / rate, tick)
    if "thread" in parts:
        def paced() -> None:
            deadline = time.monotonic()
            while True:
                deadline += 1.0 / rate
                delay = deadline - time.monotonic()
                if delay > 0.0:
                    time.sleep(delay)
                tick()

        threading.Thread(target=paced, daemon=True).start()
    executor = make_executor()
    executor.add_node(node)

    def spin() -> None:
        if "paced" not in parts:
            while True:
                executor.spin_once(timeout_sec=0.1)
        period, deadline = 1.0 / rate, time.monotonic()
        while True:
            now = time.monotonic()
            if now >= deadline:
                tick()
                deadline += period
            else:
                executor.spin_once(timeout_sec=deadline - now)

    threading.Thread(target=spin, daemon=True).start()
    time.sleep(warmup)
    c0, n0, t0 = os.times(), dict(counts), time.monotonic()
    time.sleep(seconds)
    c1, n1, t1 = os.times(), dict(counts), time.monotonic()
    span = t1 - t0
    return {"variant": variant, "rate_hz": rate,
            "cpu_percent": round(100.0 * (c1.user + c1.system - c0.user - c0.system) / span, 1),
            "msgs_per_s": round((n1["msgs"] - n0["msgs"]) / span),
            "ticks_per_s": round((n1["ticks"] - n0["ticks"]) / span)}


def run(rates: list[float], seconds: float, warmup: float) -> list[dict[str, Any]]:
    """Every variant at every rate, each in its own subscriber process beside the publisher."""
    rows = []
    for rate in rates:
        pub = subprocess.Popen([sys.executable, __file__, "--role", "publisher",
                                "--rates", str(rate)])
        try:
            time.sleep(2.0)
            for variant in VARIANTS:
                out = subprocess.run(
                    [sys.executable, __file__, "--role", variant, "--rates", str(rate),
                     "--seconds", str(seconds), "--warmup", str(warmup)],
                    capture_output=True, text=True, timeout=warmup + seconds + 60)
                if out.returncode != 0:
                    raise RuntimeError(f"{variant} at {rate:g} Hz failed:\n{out.stderr[-2000:]}")
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        finally:
            pub.kill()
            pub.wait()
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", default="1000", help="rates, Hz (default 1000)")
    p.add_argument("--seconds", type=float, default=10.0, help="measured window per variant")
    p.add_argument("--warmup", type=float, default=3.0, help="s before the window")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--role", default="run", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    rates = [float(r) for r in args.rates.split(",")]
    if args.role == "publisher":
        publisher(rates[0])
        return 0
    if args.role in VARIANTS:
        row = subscriber(args.role, rates[0], args.warmup, args.seconds)
        print(json.dumps(row), flush=True)
        os._exit(0)  # the spin threads are daemons blocked in rclpy: no orderly shutdown
    rows = run(rates, args.seconds, args.warmup)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    load = os.getloadavg()[0]
    print(f"rclpy's own cost (empty callbacks), load average {load:.2f} at the end")
    print(f"{'variant':12s} {'rate':>6s} {'CPU % of a core':>16s} {'msgs/s':>7s} {'ticks/s':>8s}")
    for r in rows:
        print(f"{r['variant']:12s} {r['rate_hz']:6.0f} {r['cpu_percent']:16.1f} "
              f"{r['msgs_per_s']:7d} {r['ticks_per_s']:8d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
