"""docs/graph.md's parameter tables against the ParamSpec tables (issue 25, item 5): each
row's name, unit, defaults (paper-sim and rig), range and run-time column as the node
class declares them, every parameter of every loop node in its node's table (those of
every node, GRAPH_PARAMS, in "Every node"), and the real-time settings' row naming what
`msbs run` picks besides the nodes' own default."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from msbs.params import ParamSpec, Value
from msbs_bringup.node_registry import node_classes
from msbs_bringup.run_defaults import RT_LATENCY_US, RT_PRIORITY
from msbs_graph.parameters import GRAPH_PARAMS

GRAPH_MD = Path(__file__).resolve().parents[2] / "docs" / "graph.md"
EVERY = "Every node"


def tables() -> dict[str, list[list[str]]]:
    """Heading (a node name, or EVERY) -> the rows of its table under "### Per node"."""
    text = GRAPH_MD.read_text()
    start = text.index("\n### Per node\n")
    end = text.index("\n## ", start)
    out: dict[str, list[list[str]]] = {}
    heading = None
    for line in text[start:end].splitlines():
        if line.startswith("#### "):
            heading = line[5:].strip().strip("`")
            out[heading] = []
        elif heading and line.startswith("| `"):
            out[heading].append([c.strip() for c in line.strip().strip("|").split("|")])
    return out


def _default_text(cell: str) -> str:
    """The value of a default cell: "(empty)" is '', a trailing "(...)" is a remark."""
    if cell == "(empty)":
        return ""
    return re.sub(r"\s*\(.*\)$", "", cell)


def _same(s: ParamSpec, text: str, value: Value) -> bool:
    if s.kind is bool:
        return text == str(value).lower()
    if s.kind is str:
        return text == value
    # The tables print numbers as %g: six significant digits.
    return math.isclose(float(text), float(value), rel_tol=1e-5, abs_tol=1e-12)


def _allowed_ok(s: ParamSpec, cell: str) -> bool:
    if s.choices or s.kind is bool:
        return cell.startswith(s.range_text())
    if s.kind is str:
        return bool(cell)  # free text: the cell says what the text is
    m = re.match(r"\[([^,\]]+), ([^\]]+)\]\s*(.*)$", cell)
    if not m:
        return False
    lo, hi, rest = float(m[1]), float(m[2]), m[3]
    close = all(
        math.isclose(a, float(b), rel_tol=1e-5)
        for a, b in ((lo, s.lo), (hi, s.hi))
        if b is not None
    )
    return close and (not s.unit or rest.startswith(s.unit))


ROWS = [(node, row) for node, rows in tables().items() for row in rows]


@pytest.mark.parametrize("node,row", ROWS, ids=[f"{n}.{r[0].strip('`')}" for n, r in ROWS])
def test_each_row_is_the_spec(node: str, row: list[str]) -> None:
    classes = node_classes()
    name, unit, paper, rig, allowed, run_time = row[:6]
    name = name.strip("`")
    owners = list(classes.values()) if node == EVERY else [classes[node]]
    for cls in owners:
        assert name in cls.TABLE, f"docs/graph.md, {node}: {name} is not a parameter of it"
        s = cls.TABLE[name]
        assert unit == s.unit, (node, name, unit, s.unit)
        for preset, cell in (("paper-sim", paper), ("rig", paper if rig == "=" else rig)):
            text = _default_text(cell)
            assert _same(s, text, s.default_for(preset)), (node, name, preset, cell)
        assert _allowed_ok(s, allowed), (node, name, allowed, s.range_text())
        fixed = name in cls.FIXED or name in GRAPH_PARAMS
        assert run_time == ("fixed" if fixed else "yes"), (node, name, run_time)


def test_every_parameter_of_every_loop_node_has_its_row() -> None:
    found = tables()
    every = [r[0].strip("`") for r in found.get(EVERY, [])]
    assert sorted(every) == sorted(GRAPH_PARAMS.names())
    for node, cls in node_classes().items():
        names = [r[0].strip("`") for r in found.get(node, [])]
        assert len(names) == len(set(names)), f"{node}: a parameter listed twice"
        wanted = [s.name for s in cls.TABLE if s.name not in GRAPH_PARAMS]
        assert sorted(names) == sorted(wanted), (
            node,
            sorted(set(wanted) - set(names)),
            sorted(set(names) - set(wanted)),
        )


def test_the_real_time_settings_say_the_nodes_and_msbs_runs_defaults() -> None:
    rows = {r[0].strip("`"): r for r in tables()[EVERY]}
    for name, picked in (("thread_priority", RT_PRIORITY), ("cpu_dma_latency", RT_LATENCY_US)):
        cell = rows[name][2]
        assert _default_text(cell) == str(GRAPH_PARAMS[name].default), cell
        assert "msbs run" in cell and f": {picked}" in cell, cell
