"""A 6-DOF run read back from its bag (`msbs run --dof 6 [--lockstep] --bag DIR`,
docs/model-6dof.md Section 19): the recorded series as the offline loop's `SixDofResult`,
so its metrics are `msbs sim --dof 6`'s own (msbs.sixdof.simulator.SixDofResult.metrics:
the x axis's one-axis metrics, per axis x, y, z, pitch and yaw the swing, the largest and
the rms deviation after the first second), plus each coil's voltage rms and peak and the
estimated wrench per axis, and a figure of every axis and the ten coil voltages.

The run's values are the bag's own (msbs_bag.sixdof.read_run: every value settings_6dof
resolved), time is k T_s by the plant's step, and a step's first message is its message
(a lockstep resend repeats the same values). Figures the offline loop computes itself and
the graph reports (msbs_bringup.run_dof6): condition_number_max is the largest the plant,
estimator and controller report in the bag's /diagnostics (6 digits), table_nodes the
plant's, roll's rate e . omega of the states (the offline e . L / J_xx: equal to rounding).

A real-time run's bag (its record's mode "real time") is read as msbs_bringup.
run_dof6_realtime judges the run: a step a topic lacks (a late step its node skipped)
repeats the one before it (the first one held, before any), counted per topic in
`step_gaps`, and the coil voltages are the ones the plant applied (state k + 1's `voltage`
over period k), so the report's figures are the run's JSON's. Either mode's report says
what the bag lacks against what the nodes sent (`recording`: per loop topic the count of
`sent:<topic>` in the nodes' last /diagnostics, the messages the bag holds, and `lacking`,
0 or how many), so nothing is lost silently.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

import msbs_bag as bag
from msbs.analysis import metrics
from msbs.estimation.estimators import EstimatorSettings
from msbs.sixdof.controller import AXES, SixDofControllerSettings
from msbs.sixdof.simulator import PINNED_S, SixDofResult
from msbs.sixdof.stability import SixDofClosedLoop
from msbs.topics import (
    DIAGNOSTICS,
    SIXDOF_COMMAND,
    SIXDOF_CURRENT,
    SIXDOF_ESTIMATE,
    SIXDOF_LOOP_TOPICS,
    SIXDOF_POSE,
    SIXDOF_STATE,
    STATE,
)
from msbs_bag import sixdof as bag6
from msbs_bag.fields import read_fields
from msbs_report.report import IncompleteBagError, last_diagnostics

__all__ = [
    "FIELDS",
    "RECORDED",
    "STEP_FIELDS",
    "SixDofRun",
    "applied_voltages",
    "coil_table",
    "is_dof6",
    "is_real_time",
    "load_dof6",
    "node_diagnostics",
    "pinned_coils",
    "read_steps",
    "report_metrics",
    "reported_figures",
    "roll_row",
    "run_record",
    "sent_and_recorded",
    "sent_counts",
    "series_result",
    "steps_and_gaps",
    "wrench_table",
]

# The fields each loop topic gives the report (msbs_interfaces, docs Section 15).
FIELDS: dict[str, list[str]] = {
    SIXDOF_STATE: [
        "step",
        "pose.position.x",
        "pose.position.y",
        "pose.position.z",
        "pitch",
        "yaw",
        "roll",
        "twist.angular.x",
        "twist.angular.y",
        "twist.angular.z",
        "current",
        "voltage",
        "load_axes",
        "in_gap",
    ],
    SIXDOF_CURRENT: ["sample_index", "current", "valid"],
    SIXDOF_POSE: [
        "sample_index",
        "position.x",
        "position.y",
        "position.z",
        "pitch",
        "yaw",
        "valid",
    ],
    SIXDOF_ESTIMATE: ["sample_index", "estimate", "estimated"],
    SIXDOF_COMMAND: [
        "sample_index",
        "voltage",
        "current_reference",
        "demand",
        "achieved",
        "unmet",
        "status",
    ],
}
# The field holding the control step k of each loop topic's messages (lockstep: one each).
STEP_FIELDS = {
    SIXDOF_STATE: "step",
    SIXDOF_CURRENT: "sample_index",
    SIXDOF_POSE: "sample_index",
    SIXDOF_ESTIMATE: "sample_index",
    SIXDOF_COMMAND: "sample_index",
}
# What `msbs run --dof 6 --bag` records: the loop's five topics and the nodes' reports.
RECORDED = (*SIXDOF_LOOP_TOPICS, DIAGNOSTICS)
# The nodes whose final /diagnostics give the graph's own figures (run_dof6's names).
REPORTING = ("plant", "controller", "disturbance_estimator")
REAL_TIME = "real time"  # a real-time run's record mode (msbs_bringup.record_dof6)


class SixDofRun:
    """One 6-DOF bag: its path and name, the run record (msbs_bag.sixdof.read_run), the
    recorded series as a SixDofResult, the axes the estimator estimated and the nodes'
    last /diagnostics (node -> key -> value)."""

    def __init__(
        self,
        path: Path,
        name: str,
        record: dict[str, object],
        result: SixDofResult,
        estimated: np.ndarray,
        diagnostics: dict[str, dict[str, str]],
    ) -> None:
        self.path, self.name, self.record = path, name, record
        self.result, self.estimated, self.diagnostics = result, estimated, diagnostics
        self.step_gaps: dict[str, int] = {}  # real time: steps each topic lacked (filled)
        self.recording: dict[str, dict[str, int | None]] = {}  # sent_and_recorded


def is_dof6(path: str | Path) -> bool:
    """Whether the bag holds the 6-DOF plant's states (BagReadError if it is no bag)."""
    return SIXDOF_STATE in bag.bag_info(path).topics


