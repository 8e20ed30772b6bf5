"""Stated accuracy of the balance, measured in the offline loop against the true f_d.

For each estimator (TD in the paper's DFCF loop, LESO in the `leso` loop) and each load,
the closed loop runs with sensor noise on; the estimator's stream (replayed from the
loop's own samples: the estimator is deterministic, so this is the stream it published)
goes through the balance core, and every reading is compared, at the instant it is
stamped with, with

- the true f_d ("raw"): what a user reads off against the load itself;
- the true f_d through the same anti-alias FIR ("in band"): the reading of a perfect
  balance of that bandwidth, so the error is the estimator's and the noise's alone.

Figures are % of the balance full scale. Static error: |mean error| where the load has
been constant for 0.5 s (step, square), or |mean in-band error| over the record after
the wind-on (aero, random, whose fluctuations have zero mean). Noise: the std of the
in-band residual (the reading minus the true load through the FIR) over those same
readings, so the load itself, its steps included, is no noise (on random and aero,
whose load never holds still, it holds the estimator's dynamic error too); beside it,
the figure the balance reports without the truth (`Balance.noise_std`, the node's
`noise_pct_fs`), taken at 1 Hz as the node does, its median over the record.
Bandwidth: a stepped-sine load, the frequency where the reading's gain falls 3 dB below
the load's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from msbs.balance import model as balance
from msbs.balance.params import BALANCE_PARAMS
from msbs.control.params import CONTROLLERS
from msbs.estimation.estimators import EstimatorSettings, make_estimator
from msbs.estimation.params import ESTIMATORS
from msbs.loop.simulator import SimResult, settings, simulate
from msbs.params import Value
from msbs.settings import LoopSettings


def _loops() -> dict[str, str]:
    """Estimator name (each of the one list ESTIMATORS) -> the loop it runs in: the first
    graph controller of the one list CONTROLLERS that uses its estimate, else the first
    that uses any estimate (the paper's DFCF), run with this estimator (`table`)."""
    using = [m for m in CONTROLLERS if not m.offline and m.values.get("compensation") != "none"]
    out: dict[str, str] = {}
    for kind in ESTIMATORS:
        own = [m.name for m in using if m.values.get("estimator") == kind.name]
        out[kind.name] = (own or [using[0].name])[0]
    return out


# The loop each estimator runs in: the paper's DFCF (TD) and the beyond-the-paper LESO.
LOOPS = _loops()
LOADS = ("step", "square", "random", "aero")
SINE_HZ = (1.0, 2.0, 5.0, 10.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0, 150.0, 200.0, 300.0, 400.0)


def balance_values(
    values: Mapping[str, object], overrides: Mapping[str, object] | None = None
) -> dict[str, Value]:
    """The balance's parameters for a loop's `values` (its model, period, calibration)."""
    shared = {n: values[n] for n in BALANCE_PARAMS.names() if n in values}
    return BALANCE_PARAMS.resolve(str(values["preset"]), {**shared, **(overrides or {})})


def estimate_stream(
    values: Mapping[str, object], res: SimResult
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(f_d_hat, F_em_hat, position, valid) per step, as the loop's estimator published."""
    est = make_estimator(EstimatorSettings.from_values(values))
    n = len(res.t)
    out = np.empty((4, n))
    for k, (y, i) in enumerate(zip(res.y, res.current_measured, strict=True)):
        f = est.update(y, i, math.isfinite(y), math.isfinite(i))
        out[:, k] = (f, est.em_force, est.position, est.valid)
    return out[0], out[1], out[2], out[3].astype(bool)


def readings(
    values: Mapping[str, object],
    res: SimResult,
    bal_p: Mapping[str, Value],
    noise: list[tuple[float, float]] | None = None,
) -> tuple[balance.Balance, np.ndarray, np.ndarray]:
    """The balance over a simulated run: (balance, stamped times, forces) of its valid
    readings; appends to `noise` (time [s], `noise_std` [N]) once a second, as the node
    reports it."""
    f_hat, emf, pos, ok = estimate_stream(values, res)
    u_max = LoopSettings.from_values(values).plant.u_max
    sat = np.abs(np.asarray(res.voltage)) >= u_max
    if noise is None:
        bal, outs = balance.run(bal_p, f_hat, emf, pos, ok, sat)
    else:
        bal, outs = balance.Balance(bal_p), []
        every = round(1.0 / bal.dt)
        for k in range(len(f_hat)):
            outs += bal.push(
                k, float(f_hat[k]), float(emf[k]), float(pos[k]), bool(ok[k]), bool(sat[k])
            )
            if k % every == every - 1:
                noise.append(((k + 1) * bal.dt, bal.noise_std()))
    good = [o for o in outs if o.valid]
    return (bal, np.array([o.t_ref for o in good]), np.array([o.force for o in good]))


def load_accuracy(
    values: Mapping[str, object], res: SimResult, bal_p: Mapping[str, Value]
) -> dict[str, float]:
    """rms, peak and static error and the noise of the readings of one run [% of full
    scale] (module docstring)."""
    reported: list[tuple[float, float]] = []
    bal, t_ref, force = readings(values, res, bal_p, reported)
    f_d = np.asarray(res.f_d)
    dt = bal.dt
    # Truth at the stamped instant: a reading at t_ref refers to sample t_ref / dt.
    idx = np.rint(t_ref / dt).astype(int)
    raw = f_d[idx]
    h = bal.filter.taps
    d = (len(h) - 1) // 2
    band = np.convolve(f_d, h)[d : d + len(f_d)][idx]  # zero-phase: the FIR's delay undone
    keep = t_ref >= 0.5  # after the pull-in from x0 and the estimators' priming
    fs = bal.full_scale
    e_raw = (force - raw)[keep]
    e_band = (force - band)[keep]
    load = LoopSettings.from_values(values).disturbance
    kind = load.disturbance
    t0 = load.disturbance_start
    tk = t_ref[keep]
    if kind in ("step", "square"):
        hold = round(0.5 / dt)
        steady = np.array([np.ptp(f_d[max(i - hold, 0) : i + 1]) == 0.0 for i in idx[keep]])
        quiet = steady & (tk >= t0)
        static = abs(float(np.mean(e_raw[quiet]))) if np.any(quiet) else math.nan
    else:
        # The mean of the in-band error: the raw one would add the sample mean of the
        # load's content above the bandwidth, which no reading of this bandwidth holds.
        quiet = tk >= t0 + load.aero_ramp + 1.0
        static = abs(float(np.mean(e_band[quiet])))
    # The noise on the residual after the true load (its steps are no noise), and the
    # balance's own figure once its second of readings is past the pull-in (t >= 1.5 s).
    noise = float(np.std(e_band[quiet])) if np.count_nonzero(quiet) > 1 else math.nan
    own = [v for t, v in reported if t >= 1.5 and math.isfinite(v)]
    pct = 100.0 / fs
    return {
        "rms_raw_pct": _rms(e_raw) * pct,
        "peak_raw_pct": float(np.max(np.abs(e_raw))) * pct,
        "rms_band_pct": _rms(e_band) * pct,
        "peak_band_pct": float(np.max(np.abs(e_band))) * pct,
        "static_pct": static * pct,
        "noise_pct": noise * pct,
        "reported_noise_pct": float(np.median(own)) * pct if own else math.nan,
        "readings": len(force),
        "delay_ms": bal.delay_s * 1e3,
    }


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e)))


