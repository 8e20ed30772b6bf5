"""The 2 kHz graph as `msbs run` starts it, in each process layout, against the machine's
floor measured in the same minutes, and the lockstep graph's speed.

Real time, one row per layout and scheduling: every row runs interleaved with the floor
(bench_wakeup.segment: an empty 2 kHz loop, no ROS, in a process of its own under the
row's scheduling), floor, row, floor, row, ..., so each row has the floor of the minutes
around it. A shared machine's floor moves from minute to minute; the figure that carries
from one run to the next is the **ratio**: the row's share of late commands (a command is
late when it did not reach the plant before the next tick, i.e. outside its 500 us period)
over the floor's share of late wakes (woken more than bench_wakeup.LATE_US = 250 us after
the deadline: less than half the period left). Beside it the absolute figures: commands
in time, sample -> command p50/p99 (controller: stamp of CCD sample k, the instant x(k)
held, to its command), loop latency (plant: publish of state k to the reception of the
command answering k), plant rate and tick jitter, all from the nodes' own histograms
(their final /diagnostics: no extra subscriber loads the loop), the floor's p99/p99.9
and late shares, and per process its CPU per control period while the loop ran
(/proc, start-up and shutdown left out) and peak RSS.

The **default** rows (issue 22): `msbs run` as a user starts it, no --compose and no
scheduling --set (msbs_bringup.run_defaults chooses: here the loop composed under the
real-time settings where permitted), with a bag, quiet and under load (LOAD_PROCS busy
processes at normal priority beside it for the run, one per CPU; its floor segments run
without them). Each says what the run chose, its verdict and what the bag lost; targets
>= 99 % of commands in time quiet, >= 95 % under load, nothing lost.

Lockstep: simulated seconds per wall second across processes and composed, and the wall
time of the whole `msbs run` (start-up, discovery and shutdown included: what a `make
demo` case costs beyond its steps). Targets (issues 7 and 14): >= 99.5 % commands in time,
p99 sample -> command < 500 us; separate processes with the rt settings <= 4x the floor's
late share, composed <= 2x; lockstep >= 1x across processes.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from bench_wakeup import LATE_US, POLICIES, interleaved, late_wakes, ratio_to_floor
from common import cpu_busy, msbs, sample_run, write

RT = POLICIES["fifo + cpu_dma_latency 0"]  # (thread_priority 80, cpu_dma_latency 0)
NORMAL = POLICIES["other"]
# (label, --compose, executor, rt settings, --bag, in the default set, under load). "rt" =
# SCHED_FIFO 80 and cpu_dma_latency 0 (docs/graph.md, Real-time scheduling); the others
# ask for normal scheduling explicitly, whatever the nodes' defaults are. None (compose,
# rt): not given, msbs run chooses (the default rows).
ROWS: tuple[tuple[str, str | None, str, bool | None, bool, bool, bool], ...] = (
    ("processes", "none", "events", False, False, True, False),
    ("all", "all", "events", False, False, True, False),
    ("processes rt", "none", "events", True, False, True, False),
    ("pairs rt", "pairs", "events", True, False, True, False),
    ("all rt", "all", "events", True, False, True, False),
    # issue 22: what a user gets without options, recorded, quiet and under load.
    ("default", None, "events", None, True, True, False),
    ("default + load", None, "events", None, True, True, True),
    # --baselines: issue 7's SingleThreadedExecutor baseline and the recorded run.
    ("processes single", "none", "single", False, False, False, False),
    ("all rt + bag", "all", "events", True, True, False, False),
)
# (--compose, executor, rt settings, in the default set): lockstep. In one process, the
# nodes on one executor without the runner: bench_lockstep_inproc.py.
LOCKSTEP = (
    ("none", "events", False, True),
    ("all", "events", False, False),
    ("none", "events", True, False),
    ("pairs", "events", False, False),
    ("pairs", "events", True, False),
    ("none", "single", False, False),
)
TARGET_RATIO = {"none": 4.0, "all": 2.0}  # issue 14, rt rows: at most this x the floor
# Issue 22: the default run's share of commands in time, quiet and under load [%].
TARGET_IN_TIME = {"default": 99.0, "default + load": 95.0}
LOAD_PROCS = os.cpu_count() or 2  # busy processes of the load: one per CPU


def scheduling_args(priority: int, latency: int) -> list[str]:
    return ["--set", f"thread_priority={priority}", "--set", f"cpu_dma_latency={latency}"]


def default_policy() -> tuple[tuple[int, int], str]:
    """The (thread_priority, cpu_dma_latency) a default real-time `msbs run` chooses on
    this machine (msbs_bringup.run_defaults, probed as msbs run probes), for its floor;
    and the line it prints."""
    from msbs_bringup import run_defaults

    c = run_defaults.choose(
        lockstep=False,
        respawn=False,
        compose=None,
        given={},
        cpus=run_defaults.cpu_count(),
        fifo_refused=run_defaults.probe_fifo(),
        latency_refused=run_defaults.probe_latency(),
    )
    return (c.settings.get("thread_priority", 0), c.settings.get("cpu_dma_latency", -1)), c.line


@contextlib.contextmanager
def cpu_load(procs: int) -> Iterator[None]:
    """`procs` busy processes at normal priority (each spinning in Python) while the block
    runs, each in its own process group, killed at the end."""
    hogs = [
        subprocess.Popen(
            [sys.executable, "-c", "while True: pass"],
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        for _ in range(procs)
    ]
    try:
        yield
    finally:
        for h in hogs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(h.pid, signal.SIGKILL)
            h.wait()


def _mm(v: object) -> str:
    if v is None:
        return "n/a"  # the run was too short for the metrics
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def _f(kv: dict[str, str], key: str) -> float:
    try:
        return float(kv[key])
    except (KeyError, ValueError):
        return float("nan")


def _processes(per: dict, window: object, rate: float) -> dict[str, dict[str, float]]:
    w = tuple(window) if isinstance(window, list) and None not in window else None
    return {exe: rec.figures(w, rate) for exe, rec in per.items()}  # type: ignore[arg-type]


def real_time(
    compose: str | None,
    executor: str,
    rt: bool | None,
    bag: bool,
    duration: float,
    controller: str,
    load: bool = False,
) -> dict[str, object]:
    """One `msbs run` in real time: the absolute figures. `compose` and `rt` None: not
    given (msbs run chooses); `load`: LOAD_PROCS busy processes beside it."""
    tmp = Path(tempfile.mkdtemp(prefix="msbs-bench-"))
    busy = cpu_busy()
    try:
        extra = ["--bag", str(tmp / "bag")] if bag else []
        if compose is not None:
            extra += ["--compose", compose]
        if rt is not None:
            extra += scheduling_args(*(RT if rt else NORMAL))
        with cpu_load(LOAD_PROCS if load else 0):
            proc, per, wall = sample_run(
                msbs(
                    "run",
                    "--json",
                    "--quiet",
                    "--executor",
                    executor,
                    "--scenario",
                    "square",
                    "--controller",
                    controller,
                    "--duration",
                    str(duration),
                    *extra,
                ),
                # The runner's own limits first (start-up took up to 60 s at load 30 here).
                timeout=180 + 4 * duration,
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    s, failure = _summary(proc)
    return {
        **run_figures(s, failure, per),
        "process_wall_s": wall,
        "load_1min": _load(),
        "busy_pct": busy(),
        "load_procs": LOAD_PROCS if load else 0,
    }


def run_figures(s: dict, failure: str | None, per: dict) -> dict[str, object]:
    """A real-time run's absolute figures from its `msbs run --json` summary `s` and the
    sampled processes; only the failure if the plant's final report is missing or it
    never stepped."""
    plant, ctl = s.get("nodes", {}).get("plant", {}), s.get("nodes", {}).get("controller", {})
    steps = int(plant.get("sent:/msbs/plant/state", 0))
    if "late_commands" not in plant or not steps:
        return {"failure": failure or "the plant's final diagnostics did not arrive"}
    late = int(plant["late_commands"])
    rate = _f(plant, "mean_rate_hz")
    return {
        # A run that ended badly (the rod fell, a node exited) still has its figures.
        "failure": failure,
        "scheduling": plant.get("scheduling"),
        "cpu_dma_latency": plant.get("cpu_dma_latency"),
        "steps": steps,
        "late_commands": late,
        "plant_rate_hz": rate,
        "deadline_misses": int(plant["deadline_misses"]),
        "commands_in_time_pct": 100.0 * (steps - late) / steps,
        "sample_to_command_us_p50": _f(ctl, "sample_to_command_p50_us"),
        "sample_to_command_us_p99": _f(ctl, "sample_to_command_p99_us"),
        "sample_to_command_us_max": _f(ctl, "sample_to_command_max_us"),
        "loop_us_p50": _f(plant, "loop_p50_us"),
        "loop_us_p99": _f(plant, "loop_p99_us"),
        "loop_us_max": _f(plant, "loop_max_us"),
        "tick_jitter_us_p99": _f(plant, "jitter_p99_us"),
        # Includes the watchdog's safe output after the plant stops, until the nodes do.
        "safe_output_cycles": int(ctl.get("safe_cycles", -1)),
        "swing_mm": s.get("swing_mm"),
        "held_in_gap": s.get("held_in_gap"),
        "processes": _processes(per, s.get("states_monotonic_s"), rate),
        # issue 22: what the run chose and judged, and what its bag lost (if it had one).
        "compose": s.get("compose"),
        "chosen": (s.get("chosen") or {}).get("why"),
        "verdict": (s.get("verdict") or {}).get("status"),
        "exit_code": s.get("exit_code"),
        "bag_lost": sum((s.get("recording") or {}).get("lost", {}).values())
        if s.get("recording")
        else None,
    }


def _summary(proc: subprocess.CompletedProcess) -> tuple[dict[str, object], str | None]:
    """The run's JSON summary (empty if it printed none) and what went wrong, if anything:
    its own `failure`, else the last line it wrote to stderr."""
    try:
        s = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        s = {}
    if proc.returncode == 0:
        return s, None
    lines = proc.stderr.strip().splitlines()
    why = s.get("failure") or (lines[-1] if lines else "")
    return s, f"exit {proc.returncode}: {why}"


def _load() -> float:
    return os.getloadavg()[0]


def _span(values: list[float]) -> list[float]:
    return [min(values), max(values)]


def row_result(
    label: str,
    compose: str | None,
    executor: str,
    rt: bool | None,
    bag: bool,
    runs: list[dict[str, object]],
    floor: dict[str, object],
    run_floor: dict[str, object] | None = None,
) -> dict[str, object]:
    """A row: its runs pooled (late shares over all steps, percentiles as [min, max] over
    runs), the floor of the same minutes and the ratio; and the ratio over `run_floor`,
    every floor segment of this scheduling in the run ("run_ratio": 2-3x the wakes of the
    segments around the row, so a smaller counting error). A run that ended badly but has
    its figures counts, with its failure listed; one without figures is only listed."""
    measured = [r for r in runs if "steps" in r]
    out: dict[str, object] = {
        "label": label,
        "compose": compose,
        "executor": executor,
        "rt": rt,
        "bag": bag,
        "runs": len(runs),
        "failures": [r["failure"] for r in runs if r.get("failure")],
        "floor": floor,
        "late_threshold": {
            "commands": "not at the plant before the next tick (500 us)",
            "floor_wakes_us": LATE_US,
        },
        "target_ratio": TARGET_RATIO.get(compose or "") if rt else None,
        "ratio": None,
        "ratio_at_least": None,
        "ratio_vs_floor_500us": None,
        "floor_run": run_floor,
        "run_ratio": None,
        "target_in_time_pct": TARGET_IN_TIME.get(label),
        "in_time_met": None,
        "detail": runs,
    }
    if not measured:
        return out
    steps = sum(int(r["steps"]) for r in measured)  # type: ignore[call-overload]
    late = sum(int(r["late_commands"]) for r in measured)  # type: ignore[call-overload]
    late_pct = 100.0 * late / steps
    procs: dict[str, list[float]] = {}
    for r in measured:
        for exe, p in r["processes"].items():  # type: ignore[attr-defined]
            if "cpu_us_per_cycle" in p:
                procs.setdefault(exe, []).append(p["cpu_us_per_cycle"])
    out.update(
        {
            "scheduling": sorted({str(r["scheduling"]) for r in measured}),
            "cpu_dma_latency": sorted({str(r["cpu_dma_latency"]) for r in measured}),
            "steps": steps,
            "late_commands": late,
            "late_commands_pct": late_pct,
            "commands_in_time_pct": 100.0 - late_pct,
            **{
                k: _span([float(r[k]) for r in measured])  # type: ignore[arg-type]
                for k in (
                    "plant_rate_hz",
                    "sample_to_command_us_p50",
                    "sample_to_command_us_p99",
                    "loop_us_p50",
                    "loop_us_p99",
                    "tick_jitter_us_p99",
                    "load_1min",
                )
            },
            "cpu_us_per_cycle": {exe: statistics.fmean(v) for exe, v in sorted(procs.items())},
            **ratio_to_floor(late_pct, floor),
            "run_ratio": ratio_to_floor(late_pct, run_floor) if run_floor else None,
            # issue 22: what the runs chose and judged, and what their bags lost (None:
            # no bag, or its counts did not arrive).
            "chosen": sorted({str(r["chosen"]) for r in measured if r.get("chosen")}),
            "verdicts": [r.get("verdict") for r in measured],
            "bag_lost": None
            if not bag or any(r.get("bag_lost") is None for r in measured)
            else sum(int(r["bag_lost"]) for r in measured),  # type: ignore[call-overload]
        }
    )
    target = TARGET_IN_TIME.get(label)
    if target is not None:
        out["in_time_met"] = 100.0 - late_pct >= target and out["bag_lost"] == 0
    return out


def ratio_text(row: dict[str, object]) -> str:
    """The ratio to the floor around the row, with its 95 % interval ("failed" for a row
    without figures)."""
    text = _ratio(row)
    return "failed" if text == "-" else text


def run_ratio_text(row: dict[str, object]) -> str:
    """The ratio to the run's whole floor of this scheduling, with its 95 % interval and
    the floor's count of late wakes."""
    r, f = row.get("run_ratio"), row.get("floor_run")
    if not r:
        return "-"
    return f"{_ratio(r)} ({r['floor_late_wakes']} of {f['wakes']} wakes late)"  # type: ignore[index]


