from setuptools import find_packages, setup

PACKAGE = "msbs_rig"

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
        "The rig stack of msbs: UDP protocol, session, link, fault injection, the rig "
        "emulator and its command line, and the hardware bridge nodes (one-axis and 6-DOF)."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "hardware_bridge = msbs_rig.bridge_node:main",
            "sixdof_hardware_bridge = msbs_rig.sixdof_bridge_node:main",
            "rig_emulator = msbs_rig.emulator_cli:main",
        ],
    },
)
