"""Build script of the tensegrity_bringup ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "tensegrity_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml") + glob("config/*.xml")),
        ("share/" + PACKAGE + "/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Tensegrity QD developers",
    maintainer_email="tensegrity-qd@example.org",
    description="Bring-up of the Tensegrity QD graph: configs, launch files and a launcher for machines without the ros2 CLI.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "graph = tensegrity_bringup.graph:main",
            "demo = tensegrity_bringup.demo:main",
            "navigate = tensegrity_bringup.navigate:main",
            "lab_dds_profile = tensegrity_bringup.dds_profile:main",
        ],
    },
)
