"""The filter span both balances share: the samples one FIR reading is made of, how they
arrive, and which readings are withheld (docs/balance.md, "The `balance` node" and "The
6-DOF balance").

The one-axis balance (msbs.balance.model: f_d = F_em - m x'', Eq. 11 of the paper, or the
estimator's own f_d_hat) and the 6-DOF one (msbs.sixdof.balance: Eqs. B1-B2) each put
every term through one linear-phase FIR of n taps and evaluate it only at the output
instants, the absolute sample indices that are multiples of the decimation factor. What
they share is held here once:

- the doubled ring buffer: each sample's columns (and its flags) are written at i and at
  i + n, so the span of the newest n samples is one slice, oldest first, with no copy;
- the sequencing of the sample indices: a repeated index or one that goes back is dropped
  and counted (`dropped`), the indices never received are counted (`gap_samples`);
- the invalid runs: a sample that is no measurement (the estimator held its state, a C1
  axis dropped) is held, then bridged by the next valid sample within `max_bridge`
  samples of the last one written, as a lost sample is; a longer run, or a lost run longer
  than `max_bridge`, is written bad (`long_gaps` counts each once);
- the fill of the samples between the last written one and a new one: a straight line
  when bridged, the last values flagged bad otherwise; of a gap longer than the span only
  its last n samples are written, and the output instants of its unwritten head are
  counted withheld without a reading (their spans hold only the gap);
- the count of every output instant after the first full span: `outputs` (no bad sample
  in the span, published) or `withheld` (counted, never published as a measurement).

A balance subclasses `Span` with its columns and `_reading`, its reading at an output
instant from the span's slice.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Generic, Literal, TypeVar

import numpy as np

__all__ = ["Span"]

R = TypeVar("R")


class Span(ABC, Generic[R]):
    """The newest `n` samples of `width` columns, each flagged `bad` or not and carrying
    the balance's own marks (bits of an int: up to 8, e.g. the coil saturated), their
    sequencing, bridging and reading counts (module docstring). Readings are made by
    `_reading` at the sample indices that are multiples of `factor`; runs of up to
    `max_bridge` lost or invalid samples are bridged.

    `order` lays the columns out as the balance's FIR products read them: "C", a span
    is one C-contiguous (n, width) block (the 6-DOF balance's one (3, n) x (n, 12)
    product); "F", each column of a span is one contiguous vector (the one-axis balance's
    dot products). numpy's dot over a strided column can round differently from one over
    a contiguous vector, so the layout keeps the readings what they were.
    """

    def __init__(
        self,
        n: int,
        factor: int,
        max_bridge: int,
        width: int,
        order: Literal["C", "F"] = "C",
    ) -> None:
        if n < 1 or factor < 1 or max_bridge < 0 or width < 1:
            raise ValueError(
                f"a span needs n >= 1, factor >= 1, max_bridge >= 0 and width >= 1 (got "
                f"n={n}, factor={factor}, max_bridge={max_bridge}, width={width})"
            )
        self.n = n
        self.factor = factor
        self.max_bridge = max_bridge
        self._values = np.zeros((2 * n, width), order=order)
        self._bad = np.zeros(2 * n, dtype=bool)
        self._marks = np.zeros(2 * n, dtype=np.uint8)  # one int of bits: one store a sample
        # "F" is written column by column: a store of a strided row from a tuple took 0.7
        # us, two scalar stores per column 0.25 us (the one-axis balance runs at 2 kHz).
        self._columns = [self._values[:, j] for j in range(width)] if order == "F" else []
        self._i = 0  # where the next sample is written (and at _i + n)
        self.filled = 0  # samples in the buffer since the start
        self.last_k = -1  # the newest sample written to the span
        self.seen_k = -1  # the newest sample received (written, or held invalid)
        self._bad_run = False  # the newest written sample was bad (a run is counted once)
        self.last: Sequence[float] = (0.0,) * width  # the newest written sample's columns
        self.received = 0
        self.dropped = 0  # repeated or out-of-order sample indices
        self.gap_samples = 0  # samples never received (bridged or not)
        self.long_gaps = 0  # gaps or invalid runs too long to bridge
        self.bad_samples = 0  # samples that were no measurement
        self.outputs = 0  # readings published
        self.withheld = 0  # output instants whose span held a bad sample

    @abstractmethod
    def _reading(self, k: int, s: slice, ok: bool) -> R:
        """The reading at output instant k from the span `s` (a slice of the columns,
        flags and marks, oldest sample first); `ok`: no bad sample in it."""

    def _marked(self, s: slice, mark: int) -> bool:
        """Whether the bit `mark` is set on any sample of span `s`."""
        return bool((self._marks[s] & mark).any())

    def _sequenced(self, k: int) -> bool:
        """Count sample index k in: false (dropped, counted) when it repeats or goes back;
        the indices skipped since the newest one received are counted never received."""
        if k <= self.seen_k:
            self.dropped += 1
            return False
        self.received += 1
        if self.seen_k >= 0 and k > self.seen_k + 1:
            self.gap_samples += k - self.seen_k - 1
        self.seen_k = k
        return True

    def _holds(self, k: int) -> bool:
        """Count sample k, which is no measurement, as bad; true when it is held for the
        next valid sample to bridge (within `max_bridge` of the last written sample, no
        bad run before it); false when `_mark_bad` is to write it."""
        self.bad_samples += 1
        return self.last_k >= 0 and not self._bad_run and k - self.last_k <= self.max_bridge

    def _mark_bad(self, k: int, marks: int = 0) -> list[R]:
        """Sample k ends (or extends) a run too long to bridge, or nothing is there to
        bridge from yet: it and the held samples before it are written bad, with the last
        values; the readings they complete."""
        if self.last_k >= 0 and not self._bad_run:
            self.long_gaps += 1
        self._bad_run = True
        outs: list[R] = []
        self._fill(k, self.last, False, outs)
        self._put(k, self.last, True, marks, outs)
        self.last_k = k
        return outs

    def _measured(self, k: int, row: Sequence[float], bad: bool = False, marks: int = 0) -> list[R]:
        """Write sample k's columns `row` (flagged `bad`: a one-axis model out of the gap,
        written with the last values) after the samples missing before it, bridged unless
        they are more than `max_bridge` or k is bad; the readings they complete."""
        long_gap = self.last_k >= 0 and k - self.last_k - 1 > self.max_bridge
        if long_gap and not self._bad_run:
            self.long_gaps += 1
        outs: list[R] = []
        self._fill(k, row, not (long_gap or bad), outs)
        self._put(k, row, bad, marks, outs)
        self._bad_run = bad
        self.last_k = k
        self.last = row
        return outs

    def _put(self, k: int, row: Sequence[float], bad: bool, marks: int, outs: list[R]) -> None:
        """Write sample k to the span; append the reading when k is an output instant."""
        i, n = self._i, self.n
        if self._columns:
            for column, v in zip(self._columns, row, strict=True):
                column[i] = column[i + n] = v
        else:
            self._values[i] = self._values[i + n] = row
        self._bad[i] = self._bad[i + n] = bad
        self._marks[i] = self._marks[i + n] = marks
        self._i = (i + 1) % n
        self.filled += 1
        if k % self.factor == 0 and self.filled >= n:
            s = slice(self._i, self._i + n)
            ok = not self._bad[s].any()
            outs.append(self._reading(k, s, ok))
            if ok:
                self.outputs += 1
            else:
                self.withheld += 1

    def _fill(self, k: int, row: Sequence[float], usable: bool, outs: list[R]) -> None:
        """Samples last_k+1 .. k-1, not received or held invalid: a straight line from the
        last sample to `row` when `usable`, else the last values flagged bad. A gap longer
        than the span writes only its last n samples; the readings before those are
        withheld (counted, not returned: their spans hold only the gap)."""
        missing = k - self.last_k - 1
        if self.last_k < 0 or missing <= 0:  # nothing before the first sample to bridge
            return
        first = max(missing - self.n, 0) + 1  # the first of the gap's samples written
        if first > 1:  # the unwritten head of the gap: only its readings' count
            k0, k1 = self.last_k + 1, self.last_k + first - 1
            lo = max(k0, k0 - 1 + self.n - self.filled)  # instants with a full span
            self.filled += k1 - k0 + 1
            if lo <= k1:
                self.withheld += k1 // self.factor - (lo - 1) // self.factor
        x0 = self.last
        for j in range(first, missing + 1):
            a = j / (missing + 1)
            line = [u + a * (v - u) for u, v in zip(x0, row, strict=True)] if usable else x0
            self._put(self.last_k + j, line, not usable, 0, outs)
