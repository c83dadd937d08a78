"""The console's session actions over nodes already on the graph, without ROS.

`GraphSession` is the `SessionRunner` of `exo_console` on the device: the release refused while
another node publishes on /estop, the nodes' patient checked before recording, the mode (and,
for assist, the adaptation rate) set through the controller's own parameters, the finish as the
controller's operator stop, the reset's explicit steps. What it calls is a `Graph` (the console
node: parameters, services, /estop, /console/events) and a `Recording` (the session's bag);
`exo_ros.nodes.exo_console` supplies both, a test supplies stand-ins.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, Protocol

from exo_ros.console.live import ConsoleEvent, LiveState
from exo_ros.console.requests import ASSISTANCE, StartRequest
from exo_ros.diagnostics import DiagRecord, Level, values_of
from exo_ros.recording.session import PATIENT_FILE
from exo_ros.schema import ConfigError

EVENTS_TOPIC = "/console/events"
CONTROLLER, DRIVER = "exo_controller", "can_driver"
#: How long a reset waits for the re-activated driver's first joint states, s.
RESET_WAIT = 3.0
#: The longest controlled stop (the controller's stop_time is at most 5 s) plus margin, s.
FINISH_WAIT = 6.0

Transition = Literal["deactivate", "activate"]


class Graph(Protocol):
    """The console node as the session sees it (ConfigError: a call failed, with why)."""

    live: LiveState

    def count_publishers(self, topic: str) -> int:
        """Publishers on `topic`, the console's own included."""

    def press(self, pressed: bool) -> None:
        """Publish /estop."""

    def publish_event(self, event: ConsoleEvent) -> None:
        """Publish one action on /console/events."""

    def get_parameter_value(self, node: str, name: str) -> Any:
        """One parameter of `node`."""

    def set_parameters(self, node: str, **values: Any) -> None:
        """Set parameters on `node` (ConfigError with the node's reason when refused)."""

    def change_state(self, node: str, transition: Transition) -> bool:
        """A lifecycle transition of `node`; whether it succeeded."""

    def trigger(self, service: str) -> str:
        """Call a std_srvs/Trigger service; its answer's message."""


class Recording(Protocol):
    """The session's bag (the session topics and the console's events) and its report."""

    def start(self, folder: Path, metadata: Mapping[str, str], patient_yaml: str) -> None:
        """Start recording into folder/bag, the patient file beside it."""

    def stop(self, folder: Path) -> Path:
        """Close the bag and write the report into `folder`; returns report.md."""


def event_record(event: ConsoleEvent) -> DiagRecord:
    """One console action as the record /console/events carries (and the bag keeps)."""
    return DiagRecord(Level.OK, f"exo_console: {event.action}", event.detail, "exo_console",
                      values_of({"source": event.source, "time": f"{event.time:.3f}"}))


def bag_metadata(request: StartRequest, patient_yaml: str,
                 extra: Mapping[str, str]) -> dict[str, str]:
    """The session bag's custom data: who recorded, the patient file itself, the exercise."""
    return {"exo_ros.recorder": "exo_console", "exo_ros.patient_file": PATIENT_FILE,
            "exo_ros.patient_source": str(request.patient.path),
            "exo_ros.patient_yaml": patient_yaml, "exo_ros.exercise": request.exercise,
            "exo_ros.mode": request.mode, **extra}


def mode_values(request: StartRequest) -> dict[str, Any]:
    """The controller parameters a start sets: the mode, and assist's adaptation rate."""
    values: dict[str, Any] = {"mode": request.mode}
    if request.mode == "assist":
        values["assist.error_gain"] = ASSISTANCE[request.assistance]
    return values


def has_slave_states(snapshot: Mapping[str, Any]) -> bool:
    """The leg's joint states are fresh (every joint has a slave angle)."""
    return all(j["slave_deg"] is not None for j in snapshot["joints"].values())


def stop_over(snapshot: Mapping[str, Any]) -> bool:
    """The controlled stop has ended, or there was nothing to lower (the motors are off)."""
    return snapshot["motors"] == "off" or (snapshot["mode"] == "off"
                                           and not snapshot["status"].startswith("stopping"))


def driver_in_estop(live: LiveState) -> bool:
    """The driver holds an e-stop (then a reset re-activates it rather than ~/reset): its own
    bus record shows the latch (`LiveState.driver_estop_latched`), or the e-stop is engaged.
    """
    return live.driver_estop_latched() or live.snapshot()["estop"]["engaged"]


