from setuptools import find_packages, setup

PACKAGE = "msbs_core"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="msbs maintainers",
    maintainer_email="msbs@example.com",
    description=(
        "Pure core of msbs (no rclpy): the parameter machinery and tables, the force law, "
        "calibration, filters, timing, real-time scheduling, lockstep sequencing."
    ),
    license="Apache-2.0",
)
