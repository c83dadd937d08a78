"""`exo_sim`, the README's main job, run as a user runs it (a subprocess in the netns)."""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from paths import PATIENTS, ROOT
from rosproc import fresh_domain, needs_netns

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]


def exo_sim(*args, env=None, python_path=(), **kwargs):
    env = {"ROS_DOMAIN_ID": str(fresh_domain()), "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), *python_path]), **(env or {})}
    return subprocess.Popen([sys.executable, "-m", "exo_ros.cli.exo_sim", *args],
                            cwd=ROOT, env={**os.environ, **env}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kwargs)


def test_session_follows_records_and_reports(tmp_path):
    proc = exo_sim("--duration", "8", "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    assert "/8 s] follow" in out  # progress lines while it runs
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    assert (tmp_path / "bag" / "patient.yaml").is_file()
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    report = (tmp_path / "report.md").read_text()
    assert "knee" in report and list(tmp_path.glob("*.png"))
    counts = metrics["topic_counts"]
    # At least the slowest loop rate the suite supports (50 Hz) over the 8 s, whatever this
    # host achieves of the nominal 500 Hz.
    assert counts["/slave/joint_states"] > 400 and counts["/master/joint_states"] > 400
    knee = metrics["joints"]["knee"]
    assert knee["peak_torque"] <= knee["torque_limit"] + 1e-9
    # Torque ramps in over 1 s and the 51° engagement from rest takes 2 s: the knee is then
    # following for the remaining ~5 s of 8, at any achieved rate (bench: 1.9° RMS).
    assert knee["following_samples"] > 0.4 * knee["samples"], knee
    assert knee["following_rms_error"] < math.radians(5.0), knee
    assert "while following" in out
    assert f"report {tmp_path / 'report.md'}" in out
    # a sine is one frequency, not a sweep: the section says how to measure one
    assert "## Frequency response" in report and metrics["frequency_response"] == {}
    assert "![Tracking error](tracking_error.png)" in report
    # The leg for a 3D view (issue 19): the description and the transforms, /tf at 20 Hz
    # of the slave's and the master's joint states (half of it on a busy host is plenty).
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "bag"]) as reader:
        in_bag = {c.topic: c.msgcount for c in reader.connections}
    assert in_bag["/robot_description"] == in_bag["/tf_static"] == 1, in_bag
    assert in_bag["/master/robot_description"] == 1, in_bag
    assert in_bag["/tf"] > 0.5 * 2 * 20 * 5, in_bag


@pytest.mark.parametrize("presses", [1, 3])
def test_ctrl_c_still_closes_the_bag_and_writes_the_report(tmp_path, presses):
    """One Ctrl-C, or three (the next two while the session stops and writes its report)."""
    proc = exo_sim("--duration", "60", "--out", str(tmp_path))
    watchdog = threading.Timer(90.0, proc.kill)  # a session that never follows: no hang
    watchdog.start()
    lines = []
    while sum("/60 s] follow" in line for line in lines) < 3:  # 3 s into the session
        lines.append(proc.stdout.readline())
        assert lines[-1], "".join(lines)
    watchdog.cancel()
    for _ in range(presses):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
    out, _ = proc.communicate(timeout=120)
    out = "".join(lines) + out
    assert proc.returncode == 0, out
    assert "interrupted after" in out and "Traceback" not in out, out
    assert ("already stopping safely" in out) is (presses > 1), out
    assert (tmp_path / "report.md").is_file()
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "bag"]) as reader:
        assert reader.message_count > 500


