"""The loop trace as the live view reads it (msbs_bringup.live_view_node): the newest
message of each loop topic a composed loop process traced, without a reader of the loop
topic itself.

Why: in a composed loop process (`loop_container`, msbs_graph.local_bus) a loop topic is
published on DDS only while a reader in another process matched it; a live view's direct
reader of /msbs/sixdof/plant/state would make the 2 kHz loop write every state to DDS
again (the hop that costs ~60 us of the loop's CPU per message on this machine,
BENCHMARKS.md). The process already sends its loop messages in one batch every 20 ms
(msbs_graph.trace, for the runner's monitor and the recorder): the live view takes the
newest entry of each topic from those batches, so watching costs the loop one more
reader of a 50 Hz batch, not one more per 2 kHz message.

The feed's reader is BEST_EFFORT, KEEP_LAST(DEPTH) (a screen: a lost batch is a gap,
and a best-effort reader never makes the trace's writer resend or wait at its close),
made only while the view wants a loop topic and a trace writer is in the graph. Which
topics the trace carries is known from the first batch (batches go out every 20 ms, empty
too); until it came, or for TRACE_WAIT_S after the reader was made, a topic counts as
`pending` (the view waits instead of making a direct reader the loop would write to).
"""

from __future__ import annotations

import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs_graph import trace
from msbs_graph.endpoints import Polled
from msbs_graph.wire import WireError
from msbs_interfaces.msg import LoopTrace

__all__ = ["DEPTH", "TRACE_WAIT_S", "TraceFeed"]

# Batches kept between two ticks: at 50 Hz one a tick in real time; lockstep, faster than
# real time, sends one per trace.MAX_ENTRIES messages.
DEPTH = 16
# How long a trace writer in the graph may stay silent before the view reads the loop
# topics directly after all [s] (batches come every trace.PERIOD_S).
TRACE_WAIT_S = 2.0


class TraceFeed:
    """The newest CDR bytes of each traced loop topic since the last `take` (module
    docstring); `update` once per tick."""

    def __init__(self, node: Node) -> None:
        self.node = node  # the live view's hidden input node (no executor spins it)
        self.input: Polled | None = None
        self.carried: set[str] = set()
        self.newest: dict[str, bytes] = {}
        self.since = 0.0  # when the reader was made [monotonic s]
        self.batches = 0  # taken, since the reader was made
        self.malformed = 0

    def update(self, wanted: bool) -> None:
        """Have a reader while `wanted` and a trace writer is in the graph (none else),
        and keep the newest entry of each topic of the batches that came."""
        if not wanted:
            self._close()
            return
        if self.input is None:
            if self.node.count_publishers(trace.TRACE) == 0:
                return
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=DEPTH,
                reliability=ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.VOLATILE,
            )
            self.input = Polled(self.node, LoopTrace, trace.TRACE, qos, decode=False)
            self.since, self.batches = time.monotonic(), 0
        while (got := self.input.take_serialized()) is not None:
            try:
                batch = trace.unpack(got[0])
            except WireError:
                self.malformed += 1  # a screen skips it; the recorder counts its losses
                continue
            self.batches += 1
            self.carried.update(batch.topics)
            for i, _stamp_ns, raw in batch.entries:
                self.newest[batch.topics[i]] = raw  # entries in publish order: the last wins

    def carries(self, topic: str) -> bool:
        """Whether the trace carries `topic` (read it here, not directly)."""
        return self.input is not None and topic in self.carried

    def pending(self) -> bool:
        """A trace writer is in the graph but its first batch has not come yet (for at
        most TRACE_WAIT_S): a loop topic it may carry is not read directly meanwhile."""
        return (
            self.input is not None
            and self.batches == 0
            and time.monotonic() - self.since < TRACE_WAIT_S
        )

    def take(self, topic: str) -> bytes | None:
        """The newest traced message of `topic` since the last take, or None."""
        return self.newest.pop(topic, None)

    def _close(self) -> None:
        if self.input is not None:
            self.node.destroy_subscription(self.input.sub)
            self.input = None
        self.carried.clear()
        self.newest.clear()
