"""Control-loop benchmarks: master sample → CAN frame latency through master_leg → exo_controller
→ can_driver, controller/driver period jitter, the executor's CPU and jitter, and the tracking
error of a simulated session (subject2, knee ±20° at 0.5 Hz).

    scripts/in-netns.sh python bench/bench_control.py          # ~2 min (./dev.sh bench)
    scripts/in-netns.sh python bench/bench_control.py --quick  # ~20 s
    scripts/in-netns.sh python bench/bench_control.py --json
    scripts/in-netns.sh python bench/bench_control.py --only xproc --rates 500 \
        --executors events --realtime off,on,off,on        # real-time hygiene against none
    scripts/in-netns.sh python bench/bench_control.py --only bare,xproc,composed --rates 1000 \
        --executors events --realtime off,on --load 2 --watchdogs production --seconds 60
                                                        # the loaded 1 kHz table (~9 min)

Two set-ups, each with the EventsExecutor (driven by spin_once, as run_node does) and the
SingleThreadedExecutor in the same run:

* in one process: the three nodes in one executor (exo_ros.nodes.run.spin), the plant
  (SimulatedPlant) in a 1 kHz thread, python-can ``virtual`` bus;
* across processes: the four nodes as processes (run_node with the chosen executor; the plant
  always on the EventsExecutor), python-can udp_multicast and DDS.

Tracing: exo_controller runs as a subclass that records, for every command it publishes, the
header stamp of the master sample it last received (in-process: in memory; as a process: a JSON
file written on exit). A CAN frame pair (knee, ankle) is matched to the command whose efforts
encode to exactly those bytes. Frames are timestamped when sent (virtual bus: the bus objects'
send is wrapped) or by the kernel on receipt in the bench process (udp_multicast).

The plant starts at the exercise's start pose and is held there until the controller's torque
has ramped in (the knee command reaches 95 % of the pose's gravity torque, + 0.3 s): the
passive foot would otherwise fall out of its range of motion and latch a RANGE fault.

`--realtime` (process runs): the nodes with the `realtime.*` parameters (SCHED_FIFO, mlockall,
frozen GC; `realtime_args`), alternated with runs without in the same invocation; the
controller's own `master_age_at_use_*` diagnostics are reported for every process run.

`--load N`: N busy processes keep the cores loaded for the whole invocation (the same load for
every row), the bench's own probe and frame recorder run under SCHED_FIFO below the nodes, and
the report is one table with the bare loop's rows (`--only bare`: the loop alone, normal and
SCHED_FIFO) as the floor, the slave topics' message rates and gaps (the publishing nodes record
their header stamps: a subscriber in the loaded bench would miss messages), and each real-time 1 kHz
row checked against its goals; issue 21's goals are relative to the floor measured in the same
run (`floor_verdict`: the composed form at 1 kHz against the bare SCHED_FIFO loop, the four
processes at 500 Hz against nominal). `--watchdogs production` keeps every node's default
timeouts.

Needs an isolated network namespace (DDS and udp_multicast): run it through scripts/in-netns.sh.
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy loads; children inherit it

import argparse
import bisect
import contextlib
import json
import math
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import _common  # noqa: F401 - sys.path: exo_ros and test/ of this checkout
import can
import numpy as np
from bench_can import (
    ANKLE_ID,
    KNEE_ID,
    PATIENT_FILE,
    SPECIAL,
    FloorProbe,
    NodeProc,
    Probe,
    UdpRecorder,
    bus_load,
    command_bytes,
    command_frames,
    cpu_seconds,
    diag_values,
    load_config,
    meta,
    period_stats,
    reply_gaps,
    require_netns,
    stamp_ns,
    stats,
    steal_pct,
    steal_ticks,
    wait_for,
)
from rosproc import BusyLoad

from exo_ros.device import config_path
from exo_ros.master.trajectory import load_exercise
from exo_ros.nodes.can_driver import CanDriverNode
from exo_ros.nodes.exo_controller import ExoControllerNode
from exo_ros.nodes.exo_slave import ExoSlaveNode
from exo_ros.nodes.master_leg import DEFAULT_EXERCISE
from exo_ros.nodes.sim_plant import PASSIVE_RANGE, SimPlantNode
from exo_ros.sim.plant import SimulatedPlant

#: ROS_DOMAIN_IDs: in-process runs 91..94, process runs 95..98, a session retry 99 (bench_can: 90).
DOMAIN_INPROC, DOMAIN_XPROC, DOMAIN_RETRY = 91, 95, 99
#: The exercise's start pose (knee 45° flexed, ankle neutral): the plant starts and is held here.
START = (math.radians(45.0), 0.0)
RELEASE_S = 0.3
SINE_RAMP_S = 2.0  # ramp_s of knee_sine_20deg_0p5hz
#: Process runs: the master holds the start pose this long after its start (DDS discovery and
#: the plant's hold must be over, or the first reference the controller sees is a step).
MASTER_DELAY_S = 5.0
#: Driver parameters common to every run: no driver ramp (the controller ramps), so frames
#: carry the command's effort exactly; the watchdogs at their maxima, because on a shared
#: machine stalls of 100-500 ms happen: a stall of the driver's own loop longer than
#: reply_timeout latches REPLY_TIMEOUT (no command sent, so no reply), and a controller stall
#: longer than command_timeout zeroes the torque, after which the passive foot leaves its range
#: of motion within ~0.1 s (RANGE, latched). Stalls over the production 20 / 50 ms are counted
#: instead (``over_20ms``, ``over_50ms``).
DRIVER_PARAMS = {"ramp_time": 0.05, "reply_timeout": 1.0, "command_timeout": 1.0}
#: Likewise the controller: slave data older than state_timeout (node default 50 ms) zeroes the
#: torque and restarts the 1 s ramp, during which the passive foot leaves its range of motion
#: (RANGE, latched). At the bound's maximum here; stalls over 50 ms are counted (over_50ms).
CONTROLLER_PARAMS = {"state_timeout": 0.5, "master_timeout": 0.5}
#: `--watchdogs production`: every watchdog at its node default (driver reply_timeout 20 ms and
#: command_timeout, controller state_timeout 50 ms and master_timeout 0.1 s), as on the device.
WATCHDOGS = ("relaxed", "production")
#: `--load` runs: the bench's own threads (probe, frame recorder) at this nice value, so that
#: the busy processes do not starve the instrument; not SCHED_FIFO, whose CPU would count
#: against the real-time share the nodes need (RT throttling: 95 % of each CPU). Its children
#: start at nice 0 (SCHED_RESET_ON_FORK).
INSTRUMENT_NICE = -20


def driver_params(watchdogs: str) -> dict[str, float]:
    """can_driver's overrides: the shortest driver ramp (0 is refused) always; the relaxed
    timeouts unless production."""
    return {"ramp_time": 0.05} if watchdogs == "production" else dict(DRIVER_PARAMS)


def controller_params(watchdogs: str) -> dict[str, float]:
    """exo_controller's overrides: the relaxed timeouts unless production."""
    return {} if watchdogs == "production" else dict(CONTROLLER_PARAMS)


