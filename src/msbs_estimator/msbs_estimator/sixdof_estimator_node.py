"""sixdof_estimator (node `disturbance_estimator`): the 6-DOF load estimates, the paper's
TD chain on x (Eqs. 19-24) and, with estimate_axes=all, on y, z, pitch and yaw (issue 24
stage 3; docs/model-6dof.md, Sections 11 and 15).

Takes C1's pose k (PoseMeasurement) and the ten measured currents k (CoilCurrents) and
publishes the WrenchEstimate of sample k (msbs.sixdof.estimation.SixDofEstimator: f =
F_em - M a per axis, F_em from K5's row at the measured pose times the ten currents), which
the controller uses in period k+1: the offline loop's step 3 (msbs.sixdof.step). The node
builds its own K table from its model (the plant's SIXDOF_TABLE values and the K table's
spacing): the same nodes as the plant's and the controller's for the same values, so the
estimates are the offline loop's bit for bit.

Lockstep only so far: the poses and currents go through a Sequencer (msbs.loop.lockstep,
lead 2: the controller needs f(k) only at step k+1); step k is computed once both of step k
are here, a repeated input sends the cached estimate of its step again.

Besides the five estimates: `estimated` (the axes with a chain), `valid` (per axis, the
chain's verdict; false on an axis without a chain), `em_force` (the chained axes' F_em,
0 elsewhere) and `load`, the estimated load as it acts in the world frame about the centre
of mass (msbs.sixdof.loads.world_loads of the chained axes' loads, about the rod's axes at
the measured pitch and yaw; f is minus the load on y, z, pitch and yaw, f_d itself on x).
A parameter change is validated by building the estimator from the would-be values (a
refusal names what is wrong) and by the whole-loop check with the controller node's
reported values (msbs.sixdof.loop_check through msbs_graph.loop_guard: start-up values that
fail it end the node, exit 2; a change that fails it is refused naming the axis); accepted,
it rebuilds the estimator, which re-primes on the next sample.
"""

from __future__ import annotations

import math
from typing import Any

from msbs.estimation.estimators import EstimatorSettings
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.params import ParamError, ParamTable, Value
from msbs.sixdof.coils import coil_set
from msbs.sixdof.control_params import SIXDOF_CONTROL_PARAMS, SIXDOF_ESTIMATE_AXES
from msbs.sixdof.estimation import SixDofEstimator
from msbs.sixdof.loads import world_loads
from msbs.sixdof.loop_check import ESTIMATOR, SixDofLoopGuard
from msbs.sixdof.params import SIXDOF_TABLE, SixDofSettings
from msbs.sixdof.pose import axis_from_angles
from msbs.sixdof.table import WRENCH_TABLE_PARAMS, WrenchTable, WrenchTableSettings, hover_pose
from msbs.sixdof.warmup import (
    WarmTable,
    start_poses,
    warm_estimator,
    warm_table,
    working_poses,
)
from msbs.sixdof.wrench import WrenchModel
from msbs.topics import SIXDOF_CURRENT, SIXDOF_ESTIMATE, SIXDOF_POSE
from msbs_graph import wire
from msbs_graph.loop_guard import WholeLoopGuard
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.sequencer import REAL_TIME_PLANT_LEAD, sequence_fields
from msbs_graph.warm import warm_codecs
from msbs_interfaces.msg import CoilCurrents, PoseMeasurement, WrenchEstimate

# Where the arrays sit in the input records (their flat fields, msbs_graph.wire).
POSE = wire.codec(PoseMeasurement).fields.index("position_x")
POSE_VALID = wire.codec(PoseMeasurement).fields.index("valid_0")
CURRENT = wire.codec(CoilCurrents).fields.index("current_0")
_ZERO3 = (0.0, 0.0, 0.0)


def build_estimator(values: dict[str, Value], table: WrenchTable | None = None) -> SixDofEstimator:
    """The 6-DOF estimator of a node's `values` with `table` when given, else its own K
    table; ParamError says what is refused (the 6-DOF loop has the TD chain only)."""
    model = SixDofSettings.from_values(values)
    table = table or WrenchTable(
        WrenchModel(coil_set(model), model.model),
        hover_pose(model),
        WrenchTableSettings.from_values(values),
    )
    axes = SIXDOF_ESTIMATE_AXES[str(values["estimate_axes"])]
    try:
        return SixDofEstimator(EstimatorSettings.from_values(values), model, table, axes)
    except ValueError as exc:
        raise ParamError(str(exc)) from None


def warmed_estimator(values: dict[str, Value]) -> SixDofEstimator:
    """`build_estimator(values)` with its start-up warmed (msbs.sixdof.warmup): the K
    table's nodes where the rod starts, rests and works (about the hover pose) computed,
    every path of the update run once on a throwaway; the estimator returned is fresh (no
    state of the warm-up) on a WarmTable of those nodes, its estimates the offline loop's
    bit for bit."""
    throwaway = build_estimator(values)
    table = throwaway.table
    model = SixDofSettings.from_values(values)
    hover = [float(v) for v in hover_pose(model)]
    poses = start_poses(table, (model.x0, hover[0]))
    warm_table(table, poses + working_poses(table, [model.x0, *hover[1:]], hover))
    warm_estimator(throwaway, poses)
    return build_estimator(values, WarmTable(table, WrenchTableSettings.from_values(values)))


