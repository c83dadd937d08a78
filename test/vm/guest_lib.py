"""Guest-side helpers for the vcan VM sessions (run inside the qemu guest, never by pytest).

Nodes run as real processes (``python -m exo_ros.nodes.<name> --ros-args ...``) with their
logs, ROS logs and anything socket-like in /dev/shm (the 9p root cannot hold sockets). A
session records named checks and ends with one ``EXO_RESULT {json}`` line; the exit status is
non-zero when a check failed. Checks are functional; timeouts are generous (the guest is
emulated, Python ~15x slower than on the host).
"""

from __future__ import annotations

import itertools
import json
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
if str(ROOT / "test") not in sys.path:
    sys.path.append(str(ROOT / "test"))  # rosproc (Probe); the guest runs test/vm/guest_*.py
import rosproc  # noqa: E402 - needs the sys.path entry above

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


class Heartbeat:
    """A thread that sleeps `period` s at a time and notes every wake-up more than `slack` s
    late: the guest (or this process) frozen. `gaps` holds (start, end) monotonic times; the
    thread runs at the session's priority, below the nodes' (nice -5), so it sees a starved
    guest at least as long as they do."""

    def __init__(self, period: float = 0.05, slack: float = 0.1) -> None:
        self.period, self.slack = period, slack
        self.gaps: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.period):
            now = time.monotonic()
            if now - last > self.period + self.slack:
                self.gaps.append((last, now))
            last = now

    def close(self) -> None:
        """Stop the thread."""
        self._stop.set()
        self._thread.join(2)


def longest_silence(times: Sequence[float], since: float, until: float) -> float:
    """The longest gap between consecutive `times` that overlaps [since, until], in full (a
    stall that began before `since` or ended after `until` counts whole). Only gaps that
    ended count: a stream that never resumes is a dead node, not a stall."""
    points = sorted(times)
    return max((b - a for a, b in itertools.pairwise(points)
                if b > since and a < until), default=0.0)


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


class Probe(rosproc.Probe):
    """test/rosproc.py's probe in the guest: the guest's ROS environment (localhost discovery,
    logs in /dev/shm), 60 s service timeouts, and a timeout gives None (no pytest verdict
    here: the session records checks)."""

    timeout = 60.0

    def __init__(self) -> None:
        os.environ.update({k: v for k, v in node_env().items() if k.startswith("ROS")})
        super().__init__(DOMAIN, "vm_probe")

    def _wait(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        return wait_for(predicate, timeout)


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
