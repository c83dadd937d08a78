r"""Every way an exo_ros process can end or be stopped, and what each one does (no ROS here).

A process that drives motors must run its safe stop (zero torque, exit motor mode) on every way
out it can see: the operator's Ctrl-C (SIGINT), a supervisor's SIGTERM, a closed terminal or a
lost SSH session (SIGHUP), Ctrl-\ (SIGQUIT), an unhandled exception in any thread. It must
never be paused with torque on: Ctrl-Z (SIGTSTP) and the background-terminal stops
(SIGTTIN/SIGTTOU) would freeze every watchdog while the motors keep their last command, so they
are refused. SIGSTOP and SIGKILL cannot be caught (nor a power loss): the motors' own CAN
timeout, checked by `exo_can selftest`, is the last line there.

`stop_on_signals` installs the handlers and yields the `StopFlag` the loops poll; the nodes'
`run_node`, exo_sim and exo_estop use it. The handlers only store attributes and make one raw
write(2): a handler runs between two bytecodes of whatever the main thread was doing, a second
signal's handler can run inside the first one's, and anything that takes a lock there
(threading.Event.set, the logging module, sys.stderr) can wait for itself forever.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from types import FrameType

__all__ = [
    "FAILURE_STATUS",
    "PAUSE_SIGNALS",
    "STOP_SIGNALS",
    "StopFlag",
    "StopSignal",
    "announce",
    "describe_exception",
    "exit_line",
    "print_traceback",
    "stop_on_signals",
]


@dataclass(frozen=True)
class StopSignal:
    """A signal that ends the process through its safe stop."""

    signum: int
    why: str  # what usually sends it, for the exit line
    status: int  # the exit status once the safe stop ran


#: The signals that end an exo_ros process through its safe stop, and its exit status then.
#: SIGINT and SIGTERM are the operator's and the supervisor's requested stop: status 0 (as
#: before). SIGHUP and SIGQUIT end a session nobody asked to end (the terminal went away; the
#: "quit" key, which by default dumps core): 128 + the signal's number, the status a shell
#: gives a process that signal killed, so that a script still sees how the session ended,
#: while the log line says the motors were stopped first.
STOP_SIGNALS: dict[int, StopSignal] = {s.signum: s for s in (
    StopSignal(signal.SIGINT, "Ctrl-C", 0),
    StopSignal(signal.SIGTERM, "terminate request", 0),
    StopSignal(signal.SIGHUP, "terminal closed or SSH session lost", 128 + signal.SIGHUP),
    StopSignal(signal.SIGQUIT, "Ctrl-\\", 128 + signal.SIGQUIT),
)}
#: The signals that would pause the process (job control): refused, said once.
PAUSE_SIGNALS: tuple[int, ...] = (signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU)
#: Exit status after an unhandled exception (in a callback, a thread, or the safe stop).
FAILURE_STATUS = 1

_ALREADY_STOPPING = b"exo_ros: already stopping safely; further signals are ignored " \
                    b"(SIGKILL forces it)\n"
#: The refusal's line per pause signal, made before any handler runs (a handler builds nothing).
_PAUSE_REFUSED: dict[int, bytes] = {
    sig: (f"exo_ros: {signal.Signals(sig).name} refused: a process that drives motors cannot "
          "be paused (its watchdogs would freeze with the motors' torque on); stop it with "
          "Ctrl-C (SIGINT) or SIGTERM, or press the e-stop\n").encode()
    for sig in PAUSE_SIGNALS}


class StopFlag:
    """A stop requested by a signal, an exception in another thread, or code; polled by the
    loops that end on it.

    Not a threading.Event: a handler runs between two bytecodes of whatever the main thread was
    doing, a second signal's handler can run inside the first one's, and Event.set() takes a
    lock. A Ctrl-C landing inside another's set() then waited for itself forever, and the safe
    stop never ran (a double Ctrl-C in a loaded run). Counting signals in attributes takes no
    lock, and a handler that calls nothing (but one write) leaves no point for another to run.
    """

    __slots__ = ("failure", "first_signal", "refused", "requested", "signals", "warned")

    def __init__(self) -> None:
        self.requested = False
        self.signals = 0  # stop signals (STOP_SIGNALS) received
        self.warned = False  # "already stopping" said
        self.first_signal = 0  # the signal that asked for the stop (0: none)
        self.refused = 0  # the first pause signal refused (0: none)
        self.failure = ""  # the one-line reason of an unhandled exception ("" = none)

    def set(self) -> None:
        """Request the stop from code (the end of a session)."""
        self.requested = True

    def is_set(self) -> bool:
        """Whether a stop was requested, by a signal, a failure or by code."""
        return self.requested

    def fail(self, reason: str) -> None:
        """Request the stop for an unhandled exception (`reason`, one line); the first wins."""
        if not self.failure:
            self.failure = reason
        self.requested = True

    def exit_status(self) -> int:
        """The process's exit status: FAILURE_STATUS after a failure, else the first stop
        signal's (0 for none).
        """
        if self.failure:
            return FAILURE_STATUS
        sig = STOP_SIGNALS.get(self.first_signal)
        return 0 if sig is None else sig.status


def describe_exception(exc: BaseException) -> str:
    """`Type: message` on one line."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def exit_line(who: str, stop: StopFlag, stopped: str = "safe stop done") -> str:
    """The one line a process ends with: why it stopped, that `stopped`, its exit status.
    Empty when nothing but the code asked for the stop (the end of a session).
    """
    status = stop.exit_status()
    done = f"{stopped}; " if stopped else ""
    if stop.failure:
        return f"[FATAL] {who}: {stop.failure}; {done}exit status {status}"
    sig = STOP_SIGNALS.get(stop.first_signal)
    if sig is None:
        return ""
    return (f"[INFO] {who}: stopped by {signal.Signals(sig.signum).name} ({sig.why}): "
            f"{done}exit status {status}")


