"""`exo_can`: bench tool for the AK motors on the CAN bus, no ROS needed.

Subcommands: scan (which ids answer, and their state), zero (set the encoder zero), selftest (the
bring-up checks of exo_ros.canbus.selftest), monitor (live decode of every frame) and decode (the
same from a candump/asc/blf/csv log). The bus defaults and
the id -> joint/model table come from the device file (config/exoskeleton.yaml), so what is printed
matches what can_driver will do. Errors exit with status 2 and one line. SIGINT, SIGTERM, SIGHUP
and SIGQUIT end it with the motors out of motor mode (every exchange that enters it exits it
in a `finally`), one line, and status 128 + the signal (130 for Ctrl-C); Ctrl-Z is refused.
"""

from __future__ import annotations

import argparse
import collections
import errno
import json
import math
import socket
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import can

from exo_ros.calibration import calibration_path_for, load_device_file, record_zero
from exo_ros.canbus.ak_mit import ZERO_COMMAND, SpecialFrame, special_frame_data
from exo_ros.canbus.bus import BusOpenError, open_bus
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.frame_classifier import (
    DecodedFrame,
    FrameDecoder,
    FrameKind,
    MotorInfo,
    error_name,
    format_frame,
    format_ids,
    frame_to_json,
    parse_ids,
)
from exo_ros.canbus.homing import pose_path_for, read_shutdown_pose
from exo_ros.canbus.protocol import (
    AkMitProtocol,
    Feedback,
    Frame,
    MotorProtocol,
    get_protocol,
    to_message,
)
from exo_ros.canbus.selftest import (
    Mover,
    SelftestOptions,
    Verdict,
    format_table,
    run_selftest,
)
from exo_ros.canbus.specs import VALID_MODELS, MotorSpec, motor_spec
from exo_ros.device import Device, config_path
from exo_ros.errors import ExoError
from exo_ros.safety.process_exit import StopRequested, announce, raise_on_signals
from exo_ros.schema import ConfigError

#: Spec used by `scan` for ids that are not in the device file (position and temperature do not
#: depend on it; velocity and torque scaling do, so those columns are marked with "?").
SCAN_FALLBACK_MODEL = "AK80-9"

#: How long scan/zero listen first: MIT traffic from another host (can_driver) means they would
#: disturb a running controller, or a patient's leg, so they refuse unless --force.
BUSY_LISTEN_S = 0.2

#: The firmware ignores CAN after SET_ZERO for about 0.5-1.5 s; --verify waits this long.
ZERO_SILENCE_S = 1.5


#: Homing a CiA 402 drive is not implemented: the device file's zero_offset is what counts.
ZERO_CIA402 = ("zero is not supported on CiA 402 drives yet: set motors.<joint>.zero_offset in "
               "the device file (the drive's position at joint zero, rad at its output), or "
               "home the drive with its vendor tool")


class Refused(ExoError):  # noqa: N818 - a refusal, not a failure of the tool
    """The tool declines to act (no confirmation, busy bus); the message says how to proceed."""


# ----- shared setup -------------------------------------------------------------------------------

def _load_device(args: argparse.Namespace) -> Device:
    path = args.exoskeleton if args.exoskeleton is not None else config_path("exoskeleton.yaml")
    return load_device_file(path)


def _known_motors(device: Device) -> dict[int, MotorInfo]:
    return {m.can_id: MotorInfo(joint, m.spec) for joint, m in device.motors.items()}


def _fallback_spec(args: argparse.Namespace) -> MotorSpec | None:
    return motor_spec(args.model) if args.model else None


def _no_af_can() -> bool:
    """True when this kernel has no SocketCAN at all (then no channel name can work)."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return True
    try:
        socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return exc.errno == errno.EAFNOSUPPORT
    return False


def _open(args: argparse.Namespace, device: Device) -> can.BusABC:
    """Open the bus from the options, defaulting to the device file's bus section."""
    interface = args.interface or device.bus.interface
    channel = args.channel or device.bus.channel
    bitrate = args.bitrate or device.bus.bitrate
    try:
        return open_bus(interface, channel, bitrate)
    except BusOpenError:
        if interface == "socketcan" and _no_af_can():
            raise BusOpenError(
                f"cannot open CAN bus socketcan:{channel}: this kernel has no SocketCAN support "
                f"(AF_CAN), so {channel} cannot exist here; on the exoskeleton's computer load "
                "it (`modprobe can_raw`), or use --interface virtual for a dry run") from None
        raise


