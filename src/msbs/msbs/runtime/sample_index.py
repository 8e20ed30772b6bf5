"""Which sample indices a real-time consumer acts on (pure; no rclpy).

A real-time node answers the newest sample and drops what it has answered already, so
the index decides what reaches the loop. Indices restart at 0 when the plant or the rig
restarts, and one forged or corrupted index must not mute the node. `IndexGate.offer`
classifies each index against the last accepted one:

- ACCEPT: the next index, or a forward gap of at most `max_jump` (lost samples);
- RESYNC: a backward jump that is not LATE (a restart): accepted; the caller logs it,
  counts it and starts its loop afresh;
- LATE: an index at most `late_window` behind the last accepted one, itself not near a
  fresh start (at least `late_window`): a sample that came after a newer one, which only
  a second writer (a forged or another run's sample) or a reordering makes, since one
  best-effort writer's samples come in order. Not acted on, counted: a late sample is
  worth nothing, and taking it for a restart would start the loop afresh each time (a
  forged k+2 ahead of the CCD's k+1 did so, before LATE). It also forgets a far-future
  index waiting for confirmation (below), as a consecutive pair must be consecutive;
- DUPLICATE: the index just accepted, again: not acted on (no answer, no watchdog);
- REJECT: an index more than `max_jump` ahead, or beyond MAX_INDEX: invalid. It never
  moves the last accepted index, so later samples are not silenced. A genuine forward
  jump is confirmed by the sample after it: two consecutive indices beyond the bound
  make the second a RESYNC.

The nodes use `max_jump` = one second of samples (`jump_bound`): more than the graph
ever loses in a row while it is alive, far less than a restart's distance; and
`late_window` = 10 ms of samples (`late_bound`). So a backward jump is a RESYNC if it
lands below the window (a restart starts again at 0) or goes back more than the window.
A restart is taken for late samples only if its first `late_window` samples never reach
the node and the old run's last index is at most `late_window` beyond the first that
does: up to `late_window` samples are then dropped before the new run is followed as a
forward gap, as a restart whose first seen index is above the old last always was.
"""

from __future__ import annotations

ACCEPT = "accept"
RESYNC = "resync"
LATE = "late"
DUPLICATE = "duplicate"
REJECT = "reject"

# 2^53: every index up to it is exact as a float too; 142,000 years at 2 kHz.
MAX_INDEX = 2**53


def jump_bound(control_period: float) -> int:
    """The largest forward gap accepted without confirmation: one second of samples."""
    return max(1, round(1.0 / control_period))


def late_bound(control_period: float) -> int:
    """The largest backward step taken for a late sample, not a restart: 10 ms of samples."""
    return max(1, round(0.01 / control_period))


class IndexGate:
    """Classifies sample indices (see the module docstring); `last` is the last accepted."""

    __slots__ = ("counts", "last", "late_window", "max_jump", "pending")

    def __init__(self, max_jump: int, late_window: int = 0) -> None:
        self.max_jump = max_jump
        self.late_window = late_window  # 0: every backward jump is a resync
        self.last = -1
        self.pending = -1  # a far-future index waiting for its successor to confirm it
        self.counts = {"resyncs": 0, "rejected": 0, "duplicates": 0, "late": 0, "skipped": 0}

    def offer(self, k: int) -> str:
        """ACCEPT, RESYNC, LATE, DUPLICATE or REJECT for sample index `k`."""
        last = self.last
        if not 0 <= k <= MAX_INDEX:
            return self._reject(-1)  # never confirmable
        if last < 0 or last < k <= last + self.max_jump:
            if last >= 0:
                self.counts["skipped"] += k - last - 1
            return self._accept(k, ACCEPT)
        if k == last:
            self.counts["duplicates"] += 1
            return DUPLICATE
        window = self.late_window
        if window <= k < last <= k + window:
            self.counts["late"] += 1
            self.pending = -1
            return LATE
        if k < last or (self.pending >= 0 and k == self.pending + 1):
            self.counts["resyncs"] += 1
            return self._accept(k, RESYNC)
        return self._reject(k)

    def _accept(self, k: int, verdict: str) -> str:
        self.last = k
        self.pending = -1
        return verdict

    def _reject(self, k: int) -> str:
        self.pending = k
        self.counts["rejected"] += 1
        return REJECT
