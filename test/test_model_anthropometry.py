"""Anthropometry pipeline against the reconstruction in shared/reference (90 kg, 1.90 m)."""

import math

import pytest

from exo_ros.model import SEGMENT_TABLES, AddedMasses, compute_anthropometry, segment_table
from exo_ros.model.anthropometry import frustum_inertia


def test_paper_subject_parameters():
    a = compute_anthropometry(90.0, 1.90)
    assert a.ponderal_index == pytest.approx(0.42397, abs=1e-5)
    assert a.density == pytest.approx(1071.6, abs=0.05)  # kg/m³, not the paper's kg/L
    assert a.shank_length == pytest.approx(0.46740, abs=1e-5)
    assert a.foot_length == pytest.approx(0.28880, abs=1e-5)
    assert a.shank_mass == pytest.approx(4.3150, abs=1e-4)  # 0.0465 W + 0.13
    assert a.foot_mass == pytest.approx(2.0050, abs=1e-4)  # 0.0145 W + 0.57 + 0.13
    assert a.shank_inertia == pytest.approx(0.078026, abs=1e-6)
    assert a.foot_inertia == pytest.approx(0.014745, abs=1e-6)  # Eq. (9), not the paper's 0.0198
    assert a.shank_radii == pytest.approx((0.040306, 0.062071), abs=1e-6)
    assert a.foot_radii == pytest.approx((0.028529, 0.037050), abs=1e-6)


def test_frustum_inertia_limits():
    # A cylinder (ratio 1) of radius r: I = m (r²/4 + L²/12).
    m, rho, length = 3.0, 1000.0, 0.4
    r = math.sqrt(m / (rho * math.pi * length))
    assert frustum_inertia(m, rho, length, 1.0) == pytest.approx(m * (r * r / 4 + length**2 / 12))


def test_added_masses_enter_link_masses():
    bare = compute_anthropometry(70.0, 1.75, AddedMasses(0.0, 0.0))
    loaded = compute_anthropometry(70.0, 1.75, AddedMasses(1.0, 2.0))
    assert loaded.shank_mass - bare.shank_mass == pytest.approx(1.0)
    assert loaded.foot_mass - bare.foot_mass == pytest.approx(2.0)
    assert loaded.shank_inertia > bare.shank_inertia


@pytest.mark.parametrize("name", sorted(SEGMENT_TABLES))
def test_segment_tables_selectable(name):
    a = compute_anthropometry(70.0, 1.75, table=name)
    tab = segment_table(name)
    assert a.shank_segment_mass == pytest.approx(tab.shank_mass_fraction * 70.0)
    assert a.shank_com == pytest.approx(tab.shank_com_fraction * a.shank_length)
    assert a.table == name


def test_tables_differ_where_sources_differ():
    paper = compute_anthropometry(70.0, 1.75, table="paper")
    female = compute_anthropometry(70.0, 1.75, table="de_leva_female")
    assert female.shank_mass > paper.shank_mass
    assert female.foot_com < paper.foot_com


def test_unknown_table_lists_valid_names():
    with pytest.raises(ValueError, match="de_leva_male"):
        segment_table("dempster_typo")


@pytest.mark.parametrize("mass,height", [(0.0, 1.7), (-5.0, 1.7), (70.0, 0.0), (math.nan, 1.7)])
def test_bad_inputs_raise(mass, height):
    with pytest.raises(ValueError):
        compute_anthropometry(mass, height)


def test_bad_added_mass_raises():
    with pytest.raises(ValueError, match="foot_kg"):
        AddedMasses(0.1, -1.0)
