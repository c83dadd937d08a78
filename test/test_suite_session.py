"""The whole simulated exoskeleton end to end: four processes, real DDS, CAN over udp_multicast.

master_leg → /master/joint_states → exo_controller → /slave/joint_commands → can_driver ⇄ CAN
(python-can udp_multicast) ⇄ sim_plant, and can_driver → /slave/joint_states → exo_controller.
The probe (this process) records every joint topic and /diagnostics, and plays the master leg
itself where a test needs a reference master_leg cannot give: beyond the range, NaN, or a
"therapist" reference that holds the leg where it is (/sim/joint_states) and then guides it to
the exercise's start pose, so that torque returning after a fault never meets a stale reference.

Rates are modest (plant 500 Hz, driver and controller 250 Hz, master 100 Hz) and the watchdogs
generous (state, master, reply and command timeouts 0.5 s, tracking_time 1 s), and the
controller's torque ramp short (0.3 s: a leg dropped by a stall is caught before it swings out
of range); the exact timings are unit-tested in test_safety_layer.py and test_canbus_driver.py.
The shared 2-core host still freezes now and then for 0.1–1 s (a plain sleeping process sees it,
whatever its nice value), which the safety layer rightly turns into faults, so a test that
fails while the host stalled runs once more (`stall_tolerant`). The controller's status
history is written to control_history.txt next to the node logs.
"""

import functools
import math
import threading
import time
from typing import NamedTuple

import numpy as np
import pytest
import rosproc
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rosproc import PATIENTS, NodeProcess, Probe, fresh_domain, fresh_group, needs_netns, wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from exo_ros.calibration import load_device_file
from exo_ros.device import config_path
from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.qos import ESTOP_QOS, STATE_QOS
from exo_ros.patient import load_patient_file
from exo_ros.safety import SafetyLayer

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow, needs_netns]

PATIENT_FILE = PATIENTS / "subject2_65kg_170cm.yaml"
PATIENT = load_patient_file(PATIENT_FILE)
LEG = PATIENT.joint_space_leg()
DEVICE = load_device_file(config_path("exoskeleton.yaml"))
#: min(patient max_effort, device torque_limit) per joint, N·m: (15, 15) for subject2.
TORQUE_LIMIT = tuple(min(PATIENT.limits[j].max_effort, DEVICE.torque_limits()[j])
                     for j in JOINT_NAMES)
KNEE = PATIENT.limits["knee"]  # 0 .. 2.0944 rad (120°)
KNEE_SOFT_MAX = SafetyLayer.for_patient(
    PATIENT, [DEVICE.torque_limits()[j] for j in JOINT_NAMES]).joints[0].soft.soft_upper
HOME = (math.radians(45.0), 0.0)  # the exercise's start pose
REST = (math.radians(90.0), math.radians(-35.0))  # seated, relaxed: knee hanging, foot down
RAMP = 2.0  # the exercise's ramp_s
MASTER_TIMEOUT = 0.5  # s, exo_controller's (generous: the probe streams from Python)
STATE_LOST_TIME = 10.0  # s, exo_controller's: longer than any gap a test makes on purpose
STOP_TIME = 2.0  # s, exo_controller's longest controlled stop
KP_KNEE = 40.0  # exo_controller's default knee stiffness, N·m/rad
DEG = math.radians(1.0)
#: The session's watchdogs, s (Session._start): exo_controller's master and state timeouts,
#: can_driver's reply and command timeouts.
WATCHDOGS = {"master_timeout": MASTER_TIMEOUT, "state_timeout": 0.5, "reply_timeout": 0.5,
             "command_timeout": 0.5}
#: A gap at least this long (s) in what the always-publishing nodes send is a host stall that
#: can trip a watchdog: the shortest of them. Only such a stall excuses a failure (rerun once).
STALL = min(WATCHDOGS.values())
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
CONTROL = "exo_controller: control"


class Sample(NamedTuple):
    """One JointState, by joint name (NaN where a joint is missing)."""

    t: float  # arrival, time.monotonic()
    stamp: float  # header stamp, s
    position: tuple[float, float]
    velocity: tuple[float, float]
    effort: tuple[float, float]
    complete: bool  # both joints present


class Recorder:
    """Compact records of the joint topics (whole 500 Hz messages would cost ~0.5 GB)."""

    TOPICS = ("/master/joint_states", "/slave/joint_states", "/slave/joint_commands",
              "/sim/joint_states")

    def __init__(self, probe):
        self._lock = threading.Lock()
        self.data = {topic: [] for topic in self.TOPICS}
        self.nonfinite_efforts = 0  # effort values of /slave/joint_commands that were not finite
        for topic in self.TOPICS:
            probe.node.create_subscription(JointState, topic, self._callback(topic), STATE_QOS)

    def _callback(self, topic):
        store = self.data[topic]
        commands = topic == "/slave/joint_commands"

        def record(msg):
            t = time.monotonic()
            pos, vel, eff = [math.nan] * 2, [math.nan] * 2, [math.nan] * 2
            seen = 0
            for i, name in enumerate(msg.name):
                if name not in JOINT_NAMES:
                    continue
                j = JOINT_NAMES.index(name)
                seen |= 1 << j
                for values_, out in ((msg.position, pos), (msg.velocity, vel),
                                     (msg.effort, eff)):
                    if i < len(values_):
                        out[j] = values_[i]
            if commands:
                self.nonfinite_efforts += sum(not math.isfinite(v) for v in msg.effort)
            sample = Sample(t, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                            (pos[0], pos[1]), (vel[0], vel[1]), (eff[0], eff[1]), seen == 3)
            with self._lock:
                store.append(sample)

        return record

    def since(self, topic, t, until=math.inf):
        with self._lock:
            items = self.data[topic]
            k = len(items)
            while k > 0 and items[k - 1].t > t:  # newest last: walk back to t
                k -= 1
            return [s for s in items[k:] if s.t <= until]


