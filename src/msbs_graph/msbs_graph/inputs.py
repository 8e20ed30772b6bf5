"""A loop node's inputs: executed and polled; the sample-index gate and the position
sample the estimator and the controller act on (lockstep inputs: msbs_graph.sequencer).

- `Inputs` makes a node's subscriptions and keeps what its readiness report needs of
  them (the matched writers of each); a message that does not unpack is dropped and
  reported: `inlet` (executed: a callback per message, given as its wire record,
  msbs_graph.wire) and `polled` (taken when the node needs it, on a hidden node no
  executor spins: msbs_graph.endpoints.Polled).
- `SampleGate`: real time, the index of the sample a node is triggered by goes through
  msbs.runtime.sample_index (a restart's backward jump is a resync, a sample that came
  after a newer one is late and dropped, an index far ahead is rejected, a duplicate
  dropped), each resync, late sample and rejection noted once (burst-limited).
- `PositionSample`: the CCD sample (y [m], its valid flag, its index k) the node
  handles, and its stamp, which becomes the node's (what it publishes carries it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from rclpy.node import Node
from rclpy.qos import QoSProfile

from msbs.runtime import sample_index
from msbs_graph import wire
from msbs_graph.endpoints import Polled, subscribe
from msbs_graph.notes import WARN
from msbs_graph.qos import input_qos
from msbs_graph.rclpy_typed import destroy

__all__ = ["Inlet", "Inputs", "PositionSample", "SampleGate"]


class Inlet(Protocol):
    """An executed input as `Inputs.inlet` returns it: rclpy's Subscription or an
    in-process reader (msbs_graph.local_bus.ExecutedReader); both count their writers."""

    def get_publisher_count(self) -> int:
        """How many writers this input has matched."""


class Inputs:
    """The subscriptions of `node` (the module docstring has the kinds); `on_malformed(
    topic, error)` is told of each message that does not unpack (it is dropped)."""

    def __init__(
        self, node: Node, lockstep_mode: bool, on_malformed: Callable[[str, Exception], None]
    ) -> None:
        self.node = node
        self.lockstep = lockstep_mode
        self.on_malformed = on_malformed
        self.matched: list[tuple[str, Callable[[], int]]] = []  # topic, matched writers
        self._passive: Node | None = None

    def counts(self) -> dict[str, int]:
        """Matched writers of each input, as `in:<topic>` (the readiness report's keys)."""
        return {"in:" + topic: matched() for topic, matched in self.matched}

    def inlet(
        self,
        msg_type: type,
        topic: str,
        callback: Callable[[Any], None],
        qos: QoSProfile | None = None,
    ) -> Inlet:
        """An executed input: `callback` runs for every message, given as its wire record
        (taken serialized and unpacked); a malformed one is reported and never passed on.
        `qos`: the control path's (input_qos) unless given."""
        unpack = wire.codec(msg_type).unpack
        on_malformed = self.on_malformed

        def on_raw(raw: bytes) -> None:
            try:
                rec = unpack(raw)
            except wire.WireError as exc:
                on_malformed(topic, exc)
                return
            callback(rec)

        qos = qos if qos is not None else input_qos(self.lockstep)
        # rclpy's subscription, or an in-process reader (msbs_graph.local_bus).
        sub: Inlet = subscribe(self.node, msg_type, topic, on_raw, callback, qos)
        self.matched.append((topic, sub.get_publisher_count))
        return sub

    def polled(self, msg_type: type, topic: str, qos: QoSProfile | None = None) -> Polled:
        """An input read with take() when the node needs it, never executed."""
        if self._passive is None:
            # A hidden node that no executor spins: its readers fill, nothing dispatches.
            node = self.node
            self._passive = Node(
                f"_{node.get_name()}_inputs",
                context=node.context,
                namespace=node.get_namespace(),
                enable_rosout=False,
                start_parameter_services=False,
            )
        polled = Polled(
            self._passive,
            msg_type,
            topic,
            qos if qos is not None else input_qos(self.lockstep),
            self.on_malformed,
        )
        self.matched.append((topic, polled.get_publisher_count))
        return polled

    def destroy(self) -> None:
        """Destroy the hidden node of the polled inputs (the node is going)."""
        if self._passive is not None:
            destroy(self._passive)
            self._passive = None


class SampleGate:
    """The real-time sample-index gate of a node's triggering input (msbs.runtime.
    sample_index, one second of samples of `control_period` as its forward bound, 10 ms as
    its late window), with its notes: a rejected index (what `rejected` then says
    happens), a late one (dropped) and a resync (`resync`: what starts afresh) are each
    noted under the key `index` through `note`."""

    __slots__ = ("counts", "gate", "note", "rejected", "resync")

    def __init__(
        self,
        note: Callable[[str, object, str, bytes], bool],
        control_period: float,
        resync: str,
        rejected: str = "",
    ) -> None:
        self.gate = sample_index.IndexGate(
            sample_index.jump_bound(control_period), sample_index.late_bound(control_period)
        )
        self.counts = self.gate.counts  # resyncs, rejected, duplicates, late, skipped
        self.note = note
        self.resync = resync
        self.rejected = rejected

    def offer(self, k: int, answered: int) -> str:
        """The verdict on sample index `k` (sample_index.ACCEPT, RESYNC, LATE, DUPLICATE
        or REJECT); `answered` is the last index the node answered (for the notes)."""
        gate = self.gate
        verdict = gate.offer(k)
        if verdict is sample_index.REJECT:
            self.note(
                "index",
                "rejected",
                f"rejected sample index {k}: more than {gate.max_jump} samples ahead of "
                f"{gate.last} (or beyond {sample_index.MAX_INDEX})"
                + (f"; {self.rejected}" if self.rejected else ""),
                WARN,
            )
        elif verdict is sample_index.LATE:
            self.note(
                "index",
                ("late", self.counts["late"]),
                f"dropped sample index {k}: it came after {gate.last} (a second writer's "
                "or a reordered sample)",
                WARN,
            )
        elif verdict is sample_index.RESYNC:
            self.note(
                "index",
                ("resync", self.counts["resyncs"]),
                f"sample index went from {answered} to {k} (a plant or rig restart): "
                f"resync, {self.resync}",
                WARN,
            )
        return verdict


class PositionSample:
    """The CCD sample a node handles: `y` [m], `ok` (its valid flag), `k` (its index, -1
    before the first); `take` also makes its stamp `node.stamp` (what the node publishes
    for it, and its lockstep diagnostics, carry the instant x(k) held)."""

    __slots__ = ("k", "node", "ok", "y")

    def __init__(self, node: Any) -> None:
        self.node = node
        self.y = 0.0
        self.ok = False
        self.k = -1

    def take(self, msg: Any) -> None:
        """Hold position sample `msg` (a PositionMeasurement wire record)."""
        self.y = msg.position
        self.ok = msg.valid
        self.k = msg.sample_index
        self.node.stamp = (msg.stamp_sec, msg.stamp_nanosec)