def sine_gain(
    values: Mapping[str, object],
    bal_p: Mapping[str, Value],
    f_hz: float,
    amplitude: float = 0.1,
    cycles: float = 20.0,
) -> float:
    """Gain [dB] from a sine load of `f_hz` to the balance reading, in the closed loop."""
    settle = 0.5
    span = max(cycles / f_hz, 0.5)
    w = 2.0 * math.pi * f_hz

    def load(t: float) -> float:
        return amplitude * math.sin(w * t) if t >= 0.2 else 0.0

    res = simulate(values, settle + span, profile=load)
    _bal, t_ref, force = readings(values, res, bal_p)
    m = t_ref >= settle
    a = np.column_stack((np.sin(w * t_ref[m]), np.cos(w * t_ref[m]), np.ones(int(m.sum()))))
    coef, *_ = np.linalg.lstsq(a, force[m], rcond=None)
    return 20.0 * math.log10(math.hypot(coef[0], coef[1]) / amplitude)


def bandwidth(
    values: Mapping[str, object], bal_p: Mapping[str, Value], freqs: Sequence[float] = SINE_HZ
) -> tuple[float, list[tuple[float, float]]]:
    """(-3 dB frequency [Hz], [(f, gain dB)]) of the reading against the load; the
    frequencies stop at the output's Nyquist frequency."""
    nyq = float(bal_p["output_rate"]) / 2.0
    points = []
    for f in freqs:
        if f >= nyq:
            break
        g = sine_gain(values, bal_p, f)
        points.append((f, g))
        if g < -3.0103:
            break
    if not points or points[-1][1] >= -3.0103:
        return math.inf, points  # still within 3 dB at the highest frequency measured
    if len(points) == 1:
        return math.nan, points  # below 3 dB at the lowest frequency measured
    (f1, g1), (f2, g2) = points[-2], points[-1]
    for _ in range(5):  # bisect the bracket in log frequency (to ~1 %)
        fm = math.sqrt(f1 * f2)
        gm = sine_gain(values, bal_p, fm)
        points.append((fm, gm))
        if gm >= -3.0103:
            f1, g1 = fm, gm
        else:
            f2, g2 = fm, gm
    a = (-3.0103 - g1) / (g2 - g1)
    points.sort()
    return math.exp(math.log(f1) + a * (math.log(f2) - math.log(f1))), points


