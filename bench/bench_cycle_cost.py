"""The loop's CPU per cycle, broken down: bus read, bus write, control step, publishing,
diagnostics, inputs; for exo_slave (composed) and for can_driver + exo_controller (the four
processes' two loop nodes), at 500 Hz and 1 kHz, with the monitoring topics per cycle and
decimated (`publish_rate_hz`), in one process so that every row sees the same machine.

    scripts/in-netns.sh python bench/bench_cycle_cost.py                   # udp_multicast
    python bench/bench_cycle_cost.py --bus virtual --cycles 2000 --json    # no netns needed

Each node is built in this process (as bench_loop_cost.py does) on its own bus channel with
emulated motors answering in a thread, configured and activated, and its callbacks are called
here at the rate (sleep-paced): exo_slave's `_on_cycle` and its master subscription's callback;
for the separate nodes, the driver's `_on_cycle`, the controller's `/slave/joint_states`
callback with the message the driver just published, the controller's `_tick`, and the
driver's `/slave/joint_commands` callback with the controller's message (the DDS hop between
them left out: the messages are handed over, so the subscribers' deserialisation is not
counted, the publishers' serialisation is). Diagnostics are published at their rate
(`diagnostics_rate_hz`, 2 Hz) and their cost is spread over the cycles.

Per part, this thread's CPU time (time.thread_time_ns) around the node's own method, less the
clock read's own cost (`Meter`): bus read
= `MotorDriver.read`, bus write = `MotorDriver.write` (and, separately, the driver's cycle
around them: watchdogs, pacing), control step = `ControlCore.step` with the runtime's
bookkeeping (exo_slave) or `ControllerRuntime.tick` (exo_controller), publishing = building
and publishing the topics' messages, diagnostics = `_publish_diag`, inputs = the subscription
callbacks; "other" is the cycle's total minus its parts (the wrappers' remaining cost is in
the parts: a µs or two each). µs per cycle are means over the
cycles (a part that runs on some cycles only is spread over all); the rows' ratios are what
to read on a shared machine, the absolute numbers move with its load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import _common  # noqa: F401 - sys.path: exo_ros and test/ of this checkout
from _common import ROOT

PATIENT = ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml"
PARTS = ("bus read", "bus write", "driver cycle", "control step", "publishing", "diagnostics",
         "inputs")
DIAG_RATE_HZ = 2.0


def _timer_overhead_ns() -> float:
    """CPU ns one timed call adds to its own part (the clock read inside the interval)."""
    def empty() -> None:
        pass

    samples = []
    for _ in range(2000):
        t0 = time.thread_time_ns()
        empty()
        samples.append(time.thread_time_ns() - t0)
    return float(statistics.median(samples))


class Meter:
    """Per named part, this thread's CPU time in it (time.thread_time_ns, which a preemption
    does not inflate, as a wall clock would under load), less the clock read's own cost per
    call (`_timer_overhead_ns`); per cycle, the thread's CPU time of the whole cycle.
    """

    OVERHEAD_NS = 0.0  # set once in main()

    def __init__(self) -> None:
        self.ns: dict[str, int] = defaultdict(int)
        self.calls: dict[str, int] = defaultdict(int)
        self.cycles = 0
        self.total_ns = 0

    def wrap(self, obj: Any, name: str, part: str) -> None:
        """Time `obj.name` (an instance attribute shadows the method) into `part`."""
        inner: Callable[..., Any] = getattr(obj, name)
        ns, calls, clock = self.ns, self.calls, time.thread_time_ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                ns[part] += clock() - t0
                calls[part] += 1

        setattr(obj, name, timed)

    def clear(self) -> None:
        """Forget the calls so far (the warm-up's)."""
        self.ns.clear()
        self.calls.clear()

    def per_cycle_us(self) -> dict[str, float]:
        n = max(self.cycles, 1)
        out = {part: max(0.0, self.ns.get(part, 0) - self.OVERHEAD_NS * self.calls.get(part, 0))
               * 1e-3 / n for part in PARTS}
        out["driver cycle"] = max(0.0, out["driver cycle"] - out["bus read"] - out["bus write"])
        out["total"] = self.total_ns * 1e-3 / n
        out["other"] = max(0.0, out["total"] - sum(out[p] for p in PARTS))
        return out


def _params(rate: float, publish_rate: float | None, bus: str, channel: str) -> list[Any]:
    from rclpy.parameter import Parameter

    params = [Parameter("patient_file", value=str(PATIENT)),
              Parameter("bus.interface", value=bus), Parameter("bus.channel", value=channel),
              Parameter("rate_hz", value=rate), Parameter("autostart", value=False),
              Parameter("reply_timeout", value=1.0)]
    if publish_rate is not None:
        params.append(Parameter("publish_rate_hz", value=publish_rate))
    return params


def _motors(channel: str, bus: str) -> Any:
    from can_fixtures import EmulatedMotors

    from exo_ros.calibration import load_device_file
    from exo_ros.device import config_path

    device = load_device_file(config_path("exoskeleton.yaml"))
    motors = EmulatedMotors(channel, {m.can_id: m.spec for m in device.motors.values()},
                            interface=bus)
    motors.positions.update({m.can_id: 0.7 if j == "knee" else 0.0
                             for j, m in device.motors.items()})
    motors.received = _Discard()  # an hour's frames are not kept
    return motors


class _Discard(list):  # type: ignore[type-arg]
    """A `received` list that keeps nothing (the bench never reads it)."""

    def append(self, item: Any) -> None:
        pass


def _activate(node: Any) -> None:
    node.trigger_configure()
    node.trigger_activate()
    if node.lifecycle_state() != "active":
        raise SystemExit(f"{node.get_name()} did not become active")


def master_message(t: float) -> Any:
    """The knee sine master_leg plays (45° ± 20° at 0.5 Hz), stamped now."""
    import math

    from sensor_msgs.msg import JointState

    msg = JointState()
    now = time.time()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1.0) * 1e9)
    w, amp = 2.0 * math.pi * 0.5, math.radians(20.0)
    msg.name = ["knee", "ankle"]
    msg.position = [math.radians(45.0) + amp * math.sin(w * t), 0.0]
    msg.velocity = [amp * w * math.cos(w * t), 0.0]
    return msg


