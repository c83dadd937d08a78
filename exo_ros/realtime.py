"""Real-time hygiene of a node's process: SCHED_FIFO, CPU affinity, locked memory, the GC.

A 1 kHz Python loop on a shared machine loses its period to the scheduler (bench/README.md:
periods of tens to hundreds of ms under load while the code needs tens of µs), to page faults
and to the garbage collector's full collections (the rclpy/numpy start-up heap is large). These
are OS settings, not ROS ones: this module makes the calls (no rclpy) and says, one line each,
what it applied and what the system refused and why. Everything is off by default
(`RealtimeSettings()`); launch/hardware.launch.py turns it on. The nodes get the settings as
`realtime.*` parameters (`exo_ros.nodes.run.realtime_params`, applied by `run_node`).

Scope: the *process*. Priority and affinity are set on every thread that exists when
`apply_realtime` runs (the DDS receive threads deliver the master sample and the commands: a
SCHED_OTHER receive thread under load would hold a sample while the loop runs on stale data);
threads created later inherit them from the thread that creates them.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

#: SCHED_FIFO priorities the parameters accept (99 is left to the kernel's own threads).
MAX_PRIORITY = 98
GC_POLICIES = ("default", "freeze")
#: mlockall flags (<sys/mman.h>, the same on every Linux architecture Python runs on).
MCL_CURRENT, MCL_FUTURE = 1, 2

PRIVILEGE_HINT = ("add `@realtime - rtprio 98` / `memlock unlimited` to "
                  "/etc/security/limits.conf or run as root")
RT_RUNTIME_PATH = "/proc/sys/kernel/sched_rt_runtime_us"
RT_PERIOD_PATH = "/proc/sys/kernel/sched_rt_period_us"


@dataclass(frozen=True)
class RealtimeSettings:
    """What to apply; the defaults change nothing."""

    priority: int = 0  # SCHED_FIFO 1..98; 0 = leave the scheduling policy alone
    cpu: int = -1  # the one CPU to run on; -1 = leave the affinity alone
    lock_memory: bool = False  # mlockall(MCL_CURRENT | MCL_FUTURE)
    gc: str = "default"  # "freeze": freeze the start-up heap, automatic collection off

    @property
    def any(self) -> bool:
        """Whether anything is asked for."""
        return (self.priority > 0 or self.cpu >= 0 or self.lock_memory
                or self.gc != "default")


@dataclass
class RealtimeReport:
    """What `apply_realtime` did: applied settings, refusals (warnings) and facts (notes)."""

    applied: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    gc_frozen: bool = False  # automatic collection is off: someone must call YoungCollector

    def summary(self) -> str:
        """One line for the node's log."""
        return "realtime: " + (", ".join(self.applied) if self.applied else "nothing applied")


def _threads() -> list[int]:
    """Thread ids of this process (the calling thread only when /proc is not there)."""
    try:
        return sorted(int(tid) for tid in os.listdir("/proc/self/task"))
    except OSError:
        return [0]


def _read_int(path: str) -> int | None:
    try:
        with open(path) as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


#: What to do when the real-time share is too small, keeping the kernel's guard: a larger
#: share below the period (never -1, which lets a runaway SCHED_FIFO thread own a CPU for good,
#: the watchdogs' and the safe stop's threads included), or a cgroup of its own.
RT_SHARE_ADVICE = ("if the nodes need more, raise the share but keep it below the period (e.g. "
                   "sysctl -w kernel.sched_rt_runtime_us=980000) or give them a cgroup with "
                   "cpu.rt_runtime_us; never -1, which removes the guard against a runaway "
                   "real-time thread")


def rt_throttling_note() -> str:
    """What RT throttling does to a SCHED_FIFO loop; a warning when the guard is off."""
    runtime = _read_int(RT_RUNTIME_PATH)
    if runtime is None:
        return ""
    if runtime < 0:
        return ("RT throttling is off (kernel.sched_rt_runtime_us = -1): a runaway SCHED_FIFO "
                "thread can hold a CPU for good, starving every other thread on it; restore a "
                "share below the period (default 950000 of 1000000 µs)")
    period = _read_int(RT_PERIOD_PATH) or 1_000_000
    return (f"RT throttling is on: kernel.sched_rt_runtime_us = {runtime} of {period} µs, so "
            f"SCHED_FIFO threads may use at most {100 * runtime / period:g} % of each "
            f"{period / 1e6:g} s; {RT_SHARE_ADVICE}")


def preempt_rt_note(version: str | None = None) -> str:
    """Empty on a PREEMPT_RT kernel, else a note: the priority bounds scheduling only."""
    version = os.uname().version if version is None else version
    if "PREEMPT_RT" in version:
        return ""
    return (f"not a PREEMPT_RT kernel (uname -v: {version}): SCHED_FIFO orders the threads, "
            "but kernel sections still delay the loop (use a PREEMPT_RT kernel on the device)")