class Streamer:
    """Publishes make(elapsed s) from a background thread at ~`rate` Hz until stop()."""

    def __init__(self, publisher, make, rate=200.0, owner=None):
        """`owner`: the node that made `publisher` and destroys it at stop() (a publisher
        that outlives its stream is a second master to exo_controller)."""
        self._pub, self._make, self._period = publisher, make, 1.0 / rate
        self._owner = owner
        self._stop = threading.Event()
        self.started = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            self._pub.publish(self._make(time.monotonic() - self.started))
            time.sleep(self._period)

    def stop(self):
        self._stop.set()
        self._thread.join(2)
        if self._owner is not None:
            self._owner.destroy_publisher(self._pub)
            self._owner = None


def blend(start, end, duration, t):
    """Cosine blend start → end over `duration` s: (position, velocity) per joint."""
    if t >= duration:
        return tuple(end), (0.0, 0.0)
    w = math.pi / duration
    s, ds = 0.5 - 0.5 * math.cos(w * t), 0.5 * w * math.sin(w * t)
    return (tuple(a + (b - a) * s for a, b in zip(start, end, strict=True)),
            tuple((b - a) * ds for a, b in zip(start, end, strict=True)))


def values(status):
    return {kv.key: kv.value for kv in status.values}


def deg(pose):
    return None if pose is None else tuple(round(math.degrees(v), 1) for v in pose)


class Therapist:
    """A master reference played by the probe: the leg's pose when taken (`hold_here`), held
    still, then blended to HOME (`home`). Torque coming back after a fault so meets no tracking
    error, and the leg ends where the exercise starts. (A reference that followed the live pose
    would be a delayed positive feedback: unstable as soon as the host stalls.)"""

    #: The pose taken is clipped into this box (knee, ankle), rad: inside the soft limits.
    BOX = ((math.radians(10.0), math.radians(110.0)), (math.radians(-35.0), math.radians(15.0)))

    def __init__(self, session):
        self.s = session
        self._from = self._to = HOME
        self._moved_at = math.inf
        self.hold_here()
        self._stream = session.stream_master(self._profile)

    def _profile(self, t):
        if self._moved_at == math.inf:
            return self._from, (0.0, 0.0)
        return blend(self._from, self._to, 2.0, time.monotonic() - self._moved_at)

    def hold_here(self):
        """Hold the leg's present (true) pose, clipped into BOX."""
        pose = self.s.true_pose() or HOME
        self._from = self._to = tuple(min(max(q, lo), hi)
                                      for q, (lo, hi) in zip(pose, self.BOX, strict=True))
        self._moved_at = math.inf

    def home(self, to=HOME, tol=5 * DEG, timeout=8.0):
        """Bring the leg to `to` (default HOME) and wait until it is there."""
        self._from, self._to, self._moved_at = self._to, to, time.monotonic()
        try:
            wait_for(lambda: self.s.near(to, tol), timeout, f"the leg at {deg(to)}")
        except pytest.fail.Exception:
            st = self.s.control(time.monotonic() - 0.3)
            pytest.fail(f"timed out after {timeout:g} s waiting for the leg at {deg(to)}: it "
                        f"is at {deg(self.s.pose())}; exo_controller: {st and st.message}")

    def stop(self):
        self._stream.stop()


