from setuptools import find_packages, setup

PACKAGE = "msbs_balance"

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
        "The balance of the MSBS: the measured axial aerodynamic force from the disturbance "
        "estimate, and the 6-DOF rod's measured wrench from its pose and coil currents, "
        "anti-alias filtered and decimated, with their quality."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "balance = msbs_balance.balance_node:main",
            "sixdof_balance = msbs_balance.sixdof_balance_node:main",
        ],
    },
)
