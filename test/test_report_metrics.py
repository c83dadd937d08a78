"""exo_report on synthetic bags: metrics equal values computed independently from the inputs.

The bags are written by rosbags' own rosbag2 writer (standing in for `ros2 bag record`, MCAP and
sqlite3) and by exo_record's BagWriter; both must give the same numbers.
"""

import json
import math
import shutil

import numpy as np
import pytest
from paths import PATIENTS

from exo_ros.cli import exo_report
from exo_ros.recording.metrics import compute_metrics, tracking_error
from exo_ros.recording.session import JointSeries, SessionData, load_session
from exo_ros.recording.synthetic import bool_msg, diagnostic_array, joint_state, write_bag

T0 = 1_700_000_000 * 10**9
RATE = 500.0
DURATION = 4.0
OFFSET = {"knee": 0.02, "ankle": -0.01}
LIMIT = 15.0  # subject1's max_effort for both joints
OK, WARN, ERROR = 0, 1, 2


def master_q(t):
    return {"knee": 0.5 + 0.4 * np.sin(np.pi * t), "ankle": 0.1 * np.sin(np.pi * t)}


def knee_torque(t):
    return np.clip(20.0 * np.sin(np.pi * t), -LIMIT, LIMIT)


def session_entries(*, stamps=True, slave_shift=0.0, diag_limits=False):
    """Master, slave (= master + OFFSET), commands, sim, diagnostics and e-stop messages."""
    n = int(DURATION * RATE)
    t = np.arange(n) / RATE
    entries = []
    qm = master_q(t)
    for k in range(n):
        ns = T0 + round(t[k] * 1e9)
        stamp = ns if stamps else 0
        entries.append(("/master/joint_states", ns,
                        joint_state(stamp, ["knee", "ankle"], [qm["knee"][k], qm["ankle"][k]])))
        ts = t[k] + slave_shift
        if ts <= t[-1]:
            qs = master_q(np.array([ts]))
            sns = T0 + round(ts * 1e9)
            entries.append(("/slave/joint_states", sns, joint_state(
                sns if stamps else 0, ["knee", "ankle"],
                [qs["knee"][0] + OFFSET["knee"], qs["ankle"][0] + OFFSET["ankle"]],
                [0.0, 0.0], [0.0, 0.0])))
        entries.append(("/slave/joint_commands", ns + 100_000, joint_state(
            stamp, ["knee", "ankle"], effort=[knee_torque(t[k]), 2.0])))
        entries.append(("/sim/joint_states", ns, joint_state(
            stamp, ["knee", "ankle"], [qm["knee"][k] + OFFSET["knee"],
                                       qm["ankle"][k] + OFFSET["ankle"]])))
    levels = {  # t: (knee motor, bus, controller)
        0.5: (OK, OK, OK), 1.0: (WARN, OK, OK), 1.5: (OK, OK, OK), 2.0: (OK, OK, OK),
        2.5: (OK, ERROR, OK), 3.0: (OK, OK, WARN), 3.5: (OK, OK, WARN),
    }
    for td, (knee, bus, ctrl) in levels.items():
        values = {"knee_limit": "12.5", "ankle_limit": "9"} if diag_limits else {}
        entries.append(("/diagnostics", T0 + round(td * 1e9), diagnostic_array(T0, [
            ("can_driver: knee motor", knee, "hot: torque derated" if knee else "ok", {}),
            ("can_driver: bus", bus, "FAULT NO_REPLY" if bus else "enabled", {}),
            ("exo_controller: torque", OK, "ok", values),
            ("exo_controller: control", ctrl, "master data stale" if ctrl else "mode follow",
             {"mode": "hold" if ctrl else "follow", "ramp": "1.00",
              "engage": "n/a" if ctrl else "1.00"}),
        ])))
    entries.append(("/estop", T0 + 1_000, bool_msg(False)))
    entries.append(("/estop", T0 + round(3.2e9), bool_msg(True)))
    return entries, t


def expected_saturated_time(t):
    tau = knee_torque(t)
    return np.count_nonzero(np.abs(tau) >= 0.99 * LIMIT) / RATE


@pytest.fixture(params=[("rosbags", "mcap"), ("rosbags", "sqlite3"), ("exo", "mcap")],
                ids=["rosbags-mcap", "rosbags-sqlite3", "exo_record-mcap"])
def session_bag(request, tmp_path):
    writer, storage = request.param
    entries, t = session_entries()
    bag = write_bag(tmp_path / "session", entries, writer=writer, storage=storage)
    shutil.copyfile(PATIENTS / "subject1_90kg_190cm.yaml", bag / "patient.yaml")
    return bag, t


