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
from exo_ros.control.runtime import (
    MASTER_TOPIC,
    SLAVE_TOPIC,
    SOURCE_CHECK_PERIOD,
    ControllerConfig,
    ControllerRuntime,
    ControlModel,
    joint_values,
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


# ----- from the mutants (issue 23): the JointState reading, the headline's rows, the records ---

def test_joint_values_reads_the_knee_and_ankle_by_name_in_any_order():
    got = joint_values(["hip", "ankle", "knee"], [9.0, -0.2, 0.7], [9.0, 0.5, -1.0],
                       [9.0, 2.0, 3.0], 12.5)
    assert got == ([0.7, -0.2], [-1.0, 0.5], [3.0, 2.0], 12.5)


def test_joint_values_without_velocity_or_effort_or_stamp():
    q, qd, tau, stamp = joint_values(["knee", "ankle"], [0.7, -0.2], [], [1.0], 0.0)
    assert (q, qd, stamp) == ([0.7, -0.2], [0.0, 0.0], None)
    assert tau[0] == 1.0 and math.isnan(tau[1])
    assert joint_values(["knee", "ankle"], [0.7, -0.2], [], [], -1.0)[3] is None
    assert joint_values(["knee", "ankle"], [0.7, -0.2], [], [], 1e-9)[3] == 1e-9


def test_joint_values_needs_both_positions():
    assert joint_values(["knee"], [0.7], [0.0], [0.0], 1.0) is None
    assert joint_values(["knee", "ankle"], [0.7], [0.0, 0.0], [0.0, 0.0], 1.0) is None
    assert joint_values(["knee", "knee"], [0.7, 0.8], [], [], 1.0) is None


@pytest.mark.parametrize("value", [True, "10"])
def test_an_assist_value_that_is_not_a_number_is_a_config_error(value):
    with pytest.raises(ConfigError) as info:
        ControllerConfig.from_values(default_values(**{"assist.kp_min.knee": value}))
    assert str(info.value) == (f"node exo_controller: parameter assist.kp_min.knee {value!r} "
                               "must be a number")


def test_a_damping_gain_is_judged_for_its_own_joint():
    model = ControlModel.for_patient(SUBJECT2, 500.0)
    assert model.period == 0.002 and model.kd_reason(0, 0.5) == ""
    assert model.kd_reason(0, "x") == ""  # not a number: the parameter table refuses it
    knee = model.kd_reason(0, 1e4)
    assert knee.startswith("gains.knee.kd") and "gains.ankle" not in knee
    ankle = model.kd_reason(1, 1e4)
    assert ankle.startswith("gains.ankle.kd") and "gains.knee" not in ankle


def test_the_start_line_and_the_fault_names():
    rig = Rig()
    limits = rig.rt.safety.torque_limits
    assert rig.rt.start_line() == (
        f"patient subject2 (65 kg, 1.7 m, right leg), mode follow, 500 Hz, torque limits "
        f"knee {limits[0]:g} / ankle {limits[1]:g} N·m")
    assert rig.rt.fault_names() == "none"
    rig.rt.core.latch(Fault.STATE_SOURCE)
    assert rig.rt.fault_names() == "STATE_SOURCE"


class OneNodeTwice(Graph):
    """Two publishers counted on a topic, both of one node (as a node's two publishers)."""

    def count_publishers(self, topic: str) -> int:
        return 2

    def publisher_names(self, topic: str) -> list[str]:
        return ["master_leg"]


def test_two_publishers_of_one_node_are_one_source():
    rig = Rig(OneNodeTwice(), mode="hold")
    rig.run(1.5, master=POSE)
    assert rig.rt.offer_master(rig.t, rig.t, POSE, (0.0, 0.0), rig.t) == ""
    assert not rig.rt.safety.faults and not [m for lv, m in rig.lines if lv == "error"]
    assert rig.run(0.002)[-1].torque != (0.0, 0.0)


def test_the_same_driver_status_twice_is_logged_once():
    rig = Rig()
    rig.rt.driver_status("enabled", {"state": "enabled", "fault": "none"})
    assert rig.take_lines() == []  # it was ok already
    rig.rt.driver_status("inactive", {"state": "inactive"})
    rig.rt.driver_status("inactive", {"state": "inactive"})
    assert rig.take_lines() == [("warning", "driver: inactive: zero torque")]
    assert rig.rt.driver_detail == "inactive"


def test_the_participation_estimate_follows_the_slave_samples():
    rig = Rig()
    assert rig.rt.participation_estimate() is None  # no sample yet
    for _ in range(20):
        rig.rt.offer_slave(rig.t, rig.t, POSE, (0.0, 0.0), (1.0, 0.5), rig.t)
        estimate = rig.rt.participation_estimate()
        rig.t += DT
    assert estimate is not None and all(math.isfinite(v) for v in estimate)


def test_the_estop_headline_before_and_during_the_controlled_stop():
    rig = Rig(mode="hold", stop_time=0.5)
    rig.run(1.5)
    rig.rt.on_estop(True, "pressed by test")
    status = rig.control()
    assert (status.level, status.message) == (Level.ERROR, "e-stop")
    rig.run(0.01, estop=True)
    status = rig.control()
    assert (status.level, status.message) == (
        Level.ERROR, "FAULT ESTOP: zero torque; ~/reset to clear; controlled stop in progress")
    assert status.value_map()[ControlKey.STOP] == "controlled"
    rig.rt.on_estop(False, "released")
    assert not rig.rt.estop


def test_an_irregular_master_gait_is_the_hold_fallback_in_the_headline():
    rig = Rig(mode="mirror_gait")
    rig.run(2.5, master=POSE)  # a master at rest: no gait
    status = rig.control()
    assert status.level == Level.WARN
    assert status.message.startswith("master gait not regular (") and status.message.endswith(
        "): hold")
    assert status.value_map()[ControlKey.GAIT_REGULAR] == "false"


def test_the_torque_record_without_a_reference():
    rig = Rig()
    torque = rig.rt.torque_status()
    assert (torque.level, torque.message) == (Level.OK, "no reference")
    assert torque.value_map()["knee_torque"] == "0"


def test_a_pose_the_motors_cannot_hold_is_reported_and_saturation_counted():
    lines = []
    config = ControllerConfig.from_values(default_values(mode="hold"))
    rt = ControllerRuntime(config, HEAVY, {"knee": 1.0, "ankle": 0.5},
                           emit=lambda level, msg: lines.append((level, msg)))
    t, q = 100.0, (math.radians(60.0), math.radians(-20.0))
    for _ in range(round(1.5 / DT)):
        rt.offer_slave(t, t, q, (0.0, 0.0), (0.0, 0.0), t)
        rt.tick(t, t, False)
        t += DT
    torque = rt.torque_status()
    assert torque.level == Level.WARN
    assert torque.message.startswith("saturated: knee")
    assert int(torque.value_map()["knee_saturated_ticks"]) > 0
    assert torque.value_map()["knee_limit"] == "1.00"


def test_the_gravity_model_is_compared_only_at_rest_with_full_torque():
    rig = Rig(mode="gravity")
    assert rig.rt.model_status().message == ("no rest long enough yet to compare the gravity "
                                             "model")
    rig.run(3.0)  # at rest, full torque, inside the soft limits; the motors report 0 N·m
    model = rig.rt.model_status()
    assert [k for k, _ in model.values] == [
        "knee_gravity_model", "knee_gravity_measured", "knee_gravity_mismatch",
        "ankle_gravity_model", "ankle_gravity_measured", "ankle_gravity_mismatch", "still_s"]
    assert model.value_map()["knee_gravity_measured"] == "0.000"
    assert model.level == Level.WARN  # 0 N·m measured against the model's gravity


def test_the_input_topics_are_the_readmes():
    assert (MASTER_TOPIC, SLAVE_TOPIC) == ("/master/joint_states", "/slave/joint_states")


@pytest.mark.parametrize("name, value", [("assist.forgetting_time", 5.0),
                                         ("assist.error_gain", 2.0),
                                         ("assist.error_deadband", 0.03)])
def test_every_assist_setting_is_checked_and_applied_at_run_time(name, value):
    rig = Rig()
    assert rig.rt.check_change({name: -1.0}).startswith(f"{name} -1.0 outside [")
    assert rig.rt.check_change({name: value}) == ""
    rig.rt.apply_change({name: value})
    assert getattr(rig.rt.core.assist.settings, name.split(".")[1]) == value


def test_before_the_first_tick_the_statistics_are_not_available():
    rig = Rig()
    values = rig.control().value_map()
    for key in (ControlKey.MAX_PERIOD_MS, ControlKey.GAIT_PERIOD_S,
                ControlKey.GAIT_AMPLITUDE_DEG, *ControlKey.MASTER_AGE_AT_USE):
        assert values[key] == "n/a", key
    assert values[ControlKey.RAMP] == "0" and values[ControlKey.MASTER_AGE_AT_USE_TICKS] == "0"
    gravity = Rig(mode="gravity")
    gravity.run(0.1)
    assert gravity.control().value_map()[ControlKey.ENGAGE] == "n/a"  # not a tracking mode


def test_stale_slave_data_is_zero_torque_in_the_headline():
    rig = Rig(mode="hold")
    rig.run(1.5)
    result = rig.run(0.06, q=None)[-1]  # no slave sample for longer than state_timeout
    assert result.torque == (0.0, 0.0)
    status = rig.control()
    assert (status.level, status.message) == (Level.ERROR, "slave data stale: zero torque")
