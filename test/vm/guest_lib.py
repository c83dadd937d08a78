"""Guest-side helpers for the vcan VM sessions (run inside the qemu guest, never by pytest).

Nodes run as real processes (``python -m exo_ros.nodes.<name> --ros-args ...``) with their
logs, ROS logs and anything socket-like in /dev/shm (the 9p root cannot hold sockets). A
session records named checks and ends with one ``EXO_RESULT {json}`` line; the exit status is
non-zero when a check failed. Checks are functional; timeouts are generous (the guest is
emulated, Python ~15x slower than on the host).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
PATIENT = ROOT / "config" / "patients" / "subject2_65kg_170cm.yaml"
SHM = Path("/dev/shm/exo_vm")
RESULT_PREFIX = "EXO_RESULT "
DOMAIN = int(os.environ.get("ROS_DOMAIN_ID", "42"))
CLK_TCK = os.sysconf("SC_CLK_TCK")
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # exo_ros from this checkout, as for the node processes
BUS = ["-p", "bus.interface:=socketcan", "-p", "bus.channel:=vcan0",
       "-p", f"patient_file:={PATIENT}"]


def node_env() -> dict[str, str]:
    """Environment for node and tool processes: this venv, the repo, isolated ROS logs."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(SHM / "roslog"), ROS_HOME=str(SHM / "ros"),
               PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0", OPENBLAS_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    return env


def log(text: str) -> None:
    """Progress line on the console (the host shows it when a test fails)."""
    print(f"[guest {time.monotonic():8.1f}] {text}", flush=True)


class Proc:
    """A subprocess with its output in /dev/shm/exo_vm/<name>.log."""

    def __init__(self, name: str, argv: Sequence[str], split_stderr: bool = False,
                 nice: int = 0) -> None:
        SHM.mkdir(parents=True, exist_ok=True)
        if nice:  # the guest is starved: nodes first (-), helpers last (+)
            argv = ["nice", "-n", str(nice), *argv]
        self.name = name
        self.log_path = SHM / f"{name}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        self.err_path = SHM / f"{name}.err"
        err = self.err_path.open("w") if split_stderr else subprocess.STDOUT
        self.proc = subprocess.Popen(list(argv), stdout=self._log, stderr=err,
                                     stdin=subprocess.DEVNULL, cwd=ROOT, env=node_env())
        if split_stderr:
            err.close()  # the child has its own copy
        self.pid = self.proc.pid

    @classmethod
    def node(cls, module: str, ros_args: Sequence[str], name: str | None = None,
             nice: int = -5) -> Proc:
        """``python -m exo_ros.nodes.<module> --ros-args ...`` (at a raised priority)."""
        return cls(name or module, [sys.executable, "-m", f"exo_ros.nodes.{module}",
                                    "--ros-args", *ros_args], nice=nice)

    def running(self) -> bool:
        """Whether the process is alive."""
        return self.proc.poll() is None

    def output(self) -> str:
        """Everything the process printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def cpu_seconds(self) -> float:
        """utime + stime of the process (/proc/<pid>/stat), s."""
        fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK

    def stop(self, sig: int = signal.SIGINT, timeout: float = 60.0) -> int | None:
        """Send ``sig`` and wait; SIGKILL after ``timeout``. The exit code (None if killed)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
                self._log.close()
                return None
        self._log.close()
        return self.proc.returncode


def cpu_fraction(proc: Proc, seconds: float) -> float:
    """CPU time of ``proc`` over ``seconds`` of wall time, as a fraction of one core."""
    c0, t0 = proc.cpu_seconds(), time.monotonic()
    time.sleep(seconds)
    return (proc.cpu_seconds() - c0) / (time.monotonic() - t0)


