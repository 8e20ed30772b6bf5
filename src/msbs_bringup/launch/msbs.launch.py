"""The four loop nodes, for users who have launch_ros (`msbs run` does the same without it).

    ros2 launch msbs_bringup msbs.launch.py
    ros2 launch msbs_bringup msbs.launch.py preset:=rig lockstep:=true duration:=5.0
    ros2 launch msbs_bringup msbs.launch.py params_file:=/path/to/written.yaml

params_file defaults to the preset's file in msbs_bringup/config (every parameter at the
preset's defaults: no disturbance, PID). For a scenario and controller, write a file with
`msbs run --scenario square --controller dfcf --write-params my.yaml` and pass it here.

DDS domain and discovery as with `msbs run` (docs/graph.md, "Across hosts"): the user's
ROS_DOMAIN_ID if set, else a private domain claimed for the life of `ros2 launch`
(msbs_bringup.domain), which is logged (export it to reach the graph with `ros2 topic`);
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from msbs_bringup import domain

NODES = (
    ("msbs_plant", "plant_sim", "plant"),
    ("msbs_plant", "ccd_sensor", "ccd_sensor"),
    ("msbs_estimator", "disturbance_estimator", "disturbance_estimator"),
    ("msbs_controller", "dfcf_controller", "controller"),
)
# The claimed domain: its lock lives as long as this (the launch) process.
_DOMAINS: list[domain.Domain] = []


def generate_launch_description() -> LaunchDescription:
    """The four loop nodes with the preset's (or the given) parameter file, `lockstep` and
    `duration`, on the domain described in the module docstring."""
    preset = LaunchConfiguration("preset")
    params_file = LaunchConfiguration("params_file")
    lockstep = ParameterValue(LaunchConfiguration("lockstep"), value_type=bool)
    duration = ParameterValue(LaunchConfiguration("duration"), value_type=float)
    args = [
        DeclareLaunchArgument("preset", default_value="paper-sim", description="paper-sim or rig"),
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution(
                [FindPackageShare("msbs_bringup"), "config", [preset, ".yaml"]]
            ),
            description="a --params-file with a section per node",
        ),
        DeclareLaunchArgument(
            "lockstep", default_value="false", description="deterministic lockstep with sim time"
        ),
        DeclareLaunchArgument(
            "duration",
            default_value="0.0",
            description="plant: stop after this simulated time (0: never)",
        ),
    ]
    dds = domain.claim()
    _DOMAINS.append(dds)
    env = [
        SetEnvironmentVariable(domain.DOMAIN_VAR, str(dds.domain_id)),
        SetEnvironmentVariable(domain.RANGE_VAR, dds.discovery_range),
        LogInfo(msg=f"msbs: DDS domain {dds.describe()}"),
    ]
    nodes = []
    for package, executable, name in NODES:
        params = [params_file, {"lockstep": lockstep}]
        if name == "plant":
            params.append({"duration": duration})
        nodes.append(
            Node(
                package=package,
                executable=executable,
                name=name,
                parameters=params,
                output="screen",
                emulate_tty=True,
            )
        )
    return LaunchDescription(args + env + nodes)
