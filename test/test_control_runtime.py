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

from exo_ros.control import Mode, holding_feasible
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
    ControlModel,
    integral_settings_from,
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


def second_master_rig():
    """A rig that has followed the master for 2.5 s (its lines taken), when a second node
    starts publishing /master/joint_states, one source check period later: (rig, graph)."""
    graph = Graph()
    rig = Rig(graph)
    rig.run(2.5, master=POSE)
    rig.take_lines()
    graph.names[MASTER_TOPIC] = ["master_leg", "rosbag2_player"]
    rig.t += SOURCE_CHECK_PERIOD
    return rig, graph


SECOND_MASTER = f"2 publishers on {MASTER_TOPIC}: master_leg, rosbag2_player"


def test_a_second_master_publisher_is_refused_until_one_is_left():
    rig, graph = second_master_rig()
    why = rig.rt.offer_master(rig.t, rig.t, POSE, (0.0, 0.0), rig.t)
    assert why == SECOND_MASTER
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


def test_each_integral_parameter_reaches_its_own_setting():
    """integral.* to IntegralSettings field by field, with values no default shares (a swapped
    or dropped name would give another joint's authority or the default time)."""
    settings = integral_settings_from(default_values(**{
        "integral.enabled": False, "integral.authority.knee": 2.5,
        "integral.authority.ankle": 0.4, "integral.time": 2.0, "integral.leak_time": 45.0}))
    assert settings == IntegralSettings(enabled=False, authority=(2.5, 0.4), integral_time=2.0,
                                        leak_time=45.0)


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
    assert joint_values(["ankle"], [0.7], [0.0], [0.0], 1.0) is None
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
    config = ControllerConfig.from_values(default_values(mode="hold"))
    small = ControllerRuntime(config, SUBJECT2, {"knee": 12.0, "ankle": 7.0})
    assert small.start_line() == ("patient subject2 (65 kg, 1.7 m, right leg), mode hold, "
                                  "500 Hz, torque limits knee 12 / ankle 7 N·m")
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
    saturated = 0
    for _ in range(round(1.5 / DT)):
        rt.offer_slave(t, t, q, (0.0, 0.0), (0.0, 0.0), t)
        out = rt.tick(t, t, False).safety
        saturated += bool(out.limited[0] & out.limited[0].SATURATED)
        t += DT
    torque = rt.torque_status()
    assert torque.value_map()["knee_saturated_ticks"] == str(saturated)
    assert torque.level == Level.WARN
    first, *checks = torque.message.split("; ")
    assert first in ("saturated: knee", "saturated: knee, ankle")
    assert checks == [c.message() for c in holding_feasible(rt.leg, q, HEAVY.limits, (1.0, 0.5))]
    assert int(torque.value_map()["knee_saturated_ticks"]) > 100  # counted tick by tick
    assert torque.value_map()["knee_limit"] == "1.00"


def test_the_gravity_model_is_compared_only_at_rest_with_full_torque():
    rig = Rig(mode="gravity")
    before = rig.rt.model_status()
    assert (before.level, before.message) == (
        Level.OK, "no rest long enough yet to compare the gravity model")
    rig.run(3.0)  # at rest, full torque, inside the soft limits; the motors report 0 N·m
    model = rig.rt.model_status()
    assert model.name == MODEL_STATUS
    assert model.message == rig.rt.gravity_check.verdict().message()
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
    assert values[ControlKey.MASTER_STALE] == "false"  # nothing to be stale yet
    assert rig.control().level == Level.OK
    # never heard: a finite age (1e9 s), not inf, which a diagnostics reader would refuse
    assert values[ControlKey.MASTER_AGE_MS] == values[ControlKey.SLAVE_AGE_MS] == \
        "1000000000000.0"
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


