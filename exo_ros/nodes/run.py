"""One start-up and shutdown path for every exo_ros process: `run_node`, its executor, and the
`realtime.*` parameters it applies.

An invalid file stops the node with a one-line message naming the field (exit status 2), never a
traceback; every way out runs the node's safe stop (`exo_ros.safety.process_exit`).
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from exo_ros.nodes.clock import steady_timer
from exo_ros.nodes.params import DeclaredParameters, ParamSpec
from exo_ros.realtime import (
    GC_PERIOD,
    GC_POLICIES,
    MAX_PRIORITY,
    RealtimeReport,
    RealtimeSettings,
    YoungCollector,
    apply_realtime,
)
from exo_ros.safety.process_exit import (
    announce,
    describe_exception,
    exit_line,
    print_traceback,
    stop_on_signals,
)
from exo_ros.schema import ConfigError, read_yaml


def realtime_params() -> list[ParamSpec]:
    """`realtime.*`, the same in every node (`run_node` declares and applies them): all off by
    default; launch/hardware.launch.py turns them on. Fixed while the node runs (applied once,
    after start-up: `exo_ros.realtime`).
    """
    return [
        ParamSpec("realtime.priority", 0, "SCHED_FIFO priority of the process's threads "
                  f"(1..{MAX_PRIORITY}); 0 = off (SCHED_OTHER)", (0, MAX_PRIORITY),
                  read_only=True),
        ParamSpec("realtime.cpu", -1, "the one CPU the process's threads run on (affinity); "
                  "-1 = off", (-1, 1023), read_only=True),
        ParamSpec("realtime.lock_memory", False, "mlockall(MCL_CURRENT + MCL_FUTURE): no page "
                  "fault in the loop; false = off", read_only=True),
        ParamSpec("realtime.gc", "default", "default: automatic GC; freeze: the start-up "
                  "heap is frozen and never scanned, automatic collection off, a young "
                  "collection once a second between ticks", choices=GC_POLICIES,
                  read_only=True),
    ]


def apply_node_realtime(node: Node) -> RealtimeReport:
    """Declare `realtime.*` on `node`, apply them to the process, log what was applied and,
    one warning line each, what the system refused; with `gc: freeze` a steady timer does the
    explicit collections (`realtime.YoungCollector`). Returns the `RealtimeReport`.
    """
    params = DeclaredParameters(node, realtime_params())
    settings = RealtimeSettings(priority=params["realtime.priority"],
                                cpu=params["realtime.cpu"],
                                lock_memory=params["realtime.lock_memory"],
                                gc=params["realtime.gc"])
    if not settings.any:
        return RealtimeReport()
    report = apply_realtime(settings)
    log = node.get_logger()
    log.info(report.summary())
    for warning in report.warnings:
        log.warning(warning)
    for note in report.notes:
        log.info(note)
    if report.gc_frozen:
        collector = YoungCollector()
        node.realtime_gc = collector  # type: ignore[attr-defined]
        steady_timer(node, GC_PERIOD, collector.collect)
    return report


def check_params_files(args: Sequence[str]) -> None:
    """Every `--params-file PATH` after `--ros-args` parses as YAML, else ConfigError naming
    the file and the line (rclpy.init would raise RCLError "Couldn't parse params file").
    """
    in_ros_args = False
    for i, arg in enumerate(args):
        if arg == "--ros-args":
            in_ros_args = True
        elif arg == "--":
            in_ros_args = False
        elif in_ros_args and arg == "--params-file" and i + 1 < len(args):
            read_yaml(args[i + 1])


def init_rclpy(args: list[str] | None = None) -> None:
    """`rclpy.init` without rclpy's signal handlers: shutdown is ours (`stop_on_signals`).

    rclpy's handler shuts the context down and lets Python raise KeyboardInterrupt wherever
    the main thread happens to be, usually inside a timer callback, which the executor then
    logs as "[FATAL] Exception in 'timers' callback" in the middle of a clean Ctrl-C.
    A params file that is not YAML raises ConfigError (one line) before rclpy sees it.
    """
    args = args if args is not None else sys.argv
    check_params_files(args)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)


def run_node(make: Callable[[], Node], *, events_executor: bool = True,
             args: list[str] | None = None,
             on_exit: Callable[[Node], None] | None = None) -> int:
    """Initialise rclpy, build the node, spin it, and always run `on_exit` (safe stop).

    A ConfigError (or rclpy's own refusal of a parameter type or range) while building the
    node, or a `--params-file` that is not YAML, is printed as one line: exit status 2.
    Once built, the node's `realtime.*` parameters are applied (`apply_node_realtime`).

    Executor: the EventsExecutor, driven by `spin_once` in a loop. On this class of machine it
    holds a 1 kHz timer as well as the SingleThreadedExecutor at a third of the CPU
    (bench/README.md); its `spin()` in the Jazzy wheels neither fires timers nor returns on
    SIGINT, so it is never used. The loop ends between two callbacks, never inside one, on a
    stop signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT: `stop_on_signals`), on an unhandled
    exception in another thread, or when the node shuts its context down; an exception in a
    callback ends it at once. `on_exit` runs on every one of these ways out, and the process
    ends with one line saying which it was and its exit status (`exo_ros.safety.process_exit`:
    0 after SIGINT/SIGTERM, 128 + the signal after SIGHUP/SIGQUIT, 1 after an exception in a
    callback, a thread or `on_exit` itself). Ctrl-Z is refused (`PAUSE_SIGNALS`).
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    try:
        init_rclpy(args)
    except ConfigError as exc:
        print(f"[FATAL] {exc}", file=sys.stderr, flush=True)  # noqa: T201 - no log yet
        return 2
    node: Node | None = None
    stopped = "safe stop done" if on_exit is not None else "stopped"
    with stop_on_signals() as stop:
        try:
            try:
                node = make()
                apply_node_realtime(node)
            except (ConfigError, InvalidParameterTypeException,
                    InvalidParameterValueException) as exc:
                print(f"[FATAL] {exc}", file=sys.stderr, flush=True)  # noqa: T201 - no log yet
                return 2
            try:
                spin(node, events_executor=events_executor, until=stop.is_set)
            except Exception as exc:
                print_traceback(exc)
                stop.fail(f"unhandled exception in a callback: {describe_exception(exc)}")
        finally:
            if node is not None:
                who = f"exo_ros {node.get_name()}"
                if on_exit is not None:
                    try:
                        on_exit(node)
                    except Exception as exc:
                        print_traceback(exc)
                        if stop.failure:
                            stopped = f"then the safe stop raised {describe_exception(exc)}"
                        else:
                            stop.fail(f"exception in the safe stop: {describe_exception(exc)}")
                            stopped = ""
                with contextlib.suppress(Exception):
                    node.destroy_node()
                rclpy.try_shutdown()
                announce(exit_line(who, stop, stopped))
            else:
                rclpy.try_shutdown()
    return stop.exit_status()


