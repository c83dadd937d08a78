"""`exo_report --progress`: several synthetic sessions of one patient with a known trend."""

import csv
import math

import pytest
from paths import PATIENTS

from exo_ros.cli import exo_report
from exo_ros.recording.progress import ProgressError, load_progress
from exo_ros.recording.synthetic import exercise_session, write_bag

DAY = 86_400 * 10**9
T0 = 1_700_000_000 * 10**9
SUBJECT1 = (PATIENTS / "subject1_90kg_190cm.yaml").read_text()
SUBJECT2 = (PATIENTS / "subject2_65kg_170cm.yaml").read_text()

#: Week by week: range of motion up, tracking error down, participation up, assistance down.
#: (week, amplitude knee/ankle rad, tracking offset rad, patient share, assist kp or None,
#:  faults, with /slave/patient_effort)
WEEKS = [
    (0, 0.20, 0.040, 0.20, 30.0, 3, True),
    (1, 0.25, 0.030, 0.30, 24.0, 2, False),  # no participation estimate recorded that day
    (2, 0.30, 0.020, 0.40, 20.0, 1, True),
    (3, 0.35, 0.010, 0.55, None, 0, True),  # follow mode: no assistance level
]


def write_session(root, name, week, amplitude, offset, share, kp, faults, effort,
                  patient=SUBJECT1, folder=True):
    """An exo_sim-like session folder (NAME/bag/) or a bare bag, its patient file stored."""
    entries = exercise_session(T0 + week * 7 * DAY, duration=8.0, rate=100.0,
                               amplitude={"knee": amplitude, "ankle": amplitude / 2},
                               tracking_offset=offset, share=share, faults=faults,
                               patient_effort=effort,
                               assist_kp=None if kp is None else {"knee": kp, "ankle": kp / 4})
    target = root / name / "bag" if folder else root / name
    write_bag(target, entries, custom_data={"exo_ros.patient_yaml": patient})
    return root / name


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    # Named so that name order is not time order; the second-week one is a bare bag.
    names = ["zeta", "alpha", "mid", "beta"]
    return [write_session(root, name, *week, folder=name != "alpha")
            for name, week in zip(names, WEEKS, strict=True)]


def test_progress_table_follows_the_construction_in_time_order(sessions, tmp_path, capsys):
    out = tmp_path / "progress"
    shuffled = [sessions[i] for i in (2, 0, 3, 1)]
    assert exo_report.main(["--progress", *map(str, shuffled), "--out", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[0] == \
        "patient subject1: 4 sessions, 2023-11-14 22:13 to 2023-12-05 22:13 UTC"
    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["source"] for r in rows] == [str(s) for s in sessions]  # time order
    assert [r["start_utc"] for r in rows] == [
        "2023-11-14T22:13:20Z", "2023-11-21T22:13:20Z", "2023-11-28T22:13:20Z",
        "2023-12-05T22:13:20Z"]
    for row, (_, amplitude, offset, share, kp, faults, effort) in zip(rows, WEEKS, strict=True):
        assert row["patient"] == "subject1"
        assert int(row["repetitions"]) == 2  # 8 s at 0.5 Hz: crossings at 2, 4 and 6 s
        for joint, a in (("knee", amplitude), ("ankle", amplitude / 2)):
            assert float(row[f"{joint}_rom_deg"]) == pytest.approx(math.degrees(2 * a),
                                                                   rel=5e-4)
            assert float(row[f"{joint}_rms_error_deg"]) == pytest.approx(math.degrees(offset),
                                                                         rel=1e-5)
            if effort:
                assert float(row[f"{joint}_patient_share_pct"]) == pytest.approx(100 * share,
                                                                                abs=1e-3)
            else:
                assert row[f"{joint}_patient_share_pct"] == ""
        assert row["knee_assist_kp"] == ("" if kp is None else f"{kp:g}")
        assert row["ankle_assist_kp"] == ("" if kp is None else f"{kp / 4:g}")
        assert int(row["faults"]) == faults and int(row["warnings"]) == 0
    md = (out / "progress.md").read_text()
    table = [line for line in md.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [line.split(" | ")[2] for line in table] == [f"`{s}`" for s in sessions]
    assert "| 22.9 | 11.5 | 2.29 | 2.29 | 20.0 | 20.0 | 30.0 | 7.5 | 0 | 3 |" in table[0]
    assert "| n/a | n/a | 24.0 | 6.0 | 0 | 2 |" in table[1]
    assert "![Progress across sessions](progress.png)" in md
    assert (out / "progress.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_mix_of_patients_is_refused(sessions, tmp_path, capsys):
    other = write_session(tmp_path, "other", 5, 0.3, 0.02, 0.5, None, 0, True,
                          patient=SUBJECT2)
    out = tmp_path / "out"
    assert exo_report.main(["--progress", str(sessions[0]), str(sessions[2]), str(other),
                            "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("exo_report: sessions of 2 different patients (subject1: ")
    assert f"subject2: {other})" in err
    assert not out.exists()


def test_a_session_without_a_patient_file_is_refused(sessions, tmp_path):
    anonymous = tmp_path / "anonymous"
    write_bag(anonymous, exercise_session(T0 + 40 * DAY, duration=3.0, rate=50.0))
    with pytest.raises(ProgressError, match=f"{anonymous}: no patient file stored"):
        load_progress([sessions[0], anonymous])


def test_the_same_session_twice_is_refused(sessions):
    with pytest.raises(ProgressError, match="given twice"):
        load_progress([sessions[0], sessions[0] / "bag"])


def test_cli_misuse_exits_2_with_one_line(sessions, tmp_path, capsys):
    cases = [
        ([str(sessions[0]), str(sessions[2]), "--out", str(tmp_path / "a")],
         "exo_report: one bag at a time (2 given)"),
        (["--progress", "--recover", str(sessions[0]), "--out", str(tmp_path / "b")],
         "exo_report: --recover works on one bag"),
        (["--progress", str(sessions[0]), str(tmp_path / "missing"), "--out",
          str(tmp_path / "c")], f"exo_report: {tmp_path / 'missing'}: no such bag"),
    ]
    for argv, start in cases:
        assert exo_report.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(start) and err.count("\n") == 1, err
