"""Expected values derived by hand, not with the code's own formulas.

test_control_law.py and test_safety_layer.py compute most expectations with the model's
`gravity_torque` or the layer's own helpers: a wrong formula would then agree with itself.
Here every number is derived in the comment next to it, from the documented formulas
(exo_ros/model/dynamics.py, exo_ros/model/frames.py, exo_ros/safety/limits.py docstrings,
/work/shared/reference/paper-model-notes.md §1.1), and written down as a literal.
"""

import math

import pytest
from paths import PATIENTS

from exo_ros.control import ControlGains, Controller, Mode
from exo_ros.patient import JointLimits, load_patient_file
from exo_ros.safety import SafetyConfig, SafetyLayer, SoftLimits
from exo_ros.safety.limits import compute_effort_limits

HEAVY = load_patient_file(PATIENTS / "subject1_90kg_190cm.yaml")  # 90 kg, 1.90 m
LIGHT = load_patient_file(PATIENTS / "subject2_65kg_170cm.yaml")  # 65 kg, 1.70 m

# ----- gravity torque of the 90 kg / 1.90 m patient, by hand -----------------------------------
#
# Paper pipeline (paper-model-notes.md §1.1), with the patient file's added masses
# (shank 0.13 kg, foot 0.70 kg), g = 9.8, centres of mass at half length:
#   L1 = 0.246·1.90 = 0.4674 m          L2 = 0.152·1.90 = 0.2888 m
#   m1 = 0.0465·90 + 0.13 = 4.315 kg    m2 = 0.0145·90 + 0.70 = 2.005 kg
#   lc1 = 0.2337 m                      lc2 = 0.1444 m
# G (dynamics.py): G1 = a cos θ1 + b cos(θ1+θ2), G2 = b cos(θ1+θ2) with
#   a = g (m1 lc1 + m2 L1) = 9.8 (4.315·0.2337 + 2.005·0.4674)
#     = 9.8 (1.0084155 + 0.937137) = 9.8 · 1.9455525 = 19.0664145 N·m  (paper: 19.0664)
#   b = g m2 lc2 = 9.8 · 2.005 · 0.1444 = 9.8 · 0.289522 = 2.8373156 N·m  (paper: 2.8373)
# Frames (frames.py), thigh_pitch = 0 (seated): θ1 = −knee, θ2 = ankle + π/2;
# joint torques τ_knee = −G1, τ_ankle = G2.
A_HEAVY = 19.0664145
B_HEAVY = 2.8373156

GRAVITY_CASES = [
    # straight seated knee, foot at a right angle: θ1 = 0, θ1+θ2 = π/2
    #   τ_knee = −(a·1 + b·0) = −19.0664 (the notes' −19.07), τ_ankle = b·0 = 0
    ((0.0, 0.0), (-19.0664145, 0.0)),
    # knee 90° (shank hanging), foot at a right angle (horizontal): θ1 = −π/2, θ1+θ2 = 0
    #   τ_knee = −(a·0 + b·1) = −2.8373156, τ_ankle = +b = 2.8373156
    ((math.pi / 2, 0.0), (-2.8373156, 2.8373156)),
    # knee 60°, ankle 30° plantarflexion: θ1 = −π/3, θ2 = π/2 − π/6 = π/3, θ1+θ2 = 0
    #   τ_knee = −(a/2 + b) = −(9.53320725 + 2.8373156) = −12.37052285, τ_ankle = b
    ((math.pi / 3, -math.pi / 6), (-12.37052285, 2.8373156)),
    # knee 60°, foot at a right angle: θ1 = −π/3, θ1+θ2 = π/6
    #   τ_knee = −(a/2 + b·√3/2) = −(9.53320725 + 2.45718738) = −11.99039463
    #   τ_ankle = b·√3/2 = 2.8373156·0.8660254 = 2.45718738
    ((math.pi / 3, 0.0), (-11.99039463, 2.45718738)),
]


def heavy_controller(**gains):
    return Controller(HEAVY.joint_space_leg(), ControlGains(**gains), HEAVY.limits)


@pytest.mark.parametrize(("pose", "expected"), GRAVITY_CASES)
def test_gravity_torque_of_the_heavy_patient_matches_the_hand_derivation(pose, expected):
    leg = HEAVY.joint_space_leg()
    assert leg.gravity_torque(*pose) == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("fraction", [1.0, 0.6])