def topic_stats(stamps_ns: Sequence[int], t0: float, t1: float) -> dict[str, float]:
    """Messages per second stamped in [t0, t1] (the publishers' own record of a topic's header
    stamps) and the largest gap between them, ms."""
    stamps = sorted(t for t in (ns * 1e-9 for ns in stamps_ns) if t0 <= t <= t1)
    gaps = np.diff(stamps) if len(stamps) > 1 else np.zeros(0)
    return {"rate_hz": len(stamps) / (t1 - t0),
            "gap_max_ms": float(gaps.max() * 1e3) if gaps.size else math.nan}


def favour_instrument(nice: int) -> None:
    """Every thread of this process to `nice` (0: leave them), reset on fork."""
    if nice == 0:
        return
    for tid in map(int, os.listdir("/proc/self/task")):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER | os.SCHED_RESET_ON_FORK,
                                  os.sched_param(0))
            os.setpriority(os.PRIO_PROCESS, tid, nice)


#: `--realtime on` (process runs): the `realtime.*` parameters of each node, as
#: launch/hardware.launch.py sets them; the plant (the motors' stand-in) above the driver.
REALTIME_PRIORITY = {"plant": 85, "driver": 80, "slave": 80, "master": 75, "controller": 70}


#: `--realtime` modes: which of the settings a process run gets.
REALTIME_MODES = ("off", "on", "device", "priority", "memory")


def realtime_args(node: str, mode: str) -> list[str]:
    """`-p realtime.*` for one node of a process run: on = all, device = all but for the
    plant (the motors' stand-in, which on the device is no process: it runs at nice -20
    instead, `plant_prefix`, outside the real-time share), priority = SCHED_FIFO only, memory =
    mlockall and the frozen GC only, off = none."""
    args: list[str] = []
    if mode == "device":
        mode = "off" if node == "plant" else "on"
    if mode in ("on", "priority"):
        args += ["-p", f"realtime.priority:={REALTIME_PRIORITY[node]}"]
    if mode in ("on", "memory"):
        args += ["-p", "realtime.lock_memory:=true", "-p", "realtime.gc:=freeze"]
    return args


def plant_prefix(mode: str) -> list[str]:
    """The command the plant runs under: `device` mode, nice -20 (the motors have their own
    processors; on this host the stand-in must neither starve nor take the nodes' RT share)."""
    return ["nice", "-n", "-20"] if mode == "device" else []


# --------------------------------------------------------------------------------------------
# Instrumented nodes
# --------------------------------------------------------------------------------------------


class _TracingPublisher:
    """Wraps the command publisher: (command stamp, master stamp used, efforts) per publish."""

    def __init__(self, real: Any, node: _Traced) -> None:
        self._real = real
        self._node = node

    def publish(self, msg: Any) -> None:
        self._node.bench_trace.append((stamp_ns(msg.header.stamp), self._node.bench_master_ns,
                                       msg.effort[0], msg.effort[1]))
        self._real.publish(msg)


