"""Guest session: sim_plant + can_driver on socketcan/vcan0, then exo_can against the plant.

Runs inside the qemu guest (``python test/vm/guest_can_session.py OUTDIR``). One boot covers:
the hanging leg and an effort step (with ``exo_can monitor`` decoding the live bus), kernel id
filters (foreign flood vs. wrong-DLC frames on id 0), link down/up with recovery through
~/reset and through the lifecycle, a real ENOBUFS (zero-length pfifo qdisc on vcan0), SIGINT
shutdown, then exo_can scan/zero with the driver stopped. ``candump -L`` records the driver's
whole run; the capture is copied to OUTDIR for the host to decode. Prints one
``EXO_RESULT {json}`` line; exit status 1 if a check failed.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from guest_lib import (
    BUS,
    SHM,
    Heartbeat,
    Probe,
    Proc,
    Session,
    cpu_fraction,
    diag_values,
    log,
    longest_silence,
    run,
)
from guest_lib import wait_for as wait

BUS_STATUS = "can_driver: bus"
# Low rates and the watchdogs at their most generous (1 s): the emulated guest on a shared
# host stalls for hundreds of ms; watchdog timing is unit-tested on the host.
REPLY_TIMEOUT = 1.0  # s, can_driver's reply_timeout (and command_timeout)
DRIVER_ARGS = [*BUS, "-p", "rate_hz:=25.0", "-p", f"reply_timeout:={REPLY_TIMEOUT}",
               "-p", f"command_timeout:={REPLY_TIMEOUT}", "-p", "startup_timeout:=2.0",
               "-p", "diagnostics_rate_hz:=2.0"]
PLANT_ARGS = [*BUS, "-p", "rate_hz:=100.0", "-p", "publish_rate_hz:=10.0"]
EFFORT = -4.0  # knee extension torque, N·m (gravity about the hanging knee is ~9 N·m at 90°)
#: The default rest pose (sim_plant's plant.initial_*): shank hanging, the relaxed foot on its
#: passive plantarflexion stop (−42°), sagging a little into it: about −43°.
ANKLE_REST = math.radians(-43.0)
VCAN = ["--interface", "socketcan", "--channel", "vcan0"]
RUNNER = Path(__file__).with_name("guest_exo_can_runner.py")
RUNNER_READY, RUNNER_GO = SHM / "runner_ready", SHM / "runner_go"
#: exo_can with the driver stopped: scan, zero id 1, wait out the silence, scan again.
SCAN = ["scan", *VCAN, "--timeout", "1.0"]  # per-frame reply timeout: the plant may lag
RUNNER_PLAN = [[*SCAN, "--ids", "1-4"], ["zero", *VCAN, "--id", "1", "--yes"],
               {"sleep": 1.5}, [*SCAN, "--ids", "1-2"]]


class Commander:
    """Publishes /slave/joint_commands (knee, ankle effort) at ~20 Hz while an effort is set."""

    def __init__(self, probe: Probe) -> None:
        from sensor_msgs.msg import JointState

        self._msg_type = JointState
        self.pub = probe.publisher("/slave/joint_commands", JointState)
        self._clock = probe.node.get_clock()  # the driver refuses unstamped commands
        self.effort: tuple[float, float] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            effort = self.effort
            if effort is not None:
                msg = self._msg_type()
                msg.header.stamp = self._clock.now().to_msg()
                msg.name = ["knee", "ankle"]
                msg.effort = [float(effort[0]), float(effort[1])]
                self.pub.publish(msg)

    def close(self) -> None:
        """Stop publishing."""
        self._stop.set()
        self._thread.join(2)


class Rig:
    """The processes, the probe and readers of what they publish."""

    def __init__(self, session: Session) -> None:
        self.s = session
        self.procs: list[Proc] = []
        self.tools: dict[str, Proc] = {}
        # Processes first, the driver as soon as the plant is on the bus: their start-up
        # overlaps the probe's (imports take tens of seconds in the guest).
        self.candump = self.add(Proc("candump", ["candump", "-L", "-D", "vcan0"],
                                     split_stderr=True))
        self.plant = self.add(Proc.node("sim_plant", PLANT_ARGS))
        up = wait(lambda: "sim_plant on socketcan:vcan0" in self.plant.output(), 300)
        session.check("plant_starts", bool(up), log=self.plant.output()[-1500:])
        self.mark("driver_start")
        self.driver_started = time.monotonic()
        self.driver = self.add(Proc.node("can_driver", DRIVER_ARGS))
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        self.heartbeat = Heartbeat()
        self.probe = Probe()
        for topic in ("/slave/joint_states", "/sim/joint_states"):
            self.probe.subscribe(topic, JointState)
        self.probe.subscribe("/diagnostics", DiagnosticArray)
        self.cmd = Commander(self.probe)

    def add(self, proc: Proc) -> Proc:
        self.procs.append(proc)
        return proc

    def mark(self, name: str) -> None:
        """Wall-clock marker (candump -L timestamps are wall-clock) for the host's decode."""
        self.s.data.setdefault("marks", {})[name] = time.time()

    def sim(self, since: float = -math.inf) -> dict[str, tuple[float, float]] | None:
        """Latest true (position, effort) per joint from /sim/joint_states."""
        msgs = self.probe.received("/sim/joint_states", since)
        if not msgs:
            return None
        m = msgs[-1]
        return {n: (m.position[i], m.effort[i]) for i, n in enumerate(m.name)}

    def knee_effort(self, fresh_s: float = 3.0) -> float | None:
        """The plant's true knee torque: the latest /sim/joint_states of the last ``fresh_s``
        (waits up to 20 s for one: the plant may stall in the guest)."""
        s = wait(lambda: self.sim(time.monotonic() - fresh_s), 20)
        return None if s is None else s["knee"][1]

    def slave(self, since: float = -math.inf) -> dict[str, float] | None:
        """Latest measured position per joint from /slave/joint_states (a message carries only
        the joints with a fresh reply, so joints are merged over the recent messages)."""
        out: dict[str, float] = {}
        for m in self.probe.received("/slave/joint_states", since)[-20:]:
            out.update({n: m.position[i] for i, n in enumerate(m.name)})
        return out if len(out) == 2 else None

    def slave_knees(self, since: float) -> list[float]:
        """Every measured knee position since ``since``."""
        return [m.position[list(m.name).index("knee")]
                for m in self.probe.received("/slave/joint_states", since) if "knee" in m.name]

    def status(self, name: str, since: float) -> dict[str, str] | None:
        """Latest diagnostic status ``name`` received after ``since``."""
        for arr in reversed(self.probe.received("/diagnostics", since)):
            values = diag_values(arr, name)
            if values is not None:
                return values
        return None

    def wait_bus(self, predicate: Any, timeout: float) -> dict[str, str] | None:
        """A fresh driver bus status that satisfies ``predicate`` (None after ``timeout``)."""

        def ok() -> dict[str, str] | None:
            values = self.status(BUS_STATUS, time.monotonic() - 1.5)
            return values if values is not None and predicate(values) else None

        return wait(ok, timeout)

    def fresh(self, name: str = BUS_STATUS, timeout: float = 30.0) -> dict[str, str] | None:
        """The first status ``name`` published after now."""
        t = time.monotonic()
        return wait(lambda: self.status(name, t), timeout)

    def effort_near(self, target: float, tol: float, timeout: float) -> float | None:
        """Wait until the plant's true knee torque is within ``tol`` of ``target``."""
        got = wait(lambda: (e := self.knee_effort()) is not None and abs(e - target) <= tol
                   and [e], timeout)
        return None if got is None else got[0]


    def fault_window(self) -> tuple[float, float] | None:
        """(start, end) monotonic of where the present fault arose: from the driver's last
        enabled bus status (less one reply_timeout: the silence that trips it starts earlier,
        but not before that enabled run began) to its first non-enabled status after it."""
        seen = [(t, v["state"] == "enabled") for t, arr in self.probe.timed("/diagnostics")
                if (v := diag_values(arr, BUS_STATUS)) is not None]
        last = max((k for k, (_, enabled) in enumerate(seen) if enabled), default=None)
        if last is None or last + 1 >= len(seen):
            return None
        first = last
        while first > 0 and seen[first - 1][1]:
            first -= 1
        return max(seen[last][0] - REPLY_TIMEOUT, seen[first][0]), seen[last + 1][0]

    def stalls(self, since: float, until: float) -> dict[str, float]:
        """The longest silence (s) overlapping [since, until] of the plant (/sim/joint_states,
        10 Hz), of the driver (/slave/joint_states, 25 Hz) and of this process (Heartbeat)."""
        out = {topic: longest_silence([t for t, _ in self.probe.timed(topic)], since, until)
               for topic in ("/sim/joint_states", "/slave/joint_states")}
        out["guest"] = max((b - a for a, b in self.heartbeat.gaps if b > since and a < until),
                           default=0.0)
        return {k: round(v, 3) for k, v in out.items()}

    def ensure_enabled(self, where: str) -> None:
        """Before a phase that needs torque: a fault nobody provoked is recorded (with the
        driver's bus status and the longest stall measured where it arose) and cleared
        through ~/reset, so one stall does not fail the rest. The host excuses it only if it
        was a REPLY_TIMEOUT during a stall at least as long as reply_timeout.
        """
        from std_srvs.srv import Trigger

        values = self.fresh()
        if values is None or values["state"] == "enabled":
            return
        self.mark(f"unprovoked_fault_{where}")
        window = self.fault_window()
        stalls = self.stalls(*window) if window is not None else {}
        res = self.probe.call("/can_driver/reset", Trigger, Trigger.Request())
        self.s.data.setdefault("unprovoked_faults", []).append(
            {"before": where, "bus": values, "reset": None if res is None else res.success,
             "window_s": None if window is None else [round(t - self.s.t0, 2) for t in window],
             "stalls_s": stalls, "stall_s": max(stalls.values(), default=None)})
        self.wait_bus(lambda v: v["state"] == "enabled", 30)


