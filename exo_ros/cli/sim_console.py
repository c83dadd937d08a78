"""`exo_sim --console`: simulated sessions started and finished from the console's page.

The console (`exo_ros.nodes.exo_console`) serves the page; each Start builds a whole simulated
session as `exo_sim` does (sim_plant, can_driver, exo_controller and master_leg in this process
on a python-can `virtual` bus, with the picked patient, exercise, range-of-motion scale and
mode), recorded into the patient's session folder; Finish ends it with the controller's
controlled stop, the driver's safe stop, the bag closed and the report written. Ctrl-C closes
the console after the same safe stop of a running session.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from exo_ros.console.requests import ASSISTANCE, StartRequest
from exo_ros.schema import ConfigError

#: The statuses the page reads (the motors', the controller's) at 5 Hz rather than the nodes'
#: 2 Hz default: a fault reaches the therapist's screen within a fifth of a second.
DIAGNOSTICS_RATE_HZ = 5.0


class SimRunner:
    """A `SessionRunner` that builds each session's simulated nodes (see the module doc)."""

    def __init__(self, node: Any, args: argparse.Namespace, device_path: Path,
                 exercises: Path, sim_timeout: float,
                 damping: Callable[[Path, Path, float, bool], list[Any]],
                 patient_effort: Callable[[str], dict[str, Any]]) -> None:
        from exo_ros.nodes.exo_console import GraphRunner

        self.graph = GraphRunner(node)
        self.node = node
        self.args = args
        self.device_path = device_path
        self.exercises = exercises
        self.sim_timeout = sim_timeout  # exo_sim's watchdog timeouts (host pauses)
        self.damping = damping  # exo_sim's kd overrides for the rate and the patient
        self.patient_effort = patient_effort  # exo_sim's --patient-effort → sim_plant's
        self.channel = f"exo_sim_console_{os.getpid()}"
        self._nodes: list[Any] = []
        self._owners: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._halt: threading.Event | None = None
        self.driver: Any = None

    def press_estop(self, pressed: bool) -> None:
        """/estop from the console node (the session's nodes hear it over DDS)."""
        self.graph.press_estop(pressed)

    def record_event(self, event: Any) -> None:
        """/console/events, recorded by the session's recorder."""
        self.graph.record_event(event)

    def reset(self) -> str:
        """The same explicit steps as on the device (services of the session's nodes)."""
        return self.graph.reset()

    def _spin(self, nodes: list[Any], events: bool, halt: threading.Event) -> None:
        from exo_ros.nodes.run import make_executor

        executor = make_executor(events, self.node.context)
        for n in nodes:
            executor.add_node(n)

        def run() -> None:
            while not halt.is_set() and self.node.context.ok():
                try:
                    executor.spin_once(timeout_sec=0.05)
                except Exception:
                    if halt.is_set() or not self.node.context.ok():
                        break
                    raise

        thread = threading.Thread(target=run, name=f"spin-{nodes[0].get_name()}", daemon=True)
        thread.start()
        self._threads.append(thread)

    def start_session(self, request: StartRequest, folder: Path) -> None:
        """Build and start the simulated session for `request`, recording into folder/bag."""
        from rclpy.parameter import Parameter

        from exo_ros.nodes.can_driver import CanDriverNode
        from exo_ros.nodes.exo_controller import ExoControllerNode
        from exo_ros.nodes.master_leg import MasterLegNode
        from exo_ros.nodes.sim_plant import SimPlantNode

        rate = float(self.args.rate)
        timeout = self.sim_timeout
        common = [Parameter("bus.interface", value="virtual"),
                  Parameter("bus.channel", value=self.channel),
                  Parameter("patient_file", value=str(request.patient.path)),
                  Parameter("exoskeleton_file", value=str(self.device_path))]
        halt = threading.Event()
        self._halt = halt
        sys.setswitchinterval(0.0005)  # as exo_sim: the 1 kHz plant shares the GIL
        try:
            plant = SimPlantNode(parameter_overrides=[
                *common, Parameter("plant.mass_scale", value=float(self.args.plant_mass_scale)),
                *(Parameter(name, value=value) for name, value
                  in self.patient_effort(self.args.patient_effort).items())])
            self._nodes.append(plant)
            self._owners.append(plant)
            self._spin([plant], True, halt)
            self.graph.start_recording(request, folder, {"exo_ros.master": "local",
                                                         "exo_ros.firmware": "device file"})
            self.driver = CanDriverNode(parameter_overrides=[
                *common, Parameter("rate_hz", value=rate),
                Parameter("reply_timeout", value=timeout),
                Parameter("command_timeout", value=timeout),
                Parameter("estop.startup_wait_s", value=0.0),
                Parameter("diagnostics_rate_hz", value=DIAGNOSTICS_RATE_HZ),
                Parameter("homing.check", value=False)])
            self._nodes.append(self.driver)
            if self.driver.complete_startup() != "active":
                raise ConfigError("can_driver did not become active (see its log)")
            controller_params = [
                *common, Parameter("rate_hz", value=rate),
                Parameter("mode", value=request.mode),
                Parameter("state_timeout", value=timeout),
                Parameter("master_timeout", value=timeout),
                Parameter("diagnostics_rate_hz", value=DIAGNOSTICS_RATE_HZ),
                *self.damping(request.patient.path, self.device_path, rate, True)]
            if request.mode == "assist":
                controller_params.append(Parameter("assist.error_gain",
                                                   value=ASSISTANCE[request.assistance]))
            controller = ExoControllerNode(parameter_overrides=controller_params)
            self._nodes.append(controller)
            master = MasterLegNode(parameter_overrides=[
                *common, Parameter("rate_hz", value=rate),
                Parameter("exercise", value=request.exercise),
                Parameter("rom_scale", value=request.rom_scale),
                Parameter("exercises_file", value=str(self.exercises))])
            self._nodes.append(master)
            self._owners.append(master)
            self._spin([self.driver, controller, master], True, halt)
        except Exception:
            self._teardown()
            raise

    def finish_session(self) -> Path:
        """The controller's controlled stop, the driver's safe stop, the bag, the report."""
        began = time.monotonic()
        try:
            with contextlib.suppress(ConfigError):
                self.graph.controlled_stop()
        finally:
            stopped = time.monotonic()
            self._teardown()
        down = time.monotonic()
        # No loop runs any more: the default GIL hand-over (5 ms) for the report's plots,
        # which the 1 kHz plant's 0.5 ms would slow (set again at the next start).
        sys.setswitchinterval(0.005)
        report = self.graph.stop_recording()
        print(f"exo_sim: finish: controlled stop {stopped - began:.1f} s, nodes stopped "
              f"{down - stopped:.1f} s, bag closed and report written "
              f"{time.monotonic() - down:.1f} s", flush=True)
        return report

    def _teardown(self) -> None:
        """Safe stop first (zero torque, motors out of motor mode), then the nodes go."""
        if self.driver is not None:
            self.driver.safe_stop()
        if self._halt is not None:
            self._halt.set()
        for thread in self._threads:
            thread.join(2.0)
        for owner in self._owners:
            with contextlib.suppress(Exception):
                owner.close()
        for n in self._nodes:
            with contextlib.suppress(Exception):
                n.destroy_node()
        self._nodes, self._owners, self._threads = [], [], []
        self.driver, self._halt = None, None

    def close(self) -> Path | None:
        """Ctrl-C with a session running: the safe stop, the bag closed (no report)."""
        if not self.graph.recording_active:
            self._teardown()
            return None
        self._teardown()
        return self.graph.stop_recording()


