"""sixdof_controller (node `controller`): the 6-DOF controller with the coil allocation
(issue 24 stage 3; docs/model-6dof.md, Sections 11, 12 and 15).

Answers sample k with the ten coil voltages (CoilCommands): from C1's pose k, the ten
measured currents k and exactly the WrenchEstimate of sample k-1 (five zeros before sample
0), msbs.sixdof.controller.SixDofController (the paper's DFCF on x, a PID per other axis,
the allocation from K5 at the measured pose within each coil's limits, a current loop per
coil): the offline loop's step 2 (msbs.sixdof.step.SixDofControls). Lockstep only so far:
the three inputs go through a Sequencer (msbs.loop.lockstep, the estimate at lag 1, as
msbs.loop.step.LAGS), so command k is computed once all three are here, strictly in order,
and a repeated input sends the cached command of its step again.

Parameters: SIXDOF_CONTROLLER_TABLE (the x axis's one-axis parameters with their meaning,
the controller's model of the rod and coils, its K table, the other axes' gains and the
allocation's). The whole-loop check (msbs.sixdof.loop_check, through msbs_graph.loop_guard
with the estimator node's reported values): the 6-DOF loop linearised about hover
(SixDofClosedLoop.check) must hold every axis, else the start-up ends the node (exit 2), a
change is refused with the reason naming the axis, and an estimator whose report makes the
loop fail is noted at ERROR; `allow_unstable` runs anyway with a warning. A value the
controller cannot run is refused naming it. With `lift_time` > 0 (LIFT_PARAMS, the lift-off
scenario's; docs/model-6dof.md Section 18) the controller runs the offline loop's lift-off
reference (msbs.sixdof.support.LiftReference): the y, z, pitch and yaw targets follow the
measured rest pose until `lift_start`, then the minimum-jerk ramp to hover with its
feed-forward. Accepted changes rebuild the controller
between two steps (its integrators start again). `~/estop` latches 0 V on every coil
until `~/rearm` (std_srvs/Trigger). The plant's latch (sixdof_plant_sim: /msbs/sixdof/safety,
TRANSIENT_LOCAL; msbs_graph.safety.PlantLatch, as the one-axis controller's) is followed: a
controller started while it is set comes up e-stopped, the plant's re-arm (/plant/rearm)
clears it, and `~/rearm` is refused meanwhile. Every command carries the controller's identity
(msbs.runtime.coil_guard.writer_identity) in header.frame_id, as the one-axis controller's.
A refused compensation (x's beyond its bound, a lateral one beyond the coils' authority, a
non-finite estimate) or an x position outside the gap is counted in the diagnostics
(`compensation_refusals`, `out_of_range_positions`, `last_refusal` in words), and the
report of a window that had any is WARN, as the one-axis controller's.
"""

from __future__ import annotations

from typing import Any

from std_srvs.srv import Trigger

from msbs.control.dfcf import COMPENSATION_REFUSED, OUT_OF_RANGE, STATUS_ESTOP, STATUS_OK
from msbs.params import LOOP_PARAMS, ParamError, ParamTable, Value
from msbs.runtime.coil_guard import writer_identity
from msbs.sixdof.controller import (
    SIXDOF_CONTROLLER_TABLE,
    SixDofCommand,
    SixDofController,
    SixDofControllerSettings,
)
from msbs.sixdof.loop_check import CONTROLLER, SixDofLoopGuard
from msbs.sixdof.step import lift_reference_of
from msbs.sixdof.support import LIFT_PARAMS, LiftReference
from msbs.sixdof.table import WrenchTable
from msbs.sixdof.warmup import (
    WarmTable,
    start_poses,
    warm_controller,
    warm_table,
    working_poses,
)
from msbs.topics import SIXDOF_COMMAND, SIXDOF_CURRENT, SIXDOF_ESTIMATE, SIXDOF_POSE
from msbs_graph import wire
from msbs_graph.loop_guard import WholeLoopGuard
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.safety import SIXDOF_SAFETY, PlantLatch, fqn
from msbs_graph.sequencer import REAL_TIME_PLANT_LEAD, sequence_fields
from msbs_graph.warm import warm_codecs
from msbs_interfaces.msg import CoilCommands, CoilCurrents, PoseMeasurement, WrenchEstimate

# Where the arrays sit in the input records (their flat fields, msbs_graph.wire).
POSE = wire.codec(PoseMeasurement).fields.index("position_x")
POSE_VALID = wire.codec(PoseMeasurement).fields.index("valid_0")
CURRENT = wire.codec(CoilCurrents).fields.index("current_0")
ESTIMATE = wire.codec(WrenchEstimate).fields.index("estimate_0")
MODES = {
    "none": CoilCommands.MODE_NONE,
    "voltage": CoilCommands.MODE_VOLTAGE,
    "current": CoilCommands.MODE_CURRENT,
}
_NO_ESTIMATE = (0.0,) * 5  # f(-1): none before sample 0


