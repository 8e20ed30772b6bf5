"""bags/foxglove-layout.json (the one-axis graph's bags) and foxglove-layout-6dof.json
(`msbs run --dof 6 --bag`'s): every panel is placed and plots fields the graph records."""

import json
import re
from pathlib import Path
from typing import Any

import msbs_bag as bag
from msbs import topics
from msbs_bringup.live_dof6 import AXES
from msbs_bringup.live_dof6 import SOURCES as SIXDOF_SOURCES
from msbs_report.report_dof6 import RECORDED as SIXDOF_RECORDED

BAGS = Path(__file__).resolve().parents[2] / "bags"
LAYOUT = BAGS / "foxglove-layout.json"
LAYOUT_6DOF = BAGS / "foxglove-layout-6dof.json"
_INDEXED = re.compile(r"^(\w+)\[(\d+)\]$")
TYPES = {
    topics.STATE: "msbs_interfaces/msg/PlantState",
    topics.POSITION: "msbs_interfaces/msg/PositionMeasurement",
    topics.CURRENT: "msbs_interfaces/msg/CoilCurrent",
    topics.ESTIMATE: "msbs_interfaces/msg/DisturbanceEstimate",
    topics.COMMAND: "msbs_interfaces/msg/CoilCommand",
}


def _leaves(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict) and node["direction"] in ("row", "column"), node
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_plots_recorded_fields_in_placed_panels() -> None:
    doc = json.loads(LAYOUT.read_text())
    panels = doc["configById"]
    assert sorted(_leaves(doc["layout"])) == sorted(panels)
    fields = bag.typestore().fielddefs
    plotted = set()
    for pid, cfg in panels.items():
        assert pid.startswith("Plot!") and cfg["paths"], pid
        for path in cfg["paths"]:
            topic, _, field = path["value"].partition(".")
            assert topic in TYPES, path
            names = [n for n, _ in fields[TYPES[topic]][1]]
            assert field in names, (path, names)
            plotted.add(path["value"])
    # What the issue asks to see: position, target, estimate vs true disturbance, coil
    # current and voltage.
    for need in (
        f"{topics.STATE}.position",
        f"{topics.COMMAND}.target",
        f"{topics.ESTIMATE}.disturbance_estimate",
        f"{topics.STATE}.disturbance",
        f"{topics.STATE}.current",
        f"{topics.COMMAND}.voltage",
    ):
        assert need in plotted, need


def _ros_type(cls: type) -> str:
    """'msbs_interfaces/msg/PoseMeasurement' of a message class."""
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def _is_number(msgtype: str, field: str) -> bool:
    """Whether the dotted `field` (`name[i]`: element i of a fixed-size array) is a numeric
    field of `msgtype` by the bag typestore's definitions (those a bag's MCAP schemas
    carry, Foxglove's source of the message layout)."""
    fields = bag.typestore().fielddefs
    node: Any = (2, msgtype)  # Nodetype.NAME
    for part in field.split("."):
        indexed = _INDEXED.match(part)
        name = indexed.group(1) if indexed else part
        if int(node[0]) != 2:
            return False
        defs = dict(fields[node[1]][1])
        if name not in defs:
            return False
        node = defs[name]
        if indexed:  # Nodetype.ARRAY: ((element), size)
            if int(node[0]) != 3 or int(indexed.group(2)) >= node[1][1]:
                return False
            node = node[1][0]
    return int(node[0]) == 1 and node[1][0] not in ("string", "bool")


def test_6dof_layout_plots_recorded_fields_in_placed_panels() -> None:
    """The 6-DOF bag layout plots only topics a 6-DOF bag holds (report_dof6.RECORDED),
    numeric fields of their types: per axis the true pose, C1's sample and the reference,
    every coil's voltage and current, the x estimate against the true load; the
    diagnostics summary on /diagnostics."""
    doc = json.loads(LAYOUT_6DOF.read_text())
    panels = doc["configById"]
    assert sorted(_leaves(doc["layout"])) == sorted(panels)
    types = {t: _ros_type(cls) for t, cls in SIXDOF_SOURCES if t in SIXDOF_RECORDED}
    assert set(types) == set(topics.SIXDOF_LOOP_TOPICS)
    plotted = set()
    for pid, cfg in panels.items():
        if pid.startswith("DiagnosticSummary!"):
            assert cfg["topicToRender"] == topics.DIAGNOSTICS, pid
            assert topics.DIAGNOSTICS in SIXDOF_RECORDED, pid
            continue
        assert pid.startswith("Plot!") and cfg["paths"], pid
        for path in cfg["paths"]:
            topic, _, field = path["value"].partition(".")
            assert topic in types, path
            assert _is_number(types[topic], field), path
            plotted.add(path["value"])
    assert not _is_number(types[topics.SIXDOF_COMMAND], "voltage[10]")  # out of range
    pose = {"x": "pose.position.x", "y": "pose.position.y", "z": "pose.position.z"}
    c1 = {"x": "position.x", "y": "position.y", "z": "position.z"}
    for i, axis in enumerate(AXES):
        assert f"{topics.SIXDOF_STATE}.{pose.get(axis, axis)}" in plotted, axis
        assert f"{topics.SIXDOF_POSE}.{c1.get(axis, axis)}" in plotted, axis
        assert f"{topics.SIXDOF_COMMAND}.target[{i}]" in plotted, axis
    for k in range(10):
        assert f"{topics.SIXDOF_COMMAND}.voltage[{k}]" in plotted, k
        assert f"{topics.SIXDOF_CURRENT}.current[{k}]" in plotted, k
    assert f"{topics.SIXDOF_ESTIMATE}.estimate[0]" in plotted
    assert f"{topics.SIXDOF_STATE}.load_axes[0]" in plotted
    assert any(p.startswith("DiagnosticSummary!") for p in panels)
