"""Runs read back from bags: aligned arrays, the shared metrics, the run's verdict
(`bag_verdict`: msbs_report.verdict on what the bag holds), and the paper's plots.

A run is indexed by control step k (PlantState.step), so a lockstep bag lines up sample
for sample with `msbs sim`; time is k * T_s with the nominal T_s (the stored
control_period, else its default), never the stamps: a real-time bag's stamps are wall
clock, and a loaded machine stretches them (a 3 s run read as 3.31 s before).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import msbs_bag as bag
from msbs.analysis import metrics
from msbs.params import DEFAULT_PRESET, PLANT_PARAMS
from msbs_bag import meta as bag_meta
from msbs_report import verdict

if TYPE_CHECKING:  # for the annotation only: the simulator pulls in every core
    from msbs.loop.simulator import SimResult

STATE = "/msbs/plant/state"
ESTIMATE = "/msbs/estimator/disturbance"
COMMAND = "/msbs/controller/command"
CURRENT = "/msbs/coil/current"
POSITION = "/msbs/ccd/position"
CLOCK = "/clock"
# The loop topics and the field holding the control step k each message belongs to.
STEP_FIELDS = {
    STATE: "step",
    CURRENT: "sample_index",
    POSITION: "sample_index",
    COMMAND: "sample_index",
    ESTIMATE: "sample_index",
}
# Published for every step in either mode (a gap is a loss); the others only in lockstep,
# since in real time the CCD skips the samples it was too busy to take (counted by the
# node) and the controller and estimator answer only the samples they received.
EVERY_STEP = (STATE, CURRENT)
WRENCH = "/msbs/balance/wrench"  # msbs_balance.balance_node.WRENCH (no rclpy import here)
SAFETY = "/msbs/safety"  # msbs_graph.safety.SAFETY: the e-stop latch (SafetyState)
DIAGNOSTICS = "/diagnostics"  # recorded only when asked for (the recorder takes /msbs/*)
# Written beside the bag by msbs run (msbs_bringup.run_graph.RUN_FILE): the nodes' final
# /diagnostics and the processes lost, which the bag does not hold.
RUN_FILE = "msbs-run.json"
# Without any report of the plant: this many steps in a row at exactly 0 V after the coil
# was first driven is read as the safe policy's or an e-stop's 0 V (a controller's output
# is never exactly 0.0 for 10 ms; msbs.runtime.coil_guard holds 0 V until a re-arm).
SAFE_ZERO_STEPS = 20


class IncompleteBagError(bag.BagReadError):
    """A bag whose loop topics do not cover every step of the run; the message names
    each topic, how many steps it holds and which are missing."""


@dataclass
class Run:
    """One run's series as read from its bag, and the metrics computed from them."""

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
    dt: float = float(PLANT_PARAMS["control_period"].default_for(DEFAULT_PRESET))
    u_max: float = float(PLANT_PARAMS["u_max"].default_for(DEFAULT_PRESET))
    steps: np.ndarray | None = None  # the control steps the bag holds (None: 0..n-1)
    meta: dict[str, object] = field(default_factory=dict)  # bag_meta.read()
    # Balance readings, if recorded: the true f_d at each reading's stamp, the reading.
    balance: tuple[np.ndarray, np.ndarray] | None = None
    gaps: list[str] = field(default_factory=list)  # steps missing (allow_incomplete only)
    notes: list[str] = field(default_factory=list)  # a real-time bag's skipped samples
    lockstep: bool = False  # the bag holds the plant's /clock
    # The nodes' last /diagnostics (status name -> key -> value): from RUN_FILE, else
    # from the bag's /diagnostics if recorded, else empty.
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)
    diagnostics_from: str = ""  # where `diagnostics` came from ("" none)
    run_record: dict[str, object] = field(default_factory=dict)  # RUN_FILE, if any
    # /msbs/safety: the first latched e-stop's reason ("" for a latch without one), or
    # None when the bag holds no latched state.
    estop_reason: str | None = None

    def metrics(self) -> dict[str, object]:
        """The shared metrics (msbs.analysis.metrics) and the run's verdicts."""
        # As `msbs sim`: the estimate error counts only where the estimate is used.
        f_hat = self.f_hat if self.compensating else None
        out = metrics.compute(
            self.t,
            self.x,
            self.target,
            self.f_d,
            f_hat,
            voltage=self.voltage,
            u_max=self.u_max,
            dt=self.dt,
        )
        out["held_in_gap"] = bool(np.all(self.in_gap) and np.all(np.isfinite(self.x)))
        steps = np.arange(len(self.t)) if self.steps is None else self.steps
        planned = bag_meta.number(self.meta, "duration")
        last = round(planned / self.dt) - 1 if planned is not None else None
        out["complete"] = bool(
            len(steps)
            and steps[0] == 0
            and len(steps) == int(steps[-1]) + 1
            and (last is None or int(steps[-1]) >= last)
        )
        out["complete"] = out["complete"] and not self.gaps
        out["sim_s"] = float(len(self.t) * self.dt)
        if self.balance is not None:
            out.update(balance_metrics(*self.balance))
        return out


