"""exo_console's session over nodes already on the graph (exo_ros.console.graph.GraphSession)
with stand-ins for the console node and the bag: the release refused while another node
publishes on /estop, the nodes' patient checked before recording, the reset's explicit steps,
the finish's controlled stop, the event record. No ROS: the calls the session makes are
recorded.
"""

import pytest
from paths import PATIENTS

from exo_ros.console.graph import GraphSession, event_record
from exo_ros.console.live import ConsoleEvent, LiveState
from exo_ros.console.patients import list_patients
from exo_ros.console.requests import StartRequest
from exo_ros.console.words import BUS_STATUS, CONTROL_STATUS
from exo_ros.diagnostics import Level
from exo_ros.schema import ConfigError


class FakeNode:
    def __init__(self, publishers=1, patient="subject2"):
        self.live = LiveState()
        self.publishers = publishers
        self.patient = patient
        self.log = []

    def count_publishers(self, topic):
        return self.publishers

    def press(self, pressed):
        self.log.append(("press", pressed))

    def get_parameter_value(self, node, name):
        self.log.append(("get", node, name))
        return self.patient

    def set_parameters(self, node, **values):
        self.log.append(("set", node, values))
        if values.get("mode") == "off":
            self.live.on_status(CONTROL_STATUS, 0, "mode off",
                                {"mode": "off", "faults": "none", "stop": "none",
                                 "estop": "False", "driver": "ok"})

    def change_state(self, node, transition):
        self.log.append(("change_state", node, transition))
        return True

    def trigger(self, service):
        self.log.append(("trigger", service))
        return f"{service} ok"


class FakeRecording:
    def __init__(self):
        self.log = []

    def start(self, folder, metadata, patient_yaml):
        self.log.append(("start", folder, dict(metadata), patient_yaml))

    def stop(self, folder):
        self.log.append(("stop", folder))
        return folder / "report.md"


def session(node, recording=None):
    return GraphSession(node, recording or FakeRecording())


def request(key="subject2_65kg_170cm"):
    entry = next(p for p in list_patients(PATIENTS) if p.key == key)
    return StartRequest(entry, "knee_sine_20deg_0p5hz", 0.5, "assist", "high")


def test_release_is_refused_while_another_node_publishes_on_estop():
    node = FakeNode(publishers=2)
    runner = session(node)
    runner.press_estop(True)  # a press is never refused
    with pytest.raises(ConfigError, match="1 other publisher"):
        runner.press_estop(False)
    assert node.log == [("press", True)]
    node.publishers = 1  # only the console's own publisher
    runner.press_estop(False)
    assert node.log[-1] == ("press", False)


def test_a_start_for_another_patient_than_the_nodes_is_refused_before_recording(tmp_path):
    node = FakeNode(patient="subject1")
    runner = session(node)
    with pytest.raises(ConfigError, match="set up for patient 'subject1', not 'subject2'"):
        runner.start_session(request(), tmp_path / "s")
    assert not (tmp_path / "s").exists() and runner.folder is None
    assert node.log == [("get", "exo_controller", "patient.id")]


def test_the_reset_after_an_e_stop_re_activates_the_driver_then_resets_the_controller():
    node = FakeNode()
    node.live.on_status(BUS_STATUS, 2, "FAULT ESTOP", {"state": "fault", "fault": "ESTOP",
                                                        "estop": "False"})
    runner = session(node)
    waited = []

    def fresh_states(timeout=3.0):  # the re-activated driver's first states, then the reset
        waited.append(list(node.log))
        return True

    runner.wait_for_slave_states = fresh_states
    said = runner.reset()
    assert waited == [[("change_state", "can_driver", "deactivate"),
                       ("change_state", "can_driver", "activate")]]
    assert node.log[2:] == [("trigger", "/exo_controller/reset")]
    assert said == ("motors deactivate: done; motors activate: done; controller: "
                    "/exo_controller/reset ok")


def test_the_reset_after_another_fault_is_the_drivers_own():
    node = FakeNode()
    node.live.on_status(BUS_STATUS, 2, "FAULT REPLY_TIMEOUT",
                        {"state": "fault", "fault": "REPLY_TIMEOUT", "estop": "False"})
    said = session(node).reset()
    assert node.log == [("trigger", "/can_driver/reset"), ("trigger", "/exo_controller/reset")]
    assert said.startswith("motors: /can_driver/reset ok")


def test_waiting_for_the_legs_states_after_a_re_activation():
    node = FakeNode()
    runner = session(node)
    assert runner.wait_for_slave_states(timeout=0.05) is False
    node.live.on_slave(["knee", "ankle"], [0.5, 0.0], [1.0, 0.0])
    assert runner.wait_for_slave_states(timeout=0.05) is True


def test_the_finish_is_the_controllers_operator_stop():
    node = FakeNode()
    session(node).controlled_stop()
    assert node.log == [("set", "exo_controller", {"mode": "off"})]


def test_a_start_records_then_sets_the_mode_and_the_finish_closes_the_bag(tmp_path):
    node = FakeNode()
    recording = FakeRecording()
    runner = session(node, recording)
    req = request()
    runner.start_session(req, tmp_path / "s")
    ((what, folder, metadata, text),) = recording.log
    assert (what, folder) == ("start", tmp_path / "s") and runner.recording_active
    assert text == req.patient.path.read_text(encoding="utf-8")
    assert metadata["exo_ros.recorder"] == "exo_console" and metadata["exo_ros.mode"] == "assist"
    assert metadata["exo_ros.patient_yaml"] == text
    (setting,) = [c for c in node.log if c[0] == "set"]
    assert setting[2]["mode"] == "assist" and "assist.error_gain" in setting[2]
    assert runner.finish_session() == tmp_path / "s" / "report.md"
    assert recording.log[-1] == ("stop", tmp_path / "s") and not runner.recording_active
    assert node.log[-1] == ("set", "exo_controller", {"mode": "off"})


def test_a_mode_the_controller_refuses_closes_the_bag_again(tmp_path):
    node = FakeNode()

    def refuse(node_name, **values):
        raise ConfigError(f"{node_name} refused mode")

    node.set_parameters = refuse
    recording = FakeRecording()
    runner = session(node, recording)
    with pytest.raises(ConfigError, match="refused mode"):
        runner.start_session(request(), tmp_path / "s")
    assert [c[0] for c in recording.log] == ["start", "stop"] and not runner.recording_active


def test_an_event_is_one_ok_record_with_its_source_and_time():
    record = event_record(ConsoleEvent(12.3456, "stop", "127.0.0.1", "STOP pressed"))
    assert record.level == Level.OK and record.name == "exo_console: stop"
    assert record.message == "STOP pressed" and record.hardware_id == "exo_console"
    assert record.values == (("source", "127.0.0.1"), ("time", "12.346"))