def _by_step(series: Mapping[str, np.ndarray], key: str, n: int) -> dict[str, np.ndarray]:
    """The rows of steps 0..n-1 in step order, the first message of each step."""
    k = np.asarray(series[key], dtype=np.int64)
    _, first = np.unique(k, return_index=True)
    first = first[k[first] < n]
    return {f: np.asarray(v)[first] for f, v in series.items()}


def fill_steps(series: Mapping[str, np.ndarray], key: str, n: int) -> dict[str, np.ndarray]:
    """Rows of steps 0..n-1, a step not held repeating the newest held before it (the
    first held, before any): the real-time runner's rule (run_dof6_realtime._fill_gaps)."""
    k = np.asarray(series[key], dtype=np.int64)
    held, first = np.unique(k, return_index=True)
    at = np.maximum(np.searchsorted(held, np.arange(n), side="right") - 1, 0)
    return {f: np.asarray(v)[first[at]] for f, v in series.items()}


def steps_and_gaps(
    path: str | Path, n: int, fill: bool = False
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, int]]:
    """(every FIELDS column of steps 0..n-1 by step, the steps each loop topic lacked).
    A lockstep bag must hold every step: IncompleteBagError naming each loop topic that
    misses some (msbs_bag.sixdof.count_problems); with `fill` (a real-time bag) the
    lacking steps are filled (`fill_steps`) and counted, and only a topic with no message
    at all is refused."""
    got = read_fields(path, FIELDS)
    counts = {t: len(s[STEP_FIELDS[t]]) for t, s in got.items()}
    steps = {t: s[STEP_FIELDS[t]] for t, s in got.items()}
    losses, _repeats = bag6.count_problems(SIXDOF_LOOP_TOPICS, counts, steps, n)
    if fill:
        losses = [f"{t}: no message" for t in SIXDOF_LOOP_TOPICS if not counts.get(t)]
    if losses:
        raise IncompleteBagError(
            f"bag {path}: incomplete, its figures would cover part of the run only:\n  "
            + "\n  ".join(losses)
        )
    if not fill:
        return {t: _by_step(s, STEP_FIELDS[t], n) for t, s in got.items()}, {}
    gaps = {
        t: n - int(np.unique(k[(k >= 0) & (k < n)]).size)
        for t, k in ((t, np.asarray(v, dtype=np.int64)) for t, v in steps.items())
    }
    return {t: fill_steps(s, STEP_FIELDS[t], n) for t, s in got.items()}, gaps


def read_steps(path: str | Path, n: int, fill: bool = False) -> dict[str, dict[str, np.ndarray]]:
    """Every FIELDS column of steps 0..n-1, by step (the report's and the replay's
    input; `steps_and_gaps`)."""
    return steps_and_gaps(path, n, fill)[0]


def is_real_time(record: Mapping[str, object]) -> bool:
    """Whether the run record is a real-time run's (its steps are filled, not required)."""
    return record.get("mode") == REAL_TIME


