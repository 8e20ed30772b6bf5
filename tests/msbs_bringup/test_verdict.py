"""The truth at the end of a run (msbs_report.verdict) on synthetic summaries, the
layout and scheduling `msbs run` chooses (msbs_bringup.run_defaults), the printed summary
(never Python's None), and the same verdict from a bag (msbs_report.report.bag_verdict)."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import msbs_bag as bag
from msbs_bringup import run_defaults
from msbs_bringup.run_graph import RUN_FILE
from msbs_report import report, run_summary
from msbs_report.verdict import (
    EXIT_ERROR,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    KINDS,
    VERDICT_PARAMS,
    Failure,
    exit_code,
    failure_text,
    judge,
    verdict_record,
)

LIMIT = float(VERDICT_PARAMS["late_commands_limit"].default)  # type: ignore[arg-type]


def summary(plant: dict[str, str] | None = None, **over: Any) -> dict[str, Any]:
    """A real-time run's summary as msbs run makes it: by default a clean plant report
    with only the keys the plant sent before issue 22 (no guard keys)."""
    nodes = {
        "plant": {"step": "9999", "late_commands": "10", "in_gap": "true", **(plant or {})},
        "controller": {"sample": "9999"},
    }
    s: dict[str, Any] = {
        "mode": "real time",
        "held_in_gap": True,
        "left_gap_at_step": None,
        "dt": 0.0005,
        "nodes": nodes,
        "lost_nodes": [],
    }
    s.update(over)
    return s


def kinds(failures: list[Failure]) -> list[str]:
    return [f.kind for f in failures]


def test_a_clean_run_passes_and_missing_guard_keys_count_as_zero() -> None:
    assert judge(summary(), LIMIT) == []
    rec = verdict_record([], LIMIT)
    assert rec == {"status": "ok", "failures": [], "late_commands_limit_pct": LIMIT}
    assert exit_code(False, False, []) == EXIT_OK


def test_the_rod_out_of_the_gap_fails_with_where_it_left() -> None:
    f = judge(summary(held_in_gap=False, left_gap_at_step=2400), LIMIT)
    assert kinds(f) == ["left_gap"]
    assert f[0].text == "the rod left the coil gap at step 2400 (1.200 s)"
    # The plant's own last report says so too, when the monitor missed the states.
    assert kinds(judge(summary({"in_gap": "False"}), LIMIT)) == ["left_gap"]


def test_the_safe_state_and_a_latched_estop_fail_each_with_their_reason() -> None:
    plant = {
        "watchdog_trips": "1",
        "safe_steps": "1730",
        "estopped": "True",
        "estop_reason": "command watchdog: no command for 75 ms after step 4270",
    }
    f = judge(summary(plant), LIMIT)
    assert kinds(f) == ["safe_state", "estop"]
    assert "1730 steps" in f[0].text and "1 command watchdog trip)" in f[0].text
    assert f[1].text.endswith("command watchdog: no command for 75 ms after step 4270")
    # An e-stop from ~/estop: latched, no watchdog; "true" as LoopNode writes flags.
    f = judge(summary({"estopped": "true", "estop_reason": "", "safe_steps": "3"}), LIMIT)
    assert kinds(f) == ["safe_state", "estop"] and "watchdog" not in f[0].text
    assert f[1].text.endswith("no reason given")
    # The controller's own safe output reaching the coil (a frozen CCD) is the safe state.
    f = judge(summary({"safe_output_steps": "41"}), LIMIT)
    assert kinds(f) == ["safe_state"]
    assert f[0].text == "the controller's safe output (0 V) reached the coil for 41 steps"


def test_degraded_steps_and_refused_writers_are_shown_not_failed() -> None:
    plant = {"degraded_steps": "224", "refused_commands": "40", "refused_writers": "/x#1 (40)"}
    s = summary(plant)
    s["nodes"]["controller"]["degraded_cycles"] = "16"
    assert judge(s, LIMIT) == []
    keys = ("degraded_cycles", "estopped", "watchdog_trips", "safe_steps", "safe_output_steps")
    for key in (*plant, *keys):
        assert key in run_summary.KEEP  # in the printed and JSON summary


def test_a_lost_node_fails_naming_it_its_exit_and_restarts() -> None:
    lost = [
        {"process": "controller", "exit_code": -9, "at_step": 4100, "restarts": 0},
        {"process": "disturbance_estimator", "exit_code": 1, "at_step": 9000, "restarts": 2},
    ]
    f = judge(summary(lost_nodes=lost), LIMIT)
    assert kinds(f) == ["node_lost", "node_lost"]
    assert f[0].text == "controller exited with -9 at step 4100 and was not brought back"
    assert "after 2 restarts" in f[1].text


def test_late_commands_fail_above_the_limit_in_real_time_only() -> None:
    at_limit = summary({"step": "10000", "late_commands": "500"})  # exactly 5 %
    assert judge(at_limit, 5.0) == []
    over = summary({"step": "10000", "late_commands": "501"})
    f = judge(over, 5.0)
    assert kinds(f) == ["late_commands"]
    assert f[0].text.startswith("501 of 10000 commands (5.01 %) missed their period")
    assert judge(over, 100.0) == []  # --late-limit 100: never on lateness
    assert judge({**over, "mode": "lockstep"}, 5.0) == []  # no deadlines in lockstep


def test_no_report_of_the_plant_is_a_failure_not_a_pass() -> None:
    s = summary()
    del s["nodes"]["plant"]
    assert kinds(judge(s, LIMIT)) == ["no_report"]
    # The rig's bridge reports as node `plant` too; a namespaced name ends in "plant".
    s["nodes"]["/rig/plant"] = {"step": "100", "late_commands": "0"}
    assert judge(s, LIMIT) == []


def test_every_failure_at_once_comes_in_kinds_order() -> None:
    s = summary(
        {"estopped": "True", "safe_steps": "5", "late_commands": "9000"},
        held_in_gap=False,
        lost_nodes=[{"process": "controller", "exit_code": -9, "at_step": 1, "restarts": 0}],
    )
    f = judge(s, LIMIT)
    assert kinds(f) == [k for k in KINDS if k != "no_report"]
    assert failure_text(f).count("; ") == len(f) - 1
    assert verdict_record(f, LIMIT)["status"] == "failed"


def test_exit_codes_runner_error_then_interrupt_then_verdict() -> None:
    bad = [Failure("left_gap", "the rod left the coil gap")]
    assert exit_code(True, True, bad) == EXIT_ERROR == 1
    assert exit_code(False, True, bad) == EXIT_INTERRUPTED == 130
    assert exit_code(False, False, bad) == EXIT_FAILED == 3
    assert exit_code(False, False, []) == EXIT_OK == 0


# ------------------------------------------------------------------ what msbs run chooses


def choose(**over: Any) -> run_defaults.Choice:
    kw: dict[str, Any] = {
        "lockstep": False,
        "respawn": False,
        "compose": None,
        "given": {},
        "cpus": 2,
        "fifo_refused": None,
        "latency_refused": None,
    }
    kw.update(over)
    return run_defaults.choose(**kw)


def test_real_time_composes_the_loop_with_the_real_time_settings_where_permitted() -> None:
    c = choose()
    assert c.compose == "all"
    assert c.settings == {"thread_priority": 80, "cpu_dma_latency": 0}
    # The loop's reliable readers (recorder, the runner's monitor) just below it.
    assert c.support_priority == 80 - run_defaults.SUPPORT_BELOW == 70
    assert "recorder and the runner's monitor at SCHED_FIFO 70" in c.line
    assert "\n" not in c.line and c.line.startswith("msbs run: real time, --compose all")
    assert "2 CPUs" in c.line and "override" in c.line
    refused = choose(fifo_refused="SCHED_FIFO 80 refused (Operation not permitted)")
    assert refused.settings == {"cpu_dma_latency": 0}
    assert "no thread_priority: SCHED_FIFO 80 refused" in refused.line
    assert refused.support_priority == 0  # no SCHED_FIFO loop, none for its readers
    none = choose(fifo_refused="x", latency_refused="y")
    assert none.compose == "all" and none.settings == {}
    assert "permitted" not in none.line
    # A loop priority given: its readers follow it; none below SUPPORT_BELOW + 1.
    assert choose(given={"thread_priority": "50"}).support_priority == 40
    assert choose(given={"thread_priority": "10"}).support_priority == 0
    assert choose(given={"thread_priority": "0"}).support_priority == 0


def test_explicit_compose_and_set_win_one_by_one() -> None:
    c = choose(compose="none", given={"thread_priority": "50"})
    assert c.compose == "none" and c.settings == {"cpu_dma_latency": 0}
    assert "thread_priority as given" in c.line
    all_given = choose(compose="pairs", given={"thread_priority": "0", "cpu_dma_latency": "-1"})
    assert all_given.settings == {} and "override" not in all_given.line
    assert choose(respawn=True).compose == "pairs"  # a control side that can restart


def test_lockstep_keeps_one_process_per_node_and_normal_scheduling() -> None:
    c = choose(lockstep=True)
    assert c.compose == "none" and c.settings == {} and c.support_priority == 0
    assert "lockstep" in c.line and "normal scheduling" in c.line
    assert choose(lockstep=True, compose="all").compose == "all"


def test_the_fifo_probe_leaves_the_callers_scheduling_alone() -> None:
    import os

    # The probe runs in a thread of its own: it must end, and leave this thread's policy.
    # (Judged by the probe's thread, not by a count of threads: in a full suite a thread
    # of an earlier test may end or start meanwhile.)
    policy = os.sched_getscheduler(0)
    why = run_defaults.probe_fifo()
    assert why is None or "SCHED_FIFO 80 refused" in why
    assert os.sched_getscheduler(0) == policy
    assert [t for t in threading.enumerate() if t.name == "msbs-fifo-probe"] == []
    assert run_defaults.probe_latency("/no/such/device") == "/no/such/device does not exist"
    assert run_defaults.cpu_count() >= 1


# ------------------------------------------------------------------ the printed summary


def test_the_printed_summary_never_says_none_and_names_each_failure(
    capsys: pytest.CaptureFixture[str],
) -> None:
    failures = [Failure("left_gap", "the rod left the coil gap at step 5")]
    s: dict[str, object] = {
        "preset": "paper-sim",
        "scenario": "square",
        "controller": "pid",
        "planned_steps": 1000,
        "dt": 0.0005,
        "mode": "real time",
        "compose": "all",
        "steps": 0,
        "complete": False,
        "held_in_gap": False,
        "small_signal_stable": True,
        "swing_mm": None,  # no data: too short for the metrics
        "sim_s": 0.0,
        "wall_s": 0.0,
        "steps_per_s": None,
        "commands_in_time_pct": None,
        "safe_output_cycles": None,
        "bag": None,
        "note": None,
        "nodes": {"plant": {"step": "5", "estopped": "false"}},
        "verdict": verdict_record(failures, 5.0),
        "exit_code": EXIT_FAILED,
        "failure": failure_text(failures),
    }
    run_summary.print_summary(s)
    out = capsys.readouterr().out
    assert "None" not in out
    assert "swing_mm: n/a" in out and "bag:" not in out  # no bag: not printed at all
    assert "verdict: FAILED (exit 3); late commands allowed up to 5 %" in out
    assert "left_gap: the rod left the coil gap at step 5" in out


# ------------------------------------------------------------------ the same from a bag


def write_bag(
    path: Path,
    n: int = 400,
    out_at: int | None = None,
    zero_from: int | None = None,
    diagnostics: dict[str, dict[str, str]] | None = None,
    estop: str | None = None,
) -> Path:
    """A real-time bag (no /clock) of `n` steps: the rod out of the gap from `out_at`,
    the coil at 0 V from `zero_from`, the plant's /diagnostics and /msbs/safety if given."""
    store = bag.typestore()
    t = store.types

    def header(k: int) -> Any:
        return t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=k * 500_000), frame_id=""
        )

    def voltage(k: int) -> float:
        return 0.0 if zero_from is not None and k >= zero_from else 1.0 + 0.001 * k

    def messages() -> Iterator[tuple[str, int, Any]]:
        for k in range(n):
            ns = k * 500_000
            yield (
                "/msbs/plant/state",
                ns,
                t["msbs_interfaces/msg/PlantState"](
                    header=header(k),
                    step=k,
                    position=0.1,
                    velocity=0.0,
                    current=1.0,
                    voltage=voltage(k - 1) if k else 0.0,
                    em_force=0.0,
                    disturbance=0.0,
                    in_gap=out_at is None or k < out_at,
                    current_limited=False,
                ),
            )
            yield (
                "/msbs/coil/current",
                ns,
                t["msbs_interfaces/msg/CoilCurrent"](
                    header=header(k), sample_index=k, current=1.0, valid=True
                ),
            )
            yield (
                "/msbs/controller/command",
                ns,
                t["msbs_interfaces/msg/CoilCommand"](
                    header=header(k),
                    sample_index=k,
                    voltage=voltage(k),
                    current_reference=0.0,
                    compensation=0.0,
                    saturated=False,
                    safe_output=False,
                    status=0,
                    target=0.1,
                    compensation_mode=0,
                ),
            )
        if diagnostics:
            status = [
                t["diagnostic_msgs/msg/DiagnosticStatus"](
                    level=0,
                    name=name,
                    message="",
                    hardware_id="",
                    values=[
                        t["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in kv.items()
                    ],
                )
                for name, kv in diagnostics.items()
            ]
            yield (
                "/diagnostics",
                n * 500_000,
                t["diagnostic_msgs/msg/DiagnosticArray"](header=header(n), status=status),
            )
        if estop is not None:
            yield (
                "/msbs/safety",
                n * 500_000,
                t["msbs_interfaces/msg/SafetyState"](
                    header=header(n),
                    estopped=True,
                    rearm_pending=False,
                    rig_estop=False,
                    rig_local_estop=False,
                    reason=estop,
                ),
            )

    bag.write_messages(path, messages(), store=store)
    return path


def test_a_bag_without_reports_is_judged_on_its_states_and_says_so(tmp_path: Path) -> None:
    ok = report.bag_verdict(report.load_run(write_bag(tmp_path / "ok")), LIMIT)
    assert ok["status"] == "ok" and ok["from"] == "the bag's states"
    assert "late commands are not known" in ok["notes"][0]  # type: ignore[index]
    out = report.bag_verdict(report.load_run(write_bag(tmp_path / "out", out_at=250)), LIMIT)
    assert [f["kind"] for f in out["failures"]] == ["left_gap"]  # type: ignore[attr-defined]
    assert out["failures"][0]["text"] == "the rod left the coil gap at step 250 (0.125 s)"  # type: ignore[index]
    # The coil held at exactly 0 V from step 300 (its state 301 on), the latch on /msbs/safety.
    run = report.load_run(write_bag(tmp_path / "safe", zero_from=300, estop="~/estop called"))
    v = report.bag_verdict(run, LIMIT)
    assert [f["kind"] for f in v["failures"]] == ["safe_state", "estop"]  # type: ignore[attr-defined]
    assert "100 steps" in v["failures"][0]["text"]  # type: ignore[index]
    assert v["failures"][1]["text"].endswith("~/estop called")  # type: ignore[index]
    assert "from step 300" in v["notes"][0]  # type: ignore[index]


def test_zero_volt_runs_count_only_after_the_coil_was_driven() -> None:
    u = np.array([0.0] * 50 + [1.0, 2.0] + [0.0] * 19 + [1.0] + [0.0] * 25)
    assert report.zero_voltage_steps(u) == (25, 72)  # 19 in a row is not enough
    assert report.zero_voltage_steps(np.zeros(100)) == (0, -1)  # never driven: idle


def test_a_bags_recorded_diagnostics_give_the_plants_counts(tmp_path: Path) -> None:
    diag = {"plant": {"step": "399", "late_commands": "40", "in_gap": "true"}}
    run = report.load_run(write_bag(tmp_path / "d", diagnostics=diag))
    assert run.diagnostics_from == "/diagnostics" and run.diagnostics["plant"]["step"] == "399"
    v = report.bag_verdict(run, LIMIT)
    assert [f["kind"] for f in v["failures"]] == ["late_commands"]  # type: ignore[attr-defined]
    assert report.bag_verdict(run, 100.0)["status"] == "ok" and v["notes"] == []


def test_the_run_file_beside_the_bag_gives_msbs_runs_verdict(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_bag(tmp_path / "r")
    record = {
        "mode": "real time",
        "nodes": {"plant": {"step": "399", "late_commands": "0", "estopped": "True"}},
        "lost_nodes": [{"process": "controller", "exit_code": -9, "at_step": 200, "restarts": 0}],
    }
    (path / RUN_FILE).write_text(json.dumps(record))
    v = report.bag_verdict(report.load_run(path), LIMIT)
    assert v["from"] == RUN_FILE
    assert [f["kind"] for f in v["failures"]] == ["estop", "node_lost"]  # type: ignore[attr-defined]
    from msbs_bringup.cli import main

    assert main(["report", str(path), "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert f"verdict: r: FAILED (from {RUN_FILE})" in out
    assert "node_lost: controller exited with -9 at step 200 and was not brought back" in out
    assert "None" not in out
    table = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert table["r"]["verdict"]["status"] == "failed"
