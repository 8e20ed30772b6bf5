from glob import glob

from setuptools import find_packages, setup

PACKAGE = "msbs_bringup"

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
        ("share/" + PACKAGE + "/config", sorted(glob("config/*.yaml"))),
        ("share/" + PACKAGE + "/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="msbs maintainers",
    maintainer_email="msbs@example.com",
    description=(
        "Cross-package pieces of the MSBS workspace: launch files, parameter YAML, runner "
        "CLI, bag recorder and reports."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "msbs = msbs_bringup.cli:main",
            "recorder = msbs_bringup.recorder_node:main",
            "loop_container = msbs_bringup.container:main",
            "live_view = msbs_bringup.live_view_node:main",
        ],
    },
)
