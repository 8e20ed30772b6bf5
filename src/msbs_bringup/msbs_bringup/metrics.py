"""Figures of merit shared by `msbs sim`, `msbs report` and the tests (one definition)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

SETTLE_S = 1.0  # metrics start here: the paper's start-up transient (Fig. 4) is over


def compute(t: Sequence[float], x: Sequence[float], r: Sequence[float] | float,
            f_d: Sequence[float], f_hat: Sequence[float] | None, stable: bool,
            t_from: float = SETTLE_S) -> dict[str, object]:
    t_a = np.asarray(t, dtype=float)
    sel = t_a >= t_from - 1e-12
    x_a = np.asarray(x, dtype=float)[sel]
    r_a = np.broadcast_to(np.asarray(r, dtype=float), t_a.shape)[sel]
    out: dict[str, object] = {"stable": bool(stable)}
    if x_a.size == 0 or not np.all(np.isfinite(x_a)):
        out.update(swing_mm=None, max_dev_mm=None, rms_dev_mm=None, disturbance_est_rms_N=None)
        out["stable"] = False
        return out
    dev = x_a - r_a
    out["swing_mm"] = float((x_a.max() - x_a.min()) * 1e3)
    out["max_dev_mm"] = float(np.abs(dev).max() * 1e3)
    out["rms_dev_mm"] = float(math.sqrt(float(np.mean(dev * dev))) * 1e3)
    if f_hat is None:
        out["disturbance_est_rms_N"] = None
    else:
        err = np.asarray(f_hat, dtype=float)[sel] - np.asarray(f_d, dtype=float)[sel]
        out["disturbance_est_rms_N"] = float(math.sqrt(float(np.mean(err * err))))
    return out


def reduction(baseline_mm: float, value_mm: float) -> float:
    """Fractional swing reduction against a baseline (0.55 = 55 % better)."""
    return 1.0 - value_mm / baseline_mm


def oracle_ratios(m: dict[str, object], oracle: dict[str, object]) -> dict[str, object]:
    """Swing and maximum deviation of a run as multiples of the oracle's for the same
    settings (msbs_controller.oracle): 1.0 is the bound, None where either is missing."""
    out: dict[str, object] = {}
    for key, name in (("swing_mm", "swing"), ("max_dev_mm", "max_dev")):
        o, v = oracle.get(key), m.get(key)
        out[f"oracle_{key}"] = o
        ok = isinstance(o, float) and isinstance(v, float) and o > 0.0
        out[f"{name}_vs_oracle"] = v / o if ok else None  # type: ignore[operator]
    return out