# ----- phases -------------------------------------------------------------------------------

def phase_start(r: Rig) -> None:
    s = r.s
    states = wait(lambda: r.slave(r.driver_started), 300)
    s.data["driver_start_to_states_s"] = round(time.monotonic() - r.driver_started, 1)
    state = r.probe.lifecycle_state("can_driver")
    s.check("driver_active", state == "active" and states is not None, state=state,
            log=r.driver.output()[-1500:])
    wait(lambda: r.sim(), 60)
    time.sleep(1.0)  # a few cycles with zero torque: the leg at rest
    slave, sim = r.slave(), r.sim()
    ok = slave is not None and abs(slave["knee"] - math.pi / 2) < 0.2 and abs(
        slave["ankle"] - ANKLE_REST) < math.radians(10)
    s.check("hanging_leg", ok, slave=slave, sim=sim)
    s.check("slave_matches_plant", slave is not None and sim is not None and all(
        abs(slave[j] - sim[j][0]) < 0.05 for j in ("knee", "ankle")), slave=slave, sim=sim)
    s.data["bus_after_start"] = r.fresh()


def phase_effort(r: Rig) -> None:
    """A constant knee effort; exo_can monitor decodes the bus meanwhile."""
    s = r.s
    r.ensure_enabled("effort")
    monitor = r.add(Proc("monitor", [sys.executable, "-m", "exo_ros.cli.exo_can", "monitor",
                                     *VCAN, "--duration", "2", "--json"], split_stderr=True))
    before = r.slave()["knee"]
    r.cmd.effort = (EFFORT, 0.0)
    t = time.monotonic()
    time.sleep(4.0)
    knees = r.slave_knees(t)
    s.check("effort_moves_knee", bool(knees) and min(knees) < before - 0.15,
            before=before, min_knee=min(knees, default=None), samples=len(knees))
    effort = r.effort_near(EFFORT, 0.5, 10)
    s.check("plant_torque_follows_command", effort is not None, plant_knee_effort=effort)
    s.data["cpu_driver_healthy"] = round(cpu_fraction(r.driver, 3.0), 3)
    s.data["cpu_plant_healthy"] = round(cpu_fraction(r.plant, 3.0), 3)
    rc = monitor.proc.wait(300)  # keep commanding until monitor is done
    r.cmd.effort = None
    r.ensure_enabled("command_timeout")
    frames = [json.loads(ln) for ln in monitor.output().splitlines() if ln.startswith("{")]
    cmds = [f for f in frames if f["kind"] == "command"]
    replies = {f["motor_id"] for f in frames if f["kind"] == "reply"}
    knee_tff = [f["t_ff"] for f in cmds if f["motor_id"] == 1]
    s.check("monitor_decodes_live_bus", rc == 0 and {f["motor_id"] for f in cmds} == {1, 2}
            and replies == {1, 2} and any(abs(t - EFFORT) < 0.1 for t in knee_tff),
            rc=rc, frames=len(frames), commands=len(cmds), replies=sorted(replies),
            knee_t_ff=sorted(set(knee_tff))[:5], summary=monitor.err_path.read_text()[-300:])
    stale = r.wait_bus(lambda v: v["state"] == "enabled" and v["level"] == "1", 30)
    s.check("command_timeout_warns", stale is not None, bus=stale)
    zero = r.effort_near(0.0, 0.05, 20)
    s.check("stale_command_zero_torque", zero is not None, effort=r.knee_effort())


