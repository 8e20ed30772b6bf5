"""The main job: run the ROS graph for the paper's scenarios, record bags, write reports.

Every case is a `msbs run --lockstep` of the graph (the four loop nodes, the balance, the
recorder and the runner's monitor), recorded to bags/<session>/<case>, as long as the
paper's figures (PAPER_FIGURE_S, 10 s); the figures and the comparison table with the
paper's numbers go to --out. Each row of the table says whether it matches the paper, is
better or worse (`paper_verdict`, computed from the row's numbers) and why where it
differs (REASONS: the modelling assumption the sweep of bench/sweep_dfcf_vs_paper.py
found behind it, docs/demo.md).

By default the loop runs composed in one process (`--compose all`, loop_container) and
the balance in another: the same nodes, topics and messages as separate processes,
bit-identical in lockstep (tests/graph/test_compose.py), for about two thirds of the CPU
(docs/demo.md, "Time"), which is what lets 10 s cases fit the old 3-6 s demo's time.
--compose none gives one process per node, as `ros2 run` starts them.

--jobs cases run at once (default 2), each `msbs run` on a DDS domain it claims for
itself: much of a case's wall time is start-up, discovery and the drain at the end, when
its processes wait more than they compute, so the next case's start-up overlaps them.
Lockstep makes each case's result the same however many run beside it.

After the one-axis table, the 6-DOF one (msbs_bringup.demo_dof6; --no-6dof skips it): the
rod held in five axes by the ten coils, its cases offline through the pure library, one
short case on the 6-DOF lockstep graph checked against its offline run.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from msbs.analysis import metrics
from msbs.analysis.metrics import reduction
from msbs.loop.simulator import ALL_PARAMS, settings, simulate
from msbs.loop.stability import spectral_radius
from msbs.params import number, parse_assignment
from msbs_bag import BagError
from msbs_bringup import domain
from msbs_bringup.node_registry import LAYOUTS
from msbs_report.report import Run, load_run

HELP = "paper scenarios on the ROS graph: bags, figures, comparison table"

# How the runs' table and output name each --compose layout.
LAYOUT_TEXT = {
    "none": "separate processes",
    "pairs": "the loop in two processes",
    "all": "the loop composed in one process",
}


@dataclass(frozen=True)
class Case:
    """One demo case: its name, its `msbs run` settings (preset, scenario, controller,
    simulated seconds, --set) and the group of the comparison table it is a row of
    (`compared`, a key of COMPARED; "" for a case that is drawn but not compared)."""

    name: str
    preset: str
    scenario: str
    controller: str
    duration: float
    sets: tuple[str, ...] = ()
    compared: str = ""


# The paper's figures (Figs. 4-9 and 11) span 10 s; so does every case, so that a swing
# (which grows with the run: the PID's is 16.1, 17.9 and 19.5 mm at 3, 6 and 10 s) is
# compared over the paper's length. k_m = 0 of Fig. 8 is the PID run: DFCF with k_m = 0 is
# the PID, and its estimator runs all the same. k_m = 105 V/N is the paper's unstable
# case, run on purpose (allow_unstable).
PAPER_FIGURE_S = 10.0
_T = PAPER_FIGURE_S
CASES = (
    # name, preset, scenario, controller, simulated seconds, --set, compared
    Case("fig4-pid-calm", "paper-sim", "none", "pid", _T),
    Case("square-pid", "paper-sim", "square", "pid", _T, (), "square"),
    Case("square-dfcf", "paper-sim", "square", "dfcf", _T, (), "square"),
    Case("square-leso", "paper-sim", "square", "leso", _T, (), "square"),
    Case("random-pid", "paper-sim", "random", "pid", _T, (), "random"),
    Case("random-dfcf", "paper-sim", "random", "dfcf", _T, (), "random"),
    Case("random-leso", "paper-sim", "random", "leso", _T, (), "random"),
    Case("fig8-km100", "paper-sim", "square", "dfcf", _T, ("k_m=100",), "fig8"),
    Case(
        "fig8-km105", "paper-sim", "square", "dfcf", _T, ("k_m=105", "allow_unstable=true"), "fig8"
    ),
    Case("rig-step-pid", "rig", "step", "pid", _T, (), "rig-step"),
    Case("rig-step-dfcf", "rig", "step", "dfcf", _T, (), "rig-step"),
    Case("rig-step-leso", "rig", "step", "leso", _T, (), "rig-step"),
)


@dataclass(frozen=True)
class Compared:
    """What a group of the table compares: the metric of its rows, and whether each row
    is held against the group's PID, the paper's figure and the oracle (`against_pid`)
    or against the paper's small-signal verdict (Fig. 8)."""

    metric: str
    against_pid: bool