def _bus_name(args: argparse.Namespace, device: Device) -> str:
    return f"{args.interface or device.bus.interface}:{args.channel or device.bus.channel}"


def _send(bus: can.BusABC, frames: Iterable[Frame]) -> None:
    for frame in frames:
        bus.send(to_message(frame))


def _drain(bus: can.BusABC) -> None:
    while bus.recv(timeout=0) is not None:
        pass


def _decode_message(decoder: FrameDecoder, msg: can.Message) -> DecodedFrame:
    return decoder.decode(msg.arbitration_id, bytes(msg.data), is_extended_id=msg.is_extended_id,
                          is_remote=msg.is_remote_frame, is_error=msg.is_error_frame,
                          is_fd=msg.is_fd)


def _check_quiet(bus: can.BusABC, decoder: FrameDecoder, force: bool, what: str) -> None:
    """Refuse to send when another host is driving motors on this bus (unless ``force``)."""
    deadline = time.monotonic() + BUSY_LISTEN_S
    ids: set[int] = set()
    while (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=remaining)
        if msg is None:
            break
        frame = _decode_message(decoder, msg)
        if frame.kind is not FrameKind.FOREIGN and frame.motor_id is not None:
            ids.add(frame.motor_id)
    if ids and not force:
        raise Refused(f"the bus is busy: MIT-mode traffic for id(s) {format_ids(sorted(ids))} in "
                      f"{BUSY_LISTEN_S:g} s (is can_driver running?); {what} would disturb it: "
                      "stop it first, or pass --force")


# ----- scan -----------------------------------------------------------------------------------

def _wait_feedback(bus: can.BusABC, proto: AkMitProtocol, motor_id: int, timeout: float
                   ) -> Feedback | None:
    deadline = time.monotonic() + timeout
    while (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=remaining)
        if msg is None:
            return None
        fb = proto.parse_feedback(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)
        if fb is not None and fb.motor_id == motor_id:
            return fb
    return None


def probe(bus: can.BusABC, motor_id: int, spec: MotorSpec, timeout: float) -> Feedback | None:
    """Enter motor mode, send a zero command, read the reply, exit motor mode (always).

    The zero command has kp = kd = t_ff = 0, so the motor produces no torque whatever p_des says;
    its reply is the state reported. A motor that ignores ENTER ignores commands too (firmware is
    silent outside motor mode), so the command is only sent after a reply.
    """
    proto = AkMitProtocol({motor_id: spec})
    _drain(bus)
    try:
        _send(bus, proto.enable_frames(motor_id))
        got = _wait_feedback(bus, proto, motor_id, timeout)
        if got is not None:
            _send(bus, (proto.command_frame(motor_id, ZERO_COMMAND).frame,))
            got = _wait_feedback(bus, proto, motor_id, timeout) or got
    finally:
        _send(bus, proto.disable_frames(motor_id))  # also when a lost reply hid a motor
    return got


def _sdo_value(node: Any, index: int, subindex: int) -> int | None:
    """One SDO upload as an int (None when the node does not answer or refuses)."""
    try:
        return int.from_bytes(node.sdo.upload(index, subindex), "little")
    except Exception:
        return None


