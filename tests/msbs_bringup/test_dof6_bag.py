"""`msbs run --dof 6 --lockstep --bag DIR`, then `msbs report DIR` and `msbs replay DIR` on
it (docs/model-6dof.md Section 19): the bag holds every step of the five loop topics, its
report is `msbs sim --dof 6 --json`'s figures for the same settings (and its coil and
wrench tables those of the offline run), its replay through the offline estimator and
controller gives the recorded commands; a bad path or a one-axis bag gets a clear error.

One 1.2 s lockstep run (the y-step scenario with the square x-load from 0.1 s; the metrics
start after the first second, so 1 s would leave them empty), shared by the tests.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import msbs_bag as bag
from msbs.sixdof.simulator import settings_6dof, simulate_6dof
from msbs.topics import SIXDOF_LOOP_TOPICS
from msbs_bag import meta as bag_meta
from msbs_report.replay_dof6 import replay_dof6
from msbs_report.report_dof6 import coil_table, load_dof6, wrench_table

CASE = ["--dof", "6", "--scenario", "y-step", "--duration", "1.2"]
SETS = ["--set", "disturbance_start=0.1", "--set", "disturbance=square"]
STEPS = 2400
# The graph's own figures (msbs_bringup.run_dof6): timing, the plant's table alone, the
# K tables' condition number to 6 digits and roll's rate to rounding (checked apart).
OWN = {
    "wall_s",
    "cpu_s",
    "real_time_factor",
    "real_time_factor_cpu",
    "table_nodes",
    "condition_number_max",
    "roll",
}


def _msbs(*argv: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    return subprocess.run(
        [exe, *argv], capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The bag of one lockstep run and the run's JSON."""
    path = tmp_path_factory.mktemp("dof6") / "run"
    ran = _msbs("run", "--lockstep", "--bag", str(path), *CASE, *SETS, "--json")
    assert ran.returncode == 0, ran.stderr[-3000:]
    return path, json.loads(ran.stdout)


def test_the_bag_holds_every_step_of_every_loop_topic(
    recorded: tuple[Path, dict[str, Any]],
) -> None:
    path, out = recorded
    summary = out["graph"]["bag"]
    assert summary["lost"] == [] and summary["steps"] == STEPS, summary
    info = bag.bag_info(path)
    assert info.complete
    for topic in SIXDOF_LOOP_TOPICS:
        assert info.topics[topic].count == STEPS, (topic, info.topics[topic])
    assert info.topics["/diagnostics"].count > 0
    stored = json.loads((path / "msbs-recording.json").read_text())
    assert stored["counts"] == {t: i.count for t, i in info.topics.items()}
    meta = bag_meta.read(path)
    assert bag_meta.value(meta, "lockstep") is True
    assert "6 DOF" in str(meta["command"])
    print(f"bag: {summary['bytes']} bytes, counts {summary['counts']}")


def test_the_report_is_the_offline_run(
    recorded: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    path, _out = recorded
    rep = _msbs("report", str(path), "--out", str(tmp_path))
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "verdict: run: held" in rep.stdout and (tmp_path / "run.png").is_file()
    report = json.loads((tmp_path / "metrics.json").read_text())["run"]
    sim = _msbs("sim", *CASE, *SETS, "--json")
    assert sim.returncode == 0, sim.stderr[-2000:]
    offline: dict[str, Any] = json.loads(sim.stdout)
    keys = (set(offline) & set(report)) - OWN
    assert len(keys) > 20
    differ = {k: (report[k], offline[k]) for k in keys if report[k] != offline[k]}
    assert not differ, differ
    assert report["axes"] == offline["axes"]
    # Figures, not None: the 0.2 s after the metrics' first second are in them.
    assert all(isinstance(report["axes"][a]["rms_dev_mm"], float) for a in ("x", "y", "z"))
    assert report["axes"]["x"]["swing_mm"] > 0.0
    assert report["condition_number_max"] == pytest.approx(offline["condition_number_max"], 1e-5)
    assert report["roll"]["rate_max_rad_s"] == pytest.approx(offline["roll"]["rate_max_rad_s"])
    # The coils' and the wrench's tables: the offline run's, computed alike.
    over = {"disturbance_start": 0.1, "disturbance": "square"}
    values = settings_6dof("paper-sim", "y-step", "dfcf", over)
    res = simulate_6dof(values, 1.2, check=False)
    run = load_dof6(path)
    assert np.array_equal(run.result.voltages, res.voltages)
    assert report["coils"] == coil_table(res)
    assert report["wrench"] == wrench_table(res, run.estimated)


def test_the_replay_gives_the_recorded_commands(recorded: tuple[Path, dict[str, Any]]) -> None:
    path, _out = recorded
    summary, replayed, _recorded = replay_dof6(path)
    assert summary["steps"] == STEPS
    assert summary["max_abs_diff"] == 0.0, summary
    assert replayed["voltage_V"].shape == (STEPS, 10)
    ran = _msbs("replay", str(path), "--json", "--no-plot", "--out", str(path.parent / "rp"))
    assert ran.returncode == 0, ran.stderr[-2000:]
    assert json.loads(ran.stdout)["voltage_V"]["exact"] == STEPS * 10
    # Other gains on the same samples: the commands differ, by a named amount.
    other, _r, _c = replay_dof6(path, {"lateral_k_p": 30.0})
    assert isinstance(other["max_abs_diff"], float) and other["max_abs_diff"] > 0.0


def _one_axis_bag(path: Path) -> Path:
    t = bag.typestore().types
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
    )
    state = t["msbs_interfaces/msg/PlantState"](
        header=header, step=0, position=0.01, velocity=0.0, current=1.0, voltage=0.0,
        em_force=0.0, disturbance=0.0, in_gap=True, current_limited=False,
    )  # fmt: skip
    bag.write_messages(path, [("/msbs/plant/state", 0, state)])
    return path


def test_a_bad_path_or_a_one_axis_bag_is_named(tmp_path: Path) -> None:
    missing = _msbs("report", str(tmp_path / "nothing"), "--out", str(tmp_path / "r"))
    assert missing.returncode == 2 and "nothing" in missing.stderr, missing.stderr
    one = _one_axis_bag(tmp_path / "one")
    with pytest.raises(bag.BagReadError, match="a one-axis bag"):
        load_dof6(one)
    with pytest.raises(bag.BagReadError, match="a one-axis bag"):
        replay_dof6(one)
    with pytest.raises(bag.BagReadError, match="no such bag"):
        load_dof6(tmp_path / "nothing")
