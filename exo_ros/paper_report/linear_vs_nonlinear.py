"""Section 5: the linear models against the nonlinear one (Figs. 14–18)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from exo_ros.model.dynamics import LegDynamics, LegModel
from exo_ros.model.linear import LinearModel
from exo_ros.paper_report.markdown import _table
from exo_ros.paper_report.paper_values import TAU1_SWEEP
from exo_ros.paper_report.runs import DEG, _equilibrium, _knee_mode, linear_steady_state


def _linear_vs_nonlinear_section(
    cases: Sequence[tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]],
    model: LegModel,
    exact: LinearModel,
    paper: LinearModel,
) -> list[str]:
    rows = []
    for case, series in cases:
        _, xn = series["nonlinear"]
        for label in ("linear, exact", "linear, paper Eq. (33)"):
            _, xl = series[label]
            n = min(len(xn), len(xl))
            d1 = np.max(np.abs(xl[:n, 0] - xn[:n, 0])) * DEG
            d2 = np.max(np.abs(xl[:n, 2] - xn[:n, 2])) * DEG
            rows.append([case, label, f"{d1:.2f}", f"{d2:.2f}"])
    ss_rows = []
    dyn = LegDynamics(model)
    for tau in [(t, 0.0) for t in TAU1_SWEEP[1::2]] + [(0.0, t) for t in (1.0, 2.0, 2.5)]:
        eq = _equilibrium(dyn, tau)
        ss_e = linear_steady_state(exact, tau)
        ss_p = linear_steady_state(paper, tau)
        eq_s = "none" if eq is None else f"{eq[0] * DEG:.2f}, {eq[1] * DEG:.2f}"
        ss_rows.append([
            f"{tau[0]:g}, {tau[1]:g}", eq_s, f"{ss_e[0] * DEG:.2f}, {ss_e[1] * DEG:.2f}",
            f"{ss_p[0] * DEG:.2f}, {ss_p[1] * DEG:.2f}",
        ])
    knee_e = _knee_mode(exact.A)
    knee_p = _knee_mode(paper.A)
    ratio = knee_p.eigenvalue.real / knee_e.eigenvalue.real
    return [
        "## 5. Linear vs nonlinear model (Figs. 14–18)",
        "",
        "The paper starts its linear model at θ1(0) = θ2(0) = 90° (deviations from hanging). "
        "θ1 + 90° is the horizontal shank of the nonlinear run, but θ2 is *relative* and is not "
        "shifted by the change of reference: θ2(0) = 90° is a foot at right angles to the shank, "
        "while the nonlinear Fig. 5 starts with θ2 = 0. So Figs. 14 and 5 do not start from the "
        "same state; the consistent linear initial condition is (90°, 0°), shown here too. "
        "Maximum deviation from the nonlinear model over the run (degrees):",
        "",
        *_table(["initial condition", "linear model", "largest Δθ1", "largest Δθ2"], rows),
        "",
        f"The paper-style knee mode decays {ratio:.1f}× faster than the exact one "
        f"(σ = {-knee_p.eigenvalue.real:.3f} vs {-knee_e.eigenvalue.real:.3f} 1/s): that is the "
        "paper's remark that the linear model \"loses energy faster\" — an artefact of the "
        "decoupled approximation, not of linearisation.",
        "",
        "Steady states under constant torque (θ1, θ2 in degrees): the linear models are "
        "identical statically, and drift from the nonlinear equilibria as torques grow "
        "(they linearise cos θ about hanging):",
        "",
        *_table(["τ1, τ2 [N·m]", "nonlinear (analytic)", "linear exact", "linear paper-style"],
                ss_rows),
        "",
    ]

