"""CAN path benchmarks: codec frames/s, the simulated plant's real-time factor, and the can_driver
node's cycle jitter and command-to-frame latency as a process on python-can udp_multicast.

    scripts/in-netns.sh python bench/bench_can.py     # everything (./dev.sh bench does this)
    python bench/bench_can.py --only codec,plant      # no ROS processes: no netns needed
    scripts/in-netns.sh python bench/bench_can.py --quick --json   # ~25 s smoke run

Shared machines are noisy, so every table has a peer measured in the same run: struct.pack /
unpack of the same 8 bytes for the codec, MuJoCo's mj_step on the same two-link model for the
plant, a bare Python loop in its own process during the same window (the machine's floor) and
the other executor for the driver node. The µs are for information.

The driver part starts ROS nodes in separate processes and uses udp_multicast: it refuses to
run outside an isolated network namespace (scripts/in-netns.sh sets EXO_IN_NETNS=1).
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    # One BLAS thread before numpy loads (children inherit it).
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse
import contextlib
import datetime
import importlib
import json
import math
import platform
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import _common  # noqa: F401 - sys.path: exo_ros and test/ of this checkout
import can
import numpy as np
import rosproc
from bench_model import Case, build_mujoco, cpu_name, run_benchmark

from exo_ros.calibration import load_device_file
from exo_ros.canbus.ak_mit import (
    MitCommand,
    MitReply,
    SpecialFrame,
    decode_reply,
    encode_command,
    encode_reply,
    special_frame_data,
)
from exo_ros.canbus.bus import multicast_socket, open_bus
from exo_ros.canbus.driver import FRAME_BITS, DriverConfig, MotorDriver
from exo_ros.canbus.joint_map import joint_to_motor_command
from exo_ros.canbus.protocol import AkMitProtocol, to_message
from exo_ros.device import Device, config_path
from exo_ros.patient import Patient, load_patient_file
from exo_ros.sim.plant import SimulatedPlant

ROOT = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
PATIENT_FILE = ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml"
NETNS_MESSAGE = (
    "refusing to start ROS node processes / udp_multicast outside an isolated network "
    "namespace: run `scripts/in-netns.sh python {script} ...` (or ./dev.sh bench){hint}")
#: ROS_DOMAIN_ID of the driver-node part (bench_control uses 91..99).
DOMAIN = 90
KNEE_ID, ANKLE_ID, MASTER_ID = 1, 2, 0
PARTS = ("codec", "plant", "driver")


# --------------------------------------------------------------------------------------------
# Shared helpers (bench_control imports them)
# --------------------------------------------------------------------------------------------


def require_netns(script: str, hint: str = "") -> None:
    """Exit with a clear message unless scripts/in-netns.sh isolated this process."""
    if os.environ.get("EXO_IN_NETNS") != "1":
        raise SystemExit(NETNS_MESSAGE.format(script=script, hint=hint))


def stats(values: Iterable[float], scale: float = 1e3) -> dict[str, float]:
    """n, p50, p99, max and mean of ``values`` × ``scale`` (default: s → ms)."""
    a = np.asarray(list(values), dtype=float) * scale
    if a.size == 0:
        return {"n": 0, "p50": math.nan, "p99": math.nan, "max": math.nan, "mean": math.nan}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max()), "mean": float(a.mean())}


def period_stats(times: Sequence[float], rate_hz: float) -> dict[str, float]:
    """Periods between consecutive events (ms) and how far they stray from 1/rate."""
    t = np.asarray(times, dtype=float)
    d = np.diff(t) if t.size > 1 else np.zeros(0)
    out = stats(d)
    nominal = 1.0 / rate_hz
    out["jitter_p99"] = float(np.percentile(np.abs(d - nominal), 99) * 1e3) if d.size else math.nan
    out["late_pct"] = float(100.0 * np.mean(d > 1.5 * nominal)) if d.size else math.nan
    out["over_2ms"] = int(np.sum(d > 0.002))
    out["over_5ms"] = int(np.sum(d > 0.005))
    out["over_20ms"] = int(np.sum(d > 0.020))
    out["over_50ms"] = int(np.sum(d > 0.050))
    span = t[-1] - t[0] if t.size > 1 else math.nan
    out["rate_hz"] = float((t.size - 1) / span) if t.size > 1 else math.nan
    return out


_FLOOR_SRC = """
import json, sys, time
rate, seconds = float(sys.argv[1]), float(sys.argv[2])
period, times = 1.0 / rate, []
nxt = time.monotonic()
end = nxt + seconds
while True:
    nxt += period
    delay = nxt - time.monotonic()
    if delay > 0.0:
        time.sleep(delay)
    now = time.monotonic()
    times.append(now)
    if now > end:
        break
    if now - nxt > period:
        nxt = now
