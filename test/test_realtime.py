"""Real-time hygiene (exo_ros.realtime): what is asked for is applied to every thread of
the process, and a refusal is one warning line that says what to do.

The machine runs these as root, so SCHED_FIFO, affinity and mlockall really apply; every test
restores SCHED_OTHER, the CPU set, unlocked memory and the automatic GC (fixture `restore`).
The refusal paths are provoked by making the system call fail.
"""

from __future__ import annotations

import errno
import gc
import os
import threading

import pytest

from exo_ros import realtime
from exo_ros.realtime import RealtimeSettings, apply_realtime


def _thread_ids() -> list[int]:
    return [int(t) for t in os.listdir("/proc/self/task")]


def _locked_kb() -> int:
    with open("/proc/self/status") as status:
        lines = status.read().splitlines()
    for line in lines:
        if line.startswith("VmLck:"):
            return int(line.split()[1])
    raise AssertionError("no VmLck in /proc/self/status")


@pytest.fixture
def restore():
    cpus = os.sched_getaffinity(0)
    yield
    realtime.restore_defaults()
    for tid in _thread_ids():
        os.sched_setaffinity(tid, cpus)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


@pytest.fixture
def other_thread():
    """A thread that exists before the settings are applied (like the DDS threads)."""
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, daemon=True)
    thread.start()
    yield thread
    stop.set()
    thread.join(2)


def test_defaults_change_nothing(restore):
    before = (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled())
    report = apply_realtime(RealtimeSettings())
    assert report.applied == [] and report.warnings == []
    assert report.summary() == "realtime: nothing applied"
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled()) == before


def test_priority_puts_every_thread_under_sched_fifo(restore, other_thread):
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    report = apply_realtime(RealtimeSettings(priority=10))
    assert report.warnings == []
    assert report.applied[0].startswith("SCHED_FIFO priority 10")
    tid = other_thread.native_id
    for t in (0, tid):
        assert os.sched_getscheduler(t) == os.SCHED_FIFO
        assert os.sched_getparam(t).sched_priority == 10
    # a thread started afterwards inherits it
    seen = []
    late = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
    late.start()
    late.join()
    assert seen == [os.SCHED_FIFO]


def test_priority_notes_say_what_the_kernel_does_to_it(restore, tmp_path, monkeypatch):
    runtime = tmp_path / "runtime"
    runtime.write_text("950000\n")
    monkeypatch.setattr(realtime, "RT_RUNTIME_PATH", str(runtime))
    monkeypatch.setattr(realtime, "RT_PERIOD_PATH", str(tmp_path / "missing"))
    note = realtime.rt_throttling_note()
    assert "RT throttling is on" in note and "95 %" in note
    # The advice keeps the kernel's guard against a runaway real-time thread (issue 17).
    assert "=-1" not in note and "never -1" in note and "cpu.rt_runtime_us" in note
    runtime.write_text("-1\n")
    note = realtime.rt_throttling_note()
    assert note.startswith("RT throttling is off (kernel.sched_rt_runtime_us = -1): a runaway")
    assert realtime.preempt_rt_note("#1 SMP PREEMPT_RT Thu Dec 17") == ""
    note = realtime.preempt_rt_note("#1 SMP PREEMPT_DYNAMIC")
    assert note.startswith("not a PREEMPT_RT kernel (uname -v: #1 SMP PREEMPT_DYNAMIC)")
    runtime.write_text("950000\n")
    report = apply_realtime(RealtimeSettings(priority=5))
    assert any("RT throttling" in n for n in report.notes)


def test_a_refused_priority_is_one_warning_with_the_remedy(restore, monkeypatch):
    def refuse(*args):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    report = apply_realtime(RealtimeSettings(priority=20))
    assert report.applied == []
    assert report.warnings == [
        "realtime.priority 20 (SCHED_FIFO): refused (EPERM: no privilege): add "
        "`@realtime - rtprio 98` / `memlock unlimited` to /etc/security/limits.conf or run "
        "as root"]
    monkeypatch.undo()
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_cpu_pins_every_thread(restore, other_thread):
    cpu = max(os.sched_getaffinity(0))
    report = apply_realtime(RealtimeSettings(cpu=cpu))
    assert report.warnings == [] and report.applied[0].startswith(f"CPU {cpu}")
    assert os.sched_getaffinity(0) == {cpu}
    assert os.sched_getaffinity(other_thread.native_id) == {cpu}


def test_a_cpu_the_process_may_not_use_is_refused(restore):
    before = os.sched_getaffinity(0)
    report = apply_realtime(RealtimeSettings(cpu=1000))
    assert report.applied == []
    assert report.warnings[0].startswith("realtime.cpu 1000: refused: this process may only "
                                         "use CPUs")
    assert os.sched_getaffinity(0) == before


def test_lock_memory_locks_the_process(restore):
    assert _locked_kb() == 0
    report = apply_realtime(RealtimeSettings(lock_memory=True))
    assert report.warnings == [] and report.applied == [
        "memory locked (mlockall current+future)"]
    assert _locked_kb() > 0
    realtime.munlockall()
    assert _locked_kb() == 0


@pytest.mark.parametrize("err, text", [(errno.EPERM, "EPERM: no privilege"),
                                       (errno.ENOMEM, "ENOMEM: over the locked-memory limit")])
def test_a_refused_lock_is_one_warning_with_the_remedy(restore, monkeypatch, err, text):
    monkeypatch.setattr(realtime, "mlockall", lambda flags: err)
    report = apply_realtime(RealtimeSettings(lock_memory=True))
    assert report.applied == []
    assert len(report.warnings) == 1
    assert report.warnings[0].startswith(f"realtime.lock_memory (mlockall): refused ({text}")
    assert "`memlock unlimited` to /etc/security/limits.conf or run as root" in report.warnings[0]
    assert _locked_kb() == 0


def test_gc_freeze_freezes_the_start_up_heap_and_stops_automatic_collection(restore):
    assert gc.isenabled()
    report = apply_realtime(RealtimeSettings(gc="freeze"))
    assert report.applied[0].startswith("gc frozen") and report.gc_frozen
    assert not gc.isenabled()
    assert gc.get_freeze_count() > 1000  # the interpreter's and pytest's objects


def test_the_explicit_collections_free_cycles_and_are_timed(restore):
    apply_realtime(RealtimeSettings(gc="freeze"))
    collector = realtime.YoungCollector(full_every=3)

    class Cycle:
        pass

    for _ in range(100):
        a, b = Cycle(), Cycle()
        a.other, b.other = b, a
    del a, b
    freed = collector.collect()
    assert freed >= 200  # the cycles, which reference counting alone never frees
    assert collector.calls == 1 and collector.longest_s >= collector.last_s > 0.0
    # a cycle that lives through the young collections is freed by the full one
    keep = [Cycle() for _ in range(2)]
    keep[0].other, keep[1].other = keep[1], keep[0]
    collector.collect()  # 2nd call: young, the cycle is alive and moves on
    del keep
    assert collector.collect() >= 2  # 3rd call: full


def test_an_unknown_gc_policy_is_a_warning(restore):
    report = apply_realtime(RealtimeSettings(gc="off"))
    assert report.warnings == ["realtime.gc 'off': not one of default, freeze; left at default"]
    assert gc.isenabled()