class Session:
    """The four processes, the probe and its recorder, and helpers to drive and read them."""

    def __init__(self, log_dir):
        self.plant = self.driver = self.controller = self.master = self.probe = None
        self.log_dir = log_dir
        try:
            self._start(log_dir)
        except BaseException:
            self.close()
            raise

    def _start(self, log_dir):
        self.domain = fresh_domain()
        patient = ["-p", f"patient_file:={PATIENT_FILE}"]
        bus = ["-p", "bus.interface:=udp_multicast", "-p", f"bus.channel:={fresh_group()}",
               *patient]
        self.probe = Probe(self.domain)
        self.rec = Recorder(self.probe)
        self.probe.subscribe("/diagnostics", DiagnosticArray)
        self.estop_pub = self.probe.publisher("/estop", Bool, ESTOP_QOS)
        self.estop_pub.publish(Bool(data=False))
        self.master_args = [*patient, "-p", "exercise:=knee_sine_20deg_0p5hz",
                            "-p", "start_delay:=1.0", "-p", "rate_hz:=100.0"]
        self.exercise_start = math.nan  # stamp (s) at which the exercise's ramp begins
        self._masters = 0
        # The plant starts at its default pose: knee hanging, the foot at its passive stop.
        self.plant = NodeProcess("exo_ros.nodes.sim_plant", [*bus, "-p", "rate_hz:=500.0"],
                                 self.domain, log_dir)
        wait_for(lambda: self.rec.since("/sim/joint_states", 0.0), 60,
                 lambda: "/sim/joint_states\n" + self.plant.log())
        since = time.monotonic()
        self.driver = NodeProcess("exo_ros.nodes.can_driver", [
            *bus, "-p", "rate_hz:=250.0", "-p", "reply_timeout:=0.5",
            "-p", "command_timeout:=0.5", "-p", "diagnostics_rate_hz:=10.0"], self.domain,
            log_dir)
        wait_for(lambda: self.complete_slave(since), 60,
                 lambda: "/slave/joint_states from the driver\n" + self.driver.log())
        # The controller comes up following a therapist reference that lifts the leg from
        # hanging to the exercise's start pose; master_leg then starts there.
        therapist = self.therapist()
        try:
            self.controller = NodeProcess("exo_ros.nodes.exo_controller", [
                *patient, "-p", "rate_hz:=250.0", "-p", "state_timeout:=0.5",
                "-p", f"master_timeout:={MASTER_TIMEOUT}", "-p", "tracking_time:=1.0",
                "-p", "ramp_time:=0.3", "-p", "diagnostics_rate_hz:=20.0",
                # Stale slave data latches only past state_lost_time: the stale-data test
                # keeps it stale for seconds to show it is not latched (the latch itself is
                # unit-tested in test_control_tick.py).
                "-p", f"state_lost_time:={STATE_LOST_TIME}",
                "-p", f"stop_time:={STOP_TIME}"], self.domain, log_dir)
            self.wait_control(lambda st: values(st)["mode"] == "follow"
                              and values(st)["ramp"] == "1.00", 60, "exo_controller following")
            therapist.home()
        finally:
            therapist.stop()
        self.assert_healthy("after start-up")
        self.start_master()

    # ----- processes ------------------------------------------------------------------------

    def start_master(self):
        """Start master_leg; `exercise_start` is the stamp at which the exercise ramps in."""
        since = time.monotonic()
        self._masters += 1
        self.master = NodeProcess("exo_ros.nodes.master_leg", self.master_args, self.domain,
                                  self.log_dir, name=f"master_leg_{self._masters}")

        def start_ns():
            for st in self.statuses("master_leg", since):
                if "trajectory_start_ns" in values(st):
                    return int(values(st)["trajectory_start_ns"])
            return None

        ns = wait_for(start_ns, 60, lambda: "master_leg's diagnostics\n" + self.master.log())
        self.exercise_start = ns * 1e-9 + 1.0  # + start_delay

    def stop_master(self):
        if self.master is not None and self.master.running():
            assert self.master.stop() == 0, self.master.log()

    def close(self):
        if self.probe is not None:
            self.write_history(self.log_dir / "control_history.txt")
        for proc in (self.master, self.controller, self.driver, self.plant):
            if proc is not None:
                proc.stop()
        if self.probe is not None:
            self.probe.close()

    def write_history(self, path):
        """Every change of exo_controller's status, with the slave pose: for a failure's story."""
        lines, last = [], None
        with self.probe._lock:
            arrays = list(self.probe.messages.get("/diagnostics", []))
        for t, arr in arrays:
            for st in arr.status:
                if st.name != CONTROL:
                    continue
                v = values(st)
                key = (st.message, v["warnings"], v["faults"])
                if key != last:
                    states = self.complete_slave(t - 0.1, t)
                    pose = deg(states[-1].position) if states else None
                    lines.append(f"{t:.2f} {st.message} | warnings {v['warnings']} ramp "
                                 f"{v['ramp']} max_period {v['max_period_ms']} ms | {pose}")
                    last = key
        path.write_text("\n".join(lines) + "\n")

    # ----- reading --------------------------------------------------------------------------

    def now_stamp(self):
        return self.probe.node.get_clock().now().nanoseconds * 1e-9

    def complete_slave(self, since, until=math.inf):
        return [s for s in self.rec.since("/slave/joint_states", since, until) if s.complete]

    def commands(self, since, until=math.inf):
        return self.rec.since("/slave/joint_commands", since, until)

    def sim(self, since, until=math.inf):
        return self.rec.since("/sim/joint_states", since, until)

    def pose(self):
        """The slave's latest complete measured pose."""
        states = self.complete_slave(time.monotonic() - 0.5)
        return states[-1].position if states else None

    def true_pose(self):
        states = self.sim(time.monotonic() - 0.5)
        return states[-1].position if states else None

    def near(self, target, tol):
        pose = self.pose()
        return pose is not None and all(abs(p - q) < tol for p, q in zip(pose, target,
                                                                           strict=True))

    def statuses(self, name, since, until=math.inf):
        arrays = self.probe.received("/diagnostics", since)
        if until != math.inf:
            later = {id(arr) for arr in self.probe.received("/diagnostics", until)}
            arrays = [arr for arr in arrays if id(arr) not in later]
        return [st for arr in arrays for st in arr.status if st.name == name]

    def control(self, since):
        found = self.statuses(CONTROL, since)
        return found[-1] if found else None

    def wait_control(self, predicate, timeout, what):
        seen = []

        def check():
            st = self.control(time.monotonic() - 0.3)
            if st is not None:
                seen.append((st.level, st.message, values(st)["warnings"]))
            return st if st is not None and predicate(st) else None
        return wait_for(check, timeout, f"{what}; last statuses {seen[-3:]}\n"
                        + self.controller.log()[-2000:])

    def latest(self, name=CONTROL, timeout=3.0):
        """The latest status `name` of the last 0.3 s (waiting for one: the host stalls)."""
        def found():
            statuses = self.statuses(name, time.monotonic() - 0.3)
            return statuses[-1] if statuses else None
        return wait_for(found, timeout, f"a fresh {name!r} status")

    def driver_fault(self):
        return values(self.latest("can_driver: bus"))["fault"]

    def assert_healthy(self, when, torque=True):
        st = self.latest()
        assert st is not None and st.level != ERROR and values(st)["faults"] == "none", (
            f"exo_controller {when}: {st and st.message}\n{self.controller.log()[-2000:]}")
        recent = self.commands(time.monotonic() - 0.2)
        assert recent and (not torque or all(abs(c.effort[0]) > 0.5 for c in recent)), (
            f"no torque {when}")

    def worst_stall(self, since):
        """Longest silence (s) since `since` of what always flows: the controller's commands
        (250 Hz, faulted or not) and the plant's true state (100 Hz), as the probe saw it."""
        worst = 0.0
        for topic in ("/slave/joint_commands", "/sim/joint_states"):
            times = [since] + [x.t for x in self.rec.since(topic, since)] + [time.monotonic()]
            worst = max(worst, *np.diff(times))
        return float(worst)

    def knee_tracking(self, start, end):
        """(RMS error, min, max) of the slave knee vs the master's, stamps in [start, end] s."""
        master = [s for s in self.rec.since("/master/joint_states", 0.0)
                  if s.complete and start - 0.5 <= s.stamp <= end + 0.5]
        slave = [s for s in self.complete_slave(0.0) if start <= s.stamp <= end]
        assert len(master) > 100 and len(slave) > 100, (len(master), len(slave))
        mt = np.array([s.stamp for s in master])
        order = np.argsort(mt)
        ref = np.interp([s.stamp for s in slave], mt[order],
                        np.array([s.position[0] for s in master])[order])
        knee = np.array([s.position[0] for s in slave])
        return float(np.sqrt(np.mean((knee - ref) ** 2))), float(knee.min()), float(knee.max())

    # ----- driving --------------------------------------------------------------------------

    def set_fault(self, **fault):
        results = self.probe.set_parameters("sim_plant", **fault)
        assert all(r.successful for r in results), [r.reason for r in results]

    def stream_master(self, profile):
        """Play the master leg: profile(t) → (position, velocity); stop() the returned streamer."""
        def make(t):
            position, velocity = profile(t)
            msg = JointState()
            msg.header.stamp = self.probe.node.get_clock().now().to_msg()
            msg.name = list(JOINT_NAMES)
            msg.position = [float(v) for v in position]
            msg.velocity = [float(v) for v in velocity]
            return msg
        # Its own publisher, gone with the stream: exo_controller refuses a master topic
        # with two publishers (this one and master_leg).
        return Streamer(self.probe.publisher("/master/joint_states", JointState), make,
                        owner=self.probe.node)

    def therapist(self):
        """A probe-played master reference holding the leg where it is (see Therapist)."""
        return Therapist(self)

    def reset_controller(self, therapist, timeout=8.0):
        """~/reset once the leg is inside its range (a swinging knee may latch RANGE again)."""
        deadline = time.monotonic() + timeout
        first = None
        while True:
            wait_for(lambda: KNEE.min_position < (self.true_pose() or (-1.0,))[0]
                     < KNEE.max_position - 5 * DEG, 5.0, "the knee inside its range")
            therapist.hold_here()
            time.sleep(0.1)
            response = self.probe.call("/exo_controller/reset", Trigger)
            assert response.success, response.message
            first = first or response
            time.sleep(0.4)
            st = self.control(time.monotonic() - 0.15)
            if st is not None and values(st)["faults"] == "none":
                return first
            assert time.monotonic() < deadline, f"fault after ~/reset: {st and st.message}"

    def restore(self):
        """No e-stop, no plant fault, driver active without fault, controller holding HOME."""
        self.estop_pub.publish(Bool(data=False))
        self.set_fault(fault__knee__drop_replies=False, fault__ankle__drop_replies=False)
        if self.probe.lifecycle_state("can_driver") != "active" or \
                self.driver_fault() == "ESTOP":
            self.probe.lifecycle("can_driver", "deactivate")
            assert self.probe.lifecycle("can_driver", "activate")
        elif self.driver_fault() != "none":
            assert self.probe.call("/can_driver/reset", Trigger).success
        since = time.monotonic()
        wait_for(lambda: self.complete_slave(since), 5, "/slave/joint_states after restore")
        time.sleep(0.3)
        st = self.latest()
        recent = self.commands(time.monotonic() - 0.2)
        if (st is not None and values(st)["faults"] == "none" and st.level != ERROR
                and recent and all(abs(c.effort[0]) > 0.5 for c in recent)):
            return
        self.stop_master()
        therapist = self.therapist()
        try:
            time.sleep(0.2)
            since = time.monotonic()
            self.reset_controller(therapist)
            ramped_back(self, since)
            therapist.home()
        finally:
            therapist.stop()
        self.assert_healthy("after restore")

    def ensure_following(self, exercise_time):
        """master_leg running, and its exercise at least `exercise_time` s in."""
        if self.master is None or not self.master.running():
            self.restore()
            self.start_master()
        wait = self.exercise_start + exercise_time - self.now_stamp()
        if wait > 0:
            time.sleep(wait)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    s = Session(tmp_path_factory.mktemp("suite_session"))
    yield s
    s.close()


