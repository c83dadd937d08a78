"""Process-level test harness: nodes as real processes, watched over real DDS.

launch_testing is not on PyPI, so this plays its part with pytest: start nodes with
`python -m exo_ros.nodes.<name>`, watch topics with an rclpy probe node in the test process,
wait on conditions with timeouts, stop with SIGINT and check exit codes and logs.

Multi-process tests need an isolated network namespace (DDS discovery and udp_multicast send
multicast): they are marked `netns` and skip unless `scripts/in-netns.sh` set EXO_IN_NETNS=1.

It is also a pytest plugin (test/conftest.py loads it): a node that `NodeProcess.stop` stopped
with SIGINT/SIGTERM and that exited non-zero, died of a signal or had to be killed, or that it
found dead already with a non-zero code, is recorded in `BAD_EXITS`; the test during which
that happened (fixture teardown included) fails at its teardown with the node's exit and the
tail of its log, whether or not the fixture looked at the exit code. Tests run again after a
host stall (`report_rerun`) are listed at the end of the run.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import math
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from paths import PATIENTS, ROOT  # noqa: F401 - re-exported for the process tests

needs_netns = pytest.mark.skipif(
    os.environ.get("EXO_IN_NETNS") != "1",
    reason="needs an isolated network namespace: run through scripts/in-netns.sh (./dev.sh test)",
)

_domains = itertools.count()
_groups = iter(range(10, 250))
#: Domains a test must not get: 0 (ROS's default, what anything else on the host uses) and the
#: one the VM guests' sessions use.
_RESERVED_DOMAINS = frozenset({0, 42})


def fresh_domain() -> int:
    """A ROS_DOMAIN_ID not used by another test in this process (and offset per process).

    In 1..101, the range the ROS documentation gives for Linux: from 102 on a domain's DDS
    ports fall in the kernel's ephemeral port range (32768-60999), where any socket's
    ephemeral port can take one of them first.
    Runs of the suite side by side on one host (Fast DDS shared memory crosses network
    namespaces) each take a slice with EXO_TEST_DOMAINS=LO-HI, e.g. 1-25 and 26-50.
    """
    lo, hi = _domain_range()
    while True:
        domain = (next(_domains) + 7 * (os.getpid() % 13)) % (hi - lo + 1) + lo
        if domain not in _RESERVED_DOMAINS:
            return domain


def _domain_range() -> tuple[int, int]:
    """The domains this run may use: EXO_TEST_DOMAINS=LO-HI inside 1..101, else all of it."""
    text = os.environ.get("EXO_TEST_DOMAINS", "")
    if not text:
        return 1, 101
    lo, _, hi = text.partition("-")
    bounds = int(lo), int(hi or lo)
    if not 1 <= bounds[0] <= bounds[1] <= 101:
        raise ValueError(f"EXO_TEST_DOMAINS={text!r}: want LO-HI within 1-101")
    return bounds


def worker_slice(text: str, worker: int, workers: int) -> str:
    """Worker `worker`'s share (of `workers`) of the domain slice `text` ("" = 1-101), as
    EXO_TEST_DOMAINS text: pytest-xdist's workers share one network namespace."""
    lo, hi = (1, 101) if not text else (int(text.partition("-")[0]),
                                        int(text.partition("-")[2] or text.partition("-")[0]))
    width = (hi - lo + 1) // workers
    if width < 2:
        raise ValueError(f"EXO_TEST_DOMAINS={text!r}: too few domains for {workers} workers")
    first = lo + worker * width
    return f"{first}-{first + width - 1}"


def pytest_configure(config: pytest.Config) -> None:
    """Under pytest-xdist (./dev.sh test runs the unit layer on two workers) the workers share
    one network namespace: each takes a slice of the domains of its own, and its in-process
    rclpy nodes (default context) the first of them, so two nodes of one name never meet."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker:
        share = worker_slice(os.environ.get("EXO_TEST_DOMAINS", ""),
                             int(worker.removeprefix("gw")),
                             int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))
        os.environ["EXO_TEST_DOMAINS"] = share
        os.environ["ROS_DOMAIN_ID"] = share.partition("-")[0]


def fresh_group() -> str:
    """A multicast group for python-can's udp_multicast, unique within this process."""
    return f"239.74.{(os.getpid() % 200) + 1}.{next(_groups)}"