def announce(line: str) -> None:
    """Write `line` to stderr, never raising: after a SIGHUP the terminal may be gone."""
    if line:
        with contextlib.suppress(OSError):
            os.write(2, (line + "\n").encode(errors="replace"))


@contextlib.contextmanager
def stop_on_signals(on_thread_exception: bool = True) -> Iterator[StopFlag]:
    """Every stop signal (`STOP_SIGNALS`) sets the yielded flag: the loop polling it ends
    between two callbacks; pause signals (`PAUSE_SIGNALS`) are refused and said once. With
    `on_thread_exception`, an unhandled exception in another thread (threading.excepthook)
    prints its traceback and requests the stop as a failure (`StopFlag.fail`).

    Further signals do not interrupt the stop: a double Ctrl-C must not cut the driver's safe
    stop (zero torque, exit motor mode) short; the second one says so, once. SIGKILL remains
    for a stop that hangs. Handlers are restored on exit, unless a signal arrived: the process
    is then on its way out (closing a bag, shutting rclpy down), and a further Ctrl-C in those
    last steps must neither cut them short nor end the process "killed by SIGINT". The pause
    signals stay refused until the process ends.
    """
    stop = StopFlag()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        # Attribute stores only, and one raw write(2): not sys.stderr, which the interrupted
        # code may be writing (a reentrant write raises), nor the node's logger (may be gone).
        stop.signals += 1
        if not stop.first_signal:
            stop.first_signal = signum
        stop.requested = True
        if stop.signals > 1 and not stop.warned:
            stop.warned = True
            try:  # noqa: SIM105 - contextlib.suppress is a call another handler can run in
                os.write(2, _ALREADY_STOPPING)
            except OSError:
                pass

    if threading.current_thread() is not threading.main_thread():
        yield stop  # signals reach the main thread only: nothing to install here
        return
    previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
    for sig in PAUSE_SIGNALS:
        signal.signal(sig, _pause_refuser(stop))
    hook = threading.excepthook
    if on_thread_exception:
        threading.excepthook = _stopping_hook(stop, hook)
    try:
        yield stop
    finally:
        threading.excepthook = hook
        if not stop.signals:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def _pause_refuser(stop: StopFlag) -> Callable[[int, FrameType | None], None]:
    """The handler of the pause signals: refused, and said once (attribute stores, one write)."""

    def on_pause(signum: int, frame: FrameType | None) -> None:
        if not stop.refused:
            stop.refused = signum
            try:  # noqa: SIM105 - contextlib.suppress is a call another handler can run in
                os.write(2, _PAUSE_REFUSED[signum])
            except (OSError, KeyError):
                pass

    return on_pause


def _stopping_hook(stop: StopFlag, default: Callable[[threading.ExceptHookArgs], object]
                   ) -> Callable[[threading.ExceptHookArgs], None]:
    """threading.excepthook: the traceback as before, then the stop, as a failure."""

    def hook(args: threading.ExceptHookArgs) -> None:
        if args.exc_type is SystemExit:
            return
        with contextlib.suppress(Exception):
            default(args)
        name = args.thread.name if args.thread is not None else "?"
        exc = args.exc_value if args.exc_value is not None else args.exc_type()
        stop.fail(f"unhandled exception in thread {name!r}: {describe_exception(exc)}")

    return hook


def print_traceback(exc: BaseException) -> None:
    """The traceback of `exc` on stderr, never raising (the terminal may be gone)."""
    with contextlib.suppress(Exception):
        announce("".join(traceback.format_exception(exc)).rstrip())


class StopRequested(KeyboardInterrupt):
    """Raised in the main thread of a synchronous tool by the first stop signal
    (`raise_on_signals`), so that its `finally` blocks (exit motor mode) run as for Ctrl-C.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def status(self) -> int:
        """128 + the signal: what a shell reports for a process that signal ended."""
        return 128 + self.signum

    def describe(self) -> str:
        sig = STOP_SIGNALS.get(self.signum)
        why = f" ({sig.why})" if sig is not None else ""
        return f"stopped by {signal.Signals(self.signum).name}{why}"


@contextlib.contextmanager
def raise_on_signals() -> Iterator[StopFlag]:
    """For a tool without an event loop (exo_can): the first stop signal raises
    `StopRequested` where the main thread is, so the `try/finally` around every motor-mode
    exchange releases the motors; later ones are ignored (said once), so the release itself is
    not cut short. Pause signals are refused as in `stop_on_signals`. Handlers are restored on
    exit when no signal came.
    """
    stop = StopFlag()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.signals += 1
        stop.requested = True
        if stop.signals == 1:
            stop.first_signal = signum
            raise StopRequested(signum)
        if not stop.warned:
            stop.warned = True
            try:  # noqa: SIM105 - contextlib.suppress is a call another handler can run in
                os.write(2, _ALREADY_STOPPING)
            except OSError:
                pass

    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
    paused = {sig: signal.signal(sig, _pause_refuser(stop)) for sig in PAUSE_SIGNALS}
    try:
        yield stop
    finally:
        if not stop.signals:
            for sig, handler in {**previous, **paused}.items():
                signal.signal(sig, handler)
