"""`msbs run --dof 6 --lockstep --write-params FILE` and `--params-file FILE`
(msbs_bringup.run_dof6, msbs_bringup.params_file): the file written for some --set values
and read back runs what those --set values run, which is `msbs sim --dof 6`'s for them;
a file the 6-DOF graph cannot take is refused (exit 2) naming the node, the parameter or
the range, before anything starts. The real-time round trip:
tests/graph/test_run_dof6_realtime_params.py.

Each run is a `msbs` process of its own: the runner claims its own DDS domain.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import unclean_exits

from msbs_report.verdict import EXIT_OK, EXIT_REFUSED

# The graph's own figures (tests/graph/test_run_dof6.py): timing, the reported ones.
OWN = {"wall_s", "cpu_s", "real_time_factor", "real_time_factor_cpu", "table_nodes", "graph"}
# y-step (from 1 s, where the metrics' window starts), gains off their defaults, a seed:
# 2400 steps.
CASE = ("--scenario", "y-step", "--seed", "3", "--set", "k_p=600", "--set", "lateral_k_d=5")
DURATION = ("--duration", "1.2")


def _msbs(*argv: str, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    return subprocess.run(
        [exe, *argv], capture_output=True, text=True, timeout=timeout, check=False
    )


def _json(*argv: str) -> dict[str, Any]:
    ran = _msbs(*argv, "--json")
    assert ran.returncode == EXIT_OK, ran.stderr[-3000:]
    out: dict[str, Any] = json.loads(ran.stdout)
    return out


def _written(tmp_path: Path) -> Path:
    path = tmp_path / "dof6.yaml"
    ran = _msbs("run", "--dof", "6", "--lockstep", *CASE, "--write-params", str(path))
    assert ran.returncode == EXIT_OK, ran.stderr[-2000:]
    assert f"wrote {path}" in ran.stdout
    return path


@pytest.mark.slow
def test_a_written_sixdof_params_file_runs_what_its_set_values_run(tmp_path: Path) -> None:
    path = _written(tmp_path)
    doc = yaml.safe_load(path.read_text())
    assert set(doc) == {"plant", "pose_sensor", "disturbance_estimator", "controller"}
    ctrl = doc["controller"]["ros__parameters"]
    assert ctrl["k_p"] == 600.0 and ctrl["lateral_k_d"] == 5.0 and ctrl["lockstep"] is True
    assert doc["plant"]["ros__parameters"]["load_y"] == "step"
    assert doc["pose_sensor"]["ros__parameters"]["sensor_seed"] == 3

    from_file = _json("run", "--dof", "6", "--lockstep", "--params-file", str(path), *DURATION)
    from_set = _json("run", "--dof", "6", "--lockstep", *CASE, *DURATION)
    offline = _json("sim", "--dof", "6", *CASE, *DURATION)
    info = from_file["graph"]
    print(f"--params-file: {info['steps']} steps in {info['wall_s']:.1f} s")
    assert info["steps"] == 2400 and unclean_exits(info) == {}, info
    # The file names its case (scenario y-step, controller dfcf) as the options did.
    mine = {k: v for k, v in from_file.items() if k not in OWN}
    assert mine == {k: v for k, v in from_set.items() if k not in OWN}
    assert from_file["axes"]["y"]["swing_mm"] > 0.3  # the step moved the rod
    # The graph equals the offline loop but for its own figures (test_run_dof6).
    differ = {k for k in (set(mine) | set(offline)) - OWN if mine.get(k) != offline.get(k)}
    assert differ <= {"condition_number_max", "roll"}, differ
    assert (
        mine["axes"] == offline["axes"]
        and mine["roll"]["final_rad"] == offline["roll"]["final_rad"]
    )


def _edited(path: Path, node: str, name: str, value: object) -> Path:
    doc = yaml.safe_load(path.read_text())
    doc[node] = doc.pop(node) if node in doc else {"ros__parameters": {}}
    doc[node]["ros__parameters"][name] = value
    out = path.with_name(f"bad-{name}.yaml")
    out.write_text(yaml.safe_dump(doc))
    return out


@pytest.mark.parametrize(
    ("node", "name", "value", "says"),
    [
        ("controller", "lateral_kd", 5.0, "node controller: unknown parameter 'lateral_kd'"),
        ("controller", "k_p", -1.0, "node controller: k_p=-1.0"),
        ("ccd_sensor", "ccd_noise", 1e-6, "section 'ccd_sensor' names no node of the graph"),
        ("/**", "stopband_db", 60.0, "a one-axis node's parameter"),
        ("plant", "lockstep", False, "msbs run sets it from --lockstep"),
    ],
)
def test_a_sixdof_params_file_is_refused_naming_what(
    tmp_path: Path, node: str, name: str, value: object, says: str
) -> None:
    bad = _edited(_written(tmp_path), node, name, value)
    ran = _msbs("run", "--dof", "6", "--lockstep", "--params-file", str(bad), timeout=120.0)
    assert ran.returncode == EXIT_REFUSED, (ran.returncode, ran.stderr[-2000:])
    assert says in ran.stderr and str(bad) in ran.stderr, ran.stderr[-2000:]


def test_sixdof_params_files_are_real_times_too(tmp_path: Path) -> None:
    # No longer lockstep's only: tests/graph/test_run_dof6_realtime_params.py has the
    # real-time round trip; here the lockstep file in real time is refused by name (its
    # plant's lockstep is msbs run's to set).
    ran = _msbs("run", "--dof", "6", "--params-file", str(_written(tmp_path)), timeout=120.0)
    assert ran.returncode == EXIT_REFUSED, (ran.returncode, ran.stderr[-2000:])
    assert "node plant: lockstep: true, but msbs run sets it from --lockstep" in ran.stderr
