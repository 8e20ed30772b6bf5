"""Runs read back from bags: aligned arrays, the shared metrics, and the paper's plots.

A run is indexed by control step k (PlantState.step), so a lockstep bag lines up sample
for sample with `msbs sim`; time is k * T_s with the nominal T_s (the stored
control_period, else its default), never the stamps: a real-time bag's stamps are wall
clock, and a loaded machine stretches them (a 3 s run read as 3.31 s before).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from msbs_plant.params import PLANT_PARAMS

from msbs_bringup import bag, bag_meta, metrics

STATE = "/msbs/plant/state"
ESTIMATE = "/msbs/estimator/disturbance"
COMMAND = "/msbs/controller/command"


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
    dt: float = float(PLANT_PARAMS["control_period"].default)  # type: ignore[arg-type]
    u_max: float = float(PLANT_PARAMS["u_max"].default)  # type: ignore[arg-type]
    steps: np.ndarray | None = None  # the control steps the bag holds (None: 0..n-1)
    meta: dict[str, object] = field(default_factory=dict)  # bag_meta.read()

    def metrics(self) -> dict[str, object]:
        """The shared metrics (msbs_bringup.metrics) and the run's verdicts."""
        # As `msbs sim`: the estimate error counts only where the estimate is used.
        f_hat = self.f_hat if self.compensating else None
        out = metrics.compute(self.t, self.x, self.target, self.f_d, f_hat,
                              voltage=self.voltage, u_max=self.u_max, dt=self.dt)
        out["held_in_gap"] = bool(np.all(self.in_gap) and np.all(np.isfinite(self.x)))
        steps = np.arange(len(self.t)) if self.steps is None else self.steps
        planned = bag_meta.value(self.meta, "duration")
        last = round(float(planned) / self.dt) - 1 if planned is not None else None
        out["complete"] = bool(len(steps) and steps[0] == 0
                               and len(steps) == int(steps[-1]) + 1
                               and (last is None or int(steps[-1]) >= last))
        out["sim_s"] = float(len(self.t) * self.dt)
        return out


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
    meta = bag_meta.read(path)
    dt = float(bag_meta.value(meta, "control_period") or Run.dt)  # type: ignore[arg-type]
    u_max = float(bag_meta.value(meta, "u_max") or Run.u_max)  # type: ignore[arg-type]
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
    # The voltage applied over each period (PlantState k holds period k-1's); the last
    # period's is the last command's.
    last_u = np.nan
    if COMMAND in series and len(series[COMMAND]["sample_index"]):
        cmd = series[COMMAND]
        at = np.flatnonzero(cmd["sample_index"] == steps[-1])
        if at.size:
            last_u = float(np.clip(cmd["voltage"][at[-1]], -u_max, u_max))
    voltage = metrics.applied_voltage(steps, st["voltage"][order], last_u)
    if np.all(np.isnan(target)):
        raise bag.BagReadError(f"bag {path}: no controller target in {COMMAND}")
    target = _fill(target)
    if f_hat is not None:
        f_hat = _fill(f_hat)
    return Run(name or path.name, t, st["position"][order], target, st["disturbance"][order],
               f_hat, st["current"][order], voltage, st["in_gap"][order],
               compensating, dt, u_max, steps, meta)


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


TABLE_COLUMNS = ("swing_mm", "max_dev_mm", "rms_dev_mm", "estimate_error_rms_N",
                 "voltage_rms_V", "voltage_peak_V", "saturated_fraction",
                 "voltage_rms_above_50Hz_V", "held_in_gap", "complete")


def format_table(table: dict[str, dict[str, object]]) -> str:
    """One row per run, one column per TABLE_COLUMNS metric."""
    cols = TABLE_COLUMNS
    width = max([len(n) for n in table] + [4])
    w = max(len(c) for c in cols)
    lines = [f"{'run':<{width}}  " + "  ".join(f"{c:>{w}}" for c in cols)]
    for name, m in table.items():
        cells = [f"{m[c]:.3f}" if isinstance(m[c], float) else str(m[c]) for c in cols]
        lines.append(f"{name:<{width}}  " + "  ".join(f"{c:>{w}}" for c in cells))
    return "\n".join(lines)


def format_meta(run: Run) -> str:
    """What produced the run's bag: version, command and every node's parameters."""
    m = run.meta
    if not m:
        return f"{run.name}: the bag stores no parameters (not recorded by msbs run --bag)"
    lines = [f"{run.name}: msbs {m.get('version')}; {m.get('command')}"]
    for node, params in (m.get("parameters") or {}).items():  # type: ignore[union-attr]
        lines.append(f"  {node}: " + " ".join(f"{k}={v}" for k, v in params.items()))
    return "\n".join(lines)


def from_sim(res: object, name: str) -> Run:
    """A `simulator.SimResult` as a Run, for the same plots and table as a bag."""
    s = res.settings  # type: ignore[attr-defined]
    n = len(res.t)  # type: ignore[attr-defined]
    return Run(name, np.asarray(res.t), np.asarray(res.x),  # type: ignore[attr-defined]
               np.full(n, float(s["target"])), np.asarray(res.f_d),  # type: ignore[attr-defined]
               np.asarray(res.f_hat, dtype=float), np.asarray(res.current),  # type: ignore[attr-defined]
               np.asarray(res.voltage), np.ones(n, dtype=bool),  # type: ignore[attr-defined]
               s["compensation"] != "none", float(s["control_period"]), float(s["u_max"]),
               meta={"parameters": {"sim": s}})
