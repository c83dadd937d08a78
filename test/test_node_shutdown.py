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
import time

import pytest
from rosproc import fresh_domain, needs_netns

pytestmark = [pytest.mark.ros, pytest.mark.netns, needs_netns]

NODE = textwrap.dedent("""
    import os, signal, sys, time
    from rclpy.node import Node
    from exo_ros.nodes.common import run_node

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


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_signal_inside_a_callback_is_a_clean_stop(signame):
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    proc = subprocess.run([sys.executable, "-c", NODE, signame], env=env, capture_output=True,
                          text=True, timeout=60)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "callback finished after the signal" in out, out
    assert "on_exit after" in out, out
    ticks = int(out.split("on_exit after ")[1].split()[0])
    assert 200 <= ticks < 400, out  # stopped within a fraction of a second of the signal
    for bad in ("FATAL", "Exception in", "Traceback", "KeyboardInterrupt"):
        assert bad not in out, out


def interrupt_after(source: str, marker: str, signals: int, pause: float = 0.0
                    ) -> tuple[int, str]:
    """Run the node `source`, send it `signals` SIGINTs `pause` s after it printed `marker`;
    (exit code, output)."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(fresh_domain())}
    proc = subprocess.Popen([sys.executable, "-c", source, "SIGINT"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()
        while line and marker not in line:
            line = proc.stdout.readline()
        assert line, f"the node never printed {marker!r}"
        time.sleep(pause)
        for _ in range(signals):
            proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=30)[0]
    finally:
        proc.kill()
        proc.wait()
    return proc.returncode, out


def test_more_signals_do_not_cut_the_safe_stop_short():
    """A double Ctrl-C while on_exit (the driver's safe stop) runs: it still completes."""
    slow = NODE.replace('print(f"on_exit after', 'time.sleep(1.0); print(f"on_exit after')
    code, out = interrupt_after(slow, "callback finished", signals=2, pause=0.3)  # in on_exit
    assert code == 0, out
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
