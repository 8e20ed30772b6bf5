from setuptools import find_packages, setup

PACKAGE = "msbs_controller"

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
        "Disturbance-feedback compensation (DFCF) position controller of the MSBS axial "
        "axis."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dfcf_controller = msbs_controller.controller_node:main",
        ],
    },
)
