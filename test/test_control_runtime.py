"""ControllerRuntime (exo_ros.control.runtime): exo_controller's rules with no ROS.

The runtime is built from the node's default parameters (its table) and driven call by call:
the inputs and their refusals, the publishers of the input topics (a fake graph), the driver's
status, the e-stop and reset, run-time changes, the tick and the typed diagnostic records. Its
log lines are read from the `emit` port. The core's e-stop and stop-category paths run on the
shared harness.
"""

from __future__ import annotations

import math

import pytest
from core_harness import MOTOR_LIMITS, SUBJECT2, Feed, default_values, make_core
from paths import PATIENTS

from exo_ros.control import Mode
from exo_ros.control.assist import AssistSettings
from exo_ros.control.diagnostics import (
    CONTROL_STATUS,
    MODEL_STATUS,
    TORQUE_STATUS,
    ControlKey,
    Level,
    assist_kp_key,
)
from exo_ros.control.inputs import MASTER_CHECK_DEFAULTS
from exo_ros.control.integral import IntegralSettings
from exo_ros.control.runtime import (
    MASTER_TOPIC,
    SLAVE_TOPIC,
    SOURCE_CHECK_PERIOD,
    ControllerConfig,
    ControllerRuntime,
)
from exo_ros.control.tick import StopCategory
from exo_ros.patient import load_patient_file
from exo_ros.safety import Fault
from exo_ros.schema import ConfigError

HEAVY = load_patient_file(PATIENTS / "subject1_90kg_190cm.yaml")
DT = 0.002
POSE = (math.radians(40.0), 0.0)


class Graph:
    """The publishers of each topic, as the test sets them (default: one)."""

    def __init__(self) -> None:
        self.names: dict[str, list[str]] = {}

    def count_publishers(self, topic: str) -> int:
        return len(self.names.get(topic, ["one"]))

    def publisher_names(self, topic: str) -> list[str]:
        return list(self.names.get(topic, ["one"]))


class Rig:
    """A runtime, its log, and a clock: monotonic and publishing clock both start at 100 s."""

    def __init__(self, graph: Graph | None = None, slave_from_topic: bool = True,
                 **overrides) -> None:
        self.lines: list[tuple[str, str]] = []
        self.config = ControllerConfig.from_values(default_values(**overrides))
        self.rt = ControllerRuntime(self.config, SUBJECT2, MOTOR_LIMITS,
                                    emit=lambda level, msg: self.lines.append((level, msg)),
                                    graph=graph, slave_from_topic=slave_from_topic)
        self.t = 100.0

    def run(self, seconds, q=POSE, master=None, estop=False):
        """Ticks with a fresh slave sample (and master sample, if given) before each."""
        results = []
        for _ in range(round(seconds / DT)):
            if q is not None:
                assert self.rt.offer_slave(self.t, self.t, q, (0.0, 0.0), (0.0, 0.0), self.t)
            if master is not None:
                self.rt.offer_master(self.t, self.t, master, (0.0, 0.0), self.t)
            results.append(self.rt.tick(self.t, self.t, estop))
            self.t += DT
        return results

    def control(self):
        return self.rt.control_status(self.t)

    def take_lines(self):
        lines, self.lines[:] = list(self.lines), []
        return lines


# ----- configuration ------------------------------------------------------------------------

def test_the_config_from_the_default_parameters():
    config = ControllerConfig.from_values(default_values())
    assert (config.rate_hz, config.mode, config.fallback_mode) == (500.0, Mode.FOLLOW, Mode.HOLD)
    assert config.safety.master_timeout == 0.1 and config.safety.state_timeout == 0.05
    assert config.settings.period == 0.002 and config.settings.stop_time == 3.0
    assert config.master_check == MASTER_CHECK_DEFAULTS
    assert config.assist == AssistSettings()
    with pytest.raises(AttributeError):
        config.rate_hz = 100.0  # frozen