def balance_metrics(truth: np.ndarray, force: np.ndarray) -> dict[str, object]:
    """The balance readings against the true f_d at the instants they are stamped with."""
    if len(force) == 0:
        return {"balance_readings": 0}
    e = force - truth
    return {
        "balance_readings": len(force),
        "balance_rms_err_N": float(np.sqrt(np.mean(e * e))),
        "balance_peak_err_N": float(np.max(np.abs(e))),
        "balance_mean_err_N": float(np.mean(e)),
    }


def _balance(
    series: dict, state_stamps: np.ndarray, f_d: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """(true f_d, reading) per balance reading: the state nearest each reading's stamp."""
    if WRENCH not in series:
        return None
    w = series[WRENCH]
    stamps = w["stamp_ns"].astype(np.int64)
    j = np.clip(np.searchsorted(state_stamps, stamps), 1, len(state_stamps) - 1)
    j -= (stamps - state_stamps[j - 1]) < (state_stamps[j] - stamps)
    return f_d[j], np.asarray(w["wrench.force.x"], dtype=float)


def _by_step(steps: np.ndarray, index: np.ndarray, values: np.ndarray) -> np.ndarray:
    """values re-indexed to `steps` (NaN where a step has no sample)."""
    out = np.full(len(steps), np.nan)
    pos = {int(k): j for j, k in enumerate(index)}
    for j, k in enumerate(steps):
        p = pos.get(int(k))
        if p is not None:
            out[j] = values[p]
    return out


def _ranges(missing: np.ndarray, most: int = 4) -> str:
    """'5610..5999, 6002' for sorted step numbers (the first `most` runs, then '...')."""
    runs: list[str] = []
    start = prev = int(missing[0])
    for k in [int(v) for v in missing[1:]] + [None]:
        if k is not None and k == prev + 1:
            prev = k
            continue
        runs.append(f"{start}..{prev}" if prev > start else str(start))
        if k is not None:
            start = prev = k
    more = len(runs) - most
    return ", ".join(runs[:most]) + (f", ... ({more} more gaps)" if more > 0 else "")


def step_gaps(
    series: dict[str, dict[str, np.ndarray]], expected_steps: int | None = None
) -> tuple[list[str], list[str]]:
    """(problems, notes): per loop topic that does not hold every step 0..N-1, a line
    naming it, how many steps it holds and the missing ones. N is `expected_steps` (the
    run's duration / T_s) or else one past the last step any loop topic holds.

    A lockstep bag (it holds the plant's /clock) must be complete on every loop topic it
    holds; a real-time one on the plant's state and current, and its other topics' gaps
    are notes (the nodes count the samples they skip)."""
    lockstep = CLOCK in series and len(series[CLOCK]["log_time_ns"]) > 0
    held = {t: np.unique(series[t][f]) for t, f in STEP_FIELDS.items() if t in series}
    n = max([int(k[-1]) + 1 for k in held.values() if len(k)] + [expected_steps or 0])
    problems: list[str] = []
    notes: list[str] = []
    if n == 0:
        return problems, notes  # nothing of the loop at all: load_run says so
    for topic in STEP_FIELDS:
        if topic not in held:
            if topic in EVERY_STEP or (lockstep and topic != ESTIMATE):
                problems.append(f"{topic}: no messages (expected steps 0..{n - 1})")
            continue
        missing = np.setdiff1d(np.arange(n), held[topic].astype(np.int64), assume_unique=True)
        if missing.size == 0:
            continue
        line = (
            f"{topic}: {n - missing.size} of {n} steps, missing {missing.size}: {_ranges(missing)}"
        )
        (problems if lockstep or topic in EVERY_STEP else notes).append(line)
    return problems, notes


def incomplete_text(path: str | Path, problems: list[str]) -> str:
    """The refusal of an incomplete bag: the bag, then one line per topic."""
    return (
        f"bag {path}: incomplete, its metrics would cover part of the run only:\n  "
        + "\n  ".join(problems)
    )


def run_names(paths: list[str | Path]) -> list[str]:
    """A distinct name per bag for the table: the folder name, with as many parent
    folders as it takes to tell bags apart (a/run and b/run stay two rows)."""
    parts = [Path(p).resolve().parts for p in paths]
    distinct = set(parts)
    depth = 1
    while len({q[-depth:] for q in distinct}) < len(distinct) and depth < max(
        len(q) for q in distinct
    ):
        depth += 1
    names = ["/".join(q[-depth:]) for q in parts]
    seen: dict[str, int] = {}
    out = []
    for name in names:  # the same bag given twice: still one row each
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name} ({seen[name]})")
    return out


