"""The four loop nodes, for users who have launch_ros (`msbs run` does the same without it).

    ros2 launch msbs_bringup msbs.launch.py
    ros2 launch msbs_bringup msbs.launch.py preset:=rig lockstep:=true duration:=5.0
    ros2 launch msbs_bringup msbs.launch.py params_file:=/path/to/written.yaml

params_file defaults to the preset's file in msbs_bringup/config (every parameter at the
preset's defaults: no disturbance, PID). For a scenario and controller, write a file with
`msbs run --scenario square --controller dfcf --write-params my.yaml` and pass it here.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

NODES = (
    ("msbs_plant", "plant_sim", "plant"),
    ("msbs_plant", "ccd_sensor", "ccd_sensor"),
    ("msbs_estimator", "disturbance_estimator", "disturbance_estimator"),
    ("msbs_controller", "dfcf_controller", "controller"),
)


def generate_launch_description() -> LaunchDescription:
    preset = LaunchConfiguration("preset")
    params_file = LaunchConfiguration("params_file")
    lockstep = ParameterValue(LaunchConfiguration("lockstep"), value_type=bool)
    duration = ParameterValue(LaunchConfiguration("duration"), value_type=float)
    args = [
        DeclareLaunchArgument("preset", default_value="paper-sim",
                              description="paper-sim or rig"),
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution(
                [FindPackageShare("msbs_bringup"), "config", [preset, ".yaml"]]),
            description="a --params-file with a section per node"),
        DeclareLaunchArgument("lockstep", default_value="false",
                              description="deterministic lockstep with sim time"),
        DeclareLaunchArgument("duration", default_value="0.0",
                              description="plant: stop after this simulated time (0: never)"),
    ]
    nodes = []
    for package, executable, name in NODES:
        params = [params_file, {"lockstep": lockstep}]
        if name == "plant":
            params.append({"duration": duration})
        nodes.append(Node(package=package, executable=executable, name=name,
                          parameters=params, output="screen", emulate_tty=True))
    return LaunchDescription(args + nodes)