print(json.dumps(times))
"""


class FloorProbe:
    """The machine's floor, measured in the same window: a bare Python loop in its own process,
    paced like a timer (absolute deadlines, missed periods skipped), no ROS, no bus."""

    def __init__(self, rate_hz: float, seconds: float, priority: int = 0) -> None:
        """`priority` > 0: the loop runs under SCHED_FIFO at that priority (the floor of a
        real-time loop), else as a normal process."""
        self.rate_hz = rate_hz

        def schedule() -> None:
            if priority > 0:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

        self.proc = subprocess.Popen([sys.executable, "-c", _FLOOR_SRC, str(rate_hz),
                                      str(seconds)], stdout=subprocess.PIPE,
                                     preexec_fn=schedule)

    def result(self) -> dict[str, float]:
        out, _ = self.proc.communicate(timeout=120)
        return period_stats(json.loads(out), self.rate_hz)


def steal_ticks() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs since boot (/proc/stat): the time a hypervisor gave
    this machine's CPUs to someone else, which no scheduling inside it can win back."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return fields[7] if len(fields) > 7 else 0, sum(fields[:8])


def steal_pct(before: tuple[int, int], after: tuple[int, int]) -> float:
    """Steal time between two `steal_ticks` readings, % of the CPUs' time."""
    total = after[1] - before[1]
    return 100.0 * (after[0] - before[0]) / total if total > 0 else math.nan


def cpu_seconds(pid: int | None = None) -> float:
    """User + system CPU seconds of a process (all threads); this process when None."""
    if pid is None:
        return time.process_time()
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stamp_ns(stamp: Any) -> int:
    """builtin_interfaces/Time → ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def load_config() -> tuple[Patient, Device]:
    """The benchmark's patient (subject2, 65 kg / 1.70 m) and the shipped device."""
    device = load_device_file(config_path("exoskeleton.yaml"))
    return load_patient_file(PATIENT_FILE, device.torque_limits()), device


def command_bytes(device: Device, patient: Patient) -> Callable[[str, float], bytes]:
    """Joint effort → the 8 bytes the driver sends for an effort-only command (ramp done)."""
    proto = AkMitProtocol({m.can_id: m.spec for m in device.motors.values()})
    limits = {j: min(m.torque_limit, patient.limits[j].max_effort)
              for j, m in device.motors.items()}

    def data(joint: str, effort: float) -> bytes:
        m = device.motors[joint]
        e = max(-limits[joint], min(limits[joint], effort))
        cmd = joint_to_motor_command(m, 0.0, 0.0, e, 0.0, 0.0)
        return proto.command_frame(m.can_id, cmd).frame.data

    return data


