"""The loop trace: a composed loop process's loop-topic messages, batched for its readers in
other processes (msbs_interfaces/LoopTrace on TRACE).

Why: in `loop_container` the loop's messages go between its nodes in-process
(msbs_graph.local_bus), but the recorder and the runner's monitor still read five loop
topics at 2 kHz each over RELIABLE DDS. Every sample then wakes Fast DDS's event thread
in the loop process (~100 us per 500 us period, BENCHMARKS.md) and the recorder's
receive thread: ~1.6 of this machine's 2 CPUs went to the loop, its bag and its monitor.

How: a `Tap` in the loop process keeps the CDR bytes of every message an Outlet
publishes on a loop topic (msbs.topics.LOOP_TOPICS; the 6-DOF loop's SIXDOF_LOOP_TOPICS),
with its topic and publish time (system clock), and every PERIOD_S (or at MAX_ENTRIES)
publishes them as one LoopTrace batch: RELIABLE, KEEP_LAST DEPTH. A batch goes out every
PERIOD_S even when empty, so a reader learns which topics the trace carries (`topics`)
before the loop starts. The loop's topics are still published on DDS as before (`ros2
topic echo` sees them); only the recorder and the monitor read the trace instead.

Nothing is lost silently: batches carry the source's sequence number (a gap is a lost
batch, named by its number) and per topic the total published so far (`totals`), so a
`TraceReader` counts the messages a lost batch held, per topic, and those published
before its first batch. The last batch is marked `final` and acknowledged before the
process closes (`Tap.close`).

The batch is packed and unpacked here (XCDR1, as msbs_graph.wire; tests/msbs_graph/
test_trace.py checks it byte for byte against rclpy.serialization), so neither side
builds a Python message of it.
"""

from __future__ import annotations

import os
import socket
import struct
import sys
import time
from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple

from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msbs.topics import LOOP_TOPICS, SIXDOF_LOOP_TOPICS
from msbs_graph.rclpy_typed import destroy, qos_profile
from msbs_graph.wire import WireError
from msbs_interfaces.msg import LoopTrace

__all__ = [
    "ACK_WAIT_S",
    "DEPTH",
    "MAX_ENTRIES",
    "PERIOD_S",
    "TRACE",
    "Batch",
    "Ledger",
    "Pending",
    "Tap",
    "TraceReader",
    "pack",
    "pack_pending",
    "trace_qos",
    "unpack",
]

TRACE = "/msbs/graph/loop_trace"
# Time between two batches [s]: 50 wake-ups a second for each reader, not 10,000; the
# recorder polls every 10 ms and the monitor about as often, so a batch waits little.
PERIOD_S = 0.02
# A batch goes out early once it holds this many messages (~40 KB of loop messages):
# lockstep runs faster than real time, and Fast DDS fragments samples past 64 KB.
MAX_ENTRIES = 512
# Batches kept for a reader that lags (10 s at PERIOD_S): a reliable writer overwrites
# only what none has acknowledged in that time, and the gap is then counted.
DEPTH = 500
# How long Tap.close waits for the readers to acknowledge the final batch [s].
ACK_WAIT_S = 3.0

_PERIOD_NS = int(PERIOD_S * 1e9)
_TAPPED = frozenset((*LOOP_TOPICS, *SIXDOF_LOOP_TOPICS))  # the topics a Tap carries
_LE = b"\x00\x01\x00\x00"  # CDR_LE encapsulation, options 0 (as msbs_graph.wire)
_U32 = struct.Struct("<I")


