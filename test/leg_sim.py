"""A slave leg for closed-loop core tests: the model's dynamics with passive end stops, RK4.

Not the node's plant (exo_ros.sim.plant speaks CAN); this is the bare physics, so a core test
can close the loop around the control law and the safety layer in a few lines.
"""

import collections
import math

from exo_ros.control.tick import LatestJointState
from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
from exo_ros.model.simulate import rk4

STOP_K, STOP_C = 30.0, 1.0  # passive end stops (tissue) at the hard limits: N·m/rad, N·m·s/rad


class LegWithStops:
    """`patient`'s leg (masses × `mass_scale`) with spring-damper stops, by default at its hard
    limits (`stops`: {joint: (lo, hi)} rad elsewhere, `stiffness` N·m/rad).
    """

    def __init__(self, patient, mass_scale=1.0, stops=None, stiffness=STOP_K, leg_model=None):
        """`leg_model` (a LegModel) replaces the patient's: a plant with a deliberate error."""
        model = patient.joint_space_leg()
        plant = leg_model if leg_model is not None else patient.body_model().scaled(mass_scale)
        self.leg = JointSpaceLeg(plant, model.frame)
        self.limits = [stops[j] if stops else
                       (patient.limits[j].min_position, patient.limits[j].max_position)
                       for j in JOINT_NAMES]
        self.stiffness = stiffness

    def accel(self, q, qd, tau):
        """q̈ for torques `tau` plus the stops' reaction."""
        total = list(tau)
        for i, (lo, hi) in enumerate(self.limits):
            past = q[i] - lo if q[i] < lo else q[i] - hi if q[i] > hi else 0.0
            if past:
                total[i] += -self.stiffness * past - STOP_C * qd[i]
        return self.leg.forward(q, qd, (total[0], total[1]))

    def step(self, q, qd, tau, h):
        """One RK4 step (`exo_ros.model.simulate.rk4`) of `h` s, torque held over the step."""
        return rk4(lambda q, qd: self.accel(q, qd, tau), q, qd, h)



#: The simulated plant's anatomical stops (exo_ros.nodes.sim_plant.PASSIVE_RANGE), rad.
PASSIVE_RANGE = {"knee": (math.radians(-5.0), math.radians(150.0)),
                 "ankle": (math.radians(-42.0), math.radians(25.0))}


class ClosedLoop:
    """`ControlCore` around a `LegWithStops`, the way the nodes run it: the controller ticks
    every `period` s, sees the leg as it was `delay` ticks earlier and its command reaches the
    leg `delay` ticks later (driver cycle, DDS, motor), the plant integrates at 1 kHz.

    `tick_times` (optional) overrides the controller's tick instants, for a loaded host.
    `patient` (an `exo_ros.sim.patient.SimulatedPatient`, optional) adds its voluntary torque
    to the motor torque at every plant step and gets the master's samples as its intent. The
    slave sample's effort is the motor torque that produced its state (as the driver reports).
    """

    PLANT_DT = 0.001

    def __init__(self, core, plant, q0, *, period, delay=1, patient=None):
        self.core, self.plant, self.patient = core, plant, patient
        self.q, self.qd = tuple(q0), (0.0, 0.0)
        self.period, self.delay = period, delay
        self.master, self.slave = LatestJointState(), LatestJointState()
        self.t = 0.0
        self.applied = (0.0, 0.0)
        self._seen = collections.deque()
        self._pending = collections.deque()
        self._next_tick = 0.0
        self.trace = []  # (t, q, qd, torque commanded, TickResult)

    def run(self, until, master, estop=lambda t: False, tick_period=None):
        """Advance to `until` s; `master(t)` → (q, q̇) of the master or None (silent)."""
        while self.t < until - 1e-12:
            t = self.t
            self._seen.append((t, self.q, self.qd, self.applied))
            if t + 1e-9 >= self._next_tick:
                self._next_tick += self.period if tick_period is None else tick_period(t)
                lag = self.delay * self.period
                while len(self._seen) > 1 and self._seen[1][0] <= t - lag + 1e-9:
                    self._seen.popleft()
                _, q, qd, effort = self._seen[0]
                self.slave.set(t, q, qd, effort)
                sample = master(t)
                if sample is not None:
                    self.master.set(t, *sample)
                    if self.patient is not None:
                        m = self.master
                        self.patient.set_intent(t, m.position, m.velocity, m.acceleration)
                result = self.core.step(t, self.master, self.slave, estop(t))
                self._pending.append((t + lag, result.torque))
                self.trace.append((t, self.q, self.qd, result.torque, result))
            while self._pending and self._pending[0][0] <= t + 1e-9:
                self.applied = self._pending.popleft()[1]
            tau = self.applied
            if self.patient is not None:
                own = self.patient.torque(t, self.q, self.qd)
                tau = (tau[0] + own[0], tau[1] + own[1])
            self.q, self.qd = self.plant.step(self.q, self.qd, tau, self.PLANT_DT)
            self.t = t + self.PLANT_DT
        return self


def plant_with_passive_stops(patient, mass_scale=1.0, leg_model=None):
    """The leg with sim_plant's anatomical stops (stiffness 50 N·m/rad) instead of the hard
    limits: the plant the nodes' sessions run against (`leg_model`: a deliberate model error).
    """
    return LegWithStops(patient, mass_scale, stops=PASSIVE_RANGE, stiffness=50.0,
                        leg_model=leg_model)


class EstimatingCore:
    """ControlCore as exo_controller runs it: every new slave sample also goes through the
    participation estimator (stamped with the sample's time)."""

    def __init__(self, core, estimator):
        self.core, self.estimator = core, estimator
        self.estimates = []  # (t, estimate)

    def step(self, now, master, slave, estop=False):
        if slave.seen:
            e = self.estimator.update(slave.stamp, slave.position, slave.velocity, slave.effort)
            if e is not None:
                self.estimates.append((slave.stamp, e))
        return self.core.step(now, master, slave, estop)
