"""ament_python build script: `colcon build` on a ROS 2 install, or `pip install .` in a venv."""

import os
import sys
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "exo_ros"

#: Executables, each `ros2 run exo_ros <name>` and a console script of the same name.
EXECUTABLES = {
    "exo_model": "exo_ros.cli.exo_model:main",
    "can_driver": "exo_ros.nodes.can_driver:main",
    "sim_plant": "exo_ros.nodes.sim_plant:main",
    "master_leg": "exo_ros.nodes.master_leg:main",
    "exo_controller": "exo_ros.nodes.exo_controller:main",
    "exo_slave": "exo_ros.nodes.exo_slave:main",
    "exo_can": "exo_ros.cli.exo_can:main",
    "exo_record": "exo_ros.cli.exo_record:main",
    "exo_report": "exo_ros.cli.exo_report:main",
    "exo_sim": "exo_ros.cli.exo_sim:main",
    "exo_estop": "exo_ros.cli.exo_estop:main",
    "exo_console": "exo_ros.nodes.exo_console:main",
    "exo_view": "exo_ros.nodes.exo_view:main",
}



def ament_wrappers() -> list[tuple[str, list[str]]]:
    """`lib/exo_ros/<exe>` launchers for wheel installs (`pip install .`).

    colcon installs the console scripts into lib/exo_ros through setup.cfg, where `ros2 run`
    looks; a wheel puts them in bin/ only. So a wheel also carries small launchers under
    lib/exo_ros, making an ament prefix of the venv (AMENT_PREFIX_PATH=$VIRTUAL_ENV) work too.
    """
    if "bdist_wheel" not in sys.argv:
        return []
    out_dir = os.path.join("build", "ament_wrappers")
    os.makedirs(out_dir, exist_ok=True)
    files = []
    for name in EXECUTABLES:
        path = os.path.join(out_dir, name)
        with open(path, "w", encoding="utf-8") as f:
            # Hand over to the console script pip wrote (it has the venv's interpreter).
            f.write(f'#!/bin/sh\nexec "$(dirname "$0")/../../bin/{name}" "$@"\n')
        os.chmod(path, 0o755)
        files.append(path)
    return [(f"lib/{PACKAGE}", files)]


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    # The console's page and its assets, served from the installed package (no CDN).
    package_data={f"{PACKAGE}.console": ["static/*.html", "static/*.js", "static/*.css"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/patients", glob("config/patients/*.yaml")),
        (f"share/{PACKAGE}/config/foxglove", glob("config/foxglove/*.json")),
        (f"share/{PACKAGE}/config/rviz", glob("config/rviz/*.rviz")),
        (f"share/{PACKAGE}/config/ros2_control", glob("config/ros2_control/*.yaml")),
        (f"share/{PACKAGE}/config/eds", glob("config/eds/*.eds")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        *ament_wrappers(),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="exo_ros maintainers",
    maintainer_email="maintainers@users.noreply.exoros.example",
    description="Master-slave control suite for a 2-DOF lower-limb rehabilitation exoskeleton",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": [f"{n} = {t}" for n, t in EXECUTABLES.items()]},
)