def make_executor(events_executor: bool = True, context: Any = None) -> Any:
    """The executor every exo_ros process uses (see `run_node`)."""
    if events_executor:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def spin(*nodes: Node, events_executor: bool = True,
         until: Callable[[], bool] | None = None) -> None:
    """Spin `nodes` until their context shuts down or until `until()` is true (the stop flag
    of `stop_on_signals`); an exception in a callback propagates.
    """
    context = nodes[0].context
    executor = make_executor(events_executor, context)
    for node in nodes:
        executor.add_node(node)
    with contextlib.suppress(KeyboardInterrupt, ExternalShutdownException):
        while context.ok() and not (until is not None and until()):
            executor.spin_once(timeout_sec=0.1)
    for node in nodes:
        executor.remove_node(node)


def spin_thread(node: Any, halt: Any, events: bool = True) -> threading.Thread:
    """Spin `node` on a thread of its own until `halt` (anything with ``is_set()``) is set or
    its context shuts down. An exception in one of its callbacks ends the thread through
    threading.excepthook (which `stop_on_signals` turns into the process's stop); one from a
    context shut down under it ends the thread quietly.
    """
    executor = make_executor(events, node.context)
    executor.add_node(node)

    def run() -> None:
        while not halt.is_set() and node.context.ok():
            try:
                executor.spin_once(timeout_sec=0.05)
            except Exception:
                if not node.context.ok():
                    break  # context shut down under us: stop quietly
                raise

    thread = threading.Thread(target=run, name=f"spin-{node.get_name()}", daemon=True)
    thread.start()
    return thread