def run_console(args: argparse.Namespace, sim_timeout: float,
                damping: Callable[[Path, Path, float, bool], list[Any]],
                patient_effort: Callable[[str], dict[str, Any]]) -> int:
    """Serve the console with simulated sessions behind it, until Ctrl-C (`sim_timeout`,
    `damping`, `patient_effort`: exo_sim's watchdog timeouts, kd overrides and simulated
    patient, as its own sessions use them). Bad inputs: ConfigError before anything starts.
    """
    not_here = [flag for flag, given in (
        ("--firmware", args.firmware is not None), ("--protocol", args.protocol is not None),
        ("--master remote", args.master != "local"), ("--no-feedforward", args.no_feedforward),
        ("--no-integral", args.no_integral), ("--view", args.view), ("--no-bag", args.no_bag))
        if given]
    if not_here:
        raise ConfigError(f"{', '.join(not_here)}: not with --console (its sessions run the "
                          "device file's motors with a local master, recorded)")
    if not 50.0 <= args.rate <= 1000.0:
        raise ConfigError(f"--rate {args.rate:g} outside [50, 1000] Hz")
    if not 0.5 <= args.plant_mass_scale <= 2.0:
        raise ConfigError(f"--plant-mass-scale {args.plant_mass_scale:g} outside [0.5, 2]")
    patient_effort(args.patient_effort)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import rclpy

    # The session's nodes are built at each Start: import them now, not on the first click.
    import exo_ros.nodes.can_driver
    import exo_ros.nodes.exo_controller
    import exo_ros.nodes.master_leg
    import exo_ros.nodes.sim_plant
    import exo_ros.recording.recorder  # noqa: F401
    from exo_ros.calibration import load_device_file
    from exo_ros.device import config_path
    from exo_ros.nodes.exo_console import make_console
    from exo_ros.nodes.run import init_rclpy, spin_thread
    from exo_ros.safety.process_exit import announce, exit_line, stop_on_signals

    device_path = Path(args.exoskeleton or config_path("exoskeleton.yaml"))
    device = load_device_file(device_path)
    exercises = Path(args.exercises_file or config_path("exercises.yaml"))
    init_rclpy(["exo_sim"])

    def log(line: str) -> None:
        print(line, flush=True)

    with stop_on_signals() as stop:
        runner: SimRunner | None = None
        node = server = None
        halt = threading.Event()
        thread: threading.Thread | None = None
        try:
            node, runner, _service, server = make_console(
                args, lambda n: SimRunner(n, args, device_path, exercises, sim_timeout, damping,
                                    patient_effort),
                exercises, device.torque_limits(), log)
            thread = spin_thread(node, halt)
            while not stop.is_set() and thread.is_alive():
                time.sleep(0.2)
        finally:
            if server is not None:
                server.close()
            if runner is not None:
                runner.close()
            halt.set()
            if thread is not None:
                thread.join(2.0)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    announce(exit_line("exo_sim", stop, "every session node stopped: motors at zero torque "
                       "and out of motor mode, the bag closed"))
    return stop.exit_status()