# The table's groups, in its order.
COMPARED = {
    "square": Compared("swing_mm", True),
    "random": Compared("swing_mm", True),
    "rig-step": Compared("max_dev_mm", True),  # the transient deviation, Section 6
    "fig8": Compared("swing_mm", False),
}

# The paper's figures (mm, max - min of x), model page Section 6, by group and controller.
PAPER = {
    "square": {"pid": 22.0, "dfcf": 10.0},
    "random": {"pid": 7.0, "dfcf": 4.0},
    "rig-step": {"pid": 5.63, "dfcf": 4.7},  # transient deviation, Section 6
}
# Fig. 8: the loop still converges at k_m = 100 V/N and diverges at 105 (Section 5).
PAPER_STABLE = {"fig8-km100": True, "fig8-km105": False}

# When a row "matches" the paper: a compensating controller's reduction against its PID
# within MATCH_POINTS percentage points of the paper's (the PIDs differ, so the reduction
# is what compares), a PID's deviation within MATCH_FRACTION of the paper's (the paper
# reads its figures to a millimetre: 22 and 10 mm, 7 and 4 mm), Fig. 8's verdict the same.
MATCH_POINTS = 5.0
MATCH_FRACTION = 0.15

# Why a row differs from the paper, where it does: what the sweep of candidate modelling
# assumptions (bench/sweep_dfcf_vs_paper.py, 10 s runs) found behind it; docs/demo.md has
# the sweep's table. Shown only on a row whose verdict is not "matches".
REASONS = {
    "square-pid": "the PID gains are assumed (the paper gives none; tuned to Fig. 4)",
    "square-dfcf": "the coil's 48 mH is assumed: with L = 0.13 H, k_c = 4 V/A the sweep "
    "gives -52 % (PID 22.2 mm, Fig. 8 divergence at 102 V/N); noise, latency, r0 do not",
    "random-pid": "the load's uniform values and 5 ms hold are assumed (the paper: +-0.4 N)",
    "random-dfcf": "the random load is assumed (5 ms hold); the coil that gives the "
    "square's -55 % (0.13 H) gives -10 % here",
    "rig-step-pid": "the rig's PID gains are assumed (scaled from paper-sim)",
    "rig-step-dfcf": "the rig's k_m = 22 V/N is assumed, 0.88 of full cancellation "
    "(k_c/g = 25 V/N): the paper's -16.5 % is k_m = 3.5 V/N or k_c = 6 V/A here",
    "fig8-km100": "the divergence is where k_m g reaches k_c (docs/model.md, Section 7)",
    "fig8-km105": "the divergence is where k_m g reaches k_c (docs/model.md, Section 7)",
}