def run(argv: Sequence[str], timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run a tool to completion in the repo with the node environment."""
    return subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env=node_env(), check=False)


def exo_can(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """``python -m exo_ros.cli.exo_can ARGS``."""
    return run([sys.executable, "-m", "exo_ros.cli.exo_can", *args], timeout)


def wait_for(predicate: Callable[[], Any], timeout: float, poll: float = 0.05) -> Any:
    """Poll until ``predicate()`` is truthy; its value, or None after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value or None
        time.sleep(poll)


def decode_log(path: Path) -> list[dict[str, Any]]:
    """``exo_can decode PATH --json``: one dict per frame."""
    res = exo_can("decode", str(path), "--json", timeout=300)
    if res.returncode != 0:
        raise RuntimeError(f"exo_can decode failed ({res.returncode}): {res.stderr[-2000:]}")
    return [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]


class Probe:
    """An rclpy node in this process: records topics, publishes, calls services."""

    def __init__(self) -> None:
        os.environ.update({k: v for k, v in node_env().items() if k.startswith("ROS")})
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=DOMAIN)
        self.node = rclpy.create_node(f"vm_probe_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list[tuple[float, Any]]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def subscribe(self, topic: str, msg_type: Any, qos: Any = None) -> None:
        """Record every message on ``topic`` with its arrival time (monotonic)."""
        from exo_ros.nodes.common import STATE_QOS

        self.messages.setdefault(topic, [])

        def record(msg: Any) -> None:
            with self._lock:
                self.messages[topic].append((time.monotonic(), msg))

        self.node.create_subscription(msg_type, topic, record, qos or STATE_QOS)

    def received(self, topic: str, since: float = -math.inf) -> list[Any]:
        """Messages on ``topic`` that arrived after ``since``."""
        with self._lock:
            return [m for t, m in self.messages.get(topic, []) if t > since]

    def timed(self, topic: str, since: float = -math.inf) -> list[tuple[float, Any]]:
        """(arrival time, message) on ``topic`` after ``since``."""
        with self._lock:
            return [(t, m) for t, m in self.messages.get(topic, []) if t > since]

    def publisher(self, topic: str, msg_type: Any, qos: Any = None) -> Any:
        """A publisher on ``topic``."""
        from exo_ros.nodes.common import STATE_QOS

        return self.node.create_publisher(msg_type, topic, qos or STATE_QOS)

    def call(self, service: str, srv_type: Any, request: Any = None, timeout: float = 60.0
             ) -> Any:
        """Call a service; the response, or None on timeout."""
        client = self.node.create_client(srv_type, service)
        try:
            if not wait_for(client.service_is_ready, timeout):
                return None
            future = client.call_async(request if request is not None else srv_type.Request())
            if not wait_for(future.done, timeout):
                return None
            return future.result()
        finally:
            self.node.destroy_client(client)

    def lifecycle(self, node_name: str, transition: str, timeout: float = 60.0) -> bool:
        """A lifecycle transition by label through ``/<node>/change_state``."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.id = {"activate": Transition.TRANSITION_ACTIVATE,
                                 "deactivate": Transition.TRANSITION_DEACTIVATE}[transition]
        res = self.call(f"/{node_name}/change_state", ChangeState, request, timeout)
        return bool(res is not None and res.success)

    def lifecycle_state(self, node_name: str, timeout: float = 60.0) -> str | None:
        """The node's lifecycle state label (None if the service did not answer)."""
        from lifecycle_msgs.srv import GetState

        res = self.call(f"/{node_name}/get_state", GetState, None, timeout)
        return None if res is None else res.current_state.label

    def close(self) -> None:
        """Stop spinning and shut the probe's context down."""
        self._stop.set()
        self._thread.join(5)
        self.node.destroy_node()
        self.context.try_shutdown()


def diag_values(msg: Any, name: str) -> dict[str, str] | None:
    """Key/values (plus ``level`` and ``message``) of status ``name`` in a DiagnosticArray."""
    for st in msg.status:
        if st.name == name:
            out = {kv.key: kv.value for kv in st.values}
            out.update(level=str(int.from_bytes(st.level, "little") if isinstance(
                st.level, bytes) else int(st.level)), message=st.message)
            return out
    return None


class Session:
    """Named checks with details; prints the result line and exits accordingly."""

    def __init__(self) -> None:
        self.checks: dict[str, dict[str, Any]] = {}
        self.data: dict[str, Any] = {}
        self.t0 = time.monotonic()

    def check(self, name: str, ok: bool, **detail: Any) -> bool:
        """Record one check (and log it)."""
        self.checks[name] = {"ok": bool(ok), **detail}
        log(f"{'PASS' if ok else 'FAIL'} {name} {json.dumps(detail, default=str)[:600]}")
        return bool(ok)

    def phase(self, name: str, body: Callable[[], None]) -> None:
        """Run one phase; an exception fails check ``<name>`` instead of ending the session."""
        log(f"phase {name}")
        try:
            body()
        except Exception:  # reported as a failed check, with the traceback
            self.check(name, False, error=traceback.format_exc()[-3000:])

    def finish(self, procs: Sequence[Proc] = (), copy: Path | None = None) -> int:
        """Print ``EXO_RESULT {...}`` (checks, data, tails of the process logs; also written
        to ``copy``); the exit status."""
        for p in procs:
            if p.running():
                p.stop(signal.SIGKILL, 10)
        failed = [n for n, c in self.checks.items() if not c["ok"]]
        logs = {p.name: p.output()[-4000:] for p in procs} if failed else {}
        result = {"checks": self.checks, "data": self.data, "failed": failed, "logs": logs,
                  "guest_seconds": round(time.monotonic() - self.t0, 1)}
        text = json.dumps(result, default=str)
        if copy is not None:
            copy.write_text(text)
        print(RESULT_PREFIX + text, flush=True)
        return 1 if failed or not self.checks else 0
