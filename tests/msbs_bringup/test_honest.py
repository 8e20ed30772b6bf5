"""Issue 17: effort metrics, verdicts with one meaning each, report on the step index,
bag provenance, readable plots and a CLI that says what it did (no ROS graph: the
lockstep graph's equality with `msbs sim` is in test_graph_bags.py)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

import msbs_bag as bag
from msbs.analysis import metrics
from msbs.loop.simulator import settings, simulate
from msbs_bag import meta as bag_meta
from msbs_bringup.cli import main
from msbs_report.report import format_meta, load_run

DT = 0.0005


# ------------------------------------------------------------------ metrics
def test_effort_of_known_voltages() -> None:
    t = np.arange(0, 2.0, DT)
    slow = 10.0 * np.sin(2 * np.pi * 10 * t)  # below 50 Hz: effort, no chatter
    fast = 4.0 * np.sin(2 * np.pi * 200 * t)  # above: all chatter
    e = metrics.effort(slow + fast, 110.0, DT)
    assert e["voltage_rms_V"] == pytest.approx(math.sqrt(50 + 8), rel=1e-6)
    assert e["voltage_rms_above_50Hz_V"] == pytest.approx(math.sqrt(8), rel=1e-6)
    assert e["voltage_peak_V"] == pytest.approx(np.abs(slow + fast).max())
    assert e["saturated_fraction"] == 0.0
    clipped = np.clip(200 * np.sin(2 * np.pi * 1 * t), -110, 110)
    frac = metrics.effort(clipped, 110.0, DT)["saturated_fraction"]
    # |sin| >= 0.55 for 1 - 2 asin(0.55) / pi of the time
    assert frac == pytest.approx(1 - 2 * math.asin(0.55) / math.pi, abs=2e-3)


def test_estimate_error_skips_missing_estimates_and_says_so() -> None:
    t = np.arange(0, 3.0, DT)
    f_d = np.where(t > 1.5, 0.3, 0.0)
    f_hat = f_d + 0.01
    f_hat[3000:3010] = np.nan  # ten estimates lost (real time)
    m = metrics.compute(t, np.full(t.size, 0.12), 0.12, f_d, f_hat)
    assert m["estimate_error_rms_N"] == pytest.approx(0.01)
    assert m["estimate_samples"] == int(np.sum(t >= 1.0)) - 10
    assert "disturbance_est_rms_N" not in m
    none = metrics.compute(t, np.full(t.size, 0.12), 0.12, f_d, None)
    assert none["estimate_error_rms_N"] is None and "estimate_samples" not in none


def test_verdicts_have_their_own_names_and_meanings() -> None:
    """k_m = 105 V/N limit-cycles inside the gap (the paper's Fig. 8): held in the gap,
    but not small-signal stable; the old single `stable` is gone."""
    m = simulate(settings("paper-sim", "square", "dfcf", {"k_m": 105}), 4.0).metrics()
    assert m["held_in_gap"] is True and m["small_signal_stable"] is False
    assert "stable" not in m
    ok = simulate(settings("paper-sim", "square", "dfcf"), 2.0).metrics()
    assert ok["held_in_gap"] is True and ok["small_signal_stable"] is True


# ------------------------------------------------------------------ LESO effort
def test_leso_keeps_its_rejection_at_a_fraction_of_the_old_effort() -> None:
    """Noise on, 10 s square load. Before the estimate filter: 32.7 V rms (32.4 V above
    50 Hz) for 1.13 mm; now 8.5 V for 1.44 mm, still -92 % against the PID."""
    leso = simulate(settings("paper-sim", "square", "leso"), 10.0).metrics()
    pid = simulate(settings("paper-sim", "square", "pid"), 10.0).metrics()
    assert leso["voltage_rms_V"] < 10.0
    assert leso["voltage_rms_above_50Hz_V"] < 9.0
    assert leso["saturated_fraction"] == 0.0
    assert metrics.reduction(pid["swing_mm"], leso["swing_mm"]) > 0.9
    # The issue's bound: within 1.5x the voltage rms of the oracle (the true disturbance,
    # the same current loop): measured 1.36x on the square load, 0.73x on the random.
    for scenario in ("square", "random"):
        ours = (
            leso
            if scenario == "square"
            else simulate(settings("paper-sim", scenario, "leso"), 10.0).metrics()
        )
        oracle = simulate(settings("paper-sim", scenario, "oracle"), 10.0).metrics()
        assert ours["voltage_rms_V"] <= 1.5 * oracle["voltage_rms_V"], scenario
    unfiltered = simulate(
        settings("paper-sim", "square", "leso", {"leso_filter_cutoff": 0.0}), 10.0
    ).metrics()
    assert unfiltered["voltage_rms_V"] > 3 * leso["voltage_rms_V"]  # what the filter buys


# ------------------------------------------------------------------ report on a bag
def _fake_bag(path: Path, steps: int, stretch: float, store: bag.Typestore) -> None:
    """A real-time-like bag: states stamped on a wall clock `stretch` times slower than
    the nominal 0.5 ms period, the command's target, no estimate."""
    T = store.types
    msgs = []
    for k in range(steps):
        ns = int(k * DT * stretch * 1e9)
        hdr = T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=""
        )
        x = 0.12 + (1e-3 if k * DT >= 1.5 else 0.0)
        msgs.append(
            (
                "/msbs/plant/state",
                ns,
                T["msbs_interfaces/msg/PlantState"](
                    header=hdr,
                    step=k,
                    position=x,
                    velocity=0.0,
                    current=0.0,
                    voltage=110.0 if k % 4 == 0 else 1.0,
                    em_force=0.0,
                    disturbance=0.0,
                    in_gap=True,
                    current_limited=False,
                ),
            )
        )
        msgs.append(
            (
                "/msbs/coil/current",
                ns,
                T["msbs_interfaces/msg/CoilCurrent"](
                    header=hdr, sample_index=k, current=0.0, valid=True
                ),
            )
        )
        msgs.append(
            (
                "/msbs/controller/command",
                ns,
                T["msbs_interfaces/msg/CoilCommand"](
                    header=hdr,
                    sample_index=k,
                    voltage=0.0,
                    current_reference=0.0,
                    compensation=0.0,
                    saturated=False,
                    safe_output=False,
                    status=0,
                    target=0.12,
                    compensation_mode=0,
                ),
            )
        )
    bag.write_messages(path, msgs)


