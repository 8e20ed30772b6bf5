"""Burst-limited logging of state changes (pure; no rclpy).

A loop node or the rig emulator logs a state once when it changes, never per cycle. A
state that flaps (the watchdog on a loaded machine, a marginal position) would still
flood the log, so each key may log at most `burst` changes per window of `window_ns`:
the first changes of a window are logged as they come; later ones are held back, counted,
and the latest of them is logged with its count once the window is over (at the next
`due` or at the key's next change, whichever comes first). `drain` gives what is held
when the logger stops.

The limiter decides only *what* is logged and when; the caller formats and writes the
lines (LoopNode through rclpy's logger, the emulator on its console), so the same rule
serves both (msbs_graph.notes, msbs_rig.emulator).
"""

from __future__ import annotations

from typing import Generic, NamedTuple, TypeVar

__all__ = ["BURST", "WINDOW_NS", "BurstLimiter", "Line"]

BURST = 4  # changes of one key logged per window
WINDOW_NS = 1_000_000_000  # the window [ns]: 1 s

L = TypeVar("L")


class Line(NamedTuple, Generic[L]):
    """One line to log: the key, its text and level; `left_out` 0 for a change logged as it
    came, n > 0 for the latest of n changes that were held back in the key's window."""

    key: str
    text: str
    level: L
    left_out: int


class BurstLimiter(Generic[L]):
    """At most `burst` logged changes per key per window of `window_ns` (the module
    docstring has the rule); `L` is the caller's level type (a severity, or None)."""

    __slots__ = ("burst", "held", "window_ns", "windows")

    def __init__(self, burst: int = BURST, window_ns: int = WINDOW_NS) -> None:
        if burst < 1 or window_ns <= 0:
            raise ValueError(
                f"BurstLimiter: burst must be >= 1 and window_ns > 0, got {burst}, {window_ns}"
            )
        self.burst = burst
        self.window_ns = window_ns
        self.windows: dict[str, tuple[int, int]] = {}  # key -> (window start, changes in it)
        self.held: dict[str, tuple[int, str, L]] = {}  # key -> (changes held, latest, level)

    def offer(self, key: str, text: str, level: L, now_ns: int) -> list[Line[L]]:
        """A change of `key` at `now_ns` (monotonic): the lines to log now, in order (none
        if it is held back; first what a window that is over still held)."""
        lines: list[Line[L]] = []
        start, count = self.windows.get(key, (now_ns, 0))
        if now_ns - start >= self.window_ns:
            lines = self.due(now_ns)
            start, count = now_ns, 0
        if count < self.burst:
            lines.append(Line(key, text, level, 0))
        else:
            n = self.held[key][0] if key in self.held else 0
            self.held[key] = (n + 1, text, level)
        self.windows[key] = (start, count + 1)
        return lines

    def due(self, now_ns: int) -> list[Line[L]]:
        """The held-back changes of every key whose window is over at `now_ns`: one line
        each (the latest text, and how many were left out); they are no longer held."""
        if not self.held:
            return []
        lines = []
        for key, (n, text, level) in list(self.held.items()):
            if now_ns - self.windows[key][0] >= self.window_ns:
                del self.held[key]
                lines.append(Line(key, text, level, n))
        return lines

    def drain(self) -> list[Line[L]]:
        """Every held-back change, windows over or not (the logger stops)."""
        lines = [Line(key, text, level, n) for key, (n, text, level) in self.held.items()]
        self.held.clear()
        return lines