@pytest.mark.parametrize("overrides, message", [
    ({"state_lost_time": 0.05}, "node exo_controller: state_lost_time 0.05 s must exceed "
     "state_timeout 0.05 s (a gap is stale before it is lost)"),
    ({"mirror_gait.min_period": 2.0, "mirror_gait.max_period": 2.0},
     "node exo_controller: mirror_gait.min_period 2 s must be below mirror_gait.max_period 2 s"),
    ({"assist.kp_min.ankle": 12.0}, "node exo_controller: parameter assist.kp_min.ankle 12 "
     "exceeds assist.kp_max.ankle 10 N·m/rad: the bound must have kp_min ≤ kp_max"),
])
def test_values_that_do_not_go_together_are_one_config_error(overrides, message):
    with pytest.raises(ConfigError) as info:
        ControllerConfig.from_values(default_values(**overrides))
    assert str(info.value) == message


# ----- inputs -------------------------------------------------------------------------------

def test_a_refused_master_sample_is_the_fallback_with_one_log_line():
    rig = Rig()
    rig.run(2.5, master=POSE)
    assert rig.control().level == Level.OK and rig.rt.mode == Mode.FOLLOW
    rig.take_lines()
    for _ in range(2):  # two NaN samples: one line
        assert rig.rt.offer_master(rig.t, rig.t, (math.nan, 0.0), (0.0, 0.0), rig.t) == \
            "not finite"
    assert rig.take_lines() == [
        ("warning", "master sample refused: not finite: hold for at least 0.1 s "
                    "(master_check.*)")]
    rig.run(0.01)
    status = rig.control()
    assert (status.level, status.message) == (Level.WARN, "master refused (not finite): hold")
    values = status.value_map()
    assert values[ControlKey.MASTER_REFUSED] == "2"
    assert values[ControlKey.MASTER_REFUSED_BECAUSE] == "not finite"
    assert values[ControlKey.MASTER_STALE] == "false"  # refused, not stale


def test_a_silent_master_is_stale_in_the_message_and_the_key():
    rig = Rig()
    rig.run(2.5, master=POSE)
    assert rig.control().value_map()[ControlKey.MASTER_STALE] == "false"
    rig.run(0.3)  # no master sample for longer than master_timeout
    status = rig.control()
    assert (status.level, status.message) == (Level.WARN, "master data stale: hold")
    assert status.value_map()[ControlKey.MASTER_STALE] == "true"
    assert ("warning", "master data stale: fallback to hold") in rig.lines


def test_a_second_master_publisher_is_refused_until_one_is_left():
    graph = Graph()
    rig = Rig(graph)
    rig.run(2.5, master=POSE)
    rig.take_lines()
    graph.names[MASTER_TOPIC] = ["master_leg", "rosbag2_player"]
    rig.t += SOURCE_CHECK_PERIOD
    why = rig.rt.offer_master(rig.t, rig.t, POSE, (0.0, 0.0), rig.t)
    assert why == f"2 publishers on {MASTER_TOPIC}: master_leg, rosbag2_player"
    assert rig.take_lines() == [
        ("error", f"master refused: 2 publishers on {MASTER_TOPIC}: master_leg, "
                  "rosbag2_player; hold until one is left")]
    results = rig.run(0.02, master=POSE)
    assert results[-1].mode == Mode.HOLD and rig.rt.master_input.refusing(rig.t)
    del graph.names[MASTER_TOPIC]
    rig.t += SOURCE_CHECK_PERIOD
    rig.run(0.002, master=POSE)
    assert ("info", f"one publisher on {MASTER_TOPIC} again") in rig.take_lines()


