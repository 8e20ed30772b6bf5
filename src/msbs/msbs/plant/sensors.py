"""CCD line-sensor and coil current-sensor models (model page, Section 2).

Both sample once per control period. A missing sample is NaN with valid = False, which
is what the real CCD interface reports when the shadow edge is lost. A sample is
returned as (value, valid): the measurement first, its validity flag last, the order in
which every core's update then takes them (msbs.control.dfcf).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

from msbs.params import SENSOR_PARAMS, ParamTable, Settings

CCD_PARAMS = SENSOR_PARAMS.subset(
    ("ccd_noise", "ccd_resolution", "ccd_latency", "ccd_dropout", "sensor_seed")
)
CURRENT_SENSOR_PARAMS = SENSOR_PARAMS.subset(("current_noise", "sensor_seed"))


@dataclass(frozen=True, slots=True)
class CcdSettings(Settings):
    """The CCD's noise, quantisation step, latency, dropouts and seed (SENSOR_PARAMS)."""

    TABLE: ClassVar[ParamTable] = CCD_PARAMS
    ccd_noise: float
    ccd_resolution: float
    ccd_latency: int
    ccd_dropout: float
    sensor_seed: int


@dataclass(frozen=True, slots=True)
class CurrentSensorSettings(Settings):
    """The current sensor's noise and seed (SENSOR_PARAMS)."""

    TABLE: ClassVar[ParamTable] = CURRENT_SENSOR_PARAMS
    current_noise: float
    sensor_seed: int


class CcdSensor:
    """Noise, quantisation to the pixel step, whole-sample latency and dropouts."""

    def __init__(self, settings: CcdSettings) -> None:
        self.noise = settings.ccd_noise
        self.step = settings.ccd_resolution
        self.dropout = settings.ccd_dropout
        self.latency = settings.ccd_latency
        self.rng = random.Random(settings.sensor_seed)
        self.pipe: deque[float] = deque()

    def sample(self, x: float) -> tuple[float, bool]:
        """Measure true position `x` [m]; returns (position [m], valid)."""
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
    """Gaussian noise on the coil current (its own generator: seed + 1)."""

    def __init__(self, settings: CurrentSensorSettings) -> None:
        self.noise = settings.current_noise
        self.rng = random.Random(settings.sensor_seed + 1)

    def sample(self, i: float) -> tuple[float, bool]:
        """Measure true current `i` [A]; returns (current [A], valid)."""
        y = i + self.rng.gauss(0.0, self.noise) if self.noise > 0.0 else i
        return y, math.isfinite(y)
