"""Disturbance rejection across frequency: sine sweeps of the offline loop against the
linearised loop's prediction (msbs.loop.stability.frequency_response).

One simulator run per frequency: a sine load f_d = A sin(2 pi f t) from t = 0, the rod
starting at the target, sensor noise and CCD quantisation off (a 2.5 um pixel step is a
nonlinearity larger than the high-frequency response). After the loop's transients have
decayed (their time constant is read off the linearised loop's slowest eigenvalue) the
position over whole periods is fitted by least squares with a sine, a cosine, an offset
and a slope (what is left of the slowest mode), which gives |x/f_d| and its phase.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from msbs.loop.simulator import settings, simulate
from msbs.loop.stability import frequency_response, linearise
from msbs.settings import LoopSettings

SETTLE_TAUS = 5.0  # transients left: exp(-5) = 0.7 %, then the slope term takes the rest
MIN_SETTLE_S = 0.2
MIN_MEASURE_S = 0.5  # at least this long, and whole periods
MIN_PERIODS = 2


@dataclass
class Point:
    """One frequency: measured and predicted |x/f_d| [m/N] and phase [deg], and what
    says whether the run stayed linear: its peak deviation from the target, its peak
    coil voltage and the fraction of samples on the chopper limit."""

    freq_hz: float
    measured: float
    predicted: float
    measured_phase_deg: float
    predicted_phase_deg: float
    sim_s: float
    peak_dev_mm: float
    peak_voltage_V: float
    saturated_fraction: float

    @property
    def diff_db(self) -> float:
        """The measured magnitude against the predicted one, in dB (positive: the run
        responds more than the linear model says)."""
        return 20.0 * math.log10(self.measured / self.predicted)

    def as_dict(self) -> dict[str, float]:
        """The point's fields and diff_db, for JSON."""
        return {**asdict(self), "diff_db": self.diff_db}


def sweep_settings(
    preset: str,
    controller: str,
    freq_hz: float,
    amplitude: float,
    overrides: Mapping[str, object] | None = None,
) -> dict[str, object]:
    """The run's settings: the controller's, a sine load at `freq_hz`, noise off, the rod
    starting at rest on the target (the equilibrium the loop is linearised at)."""
    base = settings(preset, "none", controller, overrides)
    quiet = {
        "disturbance": "sine",
        "disturbance_amplitude": amplitude,
        "disturbance_period": 1.0 / freq_hz,
        "disturbance_start": 0.0,
        "x0": base["target"],
        "ccd_noise": 0.0,
        "ccd_resolution": 0.0,
        "current_noise": 0.0,
        "ccd_dropout": 0.0,
    }
    return settings(preset, "none", controller, {**quiet, **(overrides or {})})


def settle_time(values: Mapping[str, object]) -> float:
    """SETTLE_TAUS time constants of the linearised loop's slowest mode [s]."""
    a, _, _ = linearise(values)
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    dt = LoopSettings.from_values(values).control_period
    if not rho < 1.0:
        raise ValueError(
            f"the loop is unstable (spectral radius {rho:.4f}): no steady sine response to measure"
        )
    return max(MIN_SETTLE_S, SETTLE_TAUS * dt / -math.log(rho))


def fit_sine(t: np.ndarray, x: np.ndarray, freq_hz: float) -> complex:
    """Complex amplitude c of x ~ Im(c exp(j w t)) + offset + slope t (least squares)."""
    w = 2.0 * math.pi * freq_hz
    s = t - t[0]
    basis = np.column_stack((np.sin(w * t), np.cos(w * t), np.ones_like(t), s))
    (a, b, _, _), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return complex(a, b)  # a sin + b cos = Im((a + j b) exp(j w t))


def measure(
    preset: str,
    controller: str,
    freqs_hz: Sequence[float],
    amplitude: float,
    overrides: Mapping[str, object] | None = None,
) -> list[Point]:
    """Measured (simulator) and predicted (linearised loop) |x/f_d| at each frequency."""
    points = []
    dt = LoopSettings.from_values(settings(preset, "none", controller, overrides)).control_period
    for f in freqs_hz:
        if not (f > 0.0 and math.isfinite(f)):
            raise ValueError(f"frequency {f!r} Hz must be a positive number")
        if f >= 0.5 / dt:
            raise ValueError(
                f"frequency {f:g} Hz is at or above the Nyquist frequency "
                f"{0.5 / dt:g} Hz of the {dt * 1e3:g} ms loop"
            )
        values = sweep_settings(preset, controller, f, amplitude, overrides)
        loop = LoopSettings.from_values(values)
        settle = settle_time(values)
        periods = max(MIN_PERIODS, math.ceil(MIN_MEASURE_S * f))
        n_meas = round(periods / f / dt)
        n_settle = math.ceil(settle / dt)
        res = simulate(values, (n_settle + n_meas) * dt)
        if not res.held_in_gap or len(res.x) < n_settle + n_meas:
            raise ValueError(
                f"{controller} at {f:g} Hz, {amplitude:g} N: the run did not stay in the gap"
            )
        t = np.asarray(res.t[n_settle:])
        x = np.asarray(res.x[n_settle:]) - loop.controller.gains.target
        c = fit_sine(t, x, f) / amplitude
        h = complex(frequency_response(values, [f])[0])
        u = np.abs(np.asarray(res.voltage[n_settle:]))
        u_max = loop.plant.u_max
        points.append(
            Point(
                f,
                abs(c),
                abs(h),
                math.degrees(math.atan2(c.imag, c.real)),
                math.degrees(math.atan2(h.imag, h.real)),
                len(res.t) * dt,
                float(np.max(np.abs(x))) * 1e3,
                float(np.max(u)),
                float(np.mean(u >= u_max)),
            )
        )
    return points


def log_frequencies(lo_hz: float, hi_hz: float, per_decade: int) -> list[float]:
    """Log-spaced frequencies from lo to hi inclusive, `per_decade` per decade."""
    if not (0.0 < lo_hz < hi_hz and per_decade >= 1):
        raise ValueError(
            f"need 0 < lo < hi and per_decade >= 1, got {lo_hz}, {hi_hz}, {per_decade}"
        )
    n = max(2, round(math.log10(hi_hz / lo_hz) * per_decade) + 1)
    return [float(v) for v in np.geomspace(lo_hz, hi_hz, n)]
