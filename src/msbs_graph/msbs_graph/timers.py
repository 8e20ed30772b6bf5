"""The timer choice of a loop node's periodic callbacks.

Under spin_nodes (msbs_graph.process) a node's periodic callback is a Ticker of the
process's own loop (msbs.runtime.timing): precise deadlines, and re-arming it is a plain
store (a ROS timer's reset() wakes the EventsExecutor's timer thread each time). A node
built into someone else's executor (the tests) gets a steady-clock ROS timer instead.
Both have cancel().
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock
from rclpy.node import Node

from msbs.runtime.timing import Ticker

__all__ = ["periodic"]


def periodic(
    node: Node,
    tickers: list[Ticker] | None,
    period_s: float,
    callback: Callable[[], None],
    clock: Clock,
) -> Any:
    """A periodic `callback` every `period_s`: a Ticker added to `tickers` (the process's
    loop, when spin_nodes runs the node), else a ROS timer of `node` on `clock`."""
    if tickers is None:
        return node.create_timer(period_s, callback, clock=clock)
    ticker = Ticker(period_s, callback)
    tickers.append(ticker)
    return ticker
