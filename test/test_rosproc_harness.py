"""The process harness itself (test/rosproc.py, test_suite_session.stall_tolerant).

Node exits: fake nodes (plain Python, no ROS) stand in for the nodes: one exits 0 on SIGINT,
one exits 1 and prints a last word on stderr, one dies of SIGABRT, one ignores SIGINT. A fake
suite run with pytester stops them in fixture teardowns that ignore the exit code, as the suites do.

Reruns: a fake session (arrivals every 4 ms, with silences put where a case needs them) under
`stall_tolerant`: only a host stall as long as the watchdogs excuses a failure, and every
rerun is reported.

Lost service responses: fake clients that never deliver the first response(s), as Fast DDS
does when a server answers before it has matched the client's reply reader.
"""

from __future__ import annotations

import math
import signal
import textwrap
import time
from types import SimpleNamespace

import pytest
import rosproc
import test_suite_session

pytest_plugins = ["pytester"]

FAKE_NODE = textwrap.dedent("""
    import os, signal, sys, time
    mode = sys.argv[1]
    def on_sigint(signum, frame):
        if mode == "clean":
            sys.exit(0)
        if mode == "crash":
            print("Traceback: boom in the shutdown path", file=sys.stderr, flush=True)
            sys.exit(1)
        if mode == "abort":
            signal.signal(signal.SIGABRT, signal.SIG_DFL)
            os.abort()
    signal.signal(signal.SIGINT, on_sigint if mode != "ignore" else signal.SIG_IGN)
    print("ready", flush=True)
    while True:
        time.sleep(0.05)
""")

FAKE_SUITE = """
import sys
import pytest
from rosproc import NodeProcess, wait_for

def start(tmp_path, mode):
    node = NodeProcess("fake", [], 0, tmp_path, name="fake_" + mode,
                       command=[sys.executable, "-c", FAKE_NODE, mode])
    wait_for(lambda: "ready" in node.log(), 20, lambda: "the fake node\\n" + node.log())
    return node

@pytest.fixture(params=["clean", "crash", "abort", "ignore"])
def node(request, tmp_path):
    n = start(tmp_path, request.param)
    yield n
    n.stop(timeout=1.0)  # the exit code ignored, as in the suites' fixtures

def test_with_a_node(node):
    assert node.running()

def test_expected_code(tmp_path):
    n = start(tmp_path, "crash")
    assert n.stop(ok=(1,)) == 1

def test_died_before_teardown(tmp_path):
    n = start(tmp_path, "crash")
    n.interrupt()
    n.proc.wait(10)  # exited 1 by itself after the SIGINT: stop() later finds it dead
    n2 = start(tmp_path, "clean")
    n2.proc.kill()
    n2.proc.wait(10)
    n.stop()
    n2.stop()

def test_sigkill_is_not_a_bad_exit(tmp_path):
    import signal
    n = start(tmp_path, "clean")
    assert n.stop(signal.SIGKILL) == -signal.SIGKILL
"""


@pytest.fixture
def fake_run(pytester: pytest.Pytester) -> pytest.RunResult:
    """One in-process run of the fake suite; its bad exits removed from this process' list."""
    pytester.makepyfile(test_fake=f"FAKE_NODE = {FAKE_NODE!r}\n" + FAKE_SUITE)
    before = len(rosproc.BAD_EXITS)
    try:
        return pytester.runpytest_inprocess("-p", "rosproc", "-rA", "-p", "no:cacheprovider")
    finally:
        # The inner run shares this module: what it recorded must not fail this test.
        del rosproc.BAD_EXITS[before:]


def test_bad_exits_at_teardown_fail_the_test(fake_run: pytest.RunResult) -> None:
    fake_run.assert_outcomes(passed=7, errors=4)
    out = fake_run.stdout.str()
    errors = {line.split()[1] for line in fake_run.outlines if line.startswith("ERROR ")}
    assert errors == {"test_fake.py::test_with_a_node[crash]",
                      "test_fake.py::test_with_a_node[abort]",
                      "test_fake.py::test_with_a_node[ignore]",
                      "test_fake.py::test_died_before_teardown"}
    assert "node fake_crash: exit 1 after SIGINT" in out
    assert "Traceback: boom in the shutdown path" in out  # the node's stderr tail
    assert "node fake_abort: killed by SIGABRT after SIGINT" in out
    assert "node fake_ignore: did not exit within 1 s of SIGINT: killed" in out
    assert "node fake_crash: exit 1 after SIGINT" in out
    assert "node fake_clean: had died already: killed by SIGKILL" in out
    assert "node fake_clean:" not in out.split("test_died_before_teardown")[0]


def test_exit_text() -> None:
    assert rosproc._exit_text(0) == "exit 0"
    assert rosproc._exit_text(-signal.SIGSEGV) == "killed by SIGSEGV"


# ----- reruns ---------------------------------------------------------------------------------


