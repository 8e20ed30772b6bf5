"""`msbs report` on several bags and on incomplete ones (issue 11, item 5, report side):
one row per bag even when their folders share a name; a bag whose loop topics miss steps
is refused naming the topic, its count and the missing steps, unless --allow-incomplete,
which reports it flagged."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import msbs_bag as bag
from msbs.loop.simulator import settings, simulate
from msbs_report.report import (
    COMMAND,
    CURRENT,
    ESTIMATE,
    POSITION,
    STATE,
    STEP_FIELDS,
    run_names,
    step_gaps,
)

DURATION = 1.2  # the metrics start at 1 s
STEPS = 2400


def msbs(*args: str) -> subprocess.CompletedProcess[str]:
    """`msbs ...` as a user runs it (exit code, stdout, stderr)."""
    return subprocess.run(
        [sys.executable, "-m", "msbs_bringup.cli", *args],
        capture_output=True,
        text=True,
        timeout=400,
    )


def write_sim_bag(
    path: Path,
    duration: float = DURATION,
    drop: Callable[[str, int], bool] = lambda topic, k: False,
) -> None:
    """A lockstep bag as the graph records it (every loop topic and /clock, stamped with
    sim time), holding the `msbs sim` run of the square load with the DFCF, less the
    messages for which drop(topic, step) holds. No ROS: the test is about the report."""
    result = simulate(settings("paper-sim", "square", "dfcf"), duration)
    store = bag.typestore()
    T = store.types
    time_t, header_t = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    with bag.BagWriter(path, store=store) as out:
        for k in range(len(result.t)):
            ns = round(k * 0.0005 * 1e9)
            stamp = time_t(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            h = header_t(stamp=stamp, frame_id="")
            x, i, u = result.x[k], result.current[k], result.voltage[k]
            msgs = {
                "/clock": T["rosgraph_msgs/msg/Clock"](clock=stamp),
                STATE: T["msbs_interfaces/msg/PlantState"](
                    header=h,
                    step=k,
                    position=x,
                    velocity=0.0,
                    current=i,
                    voltage=u,
                    em_force=0.0,
                    disturbance=result.f_d[k],
                    in_gap=True,
                    current_limited=False,
                ),
                CURRENT: T["msbs_interfaces/msg/CoilCurrent"](
                    header=h, sample_index=k, current=i, valid=True
                ),
                POSITION: T["msbs_interfaces/msg/PositionMeasurement"](
                    header=h, sample_index=k, position=result.y[k], valid=True
                ),
                COMMAND: T["msbs_interfaces/msg/CoilCommand"](
                    header=h,
                    sample_index=k,
                    voltage=u,
                    current_reference=0.0,
                    compensation=0.0,
                    saturated=False,
                    safe_output=False,
                    status=0,
                    target=0.12,
                    compensation_mode=1,
                ),
                ESTIMATE: T["msbs_interfaces/msg/DisturbanceEstimate"](
                    header=h,
                    sample_index=k,
                    estimator="td",
                    position_filtered=x,
                    velocity=0.0,
                    acceleration=0.0,
                    em_force_estimate=0.0,
                    disturbance_estimate=result.f_hat[k],
                    valid=True,
                ),
            }
            for topic, msg in msgs.items():
                if topic != "/clock" and drop(topic, k):
                    continue
                msgtype = type(msg).__msgtype__
                out.add_topic(topic, msgtype)
                out.write(topic, ns, store.serialize_cdr(msg, msgtype))


@pytest.fixture
def lockstep_bag(tmp_path: Path) -> Path:
    path = tmp_path / "bags" / "square-dfcf"
    path.parent.mkdir()
    write_sim_bag(path)
    return path


def test_names_keep_bags_of_the_same_folder_name_apart(tmp_path: Path) -> None:
    assert run_names([tmp_path / "a" / "run", tmp_path / "b" / "run"]) == ["a/run", "b/run"]
    assert run_names([tmp_path / "x", tmp_path / "y"]) == ["x", "y"]
    assert run_names([tmp_path / "x", tmp_path / "x"]) == ["x", "x (2)"]


def _series(**steps: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    topics = {
        "state": STATE,
        "current": CURRENT,
        "position": POSITION,
        "command": COMMAND,
        "estimate": ESTIMATE,
    }
    out = {topics[k]: {STEP_FIELDS[topics[k]]: v, "log_time_ns": v} for k, v in steps.items()}
    return out


def test_step_gaps_lockstep_and_real_time() -> None:
    full = np.arange(10)
    some = np.array([0, 1, 2, 5, 6, 9, 9])  # a resent step 9 counts once
    clock = {"/clock": {"log_time_ns": full}}
    problems, notes = step_gaps(
        {**_series(state=full, current=full, position=some, command=full, estimate=full), **clock}
    )
    assert problems == ["/msbs/ccd/position: 6 of 10 steps, missing 4: 3..4, 7..8"]
    assert notes == []
    # Real time: the CCD's skipped samples are a note, a lost state is a problem.
    problems, notes = step_gaps(_series(state=some, current=full, position=some, command=some))
    assert problems == ["/msbs/plant/state: 6 of 10 steps, missing 4: 3..4, 7..8"]
    assert [n.split(":")[0] for n in notes] == [POSITION, COMMAND]
    # Shorter than the run: every topic misses its end.
    problems, _ = step_gaps(
        {**_series(state=full, current=full, position=full, command=full), **clock},
        expected_steps=12,
    )
    assert len(problems) == 4 and all(p.endswith("missing 2: 10..11") for p in problems)
    # A lockstep bag without commands says so.
    problems, _ = step_gaps({**_series(state=full, current=full, position=full), **clock})
    assert problems == [f"{COMMAND}: no messages (expected steps 0..9)"]


def test_two_bags_named_run_give_two_rows(lockstep_bag: Path, tmp_path: Path) -> None:
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        shutil.copytree(lockstep_bag, tmp_path / folder / "run")
    out = tmp_path / "report"
    proc = msbs(
        "report", str(tmp_path / "a" / "run"), str(tmp_path / "b" / "run"), "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr
    table = json.loads((out / "metrics.json").read_text())
    assert list(table) == ["a/run", "b/run"]
    assert table["a/run"] == table["b/run"]
    rows = [ln.split()[0] for ln in proc.stdout.splitlines() if ln.startswith(("a/", "b/"))]
    assert rows == ["a/run", "b/run"]


def test_an_incomplete_bag_is_refused_naming_topics_counts_and_steps(
    lockstep_bag: Path, tmp_path: Path
) -> None:
    # The recorder stopped early for the states and lost a burst of CCD samples.
    short = tmp_path / "short"
    write_sim_bag(
        short,
        drop=lambda topic, k: (
            (topic == STATE and k >= 2000) or (topic == POSITION and 100 <= k < 150)
        ),
    )
    out = tmp_path / "report"
    proc = msbs("report", str(short), "--out", str(out))
    assert proc.returncode == 1
    assert f"bag {short}: incomplete" in proc.stderr
    assert f"{STATE}: 2000 of 2400 steps, missing 400: 2000..2399" in proc.stderr
    assert f"{POSITION}: 2350 of 2400 steps, missing 50: 100..149" in proc.stderr
    assert "--allow-incomplete" in proc.stderr and "Traceback" not in proc.stderr
    assert not (out / "metrics.json").exists()
    # Asked for, it is reported and flagged in the table and in metrics.json.
    proc = msbs("report", str(short), "--out", str(out), "--allow-incomplete")
    assert proc.returncode == 0, proc.stderr
    assert "WARNING: short is incomplete" in proc.stderr
    assert "INCOMPLETE" in proc.stdout
    m = json.loads((out / "metrics.json").read_text())["short"]
    assert m["complete"] is False
    assert m["missing_steps"][0].startswith(f"{STATE}: 2000 of 2400")


def test_a_bag_shorter_than_its_duration_is_refused(lockstep_bag: Path, tmp_path: Path) -> None:
    proc = msbs(
        "report", str(lockstep_bag), "--out", str(tmp_path / "r"), "--duration", str(DURATION)
    )
    assert proc.returncode == 0, proc.stderr  # complete: every topic holds 0..2399
    got = json.loads((tmp_path / "r" / "metrics.json").read_text())["square-dfcf"]
    want = simulate(settings("paper-sim", "square", "dfcf"), DURATION).metrics()
    for key in ("swing_mm", "max_dev_mm", "rms_dev_mm", "estimate_error_rms_N"):
        assert got[key] == pytest.approx(want[key], rel=1e-12), key
    proc = msbs("report", str(lockstep_bag), "--out", str(tmp_path / "r"), "--duration", "1.5")
    assert proc.returncode == 1
    for topic in (STATE, CURRENT, POSITION, COMMAND, ESTIMATE):
        assert f"{topic}: {STEPS} of 3000 steps, missing 600: 2400..2999" in proc.stderr