def phase_filters(r: Rig) -> None:
    """Foreign frames are dropped by the kernel; wrong-DLC frames on id 0 are counted."""
    s = r.s
    r.ensure_enabled("filters")
    fil = Path("/proc/net/can/rcvlist_fil").read_text()
    s.data["rcvlist_fil"] = fil
    rows = [ln.split() for ln in fil.splitlines() if ln.strip().startswith("vcan0")]
    # Both reply forms of both motors (AkMitProtocol.can_filters): standard ids 0 (the CAN
    # master), 1, 2 (driver ids) and extended V3 replies (0x29 << 8) | id; the EFF flag
    # (0x80000000) tells the two kinds apart in rcvlist_fil.
    standard = sorted(int(row[1], 16) for row in rows if not int(row[1], 16) & 0x80000000)
    extended = sorted(int(row[1], 16) & 0x1FFFFFFF for row in rows
                      if int(row[1], 16) & 0x80000000)
    masks = {row[2].upper() for row in rows}
    s.check("kernel_filters_installed", standard == [0, 1, 2]
            and extended == [(0x29 << 8) | 1, (0x29 << 8) | 2] and len(masks) == 2,
            standard=standard, extended=[hex(i) for i in extended], masks=sorted(masks))
    before = r.fresh()
    rx_before = _kernel_rx_frames()
    r.mark("flood_start")
    std = run(["cangen", "vcan0", "-I", "123", "-L", "8", "-D", "i", "-g", "2", "-n", "2000"])
    ext = run(["cangen", "vcan0", "-e", "-I", "1ABCDE00", "-L", "8", "-g", "2", "-n", "500"])
    r.mark("flood_end")
    time.sleep(1.0)
    after = r.fresh()
    rx = _kernel_rx_frames() - rx_before  # the flood plus our own traffic meanwhile
    s.check("flood_on_the_wire", std.returncode == 0 and ext.returncode == 0 and rx >= 2500,
            cangen=[std.returncode, ext.returncode, std.stderr, ext.stderr],
            kernel_rx_frames=rx)
    # (the plant, without filters, parses the whole flood in Python: it may answer late)
    s.check("flood_never_reaches_driver", before is not None and after is not None
            and before["foreign_frames"] == after["foreign_frames"],
            before=before and before["foreign_frames"], after=after and after["foreign_frames"],
            state=after and after["state"], fault=after and after["fault"])
    bad = run(["cangen", "vcan0", "-I", "0", "-L", "3", "-D", "010203", "-g", "2", "-n", "50"])
    base = int(after["foreign_frames"]) if after else None

    def counted_delta() -> int | None:
        values = r.fresh(timeout=5.0)
        return None if values is None or base is None else int(values["foreign_frames"]) - base

    # The count is read from the driver's diagnostics, which an emulated guest publishes (and
    # the probe receives) late: wait for all 50, then a later status must still say 50
    # exactly (a frame lost or counted twice fails either way).
    reached = wait(lambda: (d := counted_delta()) is not None and d >= 50 and [d], 20.0)
    delta = counted_delta() if reached else None
    s.check("wrong_dlc_on_id0_counted", bad.returncode == 0 and reached == [50] and delta == 50,
            reached=reached, delta=delta, cangen=bad.stderr)