EPILOG = "cases (name: preset, scenario, controller, simulated seconds):\n" + "\n".join(
    f"  {c.name:<15} {c.preset}, {c.scenario}, {c.controller}, {c.duration:g} s"
    + "".join(f", {s}" for s in c.sets)
    for c in CASES
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The `msbs demo` options."""
    p.add_argument("--out", default="reports", help="figures and tables")
    p.add_argument("--bags", default="bags", help="parent of the session's bag folder")
    p.add_argument(
        "--only",
        nargs="+",
        metavar="CASE",
        help="run only these cases (names below); the table then has only them",
    )
    p.add_argument(
        "--compose",
        choices=tuple(LAYOUTS),
        default="all",
        help="the loop's layout in every case (msbs run --compose): all, one loop process "
        "(bit-identical to none in lockstep, for about two thirds of its CPU); none, "
        "one process per node as ros2 run starts them",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=2,
        help="cases run at once, each on a DDS domain of its own (1 with "
        "ROS_DOMAIN_ID set: every case would share that domain)",
    )
    p.add_argument(
        "--no-6dof",
        dest="dof6",
        action="store_false",
        help="skip the 6-DOF table (msbs_bringup.demo_dof6: its cases offline, one short "
        "case on the 6-DOF lockstep graph), written after the one-axis one",
    )


def timeout_s(case: Case) -> float:
    """Wall seconds a case may take after its step 0: a lockstep run completes under any
    load, so this only catches a hung one; msbs run's own default (30 + 20 x duration,
    ~300 steps/s) failed a 3 s case under load 47 here with three cases at once (5359 of
    6000 steps at 60 steps/s). 60 + 120 x duration allows 17 steps/s."""
    return 60.0 + 120.0 * case.duration


class Recording:
    """One `msbs run --lockstep` of a case into a bag, as a process; a failure is an
    error, never retried (a lockstep run completes under any load: docs/graph.md)."""

    def __init__(self, case: Case, bag: Path, compose: str = "all") -> None:
        self.case = case
        self.bag = bag
        cmd = [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "run",
            "--lockstep",
            "--compose",
            compose,
            "--preset",
            case.preset,
            "--scenario",
            case.scenario,
            "--controller",
            case.controller,
            "--duration",
            str(case.duration),
            "--bag",
            str(bag),
            "--timeout",
            f"{timeout_s(case):g}",
        ]
        for s in case.sets:
            cmd += ["--set", s]
        # Output to files, not pipes: a run's output never blocks it while others run.
        self.out = tempfile.TemporaryFile("w+")
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(
            cmd, stdout=self.out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True
        )

    def finish(self) -> None:
        """After the process ended: raise RuntimeError with its output if it failed,
        else print the case's line."""
        self.out.seek(0)
        text = self.out.read()
        self.out.close()
        code = self.proc.returncode
        if code != 0:
            raise RuntimeError(
                f"case {self.case.name} failed (exit {code}):\n{text[-4000:]}".rstrip()
            )
        print(
            f"  {self.case.name:<18} {self.case.duration:4.1f} s simulated in "
            f"{time.monotonic() - self.t0:5.1f} s -> {self.bag}",
            flush=True,
        )

    def stop(self) -> None:
        """Interrupt a run still going (it stops its nodes as on Ctrl-C) and wait."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.out.close()


def record_all(cases: list[Case], session: Path, jobs: int, compose: str = "all") -> dict[str, Run]:
    """Record every case, `jobs` at once, in case order; the runs by case name. A failed
    case (or a bag short of any step) stops the others and raises."""
    runs: dict[str, Run] = {}
    todo = list(cases)
    going: list[Recording] = []
    # SIGTERM (a supervisor, `kill`) stops the runs going as Ctrl-C does: without this
    # the demo died at once and left its cases' graphs running, orphaned.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        while todo or going:
            while todo and len(going) < jobs:
                case = todo.pop(0)
                going.append(Recording(case, session / case.name, compose))
            done = [r for r in going if r.proc.poll() is not None]
            if not done:
                time.sleep(0.1)
                continue
            for r in done:
                going.remove(r)
                r.finish()
                # A bag short of any step of the case is refused, not reported on part of it.
                runs[r.case.name] = load_run(r.bag, r.case.name, duration_s=r.case.duration)
    finally:
        for r in going:
            r.stop()
        signal.signal(signal.SIGTERM, previous)
    return {c.name: runs[c.name] for c in cases}


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


@dataclass(frozen=True)
class FigureSpec:
    """One of the paper's figures as the demo draws it (plots.figure's arguments)."""

    file: str
    names: tuple[str, ...]  # the cases drawn, in order
    title: str
    metric: str = "swing_mm"  # the table's metric for these cases, given in the legends
    by_km: bool = False  # label the runs by their k_m (Fig. 8), not by case
    # The estimate panels' window [s] (every sample), where the load changes too fast to
    # read over the whole run (Fig. 9's value every 5 ms); None: the whole run.
    detail: tuple[float, float] | None = None


FIGURES = (
    FigureSpec(
        "fig4_pid_position.png",
        ("fig4-pid-calm", "square-pid"),
        "Fig. 4: PID without and with the 0.3 N square load",
    ),
    FigureSpec(
        "fig5_td_estimate.png",
        ("square-dfcf",),
        "Fig. 5: TD disturbance estimate (DFCF), 0.3 N / 2 s square",
    ),
    FigureSpec(
        "fig7_square_position.png",
        ("square-pid", "square-dfcf", "square-leso"),
        "Fig. 7: 0.3 N / 2 s square load, PID, DFCF (paper) and LESO",
    ),
    FigureSpec(
        "fig8_km_estimates.png",
        ("square-pid", "square-dfcf", "fig8-km100", "fig8-km105"),
        "Fig. 8: DFCF against k_m, square load (k_m = 0: the PID, its TD estimate unused)",
        by_km=True,
    ),
    FigureSpec(
        "fig9_random_position.png",
        ("random-pid", "random-dfcf", "random-leso"),
        "Fig. 9: random load (+-0.4 N, 5 ms hold), PID, DFCF and LESO",
        detail=(4.0, 4.25),
    ),
    FigureSpec(
        "fig11_rig_step_position.png",
        ("rig-step-pid", "rig-step-dfcf", "rig-step-leso"),
        "Section 6 (Fig. 11): rig preset, 0.098 N step, PID, DFCF and LESO",
        metric="max_dev_mm",  # the table's, and the paper's transient deviation
    ),
)


def case_km(case: Case) -> float:
    """The DFCF gain k_m [V/N] the case runs with: 0 for a controller that does not feed
    the estimate back (the PID), else its preset's or its --set value."""
    values = settings(case.preset, case.scenario, case.controller, model_overrides(case))
    return 0.0 if values["compensation"] == "none" else float(cast(float, values["k_m"]))


