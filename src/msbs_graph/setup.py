from setuptools import find_packages, setup

PACKAGE = "msbs_graph"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: ["fastdds_profile.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="msbs maintainers",
    maintainer_email="msbs@example.com",
    description=(
        "The rclpy layer every msbs node shares: QoS, parameters from the core tables, "
        "endpoints, the loop node with diagnostics, readiness, the wire codec, process "
        "set-up."
    ),
    license="Apache-2.0",
)
