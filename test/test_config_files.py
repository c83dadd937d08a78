"""The shipped parameter files name only parameters the nodes declare, with valid values.

rclpy ignores a parameter in a --params-file that the node never declares, so a typo there
(or a parameter renamed in the code) would silently fall back to the default.
"""

import math

import pytest
import yaml
from paths import ROOT

from exo_ros.model.joint_space import JOINT_NAMES
from exo_ros.nodes.sim_plant import plant_params


def flatten(tree, prefix=""):
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from flatten(value, name + ".")
        else:
            yield name, value


def test_sim_plant_yaml_names_declared_parameters_with_valid_values():
    text = (ROOT / "config" / "sim_plant.yaml").read_text()
    values = dict(flatten(yaml.safe_load(text)["sim_plant"]["ros__parameters"]))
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

    plant = yaml.safe_load((ROOT / "config" / "sim_plant.yaml").read_text())[
        "sim_plant"]["ros__parameters"]["plant"]
    assert plant["passive_min"][joint] == pytest.approx(PASSIVE_RANGE[joint][0], abs=1e-4)
    assert plant["passive_max"][joint] == pytest.approx(PASSIVE_RANGE[joint][1], abs=1e-4)