@pytest.mark.parametrize("from_topic", [True, False])
def test_a_second_slave_publisher_latches_state_source_when_the_state_is_a_topic(from_topic):
    graph = Graph()
    rig = Rig(graph, slave_from_topic=from_topic, mode="hold")
    rig.run(1.5)
    assert rig.run(0.002)[-1].torque != (0.0, 0.0)
    graph.names[SLAVE_TOPIC] = ["can_driver", "rosbag2_player"]
    rig.t += SOURCE_CHECK_PERIOD
    result = rig.run(0.002)[-1]
    errors = [m for level, m in rig.lines if level == "error"]
    if not from_topic:  # exo_slave: its state is its own bus, not the topic
        assert not rig.rt.safety.faults and result.torque != (0.0, 0.0) and not errors
        return
    assert rig.rt.safety.faults == Fault.STATE_SOURCE
    assert result.torque == (0.0, 0.0) and result.stop == StopCategory.IMMEDIATE
    assert errors[0] == (f"FAULT STATE_SOURCE: 2 publishers on {SLAVE_TOPIC}: can_driver, "
                         "rosbag2_player (a second node or a bag replay): which one is the leg "
                         "is not known: zero torque (category 0), latched until ~/reset")


def test_a_slave_sample_with_a_bad_stamp_is_dropped_counted_and_logged_once_per_run():
    rig = Rig()
    rt, t = rig.rt, rig.t
    assert not rt.offer_slave(t, t, POSE, (0.0, 0.0), (0.0, 0.0), None)
    assert not rt.offer_slave(t, t, POSE, (0.0, 0.0), (0.0, 0.0), t - 1.0)
    assert rt.slave_refused == 2 and not rt.slave.seen
    assert rig.take_lines() == [("warning", "slave sample dropped: no header stamp "
                                            "(state_timeout)")]
    assert rt.offer_slave(t, t, POSE, (0.0, 0.0), (0.0, 0.0), t) and rt.slave.seen
    assert not rt.offer_slave(t, t, POSE, (0.0, 0.0), (0.0, 0.0), t + 1.0)
    assert rig.take_lines()[0][1].startswith("slave sample dropped: stamp 1.000 s in the future")
    assert rig.control().value_map()[ControlKey.SLAVE_REFUSED_STAMPS] == "3"


def test_the_driver_status_decides_whether_torque_is_applied():
    rig = Rig(mode="hold")
    rig.run(1.5)
    rig.take_lines()
    rig.rt.driver_status("FAULT NO_REPLY", {"state": "enabled", "fault": "NO_REPLY"})
    assert rig.take_lines() == [("warning", "driver: FAULT NO_REPLY: zero torque")]
    assert all(r.torque == (0.0, 0.0) for r in rig.run(0.1))
    assert rig.take_lines() == [("error", "driver fault or not enabled: zero torque until it "
                                          "is back, then re-engaged from the measured pose")]
    status = rig.control()
    assert (status.level, status.message) == (
        Level.ERROR, "driver enabled NO_REPLY: zero torque; re-engages from the measured pose "
        "once it is back")
    assert status.value_map()[ControlKey.DRIVER] == "enabled NO_REPLY"
    rig.rt.driver_status("enabled", {"state": "enabled", "fault": "none"})
    assert rig.take_lines() == [("warning", "driver: enabled: torque ramps in from the "
                                            "measured pose")]
    assert rig.run(1.5)[-1].torque != (0.0, 0.0)
    rig.rt.driver_status("inactive", {"state": "inactive"})
    assert rig.rt.driver_detail == "inactive" and not rig.rt.driver_ok


# ----- e-stop, reset, run-time changes --------------------------------------------------------

@pytest.mark.parametrize("pressed", [True, False])
def test_reset_is_refused_while_the_estop_is_pressed(pressed):
    """Was: exo_controller's ~/reset called unbound on a stand-in node."""
    rig = Rig(mode="hold", stop_time=0.5)
    rig.run(1.5)
    rig.rt.on_estop(True, "pressed by test")
    assert ("error", "E-STOP (pressed by test): controlled stop, then zero torque, latched "
                     "until ~/reset") in rig.take_lines()
    rig.run(1.0, estop=True)
    assert rig.control().message == "FAULT ESTOP: zero torque; ~/reset to clear"
    assert rig.take_lines()[-1] == ("warning", "controlled stop complete after 0.50 s (at "
                                               "rest): torque off")
    if not pressed:
        rig.rt.on_estop(False, "released")
    ok, message = rig.rt.reset()
    assert ok is not pressed
    assert bool(rig.rt.safety.faults & Fault.ESTOP) is pressed
    if pressed:
        assert message == "release /estop first" and not rig.take_lines()
    else:
        assert message == "cleared ESTOP; torque ramps in again"
        assert rig.take_lines() == [("warning", message)]
        assert rig.run(1.5)[-1].torque != (0.0, 0.0)


