"""ament_python build of iltd3_nav: installs the package, its ament marker, launch/config files and shipped models."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "iltd3_nav"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    package_data={PACKAGE: ["sim/worlds/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/models", glob("models/*.pt") + glob("models/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="iltd3_nav developers",
    maintainer_email="iltd3-nav@example.com",
    description="Mapless lidar navigation with an IL-TD3 policy for ROS 2 Jazzy.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "iltd3 = iltd3_nav.cli:main",
            "navigator = iltd3_nav.nodes.navigator:main",
            "recorder = iltd3_nav.nodes.recorder:main",
            "sim = iltd3_nav.nodes.sim:main",
        ],
    },
)
