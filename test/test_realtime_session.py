"""A loaded real-time session with the production watchdogs latches no fault.

The composed form as launch/hardware.launch.py runs it: exo_slave (controller and driver in one
1 kHz loop) and master_leg with `realtime.*` on (SCHED_FIFO, locked memory, frozen GC) and every
watchdog at its node default (reply 20 ms, slave state 50 ms, master 0.1 s); sim_plant stands in
for the motors, real-time too and above the loop, as the motors' own controller would be. Once
the slave follows the master, busy processes keep every core loaded (three per core: the load
of a shared or busy host), and the session must go on as if they were not there: no fault
latched, no fallback to hold, every command within the patient's limits.

This is the functional half of the real-time requirement; the times (ticks per second, period
percentiles, master → frame latency) are measured by bench/bench_control.py `--load` against
the same session without real-time scheduling (bench/README.md), never asserted here. Needs
SCHED_FIFO, which the suite has as root; the nodes say so in their log and the test checks
every thread's policy. Runs in an isolated network namespace, like every process test.

sim_plant shares the host, which real motors do not: a failed run is run once more (reported)
only when the plant's own loop was held off as long as the reply watchdog in it, as its
`tick_gap_max_ms` diagnostics report.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rosproc import (
    PATIENTS,
    BusyLoad,
    NodeProcess,
    Probe,
    fresh_domain,
    fresh_group,
    needs_netns,
    report_rerun,
    thread_policies,
    wait_for,
)
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from exo_ros.nodes.can_driver import driver_params
from exo_ros.nodes.qos import ESTOP_QOS
from exo_ros.patient import load_patient_file

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

PATIENT_FILE = PATIENTS / "subject2_65kg_170cm.yaml"
LIMITS = load_patient_file(PATIENT_FILE).limits
RATE_HZ = 1000.0
#: SCHED_FIFO priorities as launch/hardware.launch.py gives them, the plant (the motors) above.
PRIORITY = {"plant": 85, "slave": 80, "master": 75}
LOADED_S = 10.0
#: Busy processes per core. Without `realtime.priority` the same session latched RANGE or
#: TRACKING in both runs at 3 per core on the 2-core test machine (a stall leaves the leg
#: open-loop), in neither of two at 1 per core (the scheduler favours a task that sleeps), and
#: not in the one run at 6 per core: a load that can break a normal loop, not one that always does.
#: The thread-policy checks are what fail for certain when real-time is not applied.
LOAD_PER_CORE = 3
CONTROL, BUS = "exo_controller: control", "can_driver: bus"
#: can_driver's reply watchdog at its node default (20 ms), which the session runs with.
REPLY_TIMEOUT = next(p.default for p in driver_params(("knee", "ankle"))
                     if p.name == "reply_timeout")


def realtime(node: str) -> list[str]:
    return ["-p", f"realtime.priority:={PRIORITY[node]}", "-p", "realtime.lock_memory:=true",
            "-p", "realtime.gc:=freeze"]


def values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def policies(proc: NodeProcess) -> set[tuple[int, int]]:
    """{(policy, priority)} over the threads of a node's process."""
    return set(thread_policies(proc.pid).values())


@contextlib.contextmanager
def realtime_session(tmp_path: Path) -> Iterator[tuple[Probe, dict[str, NodeProcess]]]:
    """The three nodes, real-time, on a fresh domain and bus; the probe sees their topics."""
    tmp_path.mkdir()
    domain = fresh_domain()
    patient = ["-p", f"patient_file:={PATIENT_FILE}"]
    bus = [*patient, "-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={fresh_group()}"]
    probe = Probe(domain)
    for topic in ("/slave/joint_states", "/slave/joint_commands"):
        probe.subscribe(topic, JointState)
    probe.subscribe("/diagnostics", DiagnosticArray)
    probe.publisher("/estop", Bool, ESTOP_QOS).publish(Bool(data=False))
    procs = {
        "plant": NodeProcess("exo_ros.nodes.sim_plant", [
            *bus, "-p", f"rate_hz:={RATE_HZ}", *realtime("plant")], domain, tmp_path),
        "slave": NodeProcess("exo_ros.nodes.exo_slave", [
            *bus, "-p", f"rate_hz:={RATE_HZ}", "-p", "diagnostics_rate_hz:=10.0",
            *realtime("slave")], domain, tmp_path),
        "master": NodeProcess("exo_ros.nodes.master_leg", [
            *patient, "-p", "exercise:=knee_sine_20deg_0p5hz", "-p", "start_delay:=1.0",
            "-p", f"rate_hz:={RATE_HZ}", *realtime("master")], domain, tmp_path),
    }
    try:
        yield probe, procs
    finally:
        codes = {name: procs[name].stop() for name in ("slave", "master", "plant")}
        probe.close()
        assert codes == {"slave": 0, "master": 0, "plant": 0}, codes