@pytest.mark.parametrize(("pose", "expected"), GRAVITY_CASES)
def test_gravity_mode_gives_the_hand_derived_torque(pose, expected, fraction):
    c = heavy_controller(gravity_fraction=fraction)
    c.set_mode(Mode.GRAVITY)
    tau = c.compute(pose, (0.4, -0.3), (1.0, 0.2), (0.5, 0.5))  # velocities, master ignored
    assert tau == pytest.approx((fraction * expected[0], fraction * expected[1]), abs=1e-6)


# ----- PD torques by hand (gravity fraction 0: the PD terms alone) ----------------------------

def test_follow_pd_torque_by_hand():
    # q = (0.7, −0.1), q̇ = (0.3, −0.2), q_m = (0.8, 0.05), q̇_m = (0.5, 0.0), default gains
    # kp = (40, 10), kd = (5, 0.7):
    #   knee  = 40·(0.8 − 0.7) + 5·(0.5 − 0.3)     = 4.0 + 1.0  = 5.0
    #   ankle = 10·(0.05 + 0.1) + 0.7·(0.0 + 0.2)  = 1.5 + 0.14 = 1.64
    c = heavy_controller(gravity_fraction=0.0)
    c.set_mode(Mode.FOLLOW)
    tau = c.compute((0.7, -0.1), (0.3, -0.2), (0.8, 0.05), (0.5, 0.0))
    assert tau == pytest.approx((5.0, 1.64), abs=1e-12)


def test_follow_with_gravity_adds_the_hand_derived_gravity():
    # Pose knee 60°, ankle −30° (gravity −12.37052285, 2.8373156, above), at rest,
    # master 0.1 rad ahead on both joints, kp = (20, 5), kd = (2, 0.5), q̇_m = (0.2, −0.4):
    #   knee  = −12.37052285 + 20·0.1 + 2·0.2     = −12.37052285 + 2.4 = −9.97052285
    #   ankle =   2.8373156  + 5·0.1 + 0.5·(−0.4) =  2.8373156 + 0.3   =  3.1373156
    c = heavy_controller(kp=(20.0, 5.0), kd=(2.0, 0.5))
    c.set_mode(Mode.FOLLOW)
    q = (math.pi / 3, -math.pi / 6)
    tau = c.compute(q, (0.0, 0.0), (q[0] + 0.1, q[1] + 0.1), (0.2, -0.4))
    assert tau == pytest.approx((-9.97052285, 3.1373156), abs=1e-6)


def test_hold_pd_torque_by_hand():
    # Hold pose (0.9, 0.05), q = (0.7, −0.1), q̇ = (0.3, −0.2), default gains:
    #   knee  = 40·(0.9 − 0.7) − 5·0.3        = 8.0 − 1.5  = 6.5
    #   ankle = 10·(0.05 + 0.1) − 0.7·(−0.2)  = 1.5 + 0.14 = 1.64
    c = heavy_controller(gravity_fraction=0.0)
    c.set_mode(Mode.HOLD, (0.9, 0.05))
    tau = c.compute((0.7, -0.1), (0.3, -0.2), (5.0, 5.0), (9.0, 9.0))
    assert tau == pytest.approx((6.5, 1.64), abs=1e-12)


def test_damping_cap_by_hand():
    # kd = (5, 0.7) capped at (2, 1): applied (2, 0.7). Follow, q = q_m, q̇ = (1, 1), q̇_m = 0:
    #   knee = −2·1 = −2.0, ankle = −0.7·1 = −0.7
    c = heavy_controller(gravity_fraction=0.0)
    c.set_damping_cap((2.0, 1.0))
    c.set_mode(Mode.FOLLOW)
    q = (0.7, -0.1)
    assert c.compute(q, (1.0, 1.0), q, (0.0, 0.0)) == pytest.approx((-2.0, -0.7), abs=1e-12)


# ----- the safety layer: slew sequence, ramp values, tracking time -----------------------------

# dt = 2⁻⁹ s (exactly representable: every sum of ticks is exact, no float rounding at the
# thresholds below).
DT = 2.0**-9
MID = (0.8, 0.0)


class Ticker:
    def __init__(self, layer, t=100.0):
        self.layer, self.t = layer, t

    def tick(self, tau=(0.0, 0.0), q=MID, q_ref=None, **kw):
        self.t += DT
        kw.setdefault("enable", True)
        return self.layer.step(self.t, tau, q, (0.0, 0.0), q_ref, **kw)


def light_layer(**config):
    return SafetyLayer.for_patient(LIGHT, (25.0, 15.0), SafetyConfig(**config))