def load_run(
    path: str | Path,
    name: str | None = None,
    *,
    allow_incomplete: bool = False,
    duration_s: float | None = None,
) -> Run:
    """The run of a bag, refused (IncompleteBagError) when its steps are incomplete
    (`step_gaps`), unless `allow_incomplete`: then the Run carries the gaps. A
    `duration_s` (the run's simulated duration) also catches a bag that ends early."""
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
    dt = bag_meta.number(meta, "control_period") or Run.dt
    u_max = bag_meta.number(meta, "u_max") or Run.u_max
    if duration_s is None:
        duration_s = bag_meta.number(meta, "duration")
    gaps, notes = step_gaps(series, None if duration_s is None else round(duration_s / dt))
    if gaps and not allow_incomplete:
        raise IncompleteBagError(incomplete_text(path, gaps))
    t = steps.astype(float) * dt  # the plant's step 0 is t = 0, as in `msbs sim`
    target, f_hat, compensating = _controller_side(series, steps)
    voltage = metrics.applied_voltage(
        steps, st["voltage"][order], _last_voltage(series, steps, u_max)
    )
    if np.all(np.isnan(target)):
        raise bag.BagReadError(f"bag {path}: no controller target in {COMMAND}")
    record = read_run_record(path)
    diag, diag_from = _diagnostics(path, series, record)
    return Run(
        name or path.name,
        t,
        st["position"][order],
        _fill(target),
        st["disturbance"][order],
        None if f_hat is None else _fill(f_hat),
        st["current"][order],
        voltage,
        st["in_gap"][order],
        compensating,
        dt,
        u_max,
        steps,
        meta,
        balance=_balance(series, st["stamp_ns"][order].astype(np.int64), st["disturbance"][order]),
        gaps=gaps,
        notes=notes,
        lockstep=CLOCK in series and len(series[CLOCK]["log_time_ns"]) > 0,
        diagnostics=diag,
        diagnostics_from=diag_from,
        run_record=record,
        estop_reason=_estop_reason(series),
    )


