"""The demo's 6-DOF graph row (msbs_bringup.demo_dof6.graph_row): `msbs run --dof 6
--lockstep --bag` of the paper-sim square DFCF, its bag's `msbs report` figures equal the
offline run's; against another case's offline run they differ (the row compares)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from msbs_bringup import demo_dof6
from msbs_bringup.demo_dof6 import GRAPH_CASE, GraphRun


def test_the_graph_row_is_equal_and_compares(tmp_path: Path) -> None:
    run = GraphRun.start(tmp_path / "bag")
    try:
        wall = run.finish()
    finally:
        run.stop()
    row = demo_dof6.graph_row(run.bag, GRAPH_CASE, wall)
    assert row["equal"] is True and row["differ"] == [], row
    assert row["steps"] == 2400 and float(row["x_swing_mm"]) > 1.0  # type: ignore[arg-type]
    assert int(row["compared"]) > 20  # type: ignore[call-overload]
    pid = dataclasses.replace(GRAPH_CASE, controller="pid")
    other = demo_dof6.graph_row(run.bag, pid, wall)
    assert other["equal"] is False and "swing_mm" in list(other["differ"]), other  # type: ignore[call-overload]
    text = demo_dof6.table_6dof([], row)
    assert "| equal |" in text and "6dof-graph-square-dfcf" in text