@pytest.mark.parametrize("args,needle", [
    (["--exercise", "no_such_exercise"], "no_such_exercise"),
    (["--duration", "0"], "--duration 0 outside [1, 3600] s"),
    (["--patient", str(PATIENTS / "missing.yaml")], "missing.yaml: cannot read"),
])
def test_bad_input_one_line_exit_2(tmp_path, args, needle):
    proc = exo_sim(*args, "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 2, out
    lines = [line for line in out.strip().splitlines() if line]
    assert len(lines) == 1 and needle in lines[0], out



@pytest.mark.parametrize("mass_scale", [1.0, 1.3])
def test_gravity_model_mismatch_is_reported_at_rest(tmp_path, mass_scale):
    """Holding still, exo_controller compares the model's gravity torque with the motors'.
    Plant leg = model: no warning (friction and noise included). Plant leg 30 % heavier (a
    wrong mass in the file): "exo_controller: model" goes WARN naming the knee's share."""
    proc = exo_sim("--patient", str(PATIENTS / "subject3_50kg_150cm.yaml"), "--exercise",
                   "hold", "--plant-mass-scale", str(mass_scale), "--duration", "12", "--quiet",
                   "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    events = [e for e in metrics["events"] if e["source"] == "exo_controller: model"]
    if mass_scale == 1.0:
        assert not events, events
        from exo_ros.recording.session import load_session

        seen = [st.message for st in load_session(tmp_path / "bag").statuses
                if st.name == "exo_controller: model"]
        assert any("matches the motors at rest" in m for m in seen), seen[-3:]  # it did run
        return
    assert events, json.dumps(metrics["events"], indent=1)
    message = events[0]["message"]
    assert events[0]["level"] == "WARN" and "knee measured" in message, message
    share = float(message.split("N·m (")[1].split(" %")[0])
    assert 20.0 <= share <= 40.0, message
    assert "gravity model off at rest" in (tmp_path / "report.md").read_text()


def test_a_slow_rate_runs_with_damping_it_can_hold(tmp_path):
    """At 50 Hz the default ankle kd rings on the foot (exo_controller refuses it): exo_sim
    says so, runs with 90 % of the stable kd, and the leg engages without a fault."""
    proc = exo_sim("--rate", "50", "--duration", "6", "--no-bag", "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    assert "the default ankle kd would ring on this patient: gains.ankle.kd 0.516" in out, out
    progress = [line for line in out.splitlines() if "/6 s] " in line]
    assert progress and all("faults none" in line for line in progress), out


def test_a_v3_assist_session_reports_the_assistance_it_applies(tmp_path):
    """`--mode assist --firmware v3`: the controller's "exo_controller: control" status carries
    assist_kp.knee / assist_kp.ankle (N·m/rad) whenever it is in assist, inside the default
    bound [kp_min, kp_max] = [5, 40] / [1, 10], and in no other mode. How far the stiffness
    falls depends on the rate this host achieves (test_control_assist.py measures the law in
    simulated time); that it is reported must hold at any rate.

    The same session runs driver and emulated motors on V3 framing (extended ids,
    servo-style replies) end to end: the substituted ranges are said, both motors report v3,
    no frame is malformed and the knee tracks within the legacy session's bounds (one session
    for both: the suite's time is bounded)."""
    proc = exo_sim("--mode", "assist", "--firmware", "v3", "--duration", "8",
                   "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    assert "/8 s] assist" in out and "assist kp " in out, out
    assert ("--firmware v3: knee: AK70-10 has no reported v3 range; this simulated session uses "
            "the AK10-9 v3 ranges") in out
    assert "--firmware v3: ankle: AK60-6 on v3 spans only ±12 N·m" in out
    from exo_ros.recording.session import load_session

    statuses = load_session(tmp_path / "bag").statuses
    control = [dict(st.values) for st in statuses if st.name == "exo_controller: control"]
    assisting = [v for v in control if v["mode"] == "assist"]
    assert assisting, control[-3:]
    for values in assisting:
        knee, ankle = float(values["assist_kp.knee"]), float(values["assist_kp.ankle"])
        assert 5.0 <= knee <= 40.0 and 1.0 <= ankle <= 10.0, values
    assert not any("assist_kp.knee" in v for v in control if v["mode"] != "assist")
    firmware = {st.name: dict(st.values).get("firmware") for st in statuses
                if st.name.startswith("sim_plant: ") and st.name.endswith(" motor")}
    assert firmware == {"sim_plant: knee motor": "v3", "sim_plant: ankle motor": "v3"}
    bus = [dict(st.values) for st in statuses if st.name == "sim_plant: bus"][-1]
    assert int(bus["accepted"]) > 1000 and int(bus["malformed"]) == 0, bus
    knee = json.loads((tmp_path / "metrics.json").read_text())["joints"]["knee"]
    assert knee["peak_torque"] <= knee["torque_limit"] + 1e-9
    # The legacy session's bounds (assist counts as following in the report).
    assert knee["following_samples"] > 0.4 * knee["samples"], knee
    assert knee["following_rms_error"] < math.radians(5.0), knee


def test_a_pushing_patient_is_estimated_and_recorded(tmp_path):
    """`--patient-effort sine:6,1.5:0.5`: the simulated patient joins once the device holds
    the leg; the controller's estimate (/slave/patient_effort, one per slave sample, stamped
    with it) and the truth (/sim/patient_effort) are both recorded, and where the model holds
    (the leg off its anatomical stops) and the slave data flows at a supported rate (no gap
    over 50 ms in the filter's memory) the estimate's RMS error is under 15 % of the
    amplitude. The same stream at 0.5 Hz in the core loop: 4.7 %; here 6–9 %, lag included."""
    import numpy as np
    from rosbags.highlevel import AnyReader

    from exo_ros.control.participation import DEFAULT_FILTER_TAU
    from exo_ros.nodes.sim_plant import PASSIVE_RANGE

    amplitude = (6.0, 1.5)
    proc = exo_sim("--patient-effort", "sine:6,1.5:0.5", "--duration", "7", "--quiet",
                   "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    topics = ("/slave/patient_effort", "/sim/patient_effort", "/slave/joint_states",
              "/sim/joint_states")
    got = {t: [] for t in topics}
    with AnyReader([tmp_path / "bag"]) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for c, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, c.msgtype)
            got[c.topic].append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m))
    estimates, truth = got["/slave/patient_effort"], got["/sim/patient_effort"]
    assert estimates and truth, {t: len(v) for t, v in got.items()}
    for _, m in estimates:
        assert list(m.name) == ["knee", "ankle"] and len(m.position) == len(m.velocity) == 0
        assert all(math.isfinite(v) for v in m.effort)
    # One estimate per complete slave sample, carrying that sample's stamp.
    slave = {s for s, m in got["/slave/joint_states"] if list(m.name) == ["knee", "ankle"]}
    stamps = [s for s, _ in estimates]
    assert set(stamps) <= slave and len(stamps) >= 0.9 * len(slave)
    tt = np.array([s for s, _ in truth]) * 1e-9
    tv = np.array([list(m.effort) for _, m in truth])
    pushing = np.flatnonzero(np.abs(tv).sum(axis=1) > 0.0)
    assert len(pushing), "the simulated patient never joined:\n" + out
    joined = tt[pushing[0]]
    assert np.abs(tv[: pushing[0]]).max() == 0.0  # zero until it joins
    assert np.abs(tv[:, 0]).max() == pytest.approx(amplitude[0], rel=0.02)
    # The comparison window: after the join, off the stops, no slave gap > 50 ms in the
    # last 5 filter time constants.
    et = np.array(stamps) * 1e-9
    ev = np.array([list(m.effort) for _, m in estimates])
    st = np.array([s for s, _ in got["/sim/joint_states"]]) * 1e-9
    sq = np.array([list(m.position) for _, m in got["/sim/joint_states"]])
    margin = math.radians(2.0)
    inside = np.ones(len(et), bool)
    for j, joint in enumerate(("knee", "ankle")):
        lo, hi = PASSIVE_RANGE[joint]
        q = np.interp(et, st, sq[:, j])
        inside &= (q > lo + margin) & (q < hi - margin)
    gap_at = et[1:][np.diff(et) > 0.05]
    recent_gap = np.zeros(len(et), bool)
    for g in gap_at:
        recent_gap |= (et >= g) & (et < g + 5 * DEFAULT_FILTER_TAU)
    window = (et > joined + 0.1) & inside & ~recent_gap
    assert window.sum() >= 50 and np.ptp(et[window]) > 1.0, (
        f"{window.sum()} clean samples after the join at {joined - tt[0]:.1f} s: the host "
        "kept the slave data below 50 Hz")
    for j in (0, 1):
        err = ev[window, j] - np.interp(et[window], tt, tv[:, j])
        rms = float(np.sqrt(np.mean(err**2)))
        assert rms < 0.15 * amplitude[j], (j, rms, window.sum())
