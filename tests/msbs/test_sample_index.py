"""IndexGate: restarts resync, far-future indices are rejected and never mute the stream."""

from __future__ import annotations

from msbs.runtime.sample_index import (
    ACCEPT,
    DUPLICATE,
    MAX_INDEX,
    REJECT,
    RESYNC,
    IndexGate,
    jump_bound,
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
