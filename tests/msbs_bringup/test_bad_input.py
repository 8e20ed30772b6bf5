"""Bad input at the command line, in parameter files and in node parameter overrides
(issue 11, item 6): each refused before anything runs, with a message naming what was
wrong (exit 2, no traceback); an integer given for a float parameter is that float."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import pytest
import rclpy  # noqa: F401 - the node tests need it; a missing rclpy fails, never skips

from msbs.loop.simulator import MAX_DURATION_S
from msbs.params import ParamError
from msbs_bringup.cli import main


@pytest.mark.parametrize(
    "argv,words",
    [
        (["sim", "--set", "k_m=abc"], ["k_m='abc' is not a number", "[0, 1000] V/N"]),
        (["run", "--set", "k_m=abc"], ["k_m='abc' is not a number"]),
        (["sim", "--set", "turns=2.5"], ["turns='2.5' is not a whole number"]),
        (["sim", "--set", "k_pp=5"], ["unknown parameter 'k_pp'", "did you mean k_p"]),
        (["run", "--set", "k_pp=5"], ["unknown parameter 'k_pp'"]),
        (["sim", "--duration", "1e9"], ["duration=1e+09 s is too long", f"{MAX_DURATION_S:g} s"]),
        (["run", "--duration", "1e9"], ["too long"]),
        (["run", "--duration", "0"], ["duration=0.0 must be a positive number"]),
        (["run", "--duration", "nan"], ["duration=nan"]),
        (["run", "--duration", "0.0001"], ["shorter than one control period"]),
        (["run", "--timeout", "-1"], ["--timeout -1: must be a positive number"]),
        (["run", "--timeout", "0"], ["--timeout 0: must be a positive number"]),
        (
            ["run", "--write-params", "no/such/folder/p.yaml"],
            ["--write-params no/such/folder/p.yaml", "folder no/such/folder does not exist"],
        ),
        (["run", "--write-params", "."], ["is a directory"]),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) and v[0] in ("sim", "run") else "",
)
def test_bad_command_lines_exit_2_naming_the_mistake(
    argv: list[str], words: list[str], capsys: pytest.CaptureFixture
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert "out of range" not in err or "range" in " ".join(words)
    assert "Traceback" not in err


def test_an_integer_for_a_float_is_that_float(
    capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    import json

    runs = []
    for k_p in ("600", "600.0"):
        assert main(["sim", "--duration", "1.2", "--set", f"k_p={k_p}", "--json"]) == 0
        runs.append({k: v for k, v in json.loads(capsys.readouterr().out).items() if k != "wall_s"})
    assert runs[0] == runs[1] and runs[0]["swing_mm"] is not None
    out = tmp_path / "p.yaml"
    assert main(["run", "--set", "k_p=600", "--write-params", str(out)]) == 0
    import yaml

    assert yaml.safe_load(out.read_text())["controller"]["ros__parameters"]["k_p"] == 600.0


def _controller(context: Any, **kwargs: Any) -> Any:
    from msbs_controller.controller_node import ControllerNode

    return ControllerNode(context=context, **kwargs)


def test_a_mistyped_node_parameter_is_refused_naming_the_close_ones(ros_context: Any) -> None:
    from rclpy.parameter import Parameter

    with pytest.raises(ParamError) as info:
        _controller(ros_context, parameter_overrides=[Parameter("kp", value=5.0)])
    assert str(info.value) == ("unknown parameter 'kp' for node controller (did you mean k_p?)")


def test_a_sibling_nodes_parameter_passes_as_in_a_composed_process(ros_context: Any) -> None:
    # loop_container gives its -p to every node it holds: the CCD sees the controller's.
    from rclpy.parameter import Parameter

    from msbs_controller.controller_node import ControllerNode  # loaded, as in the container
    from msbs_plant.ccd_node import CcdNode

    assert "k_p" in ControllerNode.TABLE
    node = CcdNode(context=ros_context, parameter_overrides=[Parameter("k_p", value=600.0)])
    try:
        assert not node.has_parameter("k_p")
    finally:
        node.destroy_node()


def test_an_integer_override_of_a_float_parameter_is_taken_as_the_float(ros_context: Any) -> None:
    from rclpy.parameter import Parameter

    node = _controller(ros_context, parameter_overrides=[Parameter("k_p", value=600)])
    try:
        assert node.values["k_p"] == 600.0 and type(node.values["k_p"]) is float
        assert node.get_parameter("k_p").type_ == Parameter.Type.DOUBLE
        assert node.ctl.loop.k_p == 600.0
    finally:
        node.destroy_node()


def test_a_params_file_with_an_integer_float_and_an_unknown_name(
    ros_context: Any, tmp_path: Path
) -> None:
    good = tmp_path / "good.yaml"
    good.write_text("controller:\n  ros__parameters:\n    k_p: 600\n    k_m: 80\n")
    node = _controller(ros_context, cli_args=["--ros-args", "--params-file", str(good)])
    try:
        assert (node.values["k_p"], node.values["k_m"]) == (600.0, 80.0)
    finally:
        node.destroy_node()
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  ros__parameters:\n    k_pp: 600.0\n    k_i: 100\n")
    with pytest.raises(
        ParamError,
        match=r"unknown parameter 'k_pp' for node controller "
        r"\(did you mean k_p\?\)",
    ):
        _controller(ros_context, cli_args=["--ros-args", "--params-file", str(bad)])


def test_a_node_process_given_a_typo_exits_2_without_a_traceback(workspace: Path) -> None:
    from msbs_bringup.processes import executable

    proc = subprocess.run(
        [str(executable("msbs_controller", "dfcf_controller")), "--ros-args", "-p", "kp:=5.0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "unknown parameter 'kp' for node controller (did you mean k_p?)" in proc.stderr
    assert "Traceback" not in proc.stderr