def _kernel_rx_frames() -> int:
    """Frames the CAN core received on all interfaces (/proc/net/can/stats, RXF)."""
    for line in Path("/proc/net/can/stats").read_text().splitlines():
        if "(RXF)" in line:
            return int(line.split()[0])
    raise RuntimeError("no RXF line in /proc/net/can/stats")


def _fault(values: dict[str, str]) -> bool:
    return values["state"] == "fault" and values["level"] == "2"


def _recovered(r: Rig, how: str) -> None:
    """After a recovery: the bus status says enabled and the commanded torque is back."""
    ok = r.wait_bus(lambda v: v["state"] == "enabled" and v["fault"] == "none", 30)
    effort = r.effort_near(EFFORT, 0.5, 30)
    r.s.check(f"recovered_by_{how}", ok is not None and effort is not None, bus=ok,
              plant_knee_effort=r.knee_effort())


def _down_then_up(r: Rig, tag: str) -> None:
    """Link down → fault (alive; CPU measured); link up → still faulted at zero torque."""
    s = r.s
    r.mark(f"{tag}_down")
    down = run(["ip", "link", "set", "vcan0", "down"])
    fault = r.wait_bus(_fault, 30)
    s.check(f"{tag}_link_down_faults", down.returncode == 0 and fault is not None, bus=fault)
    s.check(f"{tag}_driver_alive_while_down", r.driver.running())
    if tag == "first":
        s.data["cpu_driver_link_down"] = round(cpu_fraction(r.driver, 3.0), 3)
        s.data["bus_link_down"] = r.fresh()
    run(["ip", "link", "set", "vcan0", "up"])
    r.mark(f"{tag}_up")
    time.sleep(3.0)
    still = r.fresh()
    effort = r.knee_effort()
    r.mark(f"{tag}_up_checked")
    s.check(f"{tag}_no_self_recovery", still is not None and _fault(still) and effort is not None
            and abs(effort) < 0.05 and r.driver.running(), bus=still, plant_knee_effort=effort)


