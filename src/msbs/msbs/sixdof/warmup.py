"""Start-up warm-up of the 6-DOF control side (docs/model-6dof.md, Sections 9 and 17).

A real-time plant does not wait for the control side: it steps at 1/T_s from the moment
the loop's links match, and holds 0 V, then the newest command, until the answer of its
own step comes. The control side's first samples are its cold ones: every node of the K
table (Eq. 21: eleven exact wrench evaluations, 0.7-2.7 ms) and of the allocation table
(an inverse per node) is computed on first use, and Python's adaptive interpreter and
numpy run each path of the controller's and the estimator's update slowly once (1.0 and
0.6 ms, against 20 and 10 us warm). A composed estimator+controller at 1 kHz answered its
first three samples 2.5-3.1 ms late: the plant applied 0 V over periods 0-1, then the
command of sample 0 (computed from zero currents: k_c I* on every coil) over periods 2-3
and sample 2's over period 4; the coils' current loops (k_c T_s / L ~ 0.5 per period) got
three periods of their first step and overshot (coil 3: 8.2 A against 5.7 A), and the
lateral force pulse lifted the rod off its support at 6-8 ms of the lift-off's rest.

So the nodes warm up before they make their endpoints (before the plant can start): the
table nodes where the rod starts or may rest (`start_poses`: the z column from the
support's lowest rest height up to the hover height, at the start x and the targets' x),
then every path of the update (hover, the rod resting, an invalid sample, the lift ramp)
on a throwaway instance; the node's own instance gets the throwaway's nodes through a
WarmTable (each taken on first use: its `nodes` and `condition_max` are the run's) and
its allocation entries. Both are pure functions of their node (computed in any order,
they are the same numbers), so the loop stays bit for bit the offline one's.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from msbs.sixdof.controller import SixDofController
from msbs.sixdof.estimation import SixDofEstimator
from msbs.sixdof.support import SUPPORT_PARAMS
from msbs.sixdof.table import Node, WrenchTable, WrenchTableSettings

__all__ = [
    "WarmTable",
    "node_pool",
    "start_poses",
    "warm_controller",
    "warm_estimator",
    "warm_table",
    "working_poses",
]

# The lowest rest height a support may hold the rod at (SUPPORT_PARAMS' support_z range).
_REST_Z_MIN = float(SUPPORT_PARAMS["support_z"].lo or 0.0)


class WarmTable(WrenchTable):
    """The K table of `warmed` (a WrenchTable of the same model, origin and spacing) handed
    the nodes its warm-up computed, and those of every other table of the process on the
    same grid (`node_pool`): each is taken on its first use, so `nodes` and
    `condition_max` count the nodes this loop used, as a cold table's do (a node is a pure
    function of its key: the same numbers either way). A node it computes itself goes to
    the pool: in one process (`--compose all`) the plant, the estimator and the
    controller compute each node once, not three times."""

    __slots__ = ("_spare", "computed")

    def __init__(self, warmed: WrenchTable, settings: WrenchTableSettings) -> None:
        super().__init__(warmed.model, np.array(warmed.origin), settings)
        if self.inv != warmed.inv:
            raise ValueError("WarmTable: the warmed table has another node spacing")
        self._spare = node_pool(self)
        self._spare.update(warmed.nodes_map)
        # The nodes this table computed itself (none in the pool at their first use): the
        # ones its loop met cold, after the warm-up.
        self.computed = 0

    def _make(self, key: tuple[int, int, int, int, int]) -> Node:
        node = self._spare.get(key)
        if node is None:
            node = self._spare[key] = super()._make(key)
            self.computed += 1
        return node


# The process's K-table nodes, one dict per grid (`_grid`): a node is a pure function of
# the model, the origin, the spacing and its key.
_POOL: dict[tuple[object, ...], dict[tuple[int, int, int, int, int], Node]] = {}


def _grid(table: WrenchTable) -> tuple[object, ...]:
    """What a table's nodes are a function of, besides their keys (the pool's key)."""
    m, c = table.model, table.model.coils
    arrays = (c.centres, c.axes, c.radii, c.turns)
    return (m.q_m, m.half, tuple(table.origin), table.inv, *(a.tobytes() for a in arrays))


def node_pool(table: WrenchTable) -> dict[tuple[int, int, int, int, int], Node]:
    """The nodes computed in this process on `table`'s grid (its model, origin and
    spacing), by key; tables on the same grid share them (WarmTable, warm_table)."""
    return _POOL.setdefault(_grid(table), {})


def start_poses(table: WrenchTable, xs: Iterable[float], z_top: float = 0.0) -> list[list[float]]:
    """Poses (x, 0, z, 0, 0), one per table node, for each x of `xs` and z from the
    support's lowest rest height to `z_top` (where a rod starts, rests or lifts through)."""
    h = 1.0 / table.inv[2]
    n = round((z_top - _REST_Z_MIN) / h)
    return [[x, 0.0, z_top - j * h, 0.0, 0.0] for x in dict.fromkeys(xs) for j in range(n + 1)]