def meta() -> dict[str, Any]:
    """Date, machine and versions, for the README line above each table."""
    import importlib.metadata as md

    out = {
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.system()} {platform.machine()}, {cpu_name()}",
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "loadavg_at_start": [round(x, 2) for x in os.getloadavg()],
        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    for dist in ("python-can", "rclpy", "mujoco", "numpy"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "absent"
    return out


class NodeProc(rosproc.NodeProcess):
    """One exo_ros node class as a process through this file's ``--node`` runner."""

    def __init__(self, spec: str, executor: str, ros_args: Sequence[str], domain: int,
                 log_dir: Path, name: str, env: dict[str, str] | None = None,
                 prefix: Sequence[str] = ()) -> None:
        """`prefix`: a command the node runs under (e.g. ``nice -n -20``)."""
        super().__init__(spec, ros_args, domain, log_dir, name=name, env=env,
                         command=[*prefix, sys.executable, str(BENCH / "bench_can.py"),
                                  "--node", spec,
                                  "--executor", executor, "--", "--ros-args", *ros_args],
                         python_path=[str(BENCH)])


def wait_for(predicate: Callable[[], Any], timeout: float, what: str,
             procs: Sequence[NodeProc] = ()) -> Any:
    """Poll ``predicate`` until truthy; on timeout raise with the processes' log tails."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        dead = [p for p in procs if not p.running()]
        if time.monotonic() > deadline or dead:
            tails = "\n".join(f"--- {p.log_path} (rc {p.proc.poll()}):\n{p.log()[-1500:]}"
                              for p in procs)
            raise RuntimeError(f"timed out waiting for {what}\n{tails}")
        time.sleep(0.02)


class Probe(rosproc.Probe):
    """test/rosproc.py's probe, arrivals on time.time() (the clock of the frame timestamps)."""

    def __init__(self, domain: int, name: str = "bench_probe") -> None:
        super().__init__(domain, name, clock=time.time)


def diag_values(probe: Probe, name: str, since: float = -math.inf, until: float = math.inf
                ) -> list[tuple[float, dict[str, str]]]:
    """(arrival, key → value) of every /diagnostics status called ``name``."""
    out = []
    for t, arr in probe.timed("/diagnostics", since, until):
        for status in arr.status:
            if status.name == name:
                out.append((t, {kv.key: kv.value for kv in status.values}))
    return out


class UdpRecorder:
    """Every frame on a udp_multicast group, with its kernel receive time (SO_TIMESTAMPNS)."""

    def __init__(self, group: str) -> None:
        self.bus = open_bus("udp_multicast", group)
        sock = multicast_socket(self.bus)
        if sock is not None:  # 4 MB: a starved recorder thread must not drop frames
            for opt in (33, socket.SO_RCVBUF):  # SO_RCVBUFFORCE (root, i.e. in the netns)
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, opt, 4 << 20)
                    break
        self.frames: list[tuple[float, int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        frames = self.frames
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.1)
            if msg is not None:
                frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    def between(self, t0: float, t1: float, ids: Iterable[int] | None = None
                ) -> list[tuple[float, int, bytes]]:
        wanted = None if ids is None else set(ids)
        return [f for f in list(self.frames)
                if t0 <= f[0] <= t1 and (wanted is None or f[1] in wanted)]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        with contextlib.suppress(Exception):
            self.bus.shutdown()


SPECIAL = {special_frame_data(k) for k in SpecialFrame}


def command_frames(frames: Iterable[tuple[float, int, bytes]], can_id: int
                   ) -> list[tuple[float, bytes]]:
    """(time, data) of the 8-byte command frames (not special frames) sent to ``can_id``."""
    return [(t, d) for t, i, d in frames if i == can_id and len(d) == 8 and d not in SPECIAL]


def reply_gaps(frames: Sequence[tuple[float, int, bytes]]) -> dict[str, float]:
    """Largest gap between consecutive replies of each motor (D0 = motor id), ms."""
    out = {}
    for motor in (KNEE_ID, ANKLE_ID):
        t = [f[0] for f in frames if f[1] == MASTER_ID and f[2][:1] == bytes((motor,))]
        out[str(motor)] = float(np.max(np.diff(t)) * 1e3) if len(t) > 1 else math.nan
    return out


def bus_load(frames: Sequence[tuple[float, int, bytes]], t0: float, t1: float,
             bitrate: int) -> float:
    """Bus load from the frames seen on the bus in [t0, t1] (commands and replies)."""
    n = sum(1 for f in frames if t0 <= f[0] <= t1)
    return n * FRAME_BITS / ((t1 - t0) * bitrate) if t1 > t0 else math.nan


def _on_exit(node: Any) -> None:
    """The node's own exit path (safe_stop / close), after a traced node's dump."""
    dump = getattr(node, "bench_dump", None)
    if callable(dump):
        dump()
    for name in ("safe_stop", "close"):
        fn = getattr(node, name, None)
        if callable(fn):
            fn()
            return


def child_main(spec: str, executor: str, ros_args: list[str]) -> int:
    """``--node module:Class``: run one node through exo_ros' own run_node with the executor."""
    from exo_ros.nodes.run import run_node

    module, cls_name = spec.split(":")
    cls = getattr(importlib.import_module(module), cls_name)
    return run_node(cls, events_executor=executor == "events", args=["bench", *ros_args],
                    on_exit=_on_exit)


# --------------------------------------------------------------------------------------------
# (a) codec
# --------------------------------------------------------------------------------------------


def codec_cases(device: Device) -> list[Case]:
    """Per-frame encode/decode paths, each group led by its struct peer."""
    spec = device.motors["knee"].spec
    proto = AkMitProtocol({m.can_id: m.spec for m in device.motors.values()})
    cmd = MitCommand(0.3, -1.2, 20.0, 1.0, 2.5)
    data = encode_command(cmd, spec).data
    s = struct.Struct(">HHHH")
    pack, unpack = s.pack, s.unpack
    words = unpack(data)
    reply = encode_reply(MitReply(KNEE_ID, 0.3, -1.2, 2.5, 30.0, 0), spec)
    frame = proto.command_frame(KNEE_ID, cmd).frame
    message = can.Message
    return [
        Case("encode", "struct.pack('>HHHH'), same 8 bytes (peer)", lambda: pack(*words)),
        Case("encode", "ak_mit.encode_command", lambda: encode_command(cmd, spec)),
        Case("encode", "AkMitProtocol.command_frame", lambda: proto.command_frame(KNEE_ID, cmd)),
        Case("encode", "can.Message(...) construction",
             lambda: message(arbitration_id=KNEE_ID, data=data, is_extended_id=False)),
        Case("encode", "protocol.to_message(frame)", lambda: to_message(frame)),
        Case("encode", "command_frame + to_message (driver's send path)",
             lambda: to_message(proto.command_frame(KNEE_ID, cmd).frame)),
        Case("decode", "struct.unpack('>HHHH'), same 8 bytes (peer)", lambda: unpack(reply)),
        Case("decode", "ak_mit.decode_reply", lambda: decode_reply(reply, spec)),
        Case("decode", "AkMitProtocol.parse_feedback",
             lambda: proto.parse_feedback(MASTER_ID, reply)),
    ]


def driver_cycle_cases(patient: Patient, device: Device) -> tuple[list[Case], Callable]:
    """MotorDriver.cycle on a virtual bus with two replies waiting, and the harness alone."""
    channel = f"bench-cycle-{os.getpid()}"
    bus_d = can.Bus(interface="virtual", channel=channel)
    bus_p = can.Bus(interface="virtual", channel=channel)
    plant = SimulatedPlant(patient.joint_space_leg(), device.motors, bus_p,
                           initial_position=(math.radians(45.0), 0.0))
    stop = threading.Event()

    def respond() -> None:
        while not stop.is_set():
            plant.process_frames(time.monotonic())
            time.sleep(1e-4)

    responder = threading.Thread(target=respond, daemon=True)
    responder.start()
    now = [1000.0]
    driver = MotorDriver(bus_d, device.motors, config=DriverConfig(ramp_time=0.05),
                         clock=lambda: now[0])
    driver.enable()
    now[0] += 1.0  # past the (shortest) ramp, then frozen: commands and replies stay fresh
    stop.set()
    responder.join()
    while bus_p.recv(0.0) is not None:
        pass
    driver.set_command("knee", 3.0)
    driver.set_command("ankle", 1.0)
    replies = [can.Message(arbitration_id=MASTER_ID, data=e.reply_payload(), is_extended_id=False)
               for e in plant.emulators.values()]
    rk, ra = replies
    send_p, recv_p, recv_d, cycle = bus_p.send, bus_p.recv, bus_d.recv, driver.cycle

    def harness() -> None:
        send_p(rk)
        send_p(ra)
        recv_d(0.0)
        recv_d(0.0)

    def full() -> None:
        send_p(rk)
        send_p(ra)
        cycle()
        recv_p(0.0)
        recv_p(0.0)

    def close() -> None:
        driver.close()
        bus_p.shutdown()

    return [Case("driver cycle", "harness: inject 2 replies, drain 2 frames (peer)", harness),
            Case("driver cycle", "MotorDriver.cycle (2 commands out, 2 replies in) + harness",
                 full)], close


# --------------------------------------------------------------------------------------------
# (b) plant real-time factor
# --------------------------------------------------------------------------------------------


def _hold_command(device: Device, joint: str, position: float) -> bytes:
    """An impedance command holding ``position`` (kp, kd on the motor)."""
    m = device.motors[joint]
    kp, kd = (20.0, 1.0) if joint == "knee" else (5.0, 0.3)
    cmd = joint_to_motor_command(m, position, 0.0, 0.0, kp, kd)
    return encode_command(cmd, m.spec).data


def plant_cases(patient: Patient, device: Device, steps: int = 100
                ) -> tuple[list[Case], dict[str, Any], Callable]:
    """MuJoCo mj_step (peer) vs SimulatedPlant, µs per 1 ms step, ``steps`` steps per call."""
    try:
        import mujoco
    except ImportError:
        raise SystemExit("the plant part compares against MuJoCo: pip install mujoco "
                         "(requirements-bench.txt), or pass --only codec,driver") from None

    from exo_ros.nodes.sim_plant import PASSIVE_RANGE  # the node's anatomical stops

    start = (math.radians(45.0), 0.0)
    leg = patient.joint_space_leg()
    dt = 1e-3
    holds = {j: _hold_command(device, j, start[i]) for i, j in enumerate(("knee", "ankle"))}

    # physics only: emulators put in motor mode directly, no bus
    bare = SimulatedPlant(leg, device.motors, None, dt=dt, initial_position=start,
                          passive_limits=PASSIVE_RANGE)
    for j, emu in bare.emulators.items():
        emu.handle(special_frame_data(SpecialFrame.ENTER_MOTOR_MODE), 0.0)
        emu.handle(holds[j], 0.0)

    # through the bus: 2 commands in, 2 replies out per step, synthetic clock
    channel = f"bench-plant-{os.getpid()}"
    bus_p = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    framed = SimulatedPlant(leg, device.motors, bus_p, dt=dt, initial_position=start,
                            passive_limits=PASSIVE_RANGE)
    clock = [0.0]
    for can_id in (KNEE_ID, ANKLE_ID):
        host.send(can.Message(arbitration_id=can_id, is_extended_id=False,
                              data=special_frame_data(SpecialFrame.ENTER_MOTOR_MODE)))
    framed.process_frames(0.0)
    framed.advance(0.0)  # starts the schedule
    while host.recv(0.0) is not None:
        pass
    msgs = [can.Message(arbitration_id=device.motors[j].can_id, data=holds[j],
                        is_extended_id=False) for j in ("knee", "ankle")]
    mk, ma = msgs
    send, recv = host.send, host.recv
    process, advance = framed.process_frames, framed.advance

    def with_frames() -> None:
        t = clock[0]
        for _ in range(steps):
            send(mk)
            send(ma)
            t += dt
            process(t)
            advance(t)
            process(t)
            recv(0.0)
            recv(0.0)
        clock[0] = t

    def physics() -> None:
        bare.integrate(steps)

    mm, md = build_mujoco(patient.leg_model(), dt)
    q0 = leg.frame.to_model(*start)
    md.qpos[:] = q0
    step = mujoco.mj_step
    qpos, qvel, qfrc = md.qpos, md.qvel, md.qfrc_applied

    def mj() -> None:
        for _ in range(steps):
            step(mm, md)

    def mj_pd() -> None:
        for _ in range(steps):
            qfrc[0] = 20.0 * (q0[0] - qpos[0]) - 1.0 * qvel[0]
            qfrc[1] = 5.0 * (q0[1] - qpos[1]) - 0.3 * qvel[1]
            step(mm, md)

    def close() -> None:
        bus_p.shutdown()
        host.shutdown()

    c = "1 ms step"
    cases = [
        Case(c, "mujoco mj_step (RK4, torque held) (peer)", mj, steps),
        Case(c, "mujoco mj_step + Python PD law per step", mj_pd, steps),
        Case(c, "SimulatedPlant.integrate (2 motors' law at every RK4 stage, stops)", physics,
             steps),
        Case(c, "SimulatedPlant step + frames (2 cmds in, 2 replies out, virtual bus)",
             with_frames, steps),
    ]
    info = {"frames": framed, "cross_check": plant_cross_check(patient, device, start, dt)}
    return cases, info, close


def plant_cross_check(patient: Patient, device: Device, start: tuple[float, float],
                      dt: float, steps: int = 2000) -> dict[str, float]:
    """Same model: 2 s unpowered fall, SimulatedPlant (no stops: MuJoCo has none) vs mj_step,
    max |Δq| (rad)."""
    import mujoco

    leg = patient.joint_space_leg()
    plant = SimulatedPlant(leg, device.motors, None, dt=dt, initial_position=start)
    mm, md = build_mujoco(patient.leg_model(), dt)
    md.qpos[:] = leg.frame.to_model(*start)
    worst = 0.0
    for _ in range(steps):
        plant.integrate(1)
        mujoco.mj_step(mm, md)
        q = leg.frame.from_model(float(md.qpos[0]), float(md.qpos[1]))
        worst = max(worst, *(abs(a - b) for a, b in zip(q, plant.state.position, strict=True)))
    return {"seconds": steps * dt, "max_abs_dq_rad": worst,
            "knee_travel_rad": abs(plant.state.position[0] - start[0])}


# --------------------------------------------------------------------------------------------
# (c) can_driver node: cycle jitter, command-to-frame latency, bus load
# --------------------------------------------------------------------------------------------


def _effort_codes(device: Device, patient: Patient, n: int = 300) -> tuple[list[float], dict]:
    """``n`` knee efforts on distinct t_ff codes (one LSB apart around 0) and data → index."""
    spec = device.motors["knee"].spec
    lsb = (spec.t_max - spec.t_min) / 4095
    c0 = 2048 - n // 2
    efforts = [spec.t_min + (c0 + k) * lsb for k in range(n)]
    data = command_bytes(device, patient)
    index = {data("knee", e): k for k, e in enumerate(efforts)}
    if len(index) != n:
        raise RuntimeError("effort codes are not distinct")
    return efforts, index


def match_latency(frames: Sequence[tuple[float, bytes]], pubs: Sequence[tuple[float, int]],
                  index: dict[bytes, int]) -> list[float]:
    """Latency of each published command to the first frame carrying its code (s)."""
    by_code: dict[int, list[tuple[float, int]]] = {}
    for seq, (t, code) in enumerate(pubs):
        by_code.setdefault(code, []).append((t, seq))
    seen: set[int] = set()
    out = []
    for ts, data in frames:
        code = index.get(data)
        if code is None:
            continue
        best = None
        for t, seq in by_code.get(code, ()):
            if t < ts:
                best = (t, seq)
            else:
                break
        if best is None or best[1] in seen or ts - best[0] > 0.5:
            continue
        seen.add(best[1])
        out.append(ts - best[0])
    return out


def driver_node_bench(rates: Sequence[float], executors: Sequence[str], seconds: float,
                      publish_hz: float = 250.0) -> list[dict[str, Any]]:
    """can_driver process (each executor, each rate) + one sim_plant process, udp_multicast."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    patient, device = load_config()
    efforts, index = _effort_codes(device, patient)
    group = f"239.74.{DOMAIN}.{os.getpid() % 200 + 10}"
    bus = ["-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={group}",
           "-p", f"patient_file:={PATIENT_FILE}"]
    log_dir = Path(tempfile.mkdtemp(prefix="bench_can_"))
    probe = Probe(DOMAIN)
    recorder = UdpRecorder(group)
    probe.subscribe("/diagnostics", DiagnosticArray)
    probe.subscribe("/sim/joint_states", JointState)
    pub = probe.publisher("/slave/joint_commands", JointState)
    plant = NodeProc("exo_ros.nodes.sim_plant:SimPlantNode", "events", bus, DOMAIN, log_dir,
                     "sim_plant")
    results = []
    try:
        wait_for(lambda: probe.received("/sim/joint_states"), 60, "/sim/joint_states", [plant])
        probe.unsubscribe("/sim/joint_states")
        for rate in rates:
            for executor in executors:
                results.append(_one_driver_run(
                    probe, recorder, pub, plant, bus, log_dir, rate, executor, seconds,
                    publish_hz, efforts, index, device))
    finally:
        plant.stop()
        recorder.close()
        probe.close()
    shutil.rmtree(log_dir, ignore_errors=True)  # kept (and named in the error) on failure
    return results


def _one_driver_run(probe: Probe, recorder: UdpRecorder, pub: Any, plant: NodeProc,
                    bus: list[str], log_dir: Path, rate: float, executor: str, seconds: float,
                    publish_hz: float, efforts: list[float], index: dict[bytes, int],
                    device: Device) -> dict[str, Any]:
    from sensor_msgs.msg import JointState

    name = f"can_driver_{executor}_{rate:g}"
    started = time.time()
    driver = NodeProc("exo_ros.nodes.can_driver:CanDriverNode", executor, [
        *bus, "-p", f"rate_hz:={rate:.1f}", "-p", "ramp_time:=0.05",
        # A stall of the driver's loop longer than reply_timeout latches REPLY_TIMEOUT (no
        # command, no reply): at its maximum here, so a stall of the shared machine does not end
        # the run; periods over the production 20 ms are counted instead (over_20ms).
        "-p", "reply_timeout:=1.0", "-p", "command_timeout:=0.2",
        "-p", "diagnostics_rate_hz:=2.0"], DOMAIN, log_dir, name)
    msg = JointState()
    msg.name = ["knee", "ankle"]
    period = 1.0 / publish_hz
    state = {"k": 0, "next": time.monotonic()}

    def publish(log: list[tuple[float, int]] | None) -> None:
        """One command on the next code, paced at publish_hz."""
        code = state["k"] % len(efforts)
        msg.effort = [efforts[code], 0.0]
        now = time.time()
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
        if log is not None:
            log.append((time.time(), code))
        pub.publish(msg)
        state["k"] += 1
        state["next"] += period
        time.sleep(max(0.0, state["next"] - time.monotonic()))

    try:
        wait_for(lambda: command_frames(recorder.between(started, math.inf), KNEE_ID), 60,
                 f"command frames from {name}", [driver, plant])
        # Warm-up: publish until our commands reach the bus (DDS discovery of the new process
        # takes seconds on a loaded machine), then a little longer.
        warm = time.time()
        deadline = warm + 60.0
        while not any(d in index for _, d in command_frames(recorder.between(warm, math.inf),
                                                             KNEE_ID)):
            if time.time() > deadline or not driver.running():
                raise RuntimeError(f"{name} never sent our commands\n{driver.log()[-1500:]}")
            publish(None)
        settle = time.time() + (1.0 if seconds > 3.0 else 0.5)
        while time.time() < settle:
            publish(None)
        pubs: list[tuple[float, int]] = []
        cpu0 = {"driver": cpu_seconds(driver.pid), "plant": cpu_seconds(plant.pid)}
        floor = FloorProbe(rate, seconds)
        t0 = time.time()
        while time.time() - t0 < seconds:
            publish(pubs)
        t1 = time.time()
        cpu1 = {"driver": cpu_seconds(driver.pid), "plant": cpu_seconds(plant.pid)}
        floor_stats = floor.result()
        time.sleep(0.3)  # let the last frames and a diagnostics message arrive
    finally:
        rc = driver.stop()
    frames = recorder.between(t0, t1 + 0.3)
    knee = command_frames(frames, KNEE_ID)
    in_window = [t for t, _ in knee if t <= t1]
    latency = match_latency(knee, pubs, index)
    diags = diag_values(probe, "can_driver: bus", t0, t1 + 0.3)
    knee_diag = diag_values(probe, "can_driver: knee motor", t0, t1 + 0.3)
    loads = [float(v["bus_load"]) for _, v in diags if "bus_load" in v]
    states = sorted({v.get("state", "?") for _, v in diags})
    faults = sorted({v.get("fault", "none") for _, v in diags} - {"none"})
    sent = None
    if len(knee_diag) >= 2:  # recorder completeness: driver's own count between two reports
        (ta, va), (tb, vb) = knee_diag[0], knee_diag[-1]
        sent_delta = int(vb["frames_sent"]) - int(va["frames_sent"])
        seen = sum(1 for t, _ in command_frames(recorder.between(ta - 0.5, tb + 0.5), KNEE_ID)
                   if ta - 0.002 < t <= tb)
        sent = {"driver_sent": sent_delta, "recorded_approx": seen}
    wall = t1 - t0
    return {
        "rate_hz": rate, "executor": executor, "seconds": wall,
        "period_ms": period_stats(in_window, rate),
        "floor_period_ms": floor_stats,
        "latency_ms": stats(latency),
        "published": len(pubs), "matched": len(latency),
        "bus_load": float(np.mean(loads)) if loads else math.nan,
        "bus_load_expected": 4 * rate * FRAME_BITS / device.bus.bitrate,
        "bus_load_recorded": bus_load(frames, t0, t1, device.bus.bitrate),
        "cpu_pct": {k: 100.0 * (cpu1[k] - cpu0[k]) / wall for k in cpu0},
        "reply_gap_max_ms": reply_gaps(frames),
        "states": states, "faults": faults, "exit_code": rc, "recorder_check": sent,
    }


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def _fmt(x: float, digits: int = 3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}g}"


def markdown(result: dict[str, Any]) -> str:
    """The report as the Markdown tables bench/README.md quotes."""
    m = result["meta"]
    lines = [f"Measured {m['date']} on {m['machine']} ({m['cpus']} CPUs), Python {m['python']}, "
             f"python-can {m['python-can']}, rclpy {m['rclpy']}, mujoco {m['mujoco']}, "
             f"load average at start {m['loadavg_at_start'][0]:.2f}.", ""]
    if result.get("codec"):
        lines += ["| path | implementation | µs / call | frames / s | ÷ struct (same run) |",
                  "| --- | --- | ---: | ---: | ---: |"]
        for t in result["codec"]:
            lines.append(f"| {t['group']} | {t['name']} | {t['us_per_call']:.3g} | "
                         f"{1e6 / t['us_per_call']:,.0f} | {t['ratio_to_baseline']:.1f} |")
        lines.append("")
    if result.get("cycle"):
        harness, full = result["cycle"]
        own = full["us_per_call"] - harness["us_per_call"]
        lines += ["| driver cycle on a virtual bus | µs / cycle | % of a 1 ms period |",
                  "| --- | ---: | ---: |"]
        for t in result["cycle"]:
            lines.append(f"| {t['name']} | {t['us_per_call']:.3g} | "
                         f"{t['us_per_call'] / 10:.1f} |")
        lines += [f"| MotorDriver.cycle alone (difference) | {own:.3g} | {own / 10:.1f} |", ""]
    if result.get("plant"):
        lines += ["| plant, 1 kHz | implementation | µs / step | real-time factor "
                  "| ÷ mj_step (same run) |", "| --- | --- | ---: | ---: | ---: |"]
        for t in result["plant"]:
            lines.append(f"| {t['group']} | {t['name']} | {t['us_per_call']:.3g} | "
                         f"{1e3 / t['us_per_call']:.0f} | {t['ratio_to_baseline']:.2f} |")
        cc = result["plant_info"]["cross_check"]
        fr = result["plant_info"]["frames_per_step"]
        lines += ["", f"Frames per step in the bus row: {fr['rx']:.2f} received, "
                  f"{fr['tx']:.2f} replies sent. Same model: {cc['seconds']:g} s unpowered fall "
                  f"from (45°, 0°), SimulatedPlant vs mj_step, max |Δq| = "
                  f"{cc['max_abs_dq_rad']:.1e} rad (knee travels {cc['knee_travel_rad']:.2f} "
                  "rad).", ""]
    if result.get("driver"):
        lines += ["| can_driver | executor | cycles/s (bare loop) | period p50 / p99 / max (ms) "
                  "| bare loop p99 / max (ms, peer) | late % | cmd→frame p50 / p99 / max (ms) "
                  "| matched | bus load | CPU % driver / plant |",
                  "| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for r in result["driver"]:
            p, fl = r["period_ms"], r["floor_period_ms"]
            la, cpu = r["latency_ms"], r["cpu_pct"]
            lines.append(
                f"| {r['rate_hz']:g} Hz | {r['executor']} | {p['rate_hz']:.0f} "
                f"({fl['rate_hz']:.0f}) | {p['p50']:.3f} / {p['p99']:.2f} / {p['max']:.1f} | "
                f"{fl['p99']:.2f} / {fl['max']:.1f} | {p['late_pct']:.1f} | "
                f"{la['p50']:.2f} / {la['p99']:.2f} / {la['max']:.1f} | "
                f"{r['matched']}/{r['published']} | "
                f"{_fmt(r['bus_load'], 3)} / {r['bus_load_recorded']:.3f} "
                f"({r['bus_load_expected']:.3f}) | {cpu['driver']:.0f} / {cpu['plant']:.0f} |")
        lines += ["", "Bus load: the driver's own /diagnostics figure / the frames recorded on "
                  f"the bus (nominal: 4 frames × {FRAME_BITS} bit per cycle at 1 Mbit/s, in "
                  "brackets). Largest reply gap (ms): "
                  + "; ".join(f"{r['rate_hz']:g} Hz {r['executor']}: "
                              + "/".join(_fmt(v, 3) for v in r["reply_gap_max_ms"].values())
                              for r in result["driver"]) + ". "
                  "Periods over 20 ms (production reply_timeout: such a stall of the driver "
                  "latches REPLY_TIMEOUT): " + "; ".join(
                      f"{r['rate_hz']:g} Hz {r['executor']}: {r['period_ms']['over_20ms']} "
                      f"(bare loop {r['floor_period_ms']['over_20ms']})"
                      for r in result["driver"]) + "."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """CLI: run the selected parts, print Markdown or JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--quick", action="store_true", help="~20 s smoke run")
    p.add_argument("--only", default=",".join(PARTS),
                   help=f"comma-separated parts: {', '.join(PARTS)} (default all)")
    p.add_argument("--seconds", type=float, default=None,
                   help="measuring window per driver run (default 8, quick 2)")
    p.add_argument("--rates", default="500,1000", help="driver rates, Hz (default 500,1000)")
    p.add_argument("--executors", default="events,single",
                   help="driver executors: events (EventsExecutor), single (default both)")
    p.add_argument("--node", help=argparse.SUPPRESS)
    p.add_argument("--executor", default="events", help=argparse.SUPPRESS)
    p.add_argument("ros_args", nargs="*", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.node:
        return child_main(args.node, args.executor, args.ros_args)
    parts = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        p.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    if "driver" in parts:
        require_netns("bench/bench_can.py", "; `--only codec,plant` needs none")
    quick = args.quick
    repeat, target = (3, 0.02) if quick else (7, 0.05)
    patient, device = load_config()
    result: dict[str, Any] = {"meta": meta()}
    closers = []
    try:
        cases: list[Case] = []
        info: dict[str, Any] = {}
        if "codec" in parts:
            cases += codec_cases(device)
            cyc, close = driver_cycle_cases(patient, device)
            cases += cyc
            closers.append(close)
        if "plant" in parts:
            pc, info, close = plant_cases(patient, device)
            cases += pc
            closers.append(close)
        timings = [asdict(t) for t in run_benchmark(cases, repeat, target)] if cases else []
        result["codec"] = [t for t in timings if t["group"] in ("encode", "decode")]
        result["cycle"] = [t for t in timings if t["group"] == "driver cycle"]
        result["plant"] = [t for t in timings if t["group"] == "1 ms step"]
        if info:
            plant = info["frames"]
            steps = max(plant.scheduler.steps, 1)
            result["plant_info"] = {
                "cross_check": info["cross_check"],
                "frames_per_step": {"rx": plant.counters.accepted / steps,
                                    "tx": plant.counters.tx / steps}}
    finally:
        for close in closers:
            close()
    if "driver" in parts:
        rates = [float(r) for r in args.rates.split(",")]
        executors = [e.strip() for e in args.executors.split(",")]
        if quick:
            rates, executors = [1000.0], executors[:1]
        seconds = args.seconds or (2.0 if quick else 8.0)
        result["driver"] = driver_node_bench(rates, executors, seconds)
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
