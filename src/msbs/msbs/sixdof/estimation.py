"""Disturbance estimation in 6 DOF: the paper's TD chain on x, with the x force from K's full
first row, and optionally the same chain on the other axes (docs/model-6dof.md, Section 11).

The one-axis TD estimator (msbs.estimation.estimators.TdEstimator, paper Eqs. 19-24)
estimates f_d = F_em - m x'' with F_em = g(x) I of the x pair. In 6 DOF the x force is the
first row of K5 at the measured pose times all ten measured currents: the lateral coils
push along x too (stage 1: 0.0051 N/A per coil of a symmetric pair), so g(x) I alone would
take their push for a load. `AxisTd` is the TdEstimator with that force given rather than
computed: the same TD (r0, h, h0_factor), acceleration filter (accel_cutoff) and
plausibility checks (estimate_force_margin, estimate_rate_limit, estimate_max_gap,
estimate_window), the same sign (f = F_em - M a: on x the paper's f_d, positive along -x).

On y, z, pitch and yaw (estimate_axes=all) the chain is the same with M the mass or the
transverse inertia J_t and F_em the axis's row of K5 I; f is then minus the load as it
acts. Their force bound is estimate_force_margin times the axis's authority at hover
(msbs.sixdof.wrench.authority), their rate bound estimate_rate_limit (times the pole
lever l1/2 for a torque). Whether they help is measured in docs Section 13.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from msbs.estimation.estimators import EstimatorSettings, TdEstimator
from msbs.plant.force import ForceLaw
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.rigid_body import inertia
from msbs.sixdof.table import Node, WrenchTable, hover_pose
from msbs.sixdof.wrench import WrenchModel

__all__ = ["AxisTd", "SixDofEstimator"]

FloatArray = NDArray[np.float64]


class _AnyPosition(ForceLaw):
    """The x-axis law with every finite position admitted: y, z and the angles have no
    coil gap to stay in (the rod's stops are the plant's business)."""

    __slots__ = ()

    def in_gap(self, x: float) -> bool:
        """True for any finite `x`."""
        return math.isfinite(x)


class AxisTd(TdEstimator):
    """The paper's TD chain (Eqs. 19-24) on one axis with its electromagnetic force given:
    ``update(y, f_em, y_valid, f_valid)`` returns f = f_em - M a_hat (the Estimator's
    outputs and checks otherwise). `inertia` is M [kg or kg m^2]; `bounded` keeps the x
    axis's gap test on y; `force_bound` [N or N m] and `rate_bound` [N or N m per period]
    replace the x pair's."""

    name = "td"

    def __init__(
        self,
        settings: EstimatorSettings,
        inertia: float,
        bounded: bool,
        force_bound: float,
        rate_bound: float,
    ) -> None:
        super().__init__(settings)
        self.m = inertia
        if not bounded:
            self.law = _AnyPosition(settings.model)
        self.force_bound = force_bound
        self.rate_bound = rate_bound

    def _update(self, y: float, current: float) -> float:
        # `current` is the axis's electromagnetic force (the Estimator's update order).
        td = self.td
        a = self.accel.update(td.update(y))
        self.position = td.x1
        self.velocity = td.x2
        self.acceleration = a
        self.em_force = current
        return current - self.m * a


