"""In-process delivery between the nodes of one composed process (the rclpy counterpart of
rclcpp's intra-process communication).

Why: in `loop_container` every message between two of its nodes went through Fast DDS
inside the one participant and back into Python: a copy into the reader's history, the
EventsExecutor's dispatch of an executed input (~15 us of CPU per message on this 2-vCPU
machine, loaded), a take (~4 us) and an unpack (~3 us) per reader. Per 500 us period the
loop makes seven such deliveries (state -> CCD; position -> estimator, controller;
current -> estimator, controller; estimate -> controller; command -> plant), about 95 us
of the loop process's CPU (BENCHMARKS.md, "The default run (issue 22)").

How:

- `loop_container` calls `enable()` before it builds its nodes; a process of one node
  never does, and everything there is as before.
- Every `Outlet` (msbs_graph.endpoints) is a local writer of its topic's `Channel`, every
  executed input (`endpoints.subscribe`) and every decoding `Polled` input a local
  reader. `Outlet.publish` hands the message to the local readers first, unpacked once and
  shared (a wire record is an immutable named tuple; `Outlet.send` hands the record of the
  fields it packed, no unpacking), then publishes it on DDS as before, for the readers in
  other processes (the recorder, the runner's monitor, `ros2 topic echo`), whenever the
  publisher has a matched reader (VOLATILE: a write with none reaches nobody).
- An executed reader's message is queued and run by `drain()`, which the process's spin
  loop calls after its tickers and after each `spin_once` (msbs_graph.process), in the
  order the readers were made (the order Fast DDS delivers in within a participant). So a
  callback never runs inside another's publish: the plant's tick publishes its state and
  then its current before the CCD's callback runs, as with DDS, and a chain (state -> CCD
  -> position -> estimator, controller -> command) runs to its end in one drain.
- A polled reader keeps a local queue of its QoS depth (KEEP_LAST), taken before DDS.
- A local reader has no DDS reader while every writer of its topic is in this process:
  Fast DDS 2.14 cannot keep one reader from matching its own participant's writers
  (`fastdds.ignore_local_endpoints` is a participant property there, and the participant's
  readiness, loop-parameter and safety topics need local matching). Instead `drain()`
  compares, every WATCH_PERIOD_S, the graph's writers of each topic read here with this
  process's own (`count_publishers`). As soon as a writer elsewhere appears (a second
  controller, a `ros2 topic pub`, a forged input, the other process of `--compose pairs`)
  each local reader of that topic gets its DDS reader too (logged once), so what the
  other writer sends is received and judged as in a process of one node: the plant's
  coil guard refuses, counts and names a second writer of the command (its commands
  never reach the coil, delivered or not). DDS then also delivers this process's own
  messages to that reader; those copies are dropped by content (the last RECENT messages
  published here on the topic): a byte-identical message carries nothing new.
- With the trace on (`enable(trace=True)`, loop_container's default), every message
  published on a loop topic is also kept by the process's `msbs_graph.trace.Tap` and
  goes out in a batch every trace.PERIOD_S (from drain()): the recorder and the runner's
  monitor read that batch instead of each loop topic at 2 kHz, so no sample wakes DDS
  for a reliable reader in another process. `close()` sends the final batch.
- A process whose writers publish from a thread of their own (the one-axis hardware
  bridge's rig reader) does not enable the bus (loop_container leaves it off then):
  `drain()` runs on the spin loop's thread only. The 6-DOF bridge's reader is a ticker of
  the spin loop (rig_bridge_node.RigBridge.HANDOFF), so its process enables the bus.

Lockstep is unchanged in what it computes: its inputs go through the Sequencer
(msbs.loop.lockstep), which orders them by sample index whatever the delivery, and every
local delivery arrives (nothing is lost in-process).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.serialization import serialize_message

from msbs_graph import trace, wire
from msbs_graph.rclpy_typed import logger_of

__all__ = [
    "RECENT",
    "WATCH_PERIOD_S",
    "Channel",
    "ExecutedReader",
    "LocalBus",
    "PolledQueue",
    "active",
    "close",
    "disable",
    "drain",
    "enable",
]

# How often drain() looks for writers of a locally read topic outside this process [s].
WATCH_PERIOD_S = 0.05
# How many of this process's last messages per topic are recognised when DDS delivers
# them again (only once a writer elsewhere exists): 2 s at 2 kHz, more than any reader's
# queue holds between two takes.
RECENT = 4096


class Channel:
    """One topic's local writers and readers in this process."""

    __slots__ = (
        "msg_type",
        "readers",
        "recent",
        "remote",
        "tap_index",
        "topic",
        "unpack",
        "writers",
    )

    def __init__(self, topic: str, msg_type: type) -> None:
        self.topic = topic
        self.msg_type = msg_type
        self.unpack = wire.codec(msg_type).unpack
        self.writers = 0  # Outlets on the topic in this process
        self.readers: list[ExecutedReader | PolledQueue] = []
        # Set once a writer elsewhere exists: this process's last messages (a dict as an
        # ordered set), so their DDS copies are dropped.
        self.recent: dict[bytes, None] | None = None
        self.remote = False
        self.tap_index: int | None = None  # the trace's index of the topic, if tapped

    def remember(self, raw: bytes) -> None:
        """Keep `raw` among the recent messages (only while a DDS reader exists here)."""
        recent = self.recent
        if recent is not None:
            recent[raw] = None
            if len(recent) > RECENT:
                del recent[next(iter(recent))]

    def is_own(self, raw: bytes) -> bool:
        """Whether `raw`, taken from DDS, is a copy of a message published here."""
        recent = self.recent
        return recent is not None and self.writers > 0 and raw in recent


