"""Master and slave on two hosts: master_leg on host a, the slave side on host b, over DDS.

The hosts are two network namespaces joined by one veth pair (test/netns_pair.py: addresses
only inside them, each with its own /dev/shm so that nothing but the link joins them), created
inside the test's own isolated namespace and gone with it. Each side uses the discovery
settings a user would: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the default of the suite and of
exo_sim) and ROS_STATIC_PEERS=<the other host's address>, and the session's own ROS_DOMAIN_ID.
Host b runs `exo_sim --master remote` (sim_plant, can_driver, exo_controller and the recorder
in one process); host a runs master_leg with the trajectory source.

The cable is pulled (host a's end down) once the slave follows, and put back once the
controller has fallen back: what must hold at any rate the host gives is checked on the
session's own bag and log, not on times.
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from netns_pair import ADDRESSES, HostPair
from rosproc import PATIENTS, ROOT, NodeProcess, fresh_domain, needs_netns, wait_for

from exo_ros.recording.session import load_session

PATIENT_FILE = PATIENTS / "subject2_65kg_170cm.yaml"
CONTROL = "exo_controller: control"
STALE_LINE = "master data stale: fallback to hold"
FRESH_LINE = "master data fresh again: following"
PROGRESS = re.compile(r"^\[\s*[\d.]+/\d+ s\] (\w+) .*master age (\S+)", re.M)
#: exo_sim's master watchdog (SIM_TIMEOUT), s: a hold must begin this long after the cut.
MASTER_TIMEOUT = 0.25


def progress(log: str) -> list[tuple[str, str]]:
    """(mode in effect, master age text) of every progress line in `log`."""
    return PROGRESS.findall(log)


def after(log: str, marker: str, nth: int) -> str:
    """`log` from the `nth` (1-based) occurrence of `marker` on ("" before it is there)."""
    at = -1
    for _ in range(nth):
        at = log.find(marker, at + 1)
        if at < 0:
            return ""
    return log[at:]


def count_mode(log: str, mode: str) -> int:
    """Progress lines of `log` with `mode` in effect."""
    return sum(m == mode for m, _ in progress(log))


def test_exo_sim_says_where_it_looks_for_a_remote_master(monkeypatch):
    """--master remote: the discovery settings are printed, with the hint a master on another
    host needs when the range is local and no static peer is named."""
    from exo_ros.cli.exo_sim import _discovery_note, _parser

    assert _parser().parse_args(["--out", "x"]).master == "local"
    assert _parser().parse_args(["--master", "remote", "--out", "x"]).master == "remote"
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    assert _discovery_note() == ("ROS_DOMAIN_ID 42, discovery LOCALHOST: a master on another "
                                 "host needs ROS_STATIC_PEERS=<its address>")
    monkeypatch.setenv("ROS_STATIC_PEERS", "192.0.2.10")
    assert _discovery_note() == "ROS_DOMAIN_ID 42, discovery LOCALHOST, static peers 192.0.2.10"


@pytest.mark.netns
@pytest.mark.ros
@pytest.mark.slow
@needs_netns
def test_the_slave_follows_a_master_on_another_host_and_holds_while_the_link_is_down(tmp_path):
    pair = HostPair()
    slave = master = None
    out = tmp_path / "session"
    try:
        # Nothing but lo and the link in either host; the test's namespace gets neither end.
        assert pair.interfaces("a") == sorted(["lo", pair.veth["a"]])
        assert pair.interfaces("b") == sorted(["lo", pair.veth["b"]])
        own = Path("/proc/self/net/dev").read_text()
        assert pair.veth["a"] not in own and pair.veth["b"] not in own
        domain = fresh_domain()
        discovery = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        slave = NodeProcess("exo_sim", [], domain, tmp_path, name="exo_sim_host_b",
                            env={**discovery, "ROS_STATIC_PEERS": ADDRESSES["a"]},
                            command=pair.inside("b", [
                                sys.executable, "-m", "exo_ros.cli.exo_sim", "--master", "remote",
                                "--duration", "120", "--out", str(out)], cwd=ROOT))
        master = NodeProcess("master_leg", [], domain, tmp_path, name="master_leg_host_a",
                             env={**discovery, "ROS_STATIC_PEERS": ADDRESSES["b"]},
                             command=pair.inside("a", [
                                 sys.executable, "-m", "exo_ros.nodes.master_leg", "--ros-args",
                                 "-p", f"patient_file:={PATIENT_FILE}", "-p", "rate_hz:=200.0",
                                 "-p", "start_delay:=0.0"], cwd=ROOT))

        def log_of(proc):
            return lambda: proc.log() + ("" if proc.running() else "\n[exited]")

        slave_log = log_of(slave)
        # Following across the link: 4 progress lines in follow (the torque ramp and the 2 s
        # engagement from the seated pose take 3 s).
        wait_for(lambda: count_mode(slave_log(), "follow") >= 4 or "[exited]" in slave_log(),
                 90, "host b's controller following host a")
        assert slave.running(), slave.log()[-3000:]
        stale, fresh = slave.log().count(STALE_LINE), slave.log().count(FRESH_LINE)
        before_cut = pair.packets("b")[0]
        cut_ns = time.time_ns()  # the bag's receive times are on this clock
        pair.set_link(False)
        # The master watchdog falls back to hold; two progress lines held, then the cable goes
        # back in.
        wait_for(lambda: count_mode(after(slave_log(), STALE_LINE, stale + 1), "hold") >= 2
                 or "[exited]" in slave_log(), 20, "hold after the cut")
        while_down = pair.packets("b")[0]
        up_ns = time.time_ns()
        pair.set_link(True)
        wait_for(lambda: count_mode(after(slave_log(), FRESH_LINE, fresh + 1), "follow") >= 4
                 or "[exited]" in slave_log(), 30, "following again after the link came back")
        # The slave side first: a master stopped first would be one more fallback.
        assert slave.stop(timeout=90) == 0, slave.log()[-3000:]
        assert master.stop() == 0
    finally:
        for proc in (master, slave):
            if proc is not None and proc.running():
                proc.stop()
        pair.close()
    log = slave.log()
    # The cut's fallback and re-engagement were logged (a host stall may add a pair).
    assert log.count(STALE_LINE) > stale and log.count(FRESH_LINE) > fresh, log[-3000:]
    # The master crossed the link: host b received packets, and none with the cable out.
    assert before_cut > 100 and while_down - before_cut < 10, (before_cut, while_down)
    ages = [float(age) for mode, age in progress(log) if mode == "follow" and age != "n/a"]
    assert ages and all(0.0 < a < MASTER_TIMEOUT * 1e3 for a in ages), ages

    # The session's own record: the statuses say follow → stale (hold) → follow, with no
    # fault anywhere.
    session = load_session(out / "bag")
    control = sorted((s for s in session.statuses if s.name == CONTROL), key=lambda s: s.log_ns)
    values = [dict(s.values) for s in control]
    assert all(v["faults"] == "none" for v in values), {v["faults"] for v in values}
    is_stale = [s.message.startswith("master data stale") for s in control]
    before = [i for i, s in enumerate(control) if s.log_ns < cut_ns]
    assert values[before[-1]]["mode"] == "follow" and not is_stale[before[-1]], values[before[-1]]
    cut = next(i for i, s in enumerate(control) if s.log_ns >= cut_ns and is_stale[i])
    back = next(i for i, s in enumerate(control) if s.log_ns >= up_ns and not is_stale[i])
    assert all(values[i]["mode"] == "hold" for i in range(cut, back))
    # Following again (the reference re-engaged from the held pose: an offset under 20°
    # blends in under 2 s, too short for these 2 Hz statuses to show; unit-tested in
    # test_control_tick.py), engaged and at full torque.
    assert values[back]["mode"] == "follow", values[back]
    assert any(v["mode"] == "follow" and v["engage"] == "1.00" and v["ramp"] == "1.00"
               for v in values[back:])
    # Held while the link was down: the knee stayed where the hold began (the master's
    # exercise swept ±20° meanwhile, unseen).
    knee = session.joint("/slave/joint_states", "knee")
    held = (knee.log_ns >= control[cut].log_ns) & (knee.log_ns <= control[back - 1].log_ns)
    assert np.count_nonzero(held) > 10
    span = float(np.ptp(knee.position[held]))
    assert span < math.radians(5.0), math.degrees(span)

    metrics = json.loads((out / "metrics.json").read_text())
    link = metrics["master_link"]
    # The cut's fallback at least; at most one per fallback the controller logged (the wait
    # for the master at the start is none; a host stall before the cut may be one).
    assert 1 <= link["fallbacks"] <= log.count(STALE_LINE), link
    assert 0.0 < link["p50_ms"] < MASTER_TIMEOUT * 1e3, link
    knee_metrics = metrics["joints"]["knee"]
    assert knee_metrics["following_samples"] > 0, knee_metrics
    assert knee_metrics["following_rms_error"] < math.radians(5.0), knee_metrics
    assert "## Master link" in (out / "report.md").read_text()