def test_a_mirror_gait_session_holds_then_mirrors_half_a_cycle_late(tmp_path):
    """`--mode mirror_gait` on 1.2 s knee cycles (±12° about 45°): held until the gait is
    regular, then the slave's knee is the master's half a cycle earlier, which for a sine is the
    master mirrored about its centre (meas ≈ 90° − ref), not the master (meas ≈ ref).

    A host stall beyond the session's own watchdogs (`SIM_TIMEOUT`; the session logs it as
    stale data or as a gap that restarted the estimate) may leave no 2 s of uninterrupted
    mirroring in the 11 s: then only the safety and the start-up hold are checked here (the
    core closed loop in test_control_gait.py measures the lag in simulated time)."""
    exercises = tmp_path / "exercises.yaml"
    exercises.write_text(
        "exercises:\n  quick_steps:\n    description: 1.2 s knee cycles\n"
        "    knee: {type: sine, amplitude_deg: 12.0, centre_deg: 45.0, "
        "frequency_hz: 0.8333333, ramp_s: 1.2}\n"
        "    ankle: {type: hold, position_deg: 0.0}\n", encoding="utf-8")
    proc = exo_sim("--mode", "mirror_gait", "--exercises-file", str(exercises), "--exercise",
                   "quick_steps", "--duration", "11", "--no-bag", "--out", str(tmp_path))
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    lines = out.splitlines()
    first = "mirror_gait: master gait not regular (0 of 3 periods measured since the start)"
    assert any(first in line for line in lines), out
    progress = [line for line in lines if "/11 s] " in line]
    assert progress and all("faults none" in line for line in progress), out
    for line in lines:
        if "master gait regular (period " in line:
            period = float(line.split("(period ")[1].split(" s)")[0])
            assert 1.14 <= period <= 1.26, line
    # Progress lines with 2 s of uninterrupted mirroring behind them (the engagement blends
    # from the held pose over engage_time, 2 s, again after any fallback).
    engaged, run, stalled, started = [], 0, False, False
    for line in lines:
        started = started or first in line
        if "fallback to hold" in line:
            run = 0
        elif "/11 s] " in line:
            run = run + 1 if "] mirror_gait " in line else 0
            if run >= 3:
                engaged.append(line.split())
        stalled = stalled or (started and ("data stale" in line or "s gap in the" in line))
    assert engaged or stalled, out
    if not engaged:
        return

    def degrees(fields, key):  # "knee ref 45.0° meas 47.2°": the number after the key
        return float(fields[fields.index(key) + 1].rstrip("°"))

    ref = [degrees(f, "ref") for f in engaged]  # the first ref/meas pair is the knee's
    meas = [degrees(f, "meas") for f in engaged]
    off_mirror = sum(abs(r + m - 90.0) for r, m in zip(ref, meas, strict=True))
    off_master = sum(abs(r - m) for r, m in zip(ref, meas, strict=True))
    assert off_mirror < 0.5 * off_master, out


