"""exo_console's runner over nodes already on the graph (exo_ros.nodes.exo_console.GraphRunner)
with a stand-in for the console node: the release refused while another node publishes on
/estop, the nodes' patient checked before recording, the reset's explicit steps, the finish's
controlled stop. No process: the calls the runner makes are recorded.
"""

import pytest
from paths import PATIENTS

from exo_ros.console.live import LiveState
from exo_ros.console.patients import list_patients
from exo_ros.console.requests import StartRequest
from exo_ros.console.words import BUS_STATUS, CONTROL_STATUS
from exo_ros.nodes.exo_console import GraphRunner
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

    def call(self, service, srv_type, request=None, timeout=5.0):
        self.log.append(("call", service, getattr(getattr(request, "transition", None), "id",
                                                  None)))

        class Answer:
            success = True
            message = f"{service} ok"

        return Answer()


def request(key="subject2_65kg_170cm"):
    entry = next(p for p in list_patients(PATIENTS) if p.key == key)
    return StartRequest(entry, "knee_sine_20deg_0p5hz", 0.5, "assist", "high")


def test_release_is_refused_while_another_node_publishes_on_estop():
    node = FakeNode(publishers=2)
    runner = GraphRunner(node)
    runner.press_estop(True)  # a press is never refused
    with pytest.raises(ConfigError, match="1 other publisher"):
        runner.press_estop(False)
    assert node.log == [("press", True)]
    node.publishers = 1  # only the console's own publisher
    runner.press_estop(False)
    assert node.log[-1] == ("press", False)


def test_a_start_for_another_patient_than_the_nodes_is_refused_before_recording(tmp_path):
    node = FakeNode(patient="subject1")
    runner = GraphRunner(node)
    with pytest.raises(ConfigError, match="set up for patient 'subject1', not 'subject2'"):
        runner.start_session(request(), tmp_path / "s")
    assert not (tmp_path / "s").exists() and runner.folder is None
    assert node.log == [("get", "exo_controller", "patient.id")]


def test_the_reset_after_an_e_stop_re_activates_the_driver_then_resets_the_controller():
    from lifecycle_msgs.msg import Transition

    node = FakeNode()
    node.live.on_status(BUS_STATUS, 2, "FAULT ESTOP", {"state": "fault", "fault": "ESTOP",
                                                        "estop": "False"})
    runner = GraphRunner(node)
    waited = []

    def fresh_states(timeout=3.0):  # the re-activated driver's first states, then the reset
        waited.append([c[1] for c in node.log])
        return True

    runner.wait_for_slave_states = fresh_states
    said = runner.reset()
    assert waited == [["/can_driver/change_state", "/can_driver/change_state"]]
    assert [c[1:] for c in node.log] == [
        ("/can_driver/change_state", Transition.TRANSITION_DEACTIVATE),
        ("/can_driver/change_state", Transition.TRANSITION_ACTIVATE),
        ("/exo_controller/reset", None)]
    assert said == ("motors deactivate: done; motors activate: done; controller: "
                    "/exo_controller/reset ok")


def test_the_reset_after_another_fault_is_the_drivers_own():
    node = FakeNode()
    node.live.on_status(BUS_STATUS, 2, "FAULT REPLY_TIMEOUT",
                        {"state": "fault", "fault": "REPLY_TIMEOUT", "estop": "False"})
    said = GraphRunner(node).reset()
    assert [c[1] for c in node.log] == ["/can_driver/reset", "/exo_controller/reset"]
    assert said.startswith("motors: /can_driver/reset ok")


def test_waiting_for_the_legs_states_after_a_re_activation():
    node = FakeNode()
    runner = GraphRunner(node)
    assert runner.wait_for_slave_states(timeout=0.05) is False
    node.live.on_slave(["knee", "ankle"], [0.5, 0.0], [1.0, 0.0])
    assert runner.wait_for_slave_states(timeout=0.05) is True


def test_the_finish_is_the_controllers_operator_stop():
    node = FakeNode()
    GraphRunner(node).controlled_stop()
    assert node.log == [("set", "exo_controller", {"mode": "off"})]