def test_run_time_changes_mode_gains_and_the_assist_bound():
    rig = Rig()
    rt = rig.rt
    assert rt.check_change({"gains.knee.kp": 10.0}) == ""
    assert rt.check_change({"assist.kp_min.knee": 70.0}) == (
        "assist.kp_min.knee 70 exceeds assist.kp_max.knee 40 N·m/rad: the bound must have "
        "kp_min ≤ kp_max")
    rt.apply_change({"gains.knee.kp": 10.0, "mode": "assist"})
    assert rt.controller.gains.kp[0] == 10.0 and rt.requested_mode == Mode.ASSIST
    assert rig.take_lines() == [("info", "mode → assist")]
    rt.apply_change({"assist.kp_max.knee": 30.0})
    assert rt.core.assist.settings.kp_max[0] == 30.0
    rig.run(2.5, master=POSE)
    values = rig.control().value_map()
    assert values[ControlKey.MODE] == "assist"
    assert float(values[assist_kp_key("knee")]) <= 30.0 and assist_kp_key("ankle") in values
    rt.apply_change({"participation.filter_tau": 0.2})
    assert rt.participation.filter_tau == 0.2


def test_the_tracking_integral_is_on_changes_at_run_time_and_is_reported():
    """The node's table turns FOLLOW's integral on; a run-time change reaches the core (the
    value clamped into a smaller authority, zero when switched off), and "integral_nm" reports
    it: here the leg held 2° above a resting master, so the knee's correction is negative."""
    rig = Rig()
    assert rig.rt.core.integral.settings == IntegralSettings(enabled=True)
    master = (POSE[0] - math.radians(2.0), POSE[1])
    rig.run(4.0, master=master)
    knee, ankle = (float(v) for v in rig.control().value_map()[ControlKey.INTEGRAL_NM].split(", "))
    assert knee < -0.5 and knee == pytest.approx(rig.rt.core.integral.value[0], abs=1e-3)
    assert ankle == 0.0
    rig.rt.apply_change({"integral.authority.knee": 0.25})
    assert rig.rt.core.integral.value[0] == -0.25
    rig.rt.apply_change({"integral.enabled": False})
    rig.run(0.1, master=master)
    assert rig.rt.core.integral.value == (0.0, 0.0)
    assert rig.control().value_map()[ControlKey.INTEGRAL_NM] == "0.000, 0.000"
    assert not [line for line in rig.take_lines() if "integral" in line[1]]
    with pytest.raises(ConfigError,
                       match=r"parameter integral\.authority\.knee 9\.0 outside \[0, 8\] N·m"):
        ControllerConfig.from_values(default_values(**{"integral.authority.knee": 9.0}))


def test_an_integral_faster_than_the_damping_allows_is_said_at_start_and_on_change():
    """T_i ≥ I / (0.25·kd): with the knee's kd at 1 N·m·s/rad the default 1 s is too fast for
    this patient's largest knee inertia (0.62 kg·m², the ankle held); the core integrates at
    the stable time, the log says which."""
    rig = Rig(**{"gains.knee.kd": 1.0})
    [(level, line)] = [x for x in rig.take_lines() if "integral" in x[1]]
    assert level == "warning" and line.startswith(
        "integral.time 1 s on the knee: with gains.knee.kd 1 N·m·s/rad") and "2.49 s" in line
    rig.rt.apply_change({"gains.knee.kd": 5.0})
    assert not rig.take_lines()
    rig.rt.apply_change({"integral.time": 0.3})
    assert [x[1].split(":")[0] for x in rig.take_lines()] == ["integral.time 0.3 s on the knee"]
    assert not Rig(**{"gains.knee.kd": 1.0, "integral.enabled": False}).take_lines()


