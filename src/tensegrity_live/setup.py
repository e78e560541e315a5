"""Build script of the tensegrity_live ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "tensegrity_live"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        ("share/" + PACKAGE + "/layouts", glob("layouts/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Tensegrity QD developers",
    maintainer_email="tensegrity-qd@example.org",
    description="Live view of the Tensegrity QD graph over the Foxglove WebSocket protocol.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "live_view = tensegrity_live.live_view_node:main",
            "viz_publisher = tensegrity_live.viz_node:main",
            "live_layout = tensegrity_live.layout:main",
        ],
    },
)