@pytest.fixture
def healthy(session):
    """Each fault test starts with nothing latched and the controller holding the leg."""
    session.restore()
    return session


@pytest.fixture
def following(session):
    """master_leg's exercise past its ramp and a settling second, plus a 4 s window."""
    session.ensure_following(RAMP + 1.0 + 4.0)
    return session


#: Watchdogs that a stall of one process trips, as the statuses name them (exo_controller's
#: warnings, can_driver's fault), and the streams whose silence shows that stall. The master
#: watchdog is left out: the tests stop the master reference on purpose.
TRIPPED_BY = {"STATE_TIMEOUT": ("/slave/joint_states",),
              "REPLY_TIMEOUT": ("/sim/joint_states", "/slave/joint_states")}


def tripped(s, since, until):
    """The TRIPPED_BY watchdogs that the statuses of [since, until] report."""
    names = {w for st in s.statuses(CONTROL, since, until)
             for w in values(st)["warnings"].split("|")}
    names |= {values(st)["fault"] for st in s.statuses("can_driver: bus", since, until)}
    return sorted(names & TRIPPED_BY.keys())


def host_stall(s, since, until):
    """(length, start, what) of the longest stall in [since, until] as the probe saw it: a
    freeze of the host (neither the controller's commands, 250 Hz faulted or not, nor the
    plant's true state arrived: "host"), or the silence of a tripped watchdog's input stream
    (a process or its DDS path stalled: the watchdog's name). A dead node silences only its
    own stream and trips nothing else."""
    times = [x.t for topic in ("/slave/joint_commands", "/sim/joint_states")
             for x in s.rec.since(topic, since, until)]
    best = (*rosproc.longest_gap(times, since, until), "host")
    for name in tripped(s, since, until):
        for topic in TRIPPED_BY[name]:
            gap = rosproc.longest_gap([x.t for x in s.rec.since(topic, since, until)], since,
                                      until)
            best = max(best, (*gap, f"{name} ({topic})"))
    return best


