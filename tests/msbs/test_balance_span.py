"""The balances' shared filter span (msbs.balance.span): repeated and out-of-order
indices dropped, short gaps and held invalid runs bridged by a straight line, a long gap
written bad with its unwritten head's readings counted withheld, marks carried into the
readings, and each layout keeping a span's FIR input contiguous."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pytest

from msbs.balance.span import Span


@dataclass
class Reading:
    sample: int
    rows: list[list[float]]  # the span's columns, oldest sample first
    ok: bool
    marked: bool


class Probe(Span[Reading]):
    """A span of 3 samples of 2 columns and one mark (bit 1), a reading every 2nd sample,
    gaps of up to 2 samples bridged; its reading is the span itself."""

    def __init__(self, order: Literal["C", "F"] = "C", factor: int = 2) -> None:
        super().__init__(3, factor, 2, 2, order=order)

    def _reading(self, k: int, s: slice, ok: bool) -> Reading:
        return Reading(k, self._values[s].tolist(), ok, self._marked(s, 1))

    def push(self, k: int, valid: bool = True, mark: bool = False) -> list[Reading]:
        """Sample k with the columns (k, 10 k), or no measurement when not `valid`."""
        if not self._sequenced(k):
            return []
        if not valid:
            return [] if self._holds(k) else self._mark_bad(k, int(mark))
        return self._measured(k, (float(k), 10.0 * k), marks=int(mark))


def pushed(p: Probe, ks: range | list[int]) -> list[Reading]:
    return [o for k in ks for o in p.push(k)]


def test_repeated_and_out_of_order_indices_are_dropped_and_counted() -> None:
    p = Probe()
    pushed(p, range(6))
    filled, counts = p.filled, (p.outputs, p.withheld)
    assert p.push(5) == [] and p.push(2) == [] and p.push(0, valid=False) == []
    assert p.dropped == 3 and p.received == 6 and p.seen_k == 5 and p.last_k == 5
    assert p.filled == filled and (p.outputs, p.withheld) == counts
    assert p.gap_samples == 0 and p.bad_samples == 0


def test_a_short_gap_is_bridged_by_a_straight_line() -> None:
    p = Probe()
    pushed(p, [0, 1])
    outs = p.push(4)  # 2 and 3 lost: within max_bridge
    assert p.gap_samples == 2 and p.long_gaps == 0
    assert [o.sample for o in outs] == [2, 4] and all(o.ok for o in outs)
    for row in outs[1].rows:  # samples 2, 3, 4: on the line from (1, 10) to (4, 40)
        assert row[1] == pytest.approx(10.0 * row[0])
    assert [row[0] for row in outs[1].rows] == pytest.approx([2.0, 3.0, 4.0])
    assert p.outputs == 2 and p.withheld == 0 and p.filled == 5


def test_a_held_invalid_run_is_bridged_like_lost_samples() -> None:
    p = Probe()
    pushed(p, range(4))
    assert p.push(4, valid=False) == [] and p.push(5, valid=False) == []  # held
    assert p.last_k == 3 and p.seen_k == 5 and p.bad_samples == 2
    outs = p.push(6)
    assert [o.sample for o in outs] == [4, 6] and all(o.ok for o in outs)
    assert [row[0] for row in outs[1].rows] == pytest.approx([4.0, 5.0, 6.0])
    assert p.long_gaps == 0 and p.gap_samples == 0 and p.withheld == 0


def test_an_invalid_run_past_max_bridge_is_bad_and_counted_once() -> None:
    p = Probe()
    pushed(p, range(4))
    p.push(4, valid=False)
    p.push(5, valid=False)
    outs = p.push(6, valid=False)  # 3 past the last written: too long to bridge
    outs += p.push(7, valid=False)  # the same run
    assert p.long_gaps == 1 and p.bad_samples == 4
    assert [o.sample for o in outs] == [4, 6] and not any(o.ok for o in outs)
    assert outs[1].rows == [[3.0, 30.0]] * 3  # the last values, never the invalid ones
    outs = pushed(p, range(8, 11))
    assert [(o.sample, o.ok) for o in outs] == [(8, False), (10, True)]
    assert p.outputs + p.withheld == len(range(2, 11, 2))


def test_a_long_gap_withholds_its_unwritten_heads_readings_without_returning_them() -> None:
    p = Probe()
    pushed(p, range(4))  # the reading at 2
    outs = p.push(20)  # 16 lost: only 17..19 written (bad), 4..16 never
    assert p.long_gaps == 1 and p.gap_samples == 16 and p.filled == 21
    assert [o.sample for o in outs] == [18, 20] and not any(o.ok for o in outs)
    assert p.withheld == len(range(4, 17, 2)) + 2  # the head's 7 instants, then 18, 20
    outs = pushed(p, [21, 22])
    assert [(o.sample, o.ok) for o in outs] == [(22, True)]
    assert p.outputs + p.withheld == len(range(2, 23, 2))  # every instant, once


def test_a_gap_before_the_first_full_span_counts_only_full_span_instants() -> None:
    p = Probe()
    p.push(0)
    outs = p.push(10)  # 9 lost before a span was ever full
    # Written: 7..9 (bad) and 10; the head 1..6 only fills the span: its instants from
    # the first full span (2) on, 2, 4 and 6, are withheld.
    assert p.withheld == 3 + 2 and [o.sample for o in outs] == [8, 10]
    assert p.outputs == 0


def test_nothing_to_bridge_from_writes_the_first_sample_bad_without_a_long_gap() -> None:
    p = Probe()
    assert p.push(0, valid=False) == []
    assert p.long_gaps == 0 and p.bad_samples == 1 and p.last_k == 0
    outs = pushed(p, range(1, 5))
    assert [(o.sample, o.ok) for o in outs] == [(2, False), (4, True)]


def test_a_mark_is_carried_into_every_reading_whose_span_holds_it() -> None:
    p = Probe()
    pushed(p, range(3))
    outs = p.push(3, mark=True) + pushed(p, range(4, 9))
    assert [(o.sample, o.marked) for o in outs] == [(4, True), (6, False), (8, False)]
    assert all(o.ok for o in outs)


@pytest.mark.parametrize("order", ["C", "F"])
def test_each_layout_keeps_a_spans_fir_input_contiguous(order: Literal["C", "F"]) -> None:
    p = Probe(order)
    pushed(p, range(7))
    s = slice(p._i, p._i + p.n)
    if order == "C":
        assert p._values[s].flags.c_contiguous  # one (n, width) block
    else:
        assert p._values[s, 0].flags.c_contiguous and p._values[s, 1].flags.c_contiguous
    assert p._values[s, 0].tolist() == [4.0, 5.0, 6.0]


def test_bad_sizes_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="factor=0"):
        Probe(factor=0)
