"""The demo's 6-DOF table (issue 24, item 6): the rod held in x, y, z, pitch and yaw by the
ten coils (docs/model-6dof.md), its cases run offline through the pure library, one short
case on the 6-DOF lockstep ROS graph checked against them.

Every case but the graph's is `settings_6dof` + `simulate_6dof` (msbs.sixdof.simulator),
what `msbs sim --dof 6` runs: the 6-DOF lockstep graph costs ~14 s of wall per simulated
second here, too slow for the demo's 10 s cases, and equals the offline loop sample for
sample (tests/graph/test_run_dof6.py). The cases (CASES_6DOF): the paper-sim square and
random x-loads (the one-axis scenarios' f_d, msbs.plant.disturbance.SCENARIOS) with DFCF
and PID, the y-step, the pitching-moment step, an aero load on every axis the wind loads
(drag, side force, lift, pitching moment) and the rig lift-off (`liftoff`: the seed's
Figure 10, then the 0.098 N x step). Each row: every axis's swing (the x-load rows) or
largest deviation (the others) after the first second, the peak coil voltage against
u_max, K's largest condition number, whether the rod was held; the x-load rows also the
one-axis `msbs sim` swing of the same scenario and controller (msbs.loop.simulator) and
their ratio, against the issue's target: the x swing within TARGET (10 %) of the one-axis.

The graph case (GRAPH_CASE): `msbs run --dof 6 --lockstep --bag` of 1.2 s, its bag read
back as `msbs report` reads it (msbs_report.report_dof6.load_dof6, report_metrics), every
figure compared with the offline run's (`graph_row`).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, cast

from msbs.loop.simulator import settings, simulate
from msbs.params import parse_assignment
from msbs.sixdof.controller import AXES
from msbs.sixdof.simulator import SixDofResult, settings_6dof, simulate_6dof
from msbs_report.report_dof6 import coil_table, load_dof6, report_metrics

__all__ = [
    "CAPTION_6DOF",
    "CASES_6DOF",
    "GRAPH_CASE",
    "TARGET",
    "Case6",
    "GraphRun",
    "Outcome",
    "figures_6dof",
    "graph_row",
    "one_axis_swing",
    "rows_6dof",
    "run_6dof",
    "run_cases",
    "table_6dof",
    "values_of",
    "write_6dof",
]

# The issue's target: the 6-DOF x swing within 10 % of the one-axis loop's.
TARGET = 0.10
_T = 10.0  # as the one-axis cases (demo_cmd.PAPER_FIGURE_S): swings compare over one length

# The aero load on the axes the wind loads: the one-axis aero drag (0.3 N mean, 0.5 s
# ramp, 0.05 N rms buffet) on x, a 0.05 N side force and a 0.1 N lift with the same
# profile (their buffet is the shared aero_buffet), and the pitch-step's 1 mN m pitching
# moment as a step: the aero profile's buffet is in the shared aero_buffet's unit, so on a
# moment it would be 0.05 N m rms, 50 times the mean.
AERO = (
    "disturbance=aero",
    "disturbance_amplitude=0.3",
    "load_y=aero",
    "load_y_amplitude=0.05",
    "load_z=aero",
    "load_z_amplitude=0.1",
    "load_pitch=step",
    "load_pitch_amplitude=0.001",
)
# The one-axis random x-load (SCENARIOS["random"]) on the 6-DOF square scenario: the
# 6-DOF loop has no scenario of that name, and its square is the one-axis square's f_d.
RANDOM = ("disturbance=random", "disturbance_amplitude=0.4")


@dataclass(frozen=True)
class Case6:
    """One 6-DOF case: its name, settings_6dof's preset, scenario, controller and --set
    values, simulated seconds, the table's metric (swing or max_dev) and the one-axis
    scenario it is compared with ("": none)."""

    name: str
    preset: str
    scenario: str
    controller: str
    duration: float
    sets: tuple[str, ...] = ()
    metric: str = "max_dev"
    one_axis: str = ""


CASES_6DOF = (
    Case6("6dof-square-dfcf", "paper-sim", "square", "dfcf", _T, (), "swing", "square"),
    Case6("6dof-square-pid", "paper-sim", "square", "pid", _T, (), "swing", "square"),
    Case6("6dof-random-dfcf", "paper-sim", "square", "dfcf", _T, RANDOM, "swing", "random"),
    Case6("6dof-random-pid", "paper-sim", "square", "pid", _T, RANDOM, "swing", "random"),
    Case6("6dof-y-step", "paper-sim", "y-step", "dfcf", _T),
    Case6("6dof-pitch-step", "paper-sim", "pitch-step", "dfcf", _T),
    Case6("6dof-aero", "paper-sim", "square", "dfcf", _T, AERO),
    Case6("6dof-liftoff", "rig", "liftoff", "dfcf", _T),
)
# The lockstep graph's case: short (~14 s of wall per simulated second).
GRAPH_CASE = Case6("6dof-graph-square-dfcf", "paper-sim", "square", "dfcf", 1.2)


def _overrides(case: Case6) -> dict[str, object]:
    """The case's --set values as settings_6dof's overrides (as `msbs sim --set`)."""
    return dict(parse_assignment(s) for s in case.sets)


def values_of(case: Case6) -> dict[str, object]:
    """Every parameter of the case (settings_6dof), as `msbs sim --dof 6` resolves it."""
    return settings_6dof(case.preset, case.scenario, case.controller, _overrides(case))


def one_axis_swing(case: Case6) -> float:
    """The one-axis `msbs sim` swing [mm] of the case's scenario and controller over its
    duration (msbs.loop.simulator: settings + simulate, as `msbs sim` runs them)."""
    res = simulate(settings(case.preset, case.one_axis, case.controller), case.duration)
    return float(cast(float, res.metrics()["swing_mm"]))


@dataclass
class Outcome:
    """A case's offline run and, for an x-load case, the one-axis swing it compares with."""

    case: Case6
    result: SixDofResult
    metrics: dict[str, object]
    one_axis_mm: float | None
    wall_s: float


