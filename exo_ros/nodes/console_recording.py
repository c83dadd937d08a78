"""exo_console's session bag (`exo_ros.nodes.exo_console`): a recorder node on the console's
context, its own executor and thread, recording the session topics and /console/events, then
closed into the session's report. The rules around it are `exo_ros.console.graph`'s.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rclpy.node import Node

from exo_ros.console.graph import EVENTS_TOPIC


class BagRecording:
    """The session's bag on the console's context: a recorder node on its own executor and
    thread (the session topics and /console/events), closed into the report.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self._recording: tuple[Any, Any, threading.Event, threading.Thread, Any] | None = None

    def start(self, folder: Path, metadata: Mapping[str, str], patient_yaml: str) -> None:
        """Record into folder/bag, the patient file beside the bag."""
        from exo_ros.nodes.run import make_executor
        from exo_ros.recording.bag import BackgroundWriter, BagWriter
        from exo_ros.recording.recorder import RecorderNode
        from exo_ros.recording.schemas import SESSION_TOPICS
        from exo_ros.recording.session import PATIENT_FILE

        folder.mkdir(parents=True, exist_ok=True)
        bag_dir = folder / "bag"
        writer = BagWriter(bag_dir, custom_data=dict(metadata))
        (bag_dir / PATIENT_FILE).write_text(patient_yaml, encoding="utf-8")
        background = BackgroundWriter(writer)
        topics: dict[str, str | None] = {
            **SESSION_TOPICS, EVENTS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray"}
        recorder = RecorderNode(topics, background, context=self.node.context)
        executor = make_executor(False, self.node.context)  # serialized subscriptions
        executor.add_node(recorder)
        halt = threading.Event()

        def spin() -> None:
            while not halt.is_set() and self.node.context.ok():
                executor.spin_once(timeout_sec=0.05)

        thread = threading.Thread(target=spin, name="exo_console-recorder", daemon=True)
        thread.start()
        self._recording = (recorder, background, halt, thread, executor)

    def stop(self, folder: Path) -> Path:
        """Close the bag and write the report beside it; returns report.md."""
        from exo_ros.recording.report import make_report

        assert self._recording is not None
        recorder, background, halt, thread, executor = self._recording
        self._recording = None
        recorder.finish()
        halt.set()
        thread.join(2.0)
        with contextlib.suppress(Exception):
            executor.remove_node(recorder)
        recorder.destroy_node()
        background.close()
        return make_report(folder / "bag", folder).markdown


__all__ = ["BagRecording"]