def _pace(rate: float, cycles: int, warmup: int, step: Callable[[int], None],
          meter: Meter, diag: Callable[[], None]) -> None:
    period, every = 1.0 / rate, max(1, round(rate / DIAG_RATE_HZ))
    next_t = time.monotonic()
    for i in range(warmup + cycles):
        counting = i >= warmup
        t0 = time.thread_time_ns()
        step(i)
        if i % every == 0:
            diag()
        if counting:
            meter.total_ns += time.thread_time_ns() - t0
            meter.cycles += 1
        elif i == warmup - 1:
            meter.clear()
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()


def composed(rate: float, publish_rate: float | None, bus: str, channel: str, cycles: int,
             warmup: int) -> dict[str, Any]:
    """exo_slave's cycle and master callback at `rate`."""
    from exo_ros.nodes.exo_slave import ExoSlaveNode

    motors = _motors(channel, bus)
    node = ExoSlaveNode(parameter_overrides=_params(rate, publish_rate, bus, channel))
    meter = Meter()
    try:
        _activate(node)
        node.runtime.driver_ok = True
        meter.wrap(node.driver, "read", "bus read")
        meter.wrap(node.driver, "write", "bus write")
        meter.wrap(node.slave_cycle, "step", "driver cycle")  # minus read/write = the rest
        meter.wrap(node.slave_cycle.core, "step", "_core")  # inside the slave cycle's step
        meter.wrap(node.slave_cycle.core, "step", "control step")
        for name in ("before_tick", "after_tick", "set_driver"):
            meter.wrap(node.runtime, name, "control step")
        meter.wrap(node, "_publish_states", "publishing")
        for name in ("publish_command", "publish_effort"):
            meter.wrap(node.control, name, "publishing")
        meter.wrap(node, "_on_master", "inputs")
        meter.wrap(node, "_publish_diag", "diagnostics")
        start = time.monotonic()

        def step(_: int) -> None:
            node._on_master(master_message(time.monotonic() - start))
            node._on_cycle()

        _pace(rate, cycles, warmup, step, meter, node._publish_diag)
        fault = node.driver.fault
    finally:
        node.safe_stop()
        node.destroy_node()
        motors.close()
    out = meter.per_cycle_us()
    # the slave cycle's own time without the control step nested in it
    core = (meter.ns["_core"] - Meter.OVERHEAD_NS * meter.calls["_core"]) * 1e-3 / meter.cycles
    out["driver cycle"] = max(0.0, out["driver cycle"] - core)
    return {"node": "exo_slave", "rate_hz": rate, "publish_rate_hz": publish_rate or rate,
            "us": out, "fault": fault.name if fault else "none"}