def run_cases(cases: tuple[Case6, ...] = CASES_6DOF) -> list[Outcome]:
    """Every case offline (simulate_6dof), with its one-axis swing where it has one."""
    out = []
    for case in cases:
        t0 = time.monotonic()
        res = simulate_6dof(values_of(case), case.duration)
        one = one_axis_swing(case) if case.one_axis else None
        wall = time.monotonic() - t0
        print(f"  {case.name:<22} {case.duration:4.1f} s simulated in {wall:5.1f} s", flush=True)
        out.append(Outcome(case, res, res.metrics(), one, wall))
    return out


def _f(v: object) -> float:
    """A metric as a float (nan for a missing one)."""
    return float(cast(float, v)) if isinstance(v, int | float) else math.nan


def rows_6dof(outcomes: list[Outcome]) -> list[dict[str, object]]:
    """A table row per case: every axis's metric, the peak coil voltage and u_max, K's
    largest condition number, held; the x-load rows' one-axis swing, ratio and verdict."""
    rows: list[dict[str, object]] = []
    for o in outcomes:
        axes = cast(dict[str, dict[str, object]], o.metrics["axes"])
        row: dict[str, object] = {
            "case": o.case.name,
            "preset": o.case.preset,
            "scenario": o.case.scenario,
            "controller": o.case.controller,
            "sets": list(o.case.sets),
            "duration_s": o.case.duration,
            "metric": o.case.metric,
        }
        for j, a in enumerate(AXES):
            unit = "mm" if j < 3 else "mrad"
            row[f"{a}_{unit}"] = _f(axes[a][f"{o.case.metric}_{unit}"])
        peak = max(_f(c["voltage_max_V"]) for c in coil_table(o.result))
        row["voltage_peak_V"] = peak
        row["u_max_V"] = _f(o.result.settings["u_max"])
        row["condition_number_max"] = _f(o.metrics["condition_number_max"])
        row["held"] = bool(o.metrics["held_in_gap"])
        row["one_axis_swing_mm"] = o.one_axis_mm
        ratio = None if o.one_axis_mm is None else _f(row["x_mm"]) / o.one_axis_mm
        row["ratio"] = ratio
        row["target_met"] = None if ratio is None else abs(ratio - 1.0) <= TARGET
        row["note"] = _note(o.metrics)
        rows.append(row)
    return rows


def _note(m: Mapping[str, object]) -> str:
    """The lift-off's own figures (msbs.sixdof.support.liftoff_metrics), where it has them:
    the metric's window (t >= 1 s) holds the lift, so the x step's deviation is said apart."""
    lift = m.get("liftoff")
    if not isinstance(lift, dict):
        return ""
    step = cast(dict[str, object], lift["step_max_dev"])
    return (
        f"lift-off {_f(lift['liftoff_s']):.3f} s, z within 5 % {_f(lift['rise_time_5pct_s']):.3f}"
        f" s after the ramp start, overshoot {_f(lift['overshoot_pct']):.2f} %; after the x "
        f"step: x {_f(step['x_mm']):.3f} mm"
    )


