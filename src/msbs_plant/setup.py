from setuptools import find_packages, setup

PACKAGE = "msbs_plant"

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
        "Plant of the MSBS axial axis: coil and rod simulator, sensor models, disturbance "
        "profiles, and their nodes plant_sim and ccd_sensor."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plant_sim = msbs_plant.plant_node:main",
            "ccd_sensor = msbs_plant.ccd_node:main",
            "sixdof_plant_sim = msbs_plant.sixdof_plant_node:main",
            "sixdof_pose_sensor = msbs_plant.sixdof_pose_node:main",
        ],
    },
)
