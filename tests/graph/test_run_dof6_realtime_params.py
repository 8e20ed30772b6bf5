"""`msbs run --dof 6 --write-params FILE` and `--params-file FILE` in real time
(msbs_bringup.run_dof6_realtime over run_dof6.case and run_dof6.write_params, the
lockstep run's pieces; msbs_bringup.params_file): a file written for some --set values
and read back starts the processes those --set values start, argument for argument, in
every `--compose` layout and on `--rig`; a short real-time run from the file passes its
verdict; a file the real-time graph cannot take is refused (exit 2) naming the file, the
node and the parameter before anything starts (no DDS domain claimed, no node log); a
section for the pose sensor on `--rig`, where the 6-DOF bridge stands in for the plant and
the pose sensor, is refused naming it, as the one-axis rig run refuses ccd_sensor's; the
file's scheduling is honoured as --set's is (the runner picks only what is not given).

Each run is a `msbs` process of its own: the runner claims its own DDS domain.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from host_witness import retried_on_host_stall
from realtime_run import MsbsRun

from msbs_report.verdict import EXIT_OK, EXIT_REFUSED

# Off their defaults: a model gain (k_p), a lateral gain, a seed, a node-only value (the
# plant's command watchdog: generous, as the real-time tests give it).
CASE = (
    "--scenario", "square", "--seed", "3", "--set", "k_p=600", "--set", "lateral_k_d=5",
    "--set", "command_hold=0.1",
)  # fmt: skip
RIG = ("--rig", "127.0.0.1:47100")
# On a rig the rig measures the pose (no sensor seed) and sets the load.
RIG_CASE = ("--set", "k_p=600", "--set", "lateral_k_d=5", "--set", "command_hold=0.1")
NODES = {"plant", "pose_sensor", "disturbance_estimator", "controller"}


def _msbs(*argv: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    return subprocess.run(
        [exe, "run", "--dof", "6", *argv], capture_output=True, text=True, timeout=timeout
    )


def _written(path: Path, *options: str, case: tuple[str, ...] = CASE) -> Path:
    ran = _msbs(*options, *case, "--write-params", str(path))
    assert ran.returncode == EXIT_OK, ran.stderr[-2000:]
    assert f"wrote {path}" in ran.stdout and ", real time" in ran.stdout, ran.stdout
    return path


def _commands(*argv: str) -> list[str]:
    ran = _msbs(*argv, "--dry-run")
    assert ran.returncode == EXIT_OK, ran.stderr[-2000:]
    lines = ran.stdout.splitlines()
    assert lines and all("--ros-args" in line for line in lines), lines
    return lines


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _written(tmp_path_factory.mktemp("rt") / "dof6-rt.yaml")


def test_a_written_realtime_file_holds_the_plants_tick_and_leaves_the_scheduling(
    written: Path,
) -> None:
    doc = yaml.safe_load(written.read_text())
    assert set(doc) == NODES
    params = {n: doc[n]["ros__parameters"] for n in NODES}
    # Real time: the plant's tick paces the graph, the others follow it data-driven.
    assert params["plant"]["lockstep"] is False
    assert {params[n]["lockstep"] for n in NODES - {"plant"}} == {True}
    assert params["controller"]["k_p"] == 600.0 and params["controller"]["lateral_k_d"] == 5.0
    assert params["plant"]["command_hold"] == 0.1 and params["pose_sensor"]["sensor_seed"] == 3
    # The scheduling not given is the reader's run's to pick: comments, not values.
    assert not any("thread_priority" in p or "cpu_dma_latency" in p for p in params.values())
    assert "# thread_priority: 0  # [0, 99]; not given, msbs run " in written.read_text()


@pytest.mark.parametrize("compose", ["all", "pairs", "none"])
def test_a_written_realtime_file_starts_what_its_set_values_start(
    written: Path, compose: str
) -> None:
    layout = ("--compose", compose)
    from_set = _commands(*layout, *CASE)
    from_file = _commands(*layout, "--params-file", str(written))
    assert from_file == from_set
    # The per-node values of a composed process go to each node by name.
    if compose == "all":
        assert (
            "-p plant:lockstep:=false" in from_file[0]
            and "-p controller:k_p:=600.0" in (from_file[0])
        ), from_file


def test_a_written_rig_file_starts_what_its_set_values_start(tmp_path: Path) -> None:
    path = _written(tmp_path / "rig.yaml", *RIG, case=RIG_CASE)
    doc = yaml.safe_load(path.read_text())
    assert set(doc) == NODES - {"pose_sensor"}  # the bridge is node plant
    assert doc["plant"]["ros__parameters"]["rig_port"] == 47100
    for compose in ("all", "none"):
        from_set = _commands(*RIG, "--compose", compose, *RIG_CASE)
        assert _commands(*RIG, "--compose", compose, "--params-file", str(path)) == from_set
        assert "sixdof_hardware_bridge" in " ".join(from_set), from_set


def _edited(path: Path, node: str, name: str, value: object) -> Path:
    doc = yaml.safe_load(path.read_text())
    doc.setdefault(node, {"ros__parameters": {}})["ros__parameters"][name] = value
    out = path.with_name(f"bad-{node.strip('/*') or 'all'}-{name}.yaml")
    out.write_text(yaml.safe_dump(doc))
    return out


def _refused(path: Path, *argv: str, says: str) -> None:
    # Not a dry run: the file is refused before any DDS domain is claimed, any node started.
    ran = _msbs("--params-file", str(path), "--duration", "0.5", *argv)
    assert ran.returncode == EXIT_REFUSED, (ran.returncode, ran.stderr[-2000:])
    assert says in ran.stderr and str(path) in ran.stderr, ran.stderr[-2000:]
    assert "DDS domain" not in ran.stderr and "node logs" not in ran.stderr, ran.stderr


@pytest.mark.parametrize(
    ("node", "name", "value", "says"),
    [
        ("controller", "lateral_kd", 5.0, "node controller: unknown parameter 'lateral_kd'"),
        ("controller", "k_p", -1.0, "node controller: k_p=-1.0"),
        ("/**", "thread_priority", 120, "thread_priority=120 is out of range"),
        ("plant", "lockstep", True, "node plant: lockstep: true, but msbs run sets it"),
        ("controller", "lockstep", False, "node controller: lockstep: false, but msbs run"),
        ("/**", "rig_port", 47100, "a sixdof_hardware_bridge parameter: give --rig"),
    ],
)
def test_a_realtime_params_file_is_refused_naming_what(
    written: Path, node: str, name: str, value: object, says: str
) -> None:
    _refused(_edited(written, node, name, value), says=says)


def test_a_malformed_file_is_refused_naming_where(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("/controller:\n  ros__parameters:\n    k_p: [1\n")
    _refused(bad, says="not valid YAML at line")


def test_a_pose_sensor_section_on_a_rig_is_refused_naming_it(written: Path, tmp_path: Path) -> None:
    # The one-axis rig run refuses a ccd_sensor section so (params_file.one_axis_graph).
    ps = tmp_path / "pose.yaml"
    ps.write_text("pose_sensor:\n  ros__parameters:\n    sensor_seed: 3\n")
    for path in (ps, written):  # the simulated graph's file has the simulated plant's too
        ran = _msbs(*RIG, "--params-file", str(path), "--dry-run")
        assert ran.returncode == EXIT_REFUSED and not ran.stdout, ran
        assert str(path) in ran.stderr and "node" in ran.stderr, ran.stderr
    ran = _msbs(*RIG, "--params-file", str(ps), "--dry-run")
    assert "section 'pose_sensor' names no node of the graph" in ran.stderr, ran.stderr


def test_the_files_scheduling_is_honoured_as_given(tmp_path: Path) -> None:
    path = tmp_path / "sched.yaml"
    path.write_text(
        "/**:\n  ros__parameters:\n    thread_priority: 50\n    cpu_dma_latency: -1\n"
        "/controller:\n  ros__parameters:\n    thread_priority: 40\n"
    )
    (line,) = _commands("--params-file", str(path))  # composed: one process
    # Given, so not picked: no 80 below the plant, no 0 us latency request.
    for node in ("plant", "pose_sensor", "disturbance_estimator"):
        assert f"-p {node}:thread_priority:=50" in line, line
    assert "-p controller:thread_priority:=40" in line and "-p cpu_dma_latency:=-1" in line
    assert ":=80" not in line and "cpu_dma_latency:=0" not in line, line


@pytest.mark.slow
@retried_on_host_stall()
def test_a_short_realtime_run_from_a_written_file_passes_its_verdict(tmp_path: Path) -> None:
    path = _written(tmp_path / "run.yaml")
    exe = shutil.which("msbs")
    assert exe
    argv = [exe, "run", "--dof", "6", "--json", "--duration", "1.0", "--params-file", str(path)]
    run = MsbsRun(argv, tmp_path).finish()
    assert run.code == EXIT_OK, run.err[-4000:]
    out = run.out
    # Named after the file (its square disturbance, the dfcf controller), held, passed.
    assert (out["scenario"], out["controller"]) == ("square", "dfcf"), out
    assert out["held_in_gap"] is True and out["lost"] is None, out
    assert out["verdict"]["failures"] == [], run.verdict_failures()
    assert out["graph"]["steps"] == 2000 and out["graph"]["compose"] == "all", out["graph"]
    print(
        f"from {path.name}: {out['graph']['steps']} steps, plant "
        f"{out['graph']['plant_rate_hz']} Hz, late {out['graph']['late_share_pct']} %"
    )
