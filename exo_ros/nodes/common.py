"""What every exo_ros node shares: declared parameters, patient/device loading, QoS, main().

Nodes are thin: they declare parameters from a table (with descriptors and ranges, so
`ros2 param describe` documents them and an invalid `ros2 param set` is refused with a reason),
load the patient and device files through the core's validators, and hand every computation to
the core. `run_node` gives them one start-up/shutdown path: an invalid file stops the node with a
one-line message naming the field (exit status 2), never a traceback.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.timer import Timer

from exo_ros.calibration import calibrate
from exo_ros.device import Device, config_path, device_schema, read_device_file, validate_device
from exo_ros.patient import (
    KNOWN_SECTIONS,
    Patient,
    load_patient_file,
    patient_schema,
    validate_patient,
)
from exo_ros.realtime import (
    GC_PERIOD,
    GC_POLICIES,
    MAX_PRIORITY,
    RealtimeReport,
    RealtimeSettings,
    YoungCollector,
    apply_realtime,
)
from exo_ros.safety.process_exit import (  # noqa: F401 - StopFlag re-exported
    StopFlag,
    announce,
    describe_exception,
    exit_line,
    print_traceback,
    stop_on_signals,
)
from exo_ros.schema import ConfigError, Field, read_yaml

#: Joint states and commands: reliable, shallow (a late sample is worse than none at 500 Hz).
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST)
#: The controller's subscription to /master/joint_states: best effort (it matches the reliable
#: publishers). A reference is only worth its newest sample: over a lossy link a reliable reader
#: holds every later sample back until the lost one is resent (head-of-line blocking), and
#: that gap trips the master watchdog. With the master on another host, 20 ± 5 ms and 1 %
#: loss, reliable fell back 20 times a minute, best effort never (bench/README.md, two hosts).
MASTER_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                        history=HistoryPolicy.KEEP_LAST)
#: The e-stop is latched for late joiners: transient-local, reliable, depth 1. Publishers
#: use it (exo_estop); a subscription with it alone would hear no volatile publisher (`ros2
#: topic pub /estop ...`), so listeners use `EstopInput` (this and `ESTOP_VOLATILE_QOS`).
ESTOP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL,
                       history=HistoryPolicy.KEEP_LAST)
#: The e-stop subscription every publisher is compatible with (volatile or transient-local).
ESTOP_VOLATILE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.VOLATILE,
                                history=HistoryPolicy.KEEP_LAST)

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: a schema field (`exo_ros.schema.Field`) as ROS declares it.

    `default` is the declared value; its type is the field's. The ROS descriptor carries the
    field's range (FloatingPointRange / IntegerRange, inclusive: an open bound is enforced by
    `reason`) or its choices; `reason` is the field's check plus `check`, for start-up values
    and `ros2 param set` alike.
    """

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    dynamic: bool = False  # may be changed at run time (validated by `check`)
    check: Callable[[Any], str] | None = field(default=None, compare=False)
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""

    @classmethod
    def of(cls, schema_field: Field, value: Any = None, *, read_only: bool = True,
           dynamic: bool = False, check: Callable[[Any], str] | None = None) -> ParamSpec:
        """`schema_field` declared with `value` (default: the field's default)."""
        value = schema_field.default if value is None else value
        return cls(schema_field.name, schema_field.convert(value), schema_field.description,
                   range=schema_field.range, choices=schema_field.choices,
                   read_only=read_only, dynamic=dynamic, check=check,
                   lo_open=schema_field.lo_open, hi_open=schema_field.hi_open,
                   unit=schema_field.unit)

    @property
    def field(self) -> Field:
        """The schema field this parameter declares."""
        kind = list if isinstance(self.default, list | tuple) else type(self.default)
        lo, hi = self.range if self.range is not None else (None, None)
        return Field(self.name, kind, self.description, self.default, unit=self.unit,
                     lo=lo, hi=hi, lo_open=self.lo_open, hi_open=self.hi_open,
                     choices=self.choices)

    def descriptor(self) -> ParameterDescriptor:
        """The rcl descriptor, with the range where ROS can enforce one."""
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        kind = type(self.default)
        if kind in _TYPES:
            d.type = _TYPES[kind]
        elif isinstance(self.default, list):
            d.type = ParameterType.PARAMETER_STRING_ARRAY if all(
                isinstance(v, str) for v in self.default) else ParameterType.PARAMETER_DOUBLE_ARRAY
        if self.range is not None and all(map(math.isfinite, self.range)):
            lo, hi = self.range
            if kind is int:
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            elif kind is float:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                             to_value=float(hi), step=0.0)]
        if self.choices:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        elif self.range is not None:
            d.additional_constraints = "in " + self.field.allowed()
        return d

    def reason(self, value: Any) -> str:
        """Empty when the value is acceptable, else why not (shown to `ros2 param set`)."""
        problem = self.field.problem(value)
        if problem:
            return f"{self.name}: {problem}"
        if self.check is not None:
            return self.check(self.field.convert(value))
        return ""


