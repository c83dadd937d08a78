"""`exo_sim`: a whole simulated master–slave session in one command.

    exo_sim [--patient FILE] [--exercise NAME] [--mode follow|gravity|hold|off|assist|mirror_gait]
            [--no-feedforward] [--no-integral] [--protocol ak_mit|cia402] [--firmware legacy|v3]
            [--patient-effort SPEC] [--master local|remote]
            [--duration S] [--view] --out DIR

Runs master_leg (trajectory source), exo_controller, can_driver and sim_plant in one process on
a python-can `virtual` bus (real encoded CAN frames between driver and plant), records the
session into DIR/bag/ (rosbag2, MCAP) and writes DIR/report.md with plots and metrics. The nodes
keep their ROS interfaces, so `ros2 topic echo`, RViz or Foxglove can watch them. Ctrl-C ends
the session early; the bag is still closed and the report written. So do SIGTERM (status 0 as
for Ctrl-C), SIGHUP and SIGQUIT (status 128 + the signal); Ctrl-Z is refused; an unhandled
exception in any node's callback or thread stops every node the same way, with one line and
status 1 (the bag is closed, no report). Errors in the inputs exit with status 2 and one line.
The watchdogs are those of the nodes with timeouts of `SIM_TIMEOUT` (host pauses are not faults
of a simulation). `--firmware` puts every motor on one firmware profile for the session (driver
and emulated motors alike); where a motor's model has no documented range for it, or one too
small for its torque_limit, the session says which documented range it uses instead
(`exo_ros.device.session_firmware`). `--protocol cia402` runs the session on CiA 402 drives
over CANopen (config/exoskeleton_cia402.yaml: the driver configures the emulated drives over
SDO and runs them with SYNC-based PDOs). `--patient-effort` gives the simulated leg a patient who
pushes too (sim_plant's `patient_effort.*`, joining 3 s after the motors enter motor mode); the
controller's estimate of that torque (/slave/patient_effort) and the truth (/sim/patient_effort)
are recorded. `--view` also starts exo_view in a process of its own: the session live in
Foxglove at ws://127.0.0.1:8765 (exo_ros.nodes.exo_view). `--master remote` runs the slave
side only: no master_leg in the process, the controller follows whatever master_leg the DDS
graph brings (another host: set ROS_STATIC_PEERS, README "Master and slave on two hosts"); the
progress lines then show the master sample's age at use, and the report its link figures.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from exo_ros.patient import load_patient_file
from exo_ros.schema import ConfigError

if TYPE_CHECKING:
    pass

DEFAULT_PATIENT = "subject2_65kg_170cm.yaml"
DEFAULT_EXERCISE = "knee_sine_20deg_0p5hz"
MODES = ("follow", "gravity", "hold", "off", "assist", "mirror_gait")
#: `--patient-effort` forms, for the help and the error message.
PATIENT_EFFORT_FORMS = ("passive", "fraction:F", "delayed:F:DELAY_S", "sine:KNEE[,ANKLE][:HZ]")
#: Watchdog timeouts (s) of the simulated session: four nodes and a recorder share one process
#: on a possibly busy host, whose pauses of 100–150 ms (measured on the 2-core CI class of
#: machine) would otherwise drop the simulated leg every few sessions. On hardware the nodes'
#: defaults apply (reply 20 ms, command and slave state 50 ms, master 100 ms).
SIM_TIMEOUT = 0.25


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="exo_sim", description=__doc__.splitlines()[0])
    p.add_argument("--patient", type=Path,
                   help=f"patient YAML (default: the shipped {DEFAULT_PATIENT})")
    p.add_argument("--exoskeleton", type=Path, help="device YAML (default: the shipped one)")
    p.add_argument("--exercise", default=DEFAULT_EXERCISE,
                   help=f"exercise from exercises.yaml (default {DEFAULT_EXERCISE})")
    p.add_argument("--exercises-file", type=Path, help="exercises YAML (default: shipped)")
    p.add_argument("--mode", default="follow", choices=MODES, help="controller mode")
    p.add_argument("--no-feedforward", action="store_true",
                   help="the PD law alone: exo_controller's feedforward false (default true: "
                        "the model's inertial torque of the master's motion)")
    p.add_argument("--no-integral", action="store_true",
                   help="follow without the tracking integral: exo_controller's "
                        "integral.enabled false (default true: a bounded integral of the error "
                        "removes a model's static offset, e.g. with --plant-mass-scale)")
    p.add_argument("--protocol", choices=("ak_mit", "cia402"),
                   help="motor protocol of the session: its shipped device file "
                        "(config/exoskeleton.yaml, config/exoskeleton_cia402.yaml) unless "
                        "--exoskeleton names one, which must then speak it")
    p.add_argument("--firmware", choices=("legacy", "v3"),
                   help="motor firmware profile of every motor for this session (default: "
                        "each motor's motors.<joint>.firmware in the device file)")
    p.add_argument("--patient-effort", default="passive", metavar="SPEC",
                   help="the simulated patient's own torque: passive (default: the leg is "
                        "carried), fraction:F (F of what the master's motion needs, e.g. "
                        "fraction:0.5), delayed:F:DELAY_S (the same, DELAY_S late, e.g. "
                        "delayed:0.5:0.2), sine:KNEE[,ANKLE][:HZ] (N·m, default ankle 0 and "
                        "0.5 Hz, e.g. sine:8,2:0.5); it joins 3 s after the motors enter motor "
                        "mode")
    p.add_argument("--master", default="local", choices=("local", "remote"),
                   help="local: master_leg plays --exercise in this process (default); remote: "
                        "the slave side only, following the /master/joint_states of a "
                        "master_leg elsewhere on the ROS graph (another host)")
    p.add_argument("--duration", type=float, default=20.0, help="session length, s")
    p.add_argument("--plant-mass-scale", type=float, default=1.0,
                   help="plant masses / model masses: tests the controller against model error")
    p.add_argument("--rate", type=float, default=500.0,
                   help="control, bus and master rate, Hz (the plant steps at 1 kHz)")
    p.add_argument("--out", type=Path, help="output directory (bag/, report.md); required "
                   "unless --console")
    p.add_argument("--console", action="store_true",
                   help="serve the therapist's console (exo_console) instead of running one "
                        "session: each session is started and finished from the page, recorded "
                        "in the patients directory (--patients); the patient, exercise, range of "
                        "motion and mode are picked on the page (--patient, --exercise, --mode and "
                        "--duration are not used; --firmware, --protocol, --master remote, "
                        "--no-feedforward, --no-integral, --view and --no-bag are refused; "
                        "--rate, "
                        "--plant-mass-scale and --patient-effort apply); Ctrl-C closes it")
    p.add_argument("--no-bag", action="store_true", help="do not record (no report either)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--view", action="store_true",
                   help="also run exo_view (its own process): watch the session live in "
                        "Foxglove at ws://127.0.0.1:8765")
    return p


def start_view(patient_path: Path, device_path: Path) -> Any:
    """exo_view as a process of its own (niced; what a client costs the loop:
    bench/bench_view_cost.py), on this process's ROS domain, with the session's patient and
    device files.
    """
    import subprocess

    return subprocess.Popen([sys.executable, "-m", "exo_ros.nodes.exo_view", "--ros-args",
                             "-p", f"patient_file:={patient_path}",
                             "-p", f"exoskeleton_file:={device_path}"])


def stop_view(view: Any) -> None:
    """SIGINT, then wait (its exit line is printed by it); SIGKILL if it hangs."""
    import signal
    import subprocess

    if view is None or view.poll() is not None:
        return
    view.send_signal(signal.SIGINT)
    try:
        view.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        view.kill()
        view.wait()


def patient_effort_overrides(spec: str) -> dict[str, Any]:
    """sim_plant's `patient_effort.*` parameters for a `--patient-effort` SPEC (empty for
    passive: the plant's defaults); ConfigError with one line for a malformed or out-of-range
    one.
    """
    from exo_ros.nodes.sim_plant import patient_params

    kind, *fields = spec.strip().split(":")
    bad = ConfigError(f"--patient-effort {spec!r}: expected one of "
                      f"{', '.join(PATIENT_EFFORT_FORMS)}")
    try:
        numbers = [[float(x) for x in f.split(",")] for f in fields]
    except ValueError:
        raise bad from None
    p = "patient_effort."
    out: dict[str, Any]
    if kind == "passive" and not numbers:
        return {}
    if kind == "fraction" and len(numbers) == 1 and len(numbers[0]) == 1:
        out = {"fraction": numbers[0][0]}
    elif kind == "delayed" and len(numbers) == 2 and all(len(n) == 1 for n in numbers):
        out = {"fraction": numbers[0][0], "delay_s": numbers[1][0]}
    elif kind == "sine" and 1 <= len(numbers) <= 2 and len(numbers[0]) <= 2 and (
            len(numbers) == 1 or len(numbers[1]) == 1):
        amplitude = numbers[0] + [0.0] * (2 - len(numbers[0]))
        out = {"amplitude.knee": amplitude[0], "amplitude.ankle": amplitude[1]}
        if len(numbers) == 2:
            out["frequency_hz"] = numbers[1][0]
    else:
        raise bad
    out = {p + "kind": kind, **{p + k: v for k, v in out.items()}}
    specs = {s.name: s for s in patient_params()}
    for name, value in out.items():
        reason = specs[name].reason(value)
        if reason:
            raise ConfigError(f"--patient-effort {spec!r}: {reason}")
    return out


def _validate(args: argparse.Namespace) -> tuple[Path, Path, Path, dict[str, Any]]:
    """Resolve and validate every input before any node starts (one-line errors).

    Returns the patient, device and exercises paths and the device parameter overrides of
    ``--firmware`` (empty without it), which are printed with their notes.
    """
    from exo_ros.calibration import load_device_file
    from exo_ros.device import config_path, session_firmware, validate_device
    from exo_ros.master.trajectory import check_limits, load_exercise

    if not 1.0 <= args.duration <= 3600.0:
        raise ConfigError(f"--duration {args.duration:g} outside [1, 3600] s")
    if not 0.5 <= args.plant_mass_scale <= 2.0:
        raise ConfigError(f"--plant-mass-scale {args.plant_mass_scale:g} outside [0.5, 2]")
    if not 50.0 <= args.rate <= 1000.0:
        raise ConfigError(f"--rate {args.rate:g} outside [50, 1000] Hz")
    patient_effort_overrides(args.patient_effort)
    default_device = ("exoskeleton_cia402.yaml" if args.protocol == "cia402"
                      else "exoskeleton.yaml")
    device_path = args.exoskeleton or config_path(default_device)
    device = load_device_file(device_path)
    if args.protocol and device.protocol != args.protocol:
        raise ConfigError(f"--protocol {args.protocol}: {device_path} speaks {device.protocol}")
    if args.firmware and device.protocol != "ak_mit":
        raise ConfigError(f"--firmware {args.firmware} is an AK setting; {device_path} speaks "
                          f"{device.protocol}")
    overrides: dict[str, Any] = {}
    if args.firmware:
        overrides, notes = session_firmware(device, args.firmware)
        device = validate_device({**device.to_parameters(), **overrides}, str(device_path))
        for note in notes:
            print(f"exo_sim: --firmware {args.firmware}: {note}", flush=True)
    patient_path = args.patient or config_path(f"patients/{DEFAULT_PATIENT}")
    patient = load_patient_file(patient_path, device.torque_limits())
    exercises = args.exercises_file or config_path("exercises.yaml")
    check_limits(load_exercise(exercises, args.exercise), patient.limits, str(exercises))
    return Path(patient_path), Path(device_path), Path(exercises), overrides


def device_protocol(device_path: Path) -> str:
    """The protocol the session's device file names."""
    from exo_ros.calibration import load_device_file

    return load_device_file(device_path).protocol


