"""exo_ros.schema: the one field check every configuration source goes through."""

from __future__ import annotations

import math

import pytest

from exo_ros.calibration import load_device_file
from exo_ros.device import (
    DEVICE_SCHEMA,
    MOTOR_FIELDS,
    device_schema,
    motor_schema,
)
from exo_ros.device import config_path as device_config_path
from exo_ros.errors import ExoError
from exo_ros.patient import patient_schema
from exo_ros.schema import (
    REQUIRED,
    ConfigError,
    Field,
    Section,
    config_error,
    flatten,
    format_value,
    parameters_of,
    parse_yaml,
    read_yaml,
    refuse_unknown,
)

CLOSED = Field("x.gain", float, "a gain", unit="N·m/rad", lo=0.0, hi=5.0)
OPEN = Field("x.rate", float, "a rate", unit="Hz", lo=0.0, hi=5.0, lo_open=True, hi_open=True)


def test_config_error_is_an_exo_error_and_a_value_error() -> None:
    assert issubclass(ConfigError, ExoError) and issubclass(ConfigError, ValueError)


# ----- bounds --------------------------------------------------------------------------------

@pytest.mark.parametrize("value", [0.0, 5.0, 2.5, 0, 5])
def test_closed_bounds_accept_exactly_the_bound(value: float) -> None:
    assert CLOSED.problem(value) == ""
    assert CLOSED.check(value) == float(value)


@pytest.mark.parametrize("value", [-1e-12, 5.000000000001, -3.0, 1e9])
def test_closed_bounds_refuse_just_outside(value: float) -> None:
    assert CLOSED.problem(value) == f"{format_value(value)} outside the allowed range [0, 5]"


@pytest.mark.parametrize("value", [0.0, 5.0])
def test_open_bounds_refuse_exactly_the_bound(value: float) -> None:
    assert OPEN.problem(value) == f"{value:g} outside the allowed range (0, 5)"


@pytest.mark.parametrize("value", [1e-12, 4.999999, 2.0])
def test_open_bounds_accept_just_inside(value: float) -> None:
    assert OPEN.problem(value) == ""


def test_one_sided_bounds() -> None:
    positive = Field("dt", float, "", lo=0.0, lo_open=True)
    assert positive.range == (0.0, math.inf)
    assert positive.allowed() == "(0, inf)"
    assert positive.problem(1e300) == ""
    assert positive.problem(0.0) == "0 outside the allowed range (0, inf)"
    upper = Field("t", float, "", hi=1.0)
    assert upper.allowed() == "(-inf, 1]"
    assert upper.problem(-1e300) == "" and upper.problem(1.5) != ""


def test_a_field_without_bounds_takes_any_finite_number() -> None:
    free = Field("q", float, "")
    assert free.range is None and free.allowed() == ""
    assert free.problem(-1e300) == "" and free.problem(1e300) == ""


# ----- types ---------------------------------------------------------------------------------

@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_nan_and_inf_are_never_numbers(value: float) -> None:
    assert CLOSED.problem(value) == f"must be finite, got {value}"
    assert Field("free", float, "").problem(value) == f"must be finite, got {value}"
    assert Field("n", int, "").problem(value) == f"must be finite, got {value}"


@pytest.mark.parametrize("value", [True, False])
def test_bool_is_not_a_number(value: bool) -> None:
    assert CLOSED.problem(value) == f"expected a number, got {value!r}"
    assert Field("n", int, "", lo=0, hi=1).problem(value) == f"expected an integer, got {value!r}"


@pytest.mark.parametrize("value", ["1.0", None, [1.0], {"a": 1}])
def test_wrong_type_for_a_number(value: object) -> None:
    assert CLOSED.problem(value) == f"expected a number, got {value!r}"


def test_an_int_field_takes_integral_floats_only() -> None:
    bitrate = Field("bus.bitrate", int, "", lo=10_000, hi=8_000_000)
    assert bitrate.check(1_000_000.0) == 1_000_000 and type(bitrate.check(1e6)) is int
    assert bitrate.problem(1e6 + 0.5) == "expected an integer, got 1000000.5"
    assert bitrate.problem(123) == "123 outside the allowed range [10000, 8000000]"


def test_a_float_field_converts_an_int() -> None:
    value = CLOSED.check(3)
    assert value == 3.0 and type(value) is float


def test_strings_choices_and_empty() -> None:
    side = Field("patient.side", str, "", choices=("left", "right"))
    assert side.check("left") == "left"
    assert side.problem("middle") == "'middle' is not one of left, right"
    assert side.problem(1) == "expected a string, got 1"
    assert Field("s", str, "").problem("") == ""
    blank = Field("s", str, "", nonempty=True).problem("  ")
    assert blank == "expected a non-empty string, got '  '"


def test_booleans_and_lists() -> None:
    flag = Field("repeat", bool, "", False)
    assert flag.problem(True) == "" and flag.problem(1) == "expected true or false, got 1"
    joints = Field("joints", list, "", ["knee", "ankle"])
    assert joints.check(("knee", "ankle")) == ["knee", "ankle"]
    assert joints.problem("knee") == "expected a list, got 'knee'"


def test_a_field_refuses_an_impossible_declaration() -> None:
    with pytest.raises(TypeError):
        Field("s", str, "", lo=0.0)
    with pytest.raises(TypeError):
        Field("d", dict, "")
    with pytest.raises(ValueError):
        Field("x", float, "", lo=2.0, hi=1.0)
    with pytest.raises(TypeError):
        Field("x", float, "", choices=("a",))