def wait_for(predicate: Callable[[], Any], timeout: float, what: str | Callable[[], str],
             poll: float = 0.02) -> Any:
    """Poll until `predicate()` is truthy; fail the test with `what` after `timeout` s.

    `what` may be a callable, called only on the failure: a node's log read then, not when the
    wait began (a log read at the start is empty and hides why the node never answered).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            text = what() if callable(what) else what
            pytest.fail(f"timed out after {timeout:g} s waiting for {text}")
        time.sleep(poll)


@dataclass(frozen=True)
class NodeExit:
    """A node that did not exit cleanly when the harness stopped it."""

    name: str
    how: str  # "exit 1 after SIGINT", "killed by SIGSEGV after SIGINT", ...
    log_tail: str

    def __str__(self) -> str:
        return f"node {self.name}: {self.how}; the end of its log:\n{self.log_tail}"


#: Bad exits at `NodeProcess.stop`, in order; the plugin hooks below fail the test they fall in.
BAD_EXITS: list[NodeExit] = []
#: How much of a bad node's log the failure shows, characters.
LOG_TAIL = 2000


def _exit_text(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit {code}"


#: Node processes not stopped yet: killed when the test process exits, so that a fixture
#: failing half-way never leaves a 1 kHz plant loading the machine for the tests after it.
_LIVE: set[subprocess.Popen] = set()


@atexit.register
def _kill_leftovers() -> None:
    for proc in list(_LIVE):
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


class NodeProcess:
    """One node as a subprocess with its output in a log file.

    By default ``python -m <module> --ros-args <ros_args>``; `command` replaces that argv (the
    benches' node runner) and `python_path` adds directories to the child's PYTHONPATH.
    """

    def __init__(self, module: str, ros_args: Iterable[str], domain: int, log_dir: Path,
                 name: str | None = None, env: dict[str, str] | None = None,
                 command: Sequence[str] | None = None, python_path: Sequence[str] = ()) -> None:
        self.name = name or module.rsplit(".", 1)[-1]
        self._interrupted = False  # interrupt() sent SIGINT
        self._checked = False  # stop() looked at the exit already
        self.log_path = log_dir / f"{self.name}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        full_env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1",
                        RCUTILS_COLORIZED_OUTPUT="0", OPENBLAS_NUM_THREADS="1")
        full_env.update(env or {})
        full_env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(ROOT), *python_path, full_env.get("PYTHONPATH", "")) if p)
        argv = list(command) if command is not None else [
            sys.executable, "-m", module, "--ros-args", *ros_args]
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT,
                                     cwd=ROOT, env=full_env)
        _LIVE.add(self.proc)

    @property
    def pid(self) -> int:
        """The child's process id."""
        return self.proc.pid

    def log(self) -> str:
        """Everything the process printed so far (also after `stop`)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def running(self) -> bool:
        """Whether the process is still alive."""
        return self.proc.poll() is None

    def interrupt(self) -> None:
        """SIGINT without waiting: the node's own safe stop (several at once)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            self._interrupted = True

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0, ok: Sequence[int] = (0,)
             ) -> int:
        """Send `sig`, wait, and return the exit code (kills after `timeout`).

        A bad exit is recorded in BAD_EXITS, so that the test fails at its teardown: stopped by
        SIGINT/SIGTERM (here or by `interrupt`), an exit code not in `ok` or a death by a
        signal; a kill after `timeout`; or a node found dead already with a code not in `ok`.
        Pass ``ok`` for a code the test expects (a SIGKILL sent here is never a bad exit).
        """
        graceful = sig in (signal.SIGINT, signal.SIGTERM)
        how = None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
                how = f"did not exit within {timeout:g} s of {signal.Signals(sig).name}: killed"
            if how is None and graceful and self.proc.returncode not in ok:
                how = f"{_exit_text(self.proc.returncode)} after {signal.Signals(sig).name}"
        elif self.proc.returncode not in ok:
            how = (f"{_exit_text(self.proc.returncode)} after SIGINT" if self._interrupted
                   else f"had died already: {_exit_text(self.proc.returncode)}")
        code = self.proc.returncode
        if how is not None and not self._checked:
            BAD_EXITS.append(NodeExit(self.name, how, self.log()[-LOG_TAIL:]))
        self._checked = True
        self._log.close()
        _LIVE.discard(self.proc)
        return code