def run_session(args: argparse.Namespace) -> int:
    """Build the four nodes (and the recorder), run for the duration, close, report."""
    patient_path, device_path, exercises, device_overrides = _validate(args)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import rclpy
    from rclpy.parameter import Parameter

    from exo_ros.nodes.can_driver import CanDriverNode
    from exo_ros.nodes.exo_controller import ExoControllerNode
    from exo_ros.nodes.master_leg import MasterLegNode
    from exo_ros.nodes.run import init_rclpy, make_executor, spin_thread
    from exo_ros.nodes.sim_plant import SimPlantNode
    from exo_ros.safety.process_exit import (
        StopFlag,
        announce,
        describe_exception,
        exit_line,
        print_traceback,
        stop_on_signals,
    )

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    bag_dir = out / "bag"
    if bag_dir.exists() and not args.no_bag:
        raise ConfigError(f"{bag_dir} exists: choose a new --out directory")
    channel = f"exo_sim_{os.getpid()}"
    ros_args = ["exo_sim", "--ros-args",
                "-p", "bus.interface:=virtual", "-p", f"bus.channel:={channel}",
                "-p", f"patient_file:={patient_path}", "-p", f"exoskeleton_file:={device_path}"]
    for name, value in device_overrides.items():  # --firmware: the same for every node
        ros_args += ["-p", f"{name}:={value}"]
    init_rclpy(ros_args)
    view = start_view(patient_path, device_path) if args.view else None
    # The signals stay ours through the safe stop and the bag closing: a second Ctrl-C
    # there must not cut them short (stop_on_signals).
    with stop_on_signals() as stop:
        nodes: list[Any] = []
        bus_owners: list[SimPlantNode | MasterLegNode] = []  # each closes its own bus
        threads: list[threading.Thread] = []
        background = None
        recorder = None
        driver = None
        # The plant and the recorder spin until the driver's safe stop is over (the plant
        # answers its motors during an e-stop's controlled stop), not until the signal.
        halt = StopFlag()
        started = time.monotonic()
        # Three busy threads share the GIL: hand it over often so the 1 kHz plant keeps its pace.
        sys.setswitchinterval(0.0005)
        try:
            rate = float(args.rate)
            plant = SimPlantNode(parameter_overrides=[
                Parameter("plant.mass_scale", value=float(args.plant_mass_scale)),
                *(Parameter(name, value=value) for name, value
                  in patient_effort_overrides(args.patient_effort).items())])
            nodes.append(plant)
            bus_owners.append(plant)
            # The plant answers on its own thread, so the driver's blocking start-up check can run.
            threads.append(spin_thread(plant, halt, events=True))
            if not args.no_bag:
                from exo_ros.recording.bag import BackgroundWriter, BagWriter
                from exo_ros.recording.recorder import RecorderNode
                from exo_ros.recording.schemas import SESSION_TOPICS
                from exo_ros.recording.session import PATIENT_FILE

                text = patient_path.read_text(encoding="utf-8")
                writer = BagWriter(bag_dir, custom_data={
                    "exo_ros.recorder": "exo_sim", "exo_ros.patient_file": PATIENT_FILE,
                    "exo_ros.patient_source": str(patient_path), "exo_ros.patient_yaml": text,
                    "exo_ros.exercise": (args.exercise if args.master == "local"
                                         else "remote master"),
                    "exo_ros.master": args.master, "exo_ros.mode": args.mode,
                    "exo_ros.feedforward": str(not args.no_feedforward).lower(),
                    "exo_ros.integral": str(not args.no_integral).lower(),
                    "exo_ros.firmware": args.firmware or "device file"})
                (bag_dir / PATIENT_FILE).write_text(text, encoding="utf-8")
                background = BackgroundWriter(writer)
                from exo_ros.calibration import load_device_file
                from exo_ros.recording.leg_bag import patient_bag_leg

                torques = load_device_file(device_path).torque_limits()
                leg = patient_bag_leg(load_patient_file(patient_path, torques), background,
                                      (torques["knee"], torques["ankle"]))
                recorder = RecorderNode(dict(SESSION_TOPICS), background, leg=leg)
                nodes.append(recorder)
                # Serialized subscriptions need the single-threaded executor (docs/recording.md).
                threads.append(spin_thread(recorder, halt, events=False))
            driver = CanDriverNode(parameter_overrides=[
                Parameter("rate_hz", value=rate),
                # One process, three busy threads: allow for GIL and host pauses (the real motors
                # reply within a millisecond; the 20 ms default is for them).
                Parameter("reply_timeout", value=SIM_TIMEOUT),
                Parameter("command_timeout", value=SIM_TIMEOUT),
                Parameter("cia402.heartbeat_timeout", value=SIM_TIMEOUT),
                Parameter("cia402.host_timeout", value=SIM_TIMEOUT),
                # No e-stop publisher in a simulated session: nothing to wait for.
                Parameter("estop.startup_wait_s", value=0.0),
                # A simulated leg starts wherever the plant puts it: no zero to lose, and no pose
                # file written beside the device file for the next (real) session to trip over.
                Parameter("homing.check", value=False)])
            nodes.append(driver)
            if driver.complete_startup() != "active":
                raise ConfigError("can_driver did not become active (see its log above)")
            # CiA 402 drives watch the host's heartbeat from activation on (0x1016): the driver
            # cycles on a thread of its own from now, not once the other nodes are built.
            own_thread = device_protocol(device_path) == "cia402"
            if own_thread:
                threads.append(spin_thread(driver, halt, events=True))
            controller = ExoControllerNode(parameter_overrides=[
                Parameter("rate_hz", value=rate), Parameter("mode", value=args.mode),
                Parameter("feedforward", value=not args.no_feedforward),
                Parameter("integral.enabled", value=not args.no_integral),
                Parameter("state_timeout", value=SIM_TIMEOUT),
                Parameter("master_timeout", value=SIM_TIMEOUT),
                *_damping_for_rate(patient_path, device_path, rate, args.quiet)])
            nodes.append(controller)
            spun = [controller] if own_thread else [driver, controller]
            if args.master == "local":  # remote: the master_leg of another host, over DDS
                master = MasterLegNode(parameter_overrides=[
                    Parameter("rate_hz", value=rate), Parameter("exercise", value=args.exercise),
                    Parameter("exercises_file", value=str(exercises))])
                nodes.append(master)
                bus_owners.append(master)
                spun.append(master)
            executor = make_executor(True, driver.context)
            for node in spun:
                executor.add_node(node)
            started = time.monotonic()
            next_print = started + 1.0
            if not args.quiet:
                source = (f"exercise {args.exercise}" if args.master == "local"
                          else f"remote master ({_discovery_note()})")
                print(f"exo_sim: patient {controller.patient.id}, {source}, mode "
                      f"{args.mode}, {args.duration:g} s; Ctrl-C ends early", flush=True)
            try:
                while not stop.is_set() and time.monotonic() - started < args.duration:
                    executor.spin_once(timeout_sec=0.05)
                    now = time.monotonic()
                    if not args.quiet and now >= next_print:
                        next_print += 1.0
                        _print_progress(now - started, args.duration, controller,
                                        args.master == "remote")
            except Exception as exc:
                print_traceback(exc)
                stop.fail(f"unhandled exception in a callback: {describe_exception(exc)}")
        finally:
            if driver is not None:
                try:
                    driver.safe_stop()  # zero torque and exit motor mode before anything else
                except Exception as exc:
                    print_traceback(exc)
                    stop.fail(f"exception in the safe stop: {describe_exception(exc)}")
            halt.set()
            stop.set()
            for thread in threads:
                thread.join(2.0)
            received = recorder.finish() if recorder is not None else {}
            for owner in bus_owners:
                owner.close()
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown()
            if background is not None:
                background.close()
            stop_view(view)
    elapsed = time.monotonic() - started
    if stop.signals:
        print(f"exo_sim: interrupted after {elapsed:.1f} s", flush=True)
    stopped = ("every node stopped: the driver's motors at zero torque and out of motor mode"
               + (", the bag closed" if not args.no_bag else ""))
    announce(exit_line("exo_sim", stop, stopped))
    if stop.failure or args.no_bag:
        return stop.exit_status()
    from exo_ros.recording.report import make_report

    report = make_report(bag_dir, out)
    counts = ", ".join(f"{topic} {n}" for topic, n in received.items())
    print(f"exo_sim: bag {bag_dir} ({counts})")
    for name, jm in report.metrics.joints.items():
        print(f"  {name}: RMS tracking error {math.degrees(jm.following_rms_error):.2f}° while "
              f"following ({math.degrees(jm.rms_error):.2f}° over the session, engagement from "
              f"rest included), max {math.degrees(jm.max_error):.2f}°, peak torque "
              f"{jm.peak_torque:.2f} N·m, saturated {jm.saturation_time:.2f} s")
    print(f"  events: {len(report.metrics.events)}")
    if report.metrics.stop is not None:  # who stopped it: the host (a starved thread) or not
        print(f"  {report.metrics.stop.sentence()}")
    print(f"exo_sim: report {report.markdown}")
    return stop.exit_status()