def separate(rate: float, bus: str, channel: str, cycles: int, warmup: int) -> dict[str, Any]:
    """can_driver's cycle and command callback, exo_controller's tick and slave callback."""
    from exo_ros.nodes.can_driver import CanDriverNode
    from exo_ros.nodes.exo_controller import ExoControllerNode

    motors = _motors(channel, bus)
    params = _params(rate, None, bus, channel)
    driver = CanDriverNode(parameter_overrides=[*params, _param("command_timeout", 1.0)])
    controller = ExoControllerNode(parameter_overrides=[
        p for p in params if p.name in ("patient_file", "rate_hz")])
    meters = {"can_driver": Meter(), "exo_controller": Meter()}
    states: list[Any] = []
    commands: list[Any] = []
    try:
        _activate(driver)
        controller.runtime.set_driver(True)
        d, c = meters["can_driver"], meters["exo_controller"]
        d.wrap(driver.driver, "read", "bus read")
        d.wrap(driver.driver, "write", "bus write")
        d.wrap(driver.supervisor, "read", "driver cycle")
        d.wrap(driver.supervisor, "write_cycle", "driver cycle")
        d.wrap(driver.supervisor, "write_on_arrival", "driver cycle")
        d.wrap(driver, "_publish_states", "publishing")
        d.wrap(driver, "_on_command", "inputs")
        d.wrap(driver, "_publish_diag", "diagnostics")
        c.wrap(controller.runtime, "tick", "control step")
        c.wrap(controller.control, "publish_command", "publishing")
        c.wrap(controller.control, "publish_participation", "publishing")
        c.wrap(controller, "_on_master", "inputs")
        c.wrap(controller, "_on_slave", "inputs")
        c.wrap(controller, "_publish_diag", "diagnostics")
        _capture(driver.bus.states_pub, states)
        _capture(controller.control.cmd_pub, commands)
        start = time.monotonic()
        counting = [False]

        def step(i: int) -> None:
            counting[0] = i >= warmup
            if i == warmup:  # the warm-up's parts are not counted
                d.clear()
                c.clear()
            t0 = time.thread_time_ns()
            driver._on_cycle()
            t1 = time.thread_time_ns()
            controller._on_master(master_message(time.monotonic() - start))
            while states:
                controller._on_slave(states.pop(0))
            controller._tick()
            t2 = time.thread_time_ns()
            while commands:
                driver._on_command_arrival(commands.pop(0))
            t3 = time.thread_time_ns()
            if counting[0]:
                d.total_ns += (t1 - t0) + (t3 - t2)
                c.total_ns += t2 - t1
                d.cycles += 1
                c.cycles += 1

        def diag() -> None:
            t0 = time.thread_time_ns()
            driver._publish_diag()
            t1 = time.thread_time_ns()
            controller._publish_diag()
            t2 = time.thread_time_ns()
            if counting[0]:
                d.total_ns += t1 - t0
                c.total_ns += t2 - t1

        _pace(rate, cycles, warmup, step, Meter(), diag)  # its own count is not used here
        fault = driver.driver.fault
    finally:
        driver.safe_stop()
        controller.destroy_node()
        driver.destroy_node()
        motors.close()
    return {"node": "can_driver + exo_controller", "rate_hz": rate, "publish_rate_hz": rate,
            "us": {k: m.per_cycle_us() for k, m in meters.items()},
            "fault": fault.name if fault else "none"}


