"""`exo_model`: the patient-specific leg model from the command line.

Subcommands: params, linearize, feasibility, report, urdf, identify. Angles on the command
line are anatomical degrees (knee flexion, ankle dorsiflexion); JSON output is SI (rad, N·m, kg,
m) in the model's frame unless a key says otherwise. Errors exit with status 2 and one line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from exo_ros.errors import ExoError
from exo_ros.patient import (
    PAPER_MOTOR_TORQUE,
    Patient,
    load_patient_file,
    validate_patient,
)
from exo_ros.schema import ConfigError

#: Defaults for a patient given only by mass and height (same as the shipped patient files).
DEFAULT_LIMITS = {
    "joint_limits.knee.min_position": 0.0,
    "joint_limits.knee.max_position": math.radians(120.0),
    "joint_limits.knee.max_velocity": 2.0,
    "joint_limits.knee.max_effort": PAPER_MOTOR_TORQUE,
    "joint_limits.ankle.min_position": math.radians(-40.0),
    "joint_limits.ankle.max_position": math.radians(20.0),
    "joint_limits.ankle.max_velocity": 2.0,
    "joint_limits.ankle.max_effort": PAPER_MOTOR_TORQUE,
}


def _add_patient_args(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("patient (a file, or mass and height)")
    group.add_argument("--patient", type=Path, help="patient parameters YAML")
    group.add_argument("--mass", type=float, help="body mass, kg")
    group.add_argument("--height", type=float, help="body height, m")
    group.add_argument(
        "--table", default="paper", help="segment table: paper, winter, de_leva_male, ..."
    )
    group.add_argument("--added-shank", type=float, default=0.13, help="exo mass on shank, kg")
    group.add_argument("--added-foot", type=float, default=0.70, help="exo mass on foot, kg")
    group.add_argument("--thigh-pitch", type=float, default=0.0, help="thigh pitch, degrees")


def _patient(args: argparse.Namespace) -> Patient:
    if args.patient is not None:
        if args.mass is not None or args.height is not None:
            raise ConfigError("give either --patient or --mass/--height, not both")
        return load_patient_file(args.patient)
    if args.mass is None or args.height is None:
        raise ConfigError("give --patient FILE or both --mass KG and --height M")
    params: dict[str, Any] = {
        "patient.id": "cli",
        "patient.mass_kg": args.mass,
        "patient.height_m": args.height,
        "patient.side": "right",
        "patient.segment_table": args.table,
        "patient.thigh_pitch": math.radians(args.thigh_pitch),
        "added_mass.shank_kg": args.added_shank,
        "added_mass.foot_kg": args.added_foot,
        **DEFAULT_LIMITS,
    }
    names = {
        "patient.mass_kg": "--mass",
        "patient.height_m": "--height",
        "patient.segment_table": "--table",
        "patient.thigh_pitch": "--thigh-pitch",
        "added_mass.shank_kg": "--added-shank",
        "added_mass.foot_kg": "--added-foot",
    }
    try:
        return validate_patient(params, "command line")
    except ConfigError as exc:
        message = str(exc)
        for key, flag in names.items():
            message = message.replace(f": {key}:", f": {flag} ({key}):")
        raise ConfigError(message) from None


def _matrix(m: Any) -> list[list[float]]:
    return [[float(v) for v in row] for row in m]


def cmd_params(args: argparse.Namespace) -> int:
    """Every derived parameter and the Eq. (28) coefficients."""
    patient = _patient(args)
    a = patient.anthropometry()
    model = patient.leg_model()
    coeffs = model.coefficients
    rows = a.segment_rows()
    data = {
        "patient": {"id": patient.id, "mass_kg": patient.mass_kg, "height_m": patient.height_m,
                    "segment_table": patient.segment_table},
        "parameters": {
            "L1": model.length1, "L2": model.length2, "m1": model.mass1, "m2": model.mass2,
            "I1": model.inertia1, "I2": model.inertia2, "lc1": model.lc1, "lc2": model.lc2,
            "rho": a.density, "c": a.ponderal_index, "b1": model.friction1,
            "b2": model.friction2, "g": model.gravity,
            "shank_segment_mass": a.shank_segment_mass, "foot_segment_mass": a.foot_segment_mass,
            "shank_radii": list(a.shank_radii), "foot_radii": list(a.foot_radii),
        },
        "coefficients": {name: getattr(coeffs, name) for name in coeffs.__slots__},
        "sources": {row["field"]: row["source"] for row in rows},
        "gravity_scale": {"knee": patient.gravity_scale[0], "ankle": patient.gravity_scale[1],
                          "source": "identified" if patient.gravity_scale != (1.0, 1.0)
                          else "default"},
    }
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    p = data["parameters"]
    c = coeffs
    print(f"Patient {patient.id}: {patient.mass_kg:g} kg, {patient.height_m:g} m, "
          f"segment table {patient.segment_table}")
    print(f"  ponderal index c = {p['c']:.5f} m/kg^(1/3), density rho = {p['rho']:.1f} kg/m^3")
    print(f"  shank: L1 = {p['L1']:.4f} m, m1 = {p['m1']:.4f} kg, lc1 = {p['lc1']:.4f} m, "
          f"I1 = {p['I1']:.6f} kg m^2  (link: segment + exoskeleton)")
    print(f"  foot:  L2 = {p['L2']:.4f} m, m2 = {p['m2']:.4f} kg, lc2 = {p['lc2']:.4f} m, "
          f"I2 = {p['I2']:.6f} kg m^2")
    print("Segments (the body alone; a measured field replaces its estimate):")
    for row in rows:
        print(f"  {row['field']:20s} {row['value']:10.6f} {row['unit']:7s} {row['source']:9s} "
              f"({row['how']})")
    if patient.gravity_scale != (1.0, 1.0):
        print(f"  gravity scale (identified): knee {patient.gravity_scale[0]:g}, ankle "
              f"{patient.gravity_scale[1]:g} (in G below)")
    print("Equation (28) form (model frame):")
    print(f"  M11 = {c.M11_const:.4f} + {c.M11_cos:.4f} cos th2")
    print(f"  M12 = M21 = {c.M12_const:.4f} + {c.M12_cos:.4f} cos th2")
    print(f"  M22 = {c.M22:.4f}")
    print(f"  V1 = {c.V1_sin_th1d_th2d:.4f} sin th2 th1' th2' {c.V1_sin_th2d2:+.4f} sin th2 th2'^2"
          f" + {c.b1:g} th1'")
    print(f"  V2 = {c.V2_sin_th1d2:.4f} sin th2 th1'^2 + {c.b2:g} th2'")
    print(f"  G1 = {c.G1_cos_th1:.4f} cos th1 + {c.G1_cos_th12:.4f} cos(th1 + th2)")
    print(f"  G2 = {c.G2_cos_th12:.4f} cos(th1 + th2)")
    return 0


def cmd_linearize(args: argparse.Namespace) -> int:
    """A, B, C, eigenvalues and ranks at the hanging pose or at --knee/--ankle."""
    import numpy as np

    from exo_ros.model.linear import HANGING, analyze, linearize, linearize_paper_style

    patient = _patient(args)
    model = patient.leg_model()
    if args.knee is None and args.ankle is None:
        q = HANGING
    else:
        leg = patient.joint_space_leg()
        q = leg.frame.to_model(math.radians(args.knee or 0.0), math.radians(args.ankle or 0.0))
    if args.paper_style:
        lin = linearize_paper_style(model, q, m11=args.paper_m11)
    else:
        if args.paper_m11 is not None:
            raise ConfigError("--paper-m11 only applies with --paper-style")
        lin = linearize(model, q)
    an = analyze(lin)
    eig = [complex(m.eigenvalue) for m in an.modes]
    data = {
        "style": lin.style,
        "frame": "model: x = [theta1, theta1_dot, theta2, theta2_dot], u = [tau1, tau2]",
        "operating_point": {"x0": list(lin.x0), "u0": [float(v) for v in lin.u0]},
        "A": _matrix(lin.A),
        "B": _matrix(lin.B),
        "C": _matrix(lin.C),
        "eigenvalues": [[z.real, z.imag] for z in eig],
        "modes": [
            {"natural_frequency": m.natural_frequency, "damping_ratio": m.damping_ratio,
             "period": None if math.isinf(m.period) else m.period}
            for m in an.modes
        ],
        "controllability_rank": an.controllability_rank,
        "observability_rank": an.observability_rank,
        "controllability_rank_per_input": list(an.controllability_rank_per_input),
        "observability_rank_per_output": list(an.observability_rank_per_output),
    }
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    np.set_printoptions(precision=4, suppress=True, linewidth=100)
    print(f"Linearisation ({lin.style}) at theta1 = {math.degrees(q[0]):.2f} deg, "
          f"theta2 = {math.degrees(q[1]):.2f} deg (model frame), u0 = "
          f"({lin.u0[0]:.4f}, {lin.u0[1]:.4f}) N m")
    print("A =\n", lin.A, "\nB =\n", lin.B, "\nC =\n", lin.C, sep="")
    print("modes:")
    for m in an.modes[::2] if len(an.modes) == 4 else an.modes:
        z = m.eigenvalue
        print(f"  {z.real:.5f} +/- {abs(z.imag):.5f}j  wn = {m.natural_frequency:.4f} rad/s  "
              f"zeta = {m.damping_ratio:.4f}  T = {m.period:.4f} s")
    print(f"controllability rank {an.controllability_rank} (per input "
          f"{an.controllability_rank_per_input}), observability rank {an.observability_rank} "
          f"(per output {an.observability_rank_per_output})")
    return 0


def cmd_feasibility(args: argparse.Namespace) -> int:
    """Where the motors cannot hold the leg against gravity over the range of motion."""
    from exo_ros.model.feasibility import torque_feasibility

    patient = _patient(args)
    leg = patient.joint_space_leg()
    knee, ankle = patient.limits["knee"], patient.limits["ankle"]
    limits = (args.motor_torque, args.motor_torque)
    results = torque_feasibility(
        leg, (knee.min_position, knee.max_position), (ankle.min_position, ankle.max_position),
        limits,
    )
    data = {
        r.joint: {
            "torque_limit": r.torque_limit,
            "peak_torque": r.peak_torque,
            "peak_angle": r.peak_angle,
            "feasible": r.feasible,
            "infeasible_ranges": [list(x) for x in r.infeasible_ranges],
        }
        for r in results
    }
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print(f"Static holding torque against a {args.motor_torque:g} N m motor limit "
              f"(thigh pitch {math.degrees(patient.thigh_pitch):g} deg):")
        for r in results:
            verdict = "OK" if r.feasible else "CANNOT HOLD"
            print(f"  {r.joint}: peak {r.peak_torque:.2f} N m at {math.degrees(r.peak_angle):.1f} "
                  f"deg: {verdict}")
            for lo, hi in r.infeasible_ranges:
                print(f"    needs more than {r.torque_limit:g} N m from "
                      f"{math.degrees(lo):.1f} to {math.degrees(hi):.1f} deg")
    return 0 if all(r.feasible for r in results) or not args.strict else 1


def cmd_report(args: argparse.Namespace) -> int:
    """The paper's Section 3 reproduced as PNG plots and a Markdown summary."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from exo_ros.paper_report import write_report

    patient = _patient(args)
    path = write_report(Path(args.out), patient.mass_kg, patient.height_m,
                        motor_torque=args.motor_torque, patient=patient)
    print(f"report written to {path}")
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    """URDF of the patient's leg on stdout (or --out FILE)."""
    from exo_ros.urdf import leg_urdf

    text = leg_urdf(_patient(args), ros2_control=args.ros2_control)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    return 0


