"""A one-line progress display for long runs, on a terminal only (a pipe or a log file
gets nothing: `--json` output and test logs stay clean)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """`step k/n, t s simulated, r steps/s` on stderr, rewritten at most every `every`
    wall seconds; `done()` ends the line."""

    def __init__(
        self, total_steps: int, dt: float, stream: TextIO | None = None, every: float = 1.0
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty()
        self.total = total_steps
        self.dt = dt
        self.every = every
        self.start = time.monotonic()
        self.shown = self.start
        self.used = False

    def update(self, step: int) -> None:
        """Show that `step` is done, if the last line is older than `every` seconds
        (terminals only)."""
        now = time.monotonic()
        if not self.enabled or step < 0 or now - self.shown < self.every:
            return
        self.shown = now
        self.used = True
        rate = (step + 1) / max(now - self.start, 1e-9)
        self.stream.write(
            f"\r  step {step + 1}/{self.total}, {(step + 1) * self.dt:.2f} s "
            f"simulated, {rate:.0f} steps/s ({rate * self.dt:.2f}x real time)"
        )
        self.stream.flush()

    def done(self) -> None:
        """End the progress line, if one was written."""
        if self.used:
            self.stream.write("\n")
            self.stream.flush()
            self.used = False
