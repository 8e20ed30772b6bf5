"""External disturbance profiles f_d(t) [N] (positive pushes the rod towards coil 0).

Every profile is a deterministic function of time (the random ones of their seed too),
so the offline simulator, the ROS plant node and a replay agree sample for sample.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from msbs.params import DISTURBANCE_PARAMS, ParamTable, Settings

Profile = Callable[[float], float]

# What `--scenario NAME` means: the profile plus the paper's amplitude for it.
SCENARIOS: dict[str, dict[str, object]] = {
    "none": {"disturbance": "none"},
    "step": {"disturbance": "step", "disturbance_amplitude": 0.098},
    "square": {"disturbance": "square", "disturbance_amplitude": 0.3},
    "random": {"disturbance": "random", "disturbance_amplitude": 0.4},
    "aero": {"disturbance": "aero", "disturbance_amplitude": 0.3},
}


@dataclass(frozen=True, slots=True)
class DisturbanceSettings(Settings):
    """A disturbance profile and its shape (DISTURBANCE_PARAMS: units and ranges there)."""

    TABLE: ClassVar[ParamTable] = DISTURBANCE_PARAMS
    disturbance: str
    disturbance_amplitude: float
    disturbance_start: float
    disturbance_period: float
    disturbance_duty: float
    disturbance_hold: float
    disturbance_seed: int
    aero_ramp: float
    aero_buffet: float
    aero_buffet_hz: float


class _Sequence:
    """Piecewise-constant values on a grid of `hold` seconds, drawn lazily from a seed."""

    def __init__(self, hold: float, seed: int, draw: Callable[[random.Random, float], float]):
        self.hold = hold
        self.rng = random.Random(seed)
        self.draw = draw
        self.values: list[float] = []
        self.last = 0.0

    def at(self, n: int) -> float:
        """The value of grid cell `n` (drawn, with every cell before it, on first use)."""
        while len(self.values) <= n:
            self.last = self.draw(self.rng, self.last)
            self.values.append(self.last)
        return self.values[n]


def make_profile(settings: DisturbanceSettings) -> Profile:
    """The profile f_d(t) [N] named by `settings.disturbance`, shaped by the others."""
    p = settings
    kind = p.disturbance
    amp = p.disturbance_amplitude
    t0 = p.disturbance_start
    if kind == "none":
        return lambda t: 0.0
    if kind == "step":
        return lambda t: amp if t >= t0 else 0.0
    if kind == "square":
        period = p.disturbance_period
        duty = p.disturbance_duty

        def square(t: float) -> float:
            if t < t0:
                return 0.0
            phase = ((t - t0) / period) % 1.0
            return amp if phase < duty - 1e-12 else 0.0

        return square
    if kind == "sine":  # the frequency sweeps of `msbs analyze`
        w = 2.0 * math.pi / p.disturbance_period
        return lambda t: amp * math.sin(w * (t - t0)) if t >= t0 else 0.0
    seed = p.disturbance_seed
    if kind == "random":
        hold = p.disturbance_hold
        seq = _Sequence(hold, seed, lambda rng, _last: rng.uniform(-amp, amp))

        def rand(t: float) -> float:
            return seq.at(int((t - t0) / hold + 1e-9)) if t >= t0 else 0.0

        return rand
    if kind == "aero":
        return _aero(amp, t0, p.aero_ramp, p.aero_buffet, p.aero_buffet_hz, seed)
    raise ValueError(f"disturbance={kind!r} is unknown")


def _aero(mean: float, t0: float, ramp: float, rms: float, corner_hz: float, seed: int) -> Profile:
    """Wind-on: a smooth ramp to the mean drag, plus buffeting.

    Buffeting is white noise through a first-order filter at `corner_hz` (a Dryden-like
    broadband spectrum), scaled to `rms`, on a 0.25 ms grid so it is resolved at 2 kHz.
    """
    grid = 2.5e-4
    a = math.exp(-2.0 * math.pi * corner_hz * grid)
    scale = rms * math.sqrt(1.0 - a * a)  # stationary rms of the AR(1) process is `rms`
    seq = _Sequence(grid, seed, lambda rng, last: a * last + scale * rng.gauss(0.0, 1.0))

    def aero(t: float) -> float:
        if t < t0:
            return 0.0
        s = t - t0
        envelope = 1.0 if ramp <= 0.0 or s >= ramp else 0.5 - 0.5 * math.cos(math.pi * s / ramp)
        return envelope * (mean + seq.at(int(s / grid + 1e-9)))

    return aero
