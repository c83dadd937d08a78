"""Issue 21: the slave follows the master within half a degree with the model feedforward.

Closed loop without ROS (`tracking_sim`): the controller's core at 500 Hz, the slave leg's
physics at 1 kHz, one tick of delay each way, and the master either exact (`source:
trajectory`) or read through its encoders (`source: can`: the reply's 16-bit position, noise,
master_leg's velocity estimate). The PD law alone answers the master's inertia with a
systematic error (slave/master amplitude ≈ 1 + I·ω²/Kp); the feedforward M(q)·q̈_m + C·q̇_m on
the master's estimated acceleration removes most of it, and the tracking integral
(`exo_ros.control.integral`, on in the node's defaults with the feedforward) a model's static
offset. Measured at the time of writing (deg RMS while following, knee/ankle; ripple N·m RMS of
the knee's commanded torque above ~10 Hz; the PD law alone, + feedforward, + integral):

    exercise              master   PD alone      + feedforward  + integral    ripple
    knee_sine_20deg_0p5hz exact    1.83 / 0.74   0.24 / 0.10    0.27 / 0.10   0.00 / 0.00 / 0.00
    knee_sine_20deg_0p5hz can      1.99 / 0.75   0.33 / 0.11    0.36 / 0.12   0.10 / 0.14 / 0.14
    gait_like             exact    1.15 / 0.87   0.26 / 0.15    0.29 / 0.17   0.04 / 0.04 / 0.04
    gait_like             can      1.23 / 0.90   0.31 / 0.19    0.34 / 0.21   0.10 / 0.14 / 0.14
    knee_ankle_sine       can      0.37 / 0.32   0.05 / 0.02    0.05 / 0.03   0.10 / 0.13 / 0.13
    knee_sine, plant ×1.2 can      3.38 / 2.55   2.90 / 1.90    0.34 / 0.59   0.10 / 0.14 / 0.14

The ×1.2 mass error is a gravity error the feedforward does not see (a static offset of
0.2·G(q)/Kp, ~2.9° at the knee under the default stiffness); the integral carries it (what is
left is its pose-dependent part, faster than the integral's 1 s). On the exact model the
integral costs 0.03° (it answers the feedforward's small dynamic residual too).
"""

from __future__ import annotations

import itertools
import math

import pytest
from core_harness import default_values
from tracking_sim import POSITION_LSB, EncoderMaster, exercise, ripple_rms, track

from exo_ros.control import ControlGains
from exo_ros.control.runtime import gains_from, integral_settings_from
from exo_ros.control.tick import ACCELERATION_STAGES, ACCELERATION_TAU, LatestJointState
from exo_ros.safety.layer import Limited

DEFAULT = "knee_sine_20deg_0p5hz"
#: (duration, settle) s: the engagement and the exercise's ramp over, then two cycles (sine)
#: or one stride (gait).
SPAN = {DEFAULT: (9.0, 5.0), "gait_like": (15.0, 10.0), "knee_ankle_sine": (16.0, 8.0)}


#: FOLLOW's tracking integral as exo_controller's parameter table sets it (on).
NODE_INTEGRAL = integral_settings_from(default_values())


def run(name: str, *, feedforward: bool, **kw: object):
    """`feedforward` true: the node's default law (the feedforward and the tracking integral);
    false: the PD law alone (no integral either, unless `integral` is given).
    """
    duration, settle = SPAN[name]
    kw.setdefault("integral", NODE_INTEGRAL if feedforward else None)
    return track(exercise(name), duration=duration, settle=settle,  # type: ignore[arg-type]
                 feedforward=feedforward, **kw)


@pytest.fixture(scope="module")
def default_runs():
    return {(ff, master): run(DEFAULT, feedforward=ff, master=master)
            for ff in (False, True) for master in ("exact", "can")}


def test_the_node_default_is_the_feedforward_and_the_integral():
    assert gains_from(default_values()).feedforward is True
    assert gains_from(default_values(feedforward=False)).feedforward is False
    assert NODE_INTEGRAL.enabled is True
    assert integral_settings_from(default_values(**{"integral.enabled": False})).enabled is False


def test_exo_sim_turns_the_feedforward_and_the_integral_off_on_request():
    from exo_ros.cli.exo_sim import _parser

    default = _parser().parse_args(["--out", "x"])
    assert default.no_feedforward is False and default.no_integral is False
    assert _parser().parse_args(["--no-feedforward", "--out", "x"]).no_feedforward is True
    assert _parser().parse_args(["--no-integral", "--out", "x"]).no_integral is True