def check_a_loaded_session(probe: Probe, procs: dict[str, NodeProcess]) -> None:
    """Follow, then load every core: no fault, no fallback, every command within limits."""

    def following():
        st = probe.status(CONTROL, time.monotonic() - 0.3)
        return st is not None and values(st)["mode"] == "follow" and (
            values(st)["engage"] == "1.00")

    try:
        wait_for(following, 60, "exo_slave following the master")
    except BaseException:
        print("\n".join(f"--- {n}\n{p.log()[-2000:]}" for n, p in procs.items()))
        raise
    for name, proc in procs.items():
        assert policies(proc) == {(os.SCHED_FIFO, PRIORITY[name])}, (name, proc.log()[-2000:])

    load = BusyLoad(LOAD_PER_CORE * (os.cpu_count() or 2))
    try:
        start = time.monotonic()
        time.sleep(LOADED_S)
        end = time.monotonic()
        # Every process still has what it asked for while loaded, and the load ran.
        for name, proc in procs.items():
            assert policies(proc) == {(os.SCHED_FIFO, PRIORITY[name])}, name
        assert load.running()
    finally:
        load.stop()
    time.sleep(0.5)  # the window's last diagnostics on their way
    seen = [st for arr in probe.received("/diagnostics", since=start)
            for st in arr.status if st.name in (CONTROL, BUS)]
    control = [values(st) for st in seen if st.name == CONTROL]
    driver = [values(st) for st in seen if st.name == BUS]
    print(f"{len(control)} control and {len(driver)} bus reports over {end - start:.1f} s loaded")
    assert len(control) >= 10 and len(driver) >= 10, (len(control), len(driver))
    assert {v["faults"] for v in control} == {"none"}, [st.message for st in seen]
    assert {v["fault"] for v in driver} == {"none"}, [st.message for st in seen]
    assert {v["mode"] for v in control} == {"follow"}, [st.message for st in seen]
    assert probe.lifecycle_state("exo_slave") == "active"
    commands = probe.received("/slave/joint_commands", since=start, until=end)
    assert commands, "no command while loaded"
    assert all(math.isfinite(e) and abs(e) <= LIMITS[j].max_effort
               for c in commands for j, e in zip(c.name, c.effort, strict=True))


def plant_hold_offs(probe: Probe) -> list[float]:
    """The plant's longest hold-off (s) in each of its timing windows so far."""
    return [float(kv.value) / 1e3 for arr in probe.received("/diagnostics")
            for st in arr.status if st.name == "sim_plant: timing"
            for kv in st.values if kv.key == "tick_gap_max_ms"]


def test_a_loaded_realtime_session_latches_no_fault(tmp_path):
    """Runs once more only if the plant, the motors' stand-in above every node, was itself
    held off as long as the reply watchdog in a failed run.

    Real motors keep answering while the host stalls; the plant shares the host, and a VM host
    that takes the CPUs away stalls even the highest SCHED_FIFO priority (the bare loop's
    longest period reached 102 ms on the test machine, bench/README.md). A driver then sees
    silent motors and must fault: that failure says nothing about the nodes. Any other failure
    fails at once; the rerun is reported (a RerunWarning and a line in the terminal summary),
    and a second failure fails with both hold-offs.
    """
    held: list[float] = []
    for attempt in (1, 2):
        with realtime_session(tmp_path / f"run{attempt}") as (probe, procs):
            try:
                check_a_loaded_session(probe, procs)
                return
            except (AssertionError, pytest.fail.Exception) as failure:
                time.sleep(1.2)  # the plant's timing window that holds the failure
                windows = plant_hold_offs(probe)
                held.append(max(windows, default=0.0))
                failure.add_note(f"plant hold-off per 1 s window (ms): "
                                 f"{[round(1e3 * w, 1) for w in windows]}")
                if held[-1] < REPLY_TIMEOUT:
                    raise
                if attempt == 2:
                    failure.add_note(f"failed twice (plant held off {1e3 * held[0]:.0f} ms, "
                                     f"then {1e3 * held[1]:.0f} ms)")
                    raise
                what = (str(failure).splitlines() or [type(failure).__name__])[0]
                report_rerun(f"the plant (the motors' stand-in, SCHED_FIFO "
                             f"{PRIORITY['plant']}) was held off {1e3 * held[-1]:.0f} ms, ≥ the "
                             f"{1e3 * REPLY_TIMEOUT:.0f} ms reply watchdog: {what}")
