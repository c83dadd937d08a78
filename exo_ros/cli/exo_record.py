"""`exo_record`: record a therapy session into a rosbag2 bag with MCAP storage.

    exo_record --out BAG [--topics T[:TYPE] ...] [--patient FILE] [--duration S]
    exo_record --recover BAG        # finish a bag whose recorder was killed

The bag is ``BAG/BAG_0.mcap`` + ``BAG/metadata.yaml`` (rosbag2 Jazzy layout, readable by
``ros2 bag info/play``, rosbags and Foxglove); ``--patient`` stores the patient file with it as
``BAG/patient.yaml`` (also in metadata custom_data and as an MCAP attachment) and the leg for a
3D view: /robot_description and /tf_static from the patient's generated URDF, /tf from the
joint states (exo_ros.recording.leg_bag). SIGINT/SIGTERM or
``--duration`` close the bag cleanly; after SIGKILL or a crash at most the last ~0.25 s are lost
and ``exo_record --recover BAG`` makes the rest readable. See docs/recording.md.
Errors exit with status 2 and one line.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from exo_ros.patient import Patient, validate_patient
from exo_ros.recording.bag import BackgroundWriter, BagError, BagWriter
from exo_ros.recording.recover import RecoveryError, recover_bag
from exo_ros.recording.schemas import SESSION_TOPICS
from exo_ros.recording.session import PATIENT_FILE
from exo_ros.schema import ConfigError, read_parameters_file

if TYPE_CHECKING:
    from exo_ros.recording.recorder import RecorderNode


def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, the --ros-args ... part for rclpy)."""
    ours, ros = [], []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
            ros.append(arg)
        elif inside and arg == "--":
            inside = False
            ros.append(arg)
        elif inside:
            ros.append(arg)
        else:
            ours.append(arg)
    return ours, ros


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="exo_record", description="Record a session into a rosbag2 bag (MCAP storage).",
        epilog="default topics: " + " ".join(SESSION_TOPICS))
    p.add_argument("--out", type=Path,
                   help="bag directory to create (default: rosbag2_YYYY_MM_DD-HH_MM_SS)")
    p.add_argument("--topics", nargs="+", metavar="T[:TYPE]",
                   help="topics to record (type discovered from the graph unless given)")
    p.add_argument("--patient", type=Path, help="patient file to store with the bag")
    p.add_argument("--duration", type=float, help="stop after S seconds")
    p.add_argument("--flush-interval", type=float, default=0.25, metavar="S",
                   help="write a chunk at least every S seconds (data at risk on a kill)")
    p.add_argument("--recover", type=Path, metavar="BAG",
                   help="rebuild index and metadata of a bag whose recorder was killed")
    return p


def _topics(specs: list[str] | None) -> dict[str, str | None]:
    if not specs:
        return dict(SESSION_TOPICS)
    out: dict[str, str | None] = {}
    for spec in specs:
        name, _, msgtype = spec.partition(":")
        if not name.startswith("/"):
            name = "/" + name
        if msgtype and msgtype.count("/") == 1:
            msgtype = msgtype.replace("/", "/msg/")
        out[name] = msgtype or None
    return out


def _read_patient(path: Path) -> tuple[str, Patient]:
    """(file text, patient); validated so a typo is caught before the session starts."""
    params = read_parameters_file(path)
    patient = validate_patient(params, str(path), {"knee": float("inf"), "ankle": float("inf")})
    return path.read_text(encoding="utf-8"), patient


def _patient(path: Path) -> tuple[str, str]:
    """(file text, patient id) of a validated patient file."""
    text, patient = _read_patient(path)
    return text, patient.id


def _recover(bag: Path) -> int:
    try:
        report = recover_bag(bag)
    except RecoveryError as exc:
        print(f"exo_record: {exc}", file=sys.stderr)
        return 2
    print(report.summary())
    print(f"{bag}: {report.messages} messages readable")
    return 0


def _close(background: BackgroundWriter, out: Path) -> bool:
    """Close the bag whatever happened to the node; False (and a hint) if that failed."""
    try:
        background.close()
    except BagError as exc:
        print(f"exo_record: {exc}; run: exo_record --recover {out}", file=sys.stderr)
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    """`exo_record` / `ros2 run exo_ros exo_record`."""
    full = list(sys.argv[1:] if argv is None else argv)
    ours, ros_args = _split_ros_args(full)
    args = _parser().parse_args(ours)
    if args.recover is not None:
        return _recover(args.recover)
    out = args.out or Path(time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))
    custom = {"exo_ros.recorder": "exo_record"}
    patient_text = None
    patient: Patient | None = None
    try:
        if args.duration is not None and args.duration <= 0:
            raise ConfigError("--duration must be positive")
        if not 0.01 <= args.flush_interval <= 1.0:
            raise ConfigError("--flush-interval must be in [0.01, 1] s")
        if args.patient is not None:
            patient_text, patient = _read_patient(args.patient)
            custom.update({"exo_ros.patient_file": PATIENT_FILE,
                           "exo_ros.patient_source": str(args.patient),
                           "exo_ros.patient_id": patient.id,
                           "exo_ros.patient_yaml": patient_text})
        topics = _topics(args.topics)
        writer = BagWriter(out, custom_data=custom, chunk_interval=args.flush_interval)
    except (ConfigError, BagError) as exc:
        print(f"exo_record: {exc}", file=sys.stderr)
        return 2
    if patient_text is not None:
        shutil.copyfile(args.patient, out / PATIENT_FILE)
        writer.add_attachment(PATIENT_FILE, "application/yaml", patient_text.encode("utf-8"),
                              time.time_ns())
    background = BackgroundWriter(writer)
    received: dict[str, int] = {}
    failed = False

    def make() -> RecorderNode:
        from exo_ros.recording.leg_bag import patient_bag_leg
        from exo_ros.recording.recorder import RecorderNode

        leg = patient_bag_leg(patient, background) if patient is not None else None
        return RecorderNode(topics, background, args.duration, leg=leg)

    def on_exit(node: RecorderNode) -> None:
        nonlocal failed
        received.update(node.finish())
        failed = bool(node.failed)

    from exo_ros.nodes.run import run_node

    # Raw (serialized) subscriptions make the EventsExecutor's spin_once fail with
    # "SystemError: null argument to internal routine" in these wheels: single-threaded here.
    try:
        run_node(make, args=[sys.argv[0], *ros_args], on_exit=on_exit,
                 events_executor=False)
    finally:
        closed = _close(background, out)
    if not closed:
        return 1
    stats = background.stats
    counts = ", ".join(f"{t} {n}" for t, n in received.items())
    print(f"exo_record: closed {out}: {stats.written} messages ({counts})"
          + (f"; {stats.dropped} DROPPED (disk too slow)" if stats.dropped else ""))
    return 1 if failed or stats.dropped else 0


if __name__ == "__main__":
    raise SystemExit(main())
