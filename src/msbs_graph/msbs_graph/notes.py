"""Notes: a loop node's state changes, logged once per change and burst-limited.

A node notes a state (`note(key, value, text, level)`) wherever it decides it, as often
as it likes: `text` is logged only when `key` takes a new value, and a key that flaps is
limited by msbs.runtime.burst (at most BURST lines per window; the latest of the rest
with its count once the window is over, at the next `flush`). The levels are those of
diagnostic_msgs/DiagnosticStatus (OK, WARN, ERROR), logged at info, warning and error.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus

from msbs.runtime.burst import BurstLimiter, Line
from msbs_graph.rclpy_typed import Logger

__all__ = ["ERROR", "OK", "WARN", "Notes"]

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR


class Notes:
    """The noted states of one node (`states`: key -> last value) and their log lines,
    written to `logger` (an rclpy logger)."""

    __slots__ = ("limiter", "logger", "states")

    def __init__(self, logger: Logger) -> None:
        self.logger = logger
        self.states: dict[str, object] = {}
        self.limiter: BurstLimiter[bytes] = BurstLimiter()

    def note(self, key: str, value: object, text: str, level: bytes = OK) -> bool:
        """Log `text` at `level` once when the state `key` changes to `value`; True if it
        changed (logged or held back by the burst limit)."""
        if self.states.get(key, None) == value:
            return False
        self.states[key] = value
        self._write(self.limiter.offer(key, text, level, time.monotonic_ns()))
        return True

    def flush(self) -> None:
        """Log what the burst limit held back in windows that are over (the 1 Hz report
        calls it)."""
        if self.limiter.held:
            self._write(self.limiter.due(time.monotonic_ns()))

    def _write(self, lines: list[Line[bytes]]) -> None:
        log = self.logger
        for key, text, level, left_out in lines:
            if left_out:
                text = f"{text} ({left_out} changes of {key} not logged)"
            # rclpy ties a severity to each call site: one call per severity.
            if level == ERROR:
                log.error(text)
            elif level == WARN:
                log.warning(text)
            else:
                log.info(text)
