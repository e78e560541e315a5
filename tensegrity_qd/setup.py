"""Build script of the tensegrity_qd ament_python package."""

import xml.etree.ElementTree as ET
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "tensegrity_qd"
# One version: package.xml's (the code reads it back from the package metadata).
VERSION = ET.parse(Path(__file__).with_name("package.xml")).findtext("version")

setup(
    name=PACKAGE,
    version=VERSION,
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Tensegrity QD developers",
    maintainer_email="tensegrity-qd@example.org",
    description="Behavior descriptor, MAP-Elites planner, per-trial MCAP recorder and experiment reports.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "behavior_descriptor = tensegrity_qd.nodes.descriptor:main",
            "map_elites = tensegrity_qd.nodes.planner:main",
            "trial_recorder = tensegrity_qd.nodes.recorder:main",
            "report = tensegrity_qd.cli.report:main",
            "replay = tensegrity_qd.nodes.replay:main",
            "rebuild = tensegrity_qd.cli.rebuild:main",
            "summary = tensegrity_qd.cli.summary:main",
            "repeatability_report = tensegrity_qd.cli.repeatability_report:main",
            "study = tensegrity_qd.cli.study:main",
            "calibrate = tensegrity_qd.cli.calibrate:main",
            "fleet = tensegrity_qd.cli.fleet:main",
        ],
    },
)
