"""loop_container: several msbs loop nodes composed in one process, on one executor.

    ros2 run msbs_bringup loop_container --nodes plant,ccd_sensor --ros-args -p ...

The Python counterpart of an rclcpp component container: each node keeps its name,
parameters, services and diagnostics, but messages between the nodes of one process stay
inside its DDS participant (no process hop, no wake-up of another process), which is
what a 2 kHz loop on a small machine needs. Parameters given with `-p` apply to every node
of the process that declares them (the msbs nodes agree on every shared name); a
`--params-file` with one section per node name works as with separate processes.
"""

from __future__ import annotations

import argparse
import sys

from rclpy.utilities import remove_ros_args

from msbs_bringup.run_cmd import NODES

NODE_NAMES = tuple(name for _pkg, _exe, name, _target in NODES)


def main(args: list[str] | None = None) -> int:
    from msbs_graph.process import spin_nodes

    from msbs_bringup.run_cmd import node_classes

    argv = list(sys.argv if args is None else args)
    ap = argparse.ArgumentParser(prog="loop_container", description=__doc__.split("\n")[0])
    ap.add_argument("--nodes", required=True,
                    help=f"comma-separated node names, from: {', '.join(NODE_NAMES)}")
    ns = ap.parse_args(remove_ros_args(argv)[1:])
    names = [n.strip() for n in ns.nodes.split(",") if n.strip()]
    unknown = [n for n in names if n not in NODE_NAMES]
    twice = sorted({n for n in names if names.count(n) > 1})
    if unknown or not names or twice:
        why = (f"unknown: {', '.join(unknown)}" if unknown else
               f"given twice: {', '.join(twice)}" if twice else "no node names")
        ap.error(f"--nodes {ns.nodes!r}: {why}; give each of {', '.join(NODE_NAMES)} at "
                 "most once")
    classes = node_classes()
    return spin_nodes([classes[n] for n in names], argv)


if __name__ == "__main__":
    raise SystemExit(main())
