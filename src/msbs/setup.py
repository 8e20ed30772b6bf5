from setuptools import find_packages, setup

PACKAGE = "msbs"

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
        "The pure library of msbs (no rclpy): parameters, plant, sensors, disturbances, "
        "estimators, controllers, the loop, analysis, the balance, 6-DOF, real-time helpers."
    ),
    license="Apache-2.0",
)