# ----- the tick and the diagnostics ---------------------------------------------------------

def test_the_statuses_are_typed_records_with_the_keys_defined_once():
    rig = Rig()
    rig.run(2.5, master=POSE)
    control, torque, model = rig.rt.statuses(rig.t)
    assert (control.name, torque.name, model.name) == (CONTROL_STATUS, TORQUE_STATUS,
                                                       MODEL_STATUS)
    keys = {v for k, v in vars(ControlKey).items() if k.isupper() and isinstance(v, str)}
    keys.discard(ControlKey.ASSIST_KP_PREFIX)
    assert [k for k, _ in control.values] and set(control.value_map()) == keys
    values = control.value_map()
    assert values[ControlKey.RAMP] == "1.00" and values[ControlKey.ENGAGE] == "1.00"
    assert values[ControlKey.ESTOP] == "False" and values[ControlKey.FAULTS] == "none"
    assert [k for k, _ in torque.values] == ["knee_torque", "ankle_torque",
                                             "knee_saturated_ticks", "ankle_saturated_ticks",
                                             "knee_limit", "ankle_limit"]
    with pytest.raises(ValueError, match="hip"):
        assist_kp_key("hip")


def test_the_master_age_at_use_counts_the_ticks_that_used_a_stamped_sample():
    rig = Rig()
    rt = rig.rt
    rt.tick(rig.t, rig.t, False)
    assert rig.control().value_map()[ControlKey.MASTER_AGE_AT_USE_TICKS] == "0"
    rt.offer_slave(rig.t, rig.t, POSE, (0.0, 0.0), (0.0, 0.0), rig.t)
    rt.offer_master(rig.t, rig.t, POSE, (0.0, 0.0), rig.t - 0.03)
    for i in range(10):
        rt.tick(rig.t + i * DT, rig.t, False)  # the wall clock stands still: age 30 ms
    values = rt.control_status(rig.t + 9 * DT).value_map()
    assert values[ControlKey.MASTER_AGE_AT_USE_TICKS] == "10"
    assert values[ControlKey.MASTER_AGE_AT_USE_P50_MS] == "30.00"


# ----- ControlCore: reset refused, fallback gravity, hold without a pose, e-stop on a fault ----

def test_reset_refused_while_the_estop_is_pressed_leaves_the_fault_latched():
    core = make_core(stop_time=0.5, mode=Mode.HOLD)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    feed.run(1.0, q=q, estop=True)  # controlled stop, then zero torque
    ok, message = core.reset(estop=True)
    assert not ok and "estop" in message
    assert core.safety.faults & Fault.ESTOP
    after = feed.run(1.5, q=q)  # released, not reset: no torque
    assert all(r.torque == (0.0, 0.0) for r in after) and after[-1].safety.faults & Fault.ESTOP
    assert core.reset(estop=False)[0]
    assert feed.run(1.5, q=q)[-1].torque != (0.0, 0.0)


def test_fallback_gravity_carries_the_leg_where_it_is_without_pulling_it_back():
    """Master stale, fallback gravity: wherever the leg moves, the torque is its gravity torque
    alone (no PD to the pose at the fallback, no damping). Heavy patient, knee 60°, ankle −30°:
    (−12.37052285, 2.8373156) N·m, derived by hand in test_independent_values.py."""
    core = make_core(patient=HEAVY, fallback_mode=Mode.GRAVITY, mode=Mode.FOLLOW)
    feed = Feed(core)
    a = (math.radians(40.0), 0.0)
    feed.run(2.5, q=a, master=a)
    b = (math.pi / 3, -math.pi / 6)
    stale = feed.run(0.6, q=b, qd=(0.3, -0.2))  # master silent; the leg moved and moves
    assert stale[-1].mode == Mode.GRAVITY and stale[-1].q_ref is None
    assert stale[-1].torque == pytest.approx((-12.37052285, 2.8373156), abs=1e-5)


