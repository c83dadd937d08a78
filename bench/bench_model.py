"""Cross-check the leg model against Pinocchio and MuJoCo, then benchmark it against them.

Why: exo_ros hand-writes the two-link dynamics in scalar `math` for speed; this script proves
those closed forms equal what two independent rigid-body engines compute, and measures what
the hand-written version buys. Shared machines are noisy, so every timing is reported as a
ratio against a peer measured in the same run (interleaved, best of N), with absolute µs for
information only.

    python bench/bench_model.py            # Markdown cross-check + benchmark tables
    python bench/bench_model.py --json     # the same, machine-readable
    python bench/bench_model.py --quick    # fewer repeats, for a smoke run

Pinocchio (`pip install pin`) and MuJoCo (`pip install mujoco`) are optional: a missing
engine's rows are left out. Importing this module needs neither (the test suite imports it).
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    # One BLAS thread before numpy loads: a threaded 2×2 solve only measures thread wake-ups.
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse
import datetime
import json
import math
import platform
import sys
import timeit
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

try:
    import exo_ros  # noqa: F401
except ImportError:  # run from a source checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from exo_ros.model.dynamics import LegDynamics, LegModel
from exo_ros.model.simulate import State, rk4_step, simulate_rk4

#: Axial (along-the-link) moment of inertia as a fraction of the transverse one. A planar model
#: never excites it, but the engines want a physically valid 3-D inertia.
AXIAL_INERTIA_FRACTION = 0.05
#: The benchmark's patient: 90 kg, 1.90 m.
BENCH_MASS_KG = 90.0
BENCH_HEIGHT_M = 1.90
#: Random-state ranges for the cross-check (rad, rad/s, N·m).
VEL_RANGE = 10.0
TAU_RANGE = 40.0


def bench_model() -> LegModel:
    """The 90 kg / 1.90 m leg every table in bench/README.md is measured on."""
    return LegModel.from_anthropometrics(BENCH_MASS_KG, BENCH_HEIGHT_M)


def _inertia_diag(transverse: float) -> tuple[float, float, float]:
    """(x = along the link, y, z = plane normal) principal moments about the COM."""
    return (AXIAL_INERTIA_FRACTION * transverse, transverse, transverse)


# --------------------------------------------------------------------------------------------
# Pinocchio
# --------------------------------------------------------------------------------------------


def build_pinocchio(model: LegModel) -> tuple[Any, Any]:
    """(pin.Model, pin.Data) of the leg: RZ joints, links along body +x, gravity along −y.

    The root joint sits at the knee with an identity placement, so q1 = 0 puts the shank along
    +x (horizontal) exactly like the paper frame; y is up. Pinocchio carries no joint damping
    into `aba`, so friction is handled by the caller (τ − b q̇).
    """
    import pinocchio as pin

    pm = pin.Model()
    pm.gravity = pin.Motion(np.array([0.0, -model.gravity, 0.0]), np.zeros(3))
    parent = 0
    placement = pin.SE3.Identity()
    links = (
        ("knee", model.mass1, model.lc1, model.inertia1, model.length1),
        ("ankle", model.mass2, model.lc2, model.inertia2, model.length2),
    )
    for name, mass, lc, inertia, length in links:
        jid = pm.addJoint(parent, pin.JointModelRZ(), placement, name)
        body = pin.Inertia(mass, np.array([lc, 0.0, 0.0]), np.diag(_inertia_diag(inertia)))
        pm.appendBodyToJoint(jid, body, pin.SE3.Identity())
        parent = jid
        placement = pin.SE3(np.eye(3), np.array([length, 0.0, 0.0]))
    return pm, pm.createData()


def pinocchio_mass_matrix(pm: Any, pd: Any, q: np.ndarray) -> np.ndarray:
    """Full M from `crba`, which fills only the upper triangle."""
    import pinocchio as pin

    m = pin.crba(pm, pd, q).copy()
    return np.triu(m) + np.triu(m, 1).T


# --------------------------------------------------------------------------------------------
# MuJoCo
# --------------------------------------------------------------------------------------------


def mujoco_xml(model: LegModel, dt: float = 1e-3) -> str:
    """MJCF of the leg: hinges about z, explicit inertials, damping = viscous friction, RK4.

    No geoms, so nothing collides and `inertial` is the only source of mass. gravity is set
    along −y so the MJCF world frame *is* the paper frame (MuJoCo's default is −z).
    """
    i1 = " ".join(f"{v:.17g}" for v in _inertia_diag(model.inertia1))
    i2 = " ".join(f"{v:.17g}" for v in _inertia_diag(model.inertia2))
    return f"""<mujoco model="exo_ros_leg">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{dt:.17g}" integrator="RK4" gravity="0 {-model.gravity:.17g} 0"/>
  <worldbody>
    <body name="shank" pos="0 0 0">
      <joint name="knee" type="hinge" axis="0 0 1" pos="0 0 0" damping="{model.friction1:.17g}"/>
      <inertial pos="{model.lc1:.17g} 0 0" mass="{model.mass1:.17g}" diaginertia="{i1}"/>
      <body name="foot" pos="{model.length1:.17g} 0 0">
        <joint name="ankle" type="hinge" axis="0 0 1" pos="0 0 0"
               damping="{model.friction2:.17g}"/>
        <inertial pos="{model.lc2:.17g} 0 0" mass="{model.mass2:.17g}" diaginertia="{i2}"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def build_mujoco(model: LegModel, dt: float = 1e-3) -> tuple[Any, Any]:
    """(MjModel, MjData) compiled from `mujoco_xml`."""
    import mujoco

    mm = mujoco.MjModel.from_xml_string(mujoco_xml(model, dt))
    return mm, mujoco.MjData(mm)


def mujoco_full_mass_matrix(mm: Any, md: Any) -> np.ndarray:
    """Dense M from MuJoCo's sparse inertia (valid after mj_forward / mj_fwdPosition)."""
    import mujoco

    out = np.zeros((mm.nv, mm.nv))
    _full_m(mujoco)(mm, md, out)
    return out


def _full_m(mujoco: Any) -> Callable[[Any, Any, np.ndarray], None]:
    """`mj_fullM` as f(m, d, dst): MuJoCo 4 takes mjData, older releases took d.qM."""
    if hasattr(mujoco.MjData, "qM"):
        return lambda m, d, dst: mujoco.mj_fullM(m, dst, d.qM)
    return mujoco.mj_fullM


def mujoco_gravity(mm: Any, md: Any, q: np.ndarray, out: np.ndarray) -> np.ndarray:
    """G alone, the cheapest MuJoCo way: kinematics, COM frames, zero velocity, RNE without q̈.

    Leaves md.qvel zeroed.
    """
    import mujoco

    md.qpos[:] = q
    md.qvel[:] = 0.0
    mujoco.mj_kinematics(mm, md)
    mujoco.mj_comPos(mm, md)
    mujoco.mj_comVel(mm, md)  # cvel must be refreshed, or RNE adds stale Coriolis terms
    mujoco.mj_rne(mm, md, 0, out)
    return out


def mujoco_mass(mm: Any, md: Any, q: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Dense M alone: kinematics, COM frames, composite rigid body, densify."""
    import mujoco

    md.qpos[:] = q
    mujoco.mj_kinematics(mm, md)
    mujoco.mj_comPos(mm, md)
    mujoco.mj_crb(mm, md)
    _full_m(mujoco)(mm, md, out)
    return out


def simulate_mujoco(
    model: LegModel, duration: float, dt: float, initial: State, torque: tuple[float, float]
) -> np.ndarray:
    """MuJoCo RK4 trajectory, rows (q1, q2, qd1, qd2) at every step incl. t = 0."""
    import mujoco

    mm, md = build_mujoco(model, dt)
    md.qpos[:] = initial[:2]
    md.qvel[:] = initial[2:]
    md.qfrc_applied[:] = torque
    steps = round(duration / dt)
    out = np.empty((steps + 1, 4))
    out[0] = initial
    for i in range(1, steps + 1):
        mujoco.mj_step(mm, md)
        out[i, :2] = md.qpos
        out[i, 2:] = md.qvel
    return out


# --------------------------------------------------------------------------------------------
# Cross-check
# --------------------------------------------------------------------------------------------


@dataclass
class Agreement:
    """Worst disagreement of one quantity over all sampled states."""

    engine: str
    quantity: str
    max_abs: float
    max_rel: float  # |a − b| / max(1, |b|∞) per state: relative for big values, absolute near 0


def random_states(n: int, seed: int = 0) -> np.ndarray:
    """n rows (q1, q2, qd1, qd2, tau1, tau2) spanning full turns, fast swings, big torques."""
    rng = np.random.default_rng(seed)
    lo = np.array([-math.pi, -math.pi, -VEL_RANGE, -VEL_RANGE, -TAU_RANGE, -TAU_RANGE])
    return rng.uniform(lo, -lo, size=(n, 6))


def _ours(leg: LegDynamics, s: np.ndarray) -> dict[str, np.ndarray]:
    q1, q2, w1, w2, t1, t2 = (float(v) for v in s)
    v = leg.coriolis_friction(q2, w1, w2)
    g = leg.gravity(q1, q2)
    b = (leg.model.friction1, leg.model.friction2)
    return {
        "G": np.array(g),
        "M": np.array(leg.mass_matrix(q2)),
        "bias (V−bq̇+G)": np.array(v) - np.array(b) * np.array([w1, w2]) + np.array(g),
        "forward q̈": np.array(leg.forward(q1, q2, w1, w2, t1, t2)),
    }


def _worst(engine: str, pairs: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> list[Agreement]:
    out = []
    for name, rows in pairs.items():
        errs = [float(np.max(np.abs(a - b))) for a, b in rows]
        scales = [max(1.0, float(np.max(np.abs(b)))) for _a, b in rows]
        rels = [e / sc for e, sc in zip(errs, scales, strict=True)]
        out.append(Agreement(engine, name, max(errs), max(rels)))
    return out


def crosscheck_pinocchio(model: LegModel, n: int = 1000, seed: int = 0) -> list[Agreement]:
    """G, M, bias and forward dynamics: exo_ros vs Pinocchio at n random states."""
    import pinocchio as pin

    leg = LegDynamics(model)
    pm, pd = build_pinocchio(model)
    b = np.array([model.friction1, model.friction2])
    pairs: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for s in random_states(n, seed):
        q, v, tau = s[0:2].copy(), s[2:4].copy(), s[4:6].copy()
        theirs = {
            "G": pin.computeGeneralizedGravity(pm, pd, q).copy(),
            "M": pinocchio_mass_matrix(pm, pd, q),
            "bias (V−bq̇+G)": pin.nonLinearEffects(pm, pd, q, v).copy(),
            "forward q̈": pin.aba(pm, pd, q, v, tau - b * v).copy(),  # friction as a torque
        }
        for key, ours in _ours(leg, s).items():
            pairs.setdefault(key, []).append((ours, theirs[key]))
    return _worst("pinocchio", pairs)


def crosscheck_mujoco(model: LegModel, n: int = 1000, seed: int = 0) -> list[Agreement]:
    """G, M, bias and forward dynamics: exo_ros vs MuJoCo `mj_forward` at n random states.

    MuJoCo's qfrc_bias excludes joint damping (that is qfrc_passive) while its qacc includes
    it, so the bias is compared with V − b q̇ + G and q̈ with exo_ros' forward as is.
    """
    import mujoco

    leg = LegDynamics(model)
    mm, md = build_mujoco(model)
    pairs: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for s in random_states(n, seed):
        md.qpos[:] = s[0:2]
        md.qvel[:] = 0.0
        md.qfrc_applied[:] = 0.0
        mujoco.mj_forward(mm, md)
        g = md.qfrc_bias.copy()  # at rest the bias is pure gravity
        md.qvel[:] = s[2:4]
        md.qfrc_applied[:] = s[4:6]
        mujoco.mj_forward(mm, md)
        theirs = {
            "G": g,
            "G (mj_rne path)": mujoco_gravity(mm, md, s[0:2], np.zeros(2)),
            "M": mujoco_full_mass_matrix(mm, md),
            "M (mj_crb path)": mujoco_mass(mm, md, s[0:2], np.zeros((2, 2))),
            "bias (V−bq̇+G)": md.qfrc_bias.copy(),
            "forward q̈": md.qacc.copy(),
        }
        for key, ours in _ours(leg, s).items():
            pairs.setdefault(key, []).append((ours, theirs[key]))
        for key, base in (("G (mj_rne path)", "G"), ("M (mj_crb path)", "M")):
            pairs.setdefault(key, []).append((pairs[base][-1][0], theirs[key]))
    return _worst("mujoco", pairs)


#: The simulation cross-check: paper's horizontal rest start, a constant knee/ankle torque.
SIM_INITIAL: State = (0.0, 0.0, 0.0, 0.0)
SIM_TORQUE = (5.0, 0.5)


def crosscheck_simulation(
    model: LegModel, duration: float = 10.0, dt: float = 1e-3
) -> dict[str, float]:
    """Max |Δ| between exo_ros `simulate_rk4` and MuJoCo RK4 over the whole trajectory."""
    ours = simulate_rk4(model, duration, dt, SIM_INITIAL, SIM_TORQUE)
    theirs = simulate_mujoco(model, duration, dt, SIM_INITIAL, SIM_TORQUE)
    return {
        "duration_s": duration,
        "dt_s": dt,
        "max_abs_q_rad": float(np.max(np.abs(ours.q - theirs[:, :2]))),
        "max_abs_qd_rad_s": float(np.max(np.abs(ours.qd - theirs[:, 2:]))),
        "range_q_rad": float(np.ptp(ours.q)),
        "range_qd_rad_s": float(np.ptp(ours.qd)),
    }


# --------------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------------


@dataclass
class Case:
    """One timed callable; `group` rows are compared against the group's `baseline` row."""

    group: str
    name: str
    fn: Callable[[], object]
    calls: int = 1  # calls made by one fn() (to report per-call µs)


@dataclass
class Timing:
    """Best per-call time of one case and its ratio to the group's exo_ros row."""

    group: str
    name: str
    us_per_call: float
    ratio_to_baseline: float


def _numpy_forward(leg: LegDynamics) -> Callable[..., np.ndarray]:
    """Forward dynamics the textbook way: build M and the RHS as arrays, np.linalg.solve."""
    m = leg.model
    h = m.mass2 * m.length1 * m.lc2
    m22 = m.inertia2 + m.mass2 * m.lc2**2
    m11 = m.inertia1 + m.mass1 * m.lc1**2 + m.mass2 * m.length1**2 + m22
    a = m.gravity * (m.mass1 * m.lc1 + m.mass2 * m.length1)
    b = m.gravity * m.mass2 * m.lc2
    fr = np.array([m.friction1, m.friction2])

    def forward(q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        c2, s2 = np.cos(q[1]), np.sin(q[1])
        mass = np.array([[m11 + 2.0 * h * c2, m22 + h * c2], [m22 + h * c2, m22]])
        v = np.array([-h * s2 * qd[1] * (2.0 * qd[0] + qd[1]), h * s2 * qd[0] ** 2]) + fr * qd
        c12 = b * np.cos(q[0] + q[1])
        g = np.array([a * np.cos(q[0]) + c12, c12])
        return np.linalg.solve(mass, tau - v - g)

    return forward


def _rk4_arrays(f: Callable[[np.ndarray, np.ndarray], np.ndarray], dt: float) -> Callable:
    """Classical RK4 on numpy state vectors around an accel(q, qd) function."""
    h = 0.5 * dt
    s = dt / 6.0

    def step(q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a1 = f(q, qd)
        v2 = qd + h * a1
        a2 = f(q + h * qd, v2)
        v3 = qd + h * a2
        a3 = f(q + h * v2, v3)
        v4 = qd + dt * a3
        a4 = f(q + dt * v3, v4)
        return q + s * (qd + 2.0 * v2 + 2.0 * v3 + v4), qd + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4)

    return step


def build_cases(model: LegModel, dt: float = 1e-3, sim_s: float = 10.0) -> list[Case]:
    """Every timed case; the first row of each group is exo_ros (the ratio baseline)."""
    leg = LegDynamics(model)
    q1, q2, w1, w2, t1, t2 = -1.2, 0.4, 0.7, -1.1, 3.0, 0.5
    qa, va, ta = np.array([q1, q2]), np.array([w1, w2]), np.array([t1, t2])
    state: State = (q1, q2, w1, w2)
    steps = round(sim_s / dt)
    sim = f"{sim_s:g} s sim @ {1 / dt:g} Hz"
    cases = [
        Case("G", "exo_ros gravity", lambda: leg.gravity(q1, q2)),
        Case("M", "exo_ros mass_matrix", lambda: leg.mass_matrix(q2)),
        Case("forward", "exo_ros forward", lambda: leg.forward(q1, q2, w1, w2, t1, t2)),
        Case("RK4 step", "exo_ros rk4_step", lambda: rk4_step(leg, state, (t1, t2), dt)),
    ]

    def exo_loop() -> State:
        x = state
        for _ in range(steps):
            x = rk4_step(leg, x, (t1, t2), dt)
        return x

    cases += [
        Case(sim, "exo_ros rk4_step loop", exo_loop, steps),
        Case(
            sim,
            "exo_ros simulate_rk4 (records)",
            lambda: simulate_rk4(model, sim_s, dt, state, (t1, t2)),
            steps,
        ),
    ]
    npf = _numpy_forward(leg)
    cases.append(Case("forward", "numpy 2×2 np.linalg.solve", lambda: npf(qa, va, ta)))
    np_step = _rk4_arrays(lambda q, qd: npf(q, qd, ta), dt)
    cases.append(Case("RK4 step", "numpy 2×2 RK4", lambda: np_step(qa, va)))
    cases += _pinocchio_cases(model, qa, va, ta, dt, steps, sim)
    cases += _mujoco_cases(model, qa, va, ta, dt, steps, sim)
    return cases


def _pinocchio_cases(
    model: LegModel,
    qa: np.ndarray,
    va: np.ndarray,
    ta: np.ndarray,
    dt: float,
    steps: int,
    sim: str,
) -> list[Case]:
    """Pinocchio per-call Python bindings, inputs pre-built as arrays (their best case)."""
    try:
        import pinocchio as pin
    except ImportError:
        return []
    pm, pd = build_pinocchio(model)
    b = np.array([model.friction1, model.friction2])
    aba, gg, crba = pin.aba, pin.computeGeneralizedGravity, pin.crba
    tf = ta - b * va  # friction as a torque, outside the timed call
    step = _rk4_arrays(lambda q, qd: aba(pm, pd, q, qd, ta - b * qd), dt)

    def loop() -> np.ndarray:
        q, qd = qa, va
        for _ in range(steps):
            q, qd = step(q, qd)
        return q

    return [
        Case("G", "pinocchio computeGeneralizedGravity", lambda: gg(pm, pd, qa)),
        Case("M", "pinocchio crba", lambda: crba(pm, pd, qa)),
        Case("forward", "pinocchio aba (τ − bq̇ precomputed)", lambda: aba(pm, pd, qa, va, tf)),
        Case("RK4 step", "pinocchio aba + numpy RK4", lambda: step(qa, va)),
        Case(sim, "pinocchio aba + numpy RK4 loop", loop, steps),
    ]


def _mujoco_cases(
    model: LegModel,
    qa: np.ndarray,
    va: np.ndarray,
    ta: np.ndarray,
    dt: float,
    steps: int,
    sim: str,
) -> list[Case]:
    """MuJoCo: the minimal pipeline stages for G and M, mj_forward, mj_step (RK4), rollout."""
    try:
        import mujoco
    except ImportError:
        return []
    mm, md = build_mujoco(model, dt)
    fwd, step = mujoco.mj_forward, mujoco.mj_step
    full = np.zeros((2, 2))
    md.qpos[:], md.qvel[:], md.qfrc_applied[:] = qa, va, ta

    g_out = np.zeros(2)

    def grav() -> np.ndarray:
        return mujoco_gravity(mm, md, qa, g_out)

    def mass() -> np.ndarray:
        return mujoco_mass(mm, md, qa, full)

    def forward() -> np.ndarray:
        md.qpos[:] = qa
        md.qvel[:] = va
        md.qfrc_applied[:] = ta
        fwd(mm, md)
        return md.qacc

    def one_step() -> None:
        md.qpos[:] = qa
        md.qvel[:] = va
        step(mm, md)

    def loop() -> None:
        md.qpos[:] = qa
        md.qvel[:] = va
        md.qfrc_applied[:] = ta
        for _ in range(steps):
            step(mm, md)

    cases = [
        Case("G", "mujoco kinematics+comPos+comVel+mj_rne", grav),
        Case("M", "mujoco kinematics+comPos+mj_crb+mj_fullM", mass),
        Case("forward", "mujoco mj_forward", forward),
        Case("RK4 step", "mujoco mj_step (RK4)", one_step),
        Case(sim, "mujoco mj_step loop (RK4)", loop, steps),
    ]
    try:
        from mujoco import rollout
    except ImportError:
        return cases
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x0 = np.zeros(mujoco.mj_stateSize(mm, spec))
    md.qpos[:], md.qvel[:], md.time = qa, va, 0.0
    mujoco.mj_getState(mm, md, x0, spec)
    ctrl = np.tile(ta, (1, steps, 1))
    qfrc = int(mujoco.mjtState.mjSTATE_QFRC_APPLIED)
    out = np.empty((1, steps, x0.size))

    def native() -> np.ndarray:
        rollout.rollout(
            [mm],
            [md],
            x0[None],
            ctrl,
            control_spec=qfrc,
            state=out,
            nstep=steps,
            skip_checks=True,
        )
        return out

    cases.append(Case(sim, "mujoco rollout (C loop, info)", native, steps))
    return cases


def run_benchmark(cases: list[Case], repeat: int = 7, target_s: float = 0.05) -> list[Timing]:
    """Best-of-`repeat` per-call time, repeats interleaved across cases so drift hits all."""
    numbers = []
    for case in cases:
        t = timeit.Timer(case.fn)
        number, _ = t.autorange()  # fills ≥ 0.2 s; scale to target_s per repeat
        single = t.timeit(number) / number
        numbers.append(max(1, int(target_s / max(single, 1e-9))))
    best = [math.inf] * len(cases)
    for _ in range(repeat):
        for i, case in enumerate(cases):
            dt = timeit.Timer(case.fn).timeit(numbers[i]) / numbers[i]
            best[i] = min(best[i], dt / case.calls)
    baselines: dict[str, float] = {}
    for case, t in zip(cases, best, strict=True):
        baselines.setdefault(case.group, t)  # first row of a group is exo_ros
    order = list(baselines)  # groups in first-appearance order; stable sort keeps exo_ros first
    rows = sorted(zip(cases, best, strict=True), key=lambda ct: order.index(ct[0].group))
    return [Timing(c.group, c.name, t * 1e6, t / baselines[c.group]) for c, t in rows]


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def cpu_name() -> str:
    """CPU model from /proc/cpuinfo (Linux), else platform.machine()."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def versions() -> dict[str, str]:
    """Interpreter, numpy and (when installed) engine versions."""
    out = {"python": platform.python_version(), "numpy": np.__version__}
    for mod, key in (("pinocchio", "pin"), ("mujoco", "mujoco")):
        try:
            out[key] = __import__(mod).__version__
        except ImportError:
            out[key] = "absent"
    return out


def markdown(
    agreements: list[Agreement],
    sim: dict[str, float] | None,
    timings: list[Timing],
    meta: dict[str, Any],
) -> str:
    """The report as Markdown tables (what bench/README.md quotes)."""
    lines = [
        f"Measured {meta['date']} on {meta['machine']} ({meta['cpus']} CPUs), "
        + ", ".join(f"{k} {v}" for k, v in meta["versions"].items())
        + ".",
        "",
    ]
    if agreements:
        lines += [
            f"Cross-check at {meta['states']} random states (max over states):",
            "",
            "| engine | quantity | max abs err | max rel err |",
            "| --- | --- | ---: | ---: |",
        ]
        lines += [
            f"| {a.engine} | {a.quantity} | {a.max_abs:.2e} | {a.max_rel:.2e} |" for a in agreements
        ]
        lines.append("")
    if sim:
        lines += [
            f"{sim['duration_s']:g} s RK4 @ dt = {sim['dt_s']:g} s, exo_ros vs mujoco: "
            f"max |Δq| = {sim['max_abs_q_rad']:.2e} rad, max |Δq̇| = "
            f"{sim['max_abs_qd_rad_s']:.2e} rad/s (q spans {sim['range_q_rad']:.2f} rad).",
            "",
        ]
    lines += [
        "| operation | implementation | µs / call | ÷ exo_ros (same run) |",
        "| --- | --- | ---: | ---: |",
    ]
    for t in timings:
        lines.append(f"| {t.group} | {t.name} | {t.us_per_call:.3g} | {t.ratio_to_baseline:.2f} |")
    lines.append("")
    lines.append("Sim rows: µs per 1 ms step. Ratio > 1: slower than exo_ros.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """CLI entry: cross-check (when engines exist), benchmark, print Markdown or JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--quick", action="store_true", help="fewer repeats and states")
    p.add_argument("--repeat", type=int, default=None, help="best-of-N repeats (default 7)")
    p.add_argument("--states", type=int, default=None, help="random states (default 2000)")
    p.add_argument("--no-crosscheck", action="store_true")
    args = p.parse_args(argv)
    repeat = args.repeat or (3 if args.quick else 7)
    states = args.states or (200 if args.quick else 2000)
    model = bench_model()
    vers = versions()
    agreements: list[Agreement] = []
    sim: dict[str, float] | None = None
    if not args.no_crosscheck:
        if vers["pin"] != "absent":
            agreements += crosscheck_pinocchio(model, states)
        if vers["mujoco"] != "absent":
            agreements += crosscheck_mujoco(model, states)
            sim = crosscheck_simulation(model)
    timings = run_benchmark(
        build_cases(model, sim_s=2.0 if args.quick else 10.0),
        repeat,
        target_s=0.02 if args.quick else 0.05,
    )
    meta = {
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.system()} {platform.machine()}, {cpu_name()}",
        "cpus": os.cpu_count(),
        "states": states,
        "repeat": repeat,
        "versions": vers,
        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    if args.json:
        print(
            json.dumps(
                {
                    "meta": meta,
                    "crosscheck": [asdict(a) for a in agreements],
                    "simulation": sim,
                    "timings": [asdict(t) for t in timings],
                },
                indent=2,
            )
        )
    else:
        print(markdown(agreements, sim, timings, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
