"""Build script of the tensegrity_nav ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "tensegrity_nav"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        # the small repertoire make navigate uses by default (100 trials, seed 0)
        ("share/" + PACKAGE + "/repertoire", glob("repertoire/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Tensegrity QD developers",
    maintainer_email="tensegrity-qd@example.org",
    description="Navigator: drives the tensegrity robot to goals with a MAP-Elites repertoire and adapts to damage (RTE / IT&E).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "navigator = tensegrity_nav.navigator_node:main",
            "nav_report = tensegrity_nav.report:main",
            "nav_goals = tensegrity_nav.goals_node:main",
        ],
    },
)