def test_longest_gap() -> None:
    assert rosproc.longest_gap([0.1, 0.2, 0.9, 1.0], 0.0, 1.2) == pytest.approx((0.7, 0.2))
    assert rosproc.longest_gap([], 1.0, 1.5) == (0.5, 1.0)  # silent throughout
    assert rosproc.longest_gap([-5.0, 0.4, 9.0], 0.0, 1.0) == pytest.approx((0.6, 0.4))


class FakeRec:
    """Arrivals every 4 ms on every topic, except in the silences (topic or None: all)."""

    def __init__(self) -> None:
        self.silences: list[tuple[str | None, float, float]] = []

    def since(self, topic: str, t: float, until: float = math.inf) -> list[SimpleNamespace]:
        until = min(until, time.monotonic())
        out, x = [], t
        while x <= until:
            if not any(who in (None, topic) and a <= x < b for who, a, b in self.silences):
                out.append(SimpleNamespace(t=x))
            x += 0.004
        return out


def _status(**kv: str) -> SimpleNamespace:
    return SimpleNamespace(values=[SimpleNamespace(key=k, value=v) for k, v in kv.items()])


class FakeSession:
    def __init__(self, warnings: str = "none", fault: str = "none") -> None:
        self.rec = FakeRec()
        self.restores = 0
        self._warnings, self._fault = warnings, fault

    def statuses(self, name: str, since: float, until: float) -> list[SimpleNamespace]:
        if name == "can_driver: bus":
            return [_status(fault=self._fault)]
        return [_status(warnings=self._warnings, faults="none")]

    def restore(self) -> None:
        self.restores += 1


def _flaky(silence: float, topic: str | None = None):
    """A stall_tolerant test that fails once, after a silence of `silence` s, then passes."""
    runs = []

    @test_suite_session.stall_tolerant
    def test_fake(healthy):
        runs.append(time.monotonic())
        if len(runs) == 1:
            start = time.monotonic()
            healthy.rec.silences.append((topic, start + 0.01, start + 0.01 + silence))
            time.sleep(silence + 0.05)
            raise AssertionError("knee RMS 7° > 5°")

    return test_fake, runs


@pytest.fixture
def reruns():
    """rosproc.RERUNS as the case left it, then emptied of it again."""
    before = len(rosproc.RERUNS)
    yield lambda: rosproc.RERUNS[before:]
    del rosproc.RERUNS[before:]


def test_stall_shorter_than_the_watchdogs_fails_at_once(reruns) -> None:
    s = FakeSession()
    test, runs = _flaky(0.3)  # well over the old 0.1 s threshold, under the 0.5 s watchdogs
    with pytest.raises(AssertionError, match="knee RMS"):
        test(healthy=s)
    assert len(runs) == 1 and s.restores == 0 and not reruns()


def test_one_stream_silent_is_not_a_host_stall(reruns) -> None:
    s = FakeSession()
    test, runs = _flaky(0.6, topic="/slave/joint_commands")  # the controller died, say
    with pytest.raises(AssertionError, match="knee RMS"):
        test(healthy=s)
    assert len(runs) == 1 and not reruns()


def test_watchdog_long_stall_reruns_once_and_is_reported(reruns) -> None:
    assert test_suite_session.STALL == 0.5
    s = FakeSession()
    test, runs = _flaky(0.6)
    with pytest.warns(rosproc.RerunWarning, match=r"host stalled 6[01][0-9] ms \(host;"):
        test(healthy=s)
    assert len(runs) == 2 and s.restores == 1
    (entry,) = reruns()
    assert "test_watchdog_long_stall_reruns_once_and_is_reported" in entry[0]
    assert "knee RMS 7° > 5°" in entry[1]


def test_a_tripped_watchdogs_silent_input_is_a_stall(reruns) -> None:
    """Only the driver's states silent (its process stalled), and the controller's state
    watchdog tripped: a rerun; the same silence with no watchdog tripped: none."""
    s = FakeSession(warnings="STATE_TIMEOUT|REARM")
    test, runs = _flaky(0.6, topic="/slave/joint_states")
    with pytest.warns(rosproc.RerunWarning, match=r"STATE_TIMEOUT \(/slave/joint_states\)"):
        test(healthy=s)
    assert len(runs) == 2 and len(reruns()) == 1
    s = FakeSession(warnings="MASTER_TIMEOUT")  # the tests stop the master on purpose
    test, runs = _flaky(0.6, topic="/slave/joint_states")
    with pytest.raises(AssertionError, match="knee RMS"):
        test(healthy=s)
    assert len(runs) == 1 and len(reruns()) == 1


def test_reruns_are_listed_in_the_terminal_summary(pytester: pytest.Pytester, reruns) -> None:
    pytester.makepyfile(test_fake="""
        import rosproc

        def test_x():
            rosproc.report_rerun("host stalled 612 ms")
        """)
    result = pytester.runpytest_inprocess("-p", "rosproc", "-p", "no:cacheprovider",
                                          "-p", "no:xdist")  # the suite's own workers: not here
    result.assert_outcomes(passed=1, warnings=1)
    result.stdout.fnmatch_lines(["*RerunWarning: test_fake.py::test_x runs again*",
                                 "*exo_ros: 1 reruns after host stalls*",
                                 "RERUN test_fake.py::test_x: host stalled 612 ms"])