def cmd_scan_canopen(args: argparse.Namespace, device: Device) -> int:
    """CANopen nodes: the boot-ups and heartbeats heard, then per id the device type (0x1000)
    and identity (0x1018) over SDO (reads only: no state changes, no torque).
    """
    import canopen

    from exo_ros.canbus.cia402 import NMT_STATES

    ids = [i for i in parse_ids(args.ids) if i <= 127]
    known = {m.can_id: joint for joint, m in device.motors.items()}
    bus = _open(args, device)
    network = canopen.Network(bus)
    notifier = can.Notifier(bus, network.listeners, timeout=0.01)
    heard: dict[int, str] = {}

    def on_heartbeat(can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 1:
            heard[can_id - 0x700] = NMT_STATES.get(data[0] & 0x7F, hex(data[0]))

    try:
        for node_id in range(1, 128):
            network.subscribe(0x700 + node_id, on_heartbeat)
        print(f"exo_can scan: {_bus_name(args, device)}, CANopen node ids {format_ids(ids)}, "
              f"device {device.source}")
        time.sleep(max(BUSY_LISTEN_S, 3 * args.timeout))  # heartbeats (50 ms when configured)
        print(f"{'node':>4}  {'joint':<6} {'device type':<22} {'vendor':<10} {'product':<10} "
              f"{'revision':<10} {'serial':<10} heartbeat")
        answered: list[int] = []
        for node_id in ids:
            node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
            network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = args.timeout
            node.sdo.MAX_RETRIES = 1  # one try (0 would retry forever)
            device_type = _sdo_value(node, 0x1000, 0)
            if device_type is None:
                continue
            answered.append(node_id)
            identity = [_sdo_value(node, 0x1018, sub) for sub in (1, 2, 3, 4)]
            profile = device_type & 0xFFFF
            kind = f"0x{device_type:08X} ({'CiA 402' if profile == 402 else f'CiA {profile}'})"
            cells = ["-" if v is None else f"0x{v:08X}" for v in identity]
            print(f"{node_id:>4}  {known.get(node_id, '-'):<6} {kind:<22} {cells[0]:<10} "
                  f"{cells[1]:<10} {cells[2]:<10} {cells[3]:<10} {heard.get(node_id, 'none')}")
    finally:
        notifier.stop(timeout=0.5)
        bus.shutdown()
    silent = [f"{joint} (node {i})" for i, joint in known.items() if i not in answered]
    only_heard = sorted(set(heard) - set(ids))
    if only_heard:
        print(f"heartbeats also from node(s) {format_ids(only_heard)} (outside --ids)")
    if silent:
        print(f"no SDO answer from the device file's {', '.join(silent)}")
    if not answered:
        print("no CANopen node answered an SDO read: check power, wiring and termination, the "
              f"bitrate ({args.bitrate or device.bus.bitrate} bit/s on every node) and the node "
              "ids set on the drives")
        return 1
    print(f"{len(answered)} of {len(ids)} node ids answered")
    return 0


def cmd_scan(args: argparse.Namespace) -> int:
    """Find the answering motor ids and print their state."""
    device = _load_device(args)
    if device.protocol == "cia402":
        return cmd_scan_canopen(args, device)
    ids = parse_ids(args.ids)
    known = _known_motors(device)
    fallback = motor_spec(args.model or SCAN_FALLBACK_MODEL)
    bus = _open(args, device)
    try:
        _check_quiet(bus, FrameDecoder(known), args.force, "scanning")
        print(f"exo_can scan: {_bus_name(args, device)}, ids {format_ids(ids)}, "
              f"device {device.source}")
        print(f"{'id':>4}  {'joint':<6} {'model':<9} {'position':<24} {'velocity':<13} "
              f"{'torque':<11} {'temp':>6}  error")
        silent: list[int] = []
        for motor_id in ids:
            info = known.get(motor_id) or MotorInfo(None, fallback, assumed=True)
            fb = probe(bus, motor_id, info.spec, args.timeout)
            if fb is None:
                silent.append(motor_id)
                continue
            temp = "n/a" if fb.temperature_c is None else f"{fb.temperature_c:g} °C"
            deg = f"({math.degrees(fb.position):+.2f}°)"
            print(f"{motor_id:>4}  {info.label:<6} {info.model:<9} "
                  f"{fb.position:+.4f} rad {deg:<12} {fb.velocity:+.3f} rad/s "
                  f"{fb.torque:+.3f} N·m {temp:>6}  {error_name(fb.error_code)}")
    finally:
        bus.shutdown()
    answered = len(ids) - len(silent)
    if silent:
        missing = [f"{known[i].joint} (id {i})" for i in silent if i in known]
        extra = f" (device file: {', '.join(missing)})" if missing else ""
        print(f"no reply: {format_ids(silent)}{extra}")
    if answered == 0:
        print(f"no motor answered: check power, wiring and termination (120 Ω at both ends), "
              f"the bitrate ({args.bitrate or device.bus.bitrate} bit/s on every node), and that "
              "the motors run MIT-mode firmware in MIT mode (servo mode is silent to these frames)")
        return 1
    print(f"{answered} of {len(ids)} ids answered")
    return 0


# ----- zero -----------------------------------------------------------------------------------

def _calibration_target(args: argparse.Namespace) -> Path | None:
    """Where `zero` records the homing: --calibration, else beside the --exoskeleton file; the
    shipped device file is a template, so without either nothing is recorded.
    """
    if args.calibration is not None:
        return args.calibration
    if args.exoskeleton is not None:
        return calibration_path_for(args.exoskeleton)
    return None


def _record_zero(args: argparse.Namespace, device: Device, joint: str | None,
                 reading: float | None) -> str:
    """Write the homing record of ``joint``; returns the line to print about it.

    ``reading`` is the motor position at the pose (rad), None after a SET_ZERO that was not
    read back (the motor then reads 0 at the pose by definition).
    """
    target = _calibration_target(args)
    if joint is None:
        return "not recorded: the id is not in the device file"
    if target is None:
        return ("not recorded in a calibration file (this is the shipped device file): pass "
                "--exoskeleton LAB_FILE or --calibration PATH so the zero survives a power cycle")
    lines = record_zero(
        device, joint, target, pose=math.radians(args.pose), reading=reading,
        method="host" if args.no_set_zero else "set_zero", firmware=args.firmware,
        pose_file=pose_path_for(args.exoskeleton) if args.exoskeleton is not None else None)
    for line in lines[:-1]:
        print(line)
    return lines[-1]


def cmd_zero(args: argparse.Namespace) -> int:
    """Make the motor's current position its zero, after confirmation, and record it."""
    device = _load_device(args)
    if device.protocol == "cia402":
        raise Refused(ZERO_CIA402)
    if not 1 <= args.id <= 0xFF:
        raise ValueError(f"--id must be in 1..255, got {args.id}")
    if not args.yes and not sys.stdin.isatty():
        raise Refused(f"refusing to set the zero of motor {args.id} without confirmation: stdin "
                      "is not a terminal; pass --yes")
    known = _known_motors(device)
    info = known.get(args.id)
    who = f"motor {args.id} ({info.joint})" if info else f"motor {args.id} (not in the device file)"
    spec = info.spec if info else motor_spec(SCAN_FALLBACK_MODEL)
    bus = _open(args, device)
    try:
        _check_quiet(bus, FrameDecoder(known), args.force, "setting a zero")
        if not args.yes:
            what = ("Record the CURRENT position of {who} as its zero pose" if args.no_set_zero
                    else "Set the CURRENT position of {who} as its encoder zero").format(who=who)
            answer = input(f"{what}? The joint must be at its reference pose ({args.pose:+g}°) "
                           "and the motor not driven. [y/N] ")
            if answer.strip().lower() not in ("y", "yes"):
                print("not changed")
                return 1
        reading = None
        if args.no_set_zero:
            fb = probe(bus, args.id, spec, args.timeout)
            if fb is None:
                print(f"no reply from {who}: nothing recorded")
                return 1
            reading = fb.position
            print(f"{who} reads {fb.position:+.4f} rad at the reference pose; its own zero is "
                  "unchanged")
        else:
            _send(bus, (Frame(args.id, special_frame_data(SpecialFrame.SET_ZERO)),))
            print(f"zero set on {who}: its current position now reads 0 rad. The firmware "
                  "ignores CAN for about 1 s after a zero: wait before enabling it.")
        if args.verify and not args.no_set_zero:
            time.sleep(ZERO_SILENCE_S)
            fb = probe(bus, args.id, spec, args.timeout)
            if fb is None:
                print(f"verify: no reply from {who} after {ZERO_SILENCE_S:g} s")
                return 1
            print(f"verify: position {fb.position:+.4f} rad")
            reading = fb.position
    finally:
        bus.shutdown()
    print(_record_zero(args, device, info.joint if info else None, reading))
    return 0


# ----- selftest -------------------------------------------------------------------------------

def _device_protocol(device: Device) -> MotorProtocol:
    """The protocol the driver would use for this device (same construction as MotorDriver)."""
    return get_protocol(device.protocol, {m.can_id: m.spec for m in device.motors.values()})


def operator_mover() -> Mover:
    """Ask the operator to move each joint; recording starts when they press Enter."""
    if not sys.stdin.isatty():
        raise Refused("the velocity and sign checks need an operator at a terminal to move the "
                      "joints; pass --no-input to skip them (they are then reported as SKIP)")

    def mover(joint: str, instruction: str) -> None:
        input(f"\n{joint}: hands on the {joint}, patient out of the device. Press Enter, then "
              f"{instruction}. ")
        print(f"{joint}: recording ...", flush=True)
    return mover


def cmd_selftest(args: argparse.Namespace) -> int:
    """Run the bring-up checks on every motor of the device file; exit 1 on any FAIL."""
    device = _load_device(args)
    options = SelftestOptions(
        reply_timeout_s=args.timeout, max_latency_ms=args.max_latency_ms,
        temperature_min_c=args.temperature_min, temperature_max_c=args.temperature_max,
        velocity_ratio_min=args.velocity_ratio_min, velocity_ratio_max=args.velocity_ratio_max,
        move_s=args.move_s, hold_torque_nm=args.hold_torque,
        host_timeout_s=args.host_timeout_ms / 1e3)
    mover = None if args.no_input else operator_mover()
    pose_file = args.pose_file or pose_path_for(device.source)
    stored = read_shutdown_pose(pose_file)
    joints = [args.joint] if args.joint else list(device.joints)
    if device.protocol == "cia402":
        return _selftest_canopen(args, device, options, mover, joints)
    bus = _open(args, device)
    try:
        _check_quiet(bus, FrameDecoder(_known_motors(device)), args.force, "a self-test")
        if not args.json:
            print(f"exo_can selftest: {_bus_name(args, device)}, device {device.source}, "
                  f"protocol {device.protocol}; each motor is pushed with {args.hold_torque:g} "
                  "N·m for a moment (the host-silence check): patient OUT of the device",
                  flush=True)
        results = run_selftest(bus, device.motors, _device_protocol(device), options,
                               mover=mover,
                               stored_pose=stored, joints=joints)
    finally:
        bus.shutdown()
    failed = [r for r in results if r.verdict is Verdict.FAIL]
    if args.json:
        print(json.dumps({"device": device.source, "protocol": device.protocol,
                          "pose_file": str(pose_file) if stored is not None else None,
                          "passed": not failed, "results": [r.to_json() for r in results]},
                         ensure_ascii=False, indent=1))
    else:
        print(format_table(results))
        counts = {v: sum(r.verdict is v for r in results) for v in Verdict}
        print(f"{counts[Verdict.PASS]} PASS, {counts[Verdict.FAIL]} FAIL, "
              f"{counts[Verdict.SKIP]} SKIP (not verified)")
        print("self-test FAILED: fix each FAIL before a patient is in the device" if failed
              else "self-test passed")
    return 1 if failed else 0


def _check_quiet_canopen(bus: can.BusABC, device: Device, force: bool, what: str) -> None:
    """Refuse when a host already runs the drives (SYNC or RPDOs to them), unless ``force``."""
    nodes = {m.can_id for m in device.motors.values()}
    deadline = time.monotonic() + BUSY_LISTEN_S
    busy = False
    while (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=remaining)
        if msg is None:
            break
        busy |= msg.arbitration_id == 0x080 or (msg.arbitration_id - 0x200) in nodes
    if busy and not force:
        raise Refused(f"the bus is busy: SYNC / RPDOs to the drives in {BUSY_LISTEN_S:g} s (is "
                      f"can_driver running?); {what} would disturb it: stop it first, or pass "
                      "--force")


def _selftest_canopen(args: argparse.Namespace, device: Device, options: SelftestOptions,
                      mover: Mover | None, joints: list[str]) -> int:
    """The CiA 402 drives' bring-up checks (`exo_ros.canbus.cia402_selftest`); no torque."""
    from exo_ros.canbus.cia402 import Cia402Protocol
    from exo_ros.canbus.cia402_selftest import run_cia402_selftest

    protocol = _device_protocol(device)
    assert isinstance(protocol, Cia402Protocol)
    bus = _open(args, device)
    try:
        _check_quiet_canopen(bus, device, args.force, "a self-test")
        if not args.json:
            print(f"exo_can selftest: {_bus_name(args, device)}, device {device.source}, "
                  "protocol cia402: each drive is configured as can_driver does it and left "
                  "shut down, no torque", flush=True)
        results = run_cia402_selftest(bus, device.motors, protocol, options, mover=mover,
                                      joints=joints)
    finally:
        bus.shutdown()
    failed = [r for r in results if r.verdict is Verdict.FAIL]
    if args.json:
        print(json.dumps({"device": device.source, "protocol": device.protocol,
                          "passed": not failed, "results": [r.to_json() for r in results]},
                         ensure_ascii=False, indent=1))
    else:
        print(format_table(results))
        counts = {v: sum(r.verdict is v for r in results) for v in Verdict}
        print(f"{counts[Verdict.PASS]} PASS, {counts[Verdict.FAIL]} FAIL, "
              f"{counts[Verdict.SKIP]} SKIP (not verified)")
        print("self-test FAILED: fix each FAIL before a patient is in the device" if failed
              else "self-test passed")
    return 1 if failed else 0


# ----- monitor and decode ---------------------------------------------------------------------

class _Printer:
    """Prints decoded frames as text or JSON lines and counts them by kind (for the summary)."""

    def __init__(self, as_json: bool) -> None:
        self.as_json = as_json
        self.counts: collections.Counter[str] = collections.Counter()

    def __call__(self, frame: DecodedFrame, t: float, timestamp: float | None) -> None:
        self.counts[frame.kind.value] += 1
        if self.as_json:
            line = json.dumps(frame_to_json(frame, t, timestamp), ensure_ascii=False)
        else:
            line = format_frame(frame, t)
        print(line, flush=True)

    def summary(self) -> str:
        total = sum(self.counts.values())
        parts = ", ".join(f"{self.counts[k.value]} {k.value}" for k in FrameKind)
        return f"{total} frames ({parts})"


class _CanopenPrinter:
    """CANopen frames named (`exo_ros.canbus.cia402.name_frame`), as text or JSON lines."""

    def __init__(self, as_json: bool, device: Device) -> None:
        self.as_json = as_json
        self.joints = {m.can_id: joint for joint, m in device.motors.items()}
        self.counts: collections.Counter[str] = collections.Counter()

    def message(self, msg: can.Message, t: float) -> None:
        from exo_ros.canbus.cia402 import name_frame

        kind, node, what = name_frame(msg.arbitration_id, bytes(msg.data),
                                      is_extended_id=msg.is_extended_id)
        if msg.is_error_frame or msg.is_remote_frame:
            kind, node, what = "foreign", None, "error frame" if msg.is_error_frame else "remote"
        self.counts[kind] += 1
        joint = self.joints.get(node) if node is not None else None
        if self.as_json:
            print(json.dumps({"t": round(t, 6), "id": msg.arbitration_id, "kind": kind,
                              "node": node, "joint": joint, "data": bytes(msg.data).hex(),
                              "text": what}, ensure_ascii=False), flush=True)
        else:
            who = f"node {node}" + (f" ({joint})" if joint else "") if node else "-"
            print(f"{t:10.4f}  {msg.arbitration_id:03X}  {kind:<9} {who:<16} {what}",
                  flush=True)

    def summary(self) -> str:
        total = sum(self.counts.values())
        return f"{total} frames (" + ", ".join(f"{n} {k}" for k, n in sorted(
            self.counts.items())) + ")"


def _monitor_canopen(args: argparse.Namespace, device: Device) -> int:
    out = _CanopenPrinter(args.json, device)
    bus = _open(args, device)
    t0 = time.time()
    deadline = None if args.duration is None else time.monotonic() + args.duration
    print(f"exo_can monitor: {_bus_name(args, device)}, CANopen (Ctrl-C to stop)",
          file=sys.stderr)
    try:
        while deadline is None or (remaining := deadline - time.monotonic()) > 0:
            msg = bus.recv(timeout=0.1 if deadline is None else min(0.1, remaining))
            if msg is not None:
                out.message(msg, msg.timestamp - t0)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    print(out.summary(), file=sys.stderr)
    return 0


def cmd_monitor(args: argparse.Namespace) -> int:
    """Decode every frame on the bus until --duration elapses or Ctrl-C."""
    device = _load_device(args)
    if device.protocol == "cia402":
        return _monitor_canopen(args, device)
    decoder = FrameDecoder(_known_motors(device), fallback=_fallback_spec(args))
    out = _Printer(args.json)
    bus = _open(args, device)
    t0 = time.time()  # python-can timestamps are wall-clock seconds
    deadline = None if args.duration is None else time.monotonic() + args.duration
    print(f"exo_can monitor: {_bus_name(args, device)} (Ctrl-C to stop)", file=sys.stderr)
    try:
        while deadline is None or (remaining := deadline - time.monotonic()) > 0:
            msg = bus.recv(timeout=0.1 if deadline is None else min(0.1, remaining))
            if msg is not None:
                out(_decode_message(decoder, msg), msg.timestamp - t0, msg.timestamp)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    print(out.summary(), file=sys.stderr)
    return 0


def cmd_decode(args: argparse.Namespace) -> int:
    """Decode a log file written by candump -L, python-can or a vendor tool."""
    device = _load_device(args)
    decoder = FrameDecoder(_known_motors(device), fallback=_fallback_spec(args))
    out = _Printer(args.json)
    canopen_out = _CanopenPrinter(args.json, device) if device.protocol == "cia402" else None
    path: Path = args.file
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    t0: float | None = None
    try:
        with can.LogReader(path) as reader:
            for msg in reader:
                t0 = msg.timestamp if t0 is None else t0
                if canopen_out is not None:
                    canopen_out.message(msg, msg.timestamp - t0)
                    continue
                out(_decode_message(decoder, msg), msg.timestamp - t0, msg.timestamp)
    except (ValueError, IndexError, OSError) as exc:
        done = sum(out.counts.values())
        raise ValueError(f"{path}: cannot read as a CAN log (after {done} frames): {exc}"
                         ) from None
    print((canopen_out or out).summary(), file=sys.stderr)
    return 0


# ----- command line ---------------------------------------------------------------------------

def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("bus and device (defaults: the device file's bus section)")
    g.add_argument("--interface", help="python-can interface: socketcan, virtual, pcan, ...")
    g.add_argument("--channel", help="channel, e.g. can0 (vcan0 for a simulation)")
    g.add_argument("--bitrate", type=int, help="bit/s (socketcan takes it from `ip link`)")
    g.add_argument("--exoskeleton", type=Path, metavar="FILE",
                   help="device file (default: the shipped config/exoskeleton.yaml)")
    g.add_argument("--model", choices=sorted(VALID_MODELS), metavar="MODEL",
                   help="ranges for ids not in the device file; scan assumes "
                        f"{SCAN_FALLBACK_MODEL}, monitor/decode show them raw without it "
                        f"({', '.join(sorted(VALID_MODELS))})")
    return common


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree; subcommands share the bus/device options."""
    common = _common_options()
    parser = argparse.ArgumentParser(
        prog="exo_can",
        description="Bench tool for the AK motors on the CAN bus (MIT mode), no ROS needed.",
        epilog="Replies come on the master id 0 (or the driver id) with the motor id in D0; "
               "commands and special frames are sent to the motor id.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("scan", parents=[common], help="find the motors that answer",
                       description="For each id: enter motor mode, send a zero-torque command "
                       "(kp = kd = t_ff = 0), read the reply, exit motor mode. Exit 1 if none "
                       "answered.")
    p.add_argument("--ids", default="1-8", help="ids to try, e.g. 1-8 or 1,2,5 (default 1-8)")
    p.add_argument("--timeout", type=float, default=0.1, help="reply timeout per frame, s")
    p.add_argument("--force", action="store_true", help="scan even if the bus carries MIT "
                   "traffic from another host (it exits motor mode: torque off)")
    p.set_defaults(func=cmd_scan)

    p = sub.add_parser("zero", parents=[common], help="set a motor's encoder zero",
                       description="Send SET_ZERO (FF..FE) to one motor: its current position "
                       "becomes 0. Asks for confirmation unless --yes; the motor is silent for "
                       "about 1 s afterwards.")
    p.add_argument("--id", type=int, required=True, help="motor CAN id")
    p.add_argument("--yes", action="store_true", help="do not ask (scripts; no TTY needed)")
    p.add_argument("--verify", action="store_true",
                   help=f"wait {ZERO_SILENCE_S:g} s, then read the position back (scan-style)")
    p.add_argument("--timeout", type=float, default=0.1, help="reply timeout for --verify, s")
    p.add_argument("--force", action="store_true",
                   help="zero even if the bus carries MIT traffic from another host")
    p.add_argument("--pose", type=float, default=0.0, metavar="DEG",
                   help="the joint's angle at the reference pose (default 0°)")
    p.add_argument("--calibration", type=Path, metavar="FILE",
                   help="homing record to update (default: <device>.calibration.yaml beside "
                        "the --exoskeleton file; nothing is recorded for the shipped file)")
    p.add_argument("--no-set-zero", action="store_true",
                   help="leave the motor's zero alone: read its position at the pose and "
                        "record the offset (firmware whose zero does not survive power)")
    p.add_argument("--firmware", default="unknown",
                   help="firmware version to note in the record, e.g. V2.1 (MIT mode cannot "
                        "query it)")
    p.set_defaults(func=cmd_zero)

    p = sub.add_parser("selftest", parents=[common], help="bring-up checks of every motor",
                       description="Per motor: answers in the configured protocol, reply "
                       "latency, position inside the frame's range and against the last clean "
                       "shutdown, temperature and error byte, velocity scaling and sign while "
                       "the operator moves the joint, and the firmware's host-silence timeout "
                       "(a small torque, then silence). Patient OUT of the device. Exit 1 on any "
                       "FAIL.")
    p.add_argument("--joint", choices=("knee", "ankle"), help="test one joint only")
    p.add_argument("--no-input", action="store_true",
                   help="no operator: skip the checks that need the joint moved by hand")
    p.add_argument("--json", action="store_true", help="the table as JSON")
    p.add_argument("--timeout", type=float, default=0.1, help="reply timeout per frame, s")
    p.add_argument("--max-latency-ms", type=float, default=5.0,
                   help="median reply latency allowed, ms (default 5)")
    p.add_argument("--temperature-min", type=float, default=5.0, metavar="C",
                   help="room-temperature window, low end (default 5 °C)")
    p.add_argument("--temperature-max", type=float, default=50.0, metavar="C",
                   help="room-temperature window, high end (default 50 °C)")
    p.add_argument("--velocity-ratio-min", type=float, default=0.8,
                   help="lowest accepted d(position)/dt over reported velocity (default 0.8)")
    p.add_argument("--velocity-ratio-max", type=float, default=1.25,
                   help="highest accepted ratio (default 1.25)")
    p.add_argument("--move-s", type=float, default=5.0, metavar="S",
                   help="how long each joint's motion is recorded (default 5 s)")
    p.add_argument("--hold-torque", type=float, default=0.5, metavar="NM",
                   help="joint torque held before the silence (kp = kd = 0; default 0.5 N·m)")
    p.add_argument("--host-timeout-ms", type=float, default=100.0, metavar="MS",
                   help="the motor must have dropped its command after this much host "
                        "silence (default 100 ms)")
    p.add_argument("--pose-file", type=Path, metavar="FILE",
                   help="last-clean-shutdown pose (default: <device>.last_pose.yaml beside the "
                        "device file; skipped when absent)")
    p.add_argument("--force", action="store_true",
                   help="test even if the bus carries MIT traffic from another host")
    p.set_defaults(func=cmd_selftest)

    p = sub.add_parser("monitor", parents=[common], help="decode the live bus",
                       description="Print every frame: time, id, direction (-> to motor, <- "
                       "from motor, ?? foreign), motor and decoded fields. Sends nothing.")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per frame")
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser("decode", parents=[common], help="decode a CAN log file",
                       description="Decode a log like monitor does: candump -L .log, .asc, "
                       ".blf, .csv, .trc, ... (python-can's readers, chosen by suffix).")
    p.add_argument("file", type=Path, metavar="FILE", help="log file")
    p.add_argument("--json", action="store_true", help="one JSON object per frame")
    p.set_defaults(func=cmd_decode)
    return parser


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (2 with one line on any input or bus error)."""
    args = build_parser().parse_args(argv)
    with raise_on_signals():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    """The subcommand, with one line for every error and every stop signal."""
    try:
        return int(args.func(args))
    except (ConfigError, CanbusError, Refused, ValueError) as exc:
        print(f"exo_can: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except can.CanError as exc:
        print(f"exo_can: error: CAN: {_one_line(exc)}", file=sys.stderr)
        return 2
    except StopRequested as exc:
        # Every exchange that enters motor mode exits it in its `finally` (probe, selftest).
        announce(f"exo_can: {exc.describe()}: no motor left in motor mode; exit status "
                 f"{exc.status}")
        return exc.status
    except KeyboardInterrupt:
        print("exo_can: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())