@dataclass
class GraphRun:
    """The graph case's `msbs run --dof 6 --lockstep --bag`, as a process."""

    bag: Path
    proc: subprocess.Popen[str]
    out: IO[str]
    t0: float

    @classmethod
    def start(cls, bag: Path, case: Case6 = GRAPH_CASE) -> GraphRun:
        """Start the run (output to a file: it never blocks on a pipe)."""
        cmd = [sys.executable, "-m", "msbs_bringup.cli", "run", "--dof", "6", "--lockstep"]
        cmd += ["--preset", case.preset, "--scenario", case.scenario]
        cmd += ["--controller", case.controller, "--duration", f"{case.duration:g}"]
        cmd += ["--bag", str(bag), "--timeout", f"{60.0 + 120.0 * case.duration:g}"]
        for s in case.sets:
            cmd += ["--set", s]
        out = tempfile.TemporaryFile("w+")  # closed in finish or stop
        proc = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True
        )
        return cls(bag, proc, out, time.monotonic())

    def finish(self) -> float:
        """Wait for the run; its wall seconds, or RuntimeError with its output."""
        code = self.proc.wait()
        self.out.seek(0)
        text = self.out.read()
        if code != 0:
            raise RuntimeError(f"6-DOF graph case failed (exit {code}):\n{text[-4000:]}")
        return time.monotonic() - self.t0

    def stop(self) -> None:
        """Interrupt the run if it is still going, and wait."""
        if self.proc.poll() is None:
            self.proc.send_signal(2)  # SIGINT: it stops its nodes as on Ctrl-C
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.out.close()


# What a run reports of its own, not of the loop (msbs_bringup.run_dof6's docstring): timing,
# and table_nodes (the graph's plant's K table alone; the offline loop shares one table
# between the plant and the controller, so its cells are the union of theirs).
_OWN = {"wall_s", "cpu_s", "real_time_factor", "real_time_factor_cpu", "table_nodes"}
# Figures the graph reports rounded or computed from other states (report_dof6's docstring).
_CLOSE = {"condition_number_max": 1e-5}


def _differ(graph: object, offline: object, key: str) -> list[str]:
    """The keys (dotted) where the graph's figure differs from the offline one."""
    if isinstance(graph, dict) and isinstance(offline, dict):
        out = []
        for k in sorted(set(graph) | set(offline)):
            if k not in _OWN:
                out += _differ(graph.get(k), offline.get(k), f"{key}.{k}".lstrip("."))
        return out
    if isinstance(graph, float) and isinstance(offline, float):
        rel = _CLOSE.get(key, 0.0)
        if key == "roll.rate_max_rad_s":  # e . omega against e . L / J_xx: equal to rounding
            rel = 1e-9
        return [] if math.isclose(graph, offline, rel_tol=rel) or graph == offline else [key]
    return [] if graph == offline else [key]


def graph_row(bag: Path, case: Case6 = GRAPH_CASE, wall_s: float = 0.0) -> dict[str, object]:
    """The graph case's row: its bag's `msbs report` figures (report_metrics) against the
    offline run's (SixDofResult.metrics and the coil table), equal or which differ."""
    run = load_dof6(bag, case.name, case.duration)
    graph = report_metrics(run)
    res = simulate_6dof(values_of(case), case.duration)
    offline = res.metrics()
    compared = {k: graph.get(k) for k in offline}
    differ = _differ(compared, offline, "")
    differ += [] if graph["coils"] == coil_table(res) else ["coils"]
    axes = cast(dict[str, dict[str, object]], graph["axes"])
    return {
        "case": case.name,
        "duration_s": case.duration,
        "steps": graph["steps"],
        "x_swing_mm": axes["x"]["swing_mm"],
        "compared": len(offline) + 1,
        "equal": not differ,
        "differ": differ,
        "wall_s": wall_s,
    }


def _num(v: object, fmt: str = ".2f") -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def _yes(v: object) -> str:
    return "" if v is None else ("yes" if v else "no")


