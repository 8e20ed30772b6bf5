"""docs/foxglove/msbs-live-layout.json (the one-axis loop) and msbs-live-6dof-layout.json
(the 6-DOF loop, `live_view` with dof:=6): every panel is placed, and every plotted path is
a numeric field of a channel the live view (msbs_bringup.live_view_node, live_dof6) serves,
by the schema it advertises that channel with (an array element `voltage[3]` within the
array's size)."""

import json
import re
from pathlib import Path
from typing import Any

from msbs import topics
from msbs_bringup import live_dof6
from msbs_bringup import live_view_node as lv

DOCS = Path(__file__).resolve().parents[2] / "docs" / "foxglove"
LAYOUT = DOCS / "msbs-live-layout.json"
LAYOUT_6DOF = DOCS / "msbs-live-6dof-layout.json"
_INDEXED = re.compile(r"^(\w+)\[(\d+)\]$")


def _leaves(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict) and node["direction"] in ("row", "column"), node
    return _leaves(node["first"]) + _leaves(node["second"])


def _schemas() -> dict[str, dict[str, Any]]:
    """Live channel topic -> the JSON schema it is advertised with."""
    out = {topic: lv.json_schema(cls) for topic, cls in lv.SOURCES}
    out[lv.DEVIATION] = lv.DEVIATION_SCHEMA
    out[topics.DIAGNOSTICS] = lv.DIAGNOSTICS_SCHEMA
    return out


def _schemas_6dof() -> dict[str, dict[str, Any]]:
    """The 6-DOF view's channels (dof:=6) -> their advertised JSON schemas."""
    out = {topic: lv.json_schema(cls) for topic, cls in live_dof6.SOURCES}
    out.update({d.topic: d.schema for d in live_dof6.VIEW.derived})
    out[topics.DIAGNOSTICS] = lv.DIAGNOSTICS_SCHEMA
    return out


def _is_number(schema: dict[str, Any], field: str) -> bool:
    """Whether the dotted `field` names a numeric leaf of `schema` (`name[i]`: element i
    of a fixed-size array, as Foxglove's message paths index one)."""
    node = schema
    for part in field.split("."):
        indexed = _INDEXED.match(part)
        name = indexed.group(1) if indexed else part
        props = node.get("properties", {})
        if name not in props:
            return False
        node = props[name]
        if indexed:
            size = node.get("maxItems")  # None: an unbounded array, no fixed element
            if node.get("type") != "array" or size is None or int(indexed.group(2)) >= size:
                return False
            node = node["items"]
    kinds = node.get("type")
    kinds = kinds if isinstance(kinds, list) else [kinds]
    return "number" in kinds or "integer" in kinds


def test_live_layout_plots_served_fields_in_placed_panels() -> None:
    doc = json.loads(LAYOUT.read_text())
    plotted = _plotted(doc, _schemas())
    # What issue 25 asks to see live: position, deviation, estimate against truth, the
    # coil voltage, the balance's wrench (and the diagnostics, below).
    for need in (
        f"{topics.STATE}.position",
        f"{topics.COMMAND}.target",
        f"{lv.DEVIATION}.deviation",
        f"{topics.ESTIMATE}.disturbance_estimate",
        f"{topics.STATE}.disturbance",
        f"{topics.COMMAND}.voltage",
        f"{lv.BALANCE_WRENCH}.wrench.force.x",
    ):
        assert need in plotted, need
    assert any(p.startswith("DiagnosticSummary!") for p in doc["configById"])


def _plotted(doc: dict[str, Any], schemas: dict[str, dict[str, Any]]) -> set[str]:
    """Every path of the layout's plots, each checked a numeric field of a served channel;
    the other panels (diagnostics, raw messages) checked to show a served channel."""
    panels = doc["configById"]
    assert sorted(_leaves(doc["layout"])) == sorted(panels)
    plotted = set()
    for pid, cfg in panels.items():
        if pid.startswith("DiagnosticSummary!"):
            # Foxglove's diagnostics panel takes this schema name (the ROS type's).
            assert cfg["topicToRender"] == topics.DIAGNOSTICS, pid
            assert schemas[topics.DIAGNOSTICS]["title"] == "diagnostic_msgs/msg/DiagnosticArray"
            continue
        if pid.startswith("RawMessages!"):
            assert cfg["topicPath"] in schemas, pid
            plotted.add(cfg["topicPath"])
            continue
        assert pid.startswith("Plot!") and cfg["paths"], pid
        for path in cfg["paths"]:
            topic, _, field = path["value"].partition(".")
            assert topic in schemas, path
            assert _is_number(schemas[topic], field), path
            plotted.add(path["value"])
    return plotted


def test_6dof_live_layout_plots_served_fields_in_placed_panels() -> None:
    """Per axis x, y, z, pitch, yaw the true pose, C1's sample, the reference and the
    deviation; every coil's commanded voltage and measured current; the balance's wrench;
    the safety topic and the diagnostics: all on channels the 6-DOF view serves."""
    doc = json.loads(LAYOUT_6DOF.read_text())
    schemas = _schemas_6dof()
    plotted = _plotted(doc, schemas)
    pose = {"x": "pose.position.x", "y": "pose.position.y", "z": "pose.position.z"}
    for i, axis in enumerate(live_dof6.AXES):
        assert f"{topics.SIXDOF_STATE}.{pose.get(axis, axis)}" in plotted, axis
        assert f"{topics.SIXDOF_COMMAND}.target[{i}]" in plotted, axis
        assert f"{live_dof6.DEVIATION}.{axis}.deviation" in plotted, axis
    coils = schemas[topics.SIXDOF_COMMAND]["properties"]["voltage"]["maxItems"]
    assert not _is_number(schemas[topics.SIXDOF_COMMAND], f"voltage[{coils}]")  # out of range
    assert coils == schemas[topics.SIXDOF_CURRENT]["properties"]["current"]["maxItems"] == 10
    for k in range(coils):
        assert f"{topics.SIXDOF_COMMAND}.voltage[{k}]" in plotted, k
        assert f"{topics.SIXDOF_CURRENT}.current[{k}]" in plotted, k
    for part in ("force.x", "force.y", "force.z", "torque.y", "torque.z"):
        assert f"{topics.SIXDOF_BALANCE}.wrench.{part}" in plotted, part
    assert live_dof6.SAFETY in plotted
    assert any(p.startswith("DiagnosticSummary!") for p in doc["configById"])
