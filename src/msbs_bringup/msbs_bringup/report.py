"""Runs read back from bags: aligned arrays, the shared metrics, and the paper's plots.

A run is indexed by control step k (PlantState.step), so a lockstep bag lines up sample
for sample with `msbs sim`; time is k * T_s with T_s taken from the stamps.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msbs_bringup import bag, metrics

STATE = "/msbs/plant/state"
ESTIMATE = "/msbs/estimator/disturbance"
COMMAND = "/msbs/controller/command"
WRENCH = "/msbs/balance/wrench"  # msbs_balance.balance_node.WRENCH (no rclpy import here)


@dataclass
class Run:
    name: str
    t: np.ndarray
    x: np.ndarray
    target: np.ndarray
    f_d: np.ndarray
    f_hat: np.ndarray | None  # None when the bag has no estimates
    current: np.ndarray
    voltage: np.ndarray
    in_gap: np.ndarray
    compensating: bool  # the controller used the estimate (not the PID baseline)
    # Balance readings, if recorded: the true f_d at each reading's stamp, the reading.
    balance: tuple[np.ndarray, np.ndarray] | None = None

    def metrics(self) -> dict[str, object]:
        stable = bool(np.all(self.in_gap) and np.all(np.isfinite(self.x)))
        # As `msbs sim`: the estimate error counts only where the estimate is used.
        f_hat = self.f_hat if self.compensating else None
        out = metrics.compute(self.t, self.x, self.target, self.f_d, f_hat, stable)
        out["sim_s"] = float(len(self.t) * (self.t[1] - self.t[0])) if len(self.t) > 1 else 0.0
        if self.balance is not None:
            out.update(balance_metrics(*self.balance))
        return out


def balance_metrics(truth: np.ndarray, force: np.ndarray) -> dict[str, object]:
    """The balance readings against the true f_d at the instants they are stamped with."""
    if len(force) == 0:
        return {"balance_readings": 0}
    e = force - truth
    return {"balance_readings": int(len(force)),
            "balance_rms_err_N": float(np.sqrt(np.mean(e * e))),
            "balance_peak_err_N": float(np.max(np.abs(e))),
            "balance_mean_err_N": float(np.mean(e))}


def _balance(series: dict, state_stamps: np.ndarray, f_d: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray] | None:
    """(true f_d, reading) per balance reading: the state nearest each reading's stamp."""
    if WRENCH not in series:
        return None
    w = series[WRENCH]
    stamps = w["stamp_ns"].astype(np.int64)
    j = np.clip(np.searchsorted(state_stamps, stamps), 1, len(state_stamps) - 1)
    j -= (stamps - state_stamps[j - 1]) < (state_stamps[j] - stamps)
    return f_d[j], np.asarray(w["wrench.force.x"], dtype=float)


def _period(stamps_ns: np.ndarray, steps: np.ndarray) -> float:
    d_steps = np.diff(steps.astype(np.int64))
    ok = d_steps > 0
    if not np.any(ok):
        raise bag.BagReadError("too few plant states to tell the control period")
    per = np.median(np.diff(stamps_ns.astype(np.int64))[ok] / d_steps[ok]) * 1e-9
    return round(float(per), 7)


def _by_step(steps: np.ndarray, index: np.ndarray, values: np.ndarray) -> np.ndarray:
    """values re-indexed to `steps` (NaN where a step has no sample)."""
    out = np.full(len(steps), np.nan)
    pos = {int(k): j for j, k in enumerate(index)}
    for j, k in enumerate(steps):
        p = pos.get(int(k))
        if p is not None:
            out[j] = values[p]
    return out


def load_run(path: str | Path, name: str | None = None) -> Run:
    path = Path(path)
    series = bag.read_series(path, topics=None)
    if STATE not in series:
        raise bag.BagReadError(f"bag {path}: no {STATE} messages, nothing to report")
    st = series[STATE]
    # One row per step: a lockstep plant resends a step after its timeout (same values).
    _, first = np.unique(st["step"], return_index=True)
    order = first[np.argsort(st["step"][first], kind="stable")]
    steps = st["step"][order]
    dt = _period(st["stamp_ns"][order], steps)
    t = steps.astype(float) * dt  # the plant's step 0 is t = 0, as in `msbs sim`
    target = np.full(len(steps), np.nan)
    f_hat = None
    compensating = False
    if COMMAND in series:
        cmd = series[COMMAND]
        if "target" in cmd:
            target = _by_step(steps, cmd["sample_index"], cmd["target"])
        compensating = bool("compensation_mode" in cmd and np.any(cmd["compensation_mode"] != 0))
    if ESTIMATE in series:
        est = series[ESTIMATE]
        f_hat = _by_step(steps, est["sample_index"], est["disturbance_estimate"])
    if np.all(np.isnan(target)):
        raise bag.BagReadError(f"bag {path}: no controller target in {COMMAND}")
    target = _fill(target)
    if f_hat is not None:
        f_hat = _fill(f_hat)
    return Run(name or path.name, t, st["position"][order], target, st["disturbance"][order],
               f_hat, st["current"][order], st["voltage"][order], st["in_gap"][order],
               compensating, _balance(series, st["stamp_ns"][order].astype(np.int64),
                                      st["disturbance"][order]))


def _fill(a: np.ndarray) -> np.ndarray:
    """Hold the last value over steps without a sample (the controller's ZOH view)."""
    out = a.copy()
    good = np.flatnonzero(~np.isnan(out))
    if good.size == 0:
        return out
    idx = np.maximum.accumulate(np.where(~np.isnan(out), np.arange(len(out)), good[0]))
    return out[idx]


def write_metrics(runs: list[Run], out: Path) -> dict[str, dict[str, object]]:
    table = {r.name: r.metrics() for r in runs}
    (out / "metrics.json").write_text(json.dumps(table, indent=2) + "\n")
    return table


def format_table(table: dict[str, dict[str, object]]) -> str:
    cols = ("swing_mm", "max_dev_mm", "rms_dev_mm", "disturbance_est_rms_N", "stable")
    if any("balance_rms_err_N" in m for m in table.values()):
        cols += ("balance_rms_err_N",)
    width = max([len(n) for n in table] + [4])
    lines = [f"{'run':<{width}}  " + "  ".join(f"{c:>21}" for c in cols)]
    for name, m in table.items():
        cells = [f"{m.get(c):.3f}" if isinstance(m.get(c), float) else str(m.get(c))
                 for c in cols]
        lines.append(f"{name:<{width}}  " + "  ".join(f"{c:>21}" for c in cells))
    return "\n".join(lines)
