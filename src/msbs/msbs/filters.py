"""Small discrete filters shared by the estimator and the controller."""

from __future__ import annotations

import math


class LowPass:
    """First-order low-pass, exact for a step input held over each sample (ZOH)."""

    __slots__ = ("a", "primed", "y")

    def __init__(self, cutoff_hz: float, dt: float) -> None:
        if cutoff_hz <= 0.0 or dt <= 0.0:
            raise ValueError(f"low-pass needs cutoff > 0 and dt > 0, got {cutoff_hz}, {dt}")
        self.a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
        self.y = 0.0
        self.primed = False

    def reset(self, y: float = 0.0) -> None:
        """Start from output `y` (primed: the next update filters from it)."""
        self.y = y
        self.primed = True

    def update(self, u: float) -> float:
        """Take input sample `u`; returns the output (the first sample passes through)."""
        if not self.primed:
            self.reset(u)
            return u
        self.y = self.a * self.y + (1.0 - self.a) * u
        return self.y
