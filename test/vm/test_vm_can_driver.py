"""can_driver, sim_plant and exo_can on real SocketCAN (vcan0) inside the qemu test VM.

One boot runs ``guest_can_session.py`` (see its docstring for the phases); the tests here read
its ``EXO_RESULT`` line and decode its ``candump -L`` capture on the host with
``exo_can decode --json``. The guest is emulated (Python ~50x slower than on the host), so
every check is functional, never timing: driver 25 Hz, plant 100 Hz, reply and command
timeouts 1 s (their maximum).
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

pytestmark = [pytest.mark.vcan, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
GUEST = Path(__file__).with_name("guest_can_session.py")
EFFORT = -4.0  # the knee effort the guest commands, N·m
BOOT_TIMEOUT_S = 900


@pytest.fixture(scope="module")
def session(exo_vm: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Boot once, run the guest session; its result, the decoded capture and the output."""
    out = tmp_path_factory.mktemp("vm_can")
    cmd = f"{sys.executable} {GUEST} {out}"
    res = exo_vm.run_in_vm(cmd, timeout_s=BOOT_TIMEOUT_S, cwd=str(ROOT),
                           env=exo_vm.venv_env(ROS_DOMAIN_ID="42"))
    lines = [ln for ln in res.output.splitlines() if ln.startswith("EXO_RESULT ")]
    if not lines:
        pytest.fail(f"guest session gave no result (rc {res.returncode}, timed out "
                    f"{res.timed_out}):\n{res.output[-6000:]}", pytrace=False)
    result = json.loads(lines[-1].removeprefix("EXO_RESULT "))
    capture = out / "candump.log"
    frames: list[dict[str, Any]] = []
    if capture.exists():
        dec = subprocess.run([sys.executable, "-m", "exo_ros.cli.exo_can", "decode",
                              str(capture), "--json"], capture_output=True, text=True,
                             cwd=ROOT, check=False)
        assert dec.returncode == 0, dec.stderr
        frames = [json.loads(ln) for ln in dec.stdout.splitlines() if ln.startswith("{")]
    return {"vm": res, "result": result, "frames": frames, "out": out}


def check(session: dict[str, Any], *names: str) -> None:
    """Every named guest check ran and passed (the message carries its details)."""
    checks = session["result"]["checks"]
    missing = [n for n in names if n not in checks]
    assert not missing, f"checks never ran: {missing}; guest output:\n" + session[
        "vm"].output[-4000:]
    failed = {n: checks[n] for n in names if not checks[n]["ok"]}
    assert not failed, json.dumps(failed, indent=1)[:6000]


# ----- the capture -------------------------------------------------------------------------

def _is_zero_torque(f: dict[str, Any]) -> bool:
    """A command with no gains and ~0 feed-forward (0 N·m is not exactly representable)."""
    return f["kind"] == "command" and f["kp"] == 0 and f["kd"] == 0 and abs(f["t_ff"]) < 0.01


def _tag(f: dict[str, Any]) -> str:
    if f["kind"] == "special":
        return f"{f['special']}>{f['motor_id']}"
    if f["kind"] == "command":
        return f"{'ZERO' if _is_zero_torque(f) else 'CMD'}>{f['motor_id']}"
    if f["kind"] == "reply":
        return f"REPLY<{f['motor_id']}"
    return "FOREIGN"


def _between(session: dict[str, Any], start: str, end: str) -> list[dict[str, Any]]:
    marks = session["result"]["data"]["marks"]
    return [f for f in session["frames"] if marks[start] <= f["timestamp"] < marks[end]]


