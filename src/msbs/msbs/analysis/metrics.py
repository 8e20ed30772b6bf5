"""Figures of merit shared by `msbs sim`, `msbs run`, `msbs report`, `msbs demo` and the
tests (one definition each).

Deviation: swing (max - min of x), maximum and rms deviation from the target, over
t >= SETTLE_S. Effort, over the same window, from the coil voltage the plant applied:
its rms and peak, the fraction of periods at the chopper limit, and the rms of its part
above CHATTER_HZ (the voltage the coil's ~15-100 Hz current loop cannot turn into a
useful current: chatter, which heats the coils and shakes the structure).

Verdicts have one meaning each and their own names (set by the callers):
`small_signal_stable` (the linearised sampled loop's spectral radius < 1),
`held_in_gap` (the rod stayed inside the coil gap and the voltage was not pinned at the
limit) and, for runs of the graph, `complete` (every step from 0 to the last planned
one was seen).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

SETTLE_S = 1.0  # metrics start here: the paper's start-up transient (Fig. 4) is over
CHATTER_HZ = 50.0  # voltage above this counts as chatter
DEVIATION_KEYS = ("swing_mm", "max_dev_mm", "rms_dev_mm", "estimate_error_rms_N")
EFFORT_KEYS = ("voltage_rms_V", "voltage_peak_V", "saturated_fraction", "voltage_rms_above_50Hz_V")
KEYS = DEVIATION_KEYS + EFFORT_KEYS


def compute(
    t: ArrayLike,
    x: ArrayLike,
    r: ArrayLike,
    f_d: ArrayLike,
    f_hat: ArrayLike | None,
    *,
    voltage: ArrayLike | None = None,
    u_max: float | None = None,
    dt: float | None = None,
    t_from: float = SETTLE_S,
) -> dict[str, object]:
    """Deviation and (with `voltage`, `u_max`, `dt`) effort metrics of one run, keyed as
    KEYS; None where a metric has no data.

    `estimate_error_rms_N` is the rms of f_hat - f_d over the samples that have an
    estimate (NaN in `f_hat` = none for that step), with `estimate_samples` saying how
    many that was; None when `f_hat` is None (a run whose controller uses no estimate).
    """
    t_a = np.asarray(t, dtype=float)
    sel = t_a >= t_from - 1e-12
    x_a = np.asarray(x, dtype=float)[sel]
    r_a = np.broadcast_to(np.asarray(r, dtype=float), t_a.shape)[sel]
    out: dict[str, object] = dict.fromkeys(KEYS)
    if f_hat is not None:
        out["estimate_samples"] = 0
    if x_a.size == 0 or not np.all(np.isfinite(x_a)):
        return out
    dev = x_a - r_a
    out["swing_mm"] = float((x_a.max() - x_a.min()) * 1e3)
    out["max_dev_mm"] = float(np.abs(dev).max() * 1e3)
    out["rms_dev_mm"] = float(math.sqrt(float(np.mean(dev * dev))) * 1e3)
    if f_hat is not None:
        err = np.asarray(f_hat, dtype=float)[sel] - np.asarray(f_d, dtype=float)[sel]
        err = err[np.isfinite(err)]
        out["estimate_samples"] = int(err.size)
        if err.size:
            out["estimate_error_rms_N"] = float(math.sqrt(float(np.mean(err * err))))
    if voltage is not None and u_max is not None and dt is not None:
        out.update(effort(np.asarray(voltage, dtype=float)[sel], u_max, dt))
    return out


def effort(u: np.ndarray, u_max: float, dt: float) -> dict[str, float | None]:
    """Effort of a voltage series sampled every `dt` (NaN = no sample: held over)."""
    u = _hold(np.asarray(u, dtype=float))
    if u.size == 0 or not np.all(np.isfinite(u)):
        return dict.fromkeys(EFFORT_KEYS)
    spec = np.fft.rfft(u)
    spec[np.fft.rfftfreq(u.size, dt) <= CHATTER_HZ] = 0.0
    high = np.fft.irfft(spec, u.size)
    return {
        "voltage_rms_V": float(math.sqrt(float(np.mean(u * u)))),
        "voltage_peak_V": float(np.abs(u).max()),
        # The plant clips at u_max: a period at the limit is a saturated one.
        "saturated_fraction": float(np.mean(np.abs(u) >= u_max * (1.0 - 1e-9))),
        "voltage_rms_above_50Hz_V": float(math.sqrt(float(np.mean(high * high)))),
    }


def applied_voltage(
    steps: ArrayLike, state_voltage: ArrayLike, last: float = math.nan
) -> np.ndarray:
    """The voltage applied over each step's period, from the plant's states: state k
    carries the voltage held over period k-1 (PlantState.voltage), so period k's is in
    state k+1; `last` is the final period's (no state follows it: the last command, or
    the plant's final report). NaN where the next state is missing (held by `effort`).
    In lockstep this is exactly `msbs sim`'s voltage; in real time it is what the coil
    got, late commands included."""
    k = np.asarray(steps, dtype=np.int64)
    v = np.asarray(state_voltage, dtype=float)
    out = np.full(k.size, np.nan)
    if k.size:
        nxt = k[1:] == k[:-1] + 1
        out[:-1][nxt] = v[1:][nxt]
        out[-1] = last
    return out


def _hold(a: np.ndarray) -> np.ndarray:
    """NaNs replaced by the last finite value before them (the first ones by the first)."""
    good = np.isfinite(a)
    if good.all() or not good.any():
        return a
    idx = np.where(good, np.arange(a.size), 0)
    np.maximum.accumulate(idx, out=idx)
    idx[: np.flatnonzero(good)[0]] = np.flatnonzero(good)[0]
    return a[idx]


def not_known(key: str, m: Mapping[str, object]) -> str:
    """How a summary prints figure `key` of run `m` that has no value (None; null in
    JSON): "n/a" and why, never Python's None."""
    if key == "estimate_error_rms_N":
        if "estimate_samples" not in m:
            return "n/a (this controller uses no estimate)"
        if m.get("swing_mm") is not None:
            return "n/a (no valid estimate against a known load: a rig's load is not known)"
    if key in KEYS or key.endswith("_vs_oracle"):
        length = m.get("sim_s")
        if isinstance(length, (int, float)) and length <= SETTLE_S:
            return f"n/a (the metrics start at {SETTLE_S:g} s; the run is {length:g} s)"
        if key.endswith("_vs_oracle"):
            return "n/a (this run's figure or the oracle's is not known)"
        return f"n/a (no finite samples from {SETTLE_S:g} s on)"
    return "n/a (not known)"


def reduction(baseline_mm: float, value_mm: float) -> float:
    """Fractional swing reduction against a baseline (0.55 = 55 % better)."""
    return 1.0 - value_mm / baseline_mm


def oracle_ratios(m: dict[str, object], oracle: dict[str, object]) -> dict[str, object]:
    """Swing, maximum deviation and voltage rms of a run as multiples of the oracle's for the same
    settings (msbs.control.oracle): 1.0 is the bound, None where either is missing."""
    out: dict[str, object] = {}
    for key, name in (
        ("swing_mm", "swing"),
        ("max_dev_mm", "max_dev"),
        ("voltage_rms_V", "voltage_rms"),
    ):
        o, v = oracle.get(key), m.get(key)
        out[f"oracle_{key}"] = o
        # The test inline, so that mypy narrows o and v to float for the division.
        ratio = v / o if isinstance(o, float) and isinstance(v, float) and o > 0.0 else None
        out[f"{name}_vs_oracle"] = ratio
    return out