def _refusal(setting: str, exc: OSError) -> str:
    """The one-line warning for a setting the system refused."""
    if isinstance(exc, PermissionError) or exc.errno in (errno.EPERM, errno.EACCES):
        return f"{setting}: refused (EPERM: no privilege): {PRIVILEGE_HINT}"
    if exc.errno == errno.ENOMEM:
        return (f"{setting}: refused (ENOMEM: over the locked-memory limit, ulimit -l): "
                f"{PRIVILEGE_HINT}")
    name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
    return f"{setting}: refused ({name}: {exc.strerror or exc})"


def _set_priority(priority: int, report: RealtimeReport) -> None:
    param = os.sched_param(priority)
    done = 0
    for tid in _threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            report.warnings.append(_refusal(f"realtime.priority {priority} (SCHED_FIFO)", exc))
            return
        done += 1
    report.applied.append(f"SCHED_FIFO priority {priority} ({done} threads)")
    for note in (rt_throttling_note(), preempt_rt_note()):
        if note:
            report.notes.append(note)


def _set_cpu(cpu: int, report: RealtimeReport) -> None:
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        report.warnings.append(f"realtime.cpu {cpu}: refused: this process may only use CPUs "
                               f"{', '.join(map(str, sorted(allowed)))}")
        return
    done = 0
    for tid in _threads():
        try:
            os.sched_setaffinity(tid, {cpu})
        except ProcessLookupError:
            continue
        except OSError as exc:
            report.warnings.append(_refusal(f"realtime.cpu {cpu}", exc))
            return
        done += 1
    report.applied.append(f"CPU {cpu} ({done} threads)")


def _libc_mlockall(flags: int) -> int:
    """Call mlockall in libc; 0 on success, else the errno."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(ctypes.c_int(flags)) == 0:
        return 0
    return ctypes.get_errno()


def _libc_munlockall() -> int:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    return 0 if libc.munlockall() == 0 else ctypes.get_errno()


#: Replaceable in tests (the refusal path).
mlockall: Callable[[int], int] = _libc_mlockall
munlockall: Callable[[], int] = _libc_munlockall


def _lock_memory(report: RealtimeReport) -> None:
    err = mlockall(MCL_CURRENT | MCL_FUTURE)
    if err:
        report.warnings.append(_refusal("realtime.lock_memory (mlockall)",
                                        OSError(err, os.strerror(err))))
        return
    report.applied.append("memory locked (mlockall current+future)")


def _freeze_gc(report: RealtimeReport) -> None:
    gc.collect()  # the start-up garbage goes now, not into the permanent generation
    gc.freeze()
    gc.disable()
    report.gc_frozen = True
    report.applied.append(f"gc frozen ({gc.get_freeze_count()} start-up objects never "
                          f"scanned), automatic collection off")


def apply_realtime(settings: RealtimeSettings) -> RealtimeReport:
    """Apply `settings` to this process once, after start-up; never raises for a refusal.

    Order: affinity, memory, GC, priority last (so that the start-up work above is not done
    at real-time priority). A refused setting is a warning in the report and the node runs
    without it: the operator decides, from the log, whether that is acceptable.
    """
    report = RealtimeReport()
    if settings.gc not in GC_POLICIES:
        report.warnings.append(f"realtime.gc {settings.gc!r}: not one of "
                               f"{', '.join(GC_POLICIES)}; left at default")
    if settings.cpu >= 0:
        _set_cpu(settings.cpu, report)
    if settings.lock_memory:
        _lock_memory(report)
    if settings.gc == "freeze":
        _freeze_gc(report)
    if settings.priority > 0:
        _set_priority(min(settings.priority, MAX_PRIORITY), report)
    return report


class YoungCollector:
    """The explicit collections once automatic collection is off (`gc: freeze`).

    `collect()` is meant for a low-rate timer of its own (`GC_PERIOD`, between two loop
    ticks, never inside one). Every call collects generations 0 and 1: only the objects made
    since the last call (the loop's messages are freed by reference counting; what is left is
    the few cycles), tens of µs. Every `full_every`-th call collects everything not frozen,
    which after `gc.freeze()` is what the node allocated since start-up, not the rclpy/numpy
    heap: without it a cycle that lived through two young collections would never be freed.
    The longest collection so far is kept (`longest_s`) for the diagnostics.
    """

    def __init__(self, full_every: int = 30) -> None:
        self.full_every = full_every
        self.calls = 0
        self.longest_s = 0.0
        self.last_s = 0.0

    def collect(self) -> int:
        """One collection (see the class); returns the number of objects freed."""
        self.calls += 1
        started = time.perf_counter()
        freed = gc.collect(2 if self.calls % self.full_every == 0 else 1)
        self.last_s = time.perf_counter() - started
        self.longest_s = max(self.longest_s, self.last_s)
        return freed


#: s between two explicit collections with `gc: freeze`.
GC_PERIOD = 1.0


def restore_defaults() -> None:
    """Undo `apply_realtime` for this process (tests): SCHED_OTHER, every CPU, unlocked, GC on.

    The CPU set restored is the one the process may use at all (its cgroup's).
    """
    for tid in _threads():
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    cpus = set(range(os.cpu_count() or 1))
    for tid in _threads():
        with contextlib.suppress(OSError):
            os.sched_setaffinity(tid, cpus)
    munlockall()
    gc.unfreeze()
    gc.enable()
