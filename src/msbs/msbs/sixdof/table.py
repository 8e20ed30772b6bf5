"""K(pose) for the offline loop: the exact wrench per ampere of msbs.sixdof.wrench,
linearised about the nodes of a grid over the pose (docs/model-6dof.md, Section 9).

One exact K costs 100-140 us of CPU (stage 1: 20 pole-coil pairs through the elliptic
integrals), and a loop at ten times real time has 50 us for the whole 2 kHz cycle. The
pose moves microns per cycle, so the table evaluates the exact model only at the nodes of a
grid over (x, y, z, pitch, yaw), anchored at the hover pose (the stations' midpoint,
aligned), and answers any pose from its nearest node g:

    K(p) = K(g) + sum_j dK/dp_j (g) (p_j - g_j)                                     (21)

with K(g) and dK/dp(g) exact (central differences of step DIFF_STEP, all eleven poses in
one vectorised field evaluation, ~0.5 ms per node). A node is computed the first time a
pose falls in its cell and kept: a 10 s run visits 30-60 of them. The remainder is second
order, about K'' h^2 / 8: with the default steps (0.25 mm, 2.5 mrad) every entry of K and
K5 over the working volume is within 3.4e-5 of its column's largest
(tests/msbs_controller/test_sixdof_loop.py bounds it by 1e-4). Between nodes the table is
linear, and it is continuous to that remainder at a cell face; at a node it is exact, so the
hover pose's linearisation (msbs.sixdof.stability) is the exact model's.

Both the loop's plant (msbs.sixdof.loop_plant) and the controller's allocation read
K from a table; the exact model stays the reference (`WrenchModel`, and `SixDofPlant`, whose
RK4 evaluates it at every stage).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from msbs.params import ParamTable, Settings, spec
from msbs.sixdof.field import coil_fields
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.wrench import WrenchModel

__all__ = [
    "DIFF_STEP",
    "WRENCH_TABLE_PARAMS",
    "Node",
    "WrenchTable",
    "WrenchTableSettings",
    "hover_pose",
    "matrices",
]

FloatArray = NDArray[np.float64]

# Central differences of the exact K at each node: the truncation error ~ DIFF_STEP^2 K'''
# (1e-12 relative on the 30-60 mm scale of the coils) and the rounding ~1e-16 / DIFF_STEP
# (1e-10) are both far below the table's second-order remainder (~1e-5).
DIFF_STEP = 1e-6

WRENCH_TABLE_PARAMS = ParamTable(
    (
        spec(
            "table_step_position",
            "m",
            0.00025,
            1e-6,
            0.01,
            "node spacing of the loop's K(pose) table along x, y and z (docs/model-6dof.md "
            "Eq. 21): K within 3.4e-5 of the exact model at 0.25 mm, 1.4e-4 at 0.5 mm",
        ),
        spec(
            "table_step_angle",
            "rad",
            0.0025,
            1e-6,
            0.1,
            "node spacing of the loop's K(pose) table in pitch and yaw",
        ),
    )
)


@dataclass(frozen=True, slots=True)
class WrenchTableSettings(Settings):
    """The node spacing of a WrenchTable (WRENCH_TABLE_PARAMS)."""

    TABLE: ClassVar[ParamTable] = WRENCH_TABLE_PARAMS
    table_step_position: float
    table_step_angle: float


def hover_pose(settings: SixDofSettings) -> FloatArray:
    """The hover pose (x, y, z, pitch, yaw) [m, rad] of `settings`: the stations'
    midpoint, aligned (the middle of the working volume)."""
    return np.array([0.5 * (settings.head_coils_x + settings.tail_coils_x), 0.0, 0.0, 0.0, 0.0])


def matrices(model: WrenchModel, poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(K, K5) of `model` at every pose of `poses` (n, 5) = (x, y, z, pitch, yaw): K (n, 6,
    coils) in the world frame, K5 (n, 5, coils) with the torque about the pitch axis p and
    the third axis y' (msbs.sixdof.wrench, docs Eqs. 2, 3, 9 and 10), all poles of all
    poses in one field evaluation."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    n = poses.shape[0]
    pitch, yaw = poses[:, 3], poses[:, 4]
    cp = np.cos(pitch)
    e = np.stack([np.cos(yaw) * cp, np.sin(yaw) * cp, -np.sin(pitch)], axis=1)
    r = poses[:, :3]
    he = model.half * e
    pts = np.concatenate([r + he, r - he])  # heads then tails
    c = model.coils
    h = coil_fields(pts, c.centres, c.axes, c.radii, c.turns)  # (coils, 2n, 3)
    hh, ht = h[:, :n], h[:, n:]
    q = model.q_m
    force = q * (hh - ht)  # (coils, n, 3)
    s = (model.half * q) * (hh + ht)
    torque = np.cross(e[None, :, :], s)
    k = np.concatenate([force, torque], axis=2).transpose(1, 2, 0)  # (n, 6, coils)
    # The rod frame (msbs.sixdof.pose.rod_frame): p = (z x e)/|z x e|, y' = e x p.
    p = np.stack([-e[:, 1], e[:, 0], np.zeros(n)], axis=1)
    p /= np.linalg.norm(p, axis=1)[:, None]
    yp = np.cross(e, p)
    tp = np.einsum("nk,nkc->nc", p, k[:, 3:])
    ty = np.einsum("nk,nkc->nc", yp, k[:, 3:])
    k5 = np.concatenate([k[:, :3], tp[:, None, :], ty[:, None, :]], axis=1)
    return k, k5


@dataclass(slots=True)
class Node:
    """One grid node: its `key` and pose g; K(g) and K5(g) flattened and their pose
    derivatives (5, 60) and (5, 50); ``kst`` = [K(g); dK/dp] (6, 60), so that K(p) =
    (1, p - g) kst; cond(K5 scaled) at g; and ``rows`` (30, coils): for each row j of K5
    the six rows K5_j(g), dK5_j/dp_0, ..., dK5_j/dp_4, so that K5_j(p) I = (1, p - g) .
    (rows I)[6 j : 6 j + 6] (the estimators' forces, one product for every axis)."""

    key: tuple[int, int, int, int, int]
    pose: tuple[float, float, float, float, float]
    k: FloatArray
    dk: FloatArray
    kst: FloatArray
    k5: FloatArray
    dk5: FloatArray
    condition: float
    rows: FloatArray


class WrenchTable:
    """K(pose) and K5(pose) of `model` from the nearest node of a grid (docs Eq. 21).

    ``WrenchTable(WrenchModel(coil_set(s), s.model), origin, WrenchTableSettings...)``;
    ``matrix(pose)`` is K (6, coils), ``reduced(pose)`` K5 (5, coils), for a pose (x, y, z,
    pitch, yaw) [m, rad]. ``nodes`` is the number of nodes computed so far and
    ``condition_max`` the largest cond(K5 scaled) among them (every pose asked lies within
    half a step of one of them)."""

    __slots__ = (
        "_box",
        "_box_node",
        "_last",
        "_last_pose",
        "coils",
        "inv",
        "model",
        "nodes_map",
        "origin",
    )

    def __init__(
        self, model: WrenchModel, origin: FloatArray, settings: WrenchTableSettings
    ) -> None:
        self.model = model
        self.coils = model.coils.count
        self.origin = [float(v) for v in origin]
        sp, sa = settings.table_step_position, settings.table_step_angle
        self.inv = (1.0 / sp, 1.0 / sp, 1.0 / sp, 1.0 / sa, 1.0 / sa)
        self.nodes_map: dict[tuple[int, int, int, int, int], Node] = {}
        self._last_pose: tuple[float, ...] = ()
        self._last: tuple[Node, list[float]] | None = None
        self._box = [math.inf, -math.inf] * 5  # no cell yet
        self._box_node: Node | None = None

    @property
    def nodes(self) -> int:
        """How many nodes have been computed."""
        return len(self.nodes_map)

    @property
    def condition_max(self) -> float:
        """The largest cond(K5 scaled) over the nodes computed so far (NaN: none yet)."""
        if not self.nodes_map:
            return math.nan
        return max(n.condition for n in self.nodes_map.values())

    def node(self, pose: Sequence[float]) -> Node:
        """The node nearest to `pose` (computed on first use)."""
        last = self._box_node  # None until the first node sets the box
        if last is not None:
            # The last node's cell: most poses asked fall in it again. Unpacked once (an
            # index per bound cost ~25 bytecodes more per call, two calls a period).
            b0, b1, b2, b3, b4, b5, b6, b7, b8, b9 = self._box
            p0, p1, p2, p3, p4 = pose
            if (
                b0 <= p0 < b1
                and b2 <= p1 < b3
                and b4 <= p2 < b5
                and b6 <= p3 < b7
                and b8 <= p4 < b9
            ):
                return last
        o, inv = self.origin, self.inv
        key = (
            round((pose[0] - o[0]) * inv[0]),
            round((pose[1] - o[1]) * inv[1]),
            round((pose[2] - o[2]) * inv[2]),
            round((pose[3] - o[3]) * inv[3]),
            round((pose[4] - o[4]) * inv[4]),
        )
        node = self.nodes_map.get(key)
        if node is None:
            node = self.nodes_map[key] = self._make(key)
        # The cell of round(): [g - h/2, g + h/2), a little inside so that a pose on a face
        # is always answered by the node round() gives it.
        box: list[float] = []
        for g, i in zip(node.pose, inv, strict=True):
            half = 0.5 / i * (1.0 - 1e-9)
            box += [g - half, g + half]
        self._box = box
        self._box_node = node
        return node

    def _make(self, key: tuple[int, int, int, int, int]) -> Node:
        g = np.array([o + k / s for o, k, s in zip(self.origin, key, self.inv, strict=True)])
        poses = np.tile(g, (11, 1))
        for j in range(5):
            poses[1 + 2 * j, j] += DIFF_STEP
            poses[2 + 2 * j, j] -= DIFF_STEP
        k, k5 = matrices(self.model, poses)
        dk = (k[1::2] - k[2::2]) / (2.0 * DIFF_STEP)
        dk5 = (k5[1::2] - k5[2::2]) / (2.0 * DIFF_STEP)
        scaled = k5[0].copy()
        scaled[3:] /= self.model.half
        k50 = k5[0]
        return Node(
            key=key,
            pose=(float(g[0]), float(g[1]), float(g[2]), float(g[3]), float(g[4])),
            k=k[0].reshape(-1),
            dk=dk.reshape(5, -1),
            kst=np.vstack([k[0].reshape(1, -1), dk.reshape(5, -1)]),
            k5=k5[0].reshape(-1),
            dk5=dk5.reshape(5, -1),
            condition=float(np.linalg.cond(scaled)),
            rows=np.vstack([np.vstack([k50[j], dk5[:, j]]) for j in range(5)]),
        )

    def locate(self, pose: Sequence[float]) -> tuple[Node, list[float]]:
        """(the node nearest to `pose`, p - g as 5 floats): what Eq. 21 needs. The last
        answer is kept: asking again for the same pose (the estimator after the controller,
        on the same sample) costs a comparison."""
        pt = tuple(pose)
        if pt == self._last_pose and self._last is not None:
            return self._last
        node = self.node(pt)
        g = node.pose
        out = node, [pt[0] - g[0], pt[1] - g[1], pt[2] - g[2], pt[3] - g[3], pt[4] - g[4]]
        self._last_pose = pt
        self._last = out
        return out

    def matrix(self, pose: Sequence[float]) -> FloatArray:
        """K (6, coils) [N/A; N m/A] at `pose` (world frame: F, tau about the centre)."""
        node = self.node(pose)
        g = node.pose
        d = (1.0, pose[0] - g[0], pose[1] - g[1], pose[2] - g[2], pose[3] - g[3], pose[4] - g[4])
        out: FloatArray = np.array(d).dot(node.kst).reshape(6, self.coils)
        return out

    def reduced(self, pose: Sequence[float]) -> FloatArray:
        """K5 (5, coils) [N/A; N m/A] at `pose`: F_x, F_y, F_z, tau . p, tau . y'."""
        node, d = self.locate(pose)
        out: FloatArray = (node.k5 + np.array(d).dot(node.dk5)).reshape(5, self.coils)
        return out