@pytest.mark.parametrize("master", ["exact", "can"])
def test_the_default_exercise_follows_within_half_a_degree(default_runs, master):
    off, on = default_runs[(False, master)], default_runs[(True, master)]
    assert not off.faulted and not on.faulted
    assert off.rms_deg[0] > 1.5  # the PD law's systematic error (issue 21: 1.89° in the demo)
    assert on.rms_deg[0] <= 0.5 and on.rms_deg[1] <= 0.3
    assert on.max_deg[0] < 1.0


def test_the_commanded_torque_stays_smooth_with_an_encoder_master(default_runs):
    """The acceleration estimate of a quantised, noisy master adds no chatter: the torque's
    content above ~10 Hz stays under 0.3 N·m RMS (the feedforward's own share of it is the
    difference to the run without)."""
    on, off = default_runs[(True, "can")], default_runs[(False, "can")]
    assert on.ripple[0] < 0.3 and on.ripple[1] < 0.3
    assert off.ripple[0] < on.ripple[0]  # the estimate's noise is visible, not hidden


@pytest.mark.parametrize("master", ["exact", "can"])
def test_gait_like_follows_within_0p8_degree(master):
    r = run("gait_like", feedforward=True, master=master)
    assert not r.faulted and r.rms_deg[0] <= 0.8 and r.rms_deg[1] <= 0.3
    assert r.ripple[0] < 0.3


def test_a_moving_ankle_follows_within_0p3_degree():
    r = run("knee_ankle_sine", feedforward=True, master="can")
    assert not r.faulted and r.rms_deg[0] <= 0.5 and r.rms_deg[1] <= 0.3


def test_a_heavier_leg_than_the_model_is_no_worse_with_the_feedforward():
    """Plant masses ×1.2, the feedforward alone: the gravity error (not the feedforward's
    business) dominates."""
    off = run(DEFAULT, feedforward=False, master="can", mass_scale=1.2)
    on = run(DEFAULT, feedforward=True, master="can", mass_scale=1.2, integral=None)
    assert not on.faulted and on.rms_deg[0] < off.rms_deg[0] and on.rms_deg[0] < 3.5
    assert on.rms_deg[0] > 2.0  # the static offset 0.2·G/Kp is there


def test_a_heavier_leg_than_the_model_follows_within_a_degree_with_the_integral():
    """Plant masses ×1.2 with the node's default law: the tracking integral carries the
    missing 0.2·G (issue 21: ≤ 1° there), without chatter."""
    r = run(DEFAULT, feedforward=True, master="can", mass_scale=1.2)
    assert not r.faulted and r.rms_deg[0] <= 1.0 and r.rms_deg[1] <= 1.0, r.rms_deg
    assert r.ripple[0] < 0.3 and r.ripple[1] < 0.3
    assert r.loop.core.integral.value[0] < -1.0  # it is the integral that carries it


@pytest.mark.parametrize("offset_deg", [8.0, 17.0])
def test_the_feedforward_joins_without_a_step_when_the_engagement_completes(offset_deg):
    """The leg starts `offset_deg` away from the master and engages: the feedforward follows
    the master's acceleration through the blend (which moves with the master), so no torque
    step appears when the blend completes (before: up to I·|q̈_m|, 2.4 N·m here, cut to the
    slew limit's 0.2 N·m per tick). After the torque's ramp-in the command changes by no
    more than 0.05 N·m per tick, as without the feedforward."""
    start = (math.radians(45.0 + offset_deg), 0.0)
    r = track(exercise(DEFAULT), feedforward=True, duration=6.0, settle=5.0, start=start,
              integral=NODE_INTEGRAL)
    trace = [x for x in r.loop.trace if x[0] > 1.2]  # after the ramp-in
    steps = [abs(b[3][0] - a[3][0]) for a, b in itertools.pairwise(trace)]
    assert not r.faulted and max(steps) < 0.05
    assert not any(x[4].safety.limited[0] & Limited.SLEW for x in trace)


# ----- the acceleration estimate: noise gain and delay ----------------------------------------