def test_report_metrics_equal_independent_values(session_bag, tmp_path, capsys):
    bag, t = session_bag
    out = tmp_path / "report"
    assert exo_report.main([str(bag), "--out", str(out)]) == 0
    assert "knee: RMS error 1.15 deg while following (1.15 deg over the session)" in \
        capsys.readouterr().out
    for name in ("angles.png", "tracking_error.png", "torques.png", "diagnostics.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = json.loads((out / "metrics.json").read_text())
    assert m["time_base"] == "header stamps"
    assert m["limits_source"].startswith("patient file")
    knee, ankle = m["joints"]["knee"], m["joints"]["ankle"]
    # A constant offset: RMS = max = |offset|, mean = offset.
    for joint, jm in (("knee", knee), ("ankle", ankle)):
        assert jm["samples"] == len(t)
        assert jm["rms_error"] == pytest.approx(abs(OFFSET[joint]), abs=1e-9)
        assert jm["max_error"] == pytest.approx(abs(OFFSET[joint]), abs=1e-9)
        assert jm["mean_error"] == pytest.approx(OFFSET[joint], abs=1e-9)
        assert jm["torque_limit"] == LIMIT
        # Following: between two consecutive OK "mode follow" controller statuses, i.e.
        # 0.5 s < t ≤ 2.5 s (the status at 3.0 s is WARN: hold).
        following = np.count_nonzero((t > 0.5 + 1e-9) & (t <= 2.5 + 1e-9))
        assert abs(jm["following_samples"] - following) <= 1
        assert jm["following_rms_error"] == pytest.approx(abs(OFFSET[joint]), abs=1e-9)
    tau = knee_torque(t)
    assert knee["peak_torque"] == pytest.approx(np.max(np.abs(tau)))
    assert knee["rms_torque"] == pytest.approx(np.sqrt(np.mean(tau**2)))
    assert knee["saturation_time"] == pytest.approx(expected_saturated_time(t), abs=1e-9)
    assert knee["saturation_fraction"] == pytest.approx(
        expected_saturated_time(t) / DURATION, rel=1e-3)
    assert ankle["peak_torque"] == pytest.approx(2.0)
    assert ankle["rms_torque"] == pytest.approx(2.0)
    assert ankle["saturation_time"] == 0.0
    # Events: transitions into WARN/ERROR (a repeated WARN is one event) and the e-stop.
    events = [(round(e["time"], 6), e["level"], e["source"], e["joint"]) for e in m["events"]]
    assert events == [
        (1.0, "WARN", "can_driver: knee motor", "knee"),
        (2.5, "ERROR", "can_driver: bus", None),
        (3.0, "WARN", "exo_controller: control", None),
        (3.2, "ESTOP", "/estop", None),
    ]
    assert [e["time"] for e in knee["events"]] == [pytest.approx(1.0)]
    assert ankle["events"] == []
    report = (out / "report.md").read_text()
    assert "| knee | 2000 | 1.146 | 2.0 | 1.146 | 1.146 |" in report
    assert "RMS error (deg)" in report and "peak torque (N·m)" in report
    assert "![Tracking error](tracking_error.png)" in report
    assert "| 2.500 | ERROR | can_driver: bus | — | FAULT NO_REPLY |" in report
    # No /slave/patient_effort and no assist_kp in this bag: said so, nothing invented.
    assert m["participation"] is None and m["assistance"] == {}
    assert "## Participation\n\nNot recorded: the bag has no `/slave/patient_effort`" in report
    assert "## Assistance level\n\nNot recorded" in report
    assert not (out / "participation.png").exists() and not (out / "assistance.png").exists()
    # No master age in these controller statuses either.
    assert m["master_link"] is None and "## Master link\n\nNot recorded" in report


def test_interpolation_aligns_samples_taken_between_master_samples(tmp_path):
    # The slave sampled 1 ms after each master sample: interpolation must still give the
    # offset (to the interpolation error of a 0.5 Hz sine at 500 Hz, ~2e-6 rad).
    entries, _ = session_entries(slave_shift=0.001)
    session = load_session(write_bag(tmp_path / "shifted", entries))
    m = compute_metrics(session)
    assert m.joints["knee"].rms_error == pytest.approx(0.02, abs=1e-5)
    assert m.joints["ankle"].max_error == pytest.approx(0.01, abs=1e-5)


def test_receive_time_is_used_when_header_stamps_are_missing(tmp_path):
    entries, _ = session_entries(stamps=False)
    m = compute_metrics(load_session(write_bag(tmp_path / "nostamps", entries)))
    assert m.time_base == "receive time"
    assert m.joints["knee"].rms_error == pytest.approx(0.02, abs=1e-9)


def test_limits_come_from_diagnostics_without_a_patient_file(tmp_path):
    entries, t = session_entries(diag_limits=True)
    m = compute_metrics(load_session(write_bag(tmp_path / "diag", entries)))
    assert m.limits_source == "diagnostics"
    assert m.joints["knee"].torque_limit == 12.5
    assert m.joints["ankle"].torque_limit == 9.0
    tau = knee_torque(t)
    assert m.joints["knee"].saturation_time == pytest.approx(
        np.count_nonzero(np.abs(tau) >= 0.99 * 12.5) / RATE, abs=1e-9)


def test_no_limits_known_gives_no_saturation_figure(tmp_path):
    entries, _ = session_entries()
    bag = write_bag(tmp_path / "nolimits", entries)
    out = tmp_path / "out"
    assert exo_report.main([str(bag), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["limits_source"] == "none"
    assert m["joints"]["knee"]["saturation_time"] is None
    assert m["joints"]["knee"]["torque_limit"] is None
    assert "| n/a | n/a | n/a | 1 |" in (out / "report.md").read_text()


def test_master_gaps_are_left_out_of_the_tracking_error():
    t = np.arange(0, 2.0, 0.002)
    keep = (t < 0.8) | (t > 1.3)  # a 0.5 s master dropout
    ns = (t * 1e9).astype(np.int64)
    nan = np.full(len(t), math.nan)
    master = JointSeries(ns[keep], ns[keep], t[keep], nan[keep], nan[keep])
    slave = JointSeries(ns, ns, t + 0.05, nan, nan)
    t_err, err = tracking_error(master, slave)
    assert len(err) == np.count_nonzero(keep)
    assert np.allclose(err, 0.05)
    assert not np.any((t_err > 0.81e9) & (t_err < 1.29e9))


def test_compute_metrics_is_usable_without_a_bag():
    # What the session runner does with its own arrays: SessionData in, SessionMetrics out.
    ns = np.arange(0, 1000, dtype=np.int64) * 2_000_000
    q = np.linspace(0, 1, 1000)
    nan = np.full(1000, math.nan)
    session = SessionData(source="memory", start_ns=0, end_ns=int(ns[-1]), series={
        "/master/joint_states": {"knee": JointSeries(ns, ns, q, nan, nan)},
        "/slave/joint_states": {"knee": JointSeries(ns, ns, q - 0.1, nan, nan)},
        "/slave/joint_commands": {"knee": JointSeries(ns, ns, nan, nan, np.full(1000, 15.0))},
    }, limits={"knee": 15.0}, limits_source="test")
    m = compute_metrics(session)
    knee = m.joints["knee"]
    assert knee.rms_error == pytest.approx(0.1)
    assert knee.saturation_time == pytest.approx(2.0)
    assert knee.saturation_fraction == pytest.approx(1.0)
    assert m.to_dict()["joints"]["knee"]["peak_torque"] == 15.0


def test_report_of_an_interrupted_bag_points_to_the_recover_command(tmp_path, capsys):
    entries, _ = session_entries()
    bag = write_bag(tmp_path / "killed", entries, writer="exo")
    mcap = bag / "killed_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    assert exo_report.main([str(bag), "--out", str(out)]) == 2
    assert f"exo_record --recover {bag}" in capsys.readouterr().err
    assert exo_report.main([str(bag), "--out", str(out), "--recover"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert 0 < m["joints"]["knee"]["samples"] < 2000


def test_following_needs_both_neighbouring_controller_statuses_to_say_so():
    from exo_ros.recording.metrics import following_mask
    from exo_ros.recording.session import StatusSample

    def status(t, level=OK, **values):
        base = {"mode": "follow", "ramp": "1.00", "engage": "1.00"}
        return StatusSample(round(t * 1e9), "exo_controller: control", level, "",
                            tuple({**base, **values}.items()))

    statuses = [status(0.0, ramp="0.50"), status(1.0), status(2.0), status(3.0, engage="0.40"),
                status(4.0), status(5.0), status(6.0, level=ERROR), status(7.0),
                StatusSample(round(7.5e9), "can_driver: bus", ERROR, "")]
    t = np.array([0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 8.0]) * 1e9
    assert following_mask(statuses, t.astype(np.int64)).tolist() == [
        False, True, False, False, True, False, False, False]
    assert not following_mask([], t.astype(np.int64)).any()  # a bag without the controller


def test_the_assist_mode_counts_as_following_the_master():
    """Assist-as-needed tracks the master like follow (with less guidance): its tracking error
    is the figure of interest; hold (a fallback) and gravity are not following."""
    from exo_ros.recording.metrics import following_mask
    from exo_ros.recording.session import StatusSample

    def status(t, mode):
        values = {"mode": mode, "ramp": "1.00", "engage": "1.00"}
        return StatusSample(round(t * 1e9), "exo_controller: control", OK, "",
                            tuple(values.items()))

    statuses = [status(0.0, "assist"), status(1.0, "assist"), status(2.0, "hold"),
                status(3.0, "gravity"), status(4.0, "gravity")]
    t = (np.array([0.5, 1.5, 2.5, 3.5]) * 1e9).astype(np.int64)
    assert following_mask(statuses, t).tolist() == [True, False, False, False]


def test_the_master_link_figures_come_from_the_controller_statuses():
    """Median of the 1-s p50s, worst p99, largest max; a fallback is an entry into the
    master-stale state after the master was fresh once, also when an ERROR hides it in the
    message (the MASTER_TIMEOUT warning says it)."""
    from exo_ros.recording.metrics import compute_metrics, master_link
    from exo_ros.recording.report import _master_link_markdown
    from exo_ros.recording.session import StatusSample

    def status(t, ages=None, message="mode follow", warnings="none",
               name="exo_controller: control"):
        p50, p99, top = ages or ("n/a", "n/a", "n/a")
        values = {"mode": "follow", "warnings": warnings, "master_age_at_use_p50_ms": p50,
                  "master_age_at_use_p99_ms": p99, "master_age_at_use_max_ms": top}
        return StatusSample(round(t * 1e9), name, OK, message, tuple(values.items()))

    stale = "master data stale: hold"
    statuses = [
        status(0.0, message=stale, warnings="MASTER_TIMEOUT"),  # waiting for the master
        status(0.5, message=stale, warnings="MASTER_TIMEOUT"),
        status(1.0, ("4.00", "9.00", "12.00")),
        status(1.5, ("6.00", "30.00", "31.00")),
        status(2.0, ("250.00", "255.00", "256.00"), message=stale),  # the link cut: 1
        status(2.5, message=stale),
        status(3.0, ("5.00", "8.00", "9.00")),
        status(3.5, ("5.00", "8.00", "9.00"), message="slave data stale: zero torque",
               warnings="STATE_TIMEOUT|MASTER_TIMEOUT"),  # 2, behind the slave's ERROR
        status(4.0, ("7.00", "8.00", "9.00")),
        status(4.2, ("900.00", "900.00", "900.00"), name="exo_controller: torque"),  # not it
    ]
    link = master_link(reversed(statuses))  # in time order whatever the input order
    assert (link.statuses, link.p50_ms, link.p99_ms, link.max_ms, link.fallbacks) == (
        6, 5.5, 255.0, 256.0, 2)
    assert master_link(statuses[:2]) is None  # never a stamped master sample
    assert master_link([status(0.0, message=stale), status(1.0, ("4.00", "5.00", "6.00")),
                        status(2.0, message=stale)]).fallbacks == 1
    session = SessionData(source="memory", start_ns=0, end_ns=4_000_000_000,
                          statuses=statuses)
    metrics = compute_metrics(session)
    assert metrics.to_dict()["master_link"]["fallbacks"] == 2
    assert "| 6 | 5.50 | 255.00 | 256.00 | 2 |" in "\n".join(_master_link_markdown(metrics))


def test_mirror_gait_is_judged_against_the_master_half_a_period_earlier():
    """A slave that replays the master exactly T/2 late (plus a 0.02 rad offset) tracks with an
    RMS of 0.02 rad while mirroring; against the master itself it is off by the whole swing:
    for a sine of amplitude A shifted by half its period, e = −2A sin(ωt), RMS √2·A."""
    from exo_ros.recording.session import StatusSample

    period, amplitude, offset = 1.2, 0.2, 0.02
    t = np.arange(0.0, 8.0, 0.002)
    ns = np.round(t * 1e9).astype(np.int64)
    nan = np.full(len(t), math.nan)
    master = 0.8 + amplitude * np.sin(2 * np.pi * t / period)
    slave = 0.8 + amplitude * np.sin(2 * np.pi * (t - period / 2) / period) + offset

    def status(at, mode, level=OK, period_s=f"{period:.3f}"):
        values = {"mode": mode, "ramp": "1.00", "engage": "1.00", "gait_period_s": period_s}
        return StatusSample(round(at * 1e9), "exo_controller: control", level, "",
                            tuple(values.items()))

    statuses = ([status(0.0, "mirror_gait", WARN, "n/a"), status(1.0, "mirror_gait", WARN)]
                + [status(s, "mirror_gait") for s in range(2, 9)])
    session = SessionData(source="memory", start_ns=0, end_ns=int(ns[-1]), series={
        "/master/joint_states": {"knee": JointSeries(ns, ns, master, nan, nan)},
        "/slave/joint_states": {"knee": JointSeries(ns, ns, slave, nan, nan)},
    }, statuses=statuses)
    knee = compute_metrics(session).joints["knee"]
    assert knee.following_rms_error == pytest.approx(offset, abs=1e-4)
    # following from the first regular status (2 s) to the last (8 s): 6 s of 2 ms samples
    assert abs(knee.following_samples - 3000) <= 1
    assert knee.rms_error == pytest.approx(math.sqrt(2) * amplitude, rel=0.02)


def test_the_reference_delay_is_half_the_latest_mirror_gait_period():
    from exo_ros.recording.metrics import reference_delay
    from exo_ros.recording.session import StatusSample

    def status(at, mode, period):
        return StatusSample(round(at * 1e9), "exo_controller: control", OK, "",
                            (("mode", mode), ("gait_period_s", period)))

    statuses = [status(1.0, "mirror_gait", "1.000"), status(2.0, "mirror_gait", "1.400"),
                status(3.0, "follow", "1.400"), status(4.0, "mirror_gait", "n/a")]
    t = (np.array([0.5, 1.5, 2.5, 3.5, 4.5]) * 1e9).astype(np.int64)
    assert reference_delay(statuses, t).tolist() == [0, 500_000_000, 700_000_000, 0, 0]


def test_the_estop_in_a_bag_is_the_or_of_its_sources_and_names_who_pressed(tmp_path):
    """A heartbeat source saying "released" at 20 Hz does not clear a one-shot press in the
    report (as it does not on the nodes): the e-stop stays engaged until the press is released
    by name, and the event names the source that pressed.
    """
    def source(t_ns, name, pressed, sequence, release_all=False):
        values = {"sequence": str(sequence)}
        if release_all:
            values["release_all"] = "true"
        return ("/estop/sources", t_ns, diagnostic_array(
            t_ns, [(name, 2 if pressed else 0, "", values)]))

    entries = [source(T0 + i * 50_000_000, "heartbeat", False, i) for i in range(100)]
    press, release = T0 + 1_010_000_000, T0 + 3_010_000_000  # between two heartbeats
    entries += [source(press, "oneshot", True, 1), source(release, "oneshot", False, 2)]
    entries.append(("/master/joint_states", T0, joint_state(T0, ["knee"], [0.1], [0.0])))
    session = load_session(write_bag(tmp_path / "bag", entries))
    level = dict(session.estop)
    assert not level[T0 + 950_000_000]
    assert all(engaged for t, engaged in session.estop if press <= t < release)
    assert not level[T0 + 3_050_000_000]  # released by name
    assert session.estop_presses == [(press, "oneshot")]
    events = [e for e in compute_metrics(session).events if e.level == "ESTOP"]
    assert [(round(e.time - (press - session.start_ns) * 1e-9, 6), e.message) for e in events] \
        == [(0.0, "e-stop engaged (pressed by oneshot)")]


def test_the_master_link_reads_master_stale_and_the_message_only_in_old_bags():
    """The control status's `master_stale` key decides, whatever the message says (a message
    is for people); a bag recorded before the key existed is read by its message."""
    from exo_ros.control.diagnostics import CONTROL_STATUS, ControlKey
    from exo_ros.recording.metrics import master_link
    from exo_ros.recording.session import StatusSample

    def status(t, stale=None, message="mode follow"):
        values = {ControlKey.MODE: "follow", ControlKey.WARNINGS: "none",
                  **dict.fromkeys(ControlKey.MASTER_AGE_AT_USE, "5.00")}
        if stale is not None:
            values[ControlKey.MASTER_STALE] = stale
        return StatusSample(round(t * 1e9), CONTROL_STATUS, OK, message, tuple(values.items()))

    hidden = "driver inactive: zero torque; re-engages from the measured pose once it is back"
    assert master_link([status(0.0, "false"), status(0.5, "true", message=hidden),
                        status(1.0, "false")]).fallbacks == 1
    assert master_link([status(0.0, "false"), status(0.5, "false", message="master data stale"),
                        status(1.0, "false")]).fallbacks == 0
    old = [status(0.0), status(0.5, message="master data stale: hold"), status(1.0)]
    assert master_link(old).fallbacks == 1