def test_slew_limited_step_sequence_by_hand():
    # slew_rate 51.2 N·m/s, dt = 2⁻⁹ s: at most 51.2/512 = 0.1 N·m per tick.
    # After the ramp (1 s = 512 ticks at zero desired torque), a knee step to 0.45 N·m:
    #   0.1, 0.2, 0.3, 0.4, 0.45, 0.45
    # then a step to −0.12 N·m (the slew acts on decreases too):
    #   0.35, 0.25, 0.15, 0.05, −0.05, −0.12, −0.12
    # and the ankle, stepped to −0.25 at the same time as the first knee step:
    #   −0.1, −0.2, −0.25, −0.25, ...
    ticker = Ticker(light_layer(slew_rate=51.2))
    for _ in range(520):
        out = ticker.tick()
    assert out.ramp == 1.0 and out.torque == (0.0, 0.0)
    up = [ticker.tick(tau=(0.45, -0.25)).torque for _ in range(6)]
    assert [t[0] for t in up] == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.45, 0.45], abs=1e-12)
    assert [t[1] for t in up] == pytest.approx([-0.1, -0.2, -0.25, -0.25, -0.25, -0.25],
                                               abs=1e-12)
    down = [ticker.tick(tau=(-0.12, -0.25)).torque[0] for _ in range(7)]
    assert down == pytest.approx([0.35, 0.25, 0.15, 0.05, -0.05, -0.12, -0.12], abs=1e-12)


@pytest.mark.parametrize(("shape", "expected"), [
    # cosine: 0.5 − 0.5 cos(πx) at x = 0, ¼, ½, ¾, 1:
    #   0, 0.5 − 0.5·(√2/2) = 0.14644661, 0.5, 0.5 + 0.5·(√2/2) = 0.85355339, 1
    ("COSINE", [0.0, 0.14644661, 0.5, 0.85355339, 1.0]),
    # linear: x
    ("LINEAR", [0.0, 0.25, 0.5, 0.75, 1.0]),
])
def test_ramp_values_at_quarters_of_the_ramp_time(shape, expected):
    # ramp_time 0.5 s = 256 ticks; tick k after the first torque-on tick has x = k/256:
    # quarters at k = 0, 64, 128, 192, 256. Desired knee torque 4 N·m: output 4·ramp (the slew,
    # 100 N·m/s → 0.195 N·m per tick, is above the steepest ramp step 4·π/2/256 = 0.0245).
    from exo_ros.safety import RampShape

    ticker = Ticker(light_layer(ramp_time=0.5, ramp_shape=RampShape[shape]))
    outs = [ticker.tick(tau=(4.0, 0.0)) for _ in range(257)]
    ramps = [outs[k].ramp for k in (0, 64, 128, 192, 256)]
    assert ramps == pytest.approx(expected, abs=1e-8)
    torques = [outs[k].torque[0] for k in (0, 64, 128, 192, 256)]
    assert torques == pytest.approx([4.0 * r for r in expected], abs=1e-7)


def test_tracking_fault_fires_on_the_first_tick_past_tracking_time():
    # tracking_time 0.25 s = 128 ticks of 2⁻⁹ s. Each tick with |q_ref − q| > bound adds dt
    # to the timer; the fault needs timer > 0.25: after 128 far ticks it is exactly 0.25 (no
    # fault), the 129th faults. A tick back within the bound restarts the count.
    ticker = Ticker(light_layer(tracking_bound=(0.2, 0.2), tracking_time=0.25))
    for _ in range(520):
        ticker.tick(tau=(1.0, 0.0), q_ref=MID)
    far = (MID[0] + 0.25, MID[1])
    outs = [ticker.tick(tau=(1.0, 0.0), q_ref=far) for _ in range(100)]
    assert not any(o.faults for o in outs)
    ticker.tick(tau=(1.0, 0.0), q_ref=MID)  # restart
    outs = [ticker.tick(tau=(1.0, 0.0), q_ref=far) for _ in range(129)]
    assert [bool(o.faults) for o in outs] == [False] * 128 + [True]
    assert outs[127].torque == (1.0, 0.0) and outs[128].torque == (0.0, 0.0)


