"""Bags of the running graph: `msbs run --bag` in lockstep (MCAP and sqlite3) read back
with rosbags, `msbs report` on them, and the no-loss contract of a 60 s real-time run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import msbs_bag as bag
from msbs.loop.simulator import settings, simulate

pytestmark = pytest.mark.slow

TYPES = {
    "/msbs/plant/state": "msbs_interfaces/msg/PlantState",
    "/msbs/coil/current": "msbs_interfaces/msg/CoilCurrent",
    "/msbs/ccd/position": "msbs_interfaces/msg/PositionMeasurement",
    "/msbs/estimator/disturbance": "msbs_interfaces/msg/DisturbanceEstimate",
    "/msbs/controller/command": "msbs_interfaces/msg/CoilCommand",
}


def msbs(*args: str, timeout: float = 400.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "msbs_bringup.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# A loaded machine can stall a step past the plant's 0.5 s lockstep timeout, and the plant
# then resends the step (a documented duplicate); these tests want exact counts.
LOCKSTEP = ("--lockstep", "--set", "lockstep_timeout=60")


def record(path: Path, *extra: str, duration: float = 2.0) -> dict[str, Any]:
    proc = msbs(
        "run",
        "--json",
        "--quiet",
        "--scenario",
        "square",
        "--controller",
        "dfcf",
        "--duration",
        str(duration),
        "--bag",
        str(path),
        *extra,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "node logs in" in proc.stderr and "msbs-run" in proc.stderr  # --quiet says where
    return json.loads(proc.stdout)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_lockstep_bag_holds_every_step_with_the_right_types_and_values(
    tmp_path: Path, storage: str
) -> None:
    path = tmp_path / "run"
    record(path, *LOCKSTEP, "--storage", storage)
    info = bag.bag_info(path)
    assert info.complete and info.storage == storage
    steps = 4000
    for topic, msgtype in TYPES.items():
        assert info.topics[topic].msgtype == msgtype
        assert info.topics[topic].count == steps, topic
    assert info.topics["/clock"].count >= steps
    series = bag.read_series(path, topics=list(TYPES))
    st, cmd = series["/msbs/plant/state"], series["/msbs/controller/command"]
    np.testing.assert_array_equal(np.sort(st["step"]), np.arange(steps))
    np.testing.assert_array_equal(np.sort(cmd["sample_index"]), np.arange(steps))
    assert np.all(st["in_gap"]) and np.all((st["position"] > 0.1) & (st["position"] < 0.13))
    assert np.all(np.abs(cmd["voltage"]) <= 110.0)
    assert np.all(cmd["target"] == 0.12) and np.all(cmd["compensation_mode"] == 1)
    # Sim time: the plant's step k is stamped k * T_s.
    np.testing.assert_allclose(st["t"], st["step"] * 0.0005, atol=1e-9)
    # The same run offline gives the same trajectory, sample for sample.
    sim = simulate(settings("paper-sim", "square", "dfcf"), 2.0)
    order = np.argsort(st["step"])
    np.testing.assert_allclose(st["position"][order], sim.x, rtol=0, atol=1e-12)


def test_report_writes_plots_and_metrics_equal_to_msbs_sim(tmp_path: Path) -> None:
    path = tmp_path / "square-dfcf"
    record(path, *LOCKSTEP, duration=3.0)
    out = tmp_path / "report"
    proc = msbs("report", str(path), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert (out / "square-dfcf.png").stat().st_size > 10_000  # one figure per bag
    got = json.loads((out / "metrics.json").read_text())["square-dfcf"]
    want = simulate(settings("paper-sim", "square", "dfcf"), 3.0).metrics()
    for key in (
        "swing_mm",
        "max_dev_mm",
        "rms_dev_mm",
        "estimate_error_rms_N",
        "voltage_rms_V",
        "voltage_peak_V",
        "saturated_fraction",
        "voltage_rms_above_50Hz_V",
    ):
        assert got[key] == pytest.approx(want[key], rel=1e-9), key
    assert got["held_in_gap"] is True and got["complete"] is True
    # The bag says what produced it (custom_data), and the report shows it.
    assert "k_m=90.0" in proc.stdout and "msbs 0." in proc.stdout
    assert "swing_mm" in proc.stdout  # the table is printed


def test_report_refuses_a_bad_bag_path(tmp_path: Path) -> None:
    proc = msbs("report", str(tmp_path / "missing"), "--out", str(tmp_path / "r"))
    assert proc.returncode == 2
    assert "missing" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_sixty_seconds_real_time_lose_nothing(tmp_path: Path) -> None:
    """Every message each publisher counted as sent is in the bag (recorder RELIABLE)."""
    path = tmp_path / "rt60"
    # Not a timing test: a loaded machine's late commands are the verdict's, not this one's.
    s = record(path, "--late-limit", "100", duration=60.0)
    info = bag.bag_info(path)
    assert info.complete
    # Sent counts from every node's final report, so the comparison below covers it all.
    assert "final_reports_missing" not in s and "sent_unknown_for" not in s["recording"]
    sent = {}
    for node in s["nodes"].values():
        for key, value in node.items():
            if key.startswith("sent:/msbs/"):
                sent[key[5:]] = int(value)
    assert set(sent) == set(TYPES) | {"/msbs/balance/wrench"}  # the balance, by default
    print(
        "60 s real time, sent vs recorded:", {t: (n, info.topics[t].count) for t, n in sent.items()}
    )
    for topic, n in sent.items():
        assert n > 0 or topic == "/msbs/balance/wrench", topic
        assert info.topics[topic].count == n, topic
    # The balance: every output instant (200 Hz over 60 s, less the FIR's first span) gave
    # a reading, published or withheld and counted; a loaded real-time loop's gaps may
    # withhold many, but none may go missing unsaid.
    bal = s["nodes"]["balance"]
    accounted = int(bal["sent:/msbs/balance/wrench"]) + int(bal["withheld_readings"])
    assert 0.97 * 12000 <= accounted <= 12000, bal
