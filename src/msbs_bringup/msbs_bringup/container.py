r"""loop_container: several msbs loop nodes composed in one process, on one executor.

    ros2 run msbs_bringup loop_container --nodes plant,ccd_sensor --ros-args -p ...
    ros2 run msbs_bringup loop_container \
        --nodes hardware_bridge,disturbance_estimator,controller --ros-args -p ...

The Python counterpart of an rclcpp component container: each node keeps its name,
parameters, services and diagnostics, but messages between the nodes of one process are
handed over in-process (msbs_graph.local_bus: no DDS take, no executor dispatch; DDS
still carries every message to the other processes and `ros2 topic echo`; the recorder
and the runner's monitor read the loop topics' messages in 20 ms batches, msbs_graph.trace),
which is what a 2 kHz loop on a small machine needs. Parameters given with `-p` apply to every node
of the process that declares them (the msbs nodes agree on every shared name); a
`--params-file` with one section per node name works as with separate processes.

A member is named by its node name (the loop's NODES), except the rig's hardware bridge:
its node is `plant` like plant_sim's, which it replaces together with ccd_sensor, so it is
named by its executable, `hardware_bridge` (node_registry.member; docs/bridge.md,
"Composed with the loop"), and the 6-DOF loop's nodes: their node names (`plant`,
`pose_sensor`, `disturbance_estimator`, `controller`) are the one-axis loop's, so they are
named by their executables, `sixdof_plant_sim`, `sixdof_pose_sensor`, `sixdof_estimator`,
`sixdof_controller` (`msbs run --dof 6 --compose all|pairs`, msbs_bringup.
run_dof6_realtime). Two members of one node name (the one-axis and the 6-DOF plant, say)
are refused. On a 6-DOF rig the 6-DOF bridge is `sixdof_hardware_bridge`, composed with
`sixdof_estimator,sixdof_controller` (`msbs run --dof 6 --rig`); as the one-axis bridge it
hands nothing over in-process (local_delivery).

    ros2 run msbs_bringup loop_container \
        --nodes sixdof_plant_sim,sixdof_pose_sensor,sixdof_estimator,sixdof_controller \
        --ros-args -p plant:lockstep:=false -p ...
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping
from typing import Any

from rclpy.utilities import remove_ros_args

from msbs_bringup.node_registry import BRIDGE, NODES, SIXDOF_BRIDGE, SIXDOF_NODES, member

__all__ = [
    "BRIDGE_MEMBER",
    "BRIDGE_MEMBERS",
    "LOCAL_DELIVERY_ENV",
    "LOOP_TRACE_ENV",
    "MEMBERS",
    "NODE_NAMES",
    "RIG_SPLIT",
    "local_delivery",
    "loop_trace",
    "main",
    "member_classes",
]

# --nodes name -> its registry row: the loop's nodes by node name, the bridge and the
# 6-DOF nodes by their executables.
MEMBERS = {member(row): row for row in (*NODES, BRIDGE, *SIXDOF_NODES, SIXDOF_BRIDGE)}
BRIDGE_MEMBER = member(BRIDGE)
# The bridges. The one-axis one publishes from its rig reader thread (local_delivery);
# the 6-DOF one from the executor (rig_bridge_node.RigBridge.HANDOFF).
BRIDGE_MEMBERS = (BRIDGE_MEMBER, member(SIXDOF_BRIDGE))
# "0": no in-process delivery (local_delivery).
LOCAL_DELIVERY_ENV = "MSBS_LOCAL_DELIVERY"
# "0": no loop trace (loop_trace).
LOOP_TRACE_ENV = "MSBS_LOOP_TRACE"
NODE_NAMES = tuple(MEMBERS)
# The rig path's fastest layout measured (bench/bench_rig_roundtrip.py, docs/bridge.md
# "Measured here"), in --nodes names per process: bridge and controller on one executor,
# the estimator in a process of its own. Its estimate of sample k is used at k+1 only
# (real time), so it need not be on the round trip, which on one executor it always is
# (the executor takes its position callback before the bridge's command callback).
RIG_SPLIT: tuple[tuple[str, ...], ...] = (
    ("hardware_bridge", "controller"),
    ("disturbance_estimator",),
    ("balance",),
)


def member_classes(names: tuple[str, ...] | list[str] | None = None) -> dict[str, Any]:
    """--nodes name -> its node class (imports rclpy and the node's package), for `names`
    (default: every member)."""
    import importlib

    out = {}
    for name in MEMBERS if names is None else names:
        module, cls = MEMBERS[name][3].split(":")
        out[name] = getattr(importlib.import_module(module), cls)
    return out


def local_delivery(names: list[str], environ: Mapping[str, str]) -> bool:
    """Whether the members hand their messages over in-process (msbs_graph.local_bus; DDS
    still carries them to the other processes): with two members or more, unless one is
    the one-axis bridge (it publishes from its rig reader thread, and in-process deliveries
    run on the spin loop's thread only; the 6-DOF bridge hands its cycle to the executor)
    or LOCAL_DELIVERY_ENV is "0" (every message through DDS, as before: the baseline of
    bench/)."""
    if environ.get(LOCAL_DELIVERY_ENV, "1") == "0":
        return False
    return len(names) > 1 and BRIDGE_MEMBER not in names


def loop_trace(environ: Mapping[str, str]) -> bool:
    """Whether a process with in-process delivery also sends its loop topics batched
    (msbs_graph.trace; the recorder and the runner's monitor then read the batches, not
    each topic at 2 kHz): unless LOOP_TRACE_ENV is "0" (they read every loop topic over
    DDS, as before: the baseline of bench/)."""
    return environ.get(LOOP_TRACE_ENV, "1") != "0"


def _problem(names: list[str]) -> str | None:
    """Why a --nodes list cannot be composed, or None."""
    unknown = [n for n in names if n not in MEMBERS]
    if unknown:
        return f"unknown: {', '.join(unknown)}"
    if not names:
        return "no node names"
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        return f"given twice: {', '.join(twice)}"
    by_node: dict[str, list[str]] = {}
    for n in names:
        by_node.setdefault(MEMBERS[n][2], []).append(n)
    clash = {node: ms for node, ms in by_node.items() if len(ms) > 1}
    if clash:
        node, ms = next(iter(clash.items()))
        return f"{' and '.join(ms)} are both node {node!r}: give one of them"
    return None


def main(args: list[str] | None = None) -> int:
    """Run `loop_container`; the exit code (2: bad --nodes or refused parameters)."""
    from msbs_graph.process import spin_nodes

    argv = list(sys.argv if args is None else args)
    ap = argparse.ArgumentParser(prog="loop_container", description=__doc__.split("\n")[0])
    ap.add_argument(
        "--nodes", required=True, help=f"comma-separated node names, from: {', '.join(NODE_NAMES)}"
    )
    ns = ap.parse_args(remove_ros_args(argv)[1:])
    names = [n.strip() for n in ns.nodes.split(",") if n.strip()]
    why = _problem(names)
    if why:
        ap.error(f"--nodes {ns.nodes!r}: {why}; give each of {', '.join(NODE_NAMES)} at most once")
    classes = member_classes(names)
    if local_delivery(names, os.environ):
        from msbs_graph import local_bus

        local_bus.enable(trace_topics=loop_trace(os.environ))
    return spin_nodes([classes[n] for n in names], argv)


if __name__ == "__main__":
    raise SystemExit(main())