def trace_qos() -> QoSProfile:
    """RELIABLE, VOLATILE, KEEP_LAST DEPTH: the trace's writer and readers alike."""
    return qos_profile(
        history=HistoryPolicy.KEEP_LAST,
        depth=DEPTH,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


class Batch(NamedTuple):
    """One LoopTrace message: its source, sequence number, final flag, topic table (names,
    types, totals) and entries as (topic index, publish time [ns], CDR bytes)."""

    source: str
    sequence: int
    final: bool
    topics: tuple[str, ...]
    types: tuple[str, ...]
    totals: tuple[int, ...]
    entries: list[tuple[int, int, bytes]]


# ------------------------------------------------------------------------------- codec


class _Out:
    """An XCDR1 little-endian buffer: each primitive aligned to its size from the end of
    the encapsulation header."""

    def __init__(self) -> None:
        self.parts: list[bytes | bytearray] = [_LE]
        self.off = 0

    def put(self, data: bytes | bytearray, align: int) -> None:
        pad = -self.off % align
        if pad:
            self.parts.append(b"\x00" * pad)
        self.parts.append(data)
        self.off += pad + len(data)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.put(_U32.pack(len(raw)) + raw, 4)

    def array(self, code: str, size: int, values: Any) -> None:
        """A sequence of primitives (`code`, `size` bytes each)."""
        n = len(values)
        self.put(_U32.pack(n), 4)
        if n:
            self.put(struct.pack(f"<{n}{code}", *values), size)


class Pending:
    """A batch's entries as they are kept, already in their CDR arrays: the topic indices,
    the stamps, the payloads' end offsets and the payloads. Why: packed at the flush, 200
    entries (a 20 ms batch of the 6-DOF loop) took 145 us of a 500 us period, and the
    period's tick was late; kept this way, an entry costs about a microsecond as it comes
    and the flush joins four buffers."""

    __slots__ = ("ends", "index", "payload", "stamps")

    def __init__(self, entries: Iterable[tuple[int, int, bytes]] = ()) -> None:
        self.index = bytearray()
        self.stamps = array("q")
        self.ends = array("I")
        self.payload = bytearray()
        for i, stamp_ns, raw in entries:
            self.add(i, stamp_ns, raw)

    def add(self, index: int, stamp_ns: int, raw: bytes) -> None:
        """Keep one entry: topic `index`, publish time [ns], its CDR bytes."""
        self.index.append(index)
        self.stamps.append(stamp_ns)
        self.payload += raw
        self.ends.append(len(self.payload))

    def __len__(self) -> int:
        return len(self.stamps)

    def entries(self) -> list[tuple[int, int, bytes]]:
        """The entries as (topic index, publish time [ns], CDR bytes)."""
        out, start = [], 0
        for i, stamp, end in zip(self.index, self.stamps, self.ends, strict=True):
            out.append((i, stamp, bytes(self.payload[start:end])))
            start = end
        return out


def _little(a: array[int]) -> bytes:
    """An array's bytes little-endian (CDR_LE), whatever the machine's order."""
    if sys.byteorder == "little":
        return a.tobytes()
    swapped = array(a.typecode, a)
    swapped.byteswap()
    return swapped.tobytes()


def pack(batch: Batch) -> bytes:
    """The CDR bytes of a LoopTrace with `batch`'s contents (as rclpy serializes it)."""
    return pack_pending(
        batch.source,
        batch.sequence,
        batch.final,
        (batch.topics, batch.types, batch.totals),
        Pending(batch.entries),
    )


def pack_pending(
    source: str,
    sequence: int,
    final: bool,
    table: tuple[tuple[str, ...], tuple[str, ...], tuple[int, ...]],
    pending: Pending,
) -> bytes:
    """The CDR bytes of a LoopTrace: `source`, `sequence`, `final`, the topic `table`
    (names, types, totals) and the `pending` entries (`pack`, and the Tap's flush)."""
    topics, types, totals = table
    out = _Out()
    out.string(source)
    out.put(struct.pack("<Q", sequence), 8)
    out.put(b"\x01" if final else b"\x00", 1)
    for names in (topics, types):
        out.put(_U32.pack(len(names)), 4)
        for name in names:
            out.string(name)
    out.array("Q", 8, totals)
    n = len(pending)
    out.put(_U32.pack(n), 4)
    out.put(pending.index, 1)  # a bytearray: joined once, not copied first
    out.put(_U32.pack(n), 4)
    if n:
        out.put(_little(pending.stamps), 8)
    out.put(_U32.pack(n), 4)
    if n:
        out.put(_little(pending.ends), 4)
    out.put(_U32.pack(len(pending.payload)), 4)
    out.put(pending.payload, 1)
    return b"".join(out.parts)


class _In:
    """Reads an XCDR1 buffer written by `_Out` (or rclpy), either byte order."""

    def __init__(self, raw: bytes) -> None:
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise WireError(f"LoopTrace: not a CDR message (encapsulation {raw[:4].hex()})")
        self.raw = raw
        self.order = "<" if raw[1] == 1 else ">"
        self.off = 0

    def take(self, code: str, size: int, n: int = 1) -> tuple[Any, ...]:
        self.off += -self.off % size
        values = struct.unpack_from(f"{self.order}{n}{code}", self.raw, 4 + self.off)
        self.off += n * size
        return values

    def count(self) -> int:
        (n,) = self.take("I", 4)
        if 4 + self.off + n > len(self.raw):
            raise WireError(f"LoopTrace: a sequence of {n} overruns the message")
        return int(n)

    def blob(self, n: int) -> bytes:
        start = 4 + self.off
        if start + n > len(self.raw):
            raise WireError(f"LoopTrace: {n} bytes overrun the message")
        self.off += n
        return self.raw[start : start + n]

    def string(self) -> str:
        n = self.count()
        text = self.blob(n)
        if n < 1 or text[-1] != 0:
            raise WireError("LoopTrace: a string lacks its NUL")
        return text[:-1].decode("utf-8")


def unpack(raw: bytes) -> Batch:
    """The Batch of LoopTrace CDR bytes `raw`; a WireError says what is malformed."""
    try:
        src = _In(raw)
        source = src.string()
        (sequence,) = src.take("Q", 8)
        (final,) = src.take("?", 1)
        topics = tuple(src.string() for _ in range(src.count()))
        types = tuple(src.string() for _ in range(src.count()))
        totals = src.take("Q", 8, src.count())
        index = src.blob(src.count())
        stamps = src.take("q", 8, src.count())
        ends = src.take("I", 4, src.count())
        payload = src.blob(src.count())
    except (struct.error, UnicodeDecodeError) as exc:
        raise WireError(f"LoopTrace: malformed message of {len(raw)} bytes ({exc})") from None
    if not len(index) == len(stamps) == len(ends) or len(totals) != len(topics):
        raise WireError("LoopTrace: entry or topic arrays of different lengths")
    if any(i >= len(topics) for i in index) or (ends and ends[-1] > len(payload)):
        raise WireError("LoopTrace: an entry's topic index or end offset is out of range")
    entries, start = [], 0
    for i, stamp, end in zip(index, stamps, ends, strict=True):
        entries.append((i, stamp, payload[start:end]))
        start = end
    return Batch(source, sequence, final, topics, types, tuple(totals), entries)


# --------------------------------------------------------------------------------- tap


def _type_name(msg_type: type) -> str:
    return f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"


class Tap:
    """The loop process's side: `add` each loop-topic message as it is published, `due`
    and `flush` from the spin loop (msbs_graph.local_bus.drain), `close` at the end."""

    def __init__(self, context: Context | None = None) -> None:
        self.context = context  # the writer's (None: rclpy's default, as spin_nodes's)
        self.source = f"{socket.gethostname()}:{os.getpid()}"
        self.topics: list[str] = []
        self.types: list[str] = []
        self.totals: list[int] = []
        self.entries = Pending()  # what the next batch carries
        self.sequence = 0
        self.next_ns = 0
        self.node: Node | None = None
        self.pub: Any = None

    def index(self, topic: str, msg_type: type) -> int | None:
        """The trace's index of `topic` (added on first use), None if not a loop topic.
        The first makes the trace's writer: on a node of its own, as the loop's nodes are
        being built (rclpy is up), so the trace is in the graph with the loop's topics."""
        if topic not in _TAPPED:
            return None
        if topic in self.topics:
            return self.topics.index(topic)
        if self.node is None:
            self.node = Node(
                "_msbs_loop_trace",
                context=self.context,
                enable_rosout=False,
                start_parameter_services=False,
            )
            self.pub = self.node.create_publisher(LoopTrace, TRACE, trace_qos())
        self.topics.append(topic)
        self.types.append(_type_name(msg_type))
        self.totals.append(0)
        return len(self.topics) - 1

    def add(self, index: int, stamp_ns: int, raw: bytes) -> None:
        """Keep one published message for the next batch."""
        self.entries.add(index, stamp_ns, raw)
        self.totals[index] += 1

    def due(self, now_ns: int) -> bool:
        """Whether a batch is to go out now (monotonic clock [ns])."""
        return now_ns >= self.next_ns or len(self.entries) >= MAX_ENTRIES

    def flush(self, now_ns: int, final: bool = False) -> None:
        """Publish what is kept as one batch (also when empty: the readers' heartbeat)."""
        if self.pub is None:
            return
        self.next_ns = now_ns + _PERIOD_NS
        table = (tuple(self.topics), tuple(self.types), tuple(self.totals))
        raw = pack_pending(self.source, self.sequence, final, table, self.entries)
        self.entries = Pending()
        self.sequence += 1
        self.pub.publish(raw)

    def matched(self) -> int:
        """The trace's matched readers (counted as readers of every topic it carries)."""
        return 0 if self.pub is None else int(self.pub.get_subscription_count())

    def close(self) -> bool:
        """Send the final batch and wait for its readers to acknowledge it; False if they
        did not within ACK_WAIT_S."""
        if self.pub is None:
            return True
        self.flush(time.monotonic_ns(), final=True)
        acked = bool(self.pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S)))
        if self.node is not None:
            destroy(self.node)
        self.node = self.pub = None
        return acked


