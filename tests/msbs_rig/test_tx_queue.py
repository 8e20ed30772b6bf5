"""faults.TxQueue, the rig emulators' transmit queue: what the send-side faults delay or
hold back leaves when due, in due order, ties in the order queued; a reordered datagram
the injector lets go after MAX_HOLD_NS is queued before the due ones are handed back."""

from __future__ import annotations

from msbs_rig.faults import FaultConfig, FaultInjector, TxQueue

FLUSH_NS = 1_000_000


def queue(cfg: FaultConfig | None = None) -> TxQueue:
    return TxQueue(FaultInjector(cfg or FaultConfig(), 0), FLUSH_NS)


def test_due_datagrams_leave_in_due_order_ties_as_queued() -> None:
    q = queue()
    for due, data in ((30, b"c"), (10, b"a1"), (20, b"b"), (10, b"a2")):
        q.push(due, data)
    assert q.release(9) == [] and len(q) == 4
    assert q.release(20) == [b"a1", b"a2", b"b"]
    assert q.wake(20, 1_000) == 30 and q.wake(20, 25) == 25
    assert q.release(10_000) == [b"c"] and len(q) == 0
    assert q.wake(0, 77) == 77  # nothing queued, nothing held: the deadline


def test_a_held_datagram_is_let_go_after_max_hold_and_woken_for() -> None:
    q = queue(FaultConfig(reorder=1.0, delay_ms=2.0, seed=5))
    assert q.faults.process(b"x", 0) == []  # held back for reordering
    assert q.wake(0, 10**9) == FLUSH_NS  # look again soon while one is held
    assert q.release(FaultInjector.MAX_HOLD_NS - 1) == []
    t = FaultInjector.MAX_HOLD_NS
    assert q.release(t) == [] and len(q) == 1  # let go: queued, due after its delay
    assert q.faults.held is None and q.faults.flushed == 1
    assert q.wake(t, 10**12) == t + 2_000_000
    assert q.release(t + 2_000_000) == [b"x"]
