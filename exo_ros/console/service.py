"""The console's actions, between the web page and the graph: validate, log, record, act.

Every action is one `ConsoleEvent` (time, action, who), logged and handed to the runner, which
records it in the session's bag. The runner (`exo_ros.nodes.exo_console`) is the only part that
touches ROS; here are the rules: what can be started when, and the explicit steps after STOP.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from exo_ros.console.live import ConsoleEvent, LiveState
from exo_ros.console.patients import PatientEntry, list_patients, new_session_dir, sessions_of
from exo_ros.console.requests import RequestError, StartRequest, validate_start
from exo_ros.schema import ConfigError

#: What the page says about releasing STOP (the README's e-stop recovery, in steps).
RELEASE_STEPS = (
    "1. Make sure the patient is safe and nobody touches the device.",
    "2. Release STOP here (an e-stop pressed elsewhere must be released there too).",
    "3. Press Reset: the controller's fault is cleared and the motors are re-enabled; torque "
    "ramps in from the pose the leg is at.",
)


class SessionRunner(Protocol):
    """The graph side of the console's actions (implemented by the node)."""

    def press_estop(self, pressed: bool) -> None:
        """Publish /estop (true: STOP; false: release this console's press)."""

    def start_session(self, request: StartRequest, folder: Path) -> None:
        """Start recording into folder/bag and the exercise (ConfigError: refused, why)."""

    def finish_session(self) -> Path:
        """Controlled stop, bag closed, report written into the folder; returns report.md."""

    def reset(self) -> str:
        """The explicit re-enable after an e-stop or fault; what it did, in words."""

    def record_event(self, event: ConsoleEvent) -> None:
        """Put the event into the session's bag (when one is recording)."""


class ConsoleService:
    """The rules of the page's actions over one `SessionRunner`."""

    def __init__(self, runner: SessionRunner, live: LiveState, patients_dir: Path,
                 exercises_file: Path, torque_limits: Mapping[str, float] | None = None,
                 log: Callable[[str], None] = print,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.runner = runner
        self.live = live
        self.patients_dir = patients_dir
        self.exercises_file = exercises_file
        self.torque_limits = torque_limits
        self._log = log
        self._wall = wall_clock
        self._lock = threading.Lock()  # one action at a time (STOP never waits for it)
        self.folder: Path | None = None
        self.request: StartRequest | None = None
        self.last_report: Path | None = None

    # ----- the record of every action ------------------------------------------------------

    def event(self, action: str, source: str, detail: str = "") -> ConsoleEvent:
        """Log an action and hand it to the runner for the bag."""
        ev = ConsoleEvent(self._wall(), action, source, detail)
        self._log(f"exo_console: {ev.line()}")
        try:
            self.runner.record_event(ev)
        except Exception as exc:  # the log line stands; the bag may be closing
            self._log(f"exo_console: event not recorded in the bag: {exc}")
        return ev

    # ----- reads -----------------------------------------------------------------------------

    def patients(self) -> list[PatientEntry]:
        """The patients directory, validated."""
        return list_patients(self.patients_dir, self.torque_limits)

    def exercises(self) -> list[str]:
        """The exercise names of the exercises file."""
        from exo_ros.master.trajectory import load_exercises

        return sorted(load_exercises(self.exercises_file))

    # ----- actions ---------------------------------------------------------------------------

    def stop(self, source: str) -> None:
        """STOP: /estop true at once, whatever else is going on (no lock, no validation)."""
        self.runner.press_estop(True)
        self.live.console_pressed = True
        self.event("stop", source, "STOP pressed: /estop true")

    def release(self, source: str) -> str:
        """Release this console's STOP (only its own press; Reset is a separate step); the
        runner's refusal (ConfigError) leaves it pressed.
        """
        try:
            self.runner.press_estop(False)
        except ConfigError as exc:
            self.event("refused", source, f"release: {exc}")
            raise RequestError(str(exc)) from None
        self.live.console_pressed = False
        self.event("release", source, "STOP released: /estop false")
        return "STOP released. Press Reset to re-enable the motors once every e-stop is released."

    def reset(self, source: str) -> str:
        """The explicit re-enable step."""
        if self.live.console_pressed:
            raise RequestError("STOP is still pressed on this console: release it first")
        with self._lock:
            said = self.runner.reset()
        self.event("reset", source, said)
        return said

    def start(self, body: Any, source: str) -> str:
        """Validate and start a session; RequestError with the reason otherwise."""
        with self._lock:
            if self.folder is not None:
                raise RequestError("a session is running: finish it first")
            if self.live.console_pressed:
                raise RequestError("STOP is pressed: release it before starting")
            try:
                req = validate_start(body, self.patients(), self.exercises_file,
                                     self.torque_limits)
            except RequestError as exc:
                self.event("refused", source, f"start: {exc}")
                raise
            folder = new_session_dir(self.patients_dir, req.patient.id,
                                     time_of(self._wall()))
            try:
                self.runner.start_session(req, folder)
            except ConfigError as exc:
                self.event("refused", source, f"start: {exc}")
                raise RequestError(str(exc)) from None
            self.folder, self.request = folder, req
            self.live.limits = req.patient.limits
            self.live.session = {"state": "running", "folder": str(folder),
                                 "patient": req.patient.key, "request": req.describe()}
            self.event("start", source, req.describe())
            return f"session started: {req.describe()}"

    def finish(self, source: str) -> str:
        """Controlled stop, bag closed, report made."""
        with self._lock:
            if self.folder is None:
                raise RequestError("no session is running")
            self.event("finish", source, "controlled stop, then the bag is closed")
            self.live.session = {**self.live.session, "state": "finishing"}
            folder = self.folder
            try:
                self.last_report = self.runner.finish_session()
            finally:
                self.folder = None
                self.live.session = {"state": "finished", "folder": str(folder),
                                     "patient": self.request.patient.key if self.request
                                     else ""}
            return f"session finished: report {self.last_report}"

    # ----- after the session -----------------------------------------------------------------

    def report(self) -> dict[str, Any] | None:
        """The last report's numbers (metrics.json), its markdown and plot names."""
        if self.last_report is None:
            return None
        out = self.last_report.parent
        metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
        return {"folder": str(out), "markdown": self.last_report.read_text(encoding="utf-8"),
                "metrics": metrics, "plots": sorted(p.name for p in out.glob("*.png"))}

    def progress(self, patient_key: str) -> dict[str, Any]:
        """The `exo_report --progress` view of one patient's sessions (RequestError if none)."""
        from exo_ros.recording.progress import make_progress

        entries = {p.key: p for p in self.patients()}
        entry = entries.get(patient_key)
        if entry is None or entry.error:
            raise RequestError(f"patient {patient_key!r}: no such valid patient file")
        sessions = sessions_of(self.patients_dir, entry.id)
        if not sessions:
            raise RequestError(f"patient {entry.id}: no finished session yet")
        out = self.patients_dir / "sessions" / entry.id / "progress"
        rep = make_progress(sessions, out)
        return {"folder": str(out), "markdown": rep.markdown.read_text(encoding="utf-8"),
                "sessions": len(rep.sessions), "plot": rep.plot.name}


def time_of(wall: float) -> Any:
    """A local datetime for a wall-clock time (session folder names)."""
    from datetime import datetime

    return datetime.fromtimestamp(wall)
