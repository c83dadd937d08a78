"""Master and slave on two hosts: the master sample's latency and the controller's fallbacks
over a clean, an impaired (netem) and a cut link.

    scripts/in-netns.sh python bench/bench_two_hosts.py            # this host: clean link only
    python bench/bench_two_hosts.py --vm                            # the qemu guest, with netem
    python bench/bench_two_hosts.py --vm --netem "delay 20ms 5ms loss 1%" --json
    scripts/in-netns.sh python bench/bench_two_hosts.py --quick    # ~15 s smoke run

Two hosts are two network namespaces joined by a veth pair (test/netns_pair.py): master_leg
(trajectory source) on host a, and on host b exo_controller: two of them in one process, the
node as shipped (its /master/joint_states subscription QoS) and a peer whose subscription has
the other reliability (reliable vs best effort), both fed by the same samples on the same link
in the same run. Both sides use ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_STATIC_PEERS
(the other host's address). No slave leg: what is measured is the link and the controller's
master watchdog, per tick, in the controller process:

* transport: arrival (wall clock) − the sample's header stamp (master_leg's wall clock; one
  kernel, so one clock);
* age at use: what the controller's `master_age_at_use_*` diagnostics report (a tick's wall
  clock − the stamp of the master sample it uses, while the watchdog accepts it);
* fallbacks: entries into the master-stale fallback (arrival age > `master_timeout`, the
  node's default 0.1 s), and the ticks spent in it.

Phases, one after the other in one run: clean link; the impairment (`--netem`, on both ends:
both directions); the cable out (`--cut` s, host a's end down) and back in under the
impairment. This host's kernel has no sch_netem (the impaired phases are skipped, and said
so); `--vm` runs the same bench in the qemu guest (test/vm/exo_vm.py with the veth and
sch_netem modules), whose software-emulated CPU holds lower rates: the rates used and
achieved are in the output.
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import _common  # noqa: F401 - sys.path: exo_ros and test/ of this checkout
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PATIENT = ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml"
DEFAULT_NETEM = "delay 20ms 5ms loss 1%"


# ----- host b: the controllers ------------------------------------------------------------


def run_slave(out: Path, rate: float) -> int:
    """Host b: two exo_controller nodes (the shipped master QoS and its peer), recording every
    tick and every master arrival until SIGINT; then the records go to `out` (JSON)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from exo_ros.nodes import control_part, exo_controller
    from exo_ros.nodes.run import init_rclpy, make_executor
    from exo_ros.safety.process_exit import stop_on_signals

    class TracedController(exo_controller.ExoControllerNode):
        """Per tick (wall time, age at use or NaN, fallback active); per master sample
        (arrival wall time, header stamp)."""

        def __init__(self, **kwargs: Any) -> None:
            self.rec: dict[str, Any] = {k: [] for k in (
                "tick_t", "tick_age", "tick_fallback", "arrival_t", "arrival_stamp")}
            super().__init__(**kwargs)

        def _tick(self) -> None:
            super()._tick()
            runtime = self.runtime
            used = (runtime.master_stamped
                    and runtime.master.age(time.monotonic()) <= runtime.master_timeout)
            now = time.time()
            self.rec["tick_t"].append(now)
            self.rec["tick_age"].append(now - runtime.master.stamp if used else math.nan)
            self.rec["tick_fallback"].append(float(runtime.core.fallback_active))

        def _on_master(self, msg: Any) -> None:
            self.rec["arrival_t"].append(time.time())
            self.rec["arrival_stamp"].append(msg.header.stamp.sec
                                             + 1e-9 * msg.header.stamp.nanosec)
            super()._on_master(msg)

    init_rclpy(["bench"])
    shipped = control_part.MASTER_QOS
    other = (ReliabilityPolicy.BEST_EFFORT if shipped.reliability == ReliabilityPolicy.RELIABLE
             else ReliabilityPolicy.RELIABLE)
    nodes = {}
    for label, reliability in (("shipped", shipped.reliability), ("peer", other)):
        control_part.MASTER_QOS = QoSProfile(depth=shipped.depth, history=shipped.history,
                                               reliability=reliability)
        nodes[label] = TracedController(namespace=label, parameter_overrides=[
            Parameter("patient_file", value=str(PATIENT)), Parameter("rate_hz", value=rate),
            # the default ankle damping rings below ~61 Hz (the node refuses it); no leg here
            Parameter("gains.ankle.kd", value=0.3)])
        nodes[label].rec["reliability"] = reliability.name.lower()
    control_part.MASTER_QOS = shipped
    executor = make_executor(True, nodes["shipped"].context)
    for node in nodes.values():
        executor.add_node(node)
    print("slave: ready", flush=True)
    flowing = False
    with stop_on_signals() as stop:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
            if not flowing and all(len(n.rec["arrival_t"]) >= 50 for n in nodes.values()):
                flowing = True
                print("slave: master flowing", flush=True)
    out.write_text(json.dumps({label: node.rec for label, node in nodes.items()}))
    for node in nodes.values():
        node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ----- the orchestrator -------------------------------------------------------------------