# How far the loop's pose strays about its target, in table cells of each axis (x, y, z,
# pitch, yaw), with room to spare: the demo's largest swings are 4.7 mm peak to peak in x
# (random x-load, DFCF: +-10 cells of 0.25 mm), 0.72 mm in z and 0.65 in y (the aero load:
# 3 cells) and 10 mrad in pitch (the pitch step: 4 cells of 2.5 mrad).
WORK_MARGIN_CELLS = (12, 4, 4, 5, 5)


def working_poses(
    table: WrenchTable, start: Sequence[float], target: Sequence[float]
) -> list[list[float]]:
    """Poses, one per table node, along each axis through `target` (x, y, z, pitch, yaw):
    from `start`'s coordinate to the target's and WORK_MARGIN_CELLS beyond both; the x
    line also a cell above and below the target's z (the rod hangs a little under it).

    Why: a node the loop meets first in real time costs 1-2 ms (eleven exact wrench
    evaluations) inside a 0.5 ms period, and a 4 s square-load run at 2 kHz computed about
    30 nodes inside periods on each of the composed graph's three tables. The rod's path
    from its start to the target and its swings about it are where they lie, so they are
    computed before the start: about 220 nodes (280 with start_poses' rest column), 0.3-0.9
    s of start-up, once a process with the pool. The lines miss a start off in several axes
    at once and the PID's load swings: 10 s offline runs met 36-43 nodes cold in the hover
    scenario, 39-56 in a PID square run and 5-11 in a PID lift-off (each 1-2 ms inside a
    real-time period); none in the other scenarios under the DFCF. The hover's path needs
    its start pose in every axis, which the control nodes' parameters do not hold."""
    steps = [1.0 / i for i in table.inv]
    poses: list[list[float]] = []
    for axis, margin in enumerate(WORK_MARGIN_CELLS):
        h = steps[axis]
        lo = min(start[axis], target[axis]) - margin * h
        n = round((max(start[axis], target[axis]) + margin * h - lo) / h)
        for dz in (-1, 0, 1) if axis == 0 else (0,):
            for j in range(n + 1):
                pose = [float(v) for v in target]
                pose[axis] = lo + j * h
                pose[2] += dz * steps[2]
                poses.append(pose)
    return poses


def warm_table(table: WrenchTable, poses: Iterable[Sequence[float]]) -> None:
    """Compute the table's node of each pose now (the cache its loop reads), taking those
    another table of the process has computed (`node_pool`), and pool its own."""
    pool = node_pool(table)
    table.nodes_map.update(pool)
    for pose in poses:
        table.node(pose)
    pool.update(table.nodes_map)


def warm_controller(
    ctl: SixDofController, fresh: SixDofController, poses: Sequence[Sequence[float]]
) -> None:
    """Run every path of `ctl.update` (a throwaway, `fresh` on its WarmTable): hover from
    zero currents and settled, the rod resting at each of `poses`, an invalid sample and
    back, the lift ramp; then give `fresh` the allocation entries of every node computed."""
    s = ctl.settings
    hover = [s.x.gains.target, s.target_y, s.target_z, s.target_pitch, s.target_yaw]
    zeros = [0.0] * len(ctl.allocator.k_c)
    cmd = ctl.update(hover, zeros)
    for _ in range(3):
        cmd = ctl.update(hover, list(cmd.current_refs))
    for pose in poses:
        ctl.update(pose, zeros)
    ctl.update(hover, zeros, pose_valid=(False,) * 5)  # the safe output, then its restart
    ctl.update(hover, zeros)
    ref = ctl.reference
    if ref is not None:  # the ramp's branch: a sample past lift_start
        ref.k = round(ref.settings.lift_start / ref.dt) + 1
        ctl.update(hover, zeros)
    for node in list(ctl.table.nodes_map.values()):
        fresh.alloc_table.entry(node)


def warm_estimator(est: SixDofEstimator, poses: Sequence[Sequence[float]]) -> None:
    """Run every path of `est.update` (a throwaway; the node's on its WarmTable): each of
    `poses` with zero currents, twice (a new node, then the same), and an invalid one."""
    zeros = [0.0] * est.table.coils
    for pose in poses:
        est.update(pose, zeros)
        est.update(pose, zeros)
    est.update(poses[0], zeros, pose_valid=(False,) * 5)
    est.update(poses[0], zeros)
