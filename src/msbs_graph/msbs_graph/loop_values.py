"""Each loop node's current parameter values, shared on one latched topic (rclpy layer).

The whole-loop stability check (msbs.loop.check) needs the values every node
actually has, not the preset's. Each loop node (plant, disturbance_estimator,
controller) publishes all its values on LOOP_PARAMETERS at start-up and after every
accepted change, as an rcl_interfaces/ParameterEvent: `node` names the loop block
(the role, not the node's own name, which a remap may change), `stamp` is when the node
started (the wall clock, also in lockstep: it orders start-ups, see docs/graph.md), and
`new_parameters` holds every value. The topic is RELIABLE and TRANSIENT_LOCAL, so a node
that starts later gets every other node's latest values on matching.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs.params import Value
from msbs.topics import LOOP_PARAMETERS
from msbs_graph.rclpy_typed import parameter_msg, qos_profile


def loop_values_qos() -> QoSProfile:
    """RELIABLE, TRANSIENT_LOCAL: a late joiner gets each writer's last report. Depth 8
    for a reader with several writers whose reports arrive together."""
    return qos_profile(
        history=HistoryPolicy.KEEP_LAST,
        depth=8,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


class LoopValues:
    """Publishes `role`'s values and passes every other role's report to `on_report(role,
    values, started_ns)`."""

    def __init__(
        self, node: Node, role: str, on_report: Callable[[str, dict[str, Value], int], None] | None
    ) -> None:
        self.role = role
        self.started_ns = time.time_ns()
        self.on_report = on_report
        qos = loop_values_qos()
        self.pub = node.create_publisher(ParameterEvent, LOOP_PARAMETERS, qos)
        self.sub = None
        if on_report is not None:
            self.sub = node.create_subscription(ParameterEvent, LOOP_PARAMETERS, self._on_msg, qos)

    def publish(self, values: Mapping[str, Value]) -> None:
        """Publish this role's current `values` (latched: a node that starts later gets them
        too)."""
        msg = ParameterEvent(node=self.role)
        msg.stamp.sec, msg.stamp.nanosec = divmod(self.started_ns, 1_000_000_000)
        msg.new_parameters = [parameter_msg(n, v) for n, v in values.items()]
        self.pub.publish(msg)

    def _on_msg(self, msg: ParameterEvent) -> None:
        if msg.node == self.role or self.on_report is None:
            return
        values = {p.name: parameter_value_to_python(p.value) for p in msg.new_parameters}
        self.on_report(msg.node, values, msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec)
