"""The node graph `msbs run` starts: which executables, under which node names, in which
processes (--compose), in simulation and on a rig (--rig).

A row names a node's package, executable, node name and class (`module:Class`) as text,
so this module imports no node and no rclpy: `msbs --help` stays fast. `node_classes`
imports the classes when a graph is built (in-process tests, parameter tables).
"""

from __future__ import annotations

import importlib
from typing import Any

from msbs.params import ParamError, ParamTable

__all__ = [
    "BRIDGE",
    "LAYOUTS",
    "MONITOR",
    "NODES",
    "SIXDOF_BRIDGE",
    "SIXDOF_LAYOUTS",
    "SIXDOF_NODES",
    "Row",
    "graph_layout",
    "graph_nodes",
    "member",
    "node_classes",
    "node_tables",
    "sixdof_layout",
    "sixdof_nodes",
]

Row = tuple[str, str, str, str]  # (package, executable, node name, module:class)

# The simulated loop, in start order.
NODES: tuple[Row, ...] = (
    ("msbs_plant", "plant_sim", "plant", "msbs_plant.plant_node:PlantNode"),
    ("msbs_plant", "ccd_sensor", "ccd_sensor", "msbs_plant.ccd_node:CcdNode"),
    (
        "msbs_estimator",
        "disturbance_estimator",
        "disturbance_estimator",
        "msbs_estimator.estimator_node:EstimatorNode",
    ),
    (
        "msbs_controller",
        "dfcf_controller",
        "controller",
        "msbs_controller.controller_node:ControllerNode",
    ),
    # Not in the loop: reads the estimates, the plant never waits for it.
    ("msbs_balance", "balance", "balance", "msbs_balance.balance_node:BalanceNode"),
)
# The 6-DOF loop (docs/model-6dof.md Section 16), in start order: lockstep one process per
# node (msbs_bringup.run_dof6), real time in SIXDOF_LAYOUTS (msbs_bringup.run_dof6_realtime).
SIXDOF_NODES: tuple[Row, ...] = (
    ("msbs_plant", "sixdof_plant_sim", "plant", "msbs_plant.sixdof_plant_node:SixDofPlantNode"),
    (
        "msbs_plant",
        "sixdof_pose_sensor",
        "pose_sensor",
        "msbs_plant.sixdof_pose_node:SixDofPoseNode",
    ),
    (
        "msbs_estimator",
        "sixdof_estimator",
        "disturbance_estimator",
        "msbs_estimator.sixdof_estimator_node:SixDofEstimatorNode",
    ),
    (
        "msbs_controller",
        "sixdof_controller",
        "controller",
        "msbs_controller.sixdof_controller_node:SixDofControllerNode",
    ),
)
# On a rig the hardware bridge (node `plant`) stands in for plant_sim and ccd_sensor: the
# rig measures x itself and the bridge publishes it (docs/bridge.md).
BRIDGE: Row = ("msbs_rig", "hardware_bridge", "plant", "msbs_rig.bridge_node:BridgeNode")
# On a 6-DOF rig (protocol version 4) the 6-DOF bridge (node `plant`) stands in for
# sixdof_plant_sim and sixdof_pose_sensor: the rig samples C1's pose and the ten currents
# (docs/bridge.md, "The 6-DOF bridge").
SIXDOF_BRIDGE: Row = (
    "msbs_rig",
    "sixdof_hardware_bridge",
    "plant",
    "msbs_rig.sixdof_bridge_node:SixDofBridgeNode",
)
# --compose: the node names of each process. "pairs" is the rig split: the plant side
# (plant + CCD; on a rig, the hardware bridge) and the control side (estimator +
# controller), one process hop per direction; "all" is the whole loop in one process.
LAYOUTS: dict[str, tuple[tuple[str, ...], ...]] = {
    "none": (
        ("plant",),
        ("ccd_sensor",),
        ("disturbance_estimator",),
        ("controller",),
        ("balance",),
    ),
    "pairs": (("plant", "ccd_sensor"), ("disturbance_estimator", "controller"), ("balance",)),
    "all": (("plant", "ccd_sensor", "disturbance_estimator", "controller"), ("balance",)),
}
# The balance has a process of its own in every layout: it never takes the loop's time.
# --compose of the 6-DOF graph in real time, with the one-axis meaning (node names): pairs
# is the plant side (plant + C1) and the control side (estimator + controller).
SIXDOF_LAYOUTS: dict[str, tuple[tuple[str, ...], ...]] = {
    "none": (("plant",), ("pose_sensor",), ("disturbance_estimator",), ("controller",)),
    "pairs": (("plant", "pose_sensor"), ("disturbance_estimator", "controller")),
    "all": (("plant", "pose_sensor", "disturbance_estimator", "controller"),),
}
MONITOR = "msbs_run_monitor"  # the runner's own node: step 0 waits for it (wait_for)


