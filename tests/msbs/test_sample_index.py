"""IndexGate: restarts resync, far-future indices are rejected and never mute the stream."""

from __future__ import annotations

from msbs.runtime.sample_index import (
    ACCEPT,
    DUPLICATE,
    LATE,
    MAX_INDEX,
    REJECT,
    RESYNC,
    IndexGate,
    jump_bound,
    late_bound,
)


def offer_all(gate: IndexGate, ks: list[int]) -> list[str]:
    return [gate.offer(k) for k in ks]


def test_in_order_gaps_and_duplicates() -> None:
    g = IndexGate(10)
    assert offer_all(g, [5, 6, 7, 7, 10]) == [ACCEPT, ACCEPT, ACCEPT, DUPLICATE, ACCEPT]
    assert g.last == 10 and g.counts["skipped"] == 2 and g.counts["duplicates"] == 1


def test_a_backward_jump_is_a_resync_and_the_new_run_is_followed() -> None:
    g = IndexGate(2000)
    offer_all(g, list(range(100)))
    assert offer_all(g, [0, 1, 2]) == [RESYNC, ACCEPT, ACCEPT]
    assert g.last == 2 and g.counts["resyncs"] == 1


def test_a_sample_just_behind_the_last_is_late_and_a_restart_is_still_a_resync() -> None:
    g = IndexGate(2000, late_window=20)
    offer_all(g, list(range(100)))
    # A second writer's 101 came first: the CCD's 100 is late, dropped; the stream goes on.
    assert offer_all(g, [101, 100, 101, 102]) == [ACCEPT, LATE, DUPLICATE, ACCEPT]
    assert g.last == 102 and g.counts["late"] == 1 and g.counts["resyncs"] == 0
    # Up to the window behind is late; one more is a backward jump: a resync.
    assert offer_all(g, [82, 81]) == [LATE, RESYNC]
    # A restart starts again at 0, below the window: a resync however close it is.
    g2 = IndexGate(2000, late_window=20)
    offer_all(g2, list(range(15)))
    assert offer_all(g2, [0, 1]) == [RESYNC, ACCEPT]
    # The window's low edge: an index equal to the window can be late, one below cannot.
    g4 = IndexGate(2000, late_window=20)
    offer_all(g4, list(range(41)))
    assert offer_all(g4, [20, 19]) == [LATE, RESYNC]
    # Without a window (the default), every backward jump is a resync.
    g3 = IndexGate(2000)
    offer_all(g3, [10, 11, 12])
    assert g3.offer(11) == RESYNC


def test_a_late_sample_between_two_far_indices_confirms_nothing() -> None:
    # A far-future index then a late one: the pair F, F+1 is no longer consecutive.
    g = IndexGate(2000, late_window=20)
    offer_all(g, list(range(100)))
    assert offer_all(g, [10**6, 98, 10**6 + 1]) == [REJECT, LATE, REJECT]
    assert g.last == 99 and g.counts["resyncs"] == 0


def test_late_bound_is_10_ms_of_samples() -> None:
    assert late_bound(0.0005) == 20 and late_bound(0.01) == 1 and late_bound(0.1) == 1


def test_a_far_future_index_is_rejected_and_does_not_silence_later_samples() -> None:
    g = IndexGate(2000)
    offer_all(g, [0, 1, 2])
    for bad in (2**64 - 1, MAX_INDEX + 1, -5, 2 + 2001):
        assert g.offer(bad) == REJECT, bad
        assert g.last == 2
    assert offer_all(g, [3, 4]) == [ACCEPT, ACCEPT]
    assert g.counts["rejected"] == 4 and g.counts["resyncs"] == 0


def test_a_genuine_jump_is_accepted_once_the_next_sample_confirms_it() -> None:
    g = IndexGate(2000)
    offer_all(g, [0, 1])
    assert offer_all(g, [10**6, 10**6 + 1, 10**6 + 2]) == [REJECT, RESYNC, ACCEPT]
    # Two far indices that are not consecutive confirm nothing.
    assert offer_all(g, [5 * 10**6, 7 * 10**6]) == [REJECT, REJECT]
    assert g.last == 10**6 + 2
    # 2^64-1 twice in a row is not a confirmation either (beyond MAX_INDEX).
    assert offer_all(g, [2**64 - 1, 2**64 - 1, 2**64]) == [REJECT] * 3


def test_jump_bound_is_one_second_of_samples() -> None:
    assert jump_bound(0.0005) == 2000 and jump_bound(0.01) == 100