def _damping_for_rate(patient_path: Path, device_path: Path, rate: float, quiet: bool
                      ) -> list[Any]:
    """Damping overrides where a default kd would ring at `rate` on this patient
    (exo_controller refuses those): 90 % of the largest stable kd, said on stdout.
    """
    from rclpy.parameter import Parameter

    from exo_ros.calibration import load_device_file
    from exo_ros.control.law import MAX_SAMPLED_DAMPING, ControlGains
    from exo_ros.model.joint_space import JOINT_NAMES

    patient = load_patient_file(patient_path, load_device_file(device_path).torque_limits())
    ankle = patient.limits["ankle"]
    inertia = patient.joint_space_leg().min_effective_inertia(
        (ankle.min_position, ankle.max_position))
    out = []
    for name, kd, i in zip(JOINT_NAMES, ControlGains().kd, inertia, strict=True):
        stable = MAX_SAMPLED_DAMPING * i * rate
        if kd > stable:
            kd = round(0.9 * stable, 3)
            out.append(Parameter(f"gains.{name}.kd", value=kd))
            if not quiet:
                print(f"exo_sim: at {rate:g} Hz the default {name} kd would ring on this "
                      f"patient: gains.{name}.kd {kd:g} N·m·s/rad", flush=True)
    return out


def _discovery_note() -> str:
    """Where this process looks for the master (the ROS 2 discovery settings), and a hint
    when a master on another host cannot be found.
    """
    scope = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    peers = os.environ.get("ROS_STATIC_PEERS", "")
    note = f"ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')}, discovery {scope}"
    if peers:
        return f"{note}, static peers {peers}"
    if scope in ("LOCALHOST", "OFF"):
        return f"{note}: a master on another host needs ROS_STATIC_PEERS=<its address>"
    return note


