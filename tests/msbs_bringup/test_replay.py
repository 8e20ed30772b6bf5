"""`msbs replay`: a bag's CCD positions and currents into an estimator and controller."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import msbs_bag as bag
from msbs.loop.simulator import settings, simulate
from msbs_bringup.cli import main
from msbs_report.replay import load, replay, replay_settings


def _msg(store, name: str, **fields):
    cls = store.types[f"msbs_interfaces/msg/{name}"]
    time = store.types["builtin_interfaces/msg/Time"]
    header = store.types["std_msgs/msg/Header"]
    k = fields["sample_index"]
    return cls(
        header=header(stamp=time(sec=k // 2000, nanosec=(k % 2000) * 500_000), frame_id=""),
        **fields,
    )


def sensor_bag(path: Path, controller: str, duration: float, commands: bool) -> list[float]:
    """What a recorder node subscribed to the sensor topics (and the commands) writes,
    from an offline run: sample k's CCD position and current, and the command. The
    current noise is off, so the plant's current (what SimResult keeps) is what the
    controller saw. Returns the offline run's voltages."""
    res = simulate(settings("paper-sim", "random", controller, {"current_noise": 0.0}), duration)
    store = bag.typestore()
    msgs = []
    for k, (y, i, u) in enumerate(zip(res.y, res.current, res.voltage, strict=True)):
        t = k * 500_000
        msgs.append(
            (
                "/msbs/ccd/position",
                t,
                _msg(store, "PositionMeasurement", sample_index=k, position=y, valid=True),
            )
        )
        msgs.append(
            (
                "/msbs/coil/current",
                t,
                _msg(store, "CoilCurrent", sample_index=k, current=i, valid=True),
            )
        )
        if commands:
            msgs.append(
                (
                    "/msbs/controller/command",
                    t,
                    _msg(
                        store,
                        "CoilCommand",
                        sample_index=k,
                        voltage=u,
                        current_reference=0.0,
                        compensation=0.0,
                        saturated=False,
                        safe_output=False,
                        status=0,
                        target=0.12,
                        compensation_mode=2 if controller == "leso" else 1,
                    ),
                )
            )
    bag.write_messages(path, msgs, storage="sqlite3")
    return res.voltage


def test_a_sensor_only_bag_replays_to_the_offline_commands(tmp_path: Path) -> None:
    path = tmp_path / "rec"
    voltage = sensor_bag(path, "leso", 1.0, commands=True)
    rec = load(path)
    assert rec.estimator is None and np.all(np.isnan(rec.f_d))  # no estimates, no state
    values, notes = replay_settings(rec, None, "leso", {"current_noise": 0.0})
    assert any("paper-sim" in n for n in notes)
    out = replay(rec, values)
    np.testing.assert_array_equal(out.voltage, np.asarray(voltage))
    assert np.all(np.isnan(rec.estimate)) and len(out.estimate) == 2000


def test_replay_refuses_a_bag_without_sensor_samples(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(["replay", str(tmp_path / "missing"), "--no-plot"]) == 2
    assert "missing" in capsys.readouterr().err
    path = tmp_path / "commands-only"
    store = bag.typestore()
    bag.write_messages(
        path,
        [
            (
                "/msbs/controller/command",
                0,
                _msg(
                    store,
                    "CoilCommand",
                    sample_index=0,
                    voltage=1.0,
                    current_reference=0.0,
                    compensation=0.0,
                    saturated=False,
                    safe_output=False,
                    status=0,
                    target=0.12,
                    compensation_mode=0,
                ),
            )
        ],
    )
    assert main(["replay", str(path), "--no-plot"]) == 2
    assert "no CCD positions" in capsys.readouterr().err


def test_replay_refuses_a_target_that_is_not_the_bags(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = tmp_path / "rec"
    sensor_bag(path, "leso", 0.2, commands=True)
    assert (
        main(
            [
                "replay",
                str(path),
                "--preset",
                "rig",
                "--controller",
                "leso",
                "--no-plot",
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "target" in err and "0.12" in err


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["dfcf", "leso"])
def test_replay_of_a_lockstep_bag_reproduces_its_commands_exactly(
    tmp_path: Path, controller: str
) -> None:
    path = tmp_path / f"square-{controller}"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "run",
            "--lockstep",
            "--set",
            "lockstep_timeout=60",
            "--quiet",
            "--scenario",
            "square",
            "--controller",
            controller,
            "--duration",
            "1.5",
            "--bag",
            str(path),
            "--timeout",
            "300",
        ],
        capture_output=True,
        text=True,
        timeout=400,
    )  # a loaded machine: generous bounds
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "replay"
    # The offline cores and, in lockstep, the estimator and controller nodes themselves.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "replay",
            str(path),
            "--out",
            str(out),
            "--json",
            "--through-nodes",
            "lockstep",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    nodes = summary["through_nodes"]
    assert nodes["exit_codes"] == {"disturbance_estimator": 0, "controller": 0}
    for key in ("voltage_V", "current_reference_A", "estimate_N"):
        assert nodes["against_offline_replay"][key]["exact"] == 3000, key
        assert nodes["against_recorded"][key]["exact"] == 3000, key
    assert summary["controller"] == controller and summary["warnings"] == []
    for key in ("voltage_V", "current_reference_A", "estimate_N"):
        assert summary[key]["compared"] == 3000, key
        assert summary[key]["exact"] == 3000 and summary[key]["max_abs_diff"] == 0.0, key
    assert (out / "replay.png").stat().st_size > 10_000
    doc = json.loads((out / "replay.json").read_text())
    assert doc["series"]["voltage_replayed"] == doc["series"]["voltage_recorded"]
    # Other gains on the same samples command something else, and the report says so.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "replay",
            str(path),
            "--out",
            str(out),
            "--json",
            "--no-plot",
            "--set",
            "k_p=450",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout)["voltage_V"]["max_abs_diff"] > 0.01
