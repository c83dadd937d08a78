"""What a live view costs the slave loop: one simulated session, phases without exo_view,
with exo_view and no client, and with a Foxglove client connected and subscribed to every
channel, interleaved in one run so that all of them see the same machine.

    scripts/in-netns.sh python bench/bench_view_cost.py              # ~60 s
    scripts/in-netns.sh python bench/bench_view_cost.py --phase 8 --json

exo_sim (the slave loop: can_driver + exo_controller with the plant and the master in one
process, 500 Hz) records its bag; exo_view is started as its own process after the first
phase and stopped before the last; the client is the `websockets` package speaking the SDK's
protocol (as test/test_exo_view.py does), reading everything it is sent. Per phase, from the
bag's /slave/joint_states header stamps (the driver's cycle): the rate, and the period between
two cycles (median, p99, max), over the client's subscribed window in a client phase; from
/proc, over the whole phase: CPU % of the exo_sim and exo_view processes; and the messages per
second the client received. The client runs in its own process (`--client-nice`: a Foxglove
on this host at normal priority by default, the worst case). Phase order: none, then view
and client three times, then none again.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT

URL = "ws://127.0.0.1:8765"
SUBPROTOCOL = "foxglove.sdk.v1"
PATIENT = ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml"
DEVICE = ROOT / "config" / "exoskeleton.yaml"
#: Seconds of the session before the first phase (start-up, engagement from rest).
WARMUP = 6.0
PHASES = ("none", "view", "client", "view", "client", "view", "client", "none")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def client(seconds: float) -> tuple[int, int, int]:
    """Connect, subscribe to every channel, read for `seconds`: (messages received, wall
    time of the subscription and of the end, ns)."""
    import websockets

    deadline = time.monotonic() + 20.0
    while True:
        try:
            ws = await websockets.connect(URL, subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    count = 0
    start_ns = 0
    async with ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), left)
            except TimeoutError:
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "advertise":
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": ch["id"], "channelId": ch["id"]} for ch in msg["channels"]]}))
                    start_ns = time.time_ns()
            else:
                count += 1
    return count, start_ns, time.time_ns()


def run_client(seconds: float, nice: int) -> tuple[int, int, int]:
    """`client` in a process of its own at niceness `nice`."""
    done = subprocess.run(["nice", "-n", str(nice), sys.executable, __file__,
                           "--client-only", f"{seconds:g}"], capture_output=True, text=True,
                          check=True, timeout=seconds + 60)
    count, start_ns, end_ns = (int(v) for v in done.stdout.split()[-3:])
    return count, start_ns, end_ns


def wait_for_server(timeout: float = 20.0) -> None:
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", 8765)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError("exo_view did not start listening")


def periods(stamps: list[int]) -> dict[str, float]:
    gaps = sorted((b - a) / 1e6 for a, b in itertools.pairwise(stamps) if b > a)
    if not gaps:
        return {"median_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    return {"median_ms": statistics.median(gaps),
            "p99_ms": gaps[min(len(gaps) - 1, int(0.99 * len(gaps)))], "max_ms": gaps[-1]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--phase", type=float, default=4.0, help="seconds per phase")
    p.add_argument("--json", action="store_true", help="one JSON line instead of a table")
    p.add_argument("--client-nice", type=int, default=0, metavar="N",
                   help="run the client at this niceness (default 0: a Foxglove on this host "
                        "at normal priority, the worst case)")
    p.add_argument("--client-only", type=float, metavar="S", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.client_only is not None:  # the client's own process (see run_client)
        print(*asyncio.run(client(args.client_only)))
        return 0
    if os.environ.get("EXO_IN_NETNS") != "1":
        print("run it inside scripts/in-netns.sh (its own loopback and ROS graph)",
              file=sys.stderr)
        return 2
    env = {**os.environ, "ROS_DOMAIN_ID": os.environ.get("ROS_DOMAIN_ID", "42"),
           "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    # exo_view's start (~3 s on a busy host) and each client's (~1-2 s) happen outside the
    # phases: a wide margin, since the session is ended by SIGINT after the last phase (a
    # session that ended by itself would be interrupted while writing its report).
    total = WARMUP + (args.phase + 3.0) * len(PHASES) + 60.0
    with tempfile.TemporaryDirectory() as tmp:
        sim = subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_sim", "--quiet",
                                "--duration", f"{total:g}", "--out", tmp], cwd=ROOT, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        view = None
        rows = []
        try:
            time.sleep(WARMUP)
            for i, phase in enumerate(PHASES):
                if phase != "none" and view is None:
                    view_log = open(Path(tmp) / "exo_view.log", "w")  # noqa: SIM115
                    view = subprocess.Popen(
                        [sys.executable, "-X", "faulthandler", "-m", "exo_ros.nodes.exo_view",
                         "--ros-args", "-p", f"patient_file:={PATIENT}",
                         "-p", f"exoskeleton_file:={DEVICE}"],
                        cwd=ROOT, env=env, stdout=view_log, stderr=subprocess.STDOUT)
                    wait_for_server()
                    time.sleep(1.0)  # its subscriptions matched before the phase starts
                if phase == "none" and view is not None:
                    view.send_signal(signal.SIGINT)
                    try:
                        view.wait(30)
                    except subprocess.TimeoutExpired:
                        view.send_signal(signal.SIGABRT)  # faulthandler: where it hangs
                        view.wait(10)
                        print((Path(tmp) / "exo_view.log").read_text(), file=sys.stderr)
                        raise
                    view = None
                start_ns = time.time_ns()
                cpu_sim = cpu_seconds(sim.pid)
                cpu_view = cpu_seconds(view.pid) if view is not None else 0.0
                if phase == "client":  # the rates over the client's subscribed window
                    received, window_start, window_end = run_client(args.phase,
                                                                    args.client_nice)
                else:
                    time.sleep(args.phase)
                    received = 0
                end_ns = time.time_ns()
                seconds = (end_ns - start_ns) / 1e9
                if phase != "client":
                    window_start, window_end = start_ns, end_ns
                rows.append({
                    "phase": f"{i + 1} {phase}", "start_ns": window_start,
                    "end_ns": window_end,
                    "exo_sim_cpu_pct": 100 * (cpu_seconds(sim.pid) - cpu_sim) / seconds,
                    "exo_view_cpu_pct": (100 * (cpu_seconds(view.pid) - cpu_view) / seconds
                                         if view is not None else 0.0),
                    "client_msgs_per_s": received / ((window_end - window_start) / 1e9)})
            sim.send_signal(signal.SIGINT)  # the session ends now: the bag is closed
            out, _ = sim.communicate(timeout=120)
        finally:
            for proc in (view, sim):
                if proc is not None and proc.poll() is None:
                    proc.kill()
                    proc.wait()
        if sim.returncode != 0:
            print(out, file=sys.stderr)
            return 1
        summary = [line for line in out.splitlines() if "exo_sim" in line or "knee:" in line
                   or "WARN" in line or "ERROR" in line]
        from rosbags.highlevel import AnyReader

        with AnyReader([Path(tmp) / "bag"]) as reader:
            conns = [c for c in reader.connections if c.topic == "/slave/joint_states"]
            stamps = []
            for c, _, raw in reader.messages(connections=conns):
                h = reader.deserialize(raw, c.msgtype).header.stamp
                stamps.append(h.sec * 10**9 + h.nanosec)
    stamps.sort()
    for row in rows:
        inside = [s for s in stamps if row["start_ns"] <= s < row["end_ns"]]
        row["slave_rate_hz"] = len(inside) / ((row["end_ns"] - row["start_ns"]) / 1e9)
        row.update(periods(inside))
    if args.json:
        print(json.dumps(rows))
        return 0
    print("\n".join(summary[-12:]))
    print("phase       slave Hz  period ms: median    p99     max  exo_sim CPU %  "
          "exo_view CPU %  client msg/s")
    for r in rows:
        print(f"{r['phase']:10s} {r['slave_rate_hz']:8.1f} {r['median_ms']:17.2f} "
              f"{r['p99_ms']:6.2f} {r['max_ms']:7.1f} {r['exo_sim_cpu_pct']:14.0f} "
              f"{r['exo_view_cpu_pct']:15.0f} {r['client_msgs_per_s']:13.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
