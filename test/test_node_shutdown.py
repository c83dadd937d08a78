"""run_node's shutdown path: SIGINT/SIGTERM end the spin between callbacks, never inside one.

rclpy's own handler let Python raise KeyboardInterrupt wherever the main thread was, usually
in a timer callback, which the executor logged as "[FATAL] Exception in 'timers' callback"
during a clean Ctrl-C. The node here sends the signal to its own process from inside a timer
callback, so the callback is always the place the signal lands.
"""

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from rosproc import fresh_domain, needs_netns

from exo_ros.safety.process_exit import STOP_SIGNALS

pytestmark = [pytest.mark.ros, pytest.mark.netns, needs_netns]

NODE = textwrap.dedent("""
    import os, signal, sys, time
    from rclpy.node import Node
    from exo_ros.nodes.run import run_node

    class Sender(Node):
        def __init__(self):
            super().__init__("signal_sender")
            self.ticks = 0
            self.create_timer(0.001, self.tick)

        def tick(self):
            self.ticks += 1
            if self.ticks == 200:
                os.kill(os.getpid(), getattr(signal, sys.argv[1]))
                time.sleep(0.01)  # the handler runs here, inside the callback
                print("callback finished after the signal", flush=True)

    def on_exit(node):
        print(f"on_exit after {node.ticks} ticks", flush=True)

    sys.exit(run_node(Sender, args=[sys.argv[0]], on_exit=on_exit))
""")


#: Each stop signal's exit status after the safe stop (SIGINT/SIGTERM as before: 0; the ones
#: nobody asked for: 128 + the signal, as a shell reports a process that signal ended).
STATUS = {"SIGINT": 0, "SIGTERM": 0, "SIGHUP": 129, "SIGQUIT": 131}