def _netem_available() -> bool:
    res = subprocess.run(["unshare", "-n", "sh", "-c", "ip link add exo_nt0 type veth peer name "
                          "exo_nt1 && tc qdisc add dev exo_nt0 root netem delay 1ms"],
                         capture_output=True, check=False)
    return res.returncode == 0


def run_bench(args: argparse.Namespace) -> dict[str, Any]:
    """Both hosts, the phases, and the per-phase figures of both controllers."""
    from netns_pair import ADDRESSES, HostPair

    netem = _netem_available()
    # (condition, action, seconds): clean and impaired alternate, so that a change in the
    # machine's load (the guest shares the host) weighs on both alike.
    rounds = [("clean link", "clean", args.seconds)]
    if netem:
        rounds.append((f"netem {args.netem}", "netem", args.seconds))
    phases = rounds * args.rounds
    tail = " (netem)" if netem else ""
    phases += [(f"cable out {args.cut:g} s{tail}", "down", args.cut),
               (f"{args.after:g} s after the cable is back{tail}", "up", args.after)]
    pair = HostPair()
    procs: list[subprocess.Popen] = []
    # Not in /dev/shm: each host has its own.
    records = Path(tempfile.gettempdir()) / f"exo_bench_two_hosts_{os.getpid()}.json"
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               RCUTILS_COLORIZED_OUTPUT="0",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    marks: list[tuple[str, float, float]] = []
    try:
        slave = subprocess.Popen(pair.inside("b", [
            sys.executable, __file__, "--slave", str(records), "--rate", str(args.rate)],
            cwd=ROOT), env={**env, "ROS_STATIC_PEERS": ADDRESSES["a"]}, cwd=ROOT,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(slave)
        master = subprocess.Popen(pair.inside("a", [
            sys.executable, "-m", "exo_ros.nodes.master_leg", "--ros-args",
            "-p", f"patient_file:={PATIENT}", "-p", f"rate_hz:={args.master_rate}",
            "-p", "start_delay:=0.0"], cwd=ROOT), env={**env, "ROS_STATIC_PEERS": ADDRESSES["b"]},
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(master)
        said = []
        for line in slave.stdout:
            said.append(line)
            if "slave: master flowing" in line:
                break
        else:
            raise RuntimeError("no master samples reached host b:\n" + "".join(said[-30:]))
        # Keep draining host b's log (its warnings), so that a full pipe never blocks it.
        drain = threading.Thread(target=lambda: said.extend(slave.stdout), daemon=True)
        drain.start()
        time.sleep(args.settle)  # past the start-up
        for label, action, seconds in phases:
            if action == "netem":
                pair.netem(args.netem)
            elif action == "clean" and netem:
                pair.netem(None)
            elif action in ("down", "up"):
                pair.set_link(action == "up")
            t0 = time.time()
            time.sleep(seconds)
            marks.append((label, t0, time.time()))
        slave.send_signal(signal.SIGINT)
        slave.wait(120)
        drain.join(10)
        if slave.returncode != 0:
            raise RuntimeError(f"host b exited {slave.returncode}: {''.join(said[-30:])}")
        data = json.loads(records.read_text())
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        pair.close()
        records.unlink(missing_ok=True)
    return {"netem_available": netem, "rate_hz": args.rate, "master_rate_hz": args.master_rate,
            "master_timeout_s": 0.1,
            "rounds": args.rounds,
            "phases": [{"phase": label, "seconds": sum(t1 - t0 for t0, t1 in windows),
                        **{k: phase_figures(v, windows) for k, v in data.items()}}
                       for label, windows in _by_condition(marks).items()]}


def _by_condition(marks: list[tuple[str, float, float]]) -> dict[str, list[tuple[float, float]]]:
    out: dict[str, list[tuple[float, float]]] = {}
    for label, t0, t1 in marks:
        out.setdefault(label, []).append((t0, t1))
    return out


def _percentiles(values: np.ndarray) -> dict[str, float]:
    finite = values[np.isfinite(values)] * 1e3
    if not len(finite):
        return {"p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
    return {"p50_ms": float(np.percentile(finite, 50)), "p99_ms": float(np.percentile(finite, 99)),
            "max_ms": float(np.max(finite))}


def phase_figures(rec: dict[str, Any], windows: list[tuple[float, float]]) -> dict[str, Any]:
    """One controller's figures over the ticks and arrivals inside `windows` ([t0, t1) each)."""
    tt, at = np.array(rec["tick_t"]), np.array(rec["arrival_t"])
    all_fallback = np.array(rec["tick_fallback"]) > 0.5
    ticks = arrivals = entries = 0
    transport, ages, in_fallback, gaps = [], [], [], []
    for t0, t1 in windows:
        inside = (tt >= t0) & (tt < t1)
        fallback = all_fallback[inside]
        entries += int(np.count_nonzero(fallback[1:] & ~fallback[:-1]))
        if len(fallback) and fallback[0]:
            before = all_fallback[tt < t0]
            entries += int(not (len(before) and before[-1]))
        arrived = (at >= t0) & (at < t1)
        ticks += int(np.count_nonzero(inside))
        arrivals += int(np.count_nonzero(arrived))
        transport.append(at[arrived] - np.array(rec["arrival_stamp"])[arrived])
        ages.append(np.array(rec["tick_age"])[inside])
        in_fallback.append(fallback)
        gaps.append(np.diff(np.concatenate(([t0], at[arrived], [t1]))))
    seconds = sum(t1 - t0 for t0, t1 in windows)
    fallback = np.concatenate(in_fallback)
    return {"reliability": rec["reliability"], "ticks": ticks, "tick_rate_hz": ticks / seconds,
            "samples_per_s": arrivals / seconds,
            "transport": _percentiles(np.concatenate(transport)),
            "age_at_use": _percentiles(np.concatenate(ages)),
            "longest_gap_ms": float(np.max(np.concatenate(gaps)) * 1e3),
            "fallbacks": entries,
            "fallback_share": float(np.mean(fallback)) if len(fallback) else math.nan}


def markdown(result: dict[str, Any]) -> str:
    """The table of bench/README.md."""
    def ms(x: float) -> str:
        return "n/a" if not math.isfinite(x) else f"{x:.1f}"

    lines = [f"controller {result['rate_hz']:g} Hz, master_leg {result['master_rate_hz']:g} Hz, "
             f"master_timeout {result['master_timeout_s']:g} s, {result['rounds']} rounds"
             + ("" if result["netem_available"] else "; no sch_netem in this kernel: the "
                "impaired phases need --vm"), "",
             "| phase | subscription | ticks/s | samples/s | transport p50 / p99 / max (ms) "
             "| age at use p50 / p99 / max (ms) | longest gap (ms) | fallbacks | in fallback |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for phase in result["phases"]:
        for key in ("shipped", "peer"):
            f = phase[key]
            tr, age = f["transport"], f["age_at_use"]
            lines.append(
                f"| {phase['phase']} | {f['reliability']}{' (shipped)' if key == 'shipped' else ''}"
                f" | {f['tick_rate_hz']:.0f} | {f['samples_per_s']:.0f} "
                f"| {ms(tr['p50_ms'])} / {ms(tr['p99_ms'])} / {ms(tr['max_ms'])} "
                f"| {ms(age['p50_ms'])} / {ms(age['p99_ms'])} / {ms(age['max_ms'])} "
                f"| {f['longest_gap_ms']:.0f} | {f['fallbacks']} "
                f"| {100 * f['fallback_share']:.1f} % |")
    return "\n".join(lines)


def run_in_vm(argv: list[str], timeout: float) -> int:
    """This bench again inside the qemu guest (veth + sch_netem loaded), through in-netns."""
    sys.path.insert(0, str(ROOT / "test" / "vm"))
    import exo_vm

    inner = [str(ROOT / "scripts" / "in-netns.sh"), sys.executable, __file__,
             *[a for a in argv if a != "--vm"]]
    res = exo_vm.run_in_vm(" ".join(inner), timeout, cwd=str(ROOT), echo=sys.stdout,
                           env=exo_vm.venv_env(OPENBLAS_NUM_THREADS="1"),
                           extra_modules=exo_vm.NETEM_MODULES)
    print(f"[exo_vm] exit {res.returncode}, boot {res.boot_seconds:.1f} s", file=sys.stderr)
    return res.returncode


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vm", action="store_true", help="run in the qemu guest (has sch_netem)")
    p.add_argument("--netem", default=DEFAULT_NETEM, help=f"tc netem spec ({DEFAULT_NETEM})")
    p.add_argument("--seconds", type=float, default=20.0,
                   help="each clean and each impaired phase, s")
    p.add_argument("--rounds", type=int, default=3,
                   help="clean and impaired phases alternate this many times")
    p.add_argument("--cut", type=float, default=2.0, help="cable out, s")
    p.add_argument("--after", type=float, default=10.0, help="after the cable is back, s")
    p.add_argument("--settle", type=float, default=5.0,
                   help="from the first master samples on host b to the first phase, s")
    p.add_argument("--rate", type=float, default=50.0, help="controller rate, Hz")
    p.add_argument("--master-rate", type=float, default=50.0, help="master_leg rate, Hz")
    p.add_argument("--domain", type=int, default=61, help="ROS_DOMAIN_ID of the run")
    p.add_argument("--json", action="store_true", help="JSON instead of the Markdown table")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: one round of 5 s phases, 3 s after the cable")
    p.add_argument("--timeout", type=float, default=1500.0, help="--vm: boot + bench, s")
    p.add_argument("--slave", type=Path, help=argparse.SUPPRESS)  # host b's process
    args = p.parse_args(argv)
    if args.quick:
        args.seconds, args.rounds, args.after, args.settle = 5.0, 1, 3.0, 2.0
    if args.slave is not None:
        return run_slave(args.slave, args.rate)
    if args.vm:
        return run_in_vm(argv, args.timeout)
    if os.environ.get("EXO_IN_NETNS") != "1":
        print("bench_two_hosts: run it through scripts/in-netns.sh (or with --vm)",
              file=sys.stderr)
        return 2
    result = run_bench(args)
    print(json.dumps(result, indent=1) if args.json else markdown(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
