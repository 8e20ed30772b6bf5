"""The bench's own arithmetic (bench/): the floor segment run in its own process, the
floor pooled around a row, the ratio of a row's late commands to the floor's late wakes,
and the CPU per control period in the window the loop ran. No timing is asserted here
(speed figures live in bench/ only)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import bench_graph
import bench_wakeup
from common import Sampled


def test_a_floor_segment_runs_in_its_own_process_with_normal_scheduling() -> None:
    seg = bench_wakeup.segment(0, -1, 0.05)
    assert seg["scheduling"] == "other" and seg["cpu_dma_latency"] == "system"
    assert seg["refused"] == []
    assert len(seg["latencies_ns"]) == 100  # 0.05 s at 2 kHz
    assert all(x >= 0 for x in seg["latencies_ns"])  # never woken before the deadline


def test_summary_counts_wakes_strictly_later_than_each_threshold() -> None:
    lat = [0] * 90 + [250_000] * 5 + [250_001] * 3 + [600_000] * 2  # ns, 100 wakes
    s = bench_wakeup.summary(lat)
    assert s["wakes"] == 100
    assert s["late_150us_pct"] == pytest.approx(10.0)
    assert s["late_250us_pct"] == pytest.approx(5.0)  # 250 us exactly is not late
    assert s["late_500us_pct"] == pytest.approx(2.0)
    assert s["p50_us"] == 0.0 and s["max_us"] == 600.0


def _run(steps: int, late: int, p99: float) -> dict[str, object]:
    return {
        "steps": steps,
        "late_commands": late,
        "scheduling": "fifo 80",
        "cpu_dma_latency": "0 us",
        "plant_rate_hz": 1990.0,
        "sample_to_command_us_p50": 150.0,
        "sample_to_command_us_p99": p99,
        "loop_us_p50": 160.0,
        "loop_us_p99": 300.0,
        "tick_jitter_us_p99": 90.0,
        "load_1min": 3.0,
        "processes": {"plant_sim": {"cpu_us_per_cycle": 150.0}},
    }


def _segment(late: int, wakes: int) -> dict[str, object]:
    return {
        "scheduling": "fifo 80",
        "cpu_dma_latency": "0 us",
        "refused": [],
        "latencies_ns": [300_000] * late + [20_000] * (wakes - late),
        "load_1min": 3.0,
        "busy_pct": 50.0,
    }


def test_the_ratio_is_the_late_command_share_over_the_floors_late_wake_share() -> None:
    floor = bench_wakeup.floor_of([_segment(10, 1000), _segment(0, 1000)])  # 0.5 % pooled
    assert floor["wakes"] == 2000 and floor["late_250us_pct"] == pytest.approx(0.5)
    assert [s["late_pct"] for s in floor["segments"]] == pytest.approx([1.0, 0.0])
    row = bench_graph.row_result(
        "processes rt",
        "none",
        "events",
        True,
        False,
        [_run(10000, 150, 400.0), _run(10000, 50, 600.0)],
        floor,
        bench_wakeup.floor_of([_segment(10, 1000), _segment(0, 1000), _segment(30, 2000)]),
    )
    assert row["late_commands_pct"] == pytest.approx(1.0)  # 200 of 20000, pooled
    assert row["ratio"] == pytest.approx(2.0) and row["ratio_at_least"] is None
    # 10 late wakes: the exact 95 % Poisson interval of the count is 4.80-18.39 wakes.
    assert row["floor_late_wakes"] == 10
    assert row["ratio_interval_95"] == pytest.approx([1.0 / 0.9195, 1.0 / 0.2398], rel=1e-3)
    assert row["sample_to_command_us_p99"] == [400.0, 600.0]  # the range over runs
    assert row["target_ratio"] == 4.0 and bench_graph.ratio_text(row) == "2x [1.09-4.17]"
    # Over the run's whole floor: 40 late wakes in 4000, 1 %.
    assert row["run_ratio"]["ratio"] == pytest.approx(1.0)
    assert row["run_ratio"]["floor_late_wakes"] == 40
    assert bench_graph.run_ratio_text(row).endswith("(40 of 4000 wakes late)")


def test_a_floor_without_late_wakes_gives_a_lower_bound_not_a_division_by_zero() -> None:
    floor = bench_wakeup.floor_of([_segment(0, 4000)])
    row = bench_graph.row_result(
        "all rt", "all", "events", True, False, [_run(10000, 10, 300.0)], floor
    )
    assert row["ratio"] is None
    assert row["ratio_at_least"] == pytest.approx(0.1 / 0.025)  # one wake in 4000
    # No upper end; the lower end from the count's upper bound, 3.69 wakes in 4000.
    lo, hi = row["ratio_interval_95"]
    assert hi is None and lo == pytest.approx(0.1 / (100 * 3.689 / 4000), rel=1e-3)
    assert bench_graph.ratio_text(row) == ">4x [>1.08]"


def test_cpu_per_period_counts_only_the_window_the_loop_ran() -> None:
    rec = Sampled()
    rec.exe = "plant_sim"
    # 1 s of start-up at 100 % CPU, then 2 s of the loop at 40 %, then 1 s idle.
    rec.series = [(0.0, 0.0), (1.0, 1.0), (2.0, 1.4), (3.0, 1.8), (4.0, 1.8)]
    assert rec.cpu_at(1.5) == pytest.approx(1.2)
    f = rec.figures((1.0, 3.0), 2000.0)
    assert f["run_cpu_pct"] == pytest.approx(40.0)
    assert f["cpu_us_per_cycle"] == pytest.approx(200.0)  # 0.8 s / 4000 periods
    assert f["cpu_pct"] == pytest.approx(45.0)  # over its whole life
    assert "cpu_us_per_cycle" not in rec.figures(None, 2000.0)


def test_a_run_without_figures_is_listed_not_pooled() -> None:
    floor = bench_wakeup.floor_of([_segment(5, 1000)])
    failed = {"failure": "exit 1: the plant did not start within 30 s"}
    row = bench_graph.row_result(
        "processes", "none", "events", False, False, [failed, _run(10000, 100, 900.0)], floor
    )
    assert row["steps"] == 10000 and row["ratio"] == pytest.approx(2.0)
    assert row["failures"] == [failed["failure"]]
    alone = bench_graph.row_result("processes", "none", "events", False, False, [failed], floor)
    assert "steps" not in alone and bench_graph.ratio_text(alone) == "failed"


def test_a_run_whose_plant_never_stepped_gives_its_failure_only() -> None:
    never = {
        "nodes": {"plant": {"sent:/msbs/plant/state": "0", "late_commands": "0"}, "controller": {}}
    }
    assert bench_graph.run_figures(never, "exit 1: the plant did not start within 30 s", {}) == {
        "failure": "exit 1: the plant did not start within 30 s"
    }
    assert bench_graph.run_figures({}, None, {}) == {
        "failure": "the plant's final diagnostics did not arrive"
    }
    ran = {
        "nodes": {
            "plant": {
                "sent:/msbs/plant/state": "4000",
                "late_commands": "40",
                "mean_rate_hz": "1990",
                "deadline_misses": "3",
                "scheduling": "fifo 80",
                "cpu_dma_latency": "0 us",
            },
            "controller": {"sample_to_command_p99_us": "300", "safe_cycles": "2"},
        }
    }
    r = bench_graph.run_figures(ran, None, {})
    assert r["commands_in_time_pct"] == pytest.approx(99.0) and r["steps"] == 4000
    assert r["sample_to_command_us_p99"] == 300.0 and r["failure"] is None


def test_interleaved_runs_each_job_between_floor_segments_of_its_own() -> None:
    order: list[str] = []

    def job(label: str) -> Callable[[], str]:
        def run() -> str:
            order.append(label)
            return label + " ran"

        return run

    out, whole = bench_wakeup.interleaved(
        (0, -1), [("a", job("a")), ("b", job("b"))], 0.01, rounds=2
    )
    assert order == ["a", "b", "a", "b"]
    runs_a, floor_a = out["a"]
    assert runs_a == ["a ran", "a ran"]
    # Segments 0..4 around a, b, a, b: a has 0, 1, 2, 3; b has 1, 2, 3, 4; 20 wakes each.
    assert floor_a["wakes"] == 80 and out["b"][1]["wakes"] == 80
    assert floor_a["scheduling"] == "other" and len(floor_a["segments"]) == 4
    # The run's whole floor: all five segments.
    assert whole["wakes"] == 100 and len(whole["segments"]) == 5


def test_a_default_row_is_held_against_issue_22s_target_with_its_bag() -> None:
    floor = bench_wakeup.floor_of([_segment(2, 1000)])
    run = {**_run(10000, 50, 400.0), "verdict": "ok", "bag_lost": 0, "chosen": "msbs run: x"}
    row = bench_graph.row_result("default", None, "events", None, True, [run], floor)
    assert row["target_in_time_pct"] == 99.0 and row["commands_in_time_pct"] == 99.5
    assert row["in_time_met"] is True and row["bag_lost"] == 0 and row["chosen"] == ["msbs run: x"]
    assert row["target_ratio"] is None  # no --compose given: no issue 14 ratio target
    lossy = {**run, "bag_lost": 3}
    row = bench_graph.row_result("default", None, "events", None, True, [run, lossy], floor)
    assert row["bag_lost"] == 3 and row["in_time_met"] is False  # in time, but lost some
    assert "NOT met (99.50 % in time, 3 messages lost; verdicts ok, ok)" in (
        bench_graph.target_text(row)
    )
    late = {**run, "late_commands": 600, "verdict": "failed"}
    loaded = bench_graph.row_result("default + load", None, "events", None, True, [late], floor)
    assert loaded["target_in_time_pct"] == 95.0 and loaded["in_time_met"] is False  # 94 %
    assert (
        bench_graph.row_result("all rt", "all", "events", True, False, [run], floor)[
            "target_in_time_pct"
        ]
        is None
    )  # the other rows have issue 14's ratio targets only


def test_run_figures_keep_the_choice_the_verdict_and_the_bags_losses() -> None:
    s = {
        "nodes": {
            "plant": {
                "sent:/msbs/plant/state": "4000",
                "late_commands": "40",
                "mean_rate_hz": "1990",
                "deadline_misses": "3",
            },
            "controller": {},
        },
        "compose": "all",
        "chosen": {"why": "msbs run: real time, --compose all"},
        "verdict": {"status": "ok", "failures": []},
        "exit_code": 0,
        "recording": {"lost": {"/msbs/coil/current": 2, "/msbs/ccd/position": 1}},
    }
    r = bench_graph.run_figures(s, None, {})
    assert (r["compose"], r["verdict"], r["exit_code"], r["bag_lost"]) == ("all", "ok", 0, 3)
    assert r["chosen"] == "msbs run: real time, --compose all"
    del s["recording"]
    assert bench_graph.run_figures(s, None, {})["bag_lost"] is None  # no bag: not known


def test_the_load_runs_its_busy_processes_only_inside_the_block() -> None:
    import os
    import time

    before = set(os.listdir("/proc"))
    with bench_graph.cpu_load(2):
        # A process started is not yet exec'd python (its cmdline is the parent's until
        # then): a full suite's listing once found one of the two. Wait, with a bound.
        deadline = time.monotonic() + 30.0
        while True:
            hogs = [
                p
                for p in set(os.listdir("/proc")) - before
                if p.isdigit() and b"while True" in _cmdline(p)
            ]
            if len(hogs) >= 2 or time.monotonic() > deadline:
                break
            time.sleep(0.01)
        assert len(hogs) == 2
    assert all(not os.path.exists(f"/proc/{p}") or _zombie_or_gone(p) for p in hogs)


def _cmdline(pid: str) -> bytes:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read()
    except OSError:
        return b""


def _zombie_or_gone(pid: str) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True
