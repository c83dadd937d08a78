"""`exo_model` as a user runs it: a subprocess, its output and its exit status."""

import json
import subprocess
import sys

import pytest
from paths import PATIENTS


def run(*args, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "exo_ros.cli.exo_model", *args],
        capture_output=True, text=True, timeout=120,
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_params_json_keys_and_values():
    data = json.loads(run("params", "--mass", "90", "--height", "1.90", "--json").stdout)
    p, c = data["parameters"], data["coefficients"]
    assert set(p) >= {"L1", "L2", "m1", "m2", "I1", "I2", "rho", "c"}
    assert set(c) >= {"M11_const", "M11_cos", "M12_const", "M12_cos", "M22", "G1_cos_th1",
                      "G1_cos_th12", "G2_cos_th12", "V1_sin_th1d_th2d", "V1_sin_th2d2",
                      "V2_sin_th1d2"}
    assert p["rho"] == pytest.approx(1071.6, abs=0.05)  # SI: kg/m³
    assert c["G1_cos_th1"] == pytest.approx(19.0664, abs=1e-4)


def test_params_from_patient_file_equals_mass_height():
    a = json.loads(run("params", "--patient", str(PATIENTS / "subject2_65kg_170cm.yaml"),
                       "--json").stdout)
    b = json.loads(run("params", "--mass", "65", "--height", "1.70", "--json").stdout)
    assert a["coefficients"] == b["coefficients"]


def test_params_text_shows_eq28():
    out = run("params", "--mass", "90", "--height", "1.90").stdout
    assert "19.0664 cos th1" in out and "M22 = 0.0566" in out


def test_linearize_json():
    data = json.loads(run("linearize", "--mass", "90", "--height", "1.90", "--json").stdout)
    for key in ("A", "B", "C", "eigenvalues", "controllability_rank", "observability_rank"):
        assert key in data
    assert data["controllability_rank"] == 4 and data["observability_rank"] == 4
    assert data["A"][1][2] == pytest.approx(15.867, abs=1e-3)


def test_linearize_paper_style_reproduces_eq33():
    data = json.loads(run("linearize", "--mass", "90", "--height", "1.90", "--paper-style",
                          "--paper-m11", "1.08396", "--json").stdout)
    assert data["A"][1][0] == pytest.approx(-20.2072, abs=1e-4)
    assert data["B"][3][1] == pytest.approx(17.6830, abs=1e-3)


def test_linearize_at_pose_uses_anatomical_degrees():
    data = json.loads(run("linearize", "--mass", "90", "--height", "1.90", "--knee", "90",
                          "--ankle", "-90", "--json").stdout)
    # Seated, knee flexed 90° and foot in line: that is the hanging pose.
    assert data["operating_point"]["x0"][0] == pytest.approx(-1.5707963, abs=1e-6)
    assert data["operating_point"]["u0"] == pytest.approx([0, 0], abs=1e-9)


def test_feasibility_shows_the_straight_knee_cannot_be_held():
    out = run("feasibility", "--mass", "90", "--height", "1.90").stdout
    # Worst case over the ankle's range: a plantarflexed foot adds to the straight knee's 19.07.
    assert "CANNOT HOLD" in out.split("knee:")[1].splitlines()[0]
    assert "needs more than 15 N m from 0.0 to" in out
    data = json.loads(run("feasibility", "--mass", "90", "--height", "1.90", "--json").stdout)
    assert data["knee"]["feasible"] is False
    assert data["knee"]["infeasible_ranges"][0][0] == pytest.approx(0.0)
    assert data["knee"]["peak_torque"] > 19.07
    assert data["ankle"]["feasible"] is True
    strict = run("feasibility", "--mass", "90", "--height", "1.90", "--strict", check=False)
    assert strict.returncode == 1
    small = run("feasibility", "--mass", "50", "--height", "1.50", "--strict", check=False)
    assert small.returncode == 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["params", "--mass", "900", "--height", "1.9"], "--mass (patient.mass_kg): 900 outside"),
        (["params", "--mass", "90"], "give --patient FILE or both --mass KG and --height M"),
        (["params", "--patient", "/nonexistent.yaml"], "/nonexistent.yaml: cannot read"),
        (["params", "--mass", "90", "--height", "1.9", "--table", "x"], "not one of"),
    ],
)
def test_errors_exit_2_with_one_line(args, needle):
    proc = run(*args, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_patient_file_names_file_and_key(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text((PATIENTS / "subject1_90kg_190cm.yaml").read_text()
                   .replace("height_m: 1.90", "height_m: 3.5"))
    proc = run("params", "--patient", str(bad), check=False)
    assert proc.returncode == 2
    assert f"{bad}: patient.height_m: 3.5 outside the allowed range [0.8, 2.3]" in proc.stderr
