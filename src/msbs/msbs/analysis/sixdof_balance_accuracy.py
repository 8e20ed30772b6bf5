"""Stated accuracy of the 6-DOF balance per axis, measured in the offline 6-DOF loop
against the true applied loads (docs/balance.md, "The 6-DOF balance").

For each case (the square, random and aero x-loads, the y-step, the pitching-moment
step: msbs.sixdof.simulator's scenarios and the one-axis loads on x) the closed loop runs
with C1's and the current sensors' noise on; what a facility measures, C1's pose as
recorded and the ten coil currents as the current sensors measured them (replayed from
the loop's own true currents and the sensors' seed: the sensors are deterministic, so
this is the stream they gave), goes through the balance core (msbs.sixdof.balance), and
every reading is compared, at the instant it is stamped with, with the five true loads
as msbs.sixdof.loads names them (f_d along -x, F_y, F_z, M_pitch, M_yaw):

- `bias`: the mean error where the axis's load has been constant for 0.5 s (step,
  square, none) or, in band, after the wind-on (random, aero, whose fluctuations have
  zero mean), in N or N m, signed;
- `rms`: the rms error against the true load after the pull-in (t >= 0.5 s) ("raw", as
  the one-axis table), and against the true load through the same FIR ("in band": the
  reading of a perfect balance of that bandwidth, so the error is the noise's and the
  model's); `noise`: the std of the in-band error over the quiet readings above;
- each also in % of the axis's load amplitude (where the axis is loaded) and of the
  balance's full scale (`full_scale` for forces, `full_scale_moment` for moments);
- `settling_ms`: after each step of the axis's load (step, square), the time until the
  reading stays within 2 % of the step of the new load, the median over the steps,
  taken on the same run's true pose and currents through the balance (its own response:
  C1's noise on y alone is 30 % of the 0.05 N y-step per reading); none on an axis
  without steps. A linear-phase FIR has no lag at its stamp, so this is the ringing of
  its sharp band edge, not a delay.

Roll is not measured (msbs.sixdof.balance: no coil torques it and C1 does not see it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from msbs.params import Value, number
from msbs.plant.disturbance import SCENARIOS
from msbs.sixdof import balance as sixdof_balance
from msbs.sixdof.coils import COILS
from msbs.sixdof.sensor import CoilCurrentSensor, CoilCurrentSettings
from msbs.sixdof.simulator import SixDofResult, settings_6dof, simulate_6dof

__all__ = [
    "CASES",
    "ROLL",
    "accuracy",
    "balance_values",
    "format_rows",
    "measured_currents",
    "table",
]

# (case, 6-DOF scenario, overrides): the x loads over the `square` scenario's start (the
# one-axis start, no lateral offsets), the y and pitch steps as `msbs sim --dof 6` has them.
CASES: tuple[tuple[str, str, dict[str, object]], ...] = (
    ("square", "square", {}),
    ("random", "square", dict(SCENARIOS["random"])),
    ("aero", "square", dict(SCENARIOS["aero"])),
    ("y-step", "y-step", {}),
    ("pitch-step", "pitch-step", {}),
)
ROLL = (
    "not measured: the coils exert no roll torque on the axisymmetric rod (K_tau I . e = 0) "
    "and C1 does not see roll, so J_xx s' + c_roll s is unobserved"
)
_KIND_KEYS = ("disturbance", "load_y", "load_z", "load_pitch", "load_yaw")
_AMP_KEYS = (
    "disturbance_amplitude",
    "load_y_amplitude",
    "load_z_amplitude",
    "load_pitch_amplitude",
    "load_yaw_amplitude",
)
SETTLE_BAND = 0.02  # settled: within 2 % of the step
STEPPED = ("step", "square")  # the loads whose steps the settling is taken on
PULL_IN_S = 0.5  # readings before this are the pull-in from x0 and the filter's priming
HOLD_S = 0.5  # a load constant this long is steady


def balance_values(
    values: Mapping[str, object], overrides: Mapping[str, object] | None = None
) -> dict[str, Value]:
    """The 6-DOF balance's parameters for a run's `values` (its model, period, K table)."""
    table = sixdof_balance.SIXDOF_BALANCE_PARAMS
    shared = {n: values[n] for n in table.names() if n in values}
    return table.resolve(str(values["preset"]), {**shared, **(overrides or {})})


def measured_currents(values: Mapping[str, object], res: SixDofResult) -> np.ndarray:
    """The ten coil currents as the loop's current sensors measured them, step by step
    (the sensors' noise is additive and seeded: the same draws as in the run)."""
    sensor = CoilCurrentSensor(CoilCurrentSettings.from_values(values), COILS)
    return np.array([sensor.sample(i)[0] for i in res.currents.tolist()]).reshape(-1, COILS)


def _steps(load: np.ndarray) -> list[int]:
    """The samples where `load` jumps (a step or a square edge)."""
    return [int(j) + 1 for j in np.flatnonzero(np.diff(load) != 0.0)]


def _settling(
    t_ref: np.ndarray, err: np.ndarray, load: np.ndarray, dt: float, lead: float
) -> float | None:
    """The median settling time [s] over the steps of `load`: from each step to the first
    reading (stamped `t_ref`) from which the error `err` stays within SETTLE_BAND of the
    step (so at best the first reading after the step), up to the next step's first
    effect (`lead` before it: the FIR is linear-phase, so a reading answers a step up to
    half its span early) or 1 s. None without steps."""
    jumps = _steps(load)
    times = []
    for n, j in enumerate(jumps):
        t0 = j * dt
        end = jumps[n + 1] * dt - lead if n + 1 < len(jumps) else math.inf
        span = (t_ref >= t0) & (t_ref < min(end, t0 + 1.0))
        if t0 < PULL_IN_S or not span.any():
            continue
        band = SETTLE_BAND * abs(load[j] - load[j - 1])
        out = np.flatnonzero(np.abs(err[span]) > band)
        first = out[-1] + 1 if out.size else 0  # the first reading of the settled run
        if first < np.count_nonzero(span):
            times.append(float(t_ref[span][first] - t0))
    return float(np.median(times)) if times else None


def _axis(
    values: Mapping[str, object],
    j: int,
    t_ref: np.ndarray,
    reading: np.ndarray,
    load: np.ndarray,
    band: np.ndarray,
    full_scale: float,
    dt: float,
    settle: float | None,
) -> dict[str, object]:
    """The figures of one named axis: its readings stamped `t_ref`, its true `load` per
    sample, that load through the FIR at the readings (`band`) and the settling time
    `settle` [s] (module docstring)."""
    kind = str(values[_KIND_KEYS[j]])
    amp = abs(number(values[_AMP_KEYS[j]])) if kind != "none" else 0.0
    t0 = number(values["disturbance_start"])
    idx = np.rint(t_ref / dt).astype(int)
    truth = load[idx]
    keep = t_ref >= PULL_IN_S
    e_raw, e_band = (reading - truth)[keep], (reading - band)[keep]
    if kind in ("random", "aero", "sine"):
        quiet = t_ref[keep] >= t0 + number(values["aero_ramp"]) + 1.0
        bias = float(np.mean(e_band[quiet])) if quiet.any() else math.nan
    else:
        hold = round(HOLD_S / dt)
        quiet = np.array([np.ptp(load[max(i - hold, 0) : i + 1]) == 0.0 for i in idx[keep]])
        bias = float(np.mean(e_raw[quiet])) if quiet.any() else math.nan
    noise = float(np.std(e_band[quiet])) if np.count_nonzero(quiet) > 1 else math.nan
    rms = _rms(e_raw)
    out: dict[str, object] = {"load": kind, "amplitude": amp}
    figures = {
        "bias": bias,
        "rms": rms,
        "rms_band": _rms(e_band),
        "peak": float(np.max(np.abs(e_raw))) if e_raw.size else math.nan,
        "noise": noise,
        "rms_pct_amplitude": 100.0 * rms / amp if amp > 0.0 else math.nan,
        "bias_pct_amplitude": 100.0 * bias / amp if amp > 0.0 else math.nan,
        "rms_pct_fs": 100.0 * rms / full_scale,
        "settling_ms": math.nan if settle is None else 1e3 * settle,
    }
    # A figure that cannot be had (no load on the axis, no quiet readings) is null.
    out.update({k: v if math.isfinite(v) else None for k, v in figures.items()})
    return out


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def _readings(
    p: Mapping[str, Value], pose: np.ndarray, currents: np.ndarray
) -> tuple[sixdof_balance.SixDofBalance, np.ndarray, np.ndarray]:
    """(balance, stamps [s], named axes (m, 5)) of the valid readings of a stream."""
    bal, outs = sixdof_balance.run(p, pose, currents)
    good = [o for o in outs if o.valid]
    t_ref = np.array([o.t_ref for o in good])
    return bal, t_ref, np.array([o.named for o in good]).reshape(-1, 5)


def accuracy(
    values: Mapping[str, object],
    res: SixDofResult,
    overrides: Mapping[str, object] | None = None,
) -> dict[str, object]:
    """The balance's readings of one 6-DOF run against its true loads, per named axis
    (module docstring), with the balance's rate, delay and reading counts."""
    p = balance_values(values, overrides)
    bal, t_ref, named = _readings(p, res.measured, measured_currents(values, res))
    stepped = [str(values[k]) in STEPPED for k in _KIND_KEYS]
    # The settling on the same run's true pose and currents: the balance's own response,
    # which C1's noise (a 0.05 N step reads 30 % rms of noise on y) would hide.
    clean = _readings(p, res.pose, res.currents) if any(stepped) else None
    dt = bal.dt
    idx = np.rint(t_ref / dt).astype(int)
    h = bal.filter.taps
    d = (len(h) - 1) // 2
    axes: dict[str, object] = {}
    for j, name in enumerate(sixdof_balance.NAMED_AXES):
        load = res.loads[:, j]
        band = np.convolve(load, h)[d : d + len(load)][idx]  # zero-phase: delay undone
        settle = None
        if stepped[j] and clean is not None:
            _, tc, nc = clean
            err = nc[:, j] - load[np.rint(tc / dt).astype(int)]
            settle = _settling(tc, err, load, dt, bal.delay_s)
        fs = bal.full_scale[j]
        axes[name] = _axis(values, j, t_ref, named[:, j], load, band, fs, dt, settle)
    return {
        "axes": axes,
        "roll": ROLL,
        "units": "N (x, y, z), N m (pitch, yaw); x is f_d, positive along -x",
        "output_rate_hz": float(p["output_rate"]),
        "bandwidth_3db_hz": bal.filter.minus_3db_hz(),
        "delay_ms": bal.delay_s * 1e3,
        "readings": bal.outputs,
        "withheld_readings": bal.withheld,
    }


def table(
    preset: str = "paper-sim",
    controller: str = "dfcf",
    duration: float = 10.0,
    cases: Sequence[str] | None = None,
    balance_overrides: Mapping[str, object] | None = None,
    model_overrides: Mapping[str, object] | None = None,
) -> list[dict[str, object]]:
    """One row per (case, axis): the case's run through the balance (`accuracy`); every
    case of CASES unless `cases` names some."""
    rows: list[dict[str, object]] = []
    for case, scenario, over in CASES:
        if cases is not None and case not in cases:
            continue
        values = settings_6dof(preset, scenario, controller, {**over, **(model_overrides or {})})
        res = simulate_6dof(values, duration, check=False)
        acc = accuracy(values, res, balance_overrides)
        axes = acc["axes"]
        assert isinstance(axes, dict)
        for name, fig in axes.items():
            rows.append({"case": case, "axis": name, "held": res.held_in_gap, **fig})
    return rows


def _f(v: object, fmt: str, suffix: str = "", scale: float = 1.0) -> str:
    """A figure as printed: `scale` times it in `fmt` with `suffix`; "-" when missing."""
    if not isinstance(v, float) or math.isnan(v):
        return "-"
    return format(v * scale, fmt) + suffix


def format_rows(rows: Sequence[Mapping[str, object]]) -> str:
    """A Markdown table of `table()` rows (forces in mN, moments in uN m)."""
    head = (
        "| case | axis | load | bias | rms error | rms, in band | noise | "
        "rms, % of load | rms, % of full scale | settling |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        moment = r["axis"] in ("pitch", "yaw")
        scale, unit = (1e6, " uN m") if moment else (1e3, " mN")
        figures = [_f(r[k], ".3g", unit, scale) for k in ("bias", "rms", "rms_band", "noise")]
        figures += [
            _f(r["rms_pct_amplitude"], ".2f", " %"),
            _f(r["rms_pct_fs"], ".2f", " %"),
            _f(r["settling_ms"], ".1f", " ms"),
        ]
        lines.append(f"| {r['case']} | {r['axis']} | {r['load']} | " + " | ".join(figures) + " |")
    return "\n".join(lines)