def sample_of(pose: Any, current: Any) -> tuple[list[float], list[bool], list[float], bool]:
    """(pose, its flags, the ten currents, their flag) of a PoseMeasurement and a
    CoilCurrents record, as the offline loop hands them on (lists of the same floats)."""
    return (
        list(pose[POSE : POSE + 5]),
        list(pose[POSE_VALID : POSE_VALID + 5]),
        list(current[CURRENT : CURRENT + 10]),
        current.valid,
    )


class SixDofEstimatorNode(LoopNode):
    """The 6-DOF `disturbance_estimator` node (module docstring): publishes
    /msbs/sixdof/estimator/wrench from /msbs/sixdof/c1/pose and /msbs/sixdof/coil/currents."""

    TABLE = ParamTable.union(
        GRAPH_PARAMS,
        ESTIMATOR_PARAMS,
        SIXDOF_TABLE,
        WRENCH_TABLE_PARAMS,
        SIXDOF_CONTROL_PARAMS.subset(("estimate_axes",)),
    )
    FIXED = ("control_period",)

    def __init__(self, node_name: str = "disturbance_estimator", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        if not self.lockstep:
            raise ParamError("lockstep=false: the 6-DOF graph runs in lockstep only so far")
        # Warmed before the endpoints exist (so before the plant can start): a real-time
        # plant does not wait for cold first samples (msbs.sixdof.warmup).
        self.est = warmed_estimator(self.values)
        warm_codecs(PoseMeasurement, CoilCurrents, WrenchEstimate)
        self.loop_guard = WholeLoopGuard(self, ESTIMATOR, make_guard=SixDofLoopGuard)
        self.raw = b""  # the last estimate as published
        self.done_k = -1
        self.invalid = 0
        self._invalid_before = 0
        self.out = self.outlet(WrenchEstimate, SIXDOF_ESTIMATE)
        # A lead of at least 2: the controller needs f(k) only at step k+1 (msbs.loop.
        # lockstep); REAL_TIME_PLANT_LEAD: a real-time plant does not wait for it.
        self.seq = self.sequenced(
            {
                "position": (PoseMeasurement, SIXDOF_POSE, 0),
                "current": (CoilCurrents, SIXDOF_CURRENT, 0),
            },
            self.out,
            lead=REAL_TIME_PLANT_LEAD,
        )

    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Estimate k from pose k and currents k."""
        pos = inputs["position"]
        y, y_ok, i_m, i_ok = sample_of(pos, inputs["current"])
        f = self.est.update(y, i_m, y_ok, i_ok)
        chains = self.est.chains
        estimated = [a in chains for a in range(5)]
        valid = [a in chains and chains[a].valid for a in range(5)]
        if not all(valid[a] for a in chains):
            self.invalid += 1
        em = [chains[a].em_force if a in chains else 0.0 for a in range(5)]
        force, torque = self._load(f, y)
        self.done_k = k
        self.stamp = stamp = (pos.stamp_sec, pos.stamp_nanosec)
        self.raw = raw = self.out.send(
            *stamp,
            "",
            k,
            "td",
            *f,
            *estimated,
            *valid,
            *em,
            *(force or _ZERO3),
            *(torque or _ZERO3),
        )
        return raw

    def _load(
        self, f: list[float], y: list[float]
    ) -> tuple[list[float] | None, list[float] | None]:
        """The estimated load in the world frame (module docstring); none without a
        finite measured attitude when a moment is estimated."""
        chains = self.est.chains
        named = [
            (f[a] if a == 0 else -f[a]) if a in chains else 0.0 for a in range(5)
        ]  # as msbs.sixdof.loads names them: f_d along -x, F_y, F_z, M_pitch, M_yaw
        if (named[3] or named[4]) and not math.isfinite(y[3] + y[4]):
            named[3] = named[4] = 0.0
        return world_loads(named, lambda: axis_from_angles(y[3], y[4]).tolist())

    def lockstep_restart(self, k: int) -> None:
        """Start the estimator afresh at step k (a late joiner going back)."""
        self.est = build_estimator(self.values)

    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """Refuse would-be values the estimator cannot be built from, saying why."""
        try:
            build_estimator(new)
        except ParamError as exc:
            return str(exc)
        return self.loop_guard.check(new, changed)

    def apply_params(self, changed: set[str]) -> None:
        """Rebuild the estimator (it re-primes on the next sample)."""
        self.loop_guard.applied(self.values)
        self.est = build_estimator(self.values)

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: the sample, the estimates, invalid samples."""
        before, self._invalid_before = self._invalid_before, self.invalid
        fields: dict[str, object] = {
            "estimator": "td",
            "dof": 6,
            "sample": self.done_k,
            "estimate_axes": str(self.values["estimate_axes"]),
            "estimates": ", ".join(f"{e:.6g}" for e in self.est.estimates),
            "invalid_estimates": self.invalid,
            "condition_number_max": self.est.table.condition_max,
            **self.loop_guard.fields(),
            **sequence_fields(self.seq),
        }
        if (failure := self.loop_guard.failure()) is not None:
            return ERROR, failure, fields
        if self.invalid > before:
            return WARN, f"{self.invalid - before} samples with an invalid estimate", fields
        return OK, "estimating" if self.done_k >= 0 else "waiting for samples", fields


def main(args: list[str] | None = None) -> int:
    """Run the `sixdof_estimator` executable (one node in its own process)."""
    return main_for(SixDofEstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