@dataclass(frozen=True)
class FigureArgs:
    """What plots.case draws for one FigureSpec: the runs and how to label them."""

    runs: list[Run]
    title: str
    metric: str
    labels: dict[str, str]
    all_estimates: bool
    detail: tuple[float, float] | None


def figure_args(spec: FigureSpec, runs: dict[str, Run]) -> FigureArgs | None:
    """plots.case's arguments for `spec` from the runs recorded (None: none of its cases
    ran); the runs' simulated length (PAPER_FIGURE_S for every case) is in the title."""
    cases = {c.name: c for c in CASES}
    rs = [runs[n] for n in spec.names if n in runs]
    if not rs:
        return None
    lengths = sorted({cases[r.name].duration for r in rs})
    length = (
        f"every run {lengths[0]:g} s"
        if len(lengths) == 1
        else ", ".join(f"{r.name} {cases[r.name].duration:g} s" for r in rs)
    )
    labels = {r.name: f"k_m = {case_km(cases[r.name]):g} V/N" for r in rs} if spec.by_km else {}
    return FigureArgs(
        rs,
        f"{spec.title}\nlockstep ROS graph, {length}",
        spec.metric,
        labels,
        spec.by_km,
        spec.detail,
    )


def figures(runs: dict[str, Run], out: Path) -> list[Path]:
    """The paper's figures (FIGURES), each with deviation (+ zoom), disturbance and
    estimates (a panel per estimate), and the coil voltage (a panel per run), titled with
    the figure and its runs' simulated length (plots.case)."""
    from msbs_report import plots  # matplotlib only when drawing

    made = []
    for spec in FIGURES:
        a = figure_args(spec, runs)
        if a is not None:
            made.append(
                plots.case(
                    a.runs,
                    out / spec.file,
                    a.title,
                    metric=a.metric,
                    labels=a.labels,
                    all_estimates=a.all_estimates,
                    split=True,
                    detail=a.detail,
                )
            )
    return made


def model_overrides(case: Case) -> dict[str, str]:
    """The case's --set values that the offline model takes (node-only ones, such as
    allow_unstable, are the graph's)."""
    return {n: v for n, v in (parse_assignment(s) for s in case.sets) if n in ALL_PARAMS}


def linear_stable(case: Case) -> bool:
    """The core's small-signal check for the case's settings (a loop past the Fig. 8
    threshold limit-cycles inside the gap, so the run alone does not flag it)."""
    over = model_overrides(case)
    return spectral_radius(settings(case.preset, case.scenario, case.controller, over)) < 1.0


