from setuptools import find_packages, setup

PACKAGE = "msbs_report"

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
        "What a run did (no rclpy): reports of bags and simulations, verdicts, run "
        "summaries and plots."
    ),
    license="Apache-2.0",
)