def stall_tolerant(test):
    """Run `test` once more (after restoring the suite) if it failed while the host stalled
    long enough to trip a watchdog.

    The shared machine freezes now and then (a sleeping process measures it, whatever its
    priority); a controller frozen beyond a watchdog is a real fault to the safety layer, so
    such a failure says nothing about the nodes. A rerun needs a stall (host_stall) of at least
    STALL (the session's watchdogs, 0.5 s) within the failure window, from the test's start to
    its failure: a shorter freeze cannot trip a watchdog, and that failure fails at once. Every
    rerun is reported (a RerunWarning and a line in the terminal summary), and a second
    failure fails with both stalls reported.
    """
    @functools.wraps(test)
    def run(**fixtures):
        s = next(v for k, v in fixtures.items() if k in ("session", "healthy", "following"))
        started = time.monotonic()
        try:
            return test(**fixtures)
        except (AssertionError, pytest.fail.Exception) as first:
            failed = time.monotonic()
            stall, at, kind = host_stall(s, started, failed)
            if stall < STALL:
                raise
            what = (str(first).splitlines() or [type(first).__name__])[0]
            rosproc.report_rerun(
                f"host stalled {1e3 * stall:.0f} ms ({kind}; ≥ the {STALL:g} s watchdogs) from "
                f"{at - started:.1f} s into a failed run of {failed - started:.1f} s: {what}")
        s.restore()
        if "following" in fixtures:
            s.ensure_following(RAMP + 1.0 + 4.0)
        started = time.monotonic()
        try:
            return test(**fixtures)
        except (AssertionError, pytest.fail.Exception) as second:
            again = host_stall(s, started, time.monotonic())[0]
            raise AssertionError(f"failed twice (host stalls {1e3 * stall:.0f} ms, then "
                                 f"{1e3 * again:.0f} ms)") from second
    return run


def assert_no_fault_between(s, t_from, t_to):
    seen = s.statuses(CONTROL, t_from, t_to)
    bad = [(st.level, st.message) for st in seen
           if values(st)["faults"] != "none" or st.level == ERROR]
    assert len(seen) > 5 and not bad, bad[:3]


def ramped_back(s, since, timeout=4.0):
    """Torque returns through the controller's ramp: 0 < ramp < 1 seen, then 1 with torque."""
    def done():
        ramps = [float(values(st)["ramp"]) for st in s.statuses(CONTROL, since)]
        return ramps and ramps[-1] == 1.0 and any(0.0 < r < 1.0 for r in ramps)
    wait_for(done, timeout, "torque ramping in again")
    s.assert_healthy("after the ramp", torque=False)


# ----- 1, 2: tracking ---------------------------------------------------------------------


@stall_tolerant
def test_slave_follows_knee_sine(following):
    """After the ramp the slave knee follows the master's ±20° sine within 5° RMS."""
    s = following
    t0, start = time.monotonic(), s.now_stamp()
    time.sleep(6.0)  # three periods
    rms, low, high = s.knee_tracking(start, s.now_stamp() - 0.1)
    print(f"knee RMS tracking error {math.degrees(rms):.2f}°, slave knee "
          f"{math.degrees(low):.1f}°..{math.degrees(high):.1f}°")
    assert_no_fault_between(s, t0, time.monotonic())
    assert rms < math.radians(5.0)
    assert low < math.radians(45.0 - 15.0) and high > math.radians(45.0 + 15.0)