class GraphSession:
    """Session actions over nodes already running on the graph (the device's launch).

    Start: records the session topics and the console's events into the session folder and
    sets the controller's mode (the nodes' patient must be the one picked). Finish: mode off
    (the controller's operator stop: a controlled stop), the bag closed, the report made.
    """

    def __init__(self, graph: Graph, recording: Recording,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.graph = graph
        self.recording = recording
        self._clock = clock
        self._sleep = sleep
        self.folder: Path | None = None

    @property
    def recording_active(self) -> bool:
        """A session's bag is open."""
        return self.folder is not None

    def press_estop(self, pressed: bool) -> None:
        """/estop from the console node. A release is refused while another node publishes
        on /estop: the anonymous source is one source, and /estop false would release that
        node's press too (a button bridge's), which only its own release may do.
        """
        if not pressed:
            others = self.graph.count_publishers("/estop") - 1
            if others > 0:
                raise ConfigError(f"{others} other publisher(s) on /estop: a release from here "
                                  "would release their press too; release it where it was "
                                  "pressed (or exo_estop --release --all)")
        self.graph.press(pressed)

    def record_event(self, event: ConsoleEvent) -> None:
        """On /console/events, which the session's recorder writes into its bag."""
        self.graph.publish_event(event)

    def start_recording(self, request: StartRequest, folder: Path,
                        extra: Mapping[str, str]) -> None:
        """The session's bag: the session topics and the console's events."""
        text = request.patient.path.read_text(encoding="utf-8")
        self.recording.start(folder, bag_metadata(request, text, extra), text)
        self.folder = folder

    def stop_recording(self) -> Path:
        """Close the bag and write the report beside it; returns report.md."""
        assert self.folder is not None
        folder, self.folder = self.folder, None
        return self.recording.stop(folder)

    def start_session(self, request: StartRequest, folder: Path) -> None:
        """Check the nodes' patient, record, set the mode (the page's values, the node's
        validation).
        """
        running = self.graph.get_parameter_value(CONTROLLER, "patient.id")
        if running != request.patient.id:
            raise ConfigError(f"the running nodes are set up for patient {running!r}, not "
                              f"{request.patient.id!r}: restart them with that patient file")
        self.start_recording(request, folder, {})
        try:
            self.graph.set_parameters(CONTROLLER, **mode_values(request))
        except ConfigError:
            self.stop_recording()
            raise

    def controlled_stop(self) -> None:
        """Mode off: the controller's operator stop; waits for it to end (not at all when
        the motors are already off: after an e-stop or a driver fault there is nothing to
        lower).
        """
        self.graph.set_parameters(CONTROLLER, mode="off")
        deadline = self._clock() + FINISH_WAIT
        while self._clock() < deadline:
            if stop_over(self.graph.live.snapshot()):
                break
            self._sleep(0.05)

    def finish_session(self) -> Path:
        """Controlled stop, then the bag and the report."""
        try:
            self.controlled_stop()
        finally:
            report = self.stop_recording()
        return report

    def wait_for_slave_states(self, timeout: float = RESET_WAIT) -> bool:
        """Until the leg's joint states are fresh again (False after `timeout`)."""
        deadline = self._clock() + timeout
        while self._clock() < deadline:
            if has_slave_states(self.graph.live.snapshot()):
                return True
            self._sleep(0.02)
        return False

    def reset(self) -> str:
        """The explicit re-enable: the driver re-activated after an e-stop (or its ~/reset
        for another fault), then the controller's ~/reset. Each answer is said.
        """
        said = []
        if driver_in_estop(self.graph.live):
            transitions: tuple[Transition, ...] = ("deactivate", "activate")
            for label in transitions:
                try:
                    ok = self.graph.change_state(DRIVER, label)
                except ConfigError as exc:
                    said.append(f"motors: {exc}")
                    break
                said.append(f"motors {label}: {'done' if ok else 'refused (see the log)'}")
            # The controller's reset clears its lost-data latch only if the leg's data is
            # fresh by then: wait for the re-activated driver's first states.
            self.wait_for_slave_states()
        else:
            try:
                said.append(f"motors: {self.graph.trigger(f'/{DRIVER}/reset')}")
            except ConfigError as exc:
                said.append(f"motors: {exc}")
        try:
            said.append(f"controller: {self.graph.trigger(f'/{CONTROLLER}/reset')}")
        except ConfigError as exc:
            said.append(f"controller: {exc}")
        return "; ".join(said)


__all__ = ["CONTROLLER", "DRIVER", "EVENTS_TOPIC", "FINISH_WAIT", "RESET_WAIT", "Graph",
           "GraphSession", "Recording", "bag_metadata", "driver_in_estop", "event_record",
           "has_slave_states", "mode_values", "stop_over"]
