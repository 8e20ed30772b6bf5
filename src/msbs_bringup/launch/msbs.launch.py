"""The msbs graph for users who have launch_ros: the nodes `msbs run` starts, one process
each (`msbs run` adds the runner, composition and the verdict; docs/params-file.md).

    ros2 launch msbs_bringup msbs.launch.py
    ros2 launch msbs_bringup msbs.launch.py preset:=rig lockstep:=true duration:=5.0
    ros2 launch msbs_bringup msbs.launch.py params_file:=/path/to/written.yaml
    ros2 launch msbs_bringup msbs.launch.py rig:=true rig_address:=127.0.0.1:47100

Simulated: plant_sim, ccd_sensor, disturbance_estimator, dfcf_controller and the balance
(balance:=false leaves it out). With rig:=true the hardware bridge (node `plant`) takes
the place of plant_sim and ccd_sensor; as a managed (lifecycle) node it is configured
once its process is up and activated once inactive (activate:=false leaves it inactive,
no coil output). Which nodes, their parameters and the checks of the params file are
msbs_bringup.launch_plan's (tested without launch): a file is checked as `msbs run
--params-file` checks it before any node starts, and each node gets only what it declares.
For a scenario and controller, write a file with `msbs run --scenario square --controller
dfcf --write-params my.yaml` and pass it here.

DDS domain and discovery as with `msbs run` (docs/graph.md, "Across hosts"): the user's
ROS_DOMAIN_ID if set, else a private domain claimed for the life of `ros2 launch`
(msbs_bringup.domain), which is logged (export it to reach the graph with `ros2 topic`);
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set.
"""

from launch import LaunchContext, LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
    SetEnvironmentVariable,
)
from launch.event_handlers import OnProcessStart
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from msbs.params import ParamError
from msbs_bringup import domain, launch_plan

# The claimed domain: its lock lives as long as this (the launch) process.
_DOMAINS: list[domain.Domain] = []


def _change(node: LifecycleNode, transition: int) -> EmitEvent:
    return EmitEvent(
        event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition)
    )


def _nodes(context: LaunchContext) -> list:
    """The graph's nodes for the resolved launch arguments (launch_plan.plan); a refused
    argument or params file ends the launch with its one-line reason, nothing started."""
    given = {k: LaunchConfiguration(k).perform(context) for k in launch_plan.ARGUMENTS}
    try:
        nodes = launch_plan.plan(**given)
    except ParamError as exc:
        raise RuntimeError(f"msbs.launch.py: {exc}") from None
    activate = launch_plan.flag("activate", given["activate"])
    actions: list = [LogInfo(msg="msbs: " + ", ".join(f"{n.name} ({n.executable})" for n in nodes))]
    for n in nodes:
        common = dict(
            package=n.package,
            executable=n.executable,
            name=n.name,
            parameters=[n.parameters],
            output="screen",
            emulate_tty=True,
        )
        if not n.managed:
            actions.append(Node(**common))
            continue
        # A managed node starts UNCONFIGURED: configure it once its process is up, and
        # activate it once configure has brought it to INACTIVE (a failed configure
        # leaves it unconfigured, never driving anything).
        node = LifecycleNode(namespace="", **common)
        actions += [
            node,
            RegisterEventHandler(
                OnProcessStart(
                    target_action=node,
                    on_start=[_change(node, Transition.TRANSITION_CONFIGURE)],
                )
            ),
        ]
        if activate:
            actions.append(
                RegisterEventHandler(
                    OnStateTransition(
                        target_lifecycle_node=node,
                        start_state="configuring",
                        goal_state="inactive",
                        entities=[_change(node, Transition.TRANSITION_ACTIVATE)],
                    )
                )
            )
    return actions


def generate_launch_description() -> LaunchDescription:
    """The launch arguments (launch_plan.ARGUMENTS), the DDS domain described in the
    module docstring, and the graph's nodes."""
    args = [
        DeclareLaunchArgument(name, default_value=default, description=text)
        for name, (default, text) in launch_plan.ARGUMENTS.items()
    ]
    dds = domain.claim()
    _DOMAINS.append(dds)
    env = [
        SetEnvironmentVariable(domain.DOMAIN_VAR, str(dds.domain_id)),
        SetEnvironmentVariable(domain.RANGE_VAR, dds.discovery_range),
        LogInfo(msg=f"msbs: DDS domain {dds.describe()}"),
    ]
    return LaunchDescription([*args, *env, OpaqueFunction(function=_nodes)])