# ----- lost service responses -------------------------------------------------------------------


class LosingClient:
    """A service client whose first `lose` responses never come, as when the server dropped
    them before it had matched the client's reply reader; `answer(request)` gives the rest."""

    def __init__(self, lose: int, answer) -> None:
        self.lose = lose
        self.answer = answer
        self.sent: list = []
        self.futures: list = []
        self.removed: list = []

    def service_is_ready(self) -> bool:
        return True

    def call_async(self, request):
        from rclpy.task import Future

        future = Future()
        self.sent.append(request)
        self.futures.append(future)
        if len(self.sent) > self.lose:
            future.set_result(self.answer(request))
        return future

    def remove_pending_request(self, future) -> None:
        self.removed.append(future)


def probe_with(clients: dict) -> rosproc.Probe:
    """A Probe without a ROS node whose clients are `clients` ({(service, type): client})."""
    probe = rosproc.Probe.__new__(rosproc.Probe)
    probe._clients = dict(clients)
    probe.resend_after = 0.05
    probe.timeout = 2.0
    return probe


def test_a_lost_response_is_asked_for_again_and_the_answer_kept() -> None:
    from rcl_interfaces.srv import SetParameters

    client = LosingClient(1, lambda _: SetParameters.Response())
    probe = probe_with({("/node/set_parameters", SetParameters): client})
    assert probe.set_parameters("node", rate_hz=100.0) == []
    assert len(client.sent) == 2
    assert client.removed == [client.futures[0]]  # the lost copy is forgotten


def test_a_request_that_must_not_repeat_is_sent_once_and_fails_when_lost() -> None:
    from std_srvs.srv import Trigger

    client = LosingClient(1, lambda _: Trigger.Response(success=True))
    probe = probe_with({("/node/reset", Trigger): client})
    probe.timeout = 0.3
    with pytest.raises(pytest.fail.Exception, match="response from /node/reset"):
        probe.call("/node/reset", Trigger, resend=False)
    assert len(client.sent) == 1


def _lifecycle_probe(lose: int, states: list[str], success: bool = True):
    from lifecycle_msgs.msg import State
    from lifecycle_msgs.srv import ChangeState, GetState

    change = LosingClient(lose, lambda _: ChangeState.Response(success=success))
    replies = iter(states)
    get = LosingClient(0, lambda _: GetState.Response(current_state=State(label=next(replies))))
    probe = probe_with({("/node/change_state", ChangeState): change,
                        ("/node/get_state", GetState): get})
    return probe, change


def test_a_transition_whose_response_was_lost_is_judged_by_the_state_it_reached() -> None:
    probe, change = _lifecycle_probe(lose=1, states=["inactive", "active"])
    assert probe.lifecycle("node", "activate")
    assert len(change.sent) == 1  # a second activate would have been refused


def test_a_transition_lost_before_it_ran_is_sent_again() -> None:
    probe, change = _lifecycle_probe(lose=1, states=["inactive", "inactive"])
    assert probe.lifecycle("node", "activate")
    assert len(change.sent) == 2


def test_a_refused_transition_is_false() -> None:
    probe, change = _lifecycle_probe(lose=0, states=["inactive"], success=False)
    assert not probe.lifecycle("node", "activate")
    assert len(change.sent) == 1


def test_fresh_domains_stay_where_dds_ports_are_not_ephemeral(monkeypatch) -> None:
    monkeypatch.delenv("EXO_TEST_DOMAINS", raising=False)  # the whole range, not a run's slice
    domains = [rosproc.fresh_domain() for _ in range(250)]
    assert set(domains) <= set(range(1, 102)) - {0, 42}
    assert len(set(domains[:50])) == 50  # no repeat among one run's first tests


@pytest.mark.parametrize(("given", "worker", "workers", "share"), [
    ("", 0, 2, "1-50"), ("", 1, 2, "51-100"), ("1-40", 0, 2, "1-20"), ("1-40", 1, 2, "21-40"),
    ("41-48", 3, 4, "47-48"),
])
def test_each_xdist_worker_gets_its_own_domains(given, worker, workers, share) -> None:
    assert rosproc.worker_slice(given, worker, workers) == share


def test_a_slice_too_small_for_the_workers_is_refused() -> None:
    with pytest.raises(ValueError, match="too few domains for 3 workers"):
        rosproc.worker_slice("7-11", 0, 3)


def test_a_wait_that_times_out_reports_the_log_as_it_is_at_the_timeout():
    """A node's log in the failure message is read when the wait gives up, not when it began
    (a CI failure showed an empty driver log: the message had been built before the node ran).
    """
    lines: list[str] = []

    def log() -> str:
        lines.append("printed while the test waited")
        return "\n".join(lines)

    with pytest.raises(pytest.fail.Exception, match="printed while the test waited"):
        rosproc.wait_for(lambda: False, 0.05, lambda: "the node\n" + log(), poll=0.01)
    assert len(lines) == 1  # built once, on the failure