@pytest.mark.parametrize("signame", list(STATUS))
def test_signal_inside_a_callback_is_a_clean_stop(signame):
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    proc = subprocess.run([sys.executable, "-c", NODE, signame], env=env, capture_output=True,
                          text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == STATUS[signame], out
    # One line names the signal and the status, after the safe stop.
    last = out.strip().splitlines()[-1]
    assert last == (f"[INFO] exo_ros signal_sender: stopped by {signame} "
                    f"({STOP_SIGNALS[getattr(signal, signame)].why}): safe stop done; exit "
                    f"status {STATUS[signame]}"), out
    assert "callback finished after the signal" in out, out
    assert "on_exit after" in out, out
    ticks = int(out.split("on_exit after ")[1].split()[0])
    assert 200 <= ticks < 400, out  # stopped within a fraction of a second of the signal
    for bad in ("FATAL", "Exception in", "Traceback", "KeyboardInterrupt"):
        assert bad not in out, out


def interrupt_after(source: str, marker: str, signals: int, pause: float = 0.0,
                    sig: int = signal.SIGINT) -> tuple[int, str]:
    """Run the node `source`, send it `signals` signals `sig` `pause` s after it printed
    `marker`; (exit code, output)."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    proc = subprocess.Popen([sys.executable, "-c", source, signal.Signals(sig).name], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()
        while line and marker not in line:
            line = proc.stdout.readline()
        assert line, f"the node never printed {marker!r}"
        time.sleep(pause)
        for _ in range(signals):
            proc.send_signal(sig)
        out = proc.communicate(timeout=30)[0]
    finally:
        proc.kill()
        proc.wait()
    return proc.returncode, out


@pytest.mark.parametrize("signame", ["SIGINT", "SIGHUP"])
def test_more_signals_do_not_cut_the_safe_stop_short(signame):
    """A double Ctrl-C (or hang-up) while on_exit (the driver's safe stop) runs: it still
    completes."""
    slow = NODE.replace('print(f"on_exit after', 'time.sleep(1.0); print(f"on_exit after')
    code, out = interrupt_after(slow, "callback finished", signals=2, pause=0.3,  # in on_exit
                                sig=getattr(signal, signame))
    assert code == STATUS[signame], out
    assert "on_exit after" in out and "already stopping safely" in out, out
    assert "Traceback" not in out and "FATAL" not in out, out


def test_a_signal_after_the_safe_stop_is_not_a_kill():
    """Ctrl-C again once run_node has returned, while the process finishes (a bag closing):
    it exits 0, not "killed by SIGINT" with a KeyboardInterrupt in its last steps."""
    tail = NODE.replace("sys.exit(run_node(Sender, args=[sys.argv[0]], on_exit=on_exit))",
                        "rc = run_node(Sender, args=[sys.argv[0]], on_exit=on_exit)\n"
                        "print('run_node returned', flush=True)\n"
                        "time.sleep(1.0)\n"
                        "print('finished', flush=True)\n"
                        "sys.exit(rc)")
    assert "run_node returned" in tail
    code, out = interrupt_after(tail, "run_node returned", signals=1)
    assert code == 0, out
    assert "finished" in out and "already stopping safely" in out, out
    assert "KeyboardInterrupt" not in out and "Traceback" not in out, out


FAULTY = textwrap.dedent("""
    import os, signal, sys, threading
    from rclpy.node import Node
    from exo_ros.nodes.run import run_node

    where = sys.argv[1]

    class Faulty(Node):
        def __init__(self):
            super().__init__("faulty")
            self.ticks = 0
            self.create_timer(0.002, self.tick)

        def tick(self):
            self.ticks += 1
            if where == "pause" and self.ticks % 250 == 0:
                print(f"tick {self.ticks}", flush=True)
            if self.ticks == 100 and where == "callback":
                raise RuntimeError("a bug in a timer callback")
            if self.ticks == 100 and where == "thread":
                def worker():
                    raise RuntimeError("a bug in a worker thread")
                threading.Thread(target=worker, name="worker").start()
            if self.ticks == 100 and where == "on_exit":
                os.kill(os.getpid(), signal.SIGTERM)

    def on_exit(node):
        print(f"on_exit after {node.ticks} ticks", flush=True)
        if where == "on_exit":
            raise OSError(30, "Read-only file system")

    sys.exit(run_node(Faulty, args=[sys.argv[0]], on_exit=on_exit))
""")


@pytest.mark.parametrize("where,reason", [
    ("callback", "unhandled exception in a callback: RuntimeError: a bug in a timer callback"),
    ("thread", "unhandled exception in thread 'worker': RuntimeError: a bug in a worker thread"),
], ids=["callback", "thread"])
def test_an_exception_anywhere_runs_the_safe_stop_and_exits_1_with_one_line(where, reason):
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    proc = subprocess.run([sys.executable, "-c", FAULTY, where], env=env, capture_output=True,
                          text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "on_exit after" in out, out
    ticks = int(out.split("on_exit after ")[1].split()[0])
    assert ticks < 400, out  # stopped at once, not at the end of anything
    assert "Traceback" in out, out  # the traceback is there for the developer, and then:
    last = out.strip().splitlines()[-1]
    assert last == f"[FATAL] exo_ros faulty: {reason}; safe stop done; exit status 1", out


def test_an_exception_in_the_safe_stop_exits_1_with_one_line():
    """on_exit (the driver's safe stop) raising after a SIGTERM: not a clean stop."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    proc = subprocess.run([sys.executable, "-c", FAULTY, "on_exit"], env=env,
                          capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    last = out.strip().splitlines()[-1]
    assert last == ("[FATAL] exo_ros faulty: exception in the safe stop: OSError: [Errno 30] "
                    "Read-only file system; exit status 1"), out


def test_pause_signals_are_refused_and_the_node_keeps_running():
    """Ctrl-Z (SIGTSTP), SIGTTIN, SIGTTOU would freeze a motor driver and its watchdogs with
    torque on: refused, said once, the node keeps ticking; Ctrl-C then stops it as usual."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    proc = subprocess.Popen([sys.executable, "-c", FAULTY, "pause"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # A stopped (paused) process would block the reads below: killed after 30 s, they end.
    watchdog = threading.Timer(30.0, proc.kill)
    watchdog.start()
    try:
        assert proc.stdout.readline().startswith("tick ")
        for sig in (signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU, signal.SIGTSTP):
            proc.send_signal(sig)
        line = proc.stdout.readline()  # the refusal
        ticks = [proc.stdout.readline() for _ in range(2)]  # it still runs: two more ticks
        with open(f"/proc/{proc.pid}/stat") as stat:
            assert stat.read().split(") ")[1][0] != "T"  # not stopped
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=30)[0]
    finally:
        watchdog.cancel()
        proc.kill()
        proc.wait()
    assert line.startswith("exo_ros: SIGTSTP refused: a process that drives motors cannot be "
                           "paused"), line
    assert "Ctrl-C (SIGINT)" in line
    assert all(t.startswith("tick ") for t in ticks), ticks
    assert "refused" not in out, out  # said once
    assert proc.returncode == 0 and "on_exit after" in out, out