@stall_tolerant
def test_gravity_compensation_reduces_tracking_error(following):
    """gravity_fraction 1 → 0 at run time makes the knee RMS error more than twice as large."""
    s = following
    end = s.now_stamp() - 0.1
    with_g, _, _ = s.knee_tracking(end - 4.0, end)
    results = s.probe.set_parameters("exo_controller", gravity_fraction=0.0)
    assert all(r.successful for r in results), [r.reason for r in results]
    try:
        time.sleep(3.0)
        t0, start = time.monotonic(), s.now_stamp()
        time.sleep(4.0)
        without_g, low, high = s.knee_tracking(start, s.now_stamp() - 0.1)
        print(f"knee RMS error with gravity compensation {math.degrees(with_g):.2f}°, without "
              f"{math.degrees(without_g):.2f}° (×{without_g / with_g:.1f}); slave knee "
              f"{math.degrees(low):.1f}°..{math.degrees(high):.1f}° without")
        assert_no_fault_between(s, t0, time.monotonic())
    finally:
        s.probe.set_parameters("exo_controller", gravity_fraction=1.0)
    assert without_g > 2.0 * with_g
    time.sleep(2.0)  # compensated again for whoever follows


# ----- 3: master watchdog -----------------------------------------------------------------


@stall_tolerant
def test_master_stale_falls_back_to_hold(following):
    """master_leg stopped → WARN "master data stale: hold"; the knee stays, torque ≈ G(q)."""
    s = following
    t0 = time.monotonic()
    before = s.pose()
    s.stop_master()
    st = s.wait_control(lambda st: st.level == WARN and "master data stale" in st.message, 3.0,
                        "WARN master data stale")
    assert values(st)["mode"] == "hold" and values(st)["faults"] == "none"
    time.sleep(3.0)
    now = time.monotonic()
    # HOLD captures the pose of the moment the master times out; until then the controller
    # still follows the last reference and its velocity, which moves the knee a little on.
    t_fallback = s.rec.since("/master/joint_states", t0 - 1.0)[-1].t + MASTER_TIMEOUT
    at_fallback = s.complete_slave(t_fallback)[0].position[0]
    window = [x.position[0] for x in s.complete_slave(t_fallback, now)]
    settled = [x.position for x in s.complete_slave(now - 1.0, now)]
    knee = float(np.mean([p[0] for p in settled]))
    ankle = float(np.mean([p[1] for p in settled]))
    print(f"knee at stop {math.degrees(before[0]):.1f}°, at the fallback "
          f"{math.degrees(at_fallback):.1f}°, held at {math.degrees(knee):.1f}° "
          f"({math.degrees(min(window)):.1f}..{math.degrees(max(window)):.1f}° meanwhile)")
    assert abs(knee - at_fallback) < math.radians(5.0)
    assert max(abs(k - at_fallback) for k in window) < math.radians(8.0)
    assert abs(knee - before[0]) < math.radians(20.0)
    assert knee < math.radians(75.0)  # hanging is 90°
    efforts = [c.effort[0] for c in s.commands(t0 + 0.5, now)]
    holding = LEG.gravity_torque(knee, ankle)[0]
    mean_effort = float(np.mean([c.effort[0] for c in s.commands(now - 1.0, now)]))
    print(f"knee effort {mean_effort:.2f} N·m, model holding torque {holding:.2f} N·m")
    assert efforts and min(abs(e) for e in efforts) > 1.0
    assert mean_effort == pytest.approx(holding, abs=1.0)
    assert abs(holding) > 3.0


# ----- 6: range of motion -----------------------------------------------------------------


@stall_tolerant
def test_reference_beyond_range_is_not_followed(healthy):
    """A master knee of 2.5 rad: the slave stays ≤ max_position, no torque beyond holding."""
    s = healthy
    s.stop_master()
    start, target = s.pose(), (2.5, 0.0)
    t0 = time.monotonic()
    stream = s.stream_master(lambda t: blend(start, target, 3.0, t))
    try:
        time.sleep(6.5)  # 3 s up, 3.5 s at 2.5 rad
        t1 = time.monotonic()
    finally:
        stream.stop()
    down = s.stream_master(lambda t: blend(target, HOME, 3.0, t))  # back, then hold there
    try:
        slave = s.complete_slave(t0, t1)
        sim_max = max(x.position[0] for x in s.sim(t0, t1))
        settled = [x.position for x in slave if x.t > t1 - 1.5]
        knee = float(np.mean([p[0] for p in settled]))
        holding = LEG.gravity_torque(knee, float(np.mean([p[1] for p in settled])))[0]
        effort = float(np.mean([c.effort[0] for c in s.commands(t1 - 1.5, t1)]))
        law = holding + KP_KNEE * (KNEE.max_position - knee)  # the PD at the clipped reference
        print(f"max slave knee {math.degrees(max(x.position[0] for x in slave)):.2f}°, plant "
              f"{math.degrees(sim_max):.2f}° (limit {math.degrees(KNEE.max_position):.1f}°, "
              f"soft {math.degrees(KNEE_SOFT_MAX):.1f}°); settled {math.degrees(knee):.2f}° "
              f"with {effort:.2f} N·m (holding {holding:.2f}, PD law {law:.2f})")
        assert max(x.position[0] for x in slave) <= KNEE.max_position + DEG
        assert sim_max <= KNEE.max_position + DEG
        assert knee > KNEE_SOFT_MAX - 5.0 * DEG  # it did go up to the limit
        # No outward (flexion) torque at or past the limit, and near it only holding torque.
        times = np.array([x.t for x in slave])
        for c in s.commands(t0, t1):
            k = int(np.searchsorted(times, c.t)) - 1
            if k >= 0 and slave[k].position[0] >= KNEE.max_position:
                assert c.effort[0] <= 0.0
        assert effort <= holding + 1.0 and effort < law - 2.0
        assert_no_fault_between(s, t0, t1)
        time.sleep(3.2)
    finally:
        down.stop()