def test_the_acceleration_estimate_noise_gain_is_the_analytic_one():
    """White velocity noise σ at period dt through the difference (1 − z⁻¹)/dt and n stages
    k/(1 − (1 − k) z⁻¹), k = dt/(τ + dt): the output's variance is σ² times
    (1/π) ∫₀^π (2 − 2 cos ω)/dt² · (k²/(1 − 2c cos ω + c²))ⁿ dω, c = 1 − k (Parseval).
    About 16 σ/s for 3 × 10 ms at 500 Hz, against 46 σ/s for the single 20 ms filter of the
    same delay that it replaced."""
    import random

    import numpy as np

    rng = random.Random(3)
    dt, sigma = 0.002, 0.01
    sample = LatestJointState()
    out = []
    for n in range(40000):
        t = n * dt
        sample.set(t, (0.0, 0.0), (rng.gauss(0.0, sigma), 0.0), stamp=t)
        if n > 500:
            out.append(sample.acceleration[0])
    k = dt / (ACCELERATION_TAU + dt)
    c = 1.0 - k
    w = np.linspace(0.0, math.pi, 200001)
    density = (2.0 - 2.0 * np.cos(w)) / dt**2 * (k * k / (1.0 - 2.0 * c * np.cos(w) + c * c)
                                                 ) ** ACCELERATION_STAGES
    gain = math.sqrt(np.trapezoid(density, w) / math.pi)
    measured = math.sqrt(sum(a * a for a in out) / len(out))
    assert measured == pytest.approx(sigma * gain, rel=0.03)
    assert gain < 20.0


def test_the_acceleration_estimate_of_an_encoder_master_lags_by_its_filters():
    """A 0.5 Hz ±20° master read through the encoders: the acceleration estimate is the true
    one delayed by the velocity filter's τ_v (8 ms at 20 Hz), the cascade's (3 × 10 ms) and
    half a sample, within 5 % of its amplitude on average; its noise stays below 0.25 rad/s²
    RMS (≈ 0.17 N·m on the knee's 0.69 kg·m²; the single 20 ms filter it replaced: 1.1)."""
    ex = exercise(DEFAULT)
    master = EncoderMaster(ex, seed=5)
    sample = LatestJointState()
    delay = 1.0 / (2.0 * math.pi * 20.0) + ACCELERATION_STAGES * ACCELERATION_TAU + 0.001
    estimates = []
    for n in range(4500):
        t = n * 0.002
        sample.set(t, *master(t), stamp=t)
        if t > 5.0:
            estimates.append((t, sample.acceleration[0]))

    def errors_at(lag):
        return [a - ex.sample(t - lag).acceleration[0] for t, a in estimates]

    def mean_square(lag):
        return sum(e * e for e in errors_at(lag)) / len(estimates)

    errors = errors_at(delay)
    # the delay is the one that fits best (5 ms either side fits worse)
    assert mean_square(delay) < min(mean_square(delay - 0.005), mean_square(delay + 0.005))
    amplitude = math.radians(20.0) * (2.0 * math.pi * 0.5) ** 2
    mean = sum(errors) / len(errors)
    rms = math.sqrt(sum((e - mean) ** 2 for e in errors) / len(errors))
    assert abs(mean) < 0.05 * amplitude
    assert rms < 0.25
    # the systematic part: a moving mean over 50 ms leaves the delay's error, not the noise
    smooth = [sum(errors[i - 12:i + 13]) / 25 for i in range(12, len(errors) - 12)]
    assert max(abs(s) for s in smooth) < 0.1 * amplitude


def test_the_encoder_master_is_quantised_to_the_reply_field():
    master = EncoderMaster(exercise(DEFAULT), noise_std=0.0)
    p = master.read(0.7)
    assert abs(p - 0.7) <= 0.5 * POSITION_LSB
    assert master.read(p + 0.3 * POSITION_LSB) == p == master.read(p - 0.3 * POSITION_LSB)
    assert master.read(p + 0.7 * POSITION_LSB) == pytest.approx(p + POSITION_LSB)


def test_ripple_of_a_smooth_signal_is_zero_and_of_an_alternation_its_amplitude():
    smooth = [math.sin(2.0 * math.pi * 0.5 * 0.002 * k) for k in range(2000)]
    assert ripple_rms(smooth) < 1e-3
    alternating = [0.2 * (-1) ** k for k in range(2000)]
    assert ripple_rms(alternating) == pytest.approx(0.2, rel=0.05)


def test_control_gains_keep_the_core_default():
    """The core's ControlGains keep feedforward off (its own tests and callers choose); the
    node's parameter table turns it on."""
    assert ControlGains().feedforward is False