def _print_progress(t: float, duration: float, controller: Any, remote: bool = False) -> None:
    """One line a second: the controller's view (no extra subscriptions on the hot loop);
    `remote` adds the master sample's age at use (median over the last second).
    """
    deg = math.degrees
    runtime = controller.runtime  # exo_ros.control.runtime.ControllerRuntime
    ref, meas = runtime.master.position, runtime.slave.position
    out = runtime.last_output
    torque = out.torque if out is not None else (math.nan, math.nan)
    assist = ""
    if runtime.mode.name == "ASSIST":
        kp = runtime.controller.applied_kp
        assist = f"  assist kp {kp[0]:.1f} {kp[1]:.1f} N·m/rad"
    print(f"[{t:5.1f}/{duration:g} s] {runtime.mode.name.lower():7s} knee ref "
          f"{deg(ref[0]):6.1f}° meas {deg(meas[0]):6.1f}° err {deg(ref[0] - meas[0]):+5.1f}°  "
          f"ankle ref {deg(ref[1]):5.1f}° meas {deg(meas[1]):5.1f}°  τ {torque[0]:+6.2f} "
          f"{torque[1]:+5.2f} N·m{assist}  faults {runtime.fault_names()}"
          f"{_master_age_text(runtime) if remote else ''}", flush=True)


def _master_age_text(runtime: Any) -> str:
    stats = runtime.master_age_at_use.stats(time.monotonic(), runtime.age_window_s)
    return "  master age n/a" if stats is None else f"  master age {stats.p50 * 1e3:.1f} ms"


def main(argv: list[str] | None = None) -> int:
    """`exo_sim` / `ros2 run exo_ros exo_sim`."""
    parser = _parser()
    from exo_ros.console.web import add_console_arguments

    add_console_arguments(parser.add_argument_group("console (--console)"))
    args = parser.parse_args(argv)
    if args.out is None and not args.console:
        parser.error("--out is required (unless --console)")
    try:
        if args.console:
            from exo_ros.cli.sim_console import run_console

            return run_console(args, SIM_TIMEOUT, _damping_for_rate,
                               patient_effort_overrides)
        return run_session(args)
    except ConfigError as exc:
        print(f"exo_sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
