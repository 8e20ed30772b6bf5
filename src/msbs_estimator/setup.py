from setuptools import find_packages, setup

PACKAGE = "msbs_estimator"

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
        "Disturbance estimator of the MSBS axial axis (tracking differentiator of the "
        "paper, or an extended state observer)."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "disturbance_estimator = msbs_estimator.estimator_node:main",
            "sixdof_estimator = msbs_estimator.sixdof_estimator_node:main",
        ],
    },
)