class _StateStamps:
    """A driver node that remembers the header stamp of every /slave/joint_states message with
    the knee it publishes: the topic's rate and gaps at the source, which a subscriber in the
    bench process (itself starved under `--load`) would not see."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.bench_states: list[int] = []

    def _publish_states(self, fresh: Sequence[tuple[str, Any]], stamp: Any) -> None:
        if self.bus.states_pub is not None and any(j == "knee" for j, _ in fresh):
            self.bench_states.append(stamp_ns(stamp))
        super()._publish_states(fresh, stamp)

    def bench_dump(self) -> None:
        """Write the stamps to $EXO_BENCH_STATES (process runs)."""
        parent = getattr(super(), "bench_dump", None)  # the controller trace, when traced
        if parent is not None:
            parent()
        path = os.environ.get("EXO_BENCH_STATES")
        if path:
            Path(path).write_text(json.dumps(self.bench_states))


class TracedDriver(_StateStamps, CanDriverNode):
    """can_driver, its state stamps recorded."""


class _Traced:
    """A controller node that remembers which master sample each command was computed from
    (exo_controller, or exo_slave whose /slave/joint_commands records its cycle's command)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.bench_master_ns = 0
        self.bench_trace: list[tuple[int, int, float, float]] = []
        self.control.cmd_pub = _TracingPublisher(self.control.cmd_pub, self)

    def _on_master(self, msg: Any) -> None:
        self.bench_master_ns = stamp_ns(msg.header.stamp)
        super()._on_master(msg)

    def bench_dump(self) -> None:
        """Write the trace to $EXO_BENCH_TRACE (process runs)."""
        path = os.environ.get("EXO_BENCH_TRACE")
        if path:
            Path(path).write_text(json.dumps({"trace": self.bench_trace,
                                              "faults": self.fault_names()}))


class TracedController(_Traced, ExoControllerNode):
    """exo_controller, traced."""


class TracedSlave(_StateStamps, _Traced, ExoSlaveNode):
    """exo_slave (controller and driver in one loop), traced, its state stamps recorded.

    Its /slave/joint_commands is decimated (`publish_rate_hz`): the trace is every cycle's
    command, taken from the cycle itself, as the bus gets it.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.control.cmd_pub = self.control.cmd_pub._real  # the cycle traces, not the topic

    def on_configure(self, state: Any) -> Any:
        result = super().on_configure(state)
        cycle = self.slave_cycle
        if cycle is not None:
            step = cycle.step

            def traced(now: float, estop: bool, stamp: float | None = None) -> Any:
                out = step(now, estop, stamp=stamp)
                self.bench_trace.append((round((now if stamp is None else stamp) * 1e9),
                                         self.bench_master_ns, *out.tick.torque))
                return out

            cycle.step = traced  # type: ignore[method-assign]
        return result


class _Hold:
    """Holds the plant at its start pose until the controller's torque has ramped in.

    Released RELEASE_S after both motors are in motor mode and the knee's commanded torque
    reaches 95 % of the gravity torque at the pose (what the controller holds it with): the
    controller's ramp-in starts only once its DDS discovery is done, seconds on a loaded machine.
    """

    def __init__(self, plant: SimulatedPlant) -> None:
        knee = plant.motors["knee"]
        gravity = plant.leg.gravity_torque(*plant.state.position)[0]
        self._threshold = 0.95 * abs(gravity) / (knee.joint_gear * knee.torque_scale)
        self._plant = plant
        self._at: float | None = None

    def release(self, now: float) -> bool:
        emus = self._plant.emulators
        if self._at is None:
            if all(e.motor_mode for e in emus.values()) and (
                    abs(emus["knee"].target.t_ff) >= self._threshold):
                self._at = now + RELEASE_S
            return False
        return now >= self._at


class HeldPlant(SimPlantNode):
    """sim_plant that answers on the bus but holds the leg until the torque has ramped in."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._bench_hold = _Hold(self.plant)
        self.bench_released = False

    def _tick(self) -> None:
        if self.bench_released:
            super()._tick()
            return
        now = time.monotonic()
        self.plant.process_frames(now)
        if self._bench_hold.release(now):
            self.bench_released = True
            self.plant.scheduler.start(now)
            self.get_logger().info("bench: plant released")


class PlantThread:
    """The in-process plant: SimulatedPlant on a virtual bus, stepped by a 1 kHz thread, with
    the sim_plant node's anatomical stops."""

    def __init__(self, channel: str) -> None:
        patient, device = load_config()
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.plant = SimulatedPlant(patient.joint_space_leg(), device.motors, self.bus,
                                    initial_position=START, passive_limits=PASSIVE_RANGE)
        self.released_at: float | None = None
        self.log: list[tuple[float, float, float]] = []  # time.time(), knee, ankle (~100 Hz)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="plant")
        self._thread.start()

    def _run(self) -> None:
        plant = self.plant
        dt = plant.dt
        nxt = time.monotonic()
        hold = _Hold(plant)
        k = 0
        while not self._stop.is_set():
            now = time.monotonic()
            plant.process_frames(now)
            if self.released_at is None:
                if hold.release(now):
                    plant.scheduler.start(now)
                    self.released_at = time.time()
            else:
                if plant.advance(now) or plant.pending_replies:
                    plant.process_frames(time.monotonic())
                k += 1
                if k % 10 == 0:
                    q = plant.state.position
                    self.log.append((time.time(), q[0], q[1]))
            nxt += dt
            delay = nxt - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
            elif delay < -0.05:
                nxt = time.monotonic()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


# --------------------------------------------------------------------------------------------
# Analysis
# --------------------------------------------------------------------------------------------


def frame_cycles(frames: Sequence[tuple[float, int, bytes]]) -> list[tuple[float, bytes, bytes]]:
    """(knee frame time, knee data, ankle data) per driver cycle (knee then ankle frame)."""
    out = []
    knee: tuple[float, bytes] | None = None
    for t, i, d in sorted(f for f in frames if f[1] in (KNEE_ID, ANKLE_ID)):
        if len(d) != 8 or d in SPECIAL:
            continue
        if i == KNEE_ID:
            knee = (t, d)
        elif knee is not None and t - knee[0] < 0.005:
            out.append((knee[0], knee[1], d))
            knee = None
    return out


def chain_latency(trace: Sequence[Sequence[float]], frames: Sequence[tuple[float, int, bytes]],
                  data: Callable[[str, float], bytes], t0: float, t1: float) -> dict[str, Any]:
    """Match frame pairs to traced commands; latencies of the commands seen in [t0, t1]."""
    cmd_t: list[float] = []
    master_t: list[float] = []
    keys: list[tuple[bytes, bytes]] = []
    for c, m, ek, ea in trace:
        tc = c * 1e-9
        if t0 - 0.5 <= tc <= t1:
            cmd_t.append(tc)
            master_t.append(m * 1e-9 if m else math.nan)
            keys.append((data("knee", ek), data("ankle", ea)))
    by_key: dict[tuple[bytes, bytes], list[int]] = {}
    for j, key in enumerate(keys):
        by_key.setdefault(key, []).append(j)
    by_key_t = {k: [cmd_t[j] for j in v] for k, v in by_key.items()}
    last = -1
    prev = None
    m2f, c2f = [], []
    unmatched = ambiguous = 0
    for ts, dk, da in frame_cycles(frames):
        if ts > t1:
            break
        key = (dk, da)
        if key == prev:
            continue  # the same command again (or one that encodes identically)
        prev = key
        idx, times = by_key.get(key, []), by_key_t.get(key, [])
        lo = bisect.bisect_right(idx, last)
        hi = bisect.bisect_left(times, ts)
        cands = [j for j in idx[lo:hi] if ts - cmd_t[j] < DRIVER_PARAMS["command_timeout"]]
        if not cands:
            unmatched += 1
            continue
        last = cands[0]
        if len(cands) > 1:
            ambiguous += 1
            continue
        j = cands[0]
        if t0 <= ts <= t1:
            c2f.append(ts - cmd_t[j])
            if master_t[j] == master_t[j]:
                m2f.append(ts - master_t[j])
    in_window = [j for j, t in enumerate(cmd_t) if t0 <= t <= t1]
    m2c = [cmd_t[j] - master_t[j] for j in in_window if master_t[j] == master_t[j]]
    return {"master_to_frame_ms": stats(m2f), "command_to_frame_ms": stats(c2f),
            "master_to_command_ms": stats(m2c), "commands": len(in_window),
            "matched": len(c2f), "ambiguous": ambiguous, "unmatched_changes": unmatched}


def knee_rms_deg(samples: Sequence[tuple[float, float]], start_ns: int, delay: float,
                 t0: float, t1: float) -> float:
    """RMS of (master reference − true plant knee) over [t0, t1], degrees."""
    exercise = load_exercise(config_path("exercises.yaml"), DEFAULT_EXERCISE)
    err = [exercise.sample(t - start_ns * 1e-9 - delay).position[0] - q
           for t, q in samples if t0 <= t <= t1]
    return math.degrees(math.sqrt(sum(e * e for e in err) / len(err))) if err else math.nan


def record_sends(bus: can.BusABC, frames: list, on: threading.Event) -> None:
    """Log (time.time(), id, data) of every frame ``bus`` sends while ``on`` is set.

    The virtual bus stamps a frame with time.time() when it is sent, so this is the same time
    without a listening bus (whose queue of deep-copied messages would grow by 4000 a second
    and lengthen every garbage collection of the process under test).
    """
    send = bus.send

    def recording_send(msg: can.Message, timeout: float | None = None) -> None:
        if on.is_set():
            frames.append((time.time(), msg.arbitration_id, bytes(msg.data)))
        send(msg, timeout)

    bus.send = recording_send  # type: ignore[method-assign]


def _window(result: dict[str, Any], trace: Sequence[Sequence[float]], frames: list,
            rate: float, t0: float, t1: float) -> None:
    """Fill the period and latency entries of one run's result."""
    patient, device = load_config()
    stamps = [c * 1e-9 for c, *_ in trace if t0 <= c * 1e-9 <= t1]
    knee = [t for t, _ in command_frames(frames, KNEE_ID) if t0 <= t <= t1]
    result["controller_period_ms"] = period_stats(stamps, rate)
    result["driver_period_ms"] = period_stats(knee, rate)
    result.update(chain_latency(trace, frames, command_bytes(device, patient), t0, t1))
    result["reply_gap_max_ms"] = reply_gaps([f for f in frames if t0 <= f[0] <= t1])


# --------------------------------------------------------------------------------------------
# In one process
# --------------------------------------------------------------------------------------------


def inproc_run(rate: float, executor: str, seconds: float, domain: int, session: bool,
               start_delay: float = 2.5) -> dict[str, Any]:
    """master_leg + exo_controller + can_driver in one executor, the plant in a thread."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from exo_ros.nodes.master_leg import MasterLegNode
    from exo_ros.nodes.run import spin

    channel = f"bench-control-{os.getpid()}-{domain}"
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    plant = PlantThread(channel)
    common = [Parameter("patient_file", value=str(PATIENT_FILE)),
              Parameter("rate_hz", value=float(rate))]
    bus = [Parameter("bus.interface", value="virtual"), Parameter("bus.channel", value=channel)]
    nodes: list[Any] = []
    w: dict[str, Any] = {}
    try:
        master = MasterLegNode(context=context, parameter_overrides=[
            *common, Parameter("start_delay", value=start_delay)])
        nodes.append(master)
        ctrl = TracedController(context=context, parameter_overrides=[
            *common, *(Parameter(k, value=v) for k, v in CONTROLLER_PARAMS.items())])
        nodes.append(ctrl)
        driver = CanDriverNode(context=context, parameter_overrides=[
            *common, *bus, *(Parameter(k, value=v) for k, v in DRIVER_PARAMS.items()),
            Parameter("estop.startup_wait_s", value=0.0)])
        nodes.append(driver)
        driver.complete_startup()
        moving = master._start_ns * 1e-9 + start_delay
        deadline = time.time() + 60.0

        def until() -> bool:
            now = time.time()
            if "t0" not in w:
                if plant.released_at is None:
                    if now > deadline:
                        raise RuntimeError("the plant was never released: driver not enabled")
                    return False
                begin = (moving + SINE_RAMP_S + 0.5 if session
                         else max(plant.released_at + 1.0, moving + 0.5))
                if now >= begin:
                    frames_on.set()
                    w["floor"] = FloorProbe(rate, seconds)
                    w["cpu0"], w["t0"] = cpu_seconds(), time.time()
                return False
            if now >= w["t0"] + seconds:
                w["cpu1"], w["t1"] = cpu_seconds(), time.time()
                return True
            return False

        frames: list[tuple[float, int, bytes]] = []
        frames_on = threading.Event()
        for b in (driver.driver.bus, plant.bus):
            record_sends(b, frames, frames_on)
        spin(*nodes, events_executor=executor == "events", until=until)
        frames_on.clear()
        t0, t1 = w["t0"], w["t1"]
        result: dict[str, Any] = {
            "setup": "one process" + (", session" if session else ""), "rate_hz": rate,
            "executor": executor,
            "seconds": t1 - t0, "cpu_pct": {"process": 100.0 * (w["cpu1"] - w["cpu0"]) /
                                            (t1 - t0)}}
        result["floor_period_ms"] = w["floor"].result()
        _window(result, ctrl.bench_trace, frames, rate, t0, t1)
        samples = [(t, q) for t, q, _ in plant.log]
        rms_from = max(t0, moving + SINE_RAMP_S)
        result["knee_rms_deg"] = knee_rms_deg(samples, master._start_ns, start_delay, rms_from,
                                              t1) if t1 - rms_from >= 2.0 else math.nan
        result["rms_seconds"] = max(0.0, t1 - rms_from)
        result["faults"] = {"controller": ctrl.fault_names(),
                            "driver": driver.driver.fault.name if driver.driver and
                            driver.driver.fault else "none"}
        return result
    finally:
        for node in reversed(nodes):
            with contextlib.suppress(Exception):
                (getattr(node, "safe_stop", None) or getattr(node, "close", lambda: None))()
            node.destroy_node()
        plant.close()
        context.try_shutdown()


# --------------------------------------------------------------------------------------------
# Across processes
# --------------------------------------------------------------------------------------------


def xproc_run(rate: float, executor: str, seconds: float, domain: int,
              realtime: str = "off", composed: bool = False, watchdogs: str = "relaxed",
              instrument_nice: int = 0, publish_rate: float | None = None) -> dict[str, Any]:
    """Four processes started together: sim_plant (held), can_driver, exo_controller, master_leg
    (`composed`: three, exo_slave for the driver and the controller); `realtime`: a mode of
    `realtime_args`; `watchdogs`: of `WATCHDOGS`; `instrument_nice`: `favour_instrument`;
    `publish_rate`: exo_slave's `publish_rate_hz` (None: its default)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    log_dir = Path(tempfile.mkdtemp(prefix=f"bench_control_{domain}_"))
    group = f"239.74.{domain}.{os.getpid() % 200 + 10}"
    common = ["-p", f"patient_file:={PATIENT_FILE}"]
    bus = ["-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={group}"]
    rate_arg = ["-p", f"rate_hz:={rate:.1f}"]
    trace_path = log_dir / "controller_trace.json"
    states_path = log_dir / "driver_states.json"
    probe = Probe(domain)
    probe.subscribe("/diagnostics", DiagnosticArray)
    probe.subscribe("/sim/joint_states", JointState)
    recorder = UdpRecorder(group)
    favour_instrument(instrument_nice)
    procs: dict[str, NodeProc] = {}
    try:
        procs["plant"] = NodeProc("bench_control:HeldPlant", "events", [
            *common, *bus, "-p", f"plant.initial_knee:={START[0]!r}",
            "-p", "plant.initial_ankle:=0.0", *realtime_args("plant", realtime)],
            domain, log_dir, "sim_plant", prefix=plant_prefix(realtime))
        controller_args = [a for k, v in controller_params(watchdogs).items()
                           for a in ("-p", f"{k}:={v!r}")]
        driver = driver_params(watchdogs)
        if composed:  # exo_slave: the driver's ramp is driver.ramp_time, no command timeout
            driver_args = ["-p", f"driver.ramp_time:={driver['ramp_time']!r}", *(
                ["-p", f"reply_timeout:={driver['reply_timeout']!r}"]
                if "reply_timeout" in driver else [])]
            publish = ([] if publish_rate is None
                       else ["-p", f"publish_rate_hz:={float(publish_rate)!r}"])
            procs["slave"] = NodeProc("bench_control:TracedSlave", executor, [
                *common, *bus, *rate_arg, "-p", "autostart_retry_s:=0.2", *driver_args, *publish,
                *controller_args, *realtime_args("slave", realtime)],
                domain, log_dir, "exo_slave", env={"EXO_BENCH_TRACE": str(trace_path),
                                                   "EXO_BENCH_STATES": str(states_path)})
        else:
            procs["driver"] = NodeProc("bench_control:TracedDriver", executor, [
                *common, *bus, *rate_arg, "-p", "autostart_retry_s:=0.2",
                *(a for k, v in driver.items() for a in ("-p", f"{k}:={v!r}")),
                *realtime_args("driver", realtime)],
                domain, log_dir, "can_driver", env={"EXO_BENCH_STATES": str(states_path)})
            procs["controller"] = NodeProc("bench_control:TracedController", executor, [
                *common, *rate_arg, *controller_args, *realtime_args("controller", realtime)],
                domain, log_dir, "exo_controller", env={"EXO_BENCH_TRACE": str(trace_path)})
        # All four at once: DDS discovery (seconds on a loaded machine) overlaps the plant's
        # hold; the master starts moving only after MASTER_DELAY_S, well after the release.
        procs["master"] = NodeProc("exo_ros.nodes.master_leg:MasterLegNode", executor, [
            *common, *rate_arg, "-p", f"start_delay:={MASTER_DELAY_S}",
            *realtime_args("master", realtime)],
            domain, log_dir, "master_leg")
        started = time.time()
        live = list(procs.values())
        wait_for(lambda: command_frames(recorder.between(started, math.inf), KNEE_ID), 90,
                 "command frames from the driver", live)
        diag = wait_for(lambda: diag_values(probe, "master_leg"), 60, "master_leg diagnostics",
                        live)
        start_ns = int(diag[0][1]["trajectory_start_ns"])
        delay = MASTER_DELAY_S
        moving = start_ns * 1e-9 + delay
        time.sleep(max(0.0, moving + 0.5 - time.time()))
        cpu0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
        floor = FloorProbe(rate, seconds)
        steal0, t0 = steal_ticks(), time.time()
        time.sleep(seconds)
        steal1 = steal_ticks()
        cpu1 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
        t1 = time.time()
        floor_stats = floor.result()
        time.sleep(0.3)
        dead = [k for k, p in procs.items() if not p.running()]
        if dead:
            raise RuntimeError(f"process(es) died: {dead}\n" + "\n".join(
                procs[k].log()[-1500:] for k in dead))
    finally:
        for proc in procs.values():
            proc.interrupt()
        codes = {k: proc.stop() for k, proc in procs.items()}
        recorder.close()
        probe.close()
    dump = json.loads(trace_path.read_text()) if trace_path.exists() else {"trace": [],
                                                                          "faults": "no trace"}
    frames = recorder.between(t0 - 0.5, t1 + 0.3)
    wall = t1 - t0
    result: dict[str, Any] = {
        "setup": "exo_slave (composed)" if composed else "processes", "rate_hz": rate,
        "executor": executor, "seconds": wall,
        "realtime": realtime, "watchdogs": watchdogs, "publish_rate_hz": publish_rate,
        "cpu_pct": {k: 100.0 * (cpu1[k] - cpu0[k]) / wall for k in cpu0},
        "floor_period_ms": floor_stats, "steal_pct": steal_pct(steal0, steal1)}
    _window(result, dump["trace"], frames, rate, t0, t1)
    samples = [(stamp_ns(m.header.stamp) * 1e-9, m.position[0])
               for m in probe.received("/sim/joint_states")]
    rms_from = max(t0, moving + SINE_RAMP_S)
    result["knee_rms_deg"] = (knee_rms_deg(samples, start_ns, delay, rms_from, t1)
                              if t1 - rms_from >= 2.0 else math.nan)
    result["rms_seconds"] = max(0.0, t1 - rms_from)
    result["bus_load_recorded"] = bus_load(frames, t0, t1, load_config()[1].bus.bitrate)
    bus_diag = diag_values(probe, "can_driver: bus", t0, t1)
    result["bus_load"] = (float(np.mean([float(v["bus_load"]) for _, v in bus_diag]))
                          if bus_diag else math.nan)
    result["faults"] = {"controller": dump["faults"],
                        "driver": ", ".join(sorted({v.get("fault", "?") for _, v in bus_diag}))
                        or "n/a"}
    result["exit_codes"] = codes
    states = json.loads(states_path.read_text()) if states_path.exists() else []
    result["topics"] = {"/slave/joint_states": topic_stats(states, t0, t1),
                        "/slave/joint_commands": topic_stats([c for c, *_ in dump["trace"]],
                                                             t0, t1)}
    result["master_age_at_use_ms"] = master_age_at_use(probe, t0, t1)
    result["realtime_applied"] = {k: [line.split("]: ", 1)[-1] for line in p.log().splitlines()
                                      if "realtime" in line and ("WARN" in line
                                                                 or "realtime: " in line)]
                                  for k, p in procs.items()} if realtime != "off" else {}
    released = [line for line in procs["plant"].log().splitlines() if "plant released" in line]
    if released:  # "[INFO] [<epoch s>] [sim_plant]: bench: plant released"
        result["plant_released_before_motion"] = float(released[0].split("]")[1][2:]) < moving
    if result["faults"]["controller"] == "none":
        shutil.rmtree(log_dir, ignore_errors=True)
    else:
        result["log_dir"] = str(log_dir)  # the node logs of a run that faulted
    return result


def bare_run(rate: float, seconds: float, realtime: str) -> dict[str, Any]:
    """The floor: the bare loop of `FloorProbe` alone for the window, as a normal process
    (realtime off) or under SCHED_FIFO (the driver's priority)."""
    priority = REALTIME_PRIORITY["driver"] if realtime != "off" else 0
    steal0, t0 = steal_ticks(), time.time()
    period = FloorProbe(rate, seconds, priority=priority).result()
    return {"setup": "bare loop", "rate_hz": rate, "executor": "-", "seconds": time.time() - t0,
            "realtime": "off" if priority == 0 else "on", "controller_period_ms": period,
            "faults": {"controller": "none"}, "steal_pct": steal_pct(steal0, steal_ticks())}


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


#: The composed real-time form's goals at 1 kHz under the load (issue: the real-time loop), and
#: the four processes' (real-time on every node): (name, what is measured, bound, ≤ or ≥).
COMPOSED_GOALS = (("ticks/s", ("controller_period_ms", "rate_hz"), 999.0, ">="),
                  ("period p99 (ms)", ("controller_period_ms", "p99"), 1.1, "<="),
                  ("periods > 5 ms", ("controller_period_ms", "over_5ms"), 0, "<="),
                  ("master→frame p99 (ms)", ("master_to_frame_ms", "p99"), 1.5, "<="))
XPROC_GOALS = tuple((f"{topic} {name}", ("topics", topic, key), bound, op)
                    for topic in ("/slave/joint_states", "/slave/joint_commands")
                    for name, key, bound, op in (("messages/s", "rate_hz", 990.0, ">="),
                                                 ("largest gap (ms)", "gap_max_ms", 5.0, "<=")))


def goal_verdict(r: dict[str, Any]) -> str:
    """Whether a real-time 1 kHz row under load met its goals, and which it missed."""
    if r.get("realtime", "off") == "off" or r["rate_hz"] != 1000.0 or r["setup"] == "bare loop":
        return ""
    faulted = r["faults"]["controller"] != "none" or r["faults"].get("driver", "none") not in (
        "none", "n/a")
    goals = COMPOSED_GOALS if r["setup"].startswith("exo_slave") else XPROC_GOALS
    missed = ["fault latched"] if faulted else []
    for name, path, bound, op in goals:
        value: Any = r
        for key in path:
            value = value[key]
        if not (value >= bound if op == ">=" else value <= bound):  # NaN: missed
            missed.append(name)
    text = ", ".join(f"{name} {op} {bound:g}" for name, _, bound, op in goals)
    return f"{_label(r)}: goals ({text}, no fault) " + (
        "met" if not missed else "missed: " + ", ".join(missed))


#: Issue 21's goals under the load, against the floor measured in the same run (the bare
#: SCHED_FIFO loop at the same rate: a VM loses ticks to its host that no priority wins back):
#: the composed form at 1 kHz reaches this share of the floor's ticks, its period p99 within
#: this many ms of the floor's, no period longer than the floor's longest + this many ms.
FLOOR_TICKS_SHARE, FLOOR_P99_MS, FLOOR_MAX_MS = 0.995, 0.5, 2.0
#: ... and the four processes at 500 Hz: this share of the nominal rate, no period over this.
XPROC_500_SHARE, XPROC_500_MAX_MS = 0.99, 10.0


def floor_verdict(r: dict[str, Any], runs: Sequence[dict[str, Any]]) -> str:
    """A real-time row under load against issue 21's goals: the composed form at 1 kHz against
    the bare SCHED_FIFO loop of the same run, the four processes at 500 Hz against nominal.
    Empty for the rows the goals do not cover.
    """
    if r.get("realtime", "off") == "off" or r["setup"] == "bare loop":
        return ""
    period = r["controller_period_ms"]
    faulted = r["faults"]["controller"] != "none" or r["faults"].get("driver", "none") not in (
        "none", "n/a")
    checks: list[tuple[str, float, float, str]] = []  # (name, value, bound, op)
    if r["setup"].startswith("exo_slave") and r["rate_hz"] == 1000.0:
        floor = next((f for f in runs if f["setup"] == "bare loop" and f["realtime"] == "on"
                      and f["rate_hz"] == r["rate_hz"]), None)
        if floor is None:
            return f"{_label(r)}: no SCHED_FIFO bare loop at {r['rate_hz']:g} Hz in this run " \
                   "(--only bare,...) to hold it against"
        fp = floor["controller_period_ms"]
        checks = [("ticks/s", period["rate_hz"], FLOOR_TICKS_SHARE * fp["rate_hz"], ">="),
                  ("period p99 (ms)", period["p99"], fp["p99"] + FLOOR_P99_MS, "<="),
                  ("longest period (ms)", period["max"], fp["max"] + FLOOR_MAX_MS, "<=")]
        what = (f"≥ {100 * FLOOR_TICKS_SHARE:g} % of the floor's ticks, p99 within "
                f"{FLOOR_P99_MS:g} ms and the longest period within {FLOOR_MAX_MS:g} ms of the "
                "floor's")
    elif r["setup"] == "processes" and r["rate_hz"] == 500.0:
        checks = [("ticks/s", period["rate_hz"], XPROC_500_SHARE * r["rate_hz"], ">="),
                  ("longest period (ms)", period["max"], XPROC_500_MAX_MS, "<=")]
        what = (f"≥ {100 * XPROC_500_SHARE:g} % of nominal, no period over "
                f"{XPROC_500_MAX_MS:g} ms")
    else:
        return ""
    missed = ["fault latched"] if faulted else []
    missed += [f"{name} {value:.3g} (bound {bound:.4g})" for name, value, bound, op in checks
               if not (value >= bound if op == ">=" else value <= bound)]  # NaN: missed
    return f"{_label(r)} at {r['rate_hz']:g} Hz: issue 21 ({what}, no fault) " + (
        "met" if not missed else "missed: " + ", ".join(missed))


def loaded_markdown(result: dict[str, Any]) -> str:
    """The table of a `--load` invocation: every row under the same load, the bare loop first."""
    m = result["meta"]
    lines = [f"Measured {m['date']} on {m['machine']} ({m['cpus']} CPUs), Python {m['python']}, "
             f"rclpy {m['rclpy']}, python-can {m['python-can']}; load: {result['load']} busy "
             f"processes for the whole invocation, load average at start "
             f"{m['loadavg_at_start'][0]:.2f}; watchdogs {result['watchdogs']}.", "",
             "| set-up | real-time | rate | ticks/s | period p50 / p99 / max (ms) | periods > 2 / "
             "5 / 20 ms | master→frame p50 / p99 / max (ms) | /slave/joint_states, "
             "/slave/joint_commands msgs/s (largest gap, ms) | CPU % | steal % | faults |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | --- |"]
    for r in result["runs"]:
        cp = r["controller_period_ms"]
        mf = r.get("master_to_frame_ms", {"p50": math.nan, "p99": math.nan, "max": math.nan})
        topics = " · ".join(f"{t['rate_hz']:.0f} ({_f(t['gap_max_ms'], '.1f')})"
                            for t in r.get("topics", {}).values()) or "-"
        cpu = " + ".join(f"{k} {v:.0f}" for k, v in r.get("cpu_pct", {}).items()) or "-"
        faults = ", ".join(f"{k} {v}" for k, v in r["faults"].items()) if "topics" in r else "-"
        lines.append(
            f"| {r['setup']} | {r.get('realtime', 'off')} | {r['rate_hz']:g} Hz | "
            f"{_f(cp['rate_hz'], '.1f')} | {_f(cp['p50'], '.3f')} / {_f(cp['p99'], '.3f')} / "
            f"{_f(cp['max'], '.2f')} | {cp['over_2ms']} / {cp['over_5ms']} / {cp['over_20ms']} | "
            f"{_f(mf['p50'])} / {_f(mf['p99'])} / {_f(mf['max'])} | {topics} | {cpu} | "
            f"{_f(r.get('steal_pct', math.nan), '.1f')} | {faults} |")
    verdicts = [v for v in map(goal_verdict, result["runs"]) if v]
    verdicts += [v for v in (floor_verdict(r, result["runs"]) for r in result["runs"]) if v]
    if verdicts:
        lines += ["", *(f"- {v}" for v in verdicts)]
    return "\n".join(lines)


def master_age_at_use(probe: Probe, t0: float, t1: float) -> dict[str, float]:
    """The controller's own figure (its diagnostics, one per 0.5 s, each over the last second):
    median of the reported p50 and p99, largest max."""
    reports = [v for _, v in diag_values(probe, "exo_controller: control", t0 + 1.0, t1 + 0.5)
               if v.get("master_age_at_use_p50_ms", "n/a") != "n/a"]
    if not reports:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "reports": 0}
    return {"p50": float(np.median([float(v["master_age_at_use_p50_ms"]) for v in reports])),
            "p99": float(np.median([float(v["master_age_at_use_p99_ms"]) for v in reports])),
            "max": max(float(v["master_age_at_use_max_ms"]) for v in reports),
            "reports": len(reports)}


