"""A node's /diagnostics report: one DiagnosticStatus, published every period and at close.

`Diagnostics` owns the publisher, the steady 1 Hz timer and the one reused message of a
node. Each report is the node's own (level, message, key values), from its `report()`,
followed by the fields every loop node has (`common()`: scheduling, cpu_dma_latency,
malformed_messages, sent:<topic>), and, on the last report a node makes, `final_report:
true` (what a runner waits for: the counts of the whole run). Values are text: floats
with 6 significant digits, booleans as true/false.

The stamp: in lockstep the header stamp of the step the node handled last (`stamp()`),
so a lockstep run's diagnostics line up with its messages without a /clock subscription
(use_sim_time:=true is honoured: then the node's clock); in real time the node's clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock
from rclpy.node import Node

from msbs.topics import DIAGNOSTICS
from msbs_graph.qos import diagnostics_qos

__all__ = ["Diagnostics", "Report", "text"]

# (level, message, key values): what a node's report() returns.
Report = tuple[bytes, str, dict[str, object]]


class Diagnostics:
    """The /diagnostics report of `node` every `period_s` of `clock` (the module docstring
    has its contents); `before()` runs first at each report (the notes' flush)."""

    def __init__(
        self,
        node: Node,
        period_s: float,
        clock: Clock,
        report: Callable[[], Report],
        common: Callable[[], Iterable[tuple[str, str]]],
        stamp: Callable[[], tuple[int, int] | None],
        before: Callable[[], None] | None = None,
    ) -> None:
        self.node = node
        self.report = report
        self.common = common
        self.stamp = stamp
        self.before = before
        self.final = False  # the report being made is the last (close)
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self.msg = DiagnosticArray()
        self.status = DiagnosticStatus(
            name=node.get_fully_qualified_name().lstrip("/"), hardware_id="msbs"
        )
        self.msg.status = [self.status]
        self.timer = node.create_timer(period_s, self.publish, clock=clock)

    def publish(self) -> None:
        """Make the report and publish it."""
        if self.before is not None:
            self.before()
        level, message, fields = self.report()
        st = self.status
        st.level = level
        st.message = message
        values = [KeyValue(key=k, value=text(v)) for k, v in fields.items()]
        values += [KeyValue(key=k, value=v) for k, v in self.common()]
        if self.final:
            values.append(KeyValue(key="final_report", value="true"))
        st.values = values
        stamp = self.msg.header.stamp
        own = self.stamp()
        if own is not None:
            stamp.sec, stamp.nanosec = own
        else:
            stamp.sec, stamp.nanosec = self.node.get_clock().now().seconds_nanoseconds()
        self.pub.publish(self.msg)


def text(v: object) -> str:
    """A diagnostics value as text: floats with 6 significant digits (nan, inf as such),
    booleans as true/false, anything else by str()."""
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)