def test_a_normal_run_reads_ok_in_every_row():
    rig = Rig()
    rig.run(2.5, master=POSE)
    values = rig.control().value_map()
    assert values[ControlKey.DRIVER] == "ok" and values[ControlKey.MASTER_REFUSED_BECAUSE] == "-"
    assert values[ControlKey.MASTER_REFUSED] == values[ControlKey.SLAVE_REFUSED_STAMPS] == "0"
    # the master sample's age over the last second: every tick of it at 500 Hz
    assert int(values[ControlKey.MASTER_AGE_AT_USE_TICKS]) in (500, 501)
    torque = rig.rt.torque_status().value_map()
    assert (torque["knee_saturated_ticks"], torque["ankle_saturated_ticks"]) == ("0", "0")
    out = rig.rt.last_output
    assert out.torque[0] != 0.0 and (torque["knee_torque"], torque["ankle_torque"]) == (
        f"{out.torque[0]:.3f}", f"{out.torque[1]:.3f}")
    record = rig.rt.torque_status()
    checks = holding_feasible(rig.rt.leg, POSE, SUBJECT2.limits, rig.rt.safety.torque_limits)
    assert record.level == Level.OK
    assert record.message == "; ".join(check.message() for check in checks)  # both joints


def walk_master(rig, period, amplitude, seconds=8.0):
    """A regular master gait (a knee sine about 40°) for `seconds`, the slave at POSE; the
    master's last pose."""
    for _ in range(round(seconds / DT)):
        phase = 2 * math.pi * (rig.t - 100.0) / period
        q = (math.radians(40.0) + amplitude * math.sin(phase), 0.0)
        qd = (amplitude * 2 * math.pi / period * math.cos(phase), 0.0)
        rig.rt.offer_slave(rig.t, rig.t, POSE, (0.0, 0.0), (0.0, 0.0), rig.t)
        rig.rt.offer_master(rig.t, rig.t, q, qd, rig.t)
        rig.rt.tick(rig.t, rig.t, False)
        rig.t += DT
    return q


def test_a_regular_master_gait_reads_regular_with_its_period():
    rig = Rig(mode="mirror_gait")
    period, amplitude = 1.2, math.radians(20.0)
    walk_master(rig, period, amplitude)
    values = rig.control().value_map()
    assert (values[ControlKey.GAIT_REGULAR], values[ControlKey.GAIT_IRREGULAR_BECAUSE]) == (
        "true", "-")
    assert float(values[ControlKey.GAIT_PERIOD_S]) == pytest.approx(period, abs=0.01)
    assert float(values[ControlKey.GAIT_AMPLITUDE_DEG]) > 10.0


def test_the_gravity_model_that_matches_the_motors_is_ok():
    rig = Rig(mode="gravity")
    effort = rig.rt.leg.gravity_torque(*POSE)
    for _ in range(round(3.0 / DT)):
        rig.rt.offer_slave(rig.t, rig.t, POSE, (0.0, 0.0), effort, rig.t)
        rig.rt.tick(rig.t, rig.t, False)
        rig.t += DT
    model = rig.rt.model_status()
    assert model.level == Level.OK and model.name == MODEL_STATUS


def test_the_torque_record_reads_the_pose_the_mode_holds():
    """Tracking modes: the master's pose (where the leg is taken); others: the slave's."""
    config = ControllerConfig.from_values(default_values(mode="follow"))
    follow = ControllerRuntime(config, HEAVY, {"knee": 4.0, "ankle": 2.0})
    master, slave = (math.radians(70.0), 0.0), (math.radians(5.0), 0.0)
    follow.offer_master(100.0, 100.0, master, (0.0, 0.0), 100.0)
    follow.offer_slave(100.0, 100.0, slave, (0.0, 0.0), (0.0, 0.0), 100.0)
    follow.tick(100.0, 100.0, False)  # follow from here on (the mode takes effect at a tick)
    expected = holding_feasible(follow.leg, master, HEAVY.limits, follow.safety.torque_limits)
    assert not all(c.ok for c in expected)
    checks = follow.torque_status().message.split("; ")[-2:]  # after a saturation line
    assert checks == [c.message() for c in expected]
    hold = ControllerRuntime(ControllerConfig.from_values(default_values(mode="hold")), HEAVY,
                             {"knee": 4.0, "ankle": 2.0})
    assert hold.torque_status().message == "no reference"  # neither pose yet
    hold.offer_slave(100.0, 100.0, slave, (0.0, 0.0), (0.0, 0.0), 100.0)
    hold.offer_master(100.0, 100.0, master, (0.0, 0.0), 100.0)
    hold.tick(100.0, 100.0, False)
    assert hold.torque_status().message.split("; ")[-2:] == [c.message() for c in holding_feasible(
        hold.leg, slave, HEAVY.limits, hold.safety.torque_limits)]


