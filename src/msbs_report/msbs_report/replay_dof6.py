"""Replay of a 6-DOF bag (docs/model-6dof.md Section 19): the recorded C1 poses and coil
currents, sample by sample, through the offline 6-DOF estimator and controller (the
loop's digital half, msbs.sixdof.step.SixDofControls: at sample k the controller answers
pose(k), I(k) with the five estimates of sample k-1, then the estimator takes sample k),
and what they command set against what the graph recorded.

The estimator and controller are built from the bag's own values (msbs_bag.sixdof: every
value of the run), as SixDofLoop.from_values builds them (the controller's K table, the
estimator on it); `overrides` (`msbs replay --set`) try other values on the recorded
samples. A lockstep bag replayed with its own values gives the recorded voltages, current
references, allocated wrenches and estimates to float precision (the graph's nodes are
these blocks, every float a CDR double).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from msbs.estimation.estimators import EstimatorSettings
from msbs.params import ParamError
from msbs.sixdof.control_params import SIXDOF_ESTIMATE_AXES
from msbs.sixdof.controller import SixDofController, SixDofControllerSettings
from msbs.sixdof.estimation import SixDofEstimator
from msbs.sixdof.simulator import SIXDOF_PARAMS_ALL
from msbs.sixdof.step import SixDofControls
from msbs.topics import SIXDOF_COMMAND, SIXDOF_CURRENT, SIXDOF_ESTIMATE, SIXDOF_POSE
from msbs_report.report_dof6 import FIELDS, is_real_time, read_steps, run_record

__all__ = ["COMPARED", "controls_of", "replay_dof6", "replay_values"]

# The outputs compared: (name, the command's or estimate's recorded field).
COMPARED = (
    ("voltage_V", SIXDOF_COMMAND, "voltage"),
    ("current_reference_A", SIXDOF_COMMAND, "current_reference"),
    ("demand", SIXDOF_COMMAND, "demand"),
    ("achieved", SIXDOF_COMMAND, "achieved"),
    ("estimate", SIXDOF_ESTIMATE, "estimate"),
)


def replay_values(
    record: Mapping[str, object], overrides: Mapping[str, object]
) -> dict[str, object]:
    """The bag's values with `overrides` (each checked by its spec; ParamError names an
    unknown one)."""
    stored = record["values"]
    assert isinstance(stored, dict)  # msbs_bag.sixdof.read_run checked it
    values = dict(stored)
    for name, v in overrides.items():
        if name not in SIXDOF_PARAMS_ALL:
            raise ParamError(f"--set {name}: not a parameter of the 6-DOF loop")
        values[name] = SIXDOF_PARAMS_ALL[name].check(v)
    return values


def controls_of(values: Mapping[str, object]) -> SixDofControls:
    """The loop's digital half of `values`, as SixDofLoop.from_values builds it."""
    ctl_s = SixDofControllerSettings.from_values(values)
    ctl = SixDofController(ctl_s)
    est = SixDofEstimator(
        EstimatorSettings.from_values(values),
        ctl_s.model,
        ctl.table,
        SIXDOF_ESTIMATE_AXES[ctl_s.estimate_axes],
    )
    return SixDofControls(est, ctl)


def _run(
    controls: SixDofControls, s: Mapping[str, Mapping[str, np.ndarray]], n: int
) -> dict[str, np.ndarray]:
    """Every recorded sample through `controls`; the outputs by COMPARED name (n rows)."""
    pose, cur = s[SIXDOF_POSE], s[SIXDOF_CURRENT]
    y = np.stack([pose[f] for f in FIELDS[SIXDOF_POSE][1:6]], 1).tolist()
    y_ok = np.asarray(pose["valid"], dtype=bool).tolist()
    i_m = np.asarray(cur["current"], dtype=float).tolist()
    i_ok = np.asarray(cur["valid"], dtype=bool).tolist()
    out = {
        name: np.empty((n, 10 if field in ("voltage", "current_reference") else 5))
        for name, _t, field in COMPARED
    }
    u, i_ref, dem, ach, f = (out[name] for name, _t, _f in COMPARED)
    update = controls.update
    for k in range(n):
        c = update(y[k], i_m[k], y_ok[k], i_ok[k])
        u[k], i_ref[k], dem[k], ach[k] = c.voltages, c.current_refs, c.demand, c.achieved
        f[k] = controls.f_hat
    return out


def _diff(a: np.ndarray, b: np.ndarray) -> dict[str, object]:
    """Values compared, how many agree exactly, the largest and the rms difference."""
    d = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    return {
        "compared": int(d.size),
        "exact": int(np.sum(d == 0.0)),
        "max_abs_diff": float(d.max()) if d.size else None,
        "rms_diff": float(np.sqrt(np.mean(d * d))) if d.size else None,
    }


def replay_dof6(
    path: str | Path, overrides: Mapping[str, object] | None = None
) -> tuple[dict[str, object], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(summary, replayed, recorded) of a 6-DOF bag: every recorded sample through the
    estimator and controller of the bag's values and `overrides`; per COMPARED output
    how many values agree exactly and the largest difference. BagReadError for a bag
    that is not a 6-DOF one, IncompleteBagError for one missing steps."""
    over = dict(overrides or {})
    record, n = run_record(path)
    values = replay_values(record, over)
    s = read_steps(path, n, fill=is_real_time(record))  # real time: a skipped step repeats
    t0 = time.perf_counter()
    replayed = _run(controls_of(values), s, n)
    wall = time.perf_counter() - t0
    recorded = {name: np.asarray(s[t][f], dtype=float) for name, t, f in COMPARED}
    summary: dict[str, object] = {
        "bag": str(path),
        "dof": 6,
        "preset": record.get("preset"),
        "scenario": record.get("scenario"),
        "controller": values.get("controller"),
        "overrides": over,
        "steps": n,
        "wall_s": wall,
    }
    diffs = {name: _diff(replayed[name], recorded[name]) for name, _t, _f in COMPARED}
    summary.update(diffs)
    most = [d["max_abs_diff"] for d in diffs.values()]
    summary["max_abs_diff"] = max((float(m) for m in most if isinstance(m, float)), default=None)
    return summary, replayed, recorded
