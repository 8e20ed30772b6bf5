from setuptools import find_packages, setup

PACKAGE = "msbs_controller"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        # colcon.pkg registers this hook: `source install/setup.bash` puts lib/<pkg>/ (the
        # executables `ros2 run` starts) on PATH, as ros2cli is not on PyPI.
        ("share/" + PACKAGE + "/hook", ["hook/executables.dsv"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="msbs maintainers",
    maintainer_email="msbs@example.com",
    description=(
        "Disturbance-feedback compensation (DFCF) position controller of the MSBS axial axis."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dfcf_controller = msbs_controller.controller_node:main",
            "sixdof_controller = msbs_controller.sixdof_controller_node:main",
        ],
    },
)