def test_a_pose_the_motors_cannot_hold_is_a_warning_before_any_torque():
    rt = ControllerRuntime(ControllerConfig.from_values(default_values(mode="hold")), HEAVY,
                           {"knee": 4.0, "ankle": 2.0})
    q = (math.radians(70.0), 0.0)
    rt.offer_slave(100.0, 100.0, q, (0.0, 0.0), (0.0, 0.0), 100.0)
    record = rt.torque_status()  # no tick yet: nothing saturated, the pose alone warns
    assert record.level == Level.WARN
    assert record.message == "; ".join(c.message() for c in holding_feasible(
        rt.leg, q, HEAVY.limits, (4.0, 2.0)))


def test_one_refused_master_sample_is_one_log_line_at_once():
    rig = Rig()
    rig.run(2.5, master=POSE)
    rig.take_lines()
    assert rig.rt.offer_master(rig.t, rig.t, (math.nan, 0.0), (0.0, 0.0), rig.t) == "not finite"
    assert [level for level, _ in rig.take_lines()] == ["warning"]


def test_a_second_publisher_is_the_reason_between_two_checks():
    rig, _graph = second_master_rig()
    rig.rt.offer_master(rig.t, rig.t, POSE, (0.0, 0.0), rig.t)  # counted now
    rig.t += DT  # before the next count
    why = rig.rt.offer_master(rig.t, rig.t, POSE, (0.0, 0.0), rig.t)
    assert why == SECOND_MASTER
    assert rig.rt.master_input.reason == why
    assert rig.control().value_map()[ControlKey.MASTER_REFUSED_BECAUSE] == why


def test_a_driver_status_without_a_state_is_no_torque_with_no_state_to_name():
    rig = Rig()
    rig.rt.driver_status("?", {})
    assert (rig.rt.driver_ok, rig.rt.driver_detail) == (False, "")


def test_the_control_record_of_a_normal_run_row_by_row():
    rig = Rig()
    rig.run(2.5, master=POSE)
    values = rig.control().value_map()
    kp = ", ".join(f"{v:.3g}" for v in rig.rt.controller.applied_kp)
    defaults = default_values()
    assert kp == f"{defaults['gains.knee.kp']:.3g}, {defaults['gains.ankle.kp']:.3g}"
    kd = f"{defaults['gains.knee.kd']:.3g}, {defaults['gains.ankle.kd']:.3g}"
    assert (values[ControlKey.APPLIED_KP], values[ControlKey.APPLIED_KD]) == (kp, kd)
    assert (values[ControlKey.MODE], values[ControlKey.REQUESTED_MODE]) == ("follow", "follow")
    assert values[ControlKey.PERIOD_ESTIMATE_MS] == "2.00"
    assert values[ControlKey.MAX_PERIOD_MS] == "2.00"
    assert values[ControlKey.RATE_HZ] in ("500", "501")  # the ticks of the last second
    assert (values[ControlKey.FAULTS], values[ControlKey.WARNINGS]) == ("none", "none")
    assert values[ControlKey.MASTER_PUBLISHERS] == "1"


def test_the_longest_period_is_the_last_seconds():
    rig = Rig()
    rig.run(0.5, master=POSE)
    rig.t += 0.05  # a 52 ms gap between two ticks
    rig.run(0.5, master=POSE)
    assert rig.control().value_map()[ControlKey.MAX_PERIOD_MS] == "52.00"
    rig.run(1.0, master=POSE)  # the gap is more than a second ago
    assert rig.control().value_map()[ControlKey.MAX_PERIOD_MS] == "2.00"


