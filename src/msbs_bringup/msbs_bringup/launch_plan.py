"""What `ros2 launch msbs_bringup msbs.launch.py` starts (issue 25, item 4), worked out
without the `launch` packages, so it is tested where they are not installed and the
launch file stays a thin layer over it.

The nodes are `msbs run`'s (msbs_bringup.node_registry): plant_sim, ccd_sensor, the
estimator, the controller and the balance, or on a rig (`rig:=true`) the hardware bridge
(node `plant`) in place of plant_sim and ccd_sensor. Each node gets the preset, the
values a params file gives it (read and checked as `msbs run --params-file` does:
msbs_bringup.params_file; each node only what it declares) and then the launch's own
arguments. A managed (lifecycle) node is marked so, for the launch file to drive it.
"""

from __future__ import annotations

from dataclasses import dataclass

from msbs.params import PRESETS, ParamError, Value, check_preset
from msbs_bringup import params_file
from msbs_bringup.node_registry import graph_nodes, node_classes

__all__ = ["ARGUMENTS", "LaunchNode", "flag", "plan"]

# The launch arguments: name -> (default, description). '' = not given.
ARGUMENTS: dict[str, tuple[str, str]] = {
    "preset": ("", f"{' or '.join(PRESETS)}; '' = the params file's, else paper-sim"),
    "params_file": (
        "",
        "a ROS 2 parameter file (/** and node sections, as `msbs run --write-params` "
        "writes it), checked before any node starts; '' = every node at the preset's defaults",
    ),
    "rig": ("false", "true: the hardware bridge (node plant) instead of plant_sim and ccd_sensor"),
    "rig_address": ("", "HOST:PORT of the rig (rig:=true); '' = the file's, else the bridge's"),
    "activate": (
        "true",
        "rig: configure the managed bridge, then activate it (false: leave it inactive, "
        "no coil output, until `ros2 lifecycle set /plant activate`)",
    ),
    "balance": ("true", "start the balance node too"),
    "lockstep": ("", "true: deterministic lockstep with sim time; '' = the file's, else false"),
    "duration": ("", "plant_sim: stop after this simulated time (0: never); '' = the file's"),
}


@dataclass(frozen=True)
class LaunchNode:
    """One node to launch: package, executable, node name, its parameters, and whether
    it is a managed (lifecycle) node."""

    package: str
    executable: str
    name: str
    parameters: dict[str, Value]
    managed: bool


def flag(name: str, text: str) -> bool:
    """A launch argument's true/false, or ParamError naming it."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    raise ParamError(f"{name}:={text!r}: expected true or false")


def _managed(cls: type) -> bool:
    try:
        from rclpy.lifecycle import LifecycleNode
    except ImportError:  # an rclpy without lifecycle support has no managed nodes
        return False
    return issubclass(cls, LifecycleNode)


def plan(**arguments: str) -> list[LaunchNode]:
    """The nodes to launch for these launch arguments (ARGUMENTS; text, as launch gives
    them), or ParamError naming the argument or the file's mistake."""
    unknown = sorted(set(arguments) - set(ARGUMENTS))
    if unknown:
        raise ParamError(f"unknown launch argument(s) {', '.join(unknown)}")
    a = {k: arguments.get(k, d) for k, (d, _) in ARGUMENTS.items()}
    rig = flag("rig", a["rig"])
    given: dict[str, Value] = {}
    if a["lockstep"]:
        given["lockstep"] = flag("lockstep", a["lockstep"])
    if a["duration"]:
        if rig:
            raise ParamError("duration:= is plant_sim's: a rig runs for as long as it runs")
        try:
            given["duration"] = float(a["duration"])
        except ValueError:
            raise ParamError(f"duration:={a['duration']!r}: expected seconds") from None
    if a["rig_address"]:
        if not rig:
            raise ParamError("rig_address:= needs rig:=true")
        from msbs_bringup.run_cmd import rig_address

        given["rig_address"], given["rig_port"] = rig_address(a["rig_address"])
    preset: str | None = None
    values: dict[str, dict[str, Value]] = {}
    if a["params_file"]:
        preset, values = params_file.launch_parameters(a["params_file"], rig, given)
    if a["preset"]:
        check_preset(a["preset"])
        if preset is not None and preset != a["preset"]:
            raise ParamError(
                f"{a['params_file']}: preset {preset}, but preset:={a['preset']}: give one"
            )
        preset = a["preset"]
    preset = preset or PRESETS[0]
    classes = node_classes(rig)
    out = []
    for package, executable, name, _target in graph_nodes(rig):
        if name == "balance" and not flag("balance", a["balance"]):
            continue
        table = classes[name].TABLE
        if a["params_file"]:
            own = values[name]
        else:
            own = {k: table[k].check(v) for k, v in given.items() if k in table}
        managed = _managed(classes[name])
        params: dict[str, Value] = {"preset": preset, **own}
        if managed:  # the launch file drives its transitions: it must not start itself
            params.setdefault("autostart", False)
        out.append(LaunchNode(package, executable, name, params, managed))
    flag("activate", a["activate"])  # checked here; the launch file acts on it
    return out
