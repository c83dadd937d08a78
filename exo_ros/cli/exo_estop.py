"""`exo_estop`: the operator's software e-stop, one identified source on /estop/sources.

    exo_estop                    space or Enter toggles, p presses, r releases, q quits
                                 (source "console")
    exo_estop --heartbeat        the same keys, and the state sent at --rate Hz: the nodes'
                                 deadman (estop.heartbeat_timeout) treats silence as a press
                                 (source "heartbeat")
    exo_estop --press            press once (source "oneshot"); exit 1 if no node heard it
    exo_estop --release          release once (source "oneshot": the one-shot press)
    exo_estop --release --source NAME   release the press of source NAME only
    exo_estop --release --all    the operator's release of every source (anonymous included)

The e-stop the nodes see is the OR of its sources (exo_ros.safety.estop): a release clears only
the source it names, so a one-shot `--press` from a second terminal stays pressed while a
`--heartbeat` instance keeps sending "released" for its own source, until `--release` (same
default source "oneshot", or `--source` naming it) or `--release --all`. `--source NAME`
replaces the default of any mode; two instances with the same name are one source (the later
one's sequence numbers win). The plain /estop std_msgs/Bool is the anonymous source
(`ros2 topic pub`, a hardware button bridge); this tool does not publish it, since its "false"
would release a press the anonymous source made. The tool prints the combined state the nodes
report (their `...: e-stop` statuses on /diagnostics).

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
import math
import os
import queue
import sys
import threading
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from exo_ros.safety.process_exit import StopFlag

PRESS, RELEASE, TOGGLE, QUIT, EOF = "press", "release", "toggle", "quit", "eof"
_WORDS = {"press": PRESS, "p": PRESS, "true": PRESS, "1": PRESS,
          "release": RELEASE, "r": RELEASE, "false": RELEASE, "0": RELEASE,
          "toggle": TOGGLE, "t": TOGGLE, "": TOGGLE, "quit": QUIT, "q": QUIT, "exit": QUIT}
_KEYS = {" ": TOGGLE, "\r": TOGGLE, "\n": TOGGLE, "p": PRESS, "r": RELEASE, "q": QUIT,
         "\x03": QUIT, "\x04": QUIT}


#: Default source ids (`--source` replaces them): an interactive or heartbeat instance and a
#: one-shot press are different sources, and a one-shot release clears the one-shot press.
DEFAULT_SOURCES = {"interactive": "console", "heartbeat": "heartbeat", "oneshot": "oneshot"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="exo_estop", description="software e-stop: one identified source on "
        "/estop/sources (the nodes' e-stop is the OR of all sources)")
    once = parser.add_mutually_exclusive_group()
    once.add_argument("--press", action="store_true", help="press once and exit "
                      "(with --heartbeat: start pressed, the default)")
    once.add_argument("--release", action="store_true", help="release once and exit "
                      "(with --heartbeat: start released)")
    parser.add_argument("--all", action="store_true",
                        help="with --release: the operator's release of every source")
    parser.add_argument("--source", default=None,
                        help="this source's id (default: console, heartbeat with --heartbeat, "
                        "oneshot for --press/--release)")
    parser.add_argument("--heartbeat", action="store_true",
                        help="send the state at --rate Hz for the nodes' deadman")
    parser.add_argument("--rate", type=float, default=20.0,
                        help="heartbeat rate, Hz (default 20; 1..200)")
    parser.add_argument("--wait", type=float, default=2.0,
                        help="one-shot: s to wait for a subscriber (default 2)")
    args = parser.parse_args(argv)
    if not 1.0 <= args.rate <= 200.0:
        parser.error(f"--rate {args.rate:g} outside [1, 200] Hz")
    if not 0.0 <= args.wait <= 60.0:
        parser.error(f"--wait {args.wait:g} outside [0, 60] s")
    if args.all and (not args.release or args.heartbeat):
        parser.error("--all goes with a one-shot --release (the release of every source)")
    if args.source is not None and not args.source.strip():
        parser.error("--source: an empty source id; give a name")
    if args.source is None:
        mode = "heartbeat" if args.heartbeat else "oneshot" if args.press or args.release \
            else "interactive"
        args.source = DEFAULT_SOURCES[mode]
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


class _Sender:
    """This tool's source on /estop/sources: each message stamped now, its sequence one up.

    The sequence starts at the wall clock in microseconds, so a restarted instance with the
    same source id continues above the last one (the nodes refuse a lower one as a replay).
    """

    def __init__(self, pub: Any, source: str) -> None:
        self.pub = pub
        self.source = source
        self.sequence = int(time.time() * 1e6)

    def send(self, pressed: bool, release_all: bool = False) -> None:
        from exo_ros.nodes.estop_input import sources_array

        self.sequence += 1
        self.pub.publish(sources_array(self.source, pressed, self.sequence, time.time(),
                                       release_all=release_all))


class _CombinedState:
    """The nodes' e-stop statuses on /diagnostics (`<node>: e-stop`), as this tool sees them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.latest: dict[str, tuple[float, Any]] = {}  # name → (received, status)
        self._printed: dict[str, str] = {}

    def on_diagnostics(self, msg: Any) -> None:
        now = time.monotonic()
        with self._lock:
            for status in msg.status:
                if status.name.endswith(": e-stop"):
                    self.latest[status.name] = (now, status)

    def since(self, t: float) -> dict[str, Any]:
        """The latest status of each node received after `t`."""
        with self._lock:
            return {n: st for n, (at, st) in self.latest.items() if at > t}

    def print_changes(self) -> None:
        """Print a node's e-stop status when its message changes."""
        for name, status in sorted(self.since(-math.inf).items()):
            if self._printed.get(name) != status.message:
                self._printed[name] = status.message
                _say(f"  {name}: {status.message}")

    def show_after(self, t: float, source: str, pressed: bool, timeout: float) -> None:
        """Print the nodes' statuses received after `t`, waiting up to `timeout` s for one
        that reports `source` in the state just sent.
        """
        want = "PRESSED" if pressed else "released"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(kv.key == f"source.{source}" and kv.value.startswith(want)
                   for st in self.since(t).values() for kv in st.values):
                break
            time.sleep(0.05)
        seen = self.since(t)
        if not seen:
            _say("no node's e-stop status on /diagnostics yet")
        for name, status in sorted(seen.items()):
            _say(f"  {name}: {status.message}")


