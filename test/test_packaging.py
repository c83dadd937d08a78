"""The package installs the way ROS 2 users and pip users expect (ROS-free core: see
test_core_no_ros.py)."""

import os
import shutil
import subprocess
import sys
import venv
import xml.etree.ElementTree as ET

import pytest
from paths import ROOT

IGNORE = shutil.ignore_patterns(".git", ".venv", "build", "install", "log", "out", "*.egg-info",
                                "__pycache__", ".pytest_cache", ".ruff_cache", ".mypy_cache")


def setup_executables():
    namespace: dict = {}
    src = (ROOT / "setup.py").read_text()
    start = src.index("EXECUTABLES = {")
    exec(src[start : src.index("}", start) + 1], namespace)
    return sorted(namespace["EXECUTABLES"])


def test_package_xml_declares_runtime_dependencies():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "exo_ros"
    deps = {e.text for e in root.findall("exec_depend")}
    assert deps >= {"rclpy", "sensor_msgs", "std_msgs", "diagnostic_msgs", "std_srvs",
                    "lifecycle_msgs", "python3-numpy", "python3-scipy", "python3-can",
                    "python3-yaml"}
    assert root.findtext("export/build_type") == "ament_python"


@pytest.mark.slow
def test_colcon_build_installs_where_ros2_run_looks(tmp_path):
    pytest.importorskip("colcon_core", reason="colcon-common-extensions not installed")
    shutil.copytree(ROOT, tmp_path / "src" / "exo_ros", ignore=IGNORE)
    proc = subprocess.run(
        [sys.executable, "-m", "colcon", "build", "--base-paths", "src",
         "--build-base", "build", "--install-base", "install"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    prefix = tmp_path / "install" / "exo_ros"
    lib = prefix / "lib" / "exo_ros"
    for exe in setup_executables():
        assert os.access(lib / exe, os.X_OK), f"{exe} not in {lib}"
    share = prefix / "share" / "exo_ros"
    assert (share / "package.xml").is_file()
    assert sorted(p.name for p in (share / "config" / "patients").glob("*.yaml")) == sorted(
        p.name for p in (ROOT / "config" / "patients").glob("*.yaml"))
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "exo_ros").exists()
    site = next(prefix.glob("lib/python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site))
    run = subprocess.run([str(lib / "exo_model"), "params", "--mass", "90", "--height", "1.9"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert run.returncode == 0, run.stderr
    assert "19.0664" in run.stdout


@pytest.mark.slow
def test_pip_install_provides_bin_and_ament_prefix(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=IGNORE)
    env_dir = tmp_path / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=False)
    # Build the wheel with this interpreter's setuptools, install it as a user's pip would.
    def pip(*args):
        proc = subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True,
                              text=True, timeout=300, cwd=tmp_path)
        assert proc.returncode == 0, proc.stdout + proc.stderr

    pip("wheel", "-q", "--no-deps", "--no-build-isolation", "-w", "dist", str(src))
    pip("--python", str(env_dir / "bin" / "python"), "install", "-q", "--no-deps",
        *map(str, (tmp_path / "dist").glob("exo_ros-*.whl")))
    for exe in setup_executables():
        assert os.access(env_dir / "bin" / exe, os.X_OK)
        assert os.access(env_dir / "lib" / "exo_ros" / exe, os.X_OK)
    marker = env_dir / "share" / "ament_index" / "resource_index" / "packages" / "exo_ros"
    assert marker.exists()
    assert (env_dir / "share" / "exo_ros" / "config" / "patients").is_dir()
    run = subprocess.run([str(env_dir / "lib" / "exo_ros" / "exo_model"), "params", "--mass",
                          "50", "--height", "1.5", "--json"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert '"G1_cos_th1"' in run.stdout