class ExecutedReader:
    """A local executed input: `callback(record)` for every local message (queued, run by
    drain()), and a DDS reader (`on_raw(bytes)`, as rclpy calls it) once a writer
    elsewhere exists."""

    __slots__ = ("bus", "callback", "channel", "node", "on_raw", "qos", "sub")

    def __init__(
        self,
        bus: LocalBus,
        node: Node,
        channel: Channel,
        on_raw: Callable[[bytes], None],
        callback: Callable[[Any], None],
        qos: QoSProfile,
    ) -> None:
        self.bus = bus
        self.node = node
        self.channel = channel
        self.on_raw = on_raw
        self.callback = callback
        self.qos = qos
        self.sub: Any = None

    def deliver(self, rec: Any, _received_ns: int) -> None:
        """Queue a local message for drain()."""
        self.bus.events.append((self.callback, rec))

    def open_dds(self) -> None:
        """Read the topic over DDS too (a writer elsewhere exists)."""
        if self.sub is not None:
            return
        channel, on_raw = self.channel, self.on_raw

        def from_dds(raw: bytes) -> None:
            if not channel.is_own(raw):
                on_raw(raw)

        self.sub = self.node.create_subscription(
            channel.msg_type, channel.topic, from_dds, self.qos, raw=True
        )

    def get_publisher_count(self) -> int:
        """The writers this input has: this process's, and over DDS once it reads there
        (which then also matches this process's own)."""
        local = self.channel.writers
        return local if self.sub is None else max(local, self.sub.get_publisher_count())


class PolledQueue:
    """A local polled input's queue: (record, received ns) of the input's KEEP_LAST depth;
    `owner` (msbs_graph.endpoints.Polled) opens its DDS reader once a writer elsewhere
    exists."""

    __slots__ = ("channel", "owner", "queue")

    def __init__(self, channel: Channel, owner: Any, qos: QoSProfile) -> None:
        self.channel = channel
        self.owner = owner
        keep_all = qos.history == HistoryPolicy.KEEP_ALL
        self.queue: deque[tuple[Any, int]] = deque(maxlen=None if keep_all else max(qos.depth, 1))

    def deliver(self, rec: Any, received_ns: int) -> None:
        """Keep a local message until it is taken (the oldest goes when the queue is full)."""
        self.queue.append((rec, received_ns))

    def open_dds(self) -> None:
        """Read the topic over DDS too (a writer elsewhere exists)."""
        self.owner.open_dds()


