from setuptools import find_packages, setup

PACKAGE = "msbs_bag"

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
        "rosbag2 bags of the MSBS graph on rosbags (no rclpy): writing, reading, recovery "
        "scanning, message types, numpy series and the run's metadata."
    ),
    license="Apache-2.0",
)