def test_hangup_stops_every_node_and_ctrl_z_is_refused(tmp_path):
    """A closed terminal ends the session like Ctrl-C (motors stopped, bag closed, report),
    with status 129; Ctrl-Z before it is refused and the session runs on."""
    proc = exo_sim("--duration", "60", "--out", str(tmp_path))
    watchdog = threading.Timer(90.0, proc.kill)  # a paused session would block the reads
    watchdog.start()
    try:
        lines = []
        while not any("/60 s]" in line for line in lines[-1:]):
            lines.append(proc.stdout.readline())
            assert lines[-1], "".join(lines)
        proc.send_signal(signal.SIGTSTP)
        refused = proc.stdout.readline()
        progress = [proc.stdout.readline() for _ in range(2)]  # it still runs
        proc.send_signal(signal.SIGHUP)
        out, _ = proc.communicate(timeout=60)
    finally:
        watchdog.cancel()
        proc.kill()
        proc.wait()
    assert refused.startswith("exo_ros: SIGTSTP refused"), refused
    assert all("/60 s]" in line for line in progress), progress
    assert proc.returncode == 129, out
    assert ("[INFO] exo_sim: stopped by SIGHUP (terminal closed or SSH session lost): every "
            "node stopped: the driver's motors at zero torque and out of motor mode, the bag "
            "closed; exit status 129") in out.splitlines(), out
    assert "Traceback" not in out, out
    assert (tmp_path / "bag" / "metadata.yaml").is_file() and (tmp_path / "report.md").is_file()


def test_an_exception_in_a_thread_stops_the_session_with_status_1(tmp_path):
    """A bug in any thread of the session (test/fault_shim) stops every node like a signal
    does, the bag closed, with one line and status 1."""
    trigger = tmp_path / "raise-now"
    proc = exo_sim("--duration", "60", "--out", str(tmp_path / "out"), python_path=[
        str(ROOT / "test" / "fault_shim")], env={"EXO_TEST_FAULT": "thread",
                                                "EXO_TEST_FAULT_TRIGGER": str(trigger)})
    try:
        line = proc.stdout.readline()
        while line and "/60 s]" not in line:
            line = proc.stdout.readline()
        trigger.touch()
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 1, out
    assert ("[FATAL] exo_sim: unhandled exception in thread 'worker': RuntimeError: injected: "
            "a bug in a worker thread; every node stopped: the driver's motors at zero torque "
            "and out of motor mode, the bag closed; exit status 1") in out.splitlines(), out
    assert (tmp_path / "out" / "bag" / "metadata.yaml").is_file()