# ------------------------------------------------------------------------------ reader


@dataclass
class _Source:
    """What a reader knows of one source: its next sequence number and totals."""

    next_sequence: int
    totals: dict[str, int]
    final: bool = False


class Ledger:
    """What the batches taken so far say: the topics carried (-> message type), each
    source's next sequence number and totals, and what was lost: `lost_batches` names
    each lost batch as "source#sequence", `lost` counts the messages lost per topic (in
    lost batches, or published before the source's first batch taken)."""

    def __init__(self) -> None:
        self.carried: dict[str, str] = {}
        self.sources: dict[str, _Source] = {}
        self.lost_batches: list[str] = []
        self.lost: dict[str, int] = {}

    def account(self, batch: Batch) -> None:
        """Take `batch` into account (in the order its source sent them)."""
        for topic, kind in zip(batch.topics, batch.types, strict=True):
            self.carried.setdefault(topic, kind)
        in_batch = dict.fromkeys(batch.topics, 0)
        for i, _stamp, _raw in batch.entries:
            in_batch[batch.topics[i]] += 1
        src = self.sources.get(batch.source)
        if src is None:
            src = self.sources[batch.source] = _Source(batch.sequence, {})
        elif batch.sequence != src.next_sequence:
            self.lost_batches += [
                f"{batch.source}#{k}" for k in range(src.next_sequence, batch.sequence)
            ]
        for topic, total in zip(batch.topics, batch.totals, strict=True):
            missed = total - in_batch[topic] - src.totals.get(topic, 0)
            if missed > 0:
                self.lost[topic] = self.lost.get(topic, 0) + missed
            src.totals[topic] = total
        src.next_sequence = batch.sequence + 1
        src.final = src.final or batch.final

    def finished(self) -> bool:
        """Whether every source heard from has sent its final batch."""
        return all(s.final for s in self.sources.values())

    def lost_text(self) -> str:
        """What was lost, in words ('' if nothing)."""
        if not self.lost_batches and not self.lost:
            return ""
        msgs = ", ".join(f"{t} {n}" for t, n in sorted(self.lost.items())) or "none"
        if not self.lost_batches:
            return f"trace messages lost before its first batch: {msgs}"
        names = ", ".join(self.lost_batches[:10]) + (" ..." if len(self.lost_batches) > 10 else "")
        return f"{len(self.lost_batches)} trace batch(es) lost ({names}); messages lost: {msgs}"


