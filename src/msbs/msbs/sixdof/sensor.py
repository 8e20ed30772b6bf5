"""The visual sensor C1 as a pose measurement, and the ten coils' current sensors
(docs/model-6dof.md, Section 10; the seed's Section 2: "a visual sensor (C1) measures the
model's position").

C1 measures x, y, z, pitch and yaw once per control period (2 kHz). Roll is not measured:
an axisymmetric rod does not show it (docs Section 4). Each axis is one channel with its own
Gaussian noise, quantisation step, whole-sample latency and dropout probability, in the
x-axis CCD's order (msbs.plant.sensors.CcdSensor: noise, then quantisation, then the
latency line, then the dropout). The x channel *is* a CcdSensor with the CCD's values
(SENSOR_PARAMS: ccd_noise, ccd_resolution, ccd_latency, ccd_dropout, its generator seeded
with sensor_seed), so it samples exactly as the x-axis loop's CCD does. The other four draw
their noise and dropouts from one numpy generator (seeded with sensor_seed + 100), a block
of samples at a time: random.gauss per sample costs more than the rest of the channel.

**Assumption** (the seed gives C1's x-axis numbers only, as the CCD's): y and z are seen
by the same kind of camera across the rod, 5 um rms noise (the rod's edge is seen against
its 10 mm diameter rather than along the CCD's line) on the CCD's 2.5 um step; pitch and
yaw come from two such edges about 100 mm apart: 50 urad rms noise on a 25 urad step
(2.5 um over 100 mm). No latency and no dropouts by default, as the CCD.

A dropped sample is NaN with its flag False, per axis; the loop decides what an invalid
axis means (msbs.sixdof.controller: the safe output, as the x-axis loop).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from operator import add
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from msbs.params import SENSOR_PARAMS, ParamSpec, ParamTable, Settings, spec
from msbs.plant.sensors import CcdSensor, CcdSettings

__all__ = [
    "POSE_AXES",
    "POSE_SENSOR_PARAMS",
    "CoilCurrentSensor",
    "CoilCurrentSettings",
    "PoseSensor",
    "PoseSensorSettings",
]

FloatArray = NDArray[np.float64]

POSE_AXES: tuple[str, ...] = ("x", "y", "z", "pitch", "yaw")
# The channels besides x: axis, unit, noise rms, quantisation step (module docstring).
_OTHER_AXES: tuple[tuple[str, str, float, float], ...] = (
    ("y", "m", 5e-6, 2.5e-6),
    ("z", "m", 5e-6, 2.5e-6),
    ("pitch", "rad", 5e-5, 2.5e-5),
    ("yaw", "rad", 5e-5, 2.5e-5),
)
SEED_STRIDE = 100


def _axis_specs() -> tuple[ParamSpec, ...]:
    out: list[ParamSpec] = []
    for axis, unit, noise, step in _OTHER_AXES:
        hi = 1e-3 if unit == "m" else 1e-2
        out += [
            spec(f"pose_{axis}_noise", unit, noise, 0.0, hi, f"C1 {axis} noise, rms"),
            spec(
                f"pose_{axis}_resolution",
                unit,
                step,
                0.0,
                hi,
                f"C1 {axis} quantisation step (0 = off)",
            ),
            spec(f"pose_{axis}_latency", "samples", 0, 0, 100, f"C1 {axis} latency, whole samples"),
            spec(
                f"pose_{axis}_dropout",
                "",
                0.0,
                0.0,
                1.0,
                f"probability a C1 {axis} sample is missed",
            ),
        ]
    return tuple(out)


# The x channel is the CCD's (its specs, one definition); the others are C1's own.
POSE_SENSOR_PARAMS = SENSOR_PARAMS.subset(
    ("ccd_noise", "ccd_resolution", "ccd_latency", "ccd_dropout", "sensor_seed")
) + ParamTable(_axis_specs())

COIL_CURRENT_PARAMS = SENSOR_PARAMS.subset(("current_noise", "sensor_seed"))


@dataclass(frozen=True, slots=True)
class PoseSensorSettings(Settings):
    """C1's channels (POSE_SENSOR_PARAMS): x the CCD's values, y, z, pitch and yaw their own
    noise, quantisation step, latency and dropout probability; one seed."""

    TABLE: ClassVar[ParamTable] = POSE_SENSOR_PARAMS
    ccd_noise: float
    ccd_resolution: float
    ccd_latency: int
    ccd_dropout: float
    sensor_seed: int
    pose_y_noise: float
    pose_y_resolution: float
    pose_y_latency: int
    pose_y_dropout: float
    pose_z_noise: float
    pose_z_resolution: float
    pose_z_latency: int
    pose_z_dropout: float
    pose_pitch_noise: float
    pose_pitch_resolution: float
    pose_pitch_latency: int
    pose_pitch_dropout: float
    pose_yaw_noise: float
    pose_yaw_resolution: float
    pose_yaw_latency: int
    pose_yaw_dropout: float

    def channel(self, axis: str) -> CcdSettings:
        """The CcdSettings of one channel (x, y, z, pitch or yaw), with its own seed."""
        j = POSE_AXES.index(axis)
        seed = self.sensor_seed + SEED_STRIDE * j
        if axis == "x":
            return CcdSettings(
                self.ccd_noise, self.ccd_resolution, self.ccd_latency, self.ccd_dropout, seed
            )
        return CcdSettings(
            getattr(self, f"pose_{axis}_noise"),
            getattr(self, f"pose_{axis}_resolution"),
            getattr(self, f"pose_{axis}_latency"),
            getattr(self, f"pose_{axis}_dropout"),
            seed,
        )


class PoseSensor:
    """C1: x, y, z, pitch, yaw (module docstring).

    ``PoseSensor(PoseSensorSettings.from_table("paper-sim"))``; ``sample(pose)`` measures the
    true pose (x, y, z [m], pitch, yaw [rad]) and returns (values, valid): five floats
    (NaN where dropped) and five flags. ``x`` is the x channel's CcdSensor."""

    __slots__ = (
        "block",
        "drop",
        "dropped",
        "k",
        "latency",
        "lines",
        "plain",
        "rng",
        "sigma",
        "steps",
        "x",
    )

    # With a dropout set the noise and the dropout uniforms come BLOCK samples at a time,
    # so the block's size fixes how the two interleave in the generator's stream: it stays.
    # Noise alone is one stream in any block size, so it comes NOISE_BLOCK at a time: a
    # 4096-sample draw took 0.5 ms inside one real-time period every 2 s (a rig
    # emulator's sample came late and the host's link went stale for a period).
    BLOCK = 4096
    NOISE_BLOCK = 512

    def __init__(self, settings: PoseSensorSettings) -> None:
        self.x = CcdSensor(settings.channel("x"))
        chans = [settings.channel(a) for a in POSE_AXES[1:]]
        self.sigma = np.array([c.ccd_noise for c in chans])
        self.steps = [c.ccd_resolution for c in chans]
        self.drop = np.array([c.ccd_dropout for c in chans])
        self.plain = all(
            c.ccd_resolution > 0.0 and not c.ccd_latency and c.ccd_dropout <= 0.0 for c in chans
        )
        self.latency = [c.ccd_latency for c in chans]
        self.lines: list[deque[float]] = [deque() for _ in chans]
        # One generator for the four (seeded as channel 1): their draws come BLOCK
        # samples at a time, noise first, then the dropout uniforms when any is set. Both
        # are kept flat (4 per sample): a list per sample made the cyclic GC run ~100
        # times in a 10 s loop, and once over every object of the process (16-27 ms).
        self.rng = np.random.default_rng(chans[0].sensor_seed)
        self.block: list[float] = []
        self.dropped: list[bool] = []
        self.k = 0

    def _refill(self) -> None:
        dropouts = bool(np.any(self.drop > 0.0))
        n = self.BLOCK if dropouts else self.NOISE_BLOCK
        self.block = (self.rng.standard_normal((n, 4)) * self.sigma).ravel().tolist()
        if dropouts:
            self.dropped = (self.rng.random((n, 4)) < self.drop).ravel().tolist()
        else:
            self.dropped = [False] * (4 * n)
        self.k = 0

    def sample(self, pose: Sequence[float]) -> tuple[list[float], list[bool]]:
        """Measure the true `pose` (5 values); returns (measured pose, per-axis validity)."""
        if len(pose) != len(POSE_AXES):
            raise ValueError(
                f"a pose is {len(POSE_AXES)} values (x, y, z, pitch, yaw), got {pose!r}"
            )
        y, ok = self.x.sample(pose[0])
        b = 4 * self.k  # this sample's four draws in the flat block
        if b == len(self.block):
            self._refill()
            b = 0
        self.k += 1
        if self.plain:  # steps, no latency, no dropouts (the defaults): written out
            n1, n2, n3, n4 = self.block[b : b + 4]
            s1, s2, s3, s4 = self.steps
            values = [
                y,
                round((pose[1] + n1) / s1) * s1,
                round((pose[2] + n2) / s2) * s2,
                round((pose[3] + n3) / s3) * s3,
                round((pose[4] + n4) / s4) * s4,
            ]
            if math.isfinite(values[1] + values[2] + values[3] + values[4]):
                return values, [ok, True, True, True, True]
            return values, [ok] + [math.isfinite(v) for v in values[1:]]
        noise, dropped = self.block[b : b + 4], self.dropped[b : b + 4]
        values = [y]
        valid = [ok]
        for j in range(4):
            v = pose[j + 1] + noise[j]
            step = self.steps[j]
            if step > 0.0:
                v = round(v / step) * step
            lag = self.latency[j]
            if lag:  # CcdSensor's line: the first sample held until `lag` have come
                line = self.lines[j]
                line.append(v)
                v = line[0] if len(line) <= lag else line.popleft()
            if dropped[j]:
                values.append(math.nan)
                valid.append(False)
            else:
                values.append(v)
                valid.append(math.isfinite(v))
        return values, valid