def run(args: argparse.Namespace) -> int:
    """Publish what the operator asks; 0, or 1 when a one-shot reached no subscriber."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor

    from exo_ros.nodes.estop_input import ESTOP_SOURCES_TOPIC
    from exo_ros.nodes.qos import ESTOP_QOS
    from exo_ros.nodes.run import init_rclpy
    from exo_ros.safety.process_exit import stop_on_signals

    init_rclpy([sys.argv[0]])
    node = rclpy.create_node(f"exo_estop_{os.getpid()}")
    sender = _Sender(node.create_publisher(DiagnosticArray, ESTOP_SOURCES_TOPIC, ESTOP_QOS),
                     args.source)
    combined = _CombinedState()
    node.create_subscription(DiagnosticArray, "/diagnostics", combined.on_diagnostics, 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
    spinner.start()
    # Ctrl-C ends the loop; the press that leaving publishes is not cut short by another one.
    with stop_on_signals() as stop:
        try:
            if not args.heartbeat and (args.press or args.release):
                return _one_shot(args, sender, combined, Duration)
            return _interactive(args, sender, combined, stop)
        finally:
            executor.shutdown(timeout_sec=1.0)
            spinner.join(2.0)  # no callback may run while the node goes away
            node.destroy_node()
            rclpy.try_shutdown()


def _spin(executor: Any) -> None:
    with contextlib.suppress(Exception):  # ends with the executor's shutdown
        executor.spin()


def _one_shot(args: argparse.Namespace, sender: _Sender, combined: _CombinedState,
              duration: Any) -> int:
    """One press or release: exit 1 when no subscription matched or none acknowledged it."""
    pressed = bool(args.press)
    what = ("released ALL sources" if args.all else
            f"{'pressed' if pressed else 'released'} source {args.source!r}")
    pub = sender.pub
    deadline = time.monotonic() + args.wait
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    listeners = pub.get_subscription_count()
    sent = time.monotonic()
    sender.send(pressed, release_all=args.all)
    acked = pub.wait_for_all_acked(duration(seconds=max(args.wait, 0.5)))
    if listeners == 0:
        _say(f"{what}, but nobody listens on /estop/sources: NOT delivered")
        return 1
    if not acked:
        _say(f"{what}, but no subscriber acknowledged it within {max(args.wait, 0.5):g} s: "
             "NOT delivered")
        return 1
    _say(f"{what} ({listeners} subscription(s))")
    combined.show_after(sent, args.source, pressed, min(args.wait, 1.0))
    return 0


def _interactive(args: argparse.Namespace, sender: _Sender, combined: _CombinedState,
                 stop: StopFlag) -> int:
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
            sender.send(pressed)
        _say((f"heartbeat at {args.rate:g} Hz, " if args.heartbeat else "")
             + f"source {args.source!r} {'PRESSED' if pressed else 'released'}; "
             "space/Enter toggles, p press, r release, q quit")
        while not stop.is_set():
            combined.print_changes()
            try:
                command = commands.get(timeout=period if args.heartbeat else 0.1)
            except queue.Empty:
                if args.heartbeat:
                    sender.send(pressed)
                continue
            if command == EOF:
                if args.heartbeat:
                    continue  # the heartbeat goes on (stdin closed, e.g. under launch)
                break
            if command == QUIT:
                break
            pressed = (not pressed if command == TOGGLE else command == PRESS)
            sender.send(pressed)
            _say("PRESSED" if pressed else "released")
        if args.heartbeat:
            from rclpy.duration import Duration

            sender.send(True)  # leaving is a press
            sender.pub.wait_for_all_acked(Duration(seconds=1.0))
            _say("quit: PRESSED")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console script `exo_estop`."""
    return run(parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