def oracle_metrics(case: Case) -> dict[str, object]:
    """The oracle's metrics for the case's preset, scenario, duration and settings,
    offline: it needs the true disturbance, which only the simulator has, and a lockstep
    run equals the simulator sample for sample (msbs/control/oracle.py)."""
    over = model_overrides(case)
    return simulate(settings(case.preset, case.scenario, "oracle", over), case.duration).metrics()


ORACLE_CAPTION = (
    "vs oracle: our swing (max deviation for rig-step) as a multiple of the "
    "oracle's (vs oracle's: our voltage rms as a multiple of the oracle's), "
    "the bound given the true disturbance one sample late with the "
    "leso controller's gains, limits and noise (msbs/control/oracle.py); "
    "the oracle cannot run on the ROS graph (it needs the true disturbance), "
    "so its run is the offline simulator's (`msbs sim --controller oracle`) "
    "for the same preset, scenario, duration and seeds, which a lockstep run "
    "equals sample for sample."
)


def paper_verdict(row: dict[str, object]) -> str:
    """The row's verdict against the paper, from its numbers: matches, better or worse;
    "" where the paper has no figure for the case (the LESO, beyond the paper).

    A compensating controller compares by its reduction against its own PID (`ours_vs_pid`
    with `paper_vs_pid`, within MATCH_POINTS percentage points); a PID by its deviation
    (`ours_mm` with `paper_mm`, within MATCH_FRACTION; smaller is better); a Fig. 8 case by
    its small-signal verdict against PAPER_STABLE (stable where the paper diverged is
    better)."""
    ours_red, paper_red = row.get("ours_vs_pid"), row.get("paper_vs_pid")
    if isinstance(ours_red, float) and isinstance(paper_red, float):
        gap = 100.0 * (ours_red - paper_red)
        return "matches" if abs(gap) <= MATCH_POINTS else ("better" if gap > 0 else "worse")
    ours, paper = row.get("ours_mm"), row.get("paper_mm")
    if isinstance(ours, float) and isinstance(paper, float):
        rel = ours / paper - 1.0
        return "matches" if abs(rel) <= MATCH_FRACTION else ("better" if rel < 0 else "worse")
    stable = row.get("paper_stable")
    if isinstance(stable, bool):
        ours_stable = bool(row["small_signal_stable"])
        if ours_stable == stable:
            return "matches"
        return "better" if ours_stable else "worse"
    return ""


def why(row: dict[str, object]) -> str:
    """The row's reason (REASONS) where its verdict is "better" or "worse", else ""."""
    return REASONS.get(str(row["case"]), "") if row["vs_paper"] in ("better", "worse") else ""


VERDICT_CAPTION = (
    f"vs paper: computed from the row's numbers (msbs_bringup.demo_cmd.paper_verdict): a "
    f"DFCF row's reduction against its PID within {MATCH_POINTS:g} percentage points of the "
    f"paper's matches, a PID's deviation within {100 * MATCH_FRACTION:g} % of the paper's, a "
    "Fig. 8 row's small-signal verdict against the paper's (converges at k_m = 100 V/N, "
    "diverges at 105); better = a larger reduction or a smaller deviation. why it differs: "
    "the modelling assumption the sweep found behind the difference "
    '(bench/sweep_dfcf_vs_paper.py; docs/demo.md, "Why ours differs from the paper").'
)


def table(runs: dict[str, Run]) -> tuple[str, list[dict[str, object]]]:
    """The comparison table (text) and its rows from the cases' runs: a row per case of
    each COMPARED group that has a run, in the table's order."""
    rows: list[dict[str, object]] = []
    for group, compared in COMPARED.items():
        members = [c for c in CASES if c.compared == group and c.name in runs]
        if compared.against_pid:
            rows += _rows_against_pid(group, compared.metric, members, runs)
        else:
            rows += [_stability_row(c, runs[c.name].metrics()) for c in members]
    for r in rows:
        r["vs_paper"] = paper_verdict(r)
        r["why"] = why(r)
    return _table_text(rows), rows


