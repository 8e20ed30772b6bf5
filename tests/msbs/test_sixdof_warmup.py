"""msbs.sixdof.warmup's node pool and working poses: tables on one grid in one process share
their K nodes (each computed once, the same numbers as a cold table's), tables on another
grid do not, and the warm-up's poses hold every node a DFCF run of each scenario but the
hover meets, so a real-time loop computes none inside its periods."""

from __future__ import annotations

import numpy as np
import pytest

from msbs.sixdof import loop_plant, warmup
from msbs.sixdof import table as table_module
from msbs.sixdof.coils import coil_set
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.simulator import (
    SIXDOF_OFFLINE_SCENARIOS,
    SIXDOF_SCENARIOS,
    settings_6dof,
    simulate_6dof,
)
from msbs.sixdof.table import WrenchTable, WrenchTableSettings, hover_pose
from msbs.sixdof.wrench import WrenchModel


def _table(
    step: float = 0.00025, values: dict[str, object] | None = None
) -> tuple[WrenchTable, WrenchTableSettings, SixDofSettings]:
    if values is None:
        values = settings_6dof("paper-sim", "square", "dfcf", {"table_step_position": step})
    s = SixDofSettings.from_values(values)
    ts = WrenchTableSettings.from_values(values)
    return WrenchTable(WrenchModel(coil_set(s), s.model), hover_pose(s), ts), ts, s


@pytest.fixture(autouse=True)
def _empty_pool() -> None:
    warmup._POOL.clear()


def test_tables_on_one_grid_compute_each_node_once(monkeypatch: pytest.MonkeyPatch) -> None:
    made: list[tuple[int, ...]] = []
    make = table_module.WrenchTable._make

    def counted(self: WrenchTable, key: tuple[int, int, int, int, int]) -> table_module.Node:
        made.append(key)
        return make(self, key)

    monkeypatch.setattr(table_module.WrenchTable, "_make", counted)
    first, ts, s = _table()
    pose = [float(v) for v in hover_pose(s)]
    warmup.warm_table(first, [pose])
    assert len(made) == 1
    a, b = warmup.WarmTable(first, ts), warmup.WarmTable(first, ts)
    off = [pose[0] + 0.003, 0.0, 0.0, 0.0, 0.0]  # a node no table has yet
    na = a.node(off)
    nb = b.node(off)  # taken from the pool: not computed again
    assert len(made) == 2 and na is nb
    assert a.nodes == b.nodes == 1  # each counts the nodes its loop used
    cold, _, _ = _table()
    ref = cold.node(off)  # a table off the pool: the same numbers
    assert np.array_equal(ref.kst, na.kst) and ref.condition == na.condition


def test_another_grid_has_its_own_nodes() -> None:
    fine, _, s = _table()
    coarse, ts2, _ = _table(0.0005)
    pose = [float(v) for v in hover_pose(s)]
    warmup.warm_table(fine, [pose])
    warmup.warm_table(coarse, [pose])
    assert warmup.node_pool(fine) is not warmup.node_pool(coarse)
    assert warmup.WarmTable(coarse, ts2).node(pose).pose == coarse.node(pose).pose


def test_working_poses_run_from_the_start_to_the_target_and_past_it() -> None:
    t, _, s = _table()
    target = [float(v) for v in hover_pose(s)]
    start = [target[0] + 0.005, *target[1:]]
    poses = np.array(warmup.working_poses(t, start, target))
    h = 1.0 / t.inv[0]
    margin = warmup.WORK_MARGIN_CELLS[0] * h
    xs = poses[poses[:, 2] == target[2]][:, 0]
    assert xs.min() == pytest.approx(target[0] - margin)
    assert xs.max() == pytest.approx(start[0] + margin)
    assert set(np.round((poses[:, 2] - target[2]) / h).astype(int)) >= {-4, -1, 0, 1, 4}


def test_the_warm_up_holds_every_node_of_a_square_load_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    values = settings_6dof("paper-sim", "square", "dfcf", {})
    t, _, s = _table()
    target = [float(v) for v in hover_pose(s)]
    warmup.warm_table(t, warmup.working_poses(t, [s.x0, *target[1:]], target))
    pool = warmup.node_pool(t)
    cold: list[tuple[int, ...]] = []
    make = table_module.WrenchTable._make

    def pooled(self: WrenchTable, key: tuple[int, int, int, int, int]) -> table_module.Node:
        if key in pool:
            return pool[key]
        cold.append(key)
        return make(self, key)

    monkeypatch.setattr(table_module.WrenchTable, "_make", pooled)
    res = simulate_6dof(values, 4.0)
    assert res.lost() is None
    assert res.table_nodes > 20  # the run met many nodes ...
    assert cold == []  # ... every one of them warmed


# What working_poses' lines miss (its docstring, measured: 36-43 nodes cold in a 10 s
# run): the hover's start off in five axes at once. (The PID's load swings too: these run
# the DFCF.)
_MISSED = {"hover"}


def _cold_nodes(monkeypatch: pytest.MonkeyPatch, scenario: str) -> tuple[int, int]:
    """The nodes' warm-up (the plant's and the controller's poses), then a 4 s DFCF run of
    `scenario` on a WarmTable of it: (the nodes the run met, those computed cold)."""
    values = settings_6dof("paper-sim", scenario, "dfcf", {})
    t, _, s = _table(values=values)
    hover = [float(v) for v in hover_pose(s)]
    rest = warmup.start_poses(t, (s.x0, hover[0]))
    warmup.warm_table(t, rest + warmup.working_poses(t, [s.x0, *hover[1:]], hover))
    tables: list[warmup.WarmTable] = []

    def warm(_model: object, origin: object, settings: WrenchTableSettings) -> WrenchTable:
        # The loop's table, as a node's: on the grid the warm-up used.
        assert np.array_equal(np.asarray(origin), np.asarray(t.origin))
        tables.append(warmup.WarmTable(t, settings))
        return tables[-1]

    monkeypatch.setattr(loop_plant, "WrenchTable", warm)
    res = simulate_6dof(values, 4.0, check=False)
    assert res.lost() is None and len(tables) == 1
    assert tables[0].nodes == res.table_nodes
    return tables[0].nodes, tables[0].computed


@pytest.mark.parametrize(
    "scenario", sorted((set(SIXDOF_SCENARIOS) | set(SIXDOF_OFFLINE_SCENARIOS)) - _MISSED)
)
def test_a_run_of_each_scenario_computes_no_node_after_the_warm_up(
    monkeypatch: pytest.MonkeyPatch, scenario: str
) -> None:
    met, cold = _cold_nodes(monkeypatch, scenario)
    assert met > 20  # the run met many nodes ...
    assert cold == 0  # ... every one of them warmed


def test_the_hover_start_still_meets_nodes_cold(monkeypatch: pytest.MonkeyPatch) -> None:
    # The gap working_poses' docstring names, held to its measured size (so a change that
    # widens it, or mends it, shows here).
    met, cold = _cold_nodes(monkeypatch, "hover")
    assert met > 20 and 0 < cold <= 80, (met, cold)