def _ratio(r: dict[str, object]) -> str:
    iv = r.get("ratio_interval_95")
    lo, hi = iv if iv else (None, None)  # type: ignore[misc]
    span = f" [{lo:.3g}-{hi:.3g}]" if hi is not None else (f" [>{lo:.3g}]" if lo else "")
    if r["ratio"] is not None:
        return f"{r['ratio']:.3g}x{span}"
    if r["ratio_at_least"] is not None:
        return f">{r['ratio_at_least']:.3g}x{span}"
    return "-"


def _short(exe: str) -> str:
    for long, short in (
        ("loop_container", "lc"),
        ("disturbance_estimator", "est"),
        ("ccd_sensor", "ccd"),
        ("plant_sim", "plant"),
        ("dfcf_controller", "ctl"),
        ("controller", "ctl"),
        ("balance_node", "bal"),
        ("balance", "bal"),
        ("plant", "plant"),
    ):
        exe = exe.replace(long, short)
    return exe


def _range(span: object) -> str:
    """[min, max] as "a" or "a-b"."""
    lo, hi = span  # type: ignore[misc]
    return f"{lo:.0f}" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f}"


def _cpu(row: dict[str, object]) -> str:
    return ", ".join(f"{_short(e)} {v:.0f}" for e, v in row.get("cpu_us_per_cycle", {}).items())  # type: ignore[attr-defined]