def test_report_uses_the_step_index_and_the_nominal_period(tmp_path: Path) -> None:
    path = tmp_path / "rt"
    _fake_bag(path, 6000, 1.1036, bag.typestore())  # 3 s stretched to 3.31 s of stamps
    run = load_run(path)
    m = run.metrics()
    assert m["sim_s"] == pytest.approx(3.0)
    assert run.t[-1] == pytest.approx(5999 * DT)
    assert m["swing_mm"] == pytest.approx(1.0)
    assert m["saturated_fraction"] == pytest.approx(0.25, abs=1e-3)
    assert m["complete"] is True  # no parameters stored: every step 0..n-1 is there
    assert "stores no parameters" in format_meta(run)


def test_report_reads_the_stored_parameters_and_planned_length(tmp_path: Path) -> None:
    path = tmp_path / "rt"
    _fake_bag(path, 2000, 1.0, bag.typestore())
    params = {
        "plant": {"preset": "paper-sim", "duration": 3.0, "control_period": DT, "u_max": 110.0}
    }
    bag_meta.stamp(path, params, "msbs run: test")
    meta = bag_meta.read(path)
    assert meta["parameters"] == params and meta["command"] == "msbs run: test"
    assert str(meta["version"]).startswith("0.")
    # 2000 of the 6000 planned steps (the stored duration): stopped early, refused ...
    from msbs_report.report import IncompleteBagError

    with pytest.raises(IncompleteBagError):
        load_run(path)
    # ... and, when asked for anyway, not complete.
    run = load_run(path, allow_incomplete=True)
    assert run.metrics()["complete"] is False
    assert "duration=3.0" in format_meta(run)