# ----- 7: NaN -----------------------------------------------------------------------------


@stall_tolerant
def test_nonfinite_master_falls_back_to_hold_not_a_fault(healthy):
    """A NaN master position: refused → WARN "master refused (not finite)", the leg held where
    it is (category-1 reasoning: the slave's own feedback is still trusted), no NONFINITE fault
    and no drop of the leg, never a non-finite effort; the master back → following again
    without a ~/reset. (NaN from the slave stays a category-0 fault: test_control_tick.py.)"""
    s = healthy
    s.stop_master()
    pose = s.pose()
    knee = [pose[0]]  # one stream (one publisher): the pose, NaN for 0.3 s, the pose again
    stream = s.stream_master(lambda t: ((knee[0], pose[1]), (0.0, 0.0)))  # FOLLOW, at rest
    try:
        time.sleep(0.5)
        s.assert_healthy("following the probe")
        t0 = time.monotonic()
        holding = float(np.mean([c.effort[0] for c in s.commands(t0 - 0.2)]))
        knee[0] = math.nan
        time.sleep(0.3)
        knee[0] = pose[0]
        st = s.wait_control(lambda st: st.level == WARN and "master refused" in st.message,
                            3.0, "WARN master refused")
        assert "not finite" in st.message and values(st)["mode"] == "hold"
        time.sleep(0.5)
        cmds = s.commands(t0)
        assert len(cmds) > 100 and all(abs(c.effort[0] - holding) < 2.0 for c in cmds)
        assert s.rec.nonfinite_efforts == 0
        assert not [st.message for st in s.statuses(CONTROL, t0) if values(st)["faults"]
                    != "none"]
        s.wait_control(lambda st: values(st)["mode"] == "follow" and st.level == OK, 5.0,
                       "following again")
    finally:
        stream.stop()


# ----- 4: slave-state watchdog ------------------------------------------------------------


@stall_tolerant
def test_slave_state_stale_zero_torque_until_fresh(healthy):
    """Ankle replies dropped → /slave/joint_states incomplete → zero effort and ERROR "slave
    data stale"; replies back and the driver reset → torque returns by itself (not latched).

    From the seated rest pose (knee hanging, foot near its stop), so that the leg falling at
    zero torque cannot swing out of range and latch RANGE, which would need a ~/reset."""
    s = healthy
    s.stop_master()
    therapist = s.therapist()
    try:
        therapist.home(to=REST, tol=4 * DEG)
        time.sleep(0.5)
        s.assert_healthy("at rest", torque=False)
        assert all(abs(c.effort[1]) > 0.5 for c in s.commands(time.monotonic() - 0.2))
        s.set_fault(fault__ankle__drop_replies=True)
        t0 = time.monotonic()
        st = s.wait_control(lambda st: st.level == ERROR and "slave data stale" in st.message,
                            3.0, "ERROR slave data stale")
        assert "STATE_TIMEOUT" in values(st)["warnings"] and values(st)["faults"] == "none"
        wait_for(lambda: "slave data stale" in s.controller.log(), 3.0,
                 "stale slave data in exo_controller's log")
        time.sleep(0.8)
        assert not s.complete_slave(t0 + 0.05)  # the driver publishes the knee only
        cmds = s.commands(t0 + 0.5 + 0.05)  # state_timeout + delivery
        assert len(cmds) > 50 and all(c.effort == (0.0, 0.0) for c in cmds)
        s.set_fault(fault__ankle__drop_replies=False)
        wait_for(lambda: s.driver_fault() == "REPLY_TIMEOUT", 3.0, "the driver's REPLY_TIMEOUT")
        therapist.hold_here()
        since = time.monotonic()
        response = s.probe.call("/can_driver/reset", Trigger)
        assert response.success, response.message
        wait_for(lambda: s.complete_slave(since), 3.0, "complete /slave/joint_states again")
        print(f"fresh again at {deg(s.pose())}")
        ramped_back(s, since)  # no ~/reset of the controller
        therapist.home()
    finally:
        therapist.stop()


# ----- 5: e-stop --------------------------------------------------------------------------