def _controller_side(
    series: Mapping[str, Mapping[str, np.ndarray]], steps: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """By step: the controller's target (NaN where no command), the estimate (None
    without any), and whether the controller compensated at any step."""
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
    return target, f_hat, compensating


def _last_voltage(
    series: Mapping[str, Mapping[str, np.ndarray]], steps: np.ndarray, u_max: float
) -> float:
    """The voltage of the last period: the last command's, clipped to u_max (PlantState
    k holds period k-1's), NaN without one."""
    if COMMAND in series and len(series[COMMAND]["sample_index"]):
        cmd = series[COMMAND]
        at = np.flatnonzero(cmd["sample_index"] == steps[-1])
        if at.size:
            return float(np.clip(cmd["voltage"][at[-1]], -u_max, u_max))
    return np.nan


def _diagnostics(
    path: Path, series: Mapping[str, object], record: Mapping[str, object]
) -> tuple[dict[str, dict[str, str]], str]:
    """The nodes' last /diagnostics (name -> key -> value) and where they are from: the
    run's record as msbs run wrote it (RUN_FILE), else the bag's DIAGNOSTICS topic."""
    stored = record.get("nodes")
    if isinstance(stored, dict) and stored:
        return stored, RUN_FILE
    if DIAGNOSTICS in series:
        return last_diagnostics(path), DIAGNOSTICS
    return {}, ""


def _estop_reason(series: Mapping[str, Mapping[str, np.ndarray]]) -> str | None:
    """Why the plant side latched its e-stop, the first time it did; None if it never did."""
    if SAFETY in series and np.any(series[SAFETY]["estopped"]):
        latched = np.flatnonzero(series[SAFETY]["estopped"])
        return str(series[SAFETY]["reason"][int(latched[0])])
    return None


def read_run_record(path: str | Path) -> dict[str, object]:
    """RUN_FILE beside the bag (what msbs run knew at the end), or {} if there is none
    or it cannot be read (the verdict then stands on the bag alone)."""
    try:
        data = json.loads((Path(path) / RUN_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def last_diagnostics(path: str | Path) -> dict[str, dict[str, str]]:
    """Each /diagnostics status name's last report (key -> value) in the bag."""
    store = bag.typestore()
    out: dict[str, dict[str, str]] = {}
    for _topic, msgtype, _t, raw in bag.read_messages(path, {DIAGNOSTICS}):
        msg: Any = store.deserialize_cdr(raw, msgtype)  # a diagnostic_msgs DiagnosticArray
        for st in msg.status:
            out[st.name] = {kv.key: kv.value for kv in st.values}
    return out


def zero_voltage_steps(voltage: np.ndarray, least: int = SAFE_ZERO_STEPS) -> tuple[int, int]:
    """(steps, first step) of the runs of at least `least` steps at exactly 0 V after the
    coil was first driven ((0, -1) if none): the safe policy's mark in a bag without
    the plant's reports."""
    u = np.asarray(voltage, dtype=float)
    driven = np.flatnonzero(np.isfinite(u) & (u != 0.0))
    if driven.size == 0:
        return 0, -1
    zero = np.zeros(len(u) + 2, dtype=np.int8)
    zero[1:-1] = u == 0.0
    zero[1 : int(driven[0]) + 1] = 0  # before the first command: the plant is idle
    edges = np.diff(zero)
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    long = (ends - starts) >= least
    if not np.any(long):
        return 0, -1
    return int(np.sum((ends - starts)[long])), int(starts[long][0])


def bag_verdict(run: Run, late_limit_pct: float) -> dict[str, object]:
    """The run's verdict (msbs_report.verdict.judge) from what its bag holds: the states'
    in_gap, the nodes' last /diagnostics (RUN_FILE beside the bag, else the bag's
    /diagnostics) and the processes msbs run lost (RUN_FILE); without any report of the
    plant, /msbs/safety's latch and the coil's voltage stand in for it (`notes` says so).
    `late_limit_pct` applies to a real-time bag only, as in `msbs run`."""
    steps = np.arange(len(run.t)) if run.steps is None else run.steps
    out_of_gap = np.flatnonzero(~np.asarray(run.in_gap, dtype=bool) | ~np.isfinite(run.x))
    mode = run.run_record.get("mode") or ("lockstep" if run.lockstep else "real time")
    nodes = dict(run.diagnostics)
    notes: list[str] = []
    if verdict.plant_report(nodes) is None:
        zero, at = zero_voltage_steps(run.voltage)
        nodes["plant"] = {
            "estopped": str(run.estop_reason is not None),
            "estop_reason": run.estop_reason or "",
            "safe_steps": str(zero),
        }
        notes.append(
            "no /diagnostics of the plant in the bag or beside it: the verdict stands on its "
            "states (in_gap, the coil at 0 V"
            + (f" from step {int(steps[at])}" if at >= 0 else "")
            + ") and /msbs/safety; late commands are not known"
        )
    summary = {
        "mode": mode,
        "held_in_gap": out_of_gap.size == 0,
        "left_gap_at_step": int(steps[out_of_gap[0]]) if out_of_gap.size else None,
        "dt": run.dt,
        "nodes": nodes,
        "lost_nodes": run.run_record.get("lost_nodes") or [],
    }
    limit = None if mode == "lockstep" else late_limit_pct
    failures = verdict.judge(summary, 100.0 if limit is None else limit)
    out = verdict.verdict_record(failures, limit)
    out["from"] = run.diagnostics_from or "the bag's states"
    out["notes"] = notes
    return out


def _fill(a: np.ndarray) -> np.ndarray:
    """Hold the last value over steps without a sample (the controller's ZOH view)."""
    out = a.copy()
    good = np.flatnonzero(~np.isnan(out))
    if good.size == 0:
        return out
    idx = np.maximum.accumulate(np.where(~np.isnan(out), np.arange(len(out)), good[0]))
    return out[idx]


def write_metrics(
    runs: list[Run], out: Path, verdicts: Mapping[str, dict[str, object]] | None = None
) -> dict[str, dict[str, object]]:
    """Write every run's metrics (and, for an incomplete bag, its missing steps; its
    `verdict` when given, by run name) to out/metrics.json; the table written."""
    table = {r.name: r.metrics() for r in runs}
    for r in runs:
        if r.gaps:  # read with allow_incomplete: the figures cover part of the run only
            table[r.name].update(complete=False, missing_steps=r.gaps)
        if verdicts and r.name in verdicts:
            table[r.name]["verdict"] = verdicts[r.name]
    (out / "metrics.json").write_text(json.dumps(table, indent=2) + "\n")
    return table


TABLE_COLUMNS = (
    "swing_mm",
    "max_dev_mm",
    "rms_dev_mm",
    "estimate_error_rms_N",
    "voltage_rms_V",
    "voltage_peak_V",
    "saturated_fraction",
    "voltage_rms_above_50Hz_V",
    "held_in_gap",
    "complete",
)


def format_table(table: dict[str, dict[str, object]]) -> str:
    """One row per run, one column per TABLE_COLUMNS metric (and the balance's error
    when a run has balance readings); a run with steps missing is flagged."""
    cols: tuple[str, ...] = TABLE_COLUMNS
    if any("balance_rms_err_N" in m for m in table.values()):
        cols += ("balance_rms_err_N",)
    width = max([len(n) for n in table] + [4])
    w = max(len(c) for c in cols)
    lines = [f"{'run':<{width}}  " + "  ".join(f"{c:>{w}}" for c in cols)]
    for name, m in table.items():
        cells = [_cell(m.get(c)) for c in cols]
        flag = "  INCOMPLETE: steps missing" if m.get("complete") is False else ""
        lines.append(f"{name:<{width}}  " + "  ".join(f"{c:>{w}}" for c in cells) + flag)
    return "\n".join(lines)


def _cell(v: object) -> str:
    """A table cell: floats to 3 decimals, a metric without data "n/a" (never None)."""
    if v is None:
        return "n/a"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def format_meta(run: Run) -> str:
    """What produced the run's bag: version, command and every node's parameters."""
    m = run.meta
    if not m:
        return (
            f"produced by: {run.name}: the bag stores no parameters (not recorded by "
            "msbs run --bag)"
        )
    version, command = m.get("version"), m.get("command")  # None: not stored, never "None"
    lines = [
        f"produced by: {run.name}: msbs {version or '(version not stored)'}; "
        f"{command or '(command not stored)'}"
    ]
    for node, params in bag_meta.parameters(m).items():
        lines.append(f"  {node}: " + " ".join(f"{k}={v}" for k, v in params.items()))
    return "\n".join(lines)


def from_sim(res: SimResult, name: str) -> Run:
    """A `simulator.SimResult` as a Run, for the same plots and table as a bag."""
    s: Mapping[str, Any] = res.settings  # the ParamSpec values by name
    n = len(res.t)
    return Run(
        name,
        np.asarray(res.t),
        np.asarray(res.x),
        np.full(n, float(s["target"])),
        np.asarray(res.f_d),
        np.asarray(res.f_hat, dtype=float),
        np.asarray(res.current),
        np.asarray(res.voltage),
        np.ones(n, dtype=bool),
        s["compensation"] != "none",
        float(s["control_period"]),
        float(s["u_max"]),
        meta={"parameters": {"sim": s}},
    )