def run_record(path: str | Path, duration_s: float | None = None) -> tuple[dict[str, object], int]:
    """(the run record, its steps: the run's, or `duration_s` / T_s when given) of a
    6-DOF bag; BagReadError saying what the bag is when it is not one (no such bag, a
    one-axis bag, one without the run record)."""
    path = Path(path)
    if not (path / "metadata.yaml").is_file() and not path.is_dir():
        raise bag.BagReadError(f"bag {path}: no such bag directory")
    topics = bag.bag_info(path).topics
    if SIXDOF_STATE not in topics:
        what = "a one-axis bag (it holds " + STATE + ")" if STATE in topics else "not a 6-DOF bag"
        raise bag.BagReadError(
            f"bag {path}: {what}, no {SIXDOF_STATE}: the 6-DOF report and replay read "
            "bags of msbs run --dof 6 --bag"
        )
    record = bag6.read_run(path)
    values = _values(record)
    dt = _num(values["control_period"])
    steps = record.get("steps")
    if duration_s is not None:
        return record, round(duration_s / dt)
    n = int(steps) if isinstance(steps, int) else round(_num(record["duration_s"]) / dt)
    return record, n


def _values(record: Mapping[str, object]) -> dict[str, object]:
    values = record["values"]
    assert isinstance(values, dict)  # read_run checked it
    return values


