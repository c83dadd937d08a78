"""`exo_can`: bench tool for the AK motors on the CAN bus, no ROS needed.

Subcommands: scan (which ids answer, and their state), zero (set the encoder zero), monitor (live
decode of every frame) and decode (the same from a candump/asc/blf/csv log). The bus defaults and
the id -> joint/model table come from the device file (config/exoskeleton.yaml), so what is printed
matches what can_driver will do. Errors exit with status 2 and one line.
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

import can

from exo_ros.canbus.ak_mit import ZERO_COMMAND, SpecialFrame, special_frame_data
from exo_ros.canbus.bus import BusOpenError, open_bus
from exo_ros.canbus.errors import CanbusError
from exo_ros.canbus.protocol import AkMitProtocol, Feedback, Frame, to_message
from exo_ros.canbus.specs import VALID_MODELS, MotorSpec, motor_spec
from exo_ros.canbus.tools import (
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
from exo_ros.device import Device, config_path, load_device_file
from exo_ros.errors import ExoError
from exo_ros.patient import ConfigError

#: Spec used by `scan` for ids that are not in the device file (position and temperature do not
#: depend on it; velocity and torque scaling do, so those columns are marked with "?").
SCAN_FALLBACK_MODEL = "AK80-9"

#: How long scan/zero listen first: MIT traffic from another host (can_driver) means they would
#: disturb a running controller, or a patient's leg, so they refuse unless --force.
BUSY_LISTEN_S = 0.2

#: The firmware ignores CAN after SET_ZERO for about 0.5-1.5 s; --verify waits this long.
ZERO_SILENCE_S = 1.5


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


def cmd_scan(args: argparse.Namespace) -> int:
    """Find the answering motor ids and print their state."""
    device = _load_device(args)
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

def cmd_zero(args: argparse.Namespace) -> int:
    """Make the motor's current position its zero, after confirmation."""
    device = _load_device(args)
    if not 1 <= args.id <= 0xFF:
        raise ValueError(f"--id must be in 1..255, got {args.id}")
    if not args.yes and not sys.stdin.isatty():
        raise Refused(f"refusing to set the zero of motor {args.id} without confirmation: stdin "
                      "is not a terminal; pass --yes")
    known = _known_motors(device)
    info = known.get(args.id)
    who = f"motor {args.id} ({info.joint})" if info else f"motor {args.id} (not in the device file)"
    bus = _open(args, device)
    try:
        _check_quiet(bus, FrameDecoder(known), args.force, "setting a zero")
        if not args.yes:
            answer = input(f"Set the CURRENT position of {who} as its encoder zero? The joint must "
                           "be at its reference pose and the motor not driven. [y/N] ")
            if answer.strip().lower() not in ("y", "yes"):
                print("not changed")
                return 1
        _send(bus, (Frame(args.id, special_frame_data(SpecialFrame.SET_ZERO)),))
        print(f"zero set on {who}: its current position now reads 0 rad. The firmware ignores CAN "
              f"for about 1 s after a zero: wait before enabling it. The device file's "
              f"zero_offset still applies on top.")
        if args.verify:
            time.sleep(ZERO_SILENCE_S)
            fb = probe(bus, args.id, info.spec if info else motor_spec(SCAN_FALLBACK_MODEL),
                       args.timeout)
            if fb is None:
                print(f"verify: no reply from {who} after {ZERO_SILENCE_S:g} s")
                return 1
            print(f"verify: position {fb.position:+.4f} rad")
    finally:
        bus.shutdown()
    return 0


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


def cmd_monitor(args: argparse.Namespace) -> int:
    """Decode every frame on the bus until --duration elapses or Ctrl-C."""
    device = _load_device(args)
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
    path: Path = args.file
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    t0: float | None = None
    try:
        with can.LogReader(path) as reader:
            for msg in reader:
                t0 = msg.timestamp if t0 is None else t0
                out(_decode_message(decoder, msg), msg.timestamp - t0, msg.timestamp)
    except (ValueError, IndexError, OSError) as exc:
        done = sum(out.counts.values())
        raise ValueError(f"{path}: cannot read as a CAN log (after {done} frames): {exc}"
                         ) from None
    print(out.summary(), file=sys.stderr)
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
    p.set_defaults(func=cmd_zero)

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
    try:
        return int(args.func(args))
    except (ConfigError, CanbusError, Refused, ValueError) as exc:
        print(f"exo_can: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except can.CanError as exc:
        print(f"exo_can: error: CAN: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("exo_can: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())