def _param(name: str, value: Any) -> Any:
    from rclpy.parameter import Parameter

    return Parameter(name, value=value)


def _capture(publisher: Any, into: list[Any]) -> None:
    """Keep every message `publisher` publishes (and still publish it: its cost counts)."""
    inner = publisher.publish

    def publish(msg: Any) -> None:
        inner(msg)
        into.append(msg)

    publisher.publish = publish


def markdown(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    head = ("| arrangement | node | rate | topics at | " + " | ".join(PARTS) + " | other "
            "| total µs/cycle | % of a core |")
    lines = [f"Measured {meta['date']}, bus {meta['bus']}, {meta['cycles']} cycles a row, "
             f"load average {meta['load']:.1f} at the start.", "", head,
             "| --- | --- | ---: | ---: |" + " ---: |" * (len(PARTS) + 3)]
    for r in rows:
        per = r["us"] if "total" not in r["us"] else {r["node"]: r["us"]}
        for node, us in per.items():
            cells = " | ".join(f"{us[p]:.0f}" for p in PARTS)
            lines.append(
                f"| {'composed' if r['node'] == 'exo_slave' else 'separate'} | {node} "
                f"| {r['rate_hz']:g} Hz | {r['publish_rate_hz']:g} Hz | {cells} "
                f"| {us['other']:.0f} | {us['total']:.0f} "
                f"| {us['total'] * r['rate_hz'] / 1e4:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bus", default="udp_multicast", choices=("udp_multicast", "virtual"))
    p.add_argument("--rates", default="500,1000", help="loop rates, Hz (500,1000)")
    p.add_argument("--cycles", type=int, default=4000, help="measured cycles a row (4000)")
    p.add_argument("--warmup", type=int, default=1500,
                   help="cycles before measuring (1500: the ramp and most of the engagement)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    args = p.parse_args(argv)
    if args.bus == "udp_multicast" and os.environ.get("EXO_IN_NETNS") != "1":
        raise SystemExit("udp_multicast needs a network namespace: scripts/in-netns.sh python "
                         "bench/bench_cycle_cost.py (or --bus virtual)")
    import rclpy

    from exo_ros.publish_rate import DEFAULT_PUBLISH_RATE_HZ

    load_at_start = os.getloadavg()[0]
    Meter.OVERHEAD_NS = _timer_overhead_ns()
    rclpy.init()
    rows: list[dict[str, Any]] = []
    group = 0

    def channel() -> str:
        nonlocal group
        group += 1
        return (f"239.74.93.{os.getpid() % 100 + group}" if args.bus == "udp_multicast"
                else f"cyclecost-{os.getpid()}-{group}")

    try:
        for rate in (float(r) for r in args.rates.split(",")):
            for publish in (rate, DEFAULT_PUBLISH_RATE_HZ):
                rows.append(composed(rate, publish, args.bus, channel(), args.cycles,
                                     args.warmup))
            rows.append(separate(rate, args.bus, channel(), args.cycles, args.warmup))
    finally:
        rclpy.try_shutdown()
    meta = {"date": time.strftime("%Y-%m-%d %H:%M"), "bus": args.bus, "cycles": args.cycles,
            "load": load_at_start, "timer_overhead_ns": Meter.OVERHEAD_NS}
    if args.json:
        print(json.dumps({"meta": meta, "rows": rows}))
    else:
        print(markdown(rows, meta))
    faults = [r for r in rows if r["fault"] != "none"]
    if faults:
        print(f"a driver faulted: {[(r['node'], r['rate_hz'], r['fault']) for r in faults]}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