def _verdicts(case: Case, m: dict[str, object]) -> dict[str, object]:
    """The columns every row has: its length, the small-signal verdict, the run's own
    verdicts and its effort."""
    return {
        "duration_s": case.duration,
        "small_signal_stable": linear_stable(case),
        "held_in_gap": m["held_in_gap"],
        "complete": m["complete"],
        **{k: m[k] for k in metrics.EFFORT_KEYS},
    }


def _rows_against_pid(
    group: str, metric: str, members: list[Case], runs: dict[str, Run]
) -> list[dict[str, object]]:
    """The rows of a group held against its PID, the paper and the oracle (the oracle
    run offline once, for the group's first case with a run)."""
    pid = next(c.name for c in CASES if c.compared == group and c.controller == "pid")
    base = runs.get(pid)
    base_mm = base.metrics()[metric] if base else None
    oracle = oracle_metrics(members[0]) if members else {}
    oracle_mm, oracle_v = oracle.get(metric), oracle.get("voltage_rms_V")
    rows: list[dict[str, object]] = []
    for case in members:
        m = runs[case.name].metrics()
        ours = m[metric]
        c = case.controller
        paper = PAPER[group].get(c)
        rows.append(
            {
                "case": case.name,
                "metric": metric,
                "ours_mm": ours,
                "paper_mm": paper,
                **_verdicts(case, m),
                "ours_vs_pid": None
                if c == "pid" or not base_mm
                else reduction(cast(float, base_mm), cast(float, ours)),
                "paper_vs_pid": None
                if c == "pid" or paper is None
                else reduction(PAPER[group]["pid"], paper),
                "oracle_mm": oracle_mm,
                "ours_vs_oracle": None
                if not oracle_mm or ours is None
                else number(ours) / number(oracle_mm),
                "voltage_vs_oracle": None
                if not oracle_v or m["voltage_rms_V"] is None
                else number(m["voltage_rms_V"]) / number(oracle_v),
            }
        )
    return rows


def _stability_row(case: Case, m: dict[str, object]) -> dict[str, object]:
    """A Fig. 8 row: held against the paper's small-signal verdict (PAPER_STABLE)."""
    return {
        "case": case.name,
        "metric": "swing_mm",
        "ours_mm": m["swing_mm"],
        "paper_mm": None,
        **_verdicts(case, m),
        "ours_vs_pid": None,
        "paper_vs_pid": None,
        "estimate_error_rms_N": m["estimate_error_rms_N"],
        "paper_stable": PAPER_STABLE[case.name],
    }


def _pct(v: object) -> str:
    return "" if v is None else f"{100 * number(v):.0f} %"


def _times(v: object) -> str:
    return "" if v is None else f"{number(v):.2f}x"


def _pct1(v: object) -> str:
    return "" if v is None else f"{100 * number(v):.1f} %"


def _mm(v: object) -> str:
    return "" if v is None else f"{number(v):.2f}"


def _note(r: dict[str, object]) -> str:
    err = r.get("estimate_error_rms_N")
    said = "" if err is None else f"estimate error {number(err):.2f} N rms"
    stable = r.get("paper_stable")
    if isinstance(stable, bool):
        said += "; paper: " + ("converges" if stable else "diverges")
    return said