def thread_policies(pid: int) -> dict[int, tuple[int, int]]:
    """(scheduling policy, priority) of every thread of a process, by thread id."""
    out = {}
    for tid in map(int, os.listdir(f"/proc/{pid}/task")):
        with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
    return out


class BusyLoad:
    """Busy Python processes (SCHED_OTHER, one per core by default) until `stop`: the load of a
    shared or busy host, the same for the real-time test and the bench (bench_control --load)."""

    def __init__(self, count: int | None = None) -> None:
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                      for _ in range(count or os.cpu_count() or 2)]
        for proc in self.procs:
            _LIVE.add(proc)

    def running(self) -> bool:
        """Whether every busy process is still running."""
        return all(p.poll() is None for p in self.procs)

    def stop(self) -> None:
        for proc in self.procs:
            proc.kill()
            proc.wait()
            _LIVE.discard(proc)


class _Copies:
    """The copies of one request sent on a service client: the first response to any of them
    is the answer (`Probe.call`, `Probe.lifecycle`)."""

    def __init__(self, client: Any, request: Any) -> None:
        self.client, self.request = client, request
        self.futures: list[Any] = []
        self.send()

    def send(self) -> None:
        self.futures.append(self.client.call_async(self.request))
        self.waited()

    def waited(self) -> None:
        """Start timing the silence again (without sending)."""
        self.last = time.monotonic()

    def quiet_for(self) -> float:
        """Seconds since the last copy went (or `waited`)."""
        return time.monotonic() - self.last

    def done(self) -> Any:
        """The first future with a response, or None."""
        return next((f for f in self.futures if f.done()), None)

    def forget(self) -> None:
        """Stop waiting for the copies still unanswered."""
        for future in self.futures:
            if not future.done():
                self.client.remove_pending_request(future)