@stall_tolerant
def test_estop_zero_torque_latched_until_reset_and_reactivation(healthy):
    """/estop → a category-1 controlled stop: the commands only damp (never above the torque
    at the e-stop) and are zero within stop_time; the motors' torque ends at zero; released,
    it stays latched until exo_controller ~/reset and can_driver deactivate/activate; then
    torque ramps back in."""
    s = healthy
    s.stop_master()
    s.assert_healthy("before")
    assert all(abs(x.effort[0]) > 1.0 for x in s.sim(time.monotonic() - 0.2))
    t0 = time.monotonic()
    s.estop_pub.publish(Bool(data=True))
    # can_driver: a controlled stop first (category 1, motor-side damping for at most
    # stop_time = 3 s), then zero torque and exit motor mode (test_canbus_driver_safety.py).
    wait_for(lambda: s.latest("can_driver: bus").message.startswith("FAULT ESTOP"), 5.0,
             "the end of the controlled stop")
    wait_for(lambda: s.sim(time.monotonic() - 0.05) and all(
        abs(x.effort[j]) < 0.05 for x in s.sim(time.monotonic() - 0.05) for j in (0, 1)), 1.0,
        "zero motor torque on /sim/joint_states")
    stopped = time.monotonic()
    first_zero = wait_for(lambda: next((c.t for c in s.commands(t0) if c.effort == (0.0, 0.0)),
                                       None), STOP_TIME + 2.0, "the stop's zero command")
    print(f"first zero command {1e3 * (first_zero - t0):.1f} ms after the e-stop")
    assert first_zero - t0 < STOP_TIME + 0.5
    # The stop only removes energy: no command after the e-stop above the largest one of the
    # holding torque around it (the controller's cap is its last command before the stop,
    # which the probe may see a tick later than the publication).
    around = s.commands(t0 - 0.3)
    cap = [max(abs(c.effort[j]) for c in around if c.t <= t0 + 0.1) for j in (0, 1)]
    for c in s.commands(t0):
        assert all(abs(c.effort[j]) <= cap[j] + 1e-6 for j in (0, 1)), (c, cap)
    s.wait_control(lambda st: st.level == ERROR and "ESTOP" in values(st)["faults"], 2.0,
                   "controller ESTOP fault")
    wait_for(lambda: s.driver_fault() == "ESTOP", 2.0, "driver ESTOP fault")
    s.estop_pub.publish(Bool(data=False))
    therapist = s.therapist()
    try:
        time.sleep(1.0)  # released
        cmds = s.commands(first_zero)
        assert len(cmds) > 100 and all(c.effort == (0.0, 0.0) for c in cmds)
        sim = s.sim(stopped)
        assert len(sim) > 50 and all(abs(x.effort[j]) < 0.05 for x in sim for j in (0, 1))
        st = s.latest()
        assert "ESTOP" in values(st)["faults"] and values(st)["estop"] == "False", st.message
        assert s.driver_fault() == "ESTOP"
        assert not s.probe.call("/can_driver/reset", Trigger).success  # only re-activation
        assert s.probe.lifecycle("can_driver", "deactivate")
        assert s.probe.lifecycle("can_driver", "activate")
        since = time.monotonic()
        wait_for(lambda: s.complete_slave(since), 3.0, "/slave/joint_states after re-activation")
        time.sleep(0.3)
        assert all(c.effort == (0.0, 0.0) for c in s.commands(first_zero))  # controller: latched
        since = time.monotonic()
        assert "ESTOP" in s.reset_controller(therapist).message
        ramped_back(s, since)
        therapist.home()
        holding = LEG.gravity_torque(*HOME)[0]
        assert all(x.effort[0] == pytest.approx(holding, abs=2.0)
                   for x in s.sim(time.monotonic() - 0.2))  # the motor's torque is back
    finally:
        therapist.stop()


# ----- 8: torque limit --------------------------------------------------------------------


@stall_tolerant
def test_commanded_torque_never_exceeds_limit(healthy):
    """Knee moves of 40° in 0.4 s (down to 85°, then lifted back to HOME, every 2 s) make the
    law ask for more than the limit while lifting (the controller's saturation count rises):
    the commands never exceed min(max_effort, torque_limit), neither here nor over everything
    this session recorded (whatever ran before), and every effort is finite. Self-contained:
    it brings its own load, so it passes alone and in any order."""
    s = healthy
    s.stop_master()
    low = (math.radians(85.0), HOME[1])

    def moves(t):
        k = int(t // 2.0)
        start, end = (HOME, low) if k % 2 == 0 else (low, HOME)
        return blend(start, end, 0.4, t - 2.0 * k)

    t0 = time.monotonic()
    stream = s.stream_master(moves)
    try:
        time.sleep(8.0)  # down, up, down, up
    finally:
        stream.stop()
    t1 = time.monotonic()
    therapist = s.therapist()  # back at HOME for whoever follows
    try:
        therapist.home()
    finally:
        therapist.stop()
    mine = s.commands(t0, t1)
    assert len(mine) > 1000
    cmds = s.commands(0.0)
    assert s.rec.nonfinite_efforts == 0
    for j, limit in enumerate(TORQUE_LIMIT):
        peak = max(abs(c.effort[j]) for c in cmds)
        print(f"{JOINT_NAMES[j]}: peak |τ| {peak:.3f} of {limit:g} N·m over {len(cmds)} "
              f"commands, {max(abs(c.effort[j]) for c in mine):.3f} during the moves")
        assert peak <= limit + 1e-9
    # The law did ask for more than the limit during the moves (the controller counts the
    # ticks it saturated), so the bound above was tested, not just never approached.
    saturated = [int(values(st)["knee_saturated_ticks"])
                 for st in s.statuses("exo_controller: torque", t0, t1 + 0.5)]
    assert saturated and max(saturated) > min(saturated), "the moves never reached the limit"
    knee_peak = max(abs(c.effort[0]) for c in mine)
    assert knee_peak >= 0.8 * TORQUE_LIMIT[0], knee_peak
