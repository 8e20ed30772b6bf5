"""sixdof_plant_sim (node `plant`): the rod in six degrees of freedom, its ten coils, their
current sensors and the external loads (issue 24 stage 3; docs/model-6dof.md, Sections 5,
9, 13 and 15).

The plant half of the 6-DOF period (msbs.sixdof.step.SixDofPlantSide, msbs.loop.step's
steps 1 and 4) as a node: at step k it publishes the true state (SixDofPlantState, which
the C1 node `pose_sensor` samples) and the ten coils' measured currents (CoilCurrents,
msbs.sixdof.sensor.CoilCurrentSensor, seeded sensor_seed + 1), then /clock; when the
CoilCommands answering step k arrive it holds their ten voltages over the period under the
five loads of t = k T_s (msbs.sixdof.loads, the moments about the rod's axes at its
attitude of the period's start): `SixDofPlantSide.hold`, the offline loop's own step.

Lockstep only, so far (the 6-DOF graph's stage 3b): the plant advances one period per
command of the step it waits on; if none comes within `lockstep_timeout` it sends steps
k-1 and k again, which carry every dependency of command k (msbs.loop.lockstep), and it
starts (step 0) only once every link of the 6-DOF loop (msbs.topics.SIXDOF_LOOP_LINKS)
and every node named in `wait_for` has matched. `lockstep:=false` is refused at start-up
(exit 2) rather than run without the real-time plant side (the coil guard, watchdog and
late-command hold of plant_sim are not built for ten coils yet).

The state's `voltage` is what the chopper applied over the period before (0 at step 0),
`em_wrench` K(pose) I from the plant's own K table at the state's pose (the loop's K,
docs Section 9; the elliptic-integral field, 0.2 ms, is not evaluated per step).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rosgraph_msgs.msg import Clock

from msbs.loop import lockstep
from msbs.params import DISTURBANCE_PARAMS, GATE_PARAMS, ParamError, ParamTable
from msbs.sixdof.coils import COILS
from msbs.sixdof.loads import (
    LOAD_PARAMS,
    START_PARAMS,
    Loads,
    LoadSettings,
    StartSettings,
    world_loads,
)
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.params import SIXDOF_TABLE, SixDofSettings
from msbs.sixdof.pose import quat_from_angles, rotation_matrix
from msbs.sixdof.sensor import CoilCurrentSensor, CoilCurrentSettings
from msbs.sixdof.step import SixDofPlantSide
from msbs.sixdof.table import WRENCH_TABLE_PARAMS, WrenchTableSettings
from msbs.topics import CLOCK, SIXDOF_COMMAND, SIXDOF_CURRENT, SIXDOF_LOOP_LINKS, SIXDOF_STATE
from msbs_graph import wire
from msbs_graph.lockstep_watch import LockstepWatch
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.readiness import StartGate
from msbs_interfaces.msg import CoilCommands, CoilCurrents, SixDofPlantState
from msbs_plant.plant_node import NODE_PARAMS

PACK_CURRENTS = wire.codec(CoilCurrents).pack
PACK_STATE = wire.codec(SixDofPlantState).pack
# Where the ten voltages sit in a CoilCommands record (its flat fields, msbs_graph.wire).
VOLTAGE = wire.codec(CoilCommands).fields.index("voltage_0")
_ZERO3 = (0.0, 0.0, 0.0)


class SixDofPlantNode(LoopNode):
    """The 6-DOF `plant` node (module docstring): LoopPlant under the loads, ten coil
    current sensors; publishes /msbs/sixdof/plant/state and /msbs/sixdof/coil/currents,
    applies /msbs/sixdof/controller/commands, paces the lockstep loop with /clock."""

    TABLE = ParamTable.union(
        GRAPH_PARAMS,
        NODE_PARAMS,
        GATE_PARAMS,
        SIXDOF_TABLE,
        WRENCH_TABLE_PARAMS,
        CoilCurrentSettings.TABLE,
        DISTURBANCE_PARAMS,
        LOAD_PARAMS,
        START_PARAMS,
    )
    # The rod, coils, K table and start pose are the run's; loads and sensor noise may
    # change between two steps.
    FIXED = (*SIXDOF_TABLE.names(), *WRENCH_TABLE_PARAMS.names(), *START_PARAMS.names())

    def __init__(self, node_name: str = "plant", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        if not self.lockstep:
            raise ParamError(
                "lockstep=false: the 6-DOF graph runs in lockstep only so far (its real-time "
                "plant side is not built); give lockstep:=true"
            )
        v = self.values
        settings = SixDofSettings.from_values(v)
        self.plant = LoopPlant(settings, table_settings=WrenchTableSettings.from_values(v))
        start = StartSettings.from_values(v)
        self.plant.reset(
            np.array([settings.x0, start.y0, start.z0]), quat_from_angles(start.pitch0, start.yaw0)
        )
        # The offline loop's plant half: hold() is step 4; C1 is the pose_sensor node.
        self.side = SixDofPlantSide(self.plant)
        self.amps = CoilCurrentSensor(CoilCurrentSettings.from_values(v), COILS)
        self.loads = Loads(LoadSettings.from_values(v))
        self.load: list[float] = [0.0] * 5
        self.dt = settings.control_period
        self.period_ns = round(self.dt * 1e9)
        self.stepper = lockstep.Stepper()
        self.running = False
        self.complete = False
        self.bad_commands = 0
        self.cycles = 0
        self.watch = LockstepWatch(
            self,
            self.stepper,
            step=lambda: self.plant.k,
            progress=lambda: self.cycles,
            resend=lambda j: self._send(*self.sent[j]),
        )
        self._set_last_step()
        # Steps k-1 and k as published (state, currents, stamp), for a resend.
        self.sent: dict[int, tuple[bytes, bytes, tuple[int, int]]] = {}
        self.clock_msg = Clock()
        self.clock_out = self.outlet(Clock, CLOCK)
        self.current_out = self.outlet(CoilCurrents, SIXDOF_CURRENT)
        self.state_out = self.outlet(SixDofPlantState, SIXDOF_STATE)
        self.command_in = self.inlet(CoilCommands, SIXDOF_COMMAND, self._on_command)
        self.gate = StartGate(self, str(v["wait_for"]), SIXDOF_LOOP_LINKS)
        self._start_timer = self.create_timer(0.02, self._wait_for_loop, clock=self.steady)

    # ---------------------------------------------------------------- start-up
    def _wait_for_loop(self) -> None:
        missing = self.gate.missing(self.readiness_counts())
        if missing:
            self.note("loop", "waiting", "waiting for the 6-DOF loop: " + ", ".join(missing))
            return
        self._start_timer.cancel()
        self.running = True
        self.note("loop", "running", "6-DOF loop complete: starting at step 0 (lockstep)")
        self._publish()
        self.watch.arm()
        self._check_complete()

    # ---------------------------------------------------------------- the loop
    def _publish(self) -> None:
        """Publish step k: the true state, the measured currents, then /clock; the loads
        held over period k are taken now, at t = k T_s (the offline loop's)."""
        p = self.plant
        k = p.k
        self.load = self.loads.axes(k * self.dt)
        self.stamp = sec, nsec = divmod(k * self.period_ns, 1_000_000_000)
        i_m, i_ok = self.amps.sample(p.currents)
        currents = PACK_CURRENTS(sec, nsec, "", k, *i_m, i_ok)
        state = PACK_STATE(sec, nsec, "", k, *self._state_fields())
        self._send(state, currents, (sec, nsec))
        self.sent[k] = (state, currents, (sec, nsec))
        self.sent.pop(k - 2, None)

    def _state_fields(self) -> list[Any]:
        """SixDofPlantState's fields after `step`, in its order (module docstring)."""
        p = self.plant
        pose = p.pose
        q, _ang = p.attitude
        omega = rotation_matrix(np.array(q)).dot(p.w).tolist()  # body -> world
        currents = p.currents
        wrench = p.table.matrix(pose).dot(np.array(currents)).tolist()
        force, torque = world_loads(self.load, lambda: p.axis)
        return [
            *pose[:3],
            q[1],
            q[2],
            q[3],
            q[0],  # geometry_msgs/Quaternion is (x, y, z, w); the plant's (w, x, y, z)
            *p.v.tolist(),
            *omega,
            pose[3],
            pose[4],
            p.roll,
            *currents,
            *p.u.tolist(),
            *wrench,
            *(force or _ZERO3),
            *(torque or _ZERO3),
            *self.load,
            p.in_gap,
            *p.current_limited.tolist(),
        ]

    def _send(self, state: bytes, currents: bytes, stamp: tuple[int, int]) -> None:
        self.state_out.publish(state)
        self.current_out.publish(currents)
        c = self.clock_msg.clock
        c.sec, c.nanosec = stamp
        self.clock_out.publish(self.clock_msg)

    def _on_command(self, msg: Any) -> None:
        """A command: the plant steps when it answers the step it waits on."""
        if not self.running or self.complete or not self.stepper.answers(msg.sample_index):
            return  # a duplicate, a late repeat or one before the start
        u = list(msg[VOLTAGE : VOLTAGE + COILS])
        if not math.isfinite(sum(u)):
            self.bad_commands += 1
            self.note(
                "bad_command",
                True,
                f"non-finite coil voltage commanded at step {msg.sample_index}: 0 V on "
                "those coils instead",
                WARN,
            )
            u = [x if math.isfinite(x) else 0.0 for x in u]
        self.cycles += 1
        self.side.hold(u, self.load)
        self.stepper.advance()
        self._publish()
        self._check_complete()
        if not self.plant.in_gap:
            x, y, z = self.plant.pose[:3]
            self.note(
                "in_gap",
                False,
                f"the rod left the gap or reached the lateral stop at step {self.plant.k} "
                f"(x = {x:.4f} m, y = {y * 1e3:.2f} mm, z = {z * 1e3:.2f} mm); it rests there",
                ERROR,
            )

    def _set_last_step(self) -> None:
        duration = float(self.values["duration"])
        self.last_step = round(duration / self.dt) - 1 if duration > 0.0 else -1

    def _check_complete(self) -> None:
        if 0 <= self.last_step <= self.plant.k:
            self.complete = True
            self.watch.cancel()
            k = self.plant.k
            self.note("complete", True, f"run complete: {k + 1} steps ({(k + 1) * self.dt:g} s)")

    # ---------------------------------------------------------------- parameters
    def apply_params(self, changed: set[str]) -> None:
        """Loads and current-sensor noise from the next step on (the rest is FIXED)."""
        v = self.values
        if changed & (set(DISTURBANCE_PARAMS.names()) | set(LOAD_PARAMS.names())):
            self.loads = Loads(LoadSettings.from_values(v))
        if changed & set(CoilCurrentSettings.TABLE.names()):
            amps = CoilCurrentSensor(CoilCurrentSettings.from_values(v), COILS)
            if "sensor_seed" not in changed:
                amps.rng, amps.block, amps.k = self.amps.rng, self.amps.block, self.amps.k
            self.amps = amps
        if "duration" in changed:
            self._set_last_step()
        if "lockstep_timeout" in changed and self.watch.armed and not self.complete:
            self.watch.arm()

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: the step, the pose and the lockstep pace."""
        p = self.plant
        fields: dict[str, object] = {
            "mode": "lockstep",
            "dof": 6,
            "running": self.running,
            "complete": self.complete,
            "step": p.k,
            "sim_time_s": p.k * self.dt,
            "cycles": self.cycles,
            "lockstep_timeouts": self.watch.timeouts,
            "lockstep_resends": self.stepper.resends,
            "bad_commands": self.bad_commands,
            "in_gap": p.in_gap,
            "pose": ", ".join(f"{c:.6g}" for c in p.pose),
            "condition_number_max": p.table.condition_max,
            "table_nodes": p.table.nodes,
        }
        if not p.in_gap:
            return ERROR, "the rod left the gap or reached the lateral stop", fields
        if not self.running:
            return WARN, "waiting for the 6-DOF loop", fields
        if self.complete:
            return OK, "run complete", fields
        if self.watch.timeouts:
            return WARN, f"{self.watch.timeouts} lockstep timeouts", fields
        return OK, "running", fields


def main(args: list[str] | None = None) -> int:
    """Run the `sixdof_plant_sim` executable (one node in its own process)."""
    return main_for(SixDofPlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