def table_6dof(rows: list[dict[str, object]], graph: dict[str, object] | None) -> str:
    """The rows (and the graph's row) as a Markdown table."""
    lines = [
        "| case | simulated | metric | x [mm] | y [mm] | z [mm] | pitch [mrad] | yaw [mrad] "
        "| peak coil [V] | of u_max | cond(K) max | held | one-axis swing [mm] | 6-DOF / "
        "one-axis | within 10 % | note |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        axes = " | ".join(
            _num(r[f"{a}_{'mm' if j < 3 else 'mrad'}"], ".3f") for j, a in enumerate(AXES)
        )
        share = _f(r["voltage_peak_V"]) / _f(r["u_max_V"])
        lines.append(
            f"| {r['case']} | {_f(r['duration_s']):g} s | {r['metric']} | {axes} "
            f"| {_num(r['voltage_peak_V'])} | {100 * share:.1f} % of {_f(r['u_max_V']):g} V "
            f"| {_num(r['condition_number_max'])} | {_yes(r['held'])} "
            f"| {_num(r['one_axis_swing_mm'])} | {_num(r['ratio'], '.3f')} "
            f"| {_yes(r['target_met'])} | {r['note']} |"
        )
    if graph is not None:
        differ = cast(list[str], graph["differ"])
        said = "equal" if graph["equal"] else "differ: " + ", ".join(differ)
        lines += [
            "",
            "| graph case | simulated | steps | x swing [mm] | figures compared | msbs report "
            "of the bag vs offline | wall [s] |",
            "|---|---|---|---|---|---|---|",
            f"| {graph['case']} | {_f(graph['duration_s']):g} s | {graph['steps']} "
            f"| {_num(graph['x_swing_mm'], '.4f')} | {graph['compared']} | {said} "
            f"| {_f(graph['wall_s']):.1f} |",
        ]
    return "\n".join(lines)


CAPTION_6DOF = (
    "6 DOF: every case but the graph's offline through the pure library (settings_6dof, "
    "simulate_6dof: `msbs sim --dof 6`), which the lockstep graph equals sample for sample; "
    "metric: swing (max - min) or largest deviation from the target after the first "
    "second; peak coil: the largest |voltage| of the ten coils over the run; cond(K) max: "
    "the allocation matrix's largest condition number over the run; held: never left the "
    "gap, no coil pinned at u_max; one-axis swing: `msbs sim` (the x axis alone) for the "
    f"same scenario, controller and length; within 10 %: |6-DOF / one-axis - 1| <= "
    f"{TARGET:g}. The graph case: `msbs run --dof 6 --lockstep --bag`, its bag's "
    "`msbs report` figures against the offline run's (timing excluded, cond(K) to the 6 "
    "digits the nodes report)."
)


def figures_6dof(outcomes: list[Outcome], out: Path) -> list[Path]:
    """A figure per case (every axis, roll and the ten coil voltages), `6dof_<case>.png`."""
    from msbs_report.plots_dof6 import result_figure_dof6  # matplotlib only when drawing

    made = []
    for o in outcomes:
        c = o.case
        title = (
            f"{c.name}: 6 DOF offline, {c.preset}, {c.scenario}, {c.controller}, {c.duration:g} s"
        )
        if c.sets:  # wrapped: the aero case's eight values overran the figure's width
            title += "\n" + textwrap.fill(", ".join(c.sets), 100)
        made.append(result_figure_dof6(o.result, out / f"{c.name}.png", title))
    return made


def write_6dof(
    out: Path, text: str, rows: list[dict[str, object]], graph: Mapping[str, object] | None
) -> None:
    """summary_6dof.md (the table, its caption) and summary_6dof.json (the rows) in `out`."""
    (out / "summary_6dof.md").write_text(
        "# msbs demo: the 6-DOF loop\n\n" + text + "\n\n" + CAPTION_6DOF + "\n"
    )
    body = {"rows": rows, "graph": dict(graph) if graph is not None else None}
    (out / "summary_6dof.json").write_text(json.dumps(body, indent=2) + "\n")


def run_6dof(out: Path, bags: Path, graph: bool = True) -> str:
    """The demo's 6-DOF part: the graph case started first (it runs beside the offline
    cases), the offline cases, their figures, the graph's row, the table written to `out`;
    the table text (RuntimeError: the graph case failed)."""
    t0 = time.monotonic()
    g = GraphRun.start(bags / GRAPH_CASE.name) if graph else None
    try:
        outcomes = run_cases()
        out.mkdir(parents=True, exist_ok=True)
        made = figures_6dof(outcomes, out)
        row = graph_row(g.bag, GRAPH_CASE, g.finish()) if g is not None else None
    finally:
        if g is not None:
            g.stop()
    rows = rows_6dof(outcomes)
    text = table_6dof(rows, row)
    write_6dof(out, text, rows, row)
    for p in made:
        print(f"figure: {p}")
    print(f"6-DOF table: {out / 'summary_6dof.md'} (and summary_6dof.json)")
    print(f"msbs demo: the 6-DOF part took {time.monotonic() - t0:.0f} s")
    return text
