"""stop_on_signals under a signal that lands inside another signal's handler.

A handler runs between two bytecodes of whatever the main thread was doing, and a second
signal's handler can run inside the first one's. The process here traces its own handler and
sends itself one more SIGINT at every line of it (and of anything it calls), so a second
Ctrl-C lands at each point of the first: the stop must still be requested and the process go
on to its end. The handler once set a threading.Event, and a signal inside Event.set()
waited for the lock its own thread held: the safe stop never ran.
"""

import subprocess
import sys
import textwrap

from paths import ROOT

CHILD = textwrap.dedent("""
    import os, signal, sys, time
    from exo_ros.safety.process_exit import stop_on_signals

    inside = injected = 0
    with stop_on_signals() as stop:
        handler = signal.getsignal(signal.SIGINT)

        def line(frame, event, arg):
            global inside, injected
            if event == "line" and inside == 1:  # a second Ctrl-C here, in the first's handler
                injected += 1
                os.kill(os.getpid(), signal.SIGINT)
            elif event == "return" and frame.f_code is handler.__code__:
                inside -= 1
            return line

        def call(frame, event, arg):
            global inside
            if frame.f_code is handler.__code__:
                inside += 1
            return line if inside else None

        sys.settrace(call)
        for _ in range(3):  # the first Ctrl-C, then two more while stopping
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.02)
        sys.settrace(None)
        print(f"requested {stop.is_set()} signals {stop.signals} injected {injected}",
              flush=True)
        time.sleep(0.05)  # the safe stop; one more signal during it
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
    print("the safe stop ran to its end", flush=True)
""")


def test_a_signal_inside_the_handler_neither_hangs_nor_loses_the_stop():
    proc = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                          timeout=15, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    first, last = proc.stdout.splitlines()
    words = first.split()
    assert words[:2] == ["requested", "True"], first
    assert int(words[5]) > 0, first  # the trace did inject signals inside the handler
    assert int(words[3]) >= 3, first
    assert last == "the safe stop ran to its end"
    # The operator learns that more Ctrl-C are ignored, not once per signal; no traceback.
    assert 1 <= proc.stderr.count("already stopping safely") < int(words[3]), proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