# ----- the error text ------------------------------------------------------------------------

def test_the_error_names_source_field_value_and_range() -> None:
    with pytest.raises(ConfigError) as info:
        CLOSED.check(7.5, "p.yaml")
    assert str(info.value) == "p.yaml: x.gain: 7.5 outside the allowed range [0, 5]"
    with pytest.raises(ConfigError) as info:
        CLOSED.check(math.nan)
    assert str(info.value) == "x.gain: must be finite, got nan"


def test_format_value_never_hides_a_digit_next_to_a_bound() -> None:
    assert format_value(650.0) == "650"
    assert format_value(0.25) == "0.25"
    assert format_value(2.0000001) == "2.0000001"
    assert format_value(7) == "7" and format_value("x") == "'x'" and format_value(True) == "True"
    with pytest.raises(ConfigError, match=r"2\.0000001 outside the allowed range \[0.5, 2\]"):
        Field("s", float, "", lo=0.5, hi=2.0).check(2.0000001)


def test_config_error_leaves_out_empty_parts() -> None:
    assert str(config_error("f.yaml", "k", "bad")) == "f.yaml: k: bad"
    assert str(config_error("", "k", "bad")) == "k: bad"


# ----- missing and unknown keys --------------------------------------------------------------

def test_take_a_missing_value() -> None:
    assert CLOSED.required and CLOSED.default is REQUIRED
    with pytest.raises(ConfigError, match=r"^p.yaml: x.gain: missing \(a gain\)$"):
        CLOSED.take({}, "p.yaml")
    optional = Field("x.gain", float, "", 1.5, lo=0.0, hi=5.0)
    assert optional.take({}, "p") == 1.5
    assert optional.take({"x.gain": 2}, "p") == 2.0
    with pytest.raises(ConfigError, match=r"^p: x.gain: 9 outside"):
        optional.take({"x.gain": 9}, "p")


def test_refuse_unknown_names_the_first_unknown_key() -> None:
    refuse_unknown(["a", "b"], {"a", "b", "c"}, "f.yaml")
    with pytest.raises(ConfigError, match=r"^f.yaml: ex.bb: unknown key \(check the spelling\)$"):
        refuse_unknown(["zz", "bb", "a"], {"a"}, "f.yaml", "ex")


def test_section_reads_fields_and_refuses_what_it_did_not_read() -> None:
    section = Section("e.yaml", "ex1.knee", {"type": "sine", "frequency_hz": 0.5, "typo": 1})
    assert section.raw("type") == "sine"
    assert section.get(Field("frequency_hz", float, "", lo=0.0, hi=5.0, lo_open=True)) == 0.5
    assert section.get(Field("ramp_s", float, "", 0.0)) == 0.0
    with pytest.raises(ConfigError, match=r"^e.yaml: ex1.knee.centre: missing$"):
        section.get(Field("centre", float, ""))
    with pytest.raises(ConfigError, match=r"^e.yaml: ex1.knee.typo: unknown key"):
        section.finish()
    with pytest.raises(ConfigError, match=r"^e.yaml: ex1: expected a mapping, got 3$"):
        Section("e.yaml", "ex1", 3)


# ----- YAML ----------------------------------------------------------------------------------

def test_yaml_errors_name_the_file(tmp_path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML \(line"):
        read_yaml(bad)
    with pytest.raises(ConfigError, match=r"missing.yaml: cannot read"):
        read_yaml(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match=r"^s: expected a mapping"):
        parameters_of(parse_yaml("- 1\n", "s"), "s")
    with pytest.raises(ConfigError, match=r"^s: no '/\*\*: ros__parameters:' section$"):
        parameters_of({"other": {}}, "s")


def test_parameters_of_flattens_the_shared_then_the_node_section() -> None:
    document = {"/**": {"ros__parameters": {"a": {"b": 1}, "c": 2}},
                "node": {"ros__parameters": {"c": 3}}}
    assert parameters_of(document, "s", "node") == {"a.b": 1, "c": 3}
    assert flatten({"a": {"b": {"c": 1}}}) == {"a.b.c": 1}


# ----- the shipped schemas -------------------------------------------------------------------

def test_every_numeric_patient_and_device_field_has_a_range_and_a_description() -> None:
    device = load_device_file(device_config_path("exoskeleton.yaml"))
    for field in [*patient_schema(device.torque_limits()), *device_schema(device)]:
        assert field.description, field.name
        if field.kind in (int, float):
            lo, hi = field.range or (-math.inf, math.inf)
            assert math.isfinite(lo) and math.isfinite(hi), field.name
        if not field.required and field.default is not None:
            assert field.problem(field.default) == "", field.name


def test_the_device_schema_is_the_validation_s_key_list() -> None:
    assert [f.name.split(".")[-1] for f in motor_schema("knee")] == list(MOTOR_FIELDS)
    assert {f.name for f in DEVICE_SCHEMA} == {"bus.interface", "bus.channel", "bus.bitrate",
                                               "protocol", "joints", "calibration"}
    device = load_device_file(device_config_path("exoskeleton.yaml"))
    names = {f.name for f in device_schema(device)}
    assert set(device.to_parameters()) <= names