def graph_nodes(rig: bool = False) -> tuple[Row, ...]:
    """The rows of the graph, in start order: the simulated loop, or the rig's (the
    bridge in place of plant_sim and ccd_sensor)."""
    if not rig:
        return NODES
    return (BRIDGE, *(row for row in NODES if row[2] not in ("plant", "ccd_sensor")))


def graph_layout(compose: str, rig: bool = False) -> tuple[tuple[str, ...], ...]:
    """The node names of each process of layout `compose`; on a rig the bridge's node
    `plant` takes plant_sim's place and ccd_sensor is left out (a process left empty is
    dropped)."""
    groups = LAYOUTS[compose]
    if not rig:
        return groups
    kept = (tuple(n for n in group if n != "ccd_sensor") for group in groups)
    return tuple(g for g in kept if g)


def sixdof_nodes(rig: bool = False) -> tuple[Row, ...]:
    """The 6-DOF graph's rows, in start order: the simulated loop, or the rig's (the
    6-DOF bridge in place of sixdof_plant_sim and sixdof_pose_sensor)."""
    if not rig:
        return SIXDOF_NODES
    return (SIXDOF_BRIDGE, *(r for r in SIXDOF_NODES if r[2] not in ("plant", "pose_sensor")))


def sixdof_layout(compose: str, rig: bool = False) -> tuple[tuple[str, ...], ...]:
    """The node names of each process of the 6-DOF graph's layout `compose` (the plant's
    process first); a ParamError naming the layouts for any other. On a rig the bridge's
    node `plant` takes the plant's place and pose_sensor is left out (a process left
    empty is dropped); in a composed process the bridge is its last member, so that the
    estimator and the controller exist before its autostart's HELLO starts the rig."""
    if compose not in SIXDOF_LAYOUTS:
        raise ParamError(f"--compose {compose!r} with --dof 6: allowed {', '.join(SIXDOF_LAYOUTS)}")
    groups = SIXDOF_LAYOUTS[compose]
    if not rig:
        return groups
    kept = (
        tuple(sorted((n for n in g if n != "pose_sensor"), key=lambda n: n == "plant"))
        for g in groups
    )
    return tuple(g for g in kept if g)


def member(row: Row) -> str:
    """The row's name in `loop_container --nodes`: its node name; the bridge's and the
    6-DOF nodes' executable (their node names, `plant`, `controller`, ..., are the
    one-axis loop's too)."""
    return row[1] if row in (BRIDGE, SIXDOF_BRIDGE) or row in SIXDOF_NODES else row[2]


def node_classes(rig: bool = False, rows: tuple[Row, ...] | None = None) -> dict[str, Any]:
    """Node name -> its node class (imports rclpy and the node's package), of the graph's
    rows or of `rows` (SIXDOF_NODES)."""
    out = {}
    for _pkg, _exe, name, target in graph_nodes(rig) if rows is None else rows:
        module, cls = target.split(":")
        out[name] = getattr(importlib.import_module(module), cls)
    return out


def node_tables(rig: bool = False) -> dict[str, ParamTable]:
    """Node name -> the parameter table its node class declares."""
    return {name: cls.TABLE for name, cls in node_classes(rig).items()}