def table(
    preset: str = "paper-sim",
    estimators: Sequence[str] = tuple(LOOPS),
    loads: Sequence[str] = LOADS,
    duration: float = 10.0,
    balance_overrides: Mapping[str, object] | None = None,
    model_overrides: Mapping[str, object] | None = None,
) -> list[dict[str, object]]:
    """One row per (estimator, load), and the estimator's bandwidth on each row."""
    rows = []
    for est in estimators:
        over = {**(model_overrides or {}), "estimator": est}  # the loop's own, or in DFCF
        base = settings(preset, "none", LOOPS[est], over)
        bal_p = balance_values(base, balance_overrides)
        f3, points = bandwidth(base, bal_p)
        for load in loads:
            values = settings(preset, load, LOOPS[est], over)
            res = simulate(values, duration)
            row: dict[str, object] = {
                "estimator": est,
                "loop": LOOPS[est],
                "load": load,
                "method": bal_p["method"],
                "output_rate_hz": bal_p["output_rate"],
                "bandwidth_hz": f3,
                "highest_hz": points[-1][0],
                "stable": res.stable,
            }
            row.update(load_accuracy(values, res, bal_p))
            rows.append(row)
    return rows


def format_rows(rows: Sequence[Mapping[str, object]]) -> str:
    """A Markdown table of `table()` rows."""
    head = (
        "| estimator (loop) | load | rms error, raw | peak, raw | rms error, in band | "
        "peak, in band | static error | noise (reported) | -3 dB bandwidth |"
    )
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        f3 = r["bandwidth_hz"]
        bw = f"> {r['highest_hz']:g} Hz" if f3 == math.inf else f"{f3:.0f} Hz"
        lines.append(
            f"| {r['estimator']} ({r['loop']}) | {r['load']} | "
            f"{r['rms_raw_pct']:.2f} % | {r['peak_raw_pct']:.1f} % | "
            f"{r['rms_band_pct']:.2f} % | {r['peak_band_pct']:.1f} % | "
            f"{r['static_pct']:.3f} % | {r['noise_pct']:.2f} % ({r['reported_noise_pct']:.2f} %) | "
            f"{bw} |"
        )
    return "\n".join(lines)
