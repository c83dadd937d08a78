"""One cycle from measurement to command, with no ROS: the composed `exo_slave` loop.

ros2_control's controller manager runs read → update → write in one real-time loop; this is
that loop for the slave leg. Per cycle, at one instant `now`:

1. `MotorDriver.read`: the motors' replies, the reply watchdog and the motor faults;
2. the slave sample is updated from the replies that arrived since the last cycle, directly (no
   topic in between): only when every joint has a new reply, as `exo_controller` takes only a
   complete /slave/joint_states message;
3. `ControlCore.step`: mode, fallback, engagement, stops and the safety layer, as in
   `exo_controller`, told whether the driver applies torque (enabled, no fault): after a
   driver fault and its reset the controller re-engages from the measured pose;
4. `MotorDriver.set_command` with the torques the core returned (stamped now);
5. `MotorDriver.write`: the frames, with the driver's own limits, ramp, thermal derating,
   watchdogs and e-stop stop applied unchanged (a driver in fault or stopping ignores the
   command as it ignores a topic's).

Against the separate processes (controller tick → DDS → driver cycle), a measured state reaches
the bus in the same cycle: no second timer wait, no DDS hop. Not thread-safe (one loop).

It sits above both halves it composes (the bus I/O of `exo_ros.canbus` and the control of
`exo_ros.control`), so that control never depends on I/O (test/test_layers.py).
"""

from __future__ import annotations

from dataclasses import dataclass

from exo_ros.canbus.driver import DriverState, JointReading, MotorDriver, NewReplies
from exo_ros.control.tick import ControlCore, LatestJointState, TickResult
from exo_ros.model.joint_space import JOINT_NAMES

__all__ = ["CycleResult", "SlaveCycle"]


@dataclass(frozen=True, slots=True)
class CycleResult:
    """What one cycle read, decided and wrote."""

    #: (joint, reading) of the joints that replied since the last cycle: what /slave/joint_states
    #: reports (an old reading never goes out again).
    fresh: tuple[tuple[str, JointReading], ...]
    #: The slave sample was updated from this cycle's replies (every joint replied).
    sample_updated: bool
    #: The controller's tick; its torque is what was handed to the driver.
    tick: TickResult
    #: The driver applied torque this cycle (enabled, no fault): what the tick was told.
    driver_ok: bool = True


class SlaveCycle:
    """read → update → write around one `MotorDriver` and one `ControlCore`."""

    def __init__(self, driver: MotorDriver, core: ControlCore, master: LatestJointState,
                 slave: LatestJointState) -> None:
        """`master` is the reference the caller keeps current (a subscription); `slave` is
        written here from the driver's replies.
        """
        missing = [j for j in JOINT_NAMES if j not in driver.joints]
        if missing:
            raise ValueError(f"SlaveCycle: the driver has no motor for {', '.join(missing)}")
        self.driver = driver
        self.core = core
        self.master = master
        self.slave = slave
        self._new = NewReplies()

    def step(self, now: float, estop: bool, stamp: float | None = None) -> CycleResult:
        """One cycle at monotonic time `now` (the driver's and the core's clock); `stamp`
        is the sample's time on the publishing clock (default `now`).
        """
        driver = self.driver
        fresh = tuple(self._new.take(driver, driver.read()))
        by_joint = dict(fresh)
        updated = all(j in by_joint for j in JOINT_NAMES)
        if updated:
            knee, ankle = by_joint[JOINT_NAMES[0]], by_joint[JOINT_NAMES[1]]
            self.slave.set(now, (knee.position, ankle.position), (knee.velocity, ankle.velocity),
                           (knee.effort, ankle.effort), stamp=stamp)
        driver_ok = driver.state is DriverState.ENABLED
        tick = self.core.step(now, self.master, self.slave, estop, driver_ok)
        for joint, torque in zip(JOINT_NAMES, tick.torque, strict=True):
            driver.set_command(joint, torque)
        driver.write()
        return CycleResult(fresh, updated, tick, driver_ok)
