"""The process harness fails a test whose node does not stop cleanly (test/rosproc.py).

Fake nodes (plain Python, no ROS) stand in for the nodes: one exits 0 on SIGINT, one exits 1
and prints a last word on stderr, one dies of SIGABRT, one ignores SIGINT. A fake suite run
with pytester stops them in fixture teardowns that ignore the exit code, as the suites do.
"""

from __future__ import annotations

import signal
import textwrap

import pytest
import rosproc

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
    wait_for(lambda: "ready" in node.log(), 20, "the fake node\\n" + node.log())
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