class Probe:
    """An rclpy node in the test process: records topics, publishes, calls services, sets
    parameters and drives lifecycle transitions.

    It has its own context and spins in a thread of its own. Arrivals are stamped with `clock`
    (time.monotonic; the benches use time.time, the clock of their frame timestamps). A
    service that does not answer within the timeout fails the test: `_wait` is where a
    subclass without a pytest verdict returns None instead (test/vm/guest_lib.py).
    """

    #: Default service timeout, s.
    timeout = 10.0
    #: A request still without a response after this long is sent again (when that is safe:
    #: see `call`), s. Fast DDS drops a response for good when the server has not matched the
    #: client's reply reader within 100 ms of the request (the server logs "failed to send
    #: response (timeout): client will not receive response"; ros2/rmw_fastrtps#392, #467):
    #: a node busy starting on a loaded host does that to a new client's first request.
    resend_after = 2.0

    def __init__(self, domain: int, name: str = "test_probe",
                 clock: Callable[[], float] = time.monotonic) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        os.environ["ROS_DOMAIN_ID"] = str(domain)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(f"{name}_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.clock = clock
        self.messages: dict[str, list[tuple[float, Any]]] = {}
        self._subs: dict[str, Any] = {}
        self._clients: dict[tuple[str, Any], Any] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def subscribe(self, topic: str, msg_type: Any, qos: Any = None) -> None:
        """Record every message on `topic` with its arrival time (`clock`)."""
        from exo_ros.nodes.qos import STATE_QOS

        self.messages.setdefault(topic, [])

        def record(msg: Any) -> None:
            with self._lock:
                self.messages[topic].append((self.clock(), msg))

        self._subs[topic] = self.node.create_subscription(msg_type, topic, record,
                                                          qos or STATE_QOS)

    def unsubscribe(self, topic: str) -> None:
        """Stop recording `topic` (what arrived so far stays)."""
        sub = self._subs.pop(topic, None)
        if sub is not None:
            self.node.destroy_subscription(sub)

    def timed(self, topic: str, since: float = -math.inf, until: float = math.inf
              ) -> list[tuple[float, Any]]:
        """(arrival time, message) on `topic` for arrivals in (`since`, `until`]."""
        with self._lock:
            return [(t, m) for t, m in self.messages.get(topic, []) if since < t <= until]

    def received(self, topic: str, since: float = -math.inf, until: float = math.inf
                 ) -> list[Any]:
        """Messages on `topic` that arrived after `since` (and not after `until`)."""
        return [m for _, m in self.timed(topic, since, until)]

    def last(self, topic: str) -> Any:
        """The latest message on `topic`, or None."""
        with self._lock:
            items = self.messages.get(topic, [])
            return items[-1][1] if items else None

    def status(self, name: str, since: float = -math.inf) -> Any:
        """The latest /diagnostics status called `name` that arrived after `since`, or None
        (subscribe "/diagnostics" first)."""
        for arr in reversed(self.received("/diagnostics", since=since)):
            for st in arr.status:
                if st.name == name:
                    return st
        return None

    def publisher(self, topic: str, msg_type: Any, qos: Any = None) -> Any:
        """A publisher on `topic`."""
        from exo_ros.nodes.qos import STATE_QOS

        return self.node.create_publisher(msg_type, topic, qos or STATE_QOS)

    def _wait(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        """`wait_for`: fails the test on a timeout."""
        return wait_for(predicate, timeout, what)

    def _client(self, service: str, srv_type: Any) -> Any:
        """The probe's client of `service`, made once: a later request on it does not race the
        server's discovery of its reply reader again."""
        key = (service, srv_type)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, service)
        return self._clients[key]

    def call(self, service: str, srv_type: Any, request: Any = None,
             timeout: float | None = None, resend: bool = True) -> Any:
        """Call a service and wait for the response (None if `_wait` gave up).

        With `resend` the request goes again after each `resend_after` s without a response
        and the first response to any copy is the answer (a slow first response still comes
        first: a server answers in order). Right for a request whose repetition has the same
        effect (a query, setting parameters) and harmless for this suite's Trigger services,
        whose repetition changes nothing (a second ~/reset answers "nothing to reset", so a
        reset whose response was lost fails on that answer instead of on a timeout).
        `resend=False` sends once.
        """
        timeout = self.timeout if timeout is None else timeout
        client = self._client(service, srv_type)
        if not self._wait(client.service_is_ready, timeout, f"service {service}"):
            return None
        copies = _Copies(client, request if request is not None else srv_type.Request())

        def answered() -> Any:
            done = copies.done()
            if done is None and resend and copies.quiet_for() > self.resend_after:
                copies.send()
            return done

        again = f", sent again every {self.resend_after:g} s" if resend else ""
        answer = self._wait(answered, timeout, f"response from {service}{again}")
        copies.forget()
        return None if not answer else answer.result()

    def set_parameters(self, node_name: str, timeout: float | None = None, **values: Any
                       ) -> list[Any]:
        """`ros2 param set` equivalent (`a__b` or "a.b" names `a.b`); the SetParametersResult
        list (empty if the service did not answer)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request()
        request.parameters = [Parameter(k.replace("__", "."), value=v).to_parameter_msg()
                              for k, v in values.items()]
        res = self.call(f"/{node_name}/set_parameters", SetParameters, request, timeout)
        return [] if res is None else res.results

    def lifecycle(self, node_name: str, transition: str, timeout: float | None = None) -> bool:
        """Trigger a lifecycle transition by label (configure, activate, deactivate, cleanup).

        A transition is not sent twice (the second would be refused): when its response has
        not come after `resend_after` s, the node's state says whether it happened, and the
        request goes again only while the node is still in the state it started from.
        """
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        ids = {"configure": Transition.TRANSITION_CONFIGURE,
               "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE,
               "cleanup": Transition.TRANSITION_CLEANUP}
        goals = {"configure": "inactive", "activate": "active", "deactivate": "inactive",
                 "cleanup": "unconfigured"}
        timeout = self.timeout if timeout is None else timeout
        service = f"/{node_name}/change_state"
        client = self._client(service, ChangeState)
        if not self._wait(client.service_is_ready, timeout, f"service {service}"):
            return False
        start = self.lifecycle_state(node_name, timeout)
        if start is None:
            return False
        request = ChangeState.Request()
        request.transition.id = ids[transition]
        copies = _Copies(client, request)

        def settled() -> Any:
            done = copies.done()
            if done is not None:
                return done.result().success or "refused"
            if start != goals[transition] and copies.quiet_for() > self.resend_after:
                state = self.lifecycle_state(node_name, timeout)
                if state == goals[transition]:
                    return "reached"  # its response was lost
                if state == start:
                    copies.send()
                else:
                    copies.waited()  # transitioning: look again later
            return None

        outcome = self._wait(settled, timeout, f"{transition} of {node_name} (from {start})")
        copies.forget()
        return outcome is True or outcome == "reached"

    def lifecycle_state(self, node_name: str, timeout: float | None = None) -> str | None:
        """The node's current lifecycle state label (None if the service did not answer)."""
        from lifecycle_msgs.srv import GetState

        res = self.call(f"/{node_name}/get_state", GetState, None, timeout)
        return None if res is None else res.current_state.label

    def close(self) -> None:
        """Stop spinning and shut the probe's context down."""
        self._stop.set()
        self._thread.join(5)
        self.node.destroy_node()
        self.context.try_shutdown()


# ----- host stalls and reruns -----------------------------------------------------------------


class RerunWarning(UserWarning):
    """A test was run again because the host stalled during its failure."""


#: Tests run again after a host stall: (node id, why), printed in the terminal summary.
RERUNS: list[tuple[str, str]] = []


def longest_gap(times: Sequence[float], since: float, until: float) -> tuple[float, float]:
    """(length, start) of the longest gap in `times` within [since, until], both ends counted
    as arrivals: the longest silence of a stream that always flows, overlapping that window."""
    points = [since, *sorted(t for t in times if since < t < until), until]
    return max((b - a, a) for a, b in itertools.pairwise(points))


def report_rerun(why: str) -> None:
    """Record and warn that the current test runs again (see RERUNS)."""
    nodeid = os.environ.get("PYTEST_CURRENT_TEST", "?").rsplit(" (", 1)[0]
    RERUNS.append((nodeid, why))
    warnings.warn(RerunWarning(f"{nodeid} runs again: {why}"), stacklevel=2)


# ----- pytest plugin: bad node exits fail the test they happen in ---------------------------

_EXITS_BEFORE = pytest.StashKey[int]()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Note where BAD_EXITS stood when `item` started."""
    item.stash[_EXITS_BEFORE] = len(BAD_EXITS)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> pytest.TestReport:
    """At teardown: fail the test if a node it stopped (fixtures included) exited badly."""
    report: pytest.TestReport = yield
    if report.when != "teardown":
        return report
    bad = BAD_EXITS[item.stash.get(_EXITS_BEFORE, len(BAD_EXITS)):]
    if bad:
        text = "\n".join(f"a node did not stop cleanly: {b}" for b in bad)
        if report.failed and report.longrepr is not None:
            text = f"{report.longrepr}\n{text}"
        report.outcome = "failed"
        report.longrepr = text
    return report


def pytest_terminal_summary(terminalreporter) -> None:
    """List every test that was run again after a host stall."""
    if RERUNS:
        terminalreporter.write_sep("=", f"exo_ros: {len(RERUNS)} reruns after host stalls",
                                   yellow=True)
        for nodeid, why in RERUNS:
            terminalreporter.write_line(f"RERUN {nodeid}: {why}", yellow=True)
