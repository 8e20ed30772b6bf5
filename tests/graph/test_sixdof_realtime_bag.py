"""`msbs run --dof 6 --bag DIR` in real time (msbs_bringup.run_dof6_realtime with
msbs_bringup.record_dof6; docs/model-6dof.md Section 19), then `msbs report DIR` and `msbs
replay DIR` on its bag.

One 2 s run of the default layout (`--compose all`: the four nodes in one loop_container,
their loop topics read in the loop trace's 20 ms batches by the runner's monitor and by the
recorder alike) at the default 2 kHz, the y-step scenario (the metrics start after the
first second). The bag must hold every message the nodes sent on each loop topic (the
nodes' `sent:<topic>` against the bag's counts: 0 lacking, in the run's JSON and in the
report), and the report's figures must be the run's JSON's, key for key, but the run's
timing: both come from the same series (a step a topic lacks repeats the one before it,
the voltages are those the plant applied). The replay through the offline estimator and
controller gives the recorded commands exactly where the nodes computed every step.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from host_witness import retried_on_host_stall
from realtime_run import MsbsRun

from msbs.topics import SIXDOF_LOOP_TOPICS

pytestmark = pytest.mark.slow

DURATION_S = 2.0
STEPS = 4000  # 2 s at 2 kHz
# The run's own timing: the report has no wall clock of the run.
OWN = {"wall_s", "cpu_s", "real_time_factor", "real_time_factor_cpu"}


def _msbs(*argv: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    return subprocess.run(
        [exe, *argv], capture_output=True, text=True, timeout=timeout, check=False
    )


def _recorded_run(tmp_path: Path) -> tuple[Path, MsbsRun]:
    """The bag and the finished run of one real-time 6-DOF run with --bag (held: exit 0)."""
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    path = tmp_path / "rt"
    argv = [exe, "run", "--dof", "6", "--scenario", "y-step", "--duration", str(DURATION_S)]
    run = MsbsRun([*argv, "--bag", str(path), "--json"], tmp_path).finish()
    assert run.code == 0, run.err[-4000:]
    return path, run


def _check_the_bag(path: Path, out: dict[str, Any]) -> None:
    """The run's `graph.bag`: every loop topic holds all its node sent, nothing lost."""
    graph = out["graph"]
    assert graph["compose"] == "all" and graph["steps"] == STEPS, graph
    assert graph["monitor_traced"], graph  # the monitor read the loop trace
    summary = graph["bag"]
    assert summary["lost"] == [] and summary["steps"] == STEPS, summary
    for topic in SIXDOF_LOOP_TOPICS:
        c = summary["sent"][topic]
        assert c["sent"] >= STEPS - 1 and c["lacking"] == 0, (topic, c)
        assert c["recorded"] == c["sent"] == summary["counts"][topic], (topic, c)
    stored = json.loads((path / "msbs-recording.json").read_text())
    assert stored["sent"] == summary["sent"]
    print(f"bag: {summary['bytes']} bytes, {summary['counts']}; gaps {summary['step_gaps']}")


def _check_the_report(path: Path, out: dict[str, Any], dest: Path) -> dict[str, Any]:
    """`msbs report` on the bag: the run's figures, and what the bag lacks (0) said."""
    rep = _msbs("report", str(path), "--out", str(dest))
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "verdict: rt: held" in rep.stdout, rep.stdout[-3000:]
    for topic in SIXDOF_LOOP_TOPICS:
        assert f"recorded {topic}: " in rep.stdout and "0 lacking" in rep.stdout, rep.stdout
    report: dict[str, Any] = json.loads((dest / "metrics.json").read_text())["rt"]
    assert report["mode"] == "real time" and report["steps"] == STEPS, report["mode"]
    keys = (set(out) & set(report)) - OWN
    assert len(keys) > 20, keys
    differ = {k: (report[k], out[k]) for k in keys if report[k] != out[k]}
    assert not differ, differ
    assert report["held_in_gap"] is True and report["lost"] is None
    assert report["axes"]["y"]["swing_mm"] == out["axes"]["y"]["swing_mm"] > 0.0
    lacking = {t: r["lacking"] for t, r in report["recording"].items()}
    assert lacking == dict.fromkeys(SIXDOF_LOOP_TOPICS, 0), report["recording"]
    # The steps each topic lacked, filled as the runner filled them (its monitor's count).
    gaps = report["step_gaps"]
    missed = out["graph"]["monitor_missed"]
    assert all(gaps[t] == n for t, n in missed.items()), (gaps, missed)
    return report


@retried_on_host_stall()
def test_a_real_time_bag_gives_the_runs_figures_and_its_replay(tmp_path: Path) -> None:
    path, run = _recorded_run(tmp_path)
    _check_the_bag(path, run.out)
    report = _check_the_report(path, run.out, tmp_path / "report")
    ran = _msbs("replay", str(path), "--json", "--no-plot", "--out", str(tmp_path / "rp"))
    assert ran.returncode == 0, ran.stderr[-2000:]
    replay = json.loads(ran.stdout)
    assert replay["steps"] == STEPS, replay
    if not any(report["step_gaps"].values()):  # every step computed by the nodes
        assert replay["max_abs_diff"] == 0.0, replay
        assert replay["voltage_V"]["exact"] == STEPS * 10, replay
    else:  # a skipped step repeats the one before in the replay's inputs: said, a number
        assert isinstance(replay["max_abs_diff"], float), replay
    g = run.out["graph"]
    print(
        f"real-time bag: plant {g['plant_rate_hz']} Hz, late {g['late_commands']}, "
        f"y swing {report['axes']['y']['swing_mm']:.4g} mm, replay max diff "
        f"{replay['max_abs_diff']}"
    )


def test_a_real_time_bag_on_a_rig_is_refused(tmp_path: Path) -> None:
    ran = _msbs(
        "run", "--dof", "6", "--rig", "127.0.0.1:1", "--bag", str(tmp_path / "b"),
        "--duration", "0.2", timeout=120.0,
    )  # fmt: skip
    assert ran.returncode == 2, (ran.returncode, ran.stderr[-2000:])
    assert "--bag with --dof 6 --rig is not offered yet" in ran.stderr, ran.stderr[-2000:]
