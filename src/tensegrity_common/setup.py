"""Build script of the tensegrity_common ament_python package."""

from setuptools import find_packages, setup

PACKAGE = "tensegrity_common"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Tensegrity QD developers",
    maintainer_email="tensegrity-qd@example.org",
    description="The process shell every Tensegrity QD node shares.",
    license="Apache-2.0",
)
