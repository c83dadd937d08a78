"""Sections 6 and 7: the other subjects (Figs. 10–13, 19–22) and torque feasibility."""

from __future__ import annotations

import math
from collections.abc import Sequence

from exo_ros.model.dynamics import LegDynamics, LegModel
from exo_ros.model.feasibility import JointFeasibility
from exo_ros.model.linear import linearize
from exo_ros.paper_report.markdown import _table
from exo_ros.paper_report.runs import SweepRun, _knee_mode, swing_facts


def _subjects_section(
    subjects: Sequence[tuple[float, float]],
    models: Sequence[LegModel],
    sweeps: Sequence[tuple[list[SweepRun], list[SweepRun]]],
    duration: float,
) -> list[str]:
    rows = []
    for (m, h), model, (s1, s2) in zip(subjects, models, sweeps, strict=True):
        c = model.coefficients
        none1 = [f"{r.tau[0]:g}" for r in s1 if r.equilibrium is None]
        none2 = [f"{r.tau[1]:g}" for r in s2 if r.equilibrium is None]
        away = sum(r.ran_away for r in s1 + s2)
        knee = _knee_mode(linearize(model).A)
        free = swing_facts(s1[0].traj, duration, LegDynamics(model).equilibrium(0.0, 0.0))
        rows.append([
            f"{m:g} kg, {h:.2f} m", f"{c.G1_cos_th1:.3f}", f"{c.G2_cos_th12:.3f}",
            ", ".join(none1) or "none", ", ".join(none2) or "none", str(away),
            f"{free.first_period:.3f}", f"{knee.period:.3f}", f"{-knee.eigenvalue.real:.3f}",
        ])
    return [
        "## 6. Other subjects (Figs. 10–13 nonlinear, 19–22 linear)",
        "",
        "Same torque vectors as for the 90 kg subject. For lighter subjects the gravity torques a "
        "and b are smaller than the largest test torques, so some runs have no equilibrium and "
        "the link spins (dotted in the figures): this is likely the \"many more nonlinearities\" "
        "the paper reports. The linear models (Figs. 19–22) show a steady state for every "
        "torque, including those with no physical equilibrium.",
        "",
        *_table(
            ["subject", "a [N·m]", "b [N·m]", "τ1 without equilibrium", "τ2 without equilibrium",
             "runs that spin", "first swing period [s]", "linear knee period [s]",
             "linear knee σ [1/s]"],
            rows,
        ),
        "",
    ]



def _fmt_ranges(res: JointFeasibility) -> str:
    if not res.infeasible_ranges:
        return "none"
    return ", ".join(
        f"{math.degrees(lo):.1f}°…{math.degrees(hi):.1f}°" for lo, hi in res.infeasible_ranges
    )



def _feasibility_section(
    results: Sequence[tuple[str, JointFeasibility, JointFeasibility]], motor_torque: float
) -> list[str]:
    rows = []
    for label, knee, ankle in results:
        for res in (knee, ankle):
            rows.append([
                label, res.joint, f"{res.peak_torque:.2f}", f"{math.degrees(res.peak_angle):.1f}",
                f"{res.torque_limit:g}", "yes" if res.feasible else "**no**", _fmt_ranges(res),
            ])
    label, knee, _ = results[0]
    verdict = (
        f"With {motor_torque:g} N·m motors the {label} subject's knee **cannot be held** over "
        f"knee flexion {_fmt_ranges(knee)} (peak {knee.peak_torque:.1f} N·m at "
        f"{math.degrees(knee.peak_angle):.0f}°, near the straight knee where the shank is "
        "horizontal); it can be held only with more flexion."
        if not knee.feasible
        else f"With {motor_torque:g} N·m motors the {label} subject's knee can be held everywhere."
    )
    return [
        "## 7. Torque feasibility (seated, thigh horizontal)",
        "",
        "Static holding torque = gravity torque, worst case over the other joint's range "
        "(knee 0…120° flexion, ankle −40…+20° dorsiflexion), against the motor limit.",
        "",
        *_table(["subject", "joint", "peak [N·m]", "at [deg]", "limit [N·m]", "feasible",
                 "infeasible range"], rows),
        "",
        verdict,
        "",
    ]

