"""The loop trace's batch codec (byte for byte against rclpy), its tap and its ledger of
lost batches (msbs_graph.trace)."""

from __future__ import annotations

from typing import Any

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from msbs.topics import COMMAND, ESTIMATE, STATE
from msbs_graph import trace
from msbs_graph.trace import Batch, Ledger, Tap
from msbs_graph.wire import WireError
from msbs_interfaces.msg import LoopTrace

TYPES = ("msbs_interfaces/msg/PlantState", "msbs_interfaces/msg/CoilCommand")


def batch(sequence: int, entries: list[tuple[int, int, bytes]], totals: tuple[int, ...]) -> Batch:
    return Batch("host:1", sequence, False, (STATE, COMMAND), TYPES, totals, entries)


def as_message(b: Batch) -> LoopTrace:
    ends, end = [], 0
    for _i, _s, raw in b.entries:
        end += len(raw)
        ends.append(end)
    return LoopTrace(
        source=b.source,
        sequence=b.sequence,
        final=b.final,
        topics=list(b.topics),
        types=list(b.types),
        totals=list(b.totals),
        topic_index=[e[0] for e in b.entries],
        stamp_ns=[e[1] for e in b.entries],
        end=ends,
        payload=b"".join(e[2] for e in b.entries),
    )


ENTRIES = [(0, 1_700_000_000_123_456_789, b"\x00\x01\x00\x00abc"), (1, -5, b"x" * 37), (0, 7, b"")]


@pytest.mark.parametrize(
    "b",
    [
        batch(0, [], (0, 0)),  # a heartbeat
        batch(2**40, ENTRIES, (2, 1)),
        Batch("h\u00e9:2", 3, True, (STATE,), TYPES[:1], (9,), [(0, 1, b"\xff" * 5)]),
    ],
)
def test_pack_is_rclpy_serialization_and_round_trips(b: Batch) -> None:
    raw = trace.pack(b)
    theirs = serialize_message(as_message(b))
    # The same layout (rclpy leaves its padding bytes uninitialised: compared through
    # each other's reading, not byte for byte).
    assert len(raw) == len(theirs)
    assert deserialize_message(raw, LoopTrace) == as_message(b)
    assert trace.unpack(theirs) == b
    assert trace.unpack(raw) == b


def test_malformed_batches_are_refused() -> None:
    raw = trace.pack(batch(1, ENTRIES, (2, 1)))
    with pytest.raises(WireError, match="LoopTrace"):
        trace.unpack(raw[: len(raw) - 3])
    with pytest.raises(WireError, match="not a CDR"):
        trace.unpack(b"\x07" + raw[1:])
    bad_index = batch(1, [(5, 0, b"")], (0, 0))
    with pytest.raises(WireError, match="out of range"):
        trace.unpack(trace.pack(bad_index))


def test_a_lost_batch_is_counted_and_named_with_its_messages() -> None:
    ledger = Ledger()
    m = b"\x00\x01\x00\x00m"
    ledger.account(batch(0, [(0, 1, m), (1, 2, m)], (1, 1)))
    ledger.account(batch(1, [(0, 3, m)], (2, 1)))
    # batch 2 (two states, one command) is lost
    ledger.account(batch(3, [(1, 9, m)], (4, 3)))
    assert ledger.lost_batches == ["host:1#2"]
    assert ledger.lost == {STATE: 2, COMMAND: 1}
    assert "host:1#2" in ledger.lost_text() and f"{STATE} 2" in ledger.lost_text()
    assert not ledger.finished()
    ledger.account(Batch("host:1", 4, True, (STATE, COMMAND), TYPES, (4, 3), []))
    assert ledger.finished() and ledger.lost_batches == ["host:1#2"]
    assert ledger.carried == dict(zip((STATE, COMMAND), TYPES, strict=True))


def test_messages_before_the_first_batch_taken_are_lost_not_batches() -> None:
    ledger = Ledger()
    ledger.account(batch(7, [(0, 1, b"")], (5, 0)))  # joined late: 4 states never seen
    assert ledger.lost_batches == [] and ledger.lost == {STATE: 4}
    assert ledger.lost_text().startswith("trace messages lost before its first batch")
    fresh = Ledger()
    fresh.account(batch(12, [], (0, 0)))  # heartbeats missed before the loop: nothing lost
    assert fresh.lost_text() == ""


class _Pub:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def publish(self, raw: bytes) -> None:
        self.sent.append(raw)


def test_tap_batches_what_was_published_in_order() -> None:
    tap = Tap()
    tap.topics, tap.types, tap.totals = [STATE, ESTIMATE], list(TYPES), [0, 0]
    pub: Any = _Pub()
    tap.pub = pub
    assert tap.index("/msbs/other", object) is None  # not a loop topic: not carried
    tap.add(0, 10, b"a")
    tap.add(1, 11, b"bb")
    tap.flush(0)
    tap.flush(5)  # an empty batch: a heartbeat
    for k in range(trace.MAX_ENTRIES):
        tap.add(0, k, b"c")
    assert tap.due(6)  # full: out before its period
    tap.flush(6, final=True)
    got = [trace.unpack(raw) for raw in pub.sent]
    assert [b.sequence for b in got] == [0, 1, 2]
    assert got[0].entries == [(0, 10, b"a"), (1, 11, b"bb")] and got[0].totals == (1, 1)
    assert got[1].entries == [] and got[1].totals == (1, 1)
    assert got[2].final and got[2].totals == (1 + trace.MAX_ENTRIES, 1)
    ledger = Ledger()
    for b in got:
        ledger.account(b)
    assert ledger.lost_text() == "" and ledger.finished()


def test_pending_entries_are_kept_as_given() -> None:
    # The tap keeps its entries in their CDR arrays as they come (trace.Pending): what it
    # packs is what was added, in order, and the batch unpacks to the same.
    kept = trace.Pending(ENTRIES)
    assert len(kept) == len(ENTRIES) and kept.entries() == ENTRIES
    raw = trace.pack_pending("host:1", 4, False, ((STATE, COMMAND), TYPES, (2, 1)), kept)
    assert raw == trace.pack(batch(4, ENTRIES, (2, 1)))
    assert trace.unpack(raw).entries == ENTRIES
