"""Build script of the tensegrity_sim ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "tensegrity_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed", "robots/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        ("share/" + PACKAGE + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Tensegrity QD developers",
    maintainer_email="tensegrity-qd@example.org",
    description="Simulated lab: MuJoCo tensegrity robot, Qualisys RT server, BLE motor struts on a BlueZ-compatible D-Bus service, sim clock.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_lab = tensegrity_sim.sim_lab_node:main",
        ],
    },
)