def phase_link(r: Rig) -> None:
    """vcan0 down/up twice: recovery through ~/reset, then through deactivate/activate."""
    from std_srvs.srv import Trigger

    s = r.s
    # exo_can processes that need no bus yet: their imports overlap these phases' waits
    r.tools["runner"] = r.add(Proc("exo_can_runner", [
        sys.executable, str(RUNNER), str(RUNNER_READY), str(RUNNER_GO), json.dumps(RUNNER_PLAN)],
        split_stderr=True, nice=10))
    r.tools["can0"] = r.add(Proc("scan_can0", [
        sys.executable, "-m", "exo_ros.cli.exo_can", "scan", "--channel", "can0"],
        split_stderr=True, nice=10))
    r.ensure_enabled("link")
    r.cmd.effort = (EFFORT, 0.0)
    r.effort_near(EFFORT, 0.5, 30)
    _down_then_up(r, "first")
    r.mark("reset_request")
    res = r.probe.call("/can_driver/reset", Trigger, Trigger.Request())
    r.mark("reset_called")
    s.check("reset_service_succeeds", res is not None and res.success,
            message=None if res is None else res.message)
    _recovered(r, "reset")
    r.ensure_enabled("second_link")
    _down_then_up(r, "second")
    deact = r.probe.lifecycle("can_driver", "deactivate")
    act = r.probe.lifecycle("can_driver", "activate")
    r.mark("lifecycle_reactivated")
    s.check("lifecycle_transitions_succeed", deact and act, deactivate=deact, activate=act)
    _recovered(r, "lifecycle")


def phase_enobufs(r: Rig) -> None:
    """A zero-length pfifo qdisc: every send on vcan0 fails in the kernel with ENOBUFS."""
    from std_srvs.srv import Trigger

    s = r.s
    r.ensure_enabled("enobufs")
    r.mark("enobufs_start")
    qdisc = run(["tc", "qdisc", "add", "dev", "vcan0", "root", "pfifo", "limit", "0"])
    probe = run(["cansend", "vcan0", "123#11"])
    fault = r.wait_bus(_fault, 30)
    s.check("enobufs_is_a_bus_fault", qdisc.returncode == 0 and fault is not None
            and fault["fault"] == "BUS_ERROR" and "ENOBUFS" in fault["message"]
            and int(fault["send_errors"]) > 0 and r.driver.running(),
            bus=fault, tc=qdisc.stderr, cansend=probe.stderr.strip())
    s.check("enobufs_no_traceback", "Traceback" not in r.driver.output())
    run(["tc", "qdisc", "del", "dev", "vcan0", "root"])
    r.mark("enobufs_end")
    time.sleep(1.0)
    still = r.fresh()
    s.check("enobufs_no_self_recovery", still is not None and _fault(still), bus=still)
    r.mark("enobufs_reset_request")
    res = r.probe.call("/can_driver/reset", Trigger, Trigger.Request())
    r.mark("enobufs_reset")
    s.check("enobufs_reset_succeeds", res is not None and res.success,
            message=None if res is None else res.message)
    _recovered(r, "reset_after_enobufs")


