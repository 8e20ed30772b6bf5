"""CCD line-sensor and coil current-sensor models (model page, Section 2).

Both sample once per control period. A missing sample is NaN with valid = False, which
is what the real CCD interface reports when the shadow edge is lost.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Mapping


class CcdSensor:
    """Noise, quantisation to the pixel step, whole-sample latency and dropouts."""

    def __init__(self, p: Mapping[str, object]) -> None:
        self.noise = float(p["ccd_noise"])  # type: ignore[arg-type]
        self.step = float(p["ccd_resolution"])  # type: ignore[arg-type]
        self.dropout = float(p["ccd_dropout"])  # type: ignore[arg-type]
        self.latency = int(p["ccd_latency"])  # type: ignore[call-overload]
        self.rng = random.Random(int(p["sensor_seed"]))  # type: ignore[call-overload]
        self.pipe: deque[float] = deque()

    def sample(self, x: float) -> tuple[float, bool]:
        """Measure true position `x`; returns (position, valid)."""
        y = x + self.rng.gauss(0.0, self.noise) if self.noise > 0.0 else x
        if self.step > 0.0:
            y = round(y / self.step) * self.step
        if self.latency:
            self.pipe.append(y)
            if len(self.pipe) <= self.latency:
                y = self.pipe[0]
            else:
                y = self.pipe.popleft()
        if self.dropout > 0.0 and self.rng.random() < self.dropout:
            return math.nan, False
        return y, math.isfinite(y)


class CurrentSensor:
    def __init__(self, p: Mapping[str, object]) -> None:
        self.noise = float(p["current_noise"])  # type: ignore[arg-type]
        self.rng = random.Random(int(p["sensor_seed"]) + 1)  # type: ignore[call-overload]

    def sample(self, i: float) -> tuple[float, bool]:
        y = i + self.rng.gauss(0.0, self.noise) if self.noise > 0.0 else i
        return y, math.isfinite(y)