class SixDofEstimator:
    """The estimates of the axes `axes` (0-4: x, y, z, pitch, yaw) from the measured pose and
    coil currents; K5 from `table` (the estimator's model of the coils, `model`).

    ``update(pose, currents, pose_valid, currents_valid)`` takes sample k and returns the
    five estimates f (0 on an axis without one): each the last valid one while its chain's
    estimate is invalid (Estimator semantics). ``chains`` maps axis -> AxisTd."""

    __slots__ = (
        "_f",
        "_i",
        "_i_buf",
        "_node",
        "_one",
        "_pack",
        "_rows",
        "axes",
        "chains",
        "estimates",
        "single",
        "table",
    )

    def __init__(
        self,
        settings: EstimatorSettings,
        model: SixDofSettings,
        table: WrenchTable,
        axes: Sequence[int],
    ) -> None:
        if settings.estimator != "td":
            raise ValueError(
                f"estimator={settings.estimator!r}: the 6-DOF loop has the paper's TD chain (td)"
            )
        self.table = table
        self.axes = tuple(axes)
        wm = WrenchModel(table.model.coils, model.model)
        hp = hover_pose(model)
        e = np.array([1.0, 0.0, 0.0])
        authority = wm.authority(hp[:3], e)
        j = inertia(model.model)
        lever = wm.half
        dt = settings.control_period
        mass = (model.model.mass,) * 3 + (float(j[1]),) * 2
        self.chains: dict[int, AxisTd] = {}
        for a in self.axes:
            scale = lever if a >= 3 else 1.0
            self.chains[a] = AxisTd(
                settings,
                mass[a],
                bounded=a == 0,
                force_bound=settings.estimate_force_margin * float(authority[a]),
                rate_bound=settings.estimate_rate_limit * dt * scale,
            )
        self.estimates = [0.0] * 5
        self.single = self.axes[0] if len(self.axes) == 1 else None
        # (axis, chain) of the single axis, None with more (one lookup less per sample).
        self._one = (self.axes[0], self.chains[self.axes[0]]) if len(self.axes) == 1 else None
        self._node: Node | None = None
        self._rows = np.zeros((0, 0))
        # The currents to numpy through struct: 0.5 us, where np.array of the list costs 0.8;
        # packed into the buffer of a view made once, and the product into its own (0.4 us
        # less than a new array of bytes and a new product each sample).
        self._i_buf = bytearray(8 * table.coils)
        self._i = np.frombuffer(self._i_buf)
        self._pack = struct.Struct(f"={table.coils}d").pack_into
        self._f = np.zeros(6)

    def update(
        self,
        pose: Sequence[float],
        currents: Sequence[float],
        pose_valid: Sequence[bool] = (True,) * 5,
        currents_valid: bool = True,
    ) -> list[float]:
        """Take sample k: the measured `pose` (5), coil `currents` [A] (10) and their
        validity; returns the five estimates [N, N m] (see the class)."""
        whole = currents_valid and all(pose_valid)
        est = self.estimates
        if not whole:  # no K without the whole pose: every chain holds
            for a, chain in self.chains.items():
                est[a] = chain.update(pose[a], math.nan, pose_valid[a], False)
            return est
        node, d = self.table.locate(pose)
        d0, d1, d2, d3, d4 = d
        one = self._one
        if one is not None:  # x alone (the default): its six rows only
            a, chain = one
            if node is not self._node:  # the node's rows of this axis, kept while it lasts
                self._node = node
                # Contiguous: a strided slice of the (F-ordered) rows is copied by every
                # product (~0.6 us); the product of the copy is the same, bit for bit.
                self._rows = np.ascontiguousarray(node.rows[6 * a : 6 * a + 6])
            try:
                self._pack(self._i_buf, 0, *currents)
            except struct.error as exc:  # not the coils' count of numbers
                n = self.table.coils
                raise ValueError(f"{n} coil currents expected, got {currents!r}") from exc
            rows = self._rows.dot(self._i, out=self._f).tolist()
            f = rows[0] + d0 * rows[1] + d1 * rows[2] + d2 * rows[3] + d3 * rows[4] + d4 * rows[5]
            est[a] = chain.update(pose[a], f, True, True)
            return est
        rows = node.rows.dot(np.array(currents)).tolist()
        for a, chain in self.chains.items():
            # The axis's row of K5 at the pose (Eq. 21) times the currents.
            b = 6 * a
            f = (
                rows[b]
                + d0 * rows[b + 1]
                + d1 * rows[b + 2]
                + d2 * rows[b + 3]
                + d3 * rows[b + 4]
                + d4 * rows[b + 5]
            )
            est[a] = chain.update(pose[a], f, True, True)
        return est