def build_controller(
    values: dict[str, Value], table: WrenchTable | None = None
) -> SixDofController:
    """The controller of `values` with its lift-off reference when `lift_time` > 0 (as
    the offline loop's: msbs.sixdof.step.lift_reference_of), on `table` when given (its
    own otherwise); ParamError for values it cannot run."""
    ctl = SixDofController(SixDofControllerSettings.from_values(values), table)
    ctl.reference = lift_reference_of(values, ctl)
    return ctl


def warmed_controller(values: dict[str, Value]) -> SixDofController:
    """`build_controller(values)` with its start-up warmed (msbs.sixdof.warmup): the K
    table's nodes where the rod starts, rests and works (about its target) and the
    allocation's computed, every path of the update run once on a throwaway; the
    controller returned is fresh (no state of the warm-up) on a WarmTable of them, its
    numbers the offline loop's bit for bit."""
    throwaway = build_controller(values)
    s = throwaway.settings
    poses = start_poses(throwaway.table, (s.model.x0, s.x.gains.target), s.target_z)
    target = [s.x.gains.target, s.target_y, s.target_z, s.target_pitch, s.target_yaw]
    work = working_poses(throwaway.table, [s.model.x0, *target[1:]], target)
    warm_table(throwaway.table, poses + work)
    fresh = build_controller(values, WarmTable(throwaway.table, s.table))
    warm_controller(throwaway, fresh, poses)
    return fresh


def _carry(old: LiftReference | None, new: LiftReference | None, k: int) -> None:
    """A rebuilt controller's lift reference goes on from sample `k` with the rest pose
    the old one measured (its ramp starts from there, not from zero)."""
    if old is not None and new is not None:
        new.k, new.rest, new.n_rest = k, list(old.rest), old.n_rest