def test_the_faults_and_warnings_rows_name_them():
    rig = Rig(mode="hold")
    rig.run(1.5)
    rig.run(0.06, q=None)  # slave stale
    assert rig.control().value_map()[ControlKey.WARNINGS] == "STATE_TIMEOUT"
    rig.rt.core.latch(Fault.STATE_SOURCE)
    rig.run(0.01)
    assert rig.control().value_map()[ControlKey.FAULTS] == "STATE_SOURCE"


def test_the_publishers_row_counts_the_master_topic():
    graph = Graph()
    graph.names[MASTER_TOPIC] = ["master_leg", "rosbag2_player"]
    rig = Rig(graph)
    assert rig.control().value_map()[ControlKey.MASTER_PUBLISHERS] == "2"


def test_the_master_age_at_use_rows_are_in_ms():
    rig = Rig()
    rt = rig.rt
    rt.offer_slave(rig.t, rig.t, POSE, (0.0, 0.0), (0.0, 0.0), rig.t)
    rt.offer_master(rig.t, rig.t, POSE, (0.0, 0.0), rig.t - 0.03)
    for i in range(10):
        rt.tick(rig.t + i * DT, rig.t, False)
    values = rt.control_status(rig.t + 9 * DT).value_map()
    assert [values[k] for k in ControlKey.MASTER_AGE_AT_USE] == ["30.00"] * 3


def test_a_gait_that_stops_is_named_by_how_long_since_the_last_crossing():
    rig = Rig(mode="mirror_gait")
    period, amplitude = 1.2, math.radians(20.0)
    q = walk_master(rig, period, amplitude)
    rig.run(2.0, master=q)  # the master stops where it was
    status = rig.control()
    assert status.level == Level.WARN
    assert status.message.startswith("master gait not regular (no knee crossing for ")
    assert status.message.endswith("): hold")


def test_a_second_slave_publisher_is_latched_and_logged_once():
    graph = Graph()
    rig = Rig(graph, mode="hold")
    rig.run(1.5)
    graph.names[SLAVE_TOPIC] = ["can_driver", "rosbag2_player"]
    for _ in range(3):  # three counts, the second publisher still there
        rig.t += SOURCE_CHECK_PERIOD
        rig.run(0.002)
    latched = (f"FAULT STATE_SOURCE: 2 publishers on {SLAVE_TOPIC}: can_driver, rosbag2_player "
               "(a second node or a bag replay): which one is the leg is not known: zero torque "
               "(category 0), latched until ~/reset")
    assert [m for _, m in rig.lines].count(latched) == 1  # not again at every count


def test_a_master_no_longer_heard_is_no_age_at_use():
    rig = Rig()
    rig.run(2.5, master=POSE)
    assert int(rig.control().value_map()[ControlKey.MASTER_AGE_AT_USE_TICKS]) >= 500
    rig.run(1.5)  # the master stops: its last sample is stale, not used
    assert rig.control().value_map()[ControlKey.MASTER_AGE_AT_USE_TICKS] == "0"


def _at_rest(rig: Rig, q, seconds: float = 3.0, effort=(0.0, 0.0)) -> None:
    for _ in range(round(seconds / DT)):
        rig.rt.offer_slave(rig.t, rig.t, q, (0.0, 0.0), effort, rig.t)
        rig.rt.tick(rig.t, rig.t, False)
        rig.t += DT


def test_the_gravity_model_is_not_compared_beyond_a_soft_limit():
    rig = Rig(mode="gravity")
    lower = rig.rt.safety.joints[0].soft.soft_lower
    _at_rest(rig, (lower - 0.02, 0.0))  # the soft law carries part of the leg there
    assert rig.rt.gravity_check.verdict() is None
    assert rig.rt.model_status().message.startswith("no rest long enough")


def test_the_gravity_model_is_not_compared_without_torque():
    rig = Rig(mode="off")
    _at_rest(rig, POSE)
    assert rig.rt.gravity_check.verdict() is None