class TraceReader(Ledger):
    """The readers' side (the recorder, the runner's monitor): `batches()` yields the
    batches that arrived, their losses counted (Ledger); `carried` is known before the
    loop starts (batches go out empty too)."""

    def __init__(self, node: Node) -> None:
        super().__init__()
        # Here, not at the top: endpoints imports local_bus, which imports this module.
        from msbs_graph.endpoints import Polled

        self.node = node
        self.sub = Polled(node, LoopTrace, TRACE, trace_qos(), decode=False)
        self.malformed = 0
        self.since = time.monotonic()  # when the reader was made

    def heard(self) -> bool:
        """Whether a batch has arrived."""
        return bool(self.sources)

    def writers(self) -> int:
        """The trace writers matched (one per composed loop process)."""
        return int(self.sub.get_publisher_count())

    def batches(self) -> Iterator[Batch]:
        """The batches that arrived since the last call, in order, their losses counted;
        a malformed one is counted in `malformed` and skipped."""
        while (got := self.sub.take_serialized()) is not None:
            try:
                batch = unpack(got[0])
            except WireError:
                self.malformed += 1
                continue
            self.account(batch)
            yield batch

    def close(self) -> None:
        """Destroy the reader's subscription."""
        if self.sub.sub is not None:
            self.node.destroy_subscription(self.sub.sub)
            self.sub.sub = None
