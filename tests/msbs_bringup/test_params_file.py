"""One params file (issue 25, item 4): `msbs run --params-file` and `--write-params`,
`msbs sim --params-file`, and the launch file's plan (msbs_bringup.params_file,
msbs_bringup.launch_plan): each refusal before anything starts, precedence, and a
written file read back to the same file."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
import yaml

from msbs_bringup import launch_plan
from msbs_bringup.cli import main
from msbs_bringup.node_registry import BRIDGE, node_classes

ROOT = Path(__file__).resolve().parents[2]
LAUNCH = ROOT / "src" / "msbs_bringup" / "launch" / "msbs.launch.py"


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _section(node: str, body: str) -> str:
    return f"{node}:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in body.split(";"))


def _written(argv: list[str], out: Path) -> dict:
    assert main(["run", *argv, "--write-params", str(out)]) == 0
    return yaml.safe_load(out.read_text())


# --------------------------------------------------------------------- k_pp (item 2)


def test_run_set_names_the_close_parameter(capsys: pytest.CaptureFixture) -> None:
    # README promises it; msbs sim and -p kp:= said it, msbs run did not.
    assert main(["run", "--set", "k_pp=1", "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "unknown parameter 'k_pp' (did you mean k_p?)" in err
    assert main(["run", "--set", "stale_timout=5", "--dry-run"]) == 2  # a node-only name
    assert "(did you mean stale_timeout or lockstep_timeout?)" in capsys.readouterr().err


# ------------------------------------------------------------------- write, read back


@pytest.mark.parametrize(
    "options",
    [
        [],
        ["--preset", "rig", "--scenario", "step", "--controller", "leso", "--set", "k_p=600"],
        ["--lockstep", "--controller", "pid", "--set", "thread_priority=0"],
        ["--rig", "127.0.0.1:47100", "--set", "command_hold=0.01"],
    ],
    ids=["default", "rig-step-leso", "lockstep-pid", "on-a-rig"],
)
def test_a_written_file_reads_back_to_the_same_file(options: list[str], tmp_path: Path) -> None:
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first = _written(options, a)
    # Only the mode and the rig address as options: the file carries everything else,
    # and the run is named after it (scenario, controller, preset).
    again = [o for o in ("--lockstep",) if o in options]
    again += ["--rig", "127.0.0.1:47100"] if "--rig" in options else []
    assert _written([*again, "--params-file", str(a)], b) == first
    assert b.read_text() == a.read_text()


def test_a_written_file_has_every_tunable_with_unit_and_range(tmp_path: Path) -> None:
    out = tmp_path / "p.yaml"
    doc = _written([], out)
    text = out.read_text()
    for name, cls in node_classes().items():
        for s in cls.TABLE:
            line = next(ln for ln in text.splitlines() if ln.lstrip("# ").startswith(f"{s.name}:"))
            assert f"# {s.range_text()}" in line, line
        assert set(doc[name]["ros__parameters"]) | {"thread_priority", "cpu_dma_latency"} == {
            "preset",
            *cls.TABLE.names(),
        }
    # The real-time scheduling is msbs run's own choice unless given: a comment, not fixed.
    assert "    # thread_priority: 0  # [0, 99]; not given, msbs run " in text
    assert "thread_priority" not in doc["plant"]["ros__parameters"]


def test_sim_with_a_written_file_is_the_same_run(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    f = tmp_path / "p.yaml"
    _written(["--preset", "rig", "--scenario", "step", "--controller", "leso"], f)
    capsys.readouterr()
    runs = []
    for argv in (
        ["--preset", "rig", "--scenario", "step", "--controller", "leso"],
        ["--params-file", str(f)],
    ):
        assert main(["sim", "--duration", "1.5", "--json", *argv]) == 0
        out = json.loads(capsys.readouterr().out)
        out.pop("wall_s")
        runs.append(out)
    assert runs[0] == runs[1] and runs[0]["controller"] == "leso"


# -------------------------------------------------------------------------- precedence


def test_set_and_seed_win_over_the_file_and_the_file_over_the_preset(tmp_path: Path) -> None:
    f = _write(
        tmp_path / "p.yaml",
        _section("/**", "k_p: 700;sensor_seed: 5;k_i: 120") + _section("/controller", "k_d: 40"),
    )
    doc = _written(["--params-file", str(f), "--set", "k_p=600", "--seed", "9"], tmp_path / "o")
    c = doc["controller"]["ros__parameters"]
    assert (c["k_p"], c["k_i"], c["k_d"]) == (600.0, 120.0, 40.0)
    assert doc["plant"]["ros__parameters"]["sensor_seed"] == 9
    assert doc["ccd_sensor"]["ros__parameters"]["sensor_seed"] == 9


def test_a_node_section_wins_over_the_wildcard_wherever_it_stands(tmp_path: Path) -> None:
    f = _write(
        tmp_path / "p.yaml", _section("/controller", "mass: 0.08") + _section("/**", "mass: 0.075")
    )
    doc = _written(["--params-file", str(f)], tmp_path / "o")
    assert doc["controller"]["ros__parameters"]["mass"] == 0.08
    assert doc["plant"]["ros__parameters"]["mass"] == 0.075
    assert doc["balance"]["ros__parameters"]["mass"] == 0.075


def test_one_nodes_value_reaches_that_node_only(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    f = _write(tmp_path / "p.yaml", _section("controller", "mass: 0.08"))
    assert main(["run", "--lockstep", "--params-file", str(f), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    controller = next(ln for ln in lines if "dfcf_controller" in ln)
    plant = next(ln for ln in lines if "plant_sim" in ln)
    assert "mass:=0.08" in controller and "mass:=0.08" not in plant
    # Composed, the loop's nodes share one -p: told, not guessed (exit 2).
    assert main(["run", "--compose", "all", "--params-file", str(f), "--dry-run"]) == 2
    assert "nodes disagree on mass" in capsys.readouterr().err


def test_an_explicit_scenario_or_controller_wins_over_the_file(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    _written(["--scenario", "step", "--controller", "leso"], f)
    doc = _written(["--params-file", str(f), "--scenario", "square"], tmp_path / "o")
    plant = doc["plant"]["ros__parameters"]
    assert (plant["disturbance"], plant["disturbance_amplitude"]) == ("square", 0.3)
    assert doc["disturbance_estimator"]["ros__parameters"]["estimator"] == "leso"
    doc = _written(["--params-file", str(f), "--controller", "pid"], tmp_path / "o2")
    assert doc["controller"]["ros__parameters"]["compensation"] == "none"
    assert doc["plant"]["ros__parameters"]["disturbance"] == "step"


def test_scheduling_in_the_file_counts_as_given(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    f = _write(tmp_path / "p.yaml", _section("/**", "thread_priority: 0;cpu_dma_latency: -1"))
    assert main(["run", "--params-file", str(f), "--dry-run"]) == 0
    err = capsys.readouterr().err
    assert "thread_priority as given" in err and "cpu_dma_latency as given" in err
    assert main(["run", "--params-file", str(f), "--write-params", str(tmp_path / "o")]) == 0
    text = (tmp_path / "o").read_text()
    assert "    thread_priority: 0  # [0, 99]" in text


def test_sim_takes_the_file_and_an_explicit_controller_wins(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    f = _write(tmp_path / "p.yaml", _section("/**", "compensation: none;stale_timeout: 5"))
    assert main(["sim", "--params-file", str(f), "--duration", "1.2", "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["controller"] == "pid"  # named after the file's values
    assert "not used offline: stale_timeout" in cap.err
    assert main(["sim", "--params-file", str(f), "--controller", "dfcf", "--duration", "1.2"]) == 0
    assert "controller dfcf" in capsys.readouterr().out


# ----------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    "text,words",
    [
        (_section("/**", "k_pp: 1.0"), ["/**: unknown parameter 'k_pp' (did you mean k_p?)"]),
        (
            _section("/controller", "k_pp: 1.0"),
            ["node controller: unknown parameter 'k_pp'", "k_p?"],
        ),
        (
            _section("/ccd_sensor", "k_p: 1.0"),
            ["node ccd_sensor: unknown parameter 'k_p'", "controller"],
        ),
        (
            _section("/controller", "k_p: -1.0"),
            ["node controller: k_p=-1.0 is out of range", "[0, 100000] A/m"],
        ),
        (
            _section("/controller", "k_p: '500'"),
            ["node controller: k_p: wrong type: the text '500'"],
        ),
        (
            _section("/controller", "turns: 2.5"),
            ["node controller: turns: wrong type", "whole number"],
        ),
        (
            _section("/controller", "allow_unstable: 1"),
            ["allow_unstable: wrong type", "true or false"],
        ),
        (_section("/controller", "compensation: magic"), ["compensation='magic'", "voltage"]),
        (_section("/controller", "k_p:"), ["k_p: wrong type: no value"]),
        (
            _section("/plant_sim", "mass: 0.07"),
            ["section '/plant_sim' names no node", "executable of node plant"],
        ),
        (
            _section("/contoller", "k_p: 1.0"),
            ["section '/contoller' names no node", "did you mean controller"],
        ),
        (_section("/*", "k_p: 1.0"), ["section '/*'", "/** and node names"]),
        (_section("/ns/controller", "k_p: 1.0"), ["root namespace"]),
        (
            _section("controller", "k_p: 1.0") + _section("/controller", "k_d: 1.0"),
            ["two sections"],
        ),
        ("/controller:\n  k_p: 1.0\n", ["node controller: expected `ros__parameters:`"]),
        (_section("/controller", "k_p: [1"), ["not valid YAML at line"]),
        (_section("/controller", "k_p: 1.0;k_p: 2.0"), ["'k_p' is given twice (line 4)"]),
        ("- 1\n", ["expected sections", "got a list"]),
        (_section("/**", "preset: lab"), ["preset: the text 'lab' is unknown"]),
        (
            _section("/**", "preset: rig") + _section("/plant", "preset: paper-sim"),
            ["different presets"],
        ),
        (
            _section("/plant", "lockstep: true"),
            ["node plant: lockstep: true, but msbs run sets it from --lockstep"],
        ),
        (_section("/plant", "duration: 3.0"), ["node plant: duration: 3.0", "--duration"]),
        (_section("/plant", "rig_address: x"), ["unknown parameter 'rig_address'", "give --rig"]),
    ],
)
def test_a_bad_file_is_refused_naming_file_node_and_parameter(
    text: str, words: list[str], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    f = _write(tmp_path / "p.yaml", text)
    assert main(["run", "--params-file", str(f), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(f) in err, err
    for w in words:
        assert w in err, err


def test_refusals_of_the_file_as_a_whole(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "--params-file", str(tmp_path / "none.yaml")]) == 2
    assert "none.yaml: no such file" in capsys.readouterr().err
    f = _write(tmp_path / "p.yaml", _section("/**", "preset: rig"))
    assert main(["run", "--params-file", str(f), "--preset", "paper-sim", "--dry-run"]) == 2
    assert "preset rig, but --preset paper-sim" in capsys.readouterr().err
    assert main(["run", "--params-file", str(f), "--preset", "rig", "--dry-run"]) == 0
    g = _write(tmp_path / "g.yaml", _section("/controller", "mass: 0.08"))
    assert main(["sim", "--params-file", str(g), "--duration", "1"]) == 2
    assert "mass=0.08 differs between the nodes" in capsys.readouterr().err


# --------------------------------------------------------------------- the launch file


def test_the_launch_plan_covers_the_bridge_and_the_balance(tmp_path: Path) -> None:
    sim = launch_plan.plan()
    assert [n.name for n in sim] == [
        "plant",
        "ccd_sensor",
        "disturbance_estimator",
        "controller",
        "balance",
    ]
    rig = launch_plan.plan(rig="true", rig_address="10.0.0.2:47100", lockstep="true")
    assert (rig[0].package, rig[0].executable, rig[0].name) == BRIDGE[:3]
    assert "ccd_sensor" not in [n.name for n in rig] and rig[-1].name == "balance"
    bridge = rig[0]
    assert bridge.parameters["rig_address"] == "10.0.0.2" and bridge.parameters["rig_port"] == 47100
    assert all(n.parameters["lockstep"] is True for n in rig)
    from rclpy.lifecycle import LifecycleNode

    cls = node_classes(rig=True)["plant"]
    assert bridge.managed == issubclass(cls, LifecycleNode)
    assert not any(n.managed for n in rig[1:])
    assert "balance" not in [n.name for n in launch_plan.plan(balance="false")]


def test_the_launch_plan_checks_the_file_and_gives_each_node_its_own(tmp_path: Path) -> None:
    f = _write(tmp_path / "p.yaml", _section("/**", "preset: rig;k_p: 600;mass: 0.08"))
    nodes = {n.name: n.parameters for n in launch_plan.plan(params_file=str(f), duration="2")}
    assert nodes["controller"]["k_p"] == 600.0 and "k_p" not in nodes["ccd_sensor"]
    assert nodes["plant"]["mass"] == 0.08 and nodes["plant"]["duration"] == 2.0
    assert {p["preset"] for p in nodes.values()} == {"rig"}
    from msbs.params import ParamError

    bad = _write(tmp_path / "bad.yaml", _section("/controller", "k_pp: 1"))
    with pytest.raises(ParamError, match="node controller: unknown parameter 'k_pp'"):
        launch_plan.plan(params_file=str(bad))
    with pytest.raises(ParamError, match="preset rig, but preset:=paper-sim"):
        launch_plan.plan(params_file=str(f), preset="paper-sim")
    with pytest.raises(ParamError, match="rig:='maybe': expected true or false"):
        launch_plan.plan(rig="maybe")
    with pytest.raises(ParamError, match="needs rig:=true"):
        launch_plan.plan(rig_address="10.0.0.2:47100")


def test_the_launch_file_is_a_layer_over_the_plan() -> None:
    # launch is not installed here: read the file, do not import it.
    tree = ast.parse(LAUNCH.read_text())
    calls = {ast.unparse(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    assert {"launch_plan.plan", "DeclareLaunchArgument", "OpaqueFunction", "LifecycleNode"} <= calls
    declared = next(
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.ListComp) and "DeclareLaunchArgument" in ast.unparse(n)
    )
    assert "launch_plan.ARGUMENTS.items()" in ast.unparse(declared)
    assert {"rig", "params_file", "rig_address", "activate", "balance"} <= set(
        launch_plan.ARGUMENTS
    )
    text = LAUNCH.read_text()
    for transition in ("TRANSITION_CONFIGURE", "TRANSITION_ACTIVATE"):
        assert f"Transition.{transition}" in text
    # No node list of its own: the nodes are node_registry's, through the plan.
    names = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)}
    assert not names & {"plant_sim", "ccd_sensor", "hardware_bridge", "balance"}