def _host(frames: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [f for f in frames if f["direction"] == "to_motor"]


def test_session_ran(session: dict[str, Any]) -> None:
    """The guest session finished, every check passed and the capture was decoded."""
    res, result = session["vm"], session["result"]
    assert not res.timed_out
    assert result["failed"] == [], json.dumps(
        {n: result["checks"][n] for n in result["failed"]}, indent=1)[:6000]
    assert res.returncode == 0
    assert len(session["frames"]) > 1000


def test_driver_active_and_leg_hangs(session: dict[str, Any]) -> None:
    """The driver reaches active; /slave/joint_states is the leg at rest: knee ≈ π/2 ± 0.2,
    ankle on its passive stop (≈ −43° ± 10°, the plant's default rest pose), as the plant."""
    check(session, "plant_starts", "driver_active", "hanging_leg", "slave_matches_plant")


def test_knee_effort_extends_the_knee(session: dict[str, Any]) -> None:
    """−4 N·m on the knee: the knee angle drops by > 0.15 rad (extension), the plant's true
    torque is the command; without fresh commands: WARN and zero torque."""
    check(session, "effort_moves_knee", "plant_torque_follows_command",
          "command_timeout_warns", "stale_command_zero_torque")


def test_monitor_decodes_the_live_bus(session: dict[str, Any]) -> None:
    """`exo_can monitor --duration 2 --json` while the driver runs: commands to ids 1 and 2,
    replies from both, the knee's t_ff decoded as the commanded −4 N·m."""
    check(session, "monitor_decodes_live_bus")


def test_kernel_filters_keep_foreign_frames_out(session: dict[str, Any]) -> None:
    """The driver's socket has kernel filters for ids 0, 1, 2 (rcvlist_fil); 2000 standard +
    500 extended foreign frames cross vcan0 yet foreign_frames stays put, while 50 frames on
    id 0 with DLC 3 pass the filter and are counted exactly."""
    check(session, "kernel_filters_installed", "flood_on_the_wire", "flood_never_reaches_driver",
          "wrong_dlc_on_id0_counted")
    foreign = [f for f in session["frames"] if f["kind"] == "foreign"]
    assert sum(f["arbitration_id"] == 0x123 for f in foreign) == 2000
    assert sum(f["extended"] for f in foreign) == 500


def test_capture_start_up_sequence(session: dict[str, Any]) -> None:
    """On the wire: ENTER to 1 and 2, replies from both; zero torque + EXIT (configure leaves
    the motors in rest mode); the bring-up checks per motor (ENTER, zero-torque commands for
    the reply latency, zero + EXIT); ENTER again at activate, replies, then the command
    stream."""
    import re

    frames = session["frames"]
    host = [i for i, f in enumerate(frames) if f["direction"] == "to_motor"]
    tags = [_tag(frames[i]) for i in host[:60]]
    assert tags[:6] == ["ENTER_MOTOR_MODE>1", "ENTER_MOTOR_MODE>2", "ZERO>1",
                        "EXIT_MOTOR_MODE>1", "ZERO>2", "EXIT_MOTOR_MODE>2"], tags
    line = " ".join(tags[6:])
    checks = re.match(r"(ENTER_MOTOR_MODE>1 (?:ZERO>1 ){7,}EXIT_MOTOR_MODE>1 )"
                      r"(ENTER_MOTOR_MODE>2 (?:ZERO>2 ){7,}EXIT_MOTOR_MODE>2 )"
                      r"ENTER_MOTOR_MODE>1 ENTER_MOTOR_MODE>2 (ZERO>1|CMD>1)", line)
    assert checks, tags
    activate = 6 + len(checks.group(1).split()) + len(checks.group(2).split())
    for first, nxt in ((host[0], host[2]), (host[activate], host[activate + 2])):
        replies = {f["motor_id"] for f in frames[first:nxt] if f["kind"] == "reply"}
        assert replies == {1, 2}, [_tag(f) for f in frames[: nxt + 1]]
    stream = [_tag(frames[i]) for i in host[activate + 2:activate + 22]]
    assert set(stream) <= {"ZERO>1", "ZERO>2", "CMD>1", "CMD>2"}, stream
    assert any(_tag(f) == "CMD>1" and abs(f["t_ff"] - EFFORT) < 0.1 for f in frames)


def test_capture_shutdown_sequence(session: dict[str, Any]) -> None:
    """SIGINT: each motor's last two frames are a zero-torque command, then EXIT."""
    after = _host(_between(session, "sigint", "driver_exited"))
    frames = session["frames"]
    for motor in (1, 2):
        mine = [_tag(f) for f in _host(frames) if f["motor_id"] == motor]
        assert mine[-2:] == [f"ZERO>{motor}", f"EXIT_MOTOR_MODE>{motor}"], mine[-6:]
        assert f"EXIT_MOTOR_MODE>{motor}" in [_tag(f) for f in after]


def test_capture_zero_torque_while_faulted(session: dict[str, Any]) -> None:
    """After link up and after ENOBUFS, until a reset: only zero-torque commands to the
    motors (no ENTER, no torque); the motors keep replying."""
    for start, end in (("first_up", "reset_request"), ("second_up", "second_up_checked"),
                       ("enobufs_end", "enobufs_reset_request")):
        window = _between(session, start, end)
        host = _host(window)
        assert len(host) >= 2, (start, [_tag(f) for f in window])
        assert all(_is_zero_torque(f) for f in host), (start, [_tag(f) for f in host])
        assert {f["motor_id"] for f in window if f["kind"] == "reply"} == {1, 2}, start


def test_capture_recovery_re_enters_motor_mode(session: dict[str, Any]) -> None:
    """~/reset re-enters motor mode (ENTER to both); deactivate/activate sends zero torque +
    EXIT, then ENTER; afterwards the commanded torque is on the wire again."""
    after_reset = [_tag(f) for f in _host(_between(session, "reset_request", "second_down"))]
    first = next(i for i, t in enumerate(after_reset) if not t.startswith("ZERO"))
    assert after_reset[first:first + 2] == ["ENTER_MOTOR_MODE>1", "ENTER_MOTOR_MODE>2"], (
        after_reset[: first + 6])
    cycle = [_tag(f) for f in _host(_between(session, "second_up_checked",
                                             "lifecycle_reactivated"))]
    specials = [t for t in cycle if "MOTOR_MODE" in t]
    assert specials == ["EXIT_MOTOR_MODE>1", "EXIT_MOTOR_MODE>2", "ENTER_MOTOR_MODE>1",
                        "ENTER_MOTOR_MODE>2"], cycle
    for start, end in (("reset_request", "second_down"), ("lifecycle_reactivated",
                                                         "enobufs_start")):
        torques = [f["t_ff"] for f in _host(_between(session, start, end))
                   if f["kind"] == "command" and f["motor_id"] == 1]
        assert any(abs(t - EFFORT) < 0.1 for t in torques), (start, torques[-5:])


def test_link_down_faults_without_crash_or_spin(session: dict[str, Any]) -> None:
    """vcan0 down: ERROR (BUS_ERROR/REPLY_TIMEOUT), the process lives and uses no more CPU
    than when healthy (a busy loop would take a whole core)."""
    check(session, "first_link_down_faults", "first_driver_alive_while_down",
          "second_link_down_faults", "second_driver_alive_while_down")
    data = session["result"]["data"]
    healthy, down = data["cpu_driver_healthy"], data["cpu_driver_link_down"]
    assert data["bus_link_down"]["fault"] in ("BUS_ERROR", "REPLY_TIMEOUT")
    assert down < 0.9, data
    assert down <= 1.25 * healthy + 0.05, data


def test_no_self_recovery_then_reset_or_lifecycle(session: dict[str, Any]) -> None:
    """vcan0 up again: still FAULT at zero torque (plant effort ≈ 0) until ~/reset or
    deactivate + activate; then enabled and the commanded torque is back."""
    check(session, "first_no_self_recovery", "reset_service_succeeds", "recovered_by_reset",
          "second_no_self_recovery", "lifecycle_transitions_succeed", "recovered_by_lifecycle")


def test_enobufs_is_a_bus_fault(session: dict[str, Any]) -> None:
    """A real ENOBUFS from the kernel (zero-length pfifo qdisc on vcan0): BUS_ERROR "send buffer
    full (ENOBUFS)", no traceback, no self-recovery; ~/reset brings the torque back."""
    check(session, "enobufs_is_a_bus_fault", "enobufs_no_traceback", "enobufs_no_self_recovery",
          "enobufs_reset_succeeds", "recovered_by_reset_after_enobufs")


def excused(fault: dict[str, Any], timeout: float) -> bool:
    """A fault nobody provoked is excused only as a REPLY_TIMEOUT that arose during a stall
    (of the plant, the driver or the whole guest, measured by the guest) at least as long as
    the reply_timeout: the emulated guest can freeze that long, and a frozen motor emulation or
    driver is rightly a fault. Anything else is a driver bug."""
    stall = fault.get("stall_s")
    return (fault["bus"].get("fault") == "REPLY_TIMEOUT" and stall is not None
            and stall >= timeout)


def test_no_fault_nobody_provoked(session: dict[str, Any]) -> None:
    """Between the provoked faults the driver stays enabled. The guest resets and records any
    other fault (so that one stall does not fail every later check) with the longest stall
    around where it arose; only a REPLY_TIMEOUT during a stall ≥ reply_timeout is excused
    (and reported as a warning)."""
    data = session["result"]["data"]
    faults = data.get("unprovoked_faults", [])
    timeout = data["reply_timeout_s"]
    bad = [f for f in faults if not excused(f, timeout)]
    assert not bad, json.dumps(bad, indent=1)
    for f in faults:
        warnings.warn(f"excused unprovoked fault before {f['before']}: {f['bus'].get('fault')}"
                      f" during a {f['stall_s']:.2f} s stall ({f['stalls_s']})", stacklevel=1)


def test_sigint_stops_cleanly(session: dict[str, Any]) -> None:
    """SIGINT: exit status 0, no Python traceback; the plant's motors end torque-free."""
    check(session, "driver_sigint_clean_exit", "plant_idle_after_shutdown")


def test_sigint_logs_no_exception(session: dict[str, Any]) -> None:
    """A normal SIGINT shutdown logs no FATAL and no exception from a callback."""
    tail = session["result"]["data"]["sigint_log_tail"]
    assert "FATAL" not in tail and "Exception in" not in tail, tail


def test_exo_can_scan_and_zero(session: dict[str, Any]) -> None:
    """Driver stopped: `exo_can scan --ids 1-4` finds 1 and 2 at the plant's positions (exit
    0); `zero --id 1 --yes` makes id 1 read ≈ 0 after the silence, id 2 and the true knee
    unchanged."""
    check(session, "leg_at_rest_before_exo_can", "scan_finds_1_and_2", "zero_sets_id1_to_0")


def test_exo_can_missing_channel_exits_2_with_one_line(session: dict[str, Any]) -> None:
    """`exo_can scan --channel can0` (no such interface): exit 2, exactly one stderr line."""
    got = session["result"]["data"]["scan_can0"]
    assert got["rc"] == 2 and not got["stdout"].strip(), got
    assert len(got["stderr"]) == 1 and got["stderr"][0].startswith("exo_can: error:"), got
    assert "can0" in got["stderr"][0]