def test_the_gravity_models_rest_is_timed_by_the_ticks():
    rig = Rig(mode="gravity")
    _at_rest(rig, POSE, seconds=3.0)
    still = float(rig.rt.model_status().value_map()["still_s"])
    assert 1.0 < still <= 3.0


def test_the_slave_samples_are_timed_by_their_stamps_not_their_arrival():
    """The estimate differentiates the measured samples at the times they were measured: the
    same stamped samples arriving with jitter give the same estimate."""
    def estimate(jitter: float) -> tuple[float, float]:
        rig = Rig()
        out = None
        for i in range(200):
            stamp = 100.0 + i * DT
            q = (0.7 + 0.1 * math.sin(4.0 * stamp), -0.1 * math.cos(3.0 * stamp))
            qd = (0.4 * math.cos(4.0 * stamp), 0.3 * math.sin(3.0 * stamp))
            now = stamp + (jitter if i % 2 else 0.0)
            assert rig.rt.offer_slave(now, now, q, qd, (2.0 * q[0], q[1]), stamp)
            out = rig.rt.participation_estimate()
        return out

    steady = estimate(0.0)
    assert steady is not None and estimate(0.0009) == pytest.approx(steady, abs=1e-9)


def test_a_second_master_counted_at_a_slave_sample_is_the_reason_at_once():
    rig, _graph = second_master_rig()
    assert rig.rt.offer_slave(rig.t, rig.t, POSE, (0.0, 0.0), (0.0, 0.0), rig.t)  # counted here
    assert rig.rt.master_input.refusing(rig.t) and rig.rt.master_input.reason == SECOND_MASTER


def test_the_runtime_runs_on_its_config_not_the_defaults():
    rig = Rig(**{"gains.knee.kp": 12.0, "ramp_time": 0.7, "stop_time": 2.5,
                 "assist.forgetting_time": 5.0})
    rt = rig.rt
    assert rt.controller.gains.kp[0] == 12.0
    assert rt.safety.config.ramp_time == 0.7
    assert rt.core.settings.stop_time == 2.5
    assert rt.core.assist.settings.forgetting_time == 5.0


def test_a_master_reference_past_the_range_is_clipped_into_it():
    """Inside master_check's range margin the sample is taken, the reference is not."""
    top = SUBJECT2.limits["knee"].max_position
    past = Rig().run(2.5, q=(top - 0.05, 0.0), master=(top + 0.05, 0.0))[-1]
    at = Rig().run(2.5, q=(top - 0.05, 0.0), master=(top, 0.0))[-1]
    assert past.mode == at.mode == Mode.FOLLOW
    assert past.torque == pytest.approx(at.torque)  # pulled to the range's end, not past it


def test_by_default_the_slave_state_is_a_topic_checked_for_a_second_publisher():
    graph = Graph()
    config = ControllerConfig.from_values(default_values(mode="hold"))
    rt = ControllerRuntime(config, SUBJECT2, MOTOR_LIMITS, graph=graph)
    graph.names[SLAVE_TOPIC] = ["can_driver", "rosbag2_player"]
    rt.check_sources(100.0)
    assert rt.safety.faults == Fault.STATE_SOURCE


def test_a_slower_loop_caps_the_soft_limits_damping_for_its_period():
    fast = ControllerRuntime(ControllerConfig.from_values(default_values()), SUBJECT2,
                             MOTOR_LIMITS)
    slow = ControllerRuntime(ControllerConfig.from_values(default_values(rate_hz=100.0)),
                             SUBJECT2, MOTOR_LIMITS)
    assert slow.model.period == 0.01 and slow.config.settings.period == 0.01
    assert [j.soft for j in slow.safety.joints] != [j.soft for j in fast.safety.joints]