class LocalBus:
    """The channels of this process, the queue of executed deliveries, the remote watch."""

    def __init__(self, tap: trace.Tap | None = None) -> None:
        self.tap = tap  # the loop trace's batches (None: no trace)
        self.channels: dict[str, Channel] = {}
        self.events: deque[tuple[Callable[[Any], None], Any]] = deque()
        self.graph_node: Node | None = None  # any node of the context: graph queries
        self.next_watch_ns = 0
        self.delivered = 0  # local deliveries (each reader counts)

    def channel(self, topic: str, msg_type: type) -> Channel:
        """The channel of `topic` (made on first use)."""
        ch = self.channels.get(topic)
        if ch is None:
            ch = self.channels[topic] = Channel(topic, msg_type)
        elif ch.msg_type is not msg_type:
            raise TypeError(
                f"{topic}: {msg_type.__name__} here, {ch.msg_type.__name__} elsewhere in this "
                "process"
            )
        return ch

    def writer(self, topic: str, msg_type: type) -> Channel:
        """Register an Outlet on `topic`; its channel."""
        ch = self.channel(topic, msg_type)
        ch.writers += 1
        if self.tap is not None and ch.tap_index is None:
            ch.tap_index = self.tap.index(topic, msg_type)
        return ch

    def executed(
        self,
        node: Node,
        msg_type: type,
        topic: str,
        on_raw: Callable[[bytes], None],
        callback: Callable[[Any], None],
        qos: QoSProfile,
    ) -> ExecutedReader:
        """Register an executed input (endpoints.subscribe)."""
        reader = ExecutedReader(self, node, self.channel(topic, msg_type), on_raw, callback, qos)
        self._add(reader, node)
        return reader

    def polled(self, owner: Any, node: Node, msg_type: type, qos: QoSProfile) -> PolledQueue:
        """Register a polled input (endpoints.Polled)."""
        reader = PolledQueue(self.channel(owner.topic, msg_type), owner, qos)
        self._add(reader, node)
        return reader

    def _add(self, reader: ExecutedReader | PolledQueue, node: Node) -> None:
        reader.channel.readers.append(reader)
        if self.graph_node is None:
            self.graph_node = node
        if reader.channel.remote:
            reader.open_dds()

    def publish(self, ch: Channel, msg: object, rec: Any = None) -> None:
        """Hand `msg` (CDR bytes or a message) to the local readers of `ch` (and to the
        trace, if it carries the topic); `rec`: its wire record if the writer has it
        (Outlet.send), else the bytes are unpacked once for every reader."""
        tap_index = ch.tap_index
        if not ch.readers and ch.recent is None and tap_index is None:
            return
        raw: bytes = msg if type(msg) is bytes else serialize_message(msg)
        now = time.time_ns()
        if tap_index is not None:
            self.tap.add(tap_index, now, raw)  # type: ignore[union-attr]  # set with the tap
        ch.remember(raw)
        if not ch.readers:
            return
        if rec is None:
            rec = ch.unpack(raw)  # our own pack: well formed
        for r in ch.readers:
            r.deliver(rec, now)
        self.delivered += len(ch.readers)

    def drain(self) -> None:
        """Run every queued executed delivery (and those they queue), in order; look for
        writers elsewhere every WATCH_PERIOD_S; send the trace's batch when it is due."""
        events = self.events
        while events:
            callback, rec = events.popleft()
            callback(rec)
        now = time.monotonic_ns()
        tap = self.tap
        if tap is not None and tap.due(now):
            tap.flush(now)
        if now >= self.next_watch_ns:
            self.next_watch_ns = now + int(WATCH_PERIOD_S * 1e9)
            self.watch()

    def watch(self) -> None:
        """Open the DDS readers of a topic once the graph shows a writer of it that is not
        one of this process's."""
        node = self.graph_node
        if node is None:
            return
        for ch in self.channels.values():
            if ch.remote or not ch.readers:
                continue
            others = node.count_publishers(ch.topic) - ch.writers
            if others > 0:
                self.open_remote(ch, others)

    def open_remote(self, ch: Channel, others: int) -> None:
        """Read `ch` over DDS too, from now on (and drop the copies of our own messages)."""
        ch.remote = True
        if ch.writers:
            ch.recent = {}
        for r in ch.readers:
            r.open_dds()
        if self.graph_node is not None:
            logger_of(self.graph_node).info(
                f"{ch.topic}: {others} writer(s) outside this process: its readers here "
                f"read DDS too ({ch.writers} writer(s) here delivered in-process)"
            )


_BUS: LocalBus | None = None


def enable(trace_topics: bool = False) -> LocalBus:
    """Turn in-process delivery on for this process (before its nodes are built); with
    `trace_topics`, the loop topics' messages also go out batched (msbs_graph.trace)."""
    global _BUS
    if _BUS is None:
        _BUS = LocalBus(trace.Tap() if trace_topics else None)
    return _BUS


def close() -> None:
    """The process's end, after its nodes closed: the trace's final batch out and
    acknowledged (a no-op without the bus or the trace)."""
    bus = _BUS
    if bus is not None and bus.tap is not None and not bus.tap.close():
        if bus.graph_node is not None:
            logger_of(bus.graph_node).warning(
                f"the readers of {trace.TRACE} had not acknowledged its final batch within "
                f"{trace.ACK_WAIT_S:g} s: a recorder may miss the last messages"
            )


def disable() -> None:
    """Turn it off again (tests; endpoints made while it was on keep their channel)."""
    global _BUS
    _BUS = None


def active() -> LocalBus | None:
    """The bus if in-process delivery is on here, else None."""
    return _BUS


def drain() -> None:
    """Run the queued local deliveries (a no-op unless the bus is on): the spin loop's
    hook, after its tickers and after each spin_once."""
    if _BUS is not None:
        _BUS.drain()