# ----- soft-limit bounds by hand (limits.py docstring law) ------------------------------------
#
# Joint: hard [0, 2] rad, v_max 2 rad/s, E 15 N·m; soft: k_p 10 1/s, k_v 3 N·m·s/rad,
# soft zone [0.1, 1.9]:
#   v_lo = clip(−10 (q − 0.1), −2, 2), v_hi = clip(−10 (q − 1.9), −2, 2)
#   lo = clip(G − 3 (q̇ − v_lo), −15, 15), hi = clip(G − 3 (q̇ − v_hi), −15, 15)
HAND_LIMITS = JointLimits(min_position=0.0, max_position=2.0, max_velocity=2.0, max_effort=15.0)
HAND_SOFT = SoftLimits(k_position=10.0, k_velocity=3.0, soft_lower=0.1, soft_upper=1.9)


@pytest.mark.parametrize(("q", "qd", "bias", "expected"), [
    # mid-range at rest: v_lo = −2 (−9 clipped), v_hi = 2 (9 clipped):
    #   lo = −3·(0 + 2) = −6, hi = −3·(0 − 2) = 6
    (1.0, 0.0, 0.0, (-6.0, 6.0)),
    # centred on G = 2: (2 − 6, 2 + 6)
    (1.0, 0.0, 2.0, (-4.0, 8.0)),
    # approaching the upper soft limit: v_hi = −10·(1.85 − 1.9) = 0.5, q̇ = 0.5:
    #   hi = −3·(0.5 − 0.5) = 0; lo = −3·(0.5 + 2) = −7.5
    (1.85, 0.5, 0.0, (-7.5, 0.0)),
    # inside the soft zone at rest: v_hi = −10·0.05 = −0.5: hi = −3·(0 + 0.5) = −1.5
    #   (the spring −k_v k_p (q − s) = −30·0.05); lo = −3·(0 + 2) = −6
    (1.95, 0.0, 0.0, (-6.0, -1.5)),
    # lower soft zone, moving out at −0.4: v_lo = −10·(0.05 − 0.1) = 0.5:
    #   lo = −3·(−0.4 − 0.5) = 2.7; v_hi = 2: hi = −3·(−0.4 − 2) = 7.2
    (0.05, -0.4, 0.0, (2.7, 7.2)),
    # faster than v_max: hi = −3·(2.5 − 2) = −1.5, lo = −3·(2.5 + 2) = −13.5
    (1.0, 2.5, 0.0, (-13.5, -1.5)),
    # fast the other way: lo = −3·(−3 + 2) = 3, hi = −3·(−3 − 2) = 15 (= E, clip at E)
    (1.0, -3.0, 0.0, (3.0, 15.0)),
    # saturating at −E: q̇ = 4.5: lo = −3·(4.5 + 2) = −19.5 → −15; hi = −3·(4.5 − 2) = −7.5
    (1.0, 4.5, 0.0, (-15.0, -7.5)),
    # past the hard upper limit with G = 10: v_hi = −10·0.15 = −1.5: hi = 10 − 4.5 = 5.5 → the
    # hard rule makes it 0; lo = 10 − 3·2 = 4 > hi: both the value of [0, 4] nearest 0 = 0
    (2.05, 0.0, 10.0, (0.0, 0.0)),
])
def test_soft_limit_bounds_by_hand(q, qd, bias, expected):
    assert compute_effort_limits(HAND_LIMITS, HAND_SOFT, q, qd, bias=bias) == pytest.approx(
        expected, abs=1e-12)


def test_soft_limit_defaults_from_the_hard_limits_by_hand():
    # 65 kg patient's knee: [0, 2.0944] rad, v_max 2, E 15; margin 5° = 0.0872665 rad:
    #   k_v = 3·15/2 = 22.5 N·m·s/rad, k_p = 15/(22.5·0.0872665) = 7.63944 1/s,
    #   soft zone [0.0872665, 2.0944 − 0.0872665 = 2.0071335]
    soft = SoftLimits.from_hard(LIGHT.limits["knee"])
    assert soft.k_velocity == pytest.approx(22.5, abs=1e-12)
    assert soft.k_position == pytest.approx(7.63944, rel=1e-5)
    assert (soft.soft_lower, soft.soft_upper) == pytest.approx((0.0872665, 2.0071335), abs=1e-7)
    # capped for I = 0.01 kg·m² at 10 ms: k_v ≤ 0.5·0.01/0.01 = 0.5; stiffness
    # k_v·k_p ≤ 0.02·0.01/0.0001 = 2 (from 22.5·7.63944 = 171.887): k_p = 2/0.5 = 4
    capped = soft.capped_for(0.01, 0.01)
    assert (capped.k_velocity, capped.k_position) == pytest.approx((0.5, 4.0), abs=1e-9)