def test_hold_without_a_pose_waits_then_holds_the_first_measured_pose():
    core = make_core(patient=HEAVY, mode=Mode.HOLD)
    feed = Feed(core)
    waiting = feed.run(0.3)  # no slave sample yet
    assert all(r.torque == (0.0, 0.0) and r.mode == Mode.OFF for r in waiting)
    assert not waiting[-1].safety.faults
    b = (math.pi / 3, -math.pi / 6)
    held = feed.run(1.5, q=b)
    assert held[-1].mode == Mode.HOLD and core.controller.hold_pose == pytest.approx(b)
    assert held[-1].torque == pytest.approx((-12.37052285, 2.8373156), abs=1e-5)


def test_an_estop_during_a_tracking_stop_does_not_restart_the_controlled_stop():
    """TRACKING starts a controlled stop (stop_time 1 s); the e-stop 0.5 s into it must not
    restart the stop's clock (nor its torque cap): torque is off 1 s after the fault."""
    core = make_core(stop_time=1.0, mode=Mode.HOLD)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    far = (q[0] + 0.4, 0.0)  # beyond the 0.26 rad tracking bound, moving: never at rest
    results = feed.run(0.7, q=far, qd=(0.2, 0.0))
    first = next(i for i, r in enumerate(results) if r.safety.faults)
    assert results[first].safety.faults == Fault.TRACKING
    assert results[first].stop == StopCategory.CONTROLLED
    stop_started = first * DT
    elapsed_in_stop = (len(results) - first) * DT
    results += feed.run(0.5 - elapsed_in_stop, q=far, qd=(0.2, 0.0))
    results += feed.run(1.0, q=far, qd=(0.2, 0.0), estop=True)
    assert results[-1].safety.faults == Fault.TRACKING | Fault.ESTOP
    on = [i for i, r in enumerate(results) if r.torque != (0.0, 0.0)]
    assert on and (on[-1] - first) * DT <= 1.0 + 2 * DT, (
        f"controlled stop ran {(on[-1] - first) * DT:.3f} s from {stop_started:.3f} s")
    assert results[-1].stop == StopCategory.IMMEDIATE


def test_an_estop_on_a_category_0_fault_stays_category_0():
    core = make_core(mode=Mode.HOLD)
    feed = Feed(core)
    q = (math.radians(40.0), 0.0)
    feed.run(1.5, q=q)
    out_of_range = (SUBJECT2.limits["knee"].max_position + math.radians(20.0), 0.0)
    cut = feed.run(0.1, q=out_of_range, qd=(0.5, 0.0))
    assert cut[0].safety.faults == Fault.RANGE and cut[0].stop == StopCategory.IMMEDIATE
    pressed = feed.run(0.5, q=out_of_range, qd=(0.5, 0.0), estop=True)
    assert pressed[-1].safety.faults == Fault.RANGE | Fault.ESTOP
    assert all(r.torque == (0.0, 0.0) and r.stop == StopCategory.IMMEDIATE for r in pressed)


@pytest.mark.parametrize("level", list(Level))
def test_the_node_turns_a_record_into_a_diagnostic_status(level):
    from diagnostic_msgs.msg import DiagnosticStatus

    from exo_ros.control.diagnostics import control_record
    from exo_ros.nodes.estop_input import diagnostic_status

    status = diagnostic_status(control_record(CONTROL_STATUS, level, "mode follow",
                                              ((ControlKey.MODE, "follow"), ("x", "1"))))
    assert isinstance(status, DiagnosticStatus)
    assert status.level == bytes([level.value]) and status.message == "mode follow"
    assert (status.name, status.hardware_id) == (CONTROL_STATUS, "exo_controller")
    assert [(kv.key, kv.value) for kv in status.values] == [("mode", "follow"), ("x", "1")]