def _f(x: float, fmt: str = ".2f") -> str:
    return "n/a" if x != x else format(x, fmt)


def _label(r: dict[str, Any]) -> str:
    faulted = r["faults"]["controller"] != "none"
    mode = r.get("realtime", "off")
    return r["setup"] + (f", topics at {r['publish_rate_hz']:g} Hz"
                         if r.get("publish_rate_hz") else "") + (
        f", realtime {mode}" if mode != "off" else "") + (
        f" (fault {r['faults']['controller']})" if faulted else "") + (
        ", retried" if r.get("retried") else "")


def markdown(result: dict[str, Any]) -> str:
    """The report as the Markdown tables bench/README.md quotes."""
    m = result["meta"]
    lines = [f"Measured {m['date']} on {m['machine']} ({m['cpus']} CPUs), Python {m['python']}, "
             f"rclpy {m['rclpy']}, python-can {m['python-can']}, load average at start "
             f"{m['loadavg_at_start'][0]:.2f}.", "",
             "| set-up | rate | executor | master→frame p50 / p99 (ms) | command→frame p50 / "
             "p99 (ms) | matched (ambiguous) / commands | controller period p50 / p99 / max "
             "(ms) | late % | driver period p99 / max (ms) | bare loop p99 / max (ms, peer) "
             "| CPU % |",
             "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in result["runs"]:
        mf, cf, cp, dp = (r["master_to_frame_ms"], r["command_to_frame_ms"],
                          r["controller_period_ms"], r["driver_period_ms"])
        cpu = " + ".join(f"{k} {v:.0f}" for k, v in r["cpu_pct"].items())
        if len(r["cpu_pct"]) > 1:
            cpu += f" = {sum(r['cpu_pct'].values()):.0f}"
        lines.append(
            f"| {_label(r)} | {r['rate_hz']:g} Hz | {r['executor']} | {_f(mf['p50'])} / "
            f"{_f(mf['p99'])} | {_f(cf['p50'])} / {_f(cf['p99'])} | "
            f"{r['matched']} ({r['ambiguous']}) / {r['commands']} | {_f(cp['p50'], '.3f')} / "
            f"{_f(cp['p99'])} / "
            f"{_f(cp['max'], '.1f')} | {_f(cp['late_pct'], '.1f')} | {_f(dp['p99'])} / "
            f"{_f(dp['max'], '.1f')} | {_f(r['floor_period_ms']['p99'])} / "
            f"{_f(r['floor_period_ms']['max'], '.1f')} | {cpu} |")
    lines += ["", "A run that latched a fault is marked: its latencies are of the part before "
              "the fault, its RMS is not given."]
    lines += ["", "| set-up | rate | executor | window (s) | knee RMS error (°, over s) | "
              "master→command p50 (ms) | controller / driver / bare loop rate (Hz) | "
              "periods > 50 ms "
              "controller / driver / bare loop | largest reply gap (ms) | faults |",
              "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in result["runs"]:
        gaps = "/".join(_f(v, ".0f") for v in r["reply_gap_max_ms"].values())
        faults = ", ".join(f"{k} {v}" for k, v in r["faults"].items())
        rms = ("fault" if r["faults"]["controller"] != "none" else _f(r["knee_rms_deg"]))
        lines.append(
            f"| {_label(r)} | {r['rate_hz']:g} Hz | {r['executor']} | {r['seconds']:.1f} | "
            f"{rms} ({r['rms_seconds']:.0f}) | "
            f"{_f(r['master_to_command_ms']['p50'])} | "
            f"{_f(r['controller_period_ms']['rate_hz'], '.0f')} / "
            f"{_f(r['driver_period_ms']['rate_hz'], '.0f')} / "
            f"{_f(r['floor_period_ms']['rate_hz'], '.0f')} | "
            f"{r['controller_period_ms']['over_50ms']} / {r['driver_period_ms']['over_50ms']} / "
            f"{r['floor_period_ms']['over_50ms']} | "
            f"{gaps} | {faults} |")
    aged = [r for r in result["runs"] if "master_age_at_use_ms" in r]
    if aged:
        lines += ["", "| set-up | rate | executor | master age at use p50 / p99 / max (ms, the "
                  "controller's diagnostics) |", "| --- | ---: | --- | ---: |"]
        for r in aged:
            a = r["master_age_at_use_ms"]
            lines.append(f"| {_label(r)} | {r['rate_hz']:g} Hz | {r['executor']} | "
                         f"{_f(a['p50'])} / {_f(a['p99'])} / {_f(a['max'], '.1f')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """CLI: run the selected set-ups, print Markdown or JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--quick", action="store_true", help="~20 s smoke run")
    p.add_argument("--only", default="inproc,xproc,composed",
                   help="inproc, xproc (four processes), composed (exo_slave + plant + master, "
                   "alternated with xproc when both are given), bare (the bare loop alone, per "
                   "--realtime entry: normal or SCHED_FIFO); default the first three")
    p.add_argument("--rates", default="500,1000", help="loop rates, Hz (default 500,1000)")
    p.add_argument("--executors", default="events,single",
                   help="events (EventsExecutor via spin_once), single (SingleThreadedExecutor)")
    p.add_argument("--seconds", type=float, default=None,
                   help="measuring window per run (default 5, quick 3)")
    p.add_argument("--realtime", default="off",
                   help="process runs: off, on (all realtime.* parameters), device (on but "
                   "for the plant), priority "
                   "(SCHED_FIFO only), memory (mlockall + frozen GC only), or a sequence such "
                   "as off,on,off,on (each combination once per entry, in that order)")
    p.add_argument("--publish-rate", type=float, default=None, metavar="HZ",
                   help="exo_slave's publish_rate_hz (default: the node's)")
    p.add_argument("--load", type=int, default=0, metavar="N",
                   help="N busy processes (SCHED_OTHER) for the whole invocation, the bench's "
                   "own threads real-time; adds the bare-loop rows and prints the loaded table")
    p.add_argument("--watchdogs", default="relaxed", choices=WATCHDOGS,
                   help="process runs: relaxed (the 0.5-1 s maxima, default) or production "
                   "(every node default)")
    p.add_argument("--session-seconds", type=float, default=None,
                   help="window of the tracking session, in-process 500 Hz events (default 20)")
    args = p.parse_args(argv)
    require_netns("bench/bench_control.py")
    parts = {s.strip() for s in args.only.split(",") if s.strip()}
    if parts - {"inproc", "xproc", "composed", "bare"}:
        p.error("--only takes inproc, xproc, composed and/or bare")
    rates = [float(r) for r in args.rates.split(",")]
    executors = [e.strip() for e in args.executors.split(",")]
    if set(executors) - {"events", "single"}:
        p.error("--executors takes events and/or single")
    seconds = args.seconds or (3.0 if args.quick else 5.0)
    session_s = args.session_seconds or (seconds if args.quick else 20.0)
    result: dict[str, Any] = {"meta": meta(), "runs": [], "load": args.load,
                              "watchdogs": args.watchdogs}
    load = BusyLoad(args.load) if args.load > 0 else None
    try:
        _runs(args, parts, rates, executors, seconds, session_s, result, p)
    finally:
        if load is not None:
            load.stop()
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    elif args.load > 0:
        print(loaded_markdown(result))
    else:
        print(markdown(result))
    return 0


def _runs(args: argparse.Namespace, parts: set[str], rates: list[float], executors: list[str],
          seconds: float, session_s: float, result: dict[str, Any],
          p: argparse.ArgumentParser) -> None:
    """The selected runs, appended to result["runs"] in order."""
    names = [m.strip() for m in args.realtime.split(",") if m.strip()]
    if set(names) - set(REALTIME_MODES):
        p.error(f"--realtime takes {', '.join(REALTIME_MODES)}")
    if "bare" in parts:  # normal and/or SCHED_FIFO, once each
        for rt in dict.fromkeys("off" if n == "off" else "on" for n in names):
            for rate in rates:
                result["runs"].append(bare_run(rate, seconds, rt))
    if "inproc" in parts:
        combos = [(500.0, "events")] if args.quick else [(r, e) for r in rates for e in executors]
        for i, (rate, executor) in enumerate(combos):
            session = i == 0
            run = inproc_run(rate, executor, session_s if session else seconds,
                             DOMAIN_INPROC + i % 4, session)
            if session and not args.quick and run["faults"]["controller"] != "none":
                # A stall of the shared machine latched a fault: the RMS would be of a falling
                # leg. One more attempt (both are reported).
                run["retried"] = True
                result["runs"].append(run)
                run = inproc_run(rate, executor, session_s, DOMAIN_RETRY, session)
            result["runs"].append(run)
    arrangements = [c for c in (False, True) if ("composed" if c else "xproc") in parts]
    if arrangements:
        combos = [(500.0, "events")] if args.quick else [(r, e) for r in rates for e in executors]
        modes = names
        # the two arrangements alternate, run for run, in the same window of the machine's load
        runs = [(rate, executor, rt, c) for rt in modes for rate, executor in combos
                for c in arrangements]
        for i, (rate, executor, rt, composed) in enumerate(runs):
            result["runs"].append(xproc_run(
                rate, executor, seconds, DOMAIN_XPROC + i % 4, rt, composed, args.watchdogs,
                INSTRUMENT_NICE if args.load > 0 else 0, args.publish_rate))


if __name__ == "__main__":
    raise SystemExit(main())