def _num(v: object) -> float:
    """A stored numeric value as a float; BagReadError if it is not a number."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise bag.BagReadError(f"bag value {v!r}: not a number")
    return float(v)


def pinned_coils(voltages: np.ndarray, u_max: float, limit: int) -> tuple[int, ...]:
    """The coils that sat at the chopper limit for `limit` periods in a row (the offline
    loop's rule: msbs.sixdof.simulator.PINNED_S)."""
    out = []
    for c in range(voltages.shape[1]):
        run = best = 0
        for at in np.abs(voltages[:, c]) >= u_max:
            run = run + 1 if at else 0
            best = max(best, run)
        if best >= limit:
            out.append(c)
    return tuple(out)


def applied_voltages(state_voltages: np.ndarray) -> np.ndarray:
    """The voltages the coils got over periods 0..n-1 from the states' `voltage` (state
    k + 1's over period k; the last period repeats the one before): a real-time run's
    voltages, judged on what the plant applied, not on the commands."""
    v = np.asarray(state_voltages, dtype=float)
    return np.vstack([v[1:], v[-1:]])


def _result(
    values: dict[str, object],
    s: Mapping[str, Mapping[str, np.ndarray]],
    n: int,
    real_time: bool = False,
) -> SixDofResult:
    """The bag's series by step as `simulate_6dof` returns them (its verdicts included);
    a `real_time` run's voltages the applied ones (applied_voltages)."""
    st, cmd = s[SIXDOF_STATE], s[SIXDOF_COMMAND]
    series = {
        "pose": np.stack([st[f] for f in FIELDS[SIXDOF_STATE][1:6]], 1).astype(float),
        "measured": np.stack([s[SIXDOF_POSE][f] for f in FIELDS[SIXDOF_POSE][1:6]], 1),
        "roll": np.asarray(st["roll"], dtype=float),
        "angular_velocity": np.stack([st[f"twist.angular.{a}"] for a in "xyz"], 1),
        "currents": np.asarray(st["current"], dtype=float),
        "voltages": applied_voltages(st["voltage"])
        if real_time
        else np.asarray(cmd["voltage"], dtype=float),
        "loads": np.asarray(st["load_axes"], dtype=float),
        "estimates": np.asarray(s[SIXDOF_ESTIMATE]["estimate"], dtype=float),
        "demand": np.asarray(cmd["demand"], dtype=float),
        "achieved": np.asarray(cmd["achieved"], dtype=float),
        "unmet": np.asarray(cmd["unmet"], dtype=bool),
        "in_gap": np.asarray(st["in_gap"], dtype=bool),
    }
    return series_result(values, series, n)


def series_result(
    values: Mapping[str, object], series: Mapping[str, np.ndarray], n: int
) -> SixDofResult:
    """A 6-DOF graph run's series of steps 0..n-1 (a bag's, or msbs_bringup.run_dof6's
    monitor's) as `simulate_6dof` returns them, with its verdicts: the coils pinned at the
    chopper limit (PINNED_S), whether the rod was held in the gap, and the whole-loop
    verdicts of the run's values (SixDofClosedLoop).

    `series` by name, one row a step: `pose` (x, y, z, pitch, yaw), `measured` (C1's five),
    `roll`, `angular_velocity` (the world frame's three), `currents` and `voltages` (ten
    each), `loads` and `estimates` (five each), `demand` and `achieved` (five each),
    `unmet` and `in_gap` (truth values)."""
    dt, u_max = _num(values["control_period"]), _num(values["u_max"])
    res = SixDofResult(dict(values))
    res.t = np.arange(n) * dt
    res.pose = series["pose"]
    res.measured = series["measured"]
    res.roll = series["roll"]
    p, y = res.pose[:, 3], res.pose[:, 4]
    axis = np.stack([np.cos(y) * np.cos(p), np.sin(y) * np.cos(p), -np.sin(p)], 1)
    # The spin about the rod's axis: e . omega (the offline e . L / J_xx, equal to rounding).
    res.roll_rate = np.einsum("ij,ij->i", axis, series["angular_velocity"])
    res.currents = series["currents"]
    res.voltages = series["voltages"]
    res.loads = series["loads"]
    res.estimates = series["estimates"]
    res.demand = series["demand"]
    res.achieved = series["achieved"]
    res.unmet = series["unmet"]
    res.pinned_coils = pinned_coils(res.voltages, u_max, round(PINNED_S / dt))
    in_gap = bool(series["in_gap"].all())
    finite = bool(np.isfinite(res.pose).all())
    res.held_in_gap = in_gap and not res.pinned_coils and finite
    res.final_pose = tuple(float(v) for v in res.pose[-1])
    ctl = SixDofControllerSettings.from_values(values)
    cl = SixDofClosedLoop(ctl.model, EstimatorSettings.from_values(values), ctl)
    res.spectral_radius = cl.spectral_radius()
    res.axis_spectral_radius = cl.axis_spectral_radius()
    res.stability = cl.check()
    return res


def reported_figures(res: SixDofResult, diagnostics: Mapping[str, Mapping[str, str]]) -> None:
    """The figures the graph's nodes report in their last /diagnostics, into `res`:
    condition_number_max (the largest of the plant's, the controller's and the
    estimator's: REPORTING), table_nodes (the plant's) and the controller's safe outputs."""

    def number(node: str, key: str) -> float:
        try:
            return float(diagnostics.get(node, {}).get(key, "nan"))
        except ValueError:
            return math.nan

    known = [c for n in REPORTING if math.isfinite(c := number(n, "condition_number_max"))]
    res.condition_number_max = max(known) if known else math.nan
    nodes = number("plant", "table_nodes")
    res.table_nodes = int(nodes) if math.isfinite(nodes) else 0
    safe = number("controller", "safe_outputs")
    res.safe_outputs = int(safe) if math.isfinite(safe) else 0


def node_diagnostics(path: str | Path) -> dict[str, dict[str, str]]:
    """The bag's last /diagnostics per node (its status name without the prefix)."""
    if DIAGNOSTICS not in bag.bag_info(path).topics:
        return {}
    return {
        name.rsplit(":", 1)[-1].strip().lstrip("/"): kv
        for name, kv in last_diagnostics(path).items()
    }


def load_dof6(
    path: str | Path, name: str | None = None, duration_s: float | None = None
) -> SixDofRun:
    """The 6-DOF run of a bag (BagReadError: not a 6-DOF bag; IncompleteBagError: steps
    missing, named per topic; `duration_s`: the run's length, else the bag's record)."""
    path = Path(path)
    record, n = run_record(path, duration_s)
    values = _values(record)
    real_time = is_real_time(record)
    s, gaps = steps_and_gaps(path, n, fill=real_time)
    res = _result(values, s, n, real_time)
    diag = node_diagnostics(path)
    reported_figures(res, diag)
    estimated = np.asarray(s[SIXDOF_ESTIMATE]["estimated"], dtype=bool)
    estimated = estimated[0] if len(estimated) else np.zeros(5, dtype=bool)
    run = SixDofRun(path, name or path.name, record, res, estimated, diag)
    run.step_gaps = gaps
    counts = {t: i.count for t, i in bag.bag_info(path).topics.items()}
    run.recording = sent_and_recorded(diag, counts)
    return run


def sent_counts(diagnostics: Mapping[str, Mapping[str, str]]) -> dict[str, int]:
    """Per loop topic the messages its node sent: `sent:<topic>` of the nodes' last
    /diagnostics (msbs_graph.loop_node; a node's final report counts all it sent)."""
    out: dict[str, int] = {}
    for kv in diagnostics.values():
        for key, value in kv.items():
            topic = key[len("sent:") :]
            if key.startswith("sent:") and topic in SIXDOF_LOOP_TOPICS:
                try:
                    out[topic] = out.get(topic, 0) + int(value)
                except ValueError:
                    continue
    return out


def sent_and_recorded(
    diagnostics: Mapping[str, Mapping[str, str]], counts: Mapping[str, int]
) -> dict[str, dict[str, int | None]]:
    """Per loop topic: `sent` (sent_counts; None when no node reported it), `recorded`
    (the bag's messages, `counts`) and `lacking` (sent - recorded when more were sent,
    else 0; None when not known): what the bag lacks against what the nodes sent."""
    sent = sent_counts(diagnostics)
    out: dict[str, dict[str, int | None]] = {}
    for t in SIXDOF_LOOP_TOPICS:
        got, s = int(counts.get(t, 0)), sent.get(t)
        out[t] = {"sent": s, "recorded": got, "lacking": None if s is None else max(s - got, 0)}
    return out


def coil_table(res: SixDofResult) -> list[dict[str, object]]:
    """Each coil's commanded voltage over the whole run: rms, peak and the share at the
    chopper limit (msbs.analysis.metrics.effort, the figures of `msbs sim`)."""
    u_max, dt = _num(res.settings["u_max"]), _num(res.settings["control_period"])
    out: list[dict[str, object]] = []
    for c in range(res.voltages.shape[1]):
        e = metrics.effort(res.voltages[:, c], u_max, dt)
        out.append(
            {
                "coil": c,
                "voltage_rms_V": e["voltage_rms_V"],
                "voltage_max_V": e["voltage_peak_V"],
                "saturated_fraction": e["saturated_fraction"],
            }
        )
    return out


def wrench_table(res: SixDofResult, estimated: np.ndarray) -> dict[str, dict[str, object]]:
    """Per axis the estimator's wrench over the whole run (f along -x, F_y, F_z [N],
    M_pitch, M_yaw [N m], as the loads are named): whether the axis is estimated, the
    final and the largest estimate, the largest true load and the estimate's rms error."""
    out: dict[str, dict[str, object]] = {}
    for j, axis in enumerate(AXES):
        f, load = res.estimates[:, j], res.loads[:, j]
        e = f - load
        out[axis] = {
            "estimated": bool(estimated[j]),
            "unit": "N" if j < 3 else "N m",
            "final": float(f[-1]) if f.size else None,
            "peak_abs": float(np.abs(f).max()) if f.size else None,
            "load_peak_abs": float(np.abs(load).max()) if load.size else None,
            "error_rms": float(math.sqrt(float(np.mean(e * e)))) if e.size else None,
        }
    return out


def roll_row(res: SixDofResult) -> dict[str, object]:
    """Roll (free, no target) as an axis row: swing, largest and rms angle from 0 after
    the first second [mrad] (msbs.analysis.metrics.compute, as every axis)."""
    m = metrics.compute(res.t, res.roll, 0.0, np.zeros_like(res.roll), None)
    return {
        "swing_mrad": m["swing_mm"],
        "max_dev_mrad": m["max_dev_mm"],
        "rms_dev_mrad": m["rms_dev_mm"],
        "controlled": False,
    }


def report_metrics(run: SixDofRun) -> dict[str, object]:
    """The bag's figures: `msbs sim --dof 6 --json`'s keys (SixDofResult.metrics, the
    check and why the rod was lost) and the case, plus `coils`, `wrench`, `roll_axis`,
    the bag's steps, `recording` (sent_and_recorded) and, in real time, `step_gaps`."""
    res, rec = run.result, run.record
    out: dict[str, object] = {k: rec.get(k) for k in ("preset", "scenario", "controller")}
    out.update(duration_s=rec.get("duration_s"), dof=6, mode=rec.get("mode"))
    out.update(res.metrics())
    out.update(stability_check=res.stability, lost=res.lost(), steps=len(res.t))
    out["coils"] = coil_table(res)
    out["wrench"] = wrench_table(res, run.estimated)
    out["roll_axis"] = roll_row(res)
    out["recording"] = run.recording
    if is_real_time(rec):
        out["step_gaps"] = run.step_gaps
    return out