def test_the_master_checks_are_the_configured_ones():
    rig = Rig(**{"master_check.max_velocity": 5.0, "master_check.max_acceleration": 50.0,
                 "master_check.range_margin": 0.1, "master_check.stamp_tolerance": 0.2})
    bounds = rig.rt.master_input.bounds
    assert (bounds.max_velocity, bounds.max_acceleration, bounds.range_margin,
            bounds.stamp_tolerance) == (5.0, 50.0, 0.1, 0.2)
    knee = SUBJECT2.limits["knee"]
    assert bounds.ranges[0] == (knee.min_position, knee.max_position)
    assert rig.rt.master_input.hold_off == rig.config.safety.master_timeout


def test_at_the_slowest_rate_the_age_window_still_holds_a_second_of_ticks():
    rig = Rig(rate_hz=10.0)
    rt = rig.rt
    for i in range(30):  # 3 s at 10 Hz, a stamped master sample each tick
        t = 100.0 + i * 0.1
        rt.offer_slave(t, t, POSE, (0.0, 0.0), (0.0, 0.0), t)
        rt.offer_master(t, t, POSE, (0.0, 0.0), t)
        rt.tick(t, t, False)
    values = rt.control_status(t).value_map()
    assert values[ControlKey.MASTER_AGE_AT_USE_TICKS] in ("10", "11")
    assert values[ControlKey.PERIOD_ESTIMATE_MS] == "100.00"  # in ms


#: A value other than its default for every parameter the config carries.
SET = {"gravity_fraction": 0.8, "feedforward": False, "fallback_mode": "gravity",
       "master_timeout": 0.2, "state_timeout": 0.04, "slew_rate": 90.0, "ramp_time": 1.5,
       "engage_time": 2.5, "tracking_time": 0.6, "state_lost_time": 1.2, "stop_time": 2.0,
       "participation.filter_tau": 0.03, "mirror_gait.min_period": 1.1,
       "mirror_gait.max_period": 9.0, "mirror_gait.tolerance": 0.15,
       "mirror_gait.min_amplitude": 0.1, "mirror_gait.periods": 4, "gains.knee.kp": 30.0,
       "gains.knee.kd": 4.0, "gains.ankle.kp": 8.0, "gains.ankle.kd": 0.5,
       "tracking_bound.knee": 0.3, "tracking_bound.ankle": 0.2, "stop_damping.knee": 10.0,
       "stop_damping.ankle": 2.0, "mode": "hold"}


def test_every_parameter_reaches_the_config():
    config = ControllerConfig.from_values(default_values(**SET))
    assert (config.mode, config.fallback_mode) == (Mode.HOLD, Mode.GRAVITY)
    g = config.gains
    assert (g.kp, g.kd, g.feedforward, g.gravity_fraction) == ((30.0, 8.0), (4.0, 0.5), False,
                                                               0.8)
    s = config.safety
    assert (s.slew_rate, s.ramp_time, s.tracking_bound, s.tracking_time, s.master_timeout,
            s.state_timeout) == (90.0, 1.5, (0.3, 0.2), 0.6, 0.2, 0.04)
    c = config.settings
    assert (c.period, c.fallback_mode, c.engage_time, c.state_lost_time, c.stop_time,
            c.stop_damping) == (0.002, Mode.GRAVITY, 2.5, 1.2, 2.0, (10.0, 2.0))
    gait = c.gait
    assert (gait.min_period, gait.max_period, gait.tolerance, gait.min_amplitude,
            gait.periods) == (1.1, 9.0, 0.15, 0.1, 4)
    assert config.filter_tau == 0.03 and config.values["gains.knee.kp"] == 30.0
    assert ControllerConfig.from_values(default_values()).gains.feedforward is True
    rt = ControllerRuntime(config, SUBJECT2, MOTOR_LIMITS)
    assert rt.participation.filter_tau == 0.03
    assert rt.controller.gains == g


def test_a_damping_change_checks_the_integrals_time_again():
    """The integral's stable time depends on kd: a run-time kd change warns as an integral
    change does."""
    rig = Rig()
    rig.take_lines()
    rig.rt.apply_change({"gains.knee.kd": 0.0})
    warnings = [m for level, m in rig.take_lines() if level == "warning"]
    assert any(m.startswith("integral.time ") and "gains.knee.kd 0 " in m for m in warnings)
