"""The shipped parameter files name only parameters the nodes declare, with valid values.

rclpy ignores a parameter in a --params-file that the node never declares, so a typo there
(or a parameter renamed in the code) would silently fall back to the default.
"""

import math

import pytest
from paths import ROOT

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.sim_plant import plant_params
from exo_ros.schema import read_parameters_file


def test_sim_plant_yaml_names_declared_parameters_with_valid_values():
    values = read_parameters_file(ROOT / "config" / "sim_plant.yaml", "sim_plant")
    specs = {s.name: s for s in plant_params(JOINT_NAMES, (math.pi / 2, -0.8))}
    assert values, "empty parameter file"
    unknown = sorted(set(values) - set(specs))
    assert not unknown, f"not declared by sim_plant: {unknown}"
    for name, value in values.items():
        spec = specs[name]
        kind = float if isinstance(spec.default, float) else type(spec.default)
        assert isinstance(value, kind) or (kind is float and isinstance(value, int)), (
            name, value)
        if spec.range is not None:
            lo, hi = spec.range
            assert lo <= value <= hi, (name, value, spec.range)
        if spec.choices is not None:
            assert value in spec.choices, (name, value)


@pytest.mark.parametrize("joint", JOINT_NAMES)
def test_sim_plant_yaml_stops_are_the_nodes_defaults(joint):
    """The file documents the defaults it sets; a drifted copy would change the simulation."""
    from exo_ros.nodes.sim_plant import PASSIVE_RANGE

    values = read_parameters_file(ROOT / "config" / "sim_plant.yaml", "sim_plant")
    assert values[f"plant.passive_min.{joint}"] == pytest.approx(PASSIVE_RANGE[joint][0],
                                                                abs=1e-4)
    assert values[f"plant.passive_max.{joint}"] == pytest.approx(PASSIVE_RANGE[joint][1],
                                                                abs=1e-4)
