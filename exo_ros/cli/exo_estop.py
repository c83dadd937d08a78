"""`exo_estop`: the operator's software e-stop on /estop (std_msgs/Bool, latched).

    exo_estop                    space or Enter toggles, p presses, r releases, q quits
    exo_estop --press            publish true once (exit 1 if nobody listens)
    exo_estop --release          publish false once
    exo_estop --heartbeat        the same keys, and the state published at --rate Hz: the
                                 nodes' deadman (estop.heartbeat_timeout) treats silence as a press

Without a terminal the keys come as lines on stdin (`press`, `release`, `toggle` or an empty
line, `quit`); the end of stdin quits, except that a heartbeat goes on until SIGINT/SIGTERM.
The publisher is transient-local, so a node that starts later still hears the last state while
the tool runs. The heartbeat starts pressed unless `--release` is given, and
quitting it publishes a press first: the e-stop tool going away never leaves the motors on.
The software e-stop is not the hardware one: a killed node cannot stop the motors (README).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import sys
import threading
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from exo_ros.nodes.common import StopFlag

PRESS, RELEASE, TOGGLE, QUIT, EOF = "press", "release", "toggle", "quit", "eof"
_WORDS = {"press": PRESS, "p": PRESS, "true": PRESS, "1": PRESS,
          "release": RELEASE, "r": RELEASE, "false": RELEASE, "0": RELEASE,
          "toggle": TOGGLE, "t": TOGGLE, "": TOGGLE, "quit": QUIT, "q": QUIT, "exit": QUIT}
_KEYS = {" ": TOGGLE, "\r": TOGGLE, "\n": TOGGLE, "p": PRESS, "r": RELEASE, "q": QUIT,
         "\x03": QUIT, "\x04": QUIT}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="exo_estop", description="software e-stop on /estop (std_msgs/Bool, latched)")
    once = parser.add_mutually_exclusive_group()
    once.add_argument("--press", action="store_true", help="publish true once and exit "
                      "(with --heartbeat: start pressed, the default)")
    once.add_argument("--release", action="store_true", help="publish false once and exit "
                      "(with --heartbeat: start released)")
    parser.add_argument("--heartbeat", action="store_true",
                        help="publish the state at --rate Hz for the nodes' deadman")
    parser.add_argument("--rate", type=float, default=20.0,
                        help="heartbeat rate, Hz (default 20; 1..200)")
    parser.add_argument("--wait", type=float, default=2.0,
                        help="one-shot: s to wait for a subscriber (default 2)")
    args = parser.parse_args(argv)
    if not 1.0 <= args.rate <= 200.0:
        parser.error(f"--rate {args.rate:g} outside [1, 200] Hz")
    if not 0.0 <= args.wait <= 60.0:
        parser.error(f"--wait {args.wait:g} outside [0, 60] s")
    return args


def command_of_line(line: str) -> str | None:
    """A stdin line → command (None: not understood)."""
    return _WORDS.get(line.strip().lower())


@contextlib.contextmanager
def _raw_terminal() -> Iterator[None]:
    """Single key presses from the terminal (restored on exit)."""
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _read_commands(commands: queue.Queue[str], tty_input: bool) -> None:
    """Keys (terminal) or lines (pipe) → commands, then EOF."""
    if tty_input:
        while True:
            key = sys.stdin.read(1)
            if not key:
                break
            if key.lower() in _KEYS:
                commands.put(_KEYS[key.lower()])
    else:
        for line in sys.stdin:
            command = command_of_line(line)
            if command is None:
                sys.stderr.write(f"exo_estop: unknown command {line.strip()!r} "
                                 "(press, release, toggle, quit)\n")
            else:
                commands.put(command)
    commands.put(EOF)


def _say(text: str) -> None:
    print(f"exo_estop: {text}", flush=True)


def run(args: argparse.Namespace) -> int:
    """Publish what the operator asks; 0, or 1 when a one-shot found no subscriber."""
    import rclpy
    from rclpy.duration import Duration
    from std_msgs.msg import Bool

    from exo_ros.nodes.common import ESTOP_QOS, init_rclpy, stop_on_signals

    init_rclpy([sys.argv[0]])
    node = rclpy.create_node(f"exo_estop_{os.getpid()}")
    pub = node.create_publisher(Bool, "/estop", ESTOP_QOS)
    # Ctrl-C ends the loop; the press that leaving publishes is not cut short by another one.
    with stop_on_signals() as stop:
        try:
            if not args.heartbeat and (args.press or args.release):
                state = bool(args.press)
                deadline = time.monotonic() + args.wait
                while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                    time.sleep(0.02)
                listeners = pub.get_subscription_count()
                pub.publish(Bool(data=state))
                pub.wait_for_all_acked(Duration(seconds=max(args.wait, 0.5)))
                if listeners == 0:
                    _say(f"{'pressed' if state else 'released'}, but nobody listens on /estop")
                    return 1
                _say(f"{'pressed' if state else 'released'} ({listeners} subscription(s))")
                return 0
            return _interactive(args, pub, Bool, stop)
        finally:
            node.destroy_node()
            rclpy.try_shutdown()


def _interactive(args: argparse.Namespace, pub: Any, bool_type: Any, stop: StopFlag) -> int:
    """Keys/lines change the state; the heartbeat republishes it at the rate."""
    tty_input = sys.stdin.isatty()
    commands: queue.Queue[str] = queue.Queue()
    pressed = not args.release if args.heartbeat else False
    period = 1.0 / args.rate
    reader = threading.Thread(target=_read_commands, args=(commands, tty_input), daemon=True)
    terminal = _raw_terminal() if tty_input else contextlib.nullcontext()
    with terminal:
        reader.start()
        if args.heartbeat:
            pub.publish(bool_type(data=pressed))
        _say((f"heartbeat at {args.rate:g} Hz, " if args.heartbeat else "")
             + f"{'PRESSED' if pressed else 'released'}; space/Enter toggles, p press, "
             "r release, q quit")
        while not stop.is_set():
            try:
                command = commands.get(timeout=period if args.heartbeat else 0.1)
            except queue.Empty:
                if args.heartbeat:
                    pub.publish(bool_type(data=pressed))
                continue
            if command == EOF:
                if args.heartbeat:
                    continue  # the heartbeat goes on (stdin closed, e.g. under launch)
                break
            if command == QUIT:
                break
            pressed = (not pressed if command == TOGGLE else command == PRESS)
            pub.publish(bool_type(data=pressed))
            _say("PRESSED" if pressed else "released")
        if args.heartbeat:
            from rclpy.duration import Duration

            pub.publish(bool_type(data=True))  # leaving is a press
            pub.wait_for_all_acked(Duration(seconds=1.0))
            _say("quit: PRESSED")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console script `exo_estop`."""
    return run(parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