def show_row(row: dict[str, object]) -> None:
    f = row["floor"]
    floor = (
        f"the floor's {f[f'late_{LATE_US}us_pct']:.2f} % of wakes > {LATE_US} us "  # type: ignore[index]
        f"(floor p99 {f['p99_us']:.0f} / p99.9 {f['p99_9_us']:.0f} us, "  # type: ignore[index]
        f"{f['scheduling']})"
    )  # type: ignore[index]
    if "steps" not in row:
        print(f"  {row['label']:<17} FAILED: {'; '.join(row['failures'])}; {floor}")  # type: ignore[arg-type]
        return

    def r(key: str) -> str:
        return _range(row[key])

    print(
        f"  {row['label']:<17} {','.join(row['scheduling'])} / cpu latency "  # type: ignore[arg-type]
        f"{','.join(row['cpu_dma_latency'])}: in time {row['commands_in_time_pct']:.2f} %, "  # type: ignore[arg-type]
        f"late {row['late_commands_pct']:.2f} % = {ratio_text(row)} {floor}; "
        f"sample->command p50 {r('sample_to_command_us_p50')} / p99 "
        f"{r('sample_to_command_us_p99')} us, loop p99 {r('loop_us_p99')} us, plant "
        f"{r('plant_rate_hz')} Hz, jitter p99 {r('tick_jitter_us_p99')} us"
    )
    for why in f["refused"]:  # type: ignore[index]
        print(f"      floor: {why}")
    for why in row["failures"]:  # type: ignore[attr-defined]
        print(f"      run: {why}")
    sched = row["floor"]["scheduling"]  # type: ignore[index]
    print(f"      against the run's whole {sched} floor: {run_ratio_text(row)}")
    print(f"      CPU per period (us, while the loop ran): {_cpu(row)}")
    if row["target_in_time_pct"] is not None:
        print(f"      {target_text(row)}")
        for line in row["chosen"]:  # type: ignore[attr-defined]
            print(f"      chose: {line}")