def phase_shutdown(r: Rig) -> None:
    """SIGINT to the driver: clean exit; the capture ends and goes to the host."""
    s = r.s
    r.cmd.effort = None
    time.sleep(1.0)
    r.mark("sigint")
    rc = r.driver.stop(signal.SIGINT, 120)
    r.mark("driver_exited")
    out = r.driver.output()
    s.check("driver_sigint_clean_exit", rc == 0 and "Traceback" not in out, rc=rc,
            log=out[-1500:])
    tail = out[out.rfind("fault cleared"):] if "fault cleared" in out else out
    s.data["sigint_log_tail"] = tail[-3000:]
    time.sleep(1.0)
    r.candump.stop(signal.SIGINT, 30)
    shutil.copy(r.candump.log_path, Path(s.data["outdir"]) / "candump.log")
    s.data["candump_stderr"] = r.candump.err_path.read_text()[-500:]
    effort = r.effort_near(0.0, 0.05, 20)
    s.check("plant_idle_after_shutdown", effort is not None, effort=r.knee_effort())
    # exo_can compares positions over several seconds: let the (lightly damped) leg come to rest
    rest = wait(lambda: (m := r.probe.received("/sim/joint_states", time.monotonic() - 2.0))
                and all(abs(v) < 0.005 for msg in m for v in msg.velocity), 120, poll=0.5)
    s.check("leg_at_rest_before_exo_can", bool(rest), sim=r.sim())


def _scan_rows(stdout: str) -> dict[int, float]:
    """Motor id -> position (rad) from the scan table."""
    rows = {}
    for line in stdout.splitlines():
        parts = line.split()
        if len(parts) > 4 and parts[0].isdigit() and parts[4] == "rad":
            rows[int(parts[0])] = float(parts[3])
    return rows


def phase_exo_can(r: Rig) -> None:
    """exo_can against the plant's emulated motors, can_driver stopped."""
    s = r.s
    runner = r.tools["runner"]
    wait(RUNNER_READY.exists, 300)
    sim = r.sim()
    RUNNER_GO.touch()
    runner.proc.wait(300)
    results = [json.loads(ln) for ln in runner.output().splitlines() if ln.startswith("{")]
    if len(results) != 3:
        s.check("exo_can_runner", False, out=runner.output()[-2000:],
                err=runner.err_path.read_text()[-2000:])
        return
    scan, zero, rescan = results
    rows = _scan_rows(scan["stdout"])
    s.check("scan_finds_1_and_2", scan["rc"] == 0 and sorted(rows) == [1, 2]
            and abs(rows[1] - sim["knee"][0]) < 0.05 and abs(rows[2] - sim["ankle"][0]) < 0.05
            and "no reply: 3-4" in scan["stdout"], scan=scan, sim=sim)
    after = _scan_rows(rescan["stdout"])
    true_after = r.sim()
    s.check("zero_sets_id1_to_0", zero["rc"] == 0 and rescan["rc"] == 0
            and abs(after.get(1, math.inf)) < 0.02
            and abs(after.get(2, math.inf) - rows.get(2, math.inf)) < 0.05
            and abs(true_after["knee"][0] - sim["knee"][0]) < 0.05,
            zero=zero, rows=after, true_knee=[sim["knee"][0], true_after["knee"][0]])
    bad = r.tools["can0"]
    rc = bad.proc.wait(300)
    s.data["scan_can0"] = {"rc": rc, "stdout": bad.output(),
                           "stderr": bad.err_path.read_text().splitlines()}


def main() -> int:
    session = Session()
    session.data["outdir"] = sys.argv[1] if len(sys.argv) > 1 else str(SHM)
    session.data["reply_timeout_s"] = REPLY_TIMEOUT
    try:
        rig = Rig(session)
    except Exception:
        session.check("setup", False, error=traceback.format_exc()[-3000:])
        return session.finish()
    steps = [("start", phase_start), ("effort", phase_effort), ("filters", phase_filters),
             ("link", phase_link), ("enobufs", phase_enobufs), ("shutdown", phase_shutdown),
             ("exo_can", phase_exo_can)]
    for name, body in steps:
        session.phase(name, lambda body=body: body(rig))
        if name == "start" and not session.checks.get("driver_active", {}).get("ok"):
            break
    rig.cmd.close()
    rig.heartbeat.close()
    session.data["guest_stalls_s"] = sorted((round(b - a, 3) for a, b in rig.heartbeat.gaps),
                                            reverse=True)[:10]
    session.data["driver_errors"] = [ln for ln in rig.driver.output().splitlines()
                                     if "FAULT" in ln or "ERROR" in ln][:20]
    for proc in rig.procs:  # every log next to the capture, for diagnosis on the host
        with contextlib.suppress(OSError):
            shutil.copy(proc.log_path, Path(session.data["outdir"]) / proc.log_path.name)
    rc = session.finish(rig.procs, Path(session.data["outdir"]) / "result.json")
    rig.probe.close()
    log(f"session done, rc {rc}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
