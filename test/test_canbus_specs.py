"""MotorSpec validation and the model registry: wrong ranges must fail loudly, by name."""

from __future__ import annotations

import dataclasses
import math

import pytest

from exo_ros.canbus.errors import CanbusError, UnknownModelError
from exo_ros.canbus.specs import MOTOR_SPECS, VALID_MODELS, MotorSpec, motor_spec

# model: (P, V, T, gear) from can-mit-mode.md
REFERENCE = {
    "AK60-6": (12.5, 45.0, 15.0, 6.0),
    "AK70-10": (12.5, 50.0, 25.0, 10.0),
    "AK80-9": (12.5, 50.0, 18.0, 9.0),
    "AK10-9": (12.5, 50.0, 65.0, 9.0),
    "AK80-64": (12.5, 8.0, 144.0, 64.0),
}


def _spec(**kw: float) -> MotorSpec:
    base: dict[str, float | str] = dict(model="T", p_min=-1, p_max=1, v_min=-2, v_max=2,
                                        t_min=-3, t_max=3, gear_ratio=9)
    base.update(kw)
    return MotorSpec(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize("model", sorted(REFERENCE))
def test_registry_matches_reference_table(model: str) -> None:
    """Every default range is the manual's, symmetric, with the common gain ranges."""
    p, v, t, gear = REFERENCE[model]
    s = MOTOR_SPECS[model]
    assert s.model == model
    assert (s.p_min, s.p_max, s.v_min, s.v_max, s.t_min, s.t_max) == (-p, p, -v, v, -t, t)
    assert (s.kp_min, s.kp_max, s.kd_min, s.kd_max) == (0.0, 500.0, 0.0, 5.0)
    assert s.gear_ratio == gear
    assert s.temperature_offset_c == 0.0


def test_registry_is_complete_and_read_only() -> None:
    """Nobody can patch the shared defaults at runtime."""
    assert set(REFERENCE) == VALID_MODELS == set(MOTOR_SPECS)
    with pytest.raises(TypeError):
        MOTOR_SPECS["AK80-9"] = MOTOR_SPECS["AK60-6"]  # type: ignore[index]


def test_spec_is_frozen_and_slotted() -> None:
    """Specs are shared between threads and motors: immutable, no stray attributes."""
    s = motor_spec("AK80-9")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t_max = 99.0  # type: ignore[misc]
    assert not hasattr(s, "__dict__")


@pytest.mark.parametrize(("lo", "hi"), [("p_min", "p_max"), ("v_min", "v_max"),
                                        ("t_min", "t_max"), ("kp_min", "kp_max"),
                                        ("kd_min", "kd_max")])
def test_min_not_below_max_names_the_field(lo: str, hi: str) -> None:
    """An empty or inverted range would divide by zero in the codec."""
    with pytest.raises(ValueError, match=lo) as info:
        _spec(**{lo: 4.0, hi: 4.0})
    assert hi in str(info.value)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["p_max", "v_min", "t_max", "kd_max", "gear_ratio",
                                   "temperature_offset_c"])
def test_non_finite_values_rejected_by_name(field: str, bad: float) -> None:
    """NaN/inf ranges make every encoded value meaningless."""
    with pytest.raises(ValueError, match=field):
        _spec(**{field: bad})


def test_other_invalid_specs() -> None:
    """Negative gain minimum, non-positive gear, empty model, non-numbers."""
    with pytest.raises(ValueError, match="kp_min"):
        _spec(kp_min=-1.0)
    with pytest.raises(ValueError, match="kd_min"):
        _spec(kd_min=-0.1)
    with pytest.raises(ValueError, match="gear_ratio"):
        _spec(gear_ratio=0.0)
    with pytest.raises(ValueError, match="model"):
        _spec(model=" ")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="t_max"):
        _spec(t_max="18")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="p_max"):
        _spec(p_max=True)  # type: ignore[arg-type]


def test_resolutions() -> None:
    """LSB sizes match the field widths (0.009 N·m torque for AK80-9, per the reference)."""
    s = motor_spec("AK80-9")
    assert s.p_lsb == pytest.approx(25.0 / 65535)
    assert s.v_lsb == pytest.approx(100.0 / 4095)
    assert s.t_lsb == pytest.approx(36.0 / 4095)
    assert s.t_lsb == pytest.approx(0.0088, abs=1e-4)
    assert s.kp_lsb == pytest.approx(500.0 / 4095)
    assert s.kd_lsb == pytest.approx(5.0 / 4095)
    assert s.torque_abs_max == 18.0
    assert _spec(t_min=-2.0, t_max=5.0).torque_abs_max == 2.0


def test_unknown_model_names_it_and_lists_valid() -> None:
    """A typo in the YAML must say what was wrong and what would be right."""
    with pytest.raises(UnknownModelError) as info:
        motor_spec("AK80-99")
    text = str(info.value)
    assert "'AK80-99'" in text
    for model in REFERENCE:
        assert model in text
    assert isinstance(info.value, CanbusError)
    assert isinstance(info.value, ValueError)


def test_lookup_ignores_case_and_spaces() -> None:
    """Config strings are typed by humans."""
    assert motor_spec(" ak80-9 ") is MOTOR_SPECS["AK80-9"]


def test_overrides_apply_and_are_validated() -> None:
    """Firmware-dependent ranges (AK80-9 V2: 25.64 rad/s) and temperature offsets."""
    s = motor_spec("AK80-9", v_min=-25.64, v_max=25.64, temperature_offset_c=40)
    assert (s.v_min, s.v_max, s.temperature_offset_c) == (-25.64, 25.64, 40)
    assert s.t_max == 18.0
    assert MOTOR_SPECS["AK80-9"].v_max == 50.0
    with pytest.raises(ValueError, match="v_min"):
        motor_spec("AK80-9", v_min=60.0)
    with pytest.raises(ValueError, match="vmax") as info:
        motor_spec("AK80-9", vmax=25.0)
    assert "v_max" in str(info.value)
