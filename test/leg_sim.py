"""A slave leg for closed-loop core tests: the model's dynamics with passive end stops, RK4.

Not the node's plant (exo_ros.sim.plant speaks CAN); this is the bare physics, so a core test
can close the loop around the control law and the safety layer in a few lines.
"""

from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg

STOP_K, STOP_C = 30.0, 1.0  # passive end stops (tissue) at the hard limits: N·m/rad, N·m·s/rad


class LegWithStops:
    """`patient`'s leg (masses × `mass_scale`) with spring-damper stops at its hard limits."""

    def __init__(self, patient, mass_scale=1.0):
        model = patient.joint_space_leg()
        self.leg = JointSpaceLeg(patient.leg_model().scaled(mass_scale), model.frame)
        self.limits = [(patient.limits[j].min_position, patient.limits[j].max_position)
                       for j in JOINT_NAMES]

    def accel(self, q, qd, tau):
        """q̈ for torques `tau` plus the stops' reaction."""
        total = list(tau)
        for i, (lo, hi) in enumerate(self.limits):
            past = q[i] - lo if q[i] < lo else q[i] - hi if q[i] > hi else 0.0
            if past:
                total[i] += -STOP_K * past - STOP_C * qd[i]
        return self.leg.forward(q, qd, (total[0], total[1]))

    def step(self, q, qd, tau, h):
        """One classical RK4 step of `h` s, torque held over the step: (q, q̇)."""
        def moved(x, dx, k):
            return tuple(a + k * b for a, b in zip(x, dx, strict=True))
        k1q, k1v = qd, self.accel(q, qd, tau)
        k2q, k2v = moved(qd, k1v, h / 2), self.accel(moved(q, k1q, h / 2),
                                                     moved(qd, k1v, h / 2), tau)
        k3q, k3v = moved(qd, k2v, h / 2), self.accel(moved(q, k2q, h / 2),
                                                     moved(qd, k2v, h / 2), tau)
        k4q, k4v = moved(qd, k3v, h), self.accel(moved(q, k3q, h), moved(qd, k3v, h), tau)
        return (tuple(q[i] + h / 6 * (k1q[i] + 2 * k2q[i] + 2 * k3q[i] + k4q[i])
                      for i in range(2)),
                tuple(qd[i] + h / 6 * (k1v[i] + 2 * k2v[i] + 2 * k3v[i] + k4v[i])
                      for i in range(2)))

