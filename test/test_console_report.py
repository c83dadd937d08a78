"""The console's actions in a session's bag (/console/events) come back in the report: read by
exo_ros.recording.session, listed by .metrics and under "Operator actions" in report.md.
"""

from paths import PATIENTS

from exo_ros.recording.metrics import Action, compute_metrics
from exo_ros.recording.report import make_report
from exo_ros.recording.session import CONSOLE_EVENTS, load_session
from exo_ros.recording.synthetic import diagnostic_array, exercise_session, write_bag

T0 = 1_700_000_000 * 10**9


def test_the_pages_actions_come_back_in_the_report(tmp_path):
    entries = exercise_session(T0, duration=4.0, rate=50.0)
    for offset_s, action, message in ((0.5, "start", "patient subject2, mode follow"),
                                      (2.0, "stop", "STOP pressed: /estop true"),
                                      (3.5, "finish", "controlled stop, then the bag is closed")):
        t = T0 + int(offset_s * 1e9)
        entries.append((CONSOLE_EVENTS, t, diagnostic_array(t, [
            (f"exo_console: {action}", 0, message, {"source": "page at 127.0.0.1",
                                                    "time": f"{t * 1e-9:.3f}"})])))
    bag = write_bag(tmp_path / "bag", entries, custom_data={
        "exo_ros.patient_yaml": (PATIENTS / "subject2_65kg_170cm.yaml").read_text()})
    session = load_session(bag)
    assert [a.name for a in session.actions] == ["exo_console: start", "exo_console: stop",
                                                 "exo_console: finish"]
    assert not any(s.name.startswith("exo_console") for s in session.statuses)
    metrics = compute_metrics(session)
    start = session.start_ns
    assert metrics.actions[1] == Action((T0 + 2_000_000_000 - start) * 1e-9, "stop",
                                        "page at 127.0.0.1", "STOP pressed: /estop true")
    assert not any(e.source.startswith("exo_console") for e in metrics.events)  # no fault
    report = make_report(bag, tmp_path / "out")
    text = report.markdown.read_text()
    assert "## Operator actions (console)" in text
    assert "| stop | page at 127.0.0.1 | STOP pressed: /estop true |" in text
    assert metrics.to_dict()["actions"][0]["action"] == "start"


def test_a_bag_without_the_console_has_no_actions_section(tmp_path):
    bag = write_bag(tmp_path / "bag", exercise_session(T0, duration=3.0, rate=50.0))
    metrics = compute_metrics(load_session(bag))
    assert metrics.actions == ()
    assert "Operator actions" not in make_report(bag, tmp_path / "out").markdown.read_text()
