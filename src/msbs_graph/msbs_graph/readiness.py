"""Readiness reports on the ROS graph (the rclpy side of msbs.topics).

`Readiness` publishes one node's matched-endpoint counts on READINESS whenever they
change (RELIABLE, TRANSIENT_LOCAL, last 1 per writer: a node that looks late still gets
every writer's latest report); `ReadinessBoard` keeps the latest report of each node.
The plant starts when the board shows every link matched (topics.missing_links); the
runner waits on the recorder's `taken:` counts before it stops anything.

`service_servers` says what the graph lists as the servers of a service: rmw_fastrtps
calls a service ready only when it lists as many request readers as reply writers under
the name and the client matched as many of each, so one half-listed server anywhere in
the domain (a process killed in its teardown, a server of other QoS) keeps a live one
"not ready" (rmw_service_server_is_available.cpp, Jazzy).
"""

from __future__ import annotations

from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo

from msbs.topics import LOOP_LINKS, READINESS, missing_links, parse_report
from msbs_graph.rclpy_typed import qos_profile

__all__ = [
    "ANNOUNCE_PERIOD_S",
    "Readiness",
    "ReadinessBoard",
    "StartGate",
    "readiness_qos",
    "service_servers",
]

ANNOUNCE_PERIOD_S = 0.05


def readiness_qos(depth: int = 1) -> QoSProfile:
    """RELIABLE, TRANSIENT_LOCAL, the last `depth` reports: a late joiner gets each node's
    latest."""
    return qos_profile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


class Readiness:
    """Publishes `counts()` (key -> int) for `node` when it changes, every 50 ms at most."""

    def __init__(self, node: Node, counts: Callable[[], dict[str, int]]) -> None:
        self.node = node
        self.counts = counts
        self.pub = node.create_publisher(DiagnosticStatus, READINESS, readiness_qos())
        self.msg = DiagnosticStatus(name=node.get_name(), hardware_id="msbs", message="readiness")
        self.last: dict[str, int] | None = None
        self.timer = node.create_timer(
            ANNOUNCE_PERIOD_S, self.announce, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def announce(self) -> None:
        """Publish the counts if they changed since the last report."""
        counts = self.counts()
        if counts != self.last:
            self.last = counts
            self.msg.values = [KeyValue(key=k, value=str(v)) for k, v in counts.items()]
            self.pub.publish(self.msg)


class ReadinessBoard:
    """The latest readiness report of every node (by node name)."""

    def __init__(self, node: Node) -> None:
        self.reports: dict[str, dict[str, int]] = {}
        self.sub = node.create_subscription(
            DiagnosticStatus, READINESS, self._on_report, readiness_qos(depth=100)
        )

    def _on_report(self, msg: DiagnosticStatus) -> None:
        self.reports[msg.name] = parse_report((kv.key, kv.value) for kv in msg.values)


class StartGate:
    """The plant's (or the bridge's) start-up check: the board of every node's readiness,
    the monitors named by its `wait_for` parameter, and the links of its loop."""

    def __init__(
        self, node: Node, wait_for: str, links: tuple[tuple[str, str, str], ...] = LOOP_LINKS
    ) -> None:
        self.node = node
        self.links = links
        self.monitors = [n.strip() for n in wait_for.split(",") if n.strip()]
        self.board = ReadinessBoard(node)

    def missing(self, own: dict[str, int]) -> list[str]:
        """What keeps the loop from starting; `own` is the gating node's own counts
        (it stands as `plant` in the links, whatever its name)."""
        reports = {**self.board.reports, "plant": own}
        return missing_links(reports, self.monitors, self.links)


def service_servers(
    node: Node, name: str
) -> tuple[list[TopicEndpointInfo], list[TopicEndpointInfo]]:
    """The request readers and the reply writers the graph lists for service `name` (its
    servers' halves, as rmw_fastrtps names their topics; a client's own endpoints are the
    other two kinds), as `node` sees them (module docstring)."""
    readers = node.get_subscriptions_info_by_topic(f"rq{name}Request", no_mangle=True)
    writers = node.get_publishers_info_by_topic(f"rr{name}Reply", no_mangle=True)
    return readers, writers
