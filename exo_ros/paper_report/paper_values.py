"""The paper's printed values, the only hard-coded numbers of the report, and its inputs
(torque sweeps, initial conditions) as the paper gives them.
"""

from __future__ import annotations

import math

import numpy as np

from exo_ros.model.dynamics import Coefficients

#: Eq. (28) as printed, for 90 kg / 1.90 m (V signs and values as printed, errors included).
PAPER_EQ28 = Coefficients(
    M11_const=0.8133,
    M11_cos=0.2706,
    M12_const=0.0616,
    M12_cos=0.1353,
    M22=0.0616,
    V1_sin_th1d_th2d=-0.1231,
    V1_sin_th2d2=+0.1353,
    V2_sin_th1d2=0.1353,
    b1=0.3,
    b2=0.3,
    G1_cos_th1=19.0664,
    G1_cos_th12=2.8373,
    G2_cos_th12=2.8373,
)

#: Eq. (33) as printed (A44 = −5.3099 is a typo for −5.3049, see PAPER_O2).
PAPER_EQ33_A = np.array(
    [
        [0.0, 1.0, 0.0, 0.0],
        [-20.2072, -0.2768, -2.6176, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [-50.1722, 0.0, -50.1722, -5.3099],
    ]
)

PAPER_EQ33_B = np.array([[0.0, 0.0], [0.9225, 0.0], [0.0, 0.0], [0.0, 17.6830]])

#: M11(0) that reproduces the printed row 2 of Eq. (33) (it contains the larger I2 of Eq. (28)).
PAPER_ROW2_M11 = 1.08396

#: Section 4 matrices as printed, with the number of decimals they are printed to.
PAPER_CO1 = (
    np.array(
        [
            [0, 0.9225, -0.2553, -18.5714],
            [0.9225, -0.2553, -18.5714, 10.2993],
            [0, 0, 0, -46.2861],
            [0, 0, -46.2861, 258.3534],
        ]
    ),
    4,
)

PAPER_CO2 = (
    np.array(
        [
            [0, 0, 0, -46.3],
            [0, 0, -46.3, 258.4],
            [0, 17.7, -93.8, -389.6],
            [17.7, -93.8, -389.6, 6773.1],
        ]
    ),
    1,
)

PAPER_O1 = (
    np.array(
        [
            [1, 0, 0, 0],
            [0, 1, 0, 0],
            [-20.2072, -0.2768, -2.6176, 0],
            [5.5926, -20.1306, 0.7244, -2.6176],
        ]
    ),
    4,
)

PAPER_O2 = (
    np.array(
        [
            [0, 0, 1, 0],
            [0, 0, 0, 1],
            [-50.1722, 0, -50.1722, -5.3049],
            [-266.1583, -50.1722, 266.1583, -22.0303],
        ]
    ),
    4,
)

#: Torque vectors of Eqs. (31) and (32) (the latter is empty in the paper; the text says 0–2.5;
#: 1.2 N·m is added because the paper claims instability beyond it).
TAU1_SWEEP = tuple(float(v) for v in range(0, 19, 2))

TAU2_SWEEP = (0.0, 0.25, 0.5, 0.75, 1.0, 1.2, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5)

#: The paper's linear-model initial condition: θ1(0) = θ2(0) = 90° (deviations from hanging).
PAPER_LINEAR_X0 = (math.radians(90.0), 0.0, math.radians(90.0), 0.0)

#: A small initial deflection where linear and nonlinear models should agree.
SMALL_X0 = (math.radians(10.0), 0.0, 0.0, 0.0)