def test_stamp_refuses_a_bag_without_metadata(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    with pytest.raises(bag.BagReadError, match="no metadata.yaml"):
        bag_meta.stamp(tmp_path / "b", {}, "x")


def test_report_draws_one_figure_per_bag_and_a_comparison(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    store = bag.typestore()
    for name in ("a", "b"):
        _fake_bag(tmp_path / name, 2400, 1.0, store)
    out = tmp_path / "r"
    assert main(["report", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for png in ("a.png", "b.png", "compare.png"):
        assert (out / png).stat().st_size > 10_000
    assert "voltage_rms_V" in text and "held_in_gap" in text


# ------------------------------------------------------------------ CLI
def test_bare_sim_says_what_it_ran(capsys: pytest.CaptureFixture) -> None:
    assert main(["sim", "--duration", "1.5"]) == 0
    out = capsys.readouterr().out
    assert "scenario square" in out and "controller dfcf" in out and "paper-sim" in out
    for key in (*metrics.KEYS, "small_signal_stable", "held_in_gap"):
        assert key in out


def test_sim_json_has_effort_verdicts_and_settings(capsys: pytest.CaptureFixture) -> None:
    assert main(["sim", "--controller", "leso", "--duration", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "square" and out["controller"] == "leso"
    for key in (*metrics.KEYS, "small_signal_stable", "held_in_gap", "spectral_radius"):
        assert key in out
    assert out["voltage_rms_V"] > 0 and out["voltage_peak_V"] <= 110.0


def test_second_sweep_is_refused(capsys: pytest.CaptureFixture) -> None:
    assert main(["sim", "--duration", "1", "--sweep", "k_m=0,90", "--sweep", "k_p=1"]) == 2
    err = capsys.readouterr().err
    assert "one --sweep" in err and "k_p=1" in err


def test_sim_csv_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    c, p = tmp_path / "s.csv", tmp_path / "s.png"
    assert (
        main(["sim", "--duration", "1.5", "--sweep", "k_m=0,90", "--csv", str(c), "--plot", str(p)])
        == 0
    )
    rows = list(csv.reader(c.open()))
    assert rows[0] == ["k_m", "t", "x", "y", "current", "voltage", "f_d", "f_hat"]
    assert len(rows) == 1 + 2 * 3000 and {r[0] for r in rows[1:]} == {"0", "90"}
    assert p.stat().st_size > 20_000
    assert main(["sim", "--duration", "1", "--csv", str(tmp_path / "no" / "x.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_helps_show_defaults_scenarios_and_no_bench(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    from msbs_bringup.cli import COMMANDS

    top = capsys.readouterr().out
    listed = top.split("{", 1)[1].split("}", 1)[0].split(",")
    assert listed == list(COMMANDS) and "bench" not in listed  # only commands that exist
    for cmd in ("sim", "run"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        text = capsys.readouterr().out
        assert "(default: square)" in text and "(default: dfcf)" in text
        assert "0.3 N on 1 s" in text and "beyond the paper: LESO" in text
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "square-pid" in capsys.readouterr().out


def test_demo_refuses_an_unknown_case(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert (
        main(
            [
                "demo",
                "--only",
                "square_pid",
                "--bags",
                str(tmp_path / "b"),
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "square_pid" in err and "square-pid" in err
    assert not (tmp_path / "r").exists() and not (tmp_path / "b").exists()


def test_write_params_says_what_it_wrote(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "p.yaml"
    assert main(["run", "--controller", "leso", "--write-params", str(f)]) == 0
    out = capsys.readouterr().out
    assert str(f) in out and "controller leso" in out and "parameters)" in out
    assert "leso_filter_cutoff: 150.0" in f.read_text()


def test_progress_only_on_a_terminal() -> None:
    import io

    from msbs_bringup.progress import Progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    pipe, tty = io.StringIO(), Tty()
    for stream in (pipe, tty):
        p = Progress(4000, DT, stream, every=0.0)
        p.update(1999)
        p.done()
    assert pipe.getvalue() == ""
    assert "step 2000/4000, 1.00 s simulated" in tty.getvalue()


def test_a_run_stopped_early_is_not_complete(ros_context: object) -> None:
    """The runner's summary: 2160 of 20000 planned steps (Ctrl-C at 1.08 of 10 s) is
    held in the gap but not complete; the estimate error skips the missing estimate."""
    from msbs_bringup.run_monitor import Monitor

    values = settings("paper-sim", "square", "dfcf")
    mon = Monitor(ros_context, DT, estimates=True)
    try:
        for k in range(2160):
            mon.x[k], mon.f_d[k], mon.u[k] = 0.12, 0.0, 1.0
            if k != 2100:
                mon.f_hat[k] = 0.01
        early = mon.summary(values, last_step=19999)
        full = mon.summary(values, last_step=2159)
    finally:
        mon.close()
    assert early["complete"] is False and early["held_in_gap"] is True
    assert early["planned_steps"] == 20000 and early["steps"] == 2160
    assert full["complete"] is True
    assert early["estimate_error_rms_N"] == pytest.approx(0.01)
    assert early["voltage_rms_V"] == pytest.approx(1.0)


# ------------------------------------------------------------------ plots
def test_case_figure_estimate_over_truth_zoom_effort_and_no_estimate_for_the_pid() -> None:
    import matplotlib.pyplot as plt

    from msbs_report import plots
    from msbs_report.report import from_sim

    runs = [
        from_sim(simulate(settings("paper-sim", "square", c), 3.0), f"square-{c}")
        for c in ("pid", "leso")
    ]  # swings 16 mm and 0.7 mm: 20x apart
    fig, ax = plots.figure(runs, "Fig. 7: square load")
    try:
        assert set(ax) == {"dev", "zoom", "dist", "volt"}
        assert "Fig. 7: square load" in ax["dev"].get_title()
        labels = [ln.get_label() for ln in ax["dist"].get_lines()]
        assert not any(lb.startswith("square-pid") for lb in labels)  # the PID uses none
        assert any(lb.startswith("square-leso estimate") for lb in labels)
        # The estimate is drawn above the truth, which is lighter: an estimate that tracks
        # the load closely used to hide under the truth line (issue 25).
        truth = next(ln for ln in ax["dist"].get_lines() if "truth" in ln.get_label())
        assert truth.get_zorder() < min(
            ln.get_zorder() for ln in ax["dist"].get_lines() if ln is not truth
        )
        assert (truth.get_alpha() or 1.0) < 1.0
        est = next(ln for ln in ax["dist"].get_lines() if "leso estimate" in ln.get_label())
        assert len(est.get_xdata()) < len(runs[1].t) / 5  # thinned for display
        lo, hi = ax["zoom"].get_ylim()
        assert hi - lo < 3.0  # the zoom shows the LESO's millimetre, not the PID's 16
        assert "[V]" in ax["volt"].get_ylabel() and "[mm]" in ax["dev"].get_ylabel()
        assert all("V rms" in ln.get_label() for ln in ax["volt"].get_lines())
    finally:
        plt.close(fig)


def test_applied_voltage_is_the_next_states() -> None:
    """PlantState k holds period k-1's voltage: period k's is in state k+1, the last
    period's comes from elsewhere; a missing state leaves a gap, not a shifted value."""
    got = metrics.applied_voltage([0, 1, 2, 4, 5], [0.0, 1.0, 2.0, 4.0, 5.0], last=6.0)
    np.testing.assert_array_equal(got, [1.0, 2.0, np.nan, 5.0, 6.0])
    res = simulate(settings("paper-sim", "square", "leso"), 1.5)
    states = [0.0, *res.voltage[:-1]]  # what the plant publishes with state k
    np.testing.assert_array_equal(
        metrics.applied_voltage(range(len(states)), states, res.voltage[-1]), res.voltage
    )
