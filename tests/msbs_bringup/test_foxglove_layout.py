"""bags/foxglove-layout.json: every panel is placed and plots fields the graph records."""

import json
from pathlib import Path

import msbs_bag as bag
from msbs import topics

LAYOUT = Path(__file__).resolve().parents[2] / "bags" / "foxglove-layout.json"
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