def _bag_patient(args: argparse.Namespace, session: Any
                 ) -> tuple[Patient, Any, str, dict[str, float]]:
    """The patient the session ran with (--patient, else the file stored with the bag), its
    parsed document, a label, and the torque limits to validate it against: its own, which
    were checked against the device when the session ran (exo_model does not know the device).
    """
    from exo_ros.patient import JOINT_NAMES
    from exo_ros.schema import parameters_of, parse_yaml, read_yaml

    if args.patient is not None:
        document, source = read_yaml(args.patient), str(args.patient)
    elif session.patient_yaml is not None:
        source = f"{args.bag}: {session.patient_source}"
        document = parse_yaml(session.patient_yaml, source)
    else:
        raise ConfigError(f"{args.bag}: no patient file stored with the bag: give --patient FILE "
                          "(the file the session ran with)")
    params = parameters_of(document, source)
    limits = {}
    for joint in JOINT_NAMES:
        value = params.get(f"joint_limits.{joint}.max_effort")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            limits[joint] = max(PAPER_MOTOR_TORQUE, float(value))
    return validate_patient(params, source, limits), document, source, limits


def cmd_identify(args: argparse.Namespace) -> int:
    """Gravity scales and friction from a session bag, with 95 % CIs; a patient-file override."""
    from exo_ros.model.frames import JointFrame
    from exo_ros.model.identify import (
        Selection,
        identify,
        override_values,
        patient_override_text,
    )
    from exo_ros.model.joint_space import JOINT_NAMES, JointSpaceLeg
    from exo_ros.patient import patient_schema
    from exo_ros.recording.session import load_session, slave_record
    from exo_ros.schema import parameters_of, parse_yaml

    selection = Selection(max_speed=args.max_speed, max_accel=args.max_accel)
    session = load_session(args.bag)
    patient, document, source, torque_limits = _bag_patient(args, session)
    body = JointSpaceLeg(patient.body_model(), JointFrame(patient.thigh_pitch))
    limits = [(patient.limits[j].min_position, patient.limits[j].max_position)
              for j in JOINT_NAMES]
    ident = identify(slave_record(session), body, limits, patient.friction,
                     patient.gravity_scale, selection)
    ranges = {field.name: field.range for field in patient_schema() if field.range}
    values = override_values(ident, ranges)
    if args.json:
        data = ident.to_json()
        data["patient"] = {"id": patient.id, "source": source}
        data["override"] = values
        data["written"] = str(args.out) if args.out else None
    else:
        print(f"Identified from {args.bag} (patient {patient.id}, {source}):")
        print(f"  used {ident.blocks_used} of {ident.blocks_total} blocks ({ident.used_s:.1f} s "
              f"of {ident.duration_s:.1f} s): {selection.describe()}")
        widen = math.sqrt((1 + ident.serial_correlation) / (1 - ident.serial_correlation))
        print(f"  residual RMS knee {ident.residual_rms[0]:.3f} N m, ankle "
              f"{ident.residual_rms[1]:.3f} N m; serial correlation "
              f"{ident.serial_correlation:.2f} (standard errors widened x{widen:.2f})")
        for line in ident.table():
            print("  " + line)
        print("  (coulomb.*: reported only, the control law does not compensate Coulomb "
              "friction)")
    if args.out:
        import datetime

        when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
        header = (f"exo_model identify {args.bag} ({when}): from {source}; "
                  f"{ident.used_s:.1f} s of slow motion or holds")
        text = patient_override_text(document, values, ident, header)
        # What is written must load exactly like any patient file.
        validate_patient(parameters_of(parse_yaml(text, str(args.out)), str(args.out)),
                         str(args.out), torque_limits)
        Path(args.out).write_text(text, encoding="utf-8")
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    changes = ", ".join(f"{k} {v:g}" for k, v in values.items())
    if args.out:
        print(f"patient file with the identified values written to {args.out}: {changes}")
    else:
        print(f"override (not written; --out FILE writes the patient file with it): {changes}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the tests and the docs)."""
    parser = argparse.ArgumentParser(prog="exo_model", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("params", help="derived parameters and Eq. (28) coefficients")
    _add_patient_args(p)
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_params)

    p = sub.add_parser("linearize", help="A, B, C, modes, controllability and observability")
    _add_patient_args(p)
    p.add_argument("--knee", type=float, help="operating point knee flexion, degrees")
    p.add_argument("--ankle", type=float, help="operating point ankle dorsiflexion, degrees")
    p.add_argument("--paper-style", action="store_true",
                   help="the paper's decoupled approximation (Eq. 25/33) instead of the exact one")
    p.add_argument("--paper-m11", type=float,
                   help="with --paper-style: M11 value to use (1.08396 reproduces Eq. 33 row 2)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_linearize)

    p = sub.add_parser("feasibility", help="can the motors hold the leg over the ROM?")
    _add_patient_args(p)
    p.add_argument("--motor-torque", type=float, default=PAPER_MOTOR_TORQUE,
                   help="motor torque limit at the joint, N m (default: the paper's 15)")
    p.add_argument("--strict", action="store_true", help="exit 1 when a joint cannot be held")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_feasibility)

    p = sub.add_parser("report", help="reproduce the paper's Section 3 (PNG + Markdown)")
    _add_patient_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--motor-torque", type=float, default=PAPER_MOTOR_TORQUE,
                   help="motor torque limit for the feasibility plot, N m")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("urdf", help="URDF of the patient's leg")
    _add_patient_args(p)
    p.add_argument("--out", help="write to this file instead of stdout")
    p.add_argument("--ros2-control", action="store_true",
                   help="add the <ros2_control> tag of the topic-based system "
                        "(JointStateTopicSystem on /slave/joint_commands and /slave/joint_states; "
                        "config/ros2_control/exo_controllers.yaml)")
    p.set_defaults(func=cmd_urdf)

    p = sub.add_parser("identify", help="gravity scales and friction from a session bag")
    p.add_argument("bag", type=Path, help="session bag (directory or .mcap)")
    p.add_argument("--patient", type=Path,
                   help="the patient file the session ran with (default: the one in the bag)")
    p.add_argument("--out", type=Path,
                   help="write the patient file with the identified values here")
    p.add_argument("--max-speed", type=float, default=1.0,
                   help="slowest motion used: |joint velocity| at most this, rad/s (1)")
    p.add_argument("--max-accel", type=float, default=0.3,
                   help="... and |joint acceleration| at most this, rad/s^2 (0.3)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_identify)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (2 with one line on any input error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ExoError, ValueError) as exc:
        print(f"exo_model: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
