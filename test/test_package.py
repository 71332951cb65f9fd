"""The package as ROS sees it: package.xml, the ament index, and executables where `ros2 run` looks for them."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ["iltd3", "navigator", "recorder", "sim"]


def test_package_xml_is_a_valid_format3_ament_python_manifest() -> None:
    catkin_pkg = pytest.importorskip("catkin_pkg.package")
    package = catkin_pkg.parse_package(REPO / "package.xml")
    package.validate()
    assert package.package_format == 3
    assert package.name == "iltd3_nav"
    assert package.get_build_type() == "ament_python"
    depends = {d.name for d in package.exec_depends}
    assert {"rclpy", "sensor_msgs", "nav_msgs", "geometry_msgs", "std_msgs"} <= depends
    assert [lic for lic in package.licenses] == ["Apache-2.0"]


def test_top_level_layout_matches_the_design_card() -> None:
    for name in ["package.xml", "setup.py", "setup.cfg", "resource/iltd3_nav", "iltd3_nav", "models", "test",
                 "bags", "README.md", "LICENSE", ".ci/run", "bench", "config", "launch", "Makefile"]:
        assert (REPO / name).exists(), name


def package_prefix() -> Path:
    ament = pytest.importorskip("ament_index_python.packages")
    try:
        return Path(ament.get_package_prefix("iltd3_nav"))
    except ament.PackageNotFoundError:
        pytest.skip("iltd3_nav is not in the ament index: run the suite through `make test` (colcon build)")


@pytest.mark.parametrize("name", EXECUTABLES)
def test_executable_resolves_like_ros2_run_and_explains_itself(name: str) -> None:
    path = package_prefix() / "lib" / "iltd3_nav" / name
    assert path.is_file(), f"{path} missing"
    assert os.access(path, os.X_OK), f"{path} is not executable"
    result = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "usage" in result.stdout.lower()


def test_ament_index_carries_the_share_files() -> None:
    share = package_prefix() / "share" / "iltd3_nav"
    assert (share / "package.xml").is_file()
    assert (package_prefix() / "share" / "ament_index" / "resource_index" / "packages" / "iltd3_nav").is_file()
    for folder in ("launch", "config"):
        shipped = {p.name for p in (REPO / folder).iterdir()}
        installed = {p.name for p in (share / folder).iterdir()} if (share / folder).is_dir() else set()
        assert shipped <= installed, f"{folder}/ not installed: {shipped - installed}"


def test_core_imports_without_rclpy() -> None:
    """The ROS-free core must not pull in rclpy (nodes are thin adapters)."""
    core = ["perception", "sim", "models", "agents", "training", "export", "runtime", "recovery", "evaluation",
            "reproduce", "safety", "dataset", "bagio", "cli"]
    code = (
        "import importlib, sys\n"
        f"for name in {core!r}: importlib.import_module('iltd3_nav.' + name)\n"
        "assert 'rclpy' not in sys.modules, 'rclpy imported by the core'\n"
    )
    subprocess.run([os.sys.executable, "-c", code], check=True, cwd=REPO, timeout=60)
