"""docs/foxglove/msbs-live-layout.json: every panel is placed, and every plotted path is a
field of a channel the live view (msbs_bringup.live_view_node) serves, by its schema."""

import json
from pathlib import Path
from typing import Any

from msbs import topics
from msbs_bringup import live_view_node as lv

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "msbs-live-layout.json"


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


def _is_number(schema: dict[str, Any], field: str) -> bool:
    """Whether the dotted `field` names a numeric leaf of `schema`."""
    node = schema
    for part in field.split("."):
        props = node.get("properties", {})
        if part not in props:
            return False
        node = props[part]
    kinds = node.get("type")
    kinds = kinds if isinstance(kinds, list) else [kinds]
    return "number" in kinds or "integer" in kinds


def test_live_layout_plots_served_fields_in_placed_panels() -> None:
    doc = json.loads(LAYOUT.read_text())
    panels = doc["configById"]
    assert sorted(_leaves(doc["layout"])) == sorted(panels)
    schemas = _schemas()
    plotted = set()
    for pid, cfg in panels.items():
        if pid.startswith("DiagnosticSummary!"):
            # Foxglove's diagnostics panel takes this schema name (the ROS type's).
            assert cfg["topicToRender"] == topics.DIAGNOSTICS, pid
            assert schemas[topics.DIAGNOSTICS]["title"] == "diagnostic_msgs/msg/DiagnosticArray"
            continue
        assert pid.startswith("Plot!") and cfg["paths"], pid
        for path in cfg["paths"]:
            topic, _, field = path["value"].partition(".")
            assert topic in schemas, path
            assert _is_number(schemas[topic], field), path
            plotted.add(path["value"])
    # What issue 25 asks to see live: position, deviation, estimate against truth, the
    # coil voltage, the balance's wrench (and the diagnostics, above).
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
    assert any(p.startswith("DiagnosticSummary!") for p in panels)