@dataclass(frozen=True, slots=True)
class CoilCurrentSettings(Settings):
    """The coil current sensors' noise and seed (SENSOR_PARAMS: current_noise, sensor_seed),
    one sensor per coil."""

    TABLE: ClassVar[ParamTable] = COIL_CURRENT_PARAMS
    current_noise: float
    sensor_seed: int


class CoilCurrentSensor:
    """Gaussian noise of `current_noise` rms on each coil's current, independent per coil
    (one numpy generator seeded with sensor_seed + 1, as the x-axis current sensor's; drawn
    BLOCK samples at a time, the same numbers as one draw per sample). `block` holds them
    flat (`count` per sample; no list per sample for the cyclic GC to count), `k` is the
    next sample's index in it."""

    __slots__ = ("block", "count", "k", "noise", "rng")

    # 512 samples (a quarter second at 2 kHz): a draw of 4096 x 10 and its list took 1.2 ms
    # (3 ms at worst), inside one real-time period of the plant, every 2 s; 512 x 10 takes
    # 0.15 ms. The numbers are the same: the draws are one stream of the generator.
    BLOCK = 512

    def __init__(self, settings: CoilCurrentSettings, coils: int = 10) -> None:
        self.noise = settings.current_noise
        self.count = coils
        self.rng = np.random.default_rng(settings.sensor_seed + 1)
        self.block: list[float] = []
        self.k = 0

    def sample(self, currents: Sequence[float]) -> tuple[list[float], bool]:
        """Measure the true coil `currents` [A] (10); returns (currents [A] as floats,
        valid: all finite)."""
        if len(currents) != self.count:
            raise ValueError(f"{self.count} coil currents expected, got {len(currents)}")
        if self.noise > 0.0:
            n = self.count
            b = n * self.k
            if b == len(self.block):
                draw = self.noise * self.rng.standard_normal((self.BLOCK, n))
                self.block = draw.ravel().tolist()
                self.k = b = 0
            out = list(map(add, currents, self.block[b : b + n]))
            self.k += 1
        else:
            out = [float(c) for c in currents]
        return out, math.isfinite(sum(out))