class SixDofControllerNode(LoopNode):
    """The 6-DOF `controller` node (module docstring): publishes
    /msbs/sixdof/controller/commands from the pose, the currents and the estimates."""

    TABLE = ParamTable.union(GRAPH_PARAMS, LOOP_PARAMS, SIXDOF_CONTROLLER_TABLE, LIFT_PARAMS)
    # The lift-off schedule is the run's, as the period is.
    FIXED = ("control_period", *LIFT_PARAMS.names())

    def __init__(self, node_name: str = "controller", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        if not self.lockstep:
            raise ParamError("lockstep=false: the 6-DOF graph runs in lockstep only so far")
        # Warmed before the endpoints exist (so before the plant can start): a real-time
        # plant does not wait, and cold first samples answered 2.5-3.1 ms late kicked the
        # rod off its support (msbs.sixdof.warmup).
        self.ctl = warmed_controller(self.values)
        warm_codecs(PoseMeasurement, CoilCurrents, WrenchEstimate, CoilCommands)
        self.loop_guard = WholeLoopGuard(
            self, CONTROLLER, unsafe="it keeps controlling", make_guard=SixDofLoopGuard
        )
        self.raw = b""  # the last command as published
        self.answered_k = -1
        self.counts = {"safe_cycles": 0, "unmet_cycles": 0, "saturated_cycles": 0}
        self.status = -1  # of the last command sent; a change is logged once
        self._refusals_seen = (0, 0)  # the controller's refusal counts at the last report
        self.identity = writer_identity(fqn(self.get_namespace(), self.get_name()))
        self.out = self.outlet(CoilCommands, SIXDOF_COMMAND)
        self.seq = self.sequenced(
            {
                "position": (PoseMeasurement, SIXDOF_POSE, 0),
                "current": (CoilCurrents, SIXDOF_CURRENT, 0),
                "estimate": (WrenchEstimate, SIXDOF_ESTIMATE, 1),
            },
            self.out,
            lead=REAL_TIME_PLANT_LEAD,  # a real-time plant does not wait for this node
        )
        self.estop_srv = self.create_service(Trigger, "~/estop", self._estop)
        self.rearm_srv = self.create_service(Trigger, "~/rearm", self._rearm)
        # The 6-DOF plant's latch (/msbs/sixdof/safety), as the one-axis controller's.
        self.plant_latch = PlantLatch(
            self, lambda: self.ctl.estop(), lambda: self.ctl.rearm(), SIXDOF_SAFETY
        )

    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Command k from pose k, currents k and the estimates of sample k-1."""
        pos, cur, est = inputs["position"], inputs["current"], inputs["estimate"]
        f = _NO_ESTIMATE if est is None else est[ESTIMATE : ESTIMATE + 5]
        if self.ctl.reference is not None:
            # The lift ramp at sample k's time, not at this node's count of updates: they
            # differ after a skip (a real-time source 40 steps ahead) or a late join.
            self.ctl.reference.k = k
        c = self.ctl.update(
            list(pos[POSE : POSE + 5]),
            list(cur[CURRENT : CURRENT + 10]),
            list(f),
            list(pos[POSE_VALID : POSE_VALID + 5]),
            cur.valid,
        )
        self.stamp = (pos.stamp_sec, pos.stamp_nanosec)
        return self._send(c, k)

    def _send(self, c: SixDofCommand, k: int) -> bytes:
        self.answered_k = k
        counts = self.counts
        counts["safe_cycles"] += c.safe_output
        counts["unmet_cycles"] += c.unmet
        counts["saturated_cycles"] += c.saturated
        s = self.ctl.settings
        self.raw = raw = self.out.send(
            *self.stamp,
            self.identity,
            k,
            *c.voltages,
            *c.current_refs,
            *c.demand,
            *c.achieved,
            *c.compensation,
            c.unmet,
            c.saturated,
            c.safe_output,
            c.status,
            s.x.gains.target,
            s.target_y,
            s.target_z,
            s.target_pitch,
            s.target_yaw,
            MODES[self.ctl.x.mode],
        )
        if c.status != self.status:  # noted after the send: the log is not on its path
            level = OK if c.status == STATUS_OK else ERROR if c.status == STATUS_ESTOP else WARN
            what = "controlling" if c.status == STATUS_OK else "safe output (0 V on every coil)"
            self.note("status", c.status, f"{what}: status {c.status} (sample {k})", level)
            self.status = c.status
        return raw

    def lockstep_restart(self, k: int) -> None:
        """Start the controller afresh at step k (a late joiner going back); an e-stop
        and the lift-off schedule's progress are kept."""
        old = self.ctl
        self.ctl = build_controller(self.values)
        _carry(old.reference, self.ctl.reference, k)
        # The run's counts go on (the report's per-window refusals and the final counts).
        for key, n in old.counts.items():
            self.ctl.counts[key] += n
        self.ctl.refusal = old.refusal
        if old.estopped:
            self.ctl.estop()

    def _estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.ctl.estop()
        response.success = True
        response.message = "e-stop latched: 0 V on every coil until ~/rearm"
        self.note("estop", True, response.message, ERROR)
        return response

    def _rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        refusal = self.plant_latch.rearm_refusal()
        if refusal:
            response.success = False
            response.message = refusal
            return response
        self.ctl.rearm()
        response.success = True
        response.message = "re-armed: the next sample is controlled"
        self.note("estop", False, response.message)
        return response

    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """Refuse would-be values the controller cannot run or whose linearised 6-DOF loop
        fails its check (the reason names the parameter or the axis)."""
        try:
            build_controller(new)
        except ParamError as exc:
            return str(exc)
        return self.loop_guard.check(new, changed)

    def apply_params(self, changed: set[str]) -> None:
        """Rebuild the controller from the accepted values (between two steps)."""
        self.loop_guard.applied(self.values)
        self.lockstep_restart(self.answered_k + 1)

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: the sample, the counts, the loop check."""
        fields: dict[str, object] = {
            "dof": 6,
            "cycles": self.answered_k + 1,
            "estopped": self.ctl.estopped,
            "plant_estopped": self.plant_latch.estopped,
            "sample": self.answered_k,
            **self.loop_guard.fields(),
            "table_nodes": self.ctl.table.nodes,
            "condition_number_max": self.ctl.table.condition_max,
            **self.counts,
            **self.ctl.counts,
            "last_refusal": self.ctl.refusal,
            **sequence_fields(self.seq),
        }
        # Refusals since the last report (a rebuilt controller carries the counts on).
        seen = (self.ctl.counts[COMPENSATION_REFUSED], self.ctl.counts[OUT_OF_RANGE])
        new = [n - w for n, w in zip(seen, self._refusals_seen, strict=True)]
        self._refusals_seen = seen
        if any(new):  # logged when what it refuses changes, as the one-axis node's
            self.note("refused", self.ctl.refusal, f"refused: {self.ctl.refusal}", WARN)
        if self.plant_latch.estopped:
            return ERROR, "the plant is e-stopped: 0 V until /plant/rearm", fields
        if self.ctl.estopped:
            return ERROR, "e-stop latched: 0 V until ~/rearm", fields
        if (failure := self.loop_guard.failure()) is not None:
            return ERROR, failure, fields
        if any(new):
            return (
                WARN,
                f"refused {new[0]} compensations, {new[1]} positions: {self.ctl.refusal}",
                fields,
            )
        if self.answered_k < 0:
            return OK, "waiting for samples", fields
        return OK, "controlling", fields


def main(args: list[str] | None = None) -> int:
    """Run the `sixdof_controller` executable (one node in its own process)."""
    return main_for(SixDofControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