def target_text(row: dict[str, object]) -> str:
    """A default row against issue 22's target: commands in time, bag losses, verdicts."""
    lost = row.get("bag_lost")
    met = {True: "met", False: "NOT met", None: "not known"}[row.get("in_time_met")]  # type: ignore[index]
    load = " under load" if row["label"] == "default + load" else " quiet"
    return (
        f"target{load}: >= {row['target_in_time_pct']:g} % in time, nothing lost in the bag: "
        f"{met} ({row['commands_in_time_pct']:.2f} % in time, "
        f"{'?' if lost is None else lost} messages lost; verdicts "
        f"{', '.join(str(v) for v in row['verdicts'])})"  # type: ignore[attr-defined]
    )


def table(rows: list[dict[str, object]]) -> None:
    """The readable summary of every real-time row."""
    print(
        f"\nreal time against the floor of the same run (late command: outside its period; "
        f"late wake: > {LATE_US} us; * = a run ended badly, see above)"
    )
    print(
        f"{'row':<17} {'sched':<8} {'in time':>8} {'late':>7} {'floor':>7} {'ratio':>22}"
        f" {'target':>6} {'s->c p50/p99 us':>16} {'plant Hz':>9} {'floor p99/p99.9':>15}"
        f" {'load':>5}  CPU us/period"
    )
    for row in rows:
        f = row["floor"]
        target = row["target_ratio"]
        fl = f"{f['p99_us']:.0f}/{f['p99_9_us']:.0f}"  # type: ignore[index]
        fp = f"{f[f'late_{LATE_US}us_pct']:6.2f}%"  # type: ignore[index]
        tg = f"<={target:g}x" if target else ""
        label = row["label"] + ("*" if row["failures"] else "")  # type: ignore[operator]
        if "steps" not in row:
            print(
                f"{label:<17} {'':<8} {'':>8} {'':>7} {fp} {'failed':>22} {tg:>6} {'':>16}"
                f" {'':>9} {fl:>15}"
            )
            continue
        s50, s99 = max(row["sample_to_command_us_p50"]), max(row["sample_to_command_us_p99"])  # type: ignore[call-overload]
        print(
            f"{label:<17} {','.join(row['scheduling'])[:8]:<8} "  # type: ignore[arg-type]
            f"{row['commands_in_time_pct']:7.2f}% {row['late_commands_pct']:6.2f}% "
            f"{fp} {ratio_text(row):>22} {tg:>6} {f'{s50:.0f}/{s99:.0f}':>16} "
            f"{min(row['plant_rate_hz']):9.0f} {fl:>15} "  # type: ignore[call-overload]
            f"{max(row['load_1min']):5.1f}  {_cpu(row)}"
        )  # type: ignore[call-overload]