def _table_text(rows: list[dict[str, object]]) -> str:
    """The rows as a Markdown table."""
    lines = [
        "| case | simulated | metric | ours [mm] | paper [mm] | ours vs PID | paper vs PID "
        "| vs paper | vs oracle | voltage rms [V] | vs oracle's | above 50 Hz [V] | saturated "
        "| small-signal stable | held in gap | note | why it differs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {number(r['duration_s']):g} s | {r['metric']} "
            f"| {_mm(r['ours_mm'])} | {_mm(r['paper_mm'])}"
            f" | {_pct(r['ours_vs_pid'])} | {_pct(r['paper_vs_pid'])} | {r['vs_paper']} "
            f"| {_times(r.get('ours_vs_oracle'))} | {_mm(r['voltage_rms_V'])} "
            f"| {_times(r.get('voltage_vs_oracle'))} "
            f"| {_mm(r['voltage_rms_above_50Hz_V'])} "
            f"| {_pct1(r['saturated_fraction'])} | {r['small_signal_stable']} "
            f"| {r['held_in_gap']} | {_note(r)} | {r['why']} |"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run `msbs demo`: every case on the graph, then the figures and the table."""
    out = Path(args.out)
    session = Path(args.bags) / time.strftime("demo-%Y%m%d-%H%M%S")
    chosen = _chosen(args, session)
    if chosen is None:
        return 2
    cases, jobs, where = chosen
    layout = LAYOUT_TEXT[args.compose]
    print(
        f"msbs demo: {len(cases)} lockstep runs of the ROS graph ({layout}), "
        f"bags in {session}/; {where}"
    )
    session.mkdir(parents=True)
    t0 = time.monotonic()
    try:
        runs = record_all(cases, session, jobs, args.compose)
    except (RuntimeError, BagError) as exc:
        print(f"msbs demo: {exc}", file=sys.stderr)
        return 1
    recorded = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    made = figures(runs, out)
    text, rows = table(runs)
    _write_summary(out, session, layout, text, rows, runs)
    for part in (text, VERDICT_CAPTION, ORACLE_CAPTION):
        print()
        print(part)
    print()
    for p in made:
        print(f"figure: {p}")
    print(f"table:  {out / 'summary.md'} (and summary.json)")
    drawn = time.monotonic()
    if getattr(args, "dof6", True) and not _dof6(out, session):
        return 1
    end = time.monotonic()
    print(
        f"msbs demo: done in {end - t0:.0f} s (the runs {recorded - t0:.0f} s, "
        f"figures and table {drawn - recorded:.0f} s, the 6-DOF table {end - drawn:.0f} s)"
    )
    return 0


def _dof6(out: Path, session: Path) -> bool:
    """The 6-DOF table after the one-axis one (msbs_bringup.demo_dof6), printed and
    written to `out`; False after saying on stderr why it failed."""
    from msbs_bringup import demo_dof6

    print("\nmsbs demo: the 6-DOF table (offline cases, one lockstep graph case)")
    try:
        text = demo_dof6.run_6dof(out, session)
    except (RuntimeError, BagError) as exc:
        print(f"msbs demo: {exc}", file=sys.stderr)
        return False
    print()
    print(text)
    print()
    print(demo_dof6.CAPTION_6DOF)
    return True


def _chosen(args: argparse.Namespace, session: Path) -> tuple[list[Case], int, str] | None:
    """The cases to run (--only), how many at once and where (the DDS domains), or None
    after saying on stderr what was refused (the session exists, an unknown case,
    --jobs below 1)."""
    if session.exists():
        print(f"msbs demo: {session} exists; refusing to overwrite it", file=sys.stderr)
        return None
    names = [c.name for c in CASES]
    unknown = [n for n in args.only or () if n not in names]
    if unknown:
        print(
            f"msbs demo: unknown case {', '.join(unknown)}; the cases are: {', '.join(names)}",
            file=sys.stderr,
        )
        return None
    cases = [c for c in CASES if not args.only or c.name in args.only]
    if args.jobs < 1:
        print(f"msbs demo: --jobs {args.jobs}: must be at least 1", file=sys.stderr)
        return None
    jobs = args.jobs
    user = domain.user_domain(os.environ)
    if user is not None:
        # Every case on the user's domain: two at once would take each other's messages.
        return cases, 1, f"DDS domain {user} (ROS_DOMAIN_ID), one case at a time"
    # Each `msbs run` claims a domain of its own (msbs_bringup.domain).
    return cases, jobs, f"each on a DDS domain of its own, {jobs} at a time"


def _write_summary(
    out: Path,
    session: Path,
    layout: str,
    text: str,
    rows: list[dict[str, object]],
    runs: dict[str, Run],
) -> None:
    """summary.md (the table and its captions) and summary.json (the rows and every
    run's metrics) in `out`."""
    (out / "summary.md").write_text(
        "# msbs demo: the ROS graph against the paper\n\n"
        f"Bags: `{session}`. Lockstep, {layout}.\n\n"
        + text
        + "\n\n"
        + VERDICT_CAPTION
        + "\n\n"
        + ORACLE_CAPTION
        + "\n"
    )
    (out / "summary.json").write_text(
        json.dumps(
            {
                "bags": str(session),
                "rows": rows,
                "metrics": {n: r.metrics() for n, r in runs.items()},
            },
            indent=2,
        )
        + "\n"
    )