class DeclaredParameters:
    """A node's parameter table: declares, validates start-up values and run-time changes.

    `values` is a plain dict snapshot the node's loop reads; `on_change` callbacks run after an
    accepted `ros2 param set`.
    """

    def __init__(self, node: Node, specs: Iterable[ParamSpec]) -> None:
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.values: dict[str, Any] = {}
        self.on_change: list[Callable[[dict[str, Any]], None]] = []
        problems = []
        for spec in self.specs.values():
            value = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
            if isinstance(spec.default, float) and isinstance(value, int):
                value = float(value)
            reason = spec.reason(value)
            if reason:
                problems.append(reason)
            self.values[spec.name] = value
        if problems:
            raise ConfigError(f"node {node.get_name()}: parameter " + "; ".join(problems))
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def _validate(self, params: Sequence[Parameter]) -> SetParametersResult:
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:
                continue
            if not spec.dynamic:
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} is fixed while the node runs")
            reason = spec.reason(p.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply(self, params: Sequence[Parameter]) -> None:
        changed = {}
        for p in params:
            if p.name in self.specs:
                spec = self.specs[p.name]
                value = float(p.value) if isinstance(spec.default, float) else p.value
                self.values[p.name] = value
                changed[p.name] = value
        if changed:
            for callback in self.on_change:
                callback(changed)


def given_parameters(node: Node, names: Iterable[str]) -> dict[str, Any]:
    """The values given to `node` (``--params-file``, ``-p``) for every name in `names` or, for
    a name ending in ".", under it ("motors."), whether declared or not.

    The one read of rclpy's overrides (it has no public one): the names are needed before they
    are declared, so that a misspelt device key in a params file is refused (`validate_device`)
    instead of silently leaving a default in use, and so that a parameter's range may depend on
    another (the controller's damping check on `rate_hz`).
    """
    wanted = tuple(names)
    return {name: param.value for name, param in node._parameter_overrides.items()
            if any(name.startswith(w) if w.endswith(".") else name == w for w in wanted)}


def declare_fields(node: Node, fields: Iterable[Field], values: Mapping[str, Any]) -> None:
    """Declare each schema field with its value in `values` (validated already; fields
    without one are skipped), read-only, with its type, range and description: the declared
    value is the one in use, whatever was given (`ignore_override`).
    """
    for schema_field in fields:
        if values.get(schema_field.name) is None:
            continue
        spec = ParamSpec.of(schema_field, values[schema_field.name])
        node.declare_parameter(spec.name, spec.default, spec.descriptor(), ignore_override=True)


def frame_ranges(device: Device) -> dict[str, tuple[float, float]]:
    """The device frame's mechanical range per joint (rad), for patient validation."""
    return {joint: motor.position_range for joint, motor in device.motors.items()}


def declare_patient(node: Node, motor_torque_limits: Mapping[str, float] | None,
                    position_ranges: Mapping[str, tuple[float, float]] | None = None
                    ) -> Patient:
    """The patient from `patient_file:=PATH` or from the `patient.*` etc. parameters, checked
    against the device (torque limits; the frame's mechanical range, `frame_ranges`).

    Every patient parameter is then declared read-only with its type, range and description
    from the one schema the file validation uses (`exo_ros.patient.patient_schema`), holding
    the validated value, so `ros2 param describe` / `ros2 param get` show the patient in use.
    The patient cannot change while the node runs (restart to change).
    """
    path = node.declare_parameter(
        "patient_file", "", ParameterDescriptor(
            description="patient YAML (alternative to --params-file)", read_only=True)).value
    if path:
        patient = load_patient_file(path, motor_torque_limits, position_ranges)
    else:
        params = given_parameters(node, KNOWN_SECTIONS)
        if not params:
            raise ConfigError("no patient given: pass --params-file PATIENT.yaml or "
                              "-p patient_file:=PATIENT.yaml")
        patient = validate_patient(params, "patient parameters", motor_torque_limits,
                                   position_ranges)
    declare_fields(node, patient_schema(motor_torque_limits), patient.to_parameters())
    return patient


#: The device's parameter names (a trailing "." for a tree), as `given_parameters` takes them.
DEVICE_PARAMETERS = ("bus.", "motors.", "protocol", "joints", "calibration")


def declare_device(node: Node) -> Device:
    """The device from `exoskeleton_file:=PATH`, `bus.*`/`motors.*` parameters, or the default.

    Given parameters override the file's (so `-p bus.interface:=virtual` always works). Every
    device parameter is then declared read-only with its type, range and description from the
    one schema the file validation uses (`exo_ros.device.device_schema`), holding the value in
    use (after the homing record), so `ros2 param describe` shows a range for each.
    """
    path = node.declare_parameter(
        "exoskeleton_file", "", ParameterDescriptor(
            description="device YAML; default: the shipped config/exoskeleton.yaml",
            read_only=True)).value
    # The file as written: its homing record is applied once, over the merged parameters.
    device_file = path
    base = (read_device_file(path) if path else None)
    params = given_parameters(node, DEVICE_PARAMETERS)
    if base is None and not any(k.startswith("motors.") for k in params):
        device_file = str(config_path("exoskeleton.yaml"))
        base = read_device_file(device_file)
    merged = dict(base.to_parameters()) if base is not None else {}
    merged.update(params)
    given = any(not k.startswith("bus.") for k in params)
    source = path or ("device parameters" if given else str(config_path("exoskeleton.yaml")))
    device = _calibrated(node, validate_device(merged, source), device_file)
    values = {f.name: f.default for f in device_schema(device) if not f.required}
    values.update(device.to_parameters())
    declare_fields(node, device_schema(device), values)
    return device


def _calibrated(node: Node, device: Device, device_file: str) -> Device:
    """The device with its homing record (`exo_can zero`) applied by the core's one lookup,
    `exo_ros.calibration.calibrate`: `calibration_file:=PATH`, else the record beside the
    device file. Its zero offsets win over the device parameters, which a launch file passes
    from the same device file (precedence: exo_ros/calibration.py).
    """
    explicit = node.declare_parameter(
        "calibration_file", "", ParameterDescriptor(
            description="homing record written by exo_can zero; default: "
                        "<exoskeleton_file>.calibration.yaml beside it, when present (required "
                        "when the device file says calibration: required)",
            read_only=True)).value
    return calibrate(device, device_file, explicit)


def publisher_names(node: Node, topic: str) -> list[str]:
    """The nodes publishing `topic` (namespace/name), sorted; for the one-source checks of the
    driver's commands and the controller's inputs.
    """
    return sorted("/".join(p for p in (i.node_namespace.strip("/"), i.node_name) if p)
                  for i in node.get_publishers_info_by_topic(topic))


def steady_timer(node: Node, period: float, callback: Callable[[], None]) -> Timer:
    """A timer on the steady clock: loops and watchdogs never depend on ROS time.

    On the node's ROS clock a timer stops when `use_sim_time` is set and no /clock arrives:
    the bus cycle, the command timeout and the reply checks would stop while the motors keep
    their last torque.
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


SIM_TIME_REFUSED = ("use_sim_time: true is refused: this node drives the motors on the steady "
                    "clock and stamps with the system clock; a simulated /clock must never pace "
                    "or stamp it")


def refuse_sim_time(node: Node) -> None:
    """`use_sim_time: true` stops the node at start (ConfigError) and is refused at run time."""
    if node.get_parameter("use_sim_time").value is True:
        raise ConfigError(f"node {node.get_name()}: {SIM_TIME_REFUSED}")

    def check(params: Sequence[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == "use_sim_time" and param.value is True:
                return SetParametersResult(successful=False, reason=SIM_TIME_REFUSED)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(check)


#: Shortest heartbeat timeout accepted (the deadman check runs at 20 Hz).
MIN_HEARTBEAT_TIMEOUT = 0.1


def _heartbeat_check(value: float) -> str:
    if 0.0 < value < MIN_HEARTBEAT_TIMEOUT:
        return (f"estop.heartbeat_timeout: {value:g} s: 0 (off) or at least "
                f"{MIN_HEARTBEAT_TIMEOUT:g} s")
    return ""


def heartbeat_param() -> ParamSpec:
    """`estop.heartbeat_timeout`, the same in every node that listens to /estop."""
    return ParamSpec("estop.heartbeat_timeout", 0.0, "s without a fresh message from the "
                     "heartbeat source (estop.heartbeat_source) on /estop/sources → treated as "
                     "pressed (deadman: run `exo_estop --heartbeat`; the anonymous /estop Bool "
                     "is never a heartbeat); 0 = off", (0.0, 10.0),
                     read_only=True, check=_heartbeat_check)


def estop_params() -> list[ParamSpec]:
    """`estop.heartbeat_timeout` and `estop.heartbeat_source`, the same in every node that
    listens to the e-stop (`EstopInput`).
    """
    return [heartbeat_param(), ParamSpec(
        "estop.heartbeat_source", "", "the /estop/sources source id the deadman must hear "
        "(`exo_estop --heartbeat` sends as 'heartbeat'); '' = any identified source",
        read_only=True)]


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