def lockstep(compose: str, executor: str, rt: bool, duration: float) -> dict[str, object]:
    proc, per, wall = sample_run(
        msbs(
            "run",
            "--json",
            "--quiet",
            "--lockstep",
            "--executor",
            executor,
            "--compose",
            compose,
            "--scenario",
            "square",
            "--controller",
            "dfcf",
            "--duration",
            str(duration),
            *scheduling_args(*(RT if rt else NORMAL)),
        ),
        timeout=600,
    )
    s, failure = _summary(proc)
    if not s.get("steps_per_s"):
        return {
            "compose": compose,
            "executor": executor,
            "rt": rt,
            "duration_s": duration,
            "failure": failure or "no steps",
            "process_wall_s": wall,
        }
    rate = float(s["steps_per_s"])  # type: ignore[arg-type]
    return {
        "compose": compose,
        "executor": executor,
        "rt": rt,
        "duration_s": duration,
        "failure": failure,
        "wall_s": s["wall_s"],
        "real_time_factor": duration / s["wall_s"],
        "steps_per_s": rate,
        "swing_mm": s["swing_mm"],
        # The whole command, start-up and shutdown included, and what they cost.
        "process_wall_s": wall,
        "overhead_s": wall - float(s["wall_s"]),
        "load_1min": _load(),
        "processes": _processes(per, s.get("states_monotonic_s"), rate),
    }


def events_vs_single(rows: dict[str, dict], ls: dict[str, dict]) -> dict[str, float] | None:
    """Issue 7's comparison (--baselines), if both executors' runs have their figures."""
    ev, si = rows.get("processes", {}), rows.get("processes single", {})
    lev, lsi = ls.get("none [events]", {}), ls.get("none [single]", {})
    if not all("steps" in r for r in (ev, si)) or not all("steps_per_s" in r for r in (lev, lsi)):
        return None
    return {
        "rt_sample_to_command_p99": max(si["sample_to_command_us_p99"])
        / max(ev["sample_to_command_us_p99"]),
        "rt_commands_in_time": ev["commands_in_time_pct"] / si["commands_in_time_pct"],
        "lockstep_speed": lev["real_time_factor"] / lsi["real_time_factor"],
    }


def report(paths: list[str]) -> None:
    """Per row, the ratio and the absolute figures as ranges over several runs' JSON
    (bench/results/bench-*.json of make bench, or bench_graph*.json): BENCHMARKS.md's
    tables."""

    def rng(values: list[float], fmt: str = "{:.0f}") -> str:
        lo, hi = fmt.format(min(values)), fmt.format(max(values))
        return lo if lo == hi else f"{lo}-{hi}"

    runs = []
    inproc: list[float] = []
    for path in paths:
        d = json.loads(Path(path).read_text())
        g = d.get("bench_graph", d)
        runs.append((path, g))
        if "events" in d.get("bench_lockstep_inproc", {}):
            inproc.append(d["bench_lockstep_inproc"]["events"]["real_time_factor"])
        load = [g["load_at_start"][0], g["load_at_end"][0]]
        print(
            f"{path}: {g['machine']['date']}, load {rng(load, '{:.1f}')}, "
            f"bench_graph {g.get('wall_s', float('nan')):.0f} s"
        )
    print(
        f"| row | late commands / floor's late wakes (> {LATE_US} us) [95 % interval] | "
        "the same over each run's whole floor | pooled over the runs | commands in time | "
        "floor late wakes | sample -> command p50 / p99 | plant rate | floor p99 / p99.9 | "
        "CPU per period | load |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    labels = [r[0] for r in ROWS]
    for label in labels:
        rows = [g["real_time"][label] for _p, g in runs if label in g["real_time"]]
        rows = [r for r in rows if "steps" in r]
        if not rows:
            continue
        ratios = [ratio_text(r) for r in rows]
        run_ratios = [run_ratio_text(r) for r in rows]
        f = [r["floor"] for r in rows]
        # Pooled: all the runs' late commands over all their steps, against all the runs'
        # floors of this scheduling (each run's whole floor once).
        late = sum(int(r["late_commands"]) for r in rows) / sum(int(r["steps"]) for r in rows)
        floors = [r.get("floor_run") or r["floor"] for r in rows]
        pooled_floor = {
            f"late_{LATE_US}us_pct": 100.0
            * sum(late_wakes(x) for x in floors)
            / sum(int(x["wakes"]) for x in floors),
            "late_500us_pct": 0.0,
            "wakes": sum(int(x["wakes"]) for x in floors),
        }
        pooled = _ratio(ratio_to_floor(100.0 * late, pooled_floor))
        cpu: dict[str, list[float]] = {}
        for r in rows:
            for exe, v in r["cpu_us_per_cycle"].items():
                cpu.setdefault(_short(exe), []).append(v)
        print(
            f"| {label} | {', '.join(ratios)} | {', '.join(run_ratios)} | {pooled} | "
            f"{rng([r['commands_in_time_pct'] for r in rows], '{:.2f}')} % | "
            f"{rng([x[f'late_{LATE_US}us_pct'] for x in f], '{:.2f}')} % | "
            f"{rng([r['sample_to_command_us_p50'][1] for r in rows])} / "
            f"{rng([r['sample_to_command_us_p99'][1] for r in rows])} us | "
            f"{rng([r['plant_rate_hz'][0] for r in rows])} Hz | "
            f"{rng([x['p99_us'] for x in f])} / {rng([x['p99_9_us'] for x in f])} us | "
            + ", ".join(f"{e} {rng(v)}" for e, v in cpu.items())
            + " us | "
            f"{rng([r['load_1min'][1] for r in rows], '{:.1f}')} |"
        )
    for key in sorted({k for _p, g in runs for k in g["lockstep"]}):
        ls = [g["lockstep"][key] for _p, g in runs if "steps_per_s" in g["lockstep"].get(key, {})]
        if ls:
            rtf = rng([r["real_time_factor"] for r in ls], "{:.2f}")
            sps = rng([r["steps_per_s"] for r in ls])
            print(
                f"lockstep {key}: {rtf}x real time ({sps} steps/s), whole run "
                f"{rng([r['process_wall_s'] for r in ls], '{:.1f}')} s, of it start-up and "
                f"shutdown {rng([r['overhead_s'] for r in ls], '{:.1f}')} s"
            )
    if inproc:
        print(
            f"lockstep in one process (bench_lockstep_inproc, events): "
            f"{rng(inproc, '{:.2f}')}x real time"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--duration", type=float, default=6.0, help="real-time seconds of each row's run"
    )
    ap.add_argument(
        "--floor",
        type=float,
        default=2.5,
        help="seconds of each floor segment (one before and one after each run)",
    )
    ap.add_argument(
        "--rounds", type=int, default=1, help="runs of each row, interleaved with floor segments"
    )
    ap.add_argument(
        "--only",
        help="comma-separated row labels (e.g. 'all rt,processes rt'): "
        "only these real-time rows, and no lockstep",
    )
    ap.add_argument(
        "--baselines",
        action="store_true",
        help="also the SingleThreadedExecutor and recorded (--bag) rows and the lockstep baselines",
    )
    ap.add_argument("--lockstep-duration", type=float, default=0.5)
    ap.add_argument("--controller", default="pid")
    ap.add_argument(
        "--report",
        nargs="+",
        metavar="JSON",
        help="print nothing new: the rows of these results files as ranges "
        "(bench/results/bench-*.json), for BENCHMARKS.md",
    )
    args = ap.parse_args()
    if args.report:
        report(args.report)
        return
    labels = {r[0] for r in ROWS}
    only = [s.strip() for s in args.only.split(",")] if args.only else None
    if only and not set(only) <= labels:
        raise SystemExit(
            f"--only: no row {sorted(set(only) - labels)}; rows: " + ", ".join(r[0] for r in ROWS)
        )
    rows = [r for r in ROWS if (r[0] in only if only else r[5] or args.baselines)]
    t0 = time.monotonic()
    results: dict[str, object] = {
        "load_at_start": os.getloadavg(),
        "real_time": {},
        "lockstep": {},
        "settings": vars(args),
    }
    print(
        f"graph as msbs run starts it, square load, controller {args.controller}; "
        f"{args.duration:g} s runs, each between {args.floor:g} s floor segments; load "
        f"{os.getloadavg()[0]:.2f}"
    )
    done: list[dict[str, object]] = []
    # The default rows' floor is the scheduling msbs run chooses here.
    chosen, line = default_policy() if any(r[3] is None for r in rows) else (NORMAL, "")
    if line:
        print(f"default rows: {line}")
        results["default_choice"] = line

    def policy(rt: bool | None) -> tuple[int, int]:
        return chosen if rt is None else RT if rt else NORMAL

    # One scheduling at a time: the floor between rows is shared.
    for pol in dict.fromkeys(policy(r[3]) for r in rows):
        group = [r for r in rows if policy(r[3]) == pol]
        jobs = [
            (
                label,
                functools.partial(
                    real_time, compose, ex, rt, bag, args.duration, args.controller, load
                ),
            )
            for label, compose, ex, rt, bag, _d, load in group
        ]
        measured, run_floor = interleaved(pol, jobs, args.floor, args.rounds)
        for label, compose, ex, rt, bag, _d, _load in group:
            row = row_result(label, compose, ex, rt, bag, *measured[label], run_floor)
            results["real_time"][label] = row  # type: ignore[index]
            done.append(row)
            show_row(row)
    if not only:
        for compose, ex, rt, default in LOCKSTEP:
            if not (default or args.baselines):
                continue
            r = lockstep(compose, ex, rt, args.lockstep_duration)
            results["lockstep"][f"{compose}{' rt' if rt else ''} [{ex}]"] = r  # type: ignore[index]
            if "steps_per_s" not in r:
                print(
                    f"  lockstep  [compose {compose:>5}{' rt' if rt else '   '}, {ex:>6}] "
                    f"FAILED: {r['failure']}"
                )
                continue
            cpu = ", ".join(
                f"{_short(e)} {p['cpu_us_per_cycle']:.0f}"
                for e, p in sorted(r["processes"].items())  # type: ignore[attr-defined]
                if "cpu_us_per_cycle" in p
            )
            print(
                f"  lockstep  [compose {compose:>5}{' rt' if rt else '   '}, {ex:>6}] "
                f"{r['real_time_factor']:.2f}x real time ({r['steps_per_s']:.0f} steps/s; "
                f"target >= 1x), whole run {r['process_wall_s']:.1f} s of which "
                f"{r['overhead_s']:.1f} s start-up and shutdown; CPU per step (us): {cpu}; "
                f"swing {_mm(r['swing_mm'])} mm" + (f"; {r['failure']}" if r["failure"] else "")
            )
    versus = events_vs_single(results["real_time"], results["lockstep"])  # type: ignore[arg-type]
    if versus:
        results["events_vs_single"] = versus
        print(
            "  EventsExecutor vs SingleThreaded (separate processes): "
            + ", ".join(f"{k} {v:.2f}x" for k, v in versus.items())
        )
    table(done)
    for row in done:
        if row.get("target_in_time_pct") is not None and "steps" in row:
            print(f"{row['label']}: {target_text(row)}")
    bad = [f"{row['label']}: {why}" for row in done for why in row["failures"]]  # type: ignore[attr-defined]
    bad += [
        f"lockstep {k}: {r['failure']}"
        for k, r in results["lockstep"].items()  # type: ignore[attr-defined]
        if r.get("failure")
    ]
    if bad:
        print(f"bench_graph: {len(bad)} run(s) ended badly: " + "; ".join(bad))
    results["load_at_end"] = os.getloadavg()
    results["wall_s"] = time.monotonic() - t0
    print(
        f"bench_graph: {results['wall_s']:.0f} s, load {results['load_at_start'][0]:.2f} "  # type: ignore[index]
        f"at the start, {results['load_at_end'][0]:.2f} at the end"
    )  # type: ignore[index]
    write(
        "bench_graph"
        + ("_" + "_".join(o.replace(" ", "_").replace("+", "and") for o in only) if only else ""),
        results,
    )


if __name__ == "__main__":
    main()
