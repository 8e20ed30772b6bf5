"""sixdof_plant_sim (node `plant`): the rod in six degrees of freedom, its ten coils, their
current sensors and the external loads (issue 24 stage 3; docs/model-6dof.md, Sections 5,
9, 13, 15 and 17).

The plant half of the 6-DOF period (msbs.sixdof.step.SixDofPlantSide, msbs.loop.step's
steps 1 and 4) as a node: at step k it publishes the true state (SixDofPlantState, which
the C1 node `pose_sensor` samples) and the ten coils' measured currents (CoilCurrents,
msbs.sixdof.sensor.CoilCurrentSensor, seeded sensor_seed + 1); then it holds the ten
voltages the coil guard gives for step k over the period under the five loads of
t = k T_s (msbs.sixdof.loads, the moments about the rod's axes at its attitude of the
period's start): `SixDofPlantSide.hold`, the offline loop's own step. With `support=edges`
(SUPPORT_PARAMS; the lift-off scenario, docs/model-6dof.md Section 18) the rod rests on the
support's two V-notched edges and `hold` integrates their contact wherever the rod can
reach them, as offline: msbs.sixdof.step.support_of builds the same Support into LoopPlant.

The coils are the plant side's, as plant_sim's coil is (msbs.runtime.coil_guard, one
CoilGuard over the vector of ten voltages): a command is applied only if it comes from
the bound controller (its identity in header.frame_id, msbs.runtime.coil_guard.
writer_identity, which sixdof_controller sets); any other writer is refused, counted and
named in the diagnostics. The latch (`~/estop`, the controller's e-stop status, the
watchdog) gives 0 V on every coil until `~/rearm` here (std_srvs/Trigger), and is
published on /msbs/sixdof/safety (TRANSIENT_LOCAL, SafetyState); the intake, the latch's
notes and both services are msbs_graph.coil_intake, as plant_sim's.

- **Lockstep** (`lockstep:=true`): the plant publishes /clock and advances one period per
  command of the step it waits on (the guard then always gives that command, so a run
  equals `msbs sim --dof 6` bit for bit); if none comes within `lockstep_timeout` it sends
  steps k-1 and k again, which carry every dependency of command k (msbs.loop.lockstep).
- **Real time** (`lockstep:=false`): a steady periodic tick at 1/T_s (timing.Ticker under
  spin_nodes) steps the plant whatever arrived: every command since the last tick is
  offered to the guard (polled, never executed), and the coils get `guard.voltage(k)`: the
  command answering k, or one up to `command_hold` old (held, counted degraded; the tick
  counts it late), past that the watchdog ramps every coil linearly to 0 V over
  `safe_ramp` and latches (docs/model-6dof.md Section 17).

Either way it starts (step 0) only once every link of the 6-DOF loop
(msbs.topics.SIXDOF_LOOP_LINKS) and every node named in `wait_for` has matched. The
state's `voltage` is what the chopper applied over the period before (the guard's output,
clamped at u_max; 0 at step 0), `em_wrench` K(pose) I from the plant's own K table at the
state's pose (the loop's K, docs Section 9; the elliptic-integral field, 0.2 ms, is not
evaluated per step).
"""

from __future__ import annotations

import time
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from msbs.loop import lockstep
from msbs.params import DISTURBANCE_PARAMS, GATE_PARAMS, ParamTable
from msbs.runtime.coil_guard import GUARD_PARAMS, CoilGuard, GuardSettings
from msbs.runtime.timing import Latency, LoopStats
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
from msbs.sixdof.step import SixDofPlantSide, support_of
from msbs.sixdof.support import SUPPORT_PARAMS
from msbs.sixdof.table import WRENCH_TABLE_PARAMS, WrenchTableSettings, hover_pose
from msbs.sixdof.warmup import WarmTable, warm_table, working_poses
from msbs.topics import CLOCK, SIXDOF_COMMAND, SIXDOF_CURRENT, SIXDOF_LOOP_LINKS, SIXDOF_STATE
from msbs_graph import wire
from msbs_graph.coil_intake import CoilIntake
from msbs_graph.endpoints import Outlet, Polled
from msbs_graph.lockstep_watch import LockstepWatch
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.readiness import StartGate
from msbs_graph.safety import SIXDOF_SAFETY
from msbs_graph.warm import warm_codecs
from msbs_interfaces.msg import CoilCommands, CoilCurrents, SixDofPlantState
from msbs_plant.plant_node import COMMAND_QUEUE, LATE_WARN_SHARE, NODE_PARAMS, TICK_RING

# Where the ten voltages sit in a CoilCommands record (its flat fields, msbs_graph.wire).
VOLTAGE = wire.codec(CoilCommands).fields.index("voltage_0")
_ZERO3 = (0.0, 0.0, 0.0)


def _voltages(msg: Any) -> np.ndarray:
    """A CoilCommands record's ten voltages (V), as the guard takes them."""
    return np.array(msg[VOLTAGE : VOLTAGE + COILS])


class SixDofPlantNode(LoopNode):
    """The 6-DOF `plant` node (module docstring): LoopPlant under the loads, ten coil
    current sensors and the coil guard; publishes /msbs/sixdof/plant/state and
    /msbs/sixdof/coil/currents, applies /msbs/sixdof/controller/commands through the
    guard, paces the loop (lockstep: /clock; real time: its own tick)."""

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
        SUPPORT_PARAMS,
        GUARD_PARAMS,
    )
    # The rod, coils, K table, start pose, support and bound writer are the run's; loads,
    # sensor noise and the guard's bounds may change between two steps.
    FIXED = (
        *SIXDOF_TABLE.names(),
        *WRENCH_TABLE_PARAMS.names(),
        *START_PARAMS.names(),
        *SUPPORT_PARAMS.names(),
        "command_publisher",
    )

    def __init__(self, node_name: str = "plant", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        v = self.values
        settings = SixDofSettings.from_values(v)
        table_settings = WrenchTableSettings.from_values(v)
        start = StartSettings.from_values(v)
        at = np.array([settings.x0, start.y0, start.z0]), quat_from_angles(start.pitch0, start.yaw0)
        table = None if self.lockstep else self._warmed_table(settings, table_settings, at)
        self.plant = LoopPlant(settings, table, table_settings)
        self.plant.reset(*at)
        # The support under the rod (`support`, the lift-off scenario's), as the offline
        # loop builds it; None: none.
        self.plant.support = support_of(v, self.plant)
        # The offline loop's plant half: hold() is step 4; C1 is the pose_sensor node.
        self.side = SixDofPlantSide(self.plant)
        self.amps = CoilCurrentSensor(CoilCurrentSettings.from_values(v), COILS)
        self.loads = Loads(LoadSettings.from_values(v))
        self.load: list[float] = [0.0] * 5
        self.dt = settings.control_period
        self.period_ns = round(self.dt * 1e9)
        # The plant side's hold on the ten coils: bound writer, watchdog, latch.
        self.guard = CoilGuard(GuardSettings.from_values(v), np.zeros(COILS))
        self.stepper = lockstep.Stepper()
        self.running = False
        self.complete = False
        self.late = 0  # real time: steps whose own command had not arrived at the tick
        self.stats = LoopStats(self.dt, deadlines=not self.lockstep)
        # Real time: the tick that published state k -> the command answering k received
        # here (the whole loop: plant -> C1 -> controller -> plant).
        self.loop_latency = Latency()
        self.tick_ns = [0] * TICK_RING
        self._window = (0, 0, 0, 0)  # misses, late, steps, refused at the last report
        self.watch = LockstepWatch(
            self,
            self.stepper,
            step=lambda: self.plant.k,
            progress=lambda: self.stats.cycles,
            resend=lambda j: self._send(*self.sent[j]),
        )
        self._set_last_step()
        # Lockstep: steps k-1 and k as published (state, currents, stamp), for a resend.
        self.sent: dict[int, tuple[bytes, bytes, tuple[int, int]]] = {}
        self._make_endpoints()
        self.gate = StartGate(self, str(v["wait_for"]), SIXDOF_LOOP_LINKS)
        self._tick_timer: Any = None  # a Ticker or a ROS timer (LoopNode.periodic)
        self._start_timer = self.create_timer(0.02, self._wait_for_loop, clock=self.steady)

    def _warmed_table(
        self,
        settings: SixDofSettings,
        table_settings: WrenchTableSettings,
        at: tuple[NDArray[np.float64], NDArray[np.float64]],
    ) -> WarmTable:
        """Real time: the plant's K table warmed by a throwaway rod's first periods from
        the start pose `at` (the table's nodes there, the support's contact, numpy's and
        the interpreter's first runs), before the endpoints exist. Cold, the first ticks
        came 1.2 ms late and the ticker's catch-up squeezed the next periods, so the
        controller's first answers missed them (msbs.sixdof.warmup has why that matters).
        A node is a pure function of its key: the plant's numbers are kept."""
        rod = LoopPlant(settings, table_settings=table_settings)
        rod.reset(*at)
        rod.support = support_of(self.values, rod)
        side = SixDofPlantSide(rod)
        for u in (0.0, 0.0, 2.0, 2.0, -2.0):
            side.hold([u] * COILS, [0.0] * 5)
            q, _ang = rod.attitude
            rotation_matrix(cast(NDArray[np.float64], q)).dot(rod.w)
            rod.table.matrix(rod.pose).dot(np.array(rod.currents))
            world_loads([1e-3] * 5, lambda: rod.axis)
        # The nodes of the rod's way from its start to hover and of its swings there
        # (msbs.sixdof.warmup.working_poses: a node first met in a period costs 1-2 ms).
        hover = [float(v) for v in hover_pose(settings)]
        start = [float(at[0][0]), float(at[0][1]), float(at[0][2]), *hover[3:]]
        warm_table(rod.table, working_poses(rod.table, start, hover))
        warm_codecs(SixDofPlantState, CoilCurrents, CoilCommands)
        return WarmTable(rod.table, table_settings)

    def _make_endpoints(self) -> None:
        """The outlets, the command input (lockstep: executed; real time: polled at the
        tick, best effort, the last COMMAND_QUEUE kept so a second writer's cannot hide
        the bound controller's), the e-stop services and the latch's first state."""
        self.clock_msg = Clock()
        self.clock_out = self.outlet(Clock, CLOCK) if self.lockstep else None
        self.current_out = self.outlet(CoilCurrents, SIXDOF_CURRENT)
        self.state_out = self.outlet(SixDofPlantState, SIXDOF_STATE)
        self.command_in = (
            self.inlet(CoilCommands, SIXDOF_COMMAND, self._on_command)
            if self.lockstep
            else self.polled(
                CoilCommands,
                SIXDOF_COMMAND,
                QoSProfile(
                    history=HistoryPolicy.KEEP_LAST,
                    depth=COMMAND_QUEUE,
                    reliability=ReliabilityPolicy.BEST_EFFORT,
                ),
            )
        )
        # The guard's intake: commands, the latch on /msbs/sixdof/safety, ~/estop, ~/rearm.
        self.intake = CoilIntake(
            self,
            self.guard,
            lambda: self.plant.k,
            self._stamp,
            topic=SIXDOF_SAFETY,
            voltage_of=_voltages,
        )

    # ---------------------------------------------------------------- start-up
    def _wait_for_loop(self) -> None:
        missing = self.gate.missing(self.readiness_counts())
        if missing:
            self.note("loop", "waiting", "waiting for the 6-DOF loop: " + ", ".join(missing))
            return
        self._start_timer.cancel()
        self.running = True
        mode = "lockstep" if self.lockstep else f"real time, {1.0 / self.dt:g} Hz"
        self.note("loop", "running", f"6-DOF loop complete: starting at step 0 ({mode})")
        self._publish()
        if self.lockstep:
            self.watch.arm()
        else:
            self._tick_timer = self.periodic(self.dt, self._tick)
        self._check_complete()

    # ---------------------------------------------------------------- the loop
    def _publish(self) -> None:
        """Publish step k: the true state, the measured currents, then /clock (lockstep);
        the loads held over period k are taken now, at t = k T_s (the offline loop's)."""
        p = self.plant
        k = p.k
        self.load = self.loads.axes(k * self.dt)
        ns = k * self.period_ns if self.lockstep else time.time_ns()
        self.tick_ns[k % TICK_RING] = ns
        self.stamp = sec, nsec = divmod(ns, 1_000_000_000)
        i_m, i_ok = self.amps.sample(p.currents)
        # The state first, then the currents (the order every reader sees; _send's).
        state = self.state_out.send(sec, nsec, "", k, *self._state_fields())
        currents = self.current_out.send(sec, nsec, "", k, *i_m, i_ok)
        if self.clock_out is not None:
            self._publish_clock(self.clock_out, (sec, nsec))
        if self.lockstep:
            self.sent[k] = (state, currents, (sec, nsec))
            self.sent.pop(k - 2, None)

    def _state_fields(self) -> list[Any]:
        """SixDofPlantState's fields after `step`, in its order (module docstring)."""
        p = self.plant
        pose = p.pose
        q, _ang = p.attitude
        # Body -> world. rotation_matrix unpacks the four numbers it is given: the
        # plant's floats (their products are numpy's, bit for bit) cost 2.8 us here, a
        # numpy array's elements 6.9 us.
        omega = rotation_matrix(cast(NDArray[np.float64], q)).dot(p.w).tolist()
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
        """A lockstep resend of a step as it was published."""
        self.state_out.publish(state)
        self.current_out.publish(currents)
        if self.clock_out is not None:
            self._publish_clock(self.clock_out, stamp)

    def _publish_clock(self, out: Outlet, stamp: tuple[int, int]) -> None:
        c = self.clock_msg.clock
        c.sec, c.nanosec = stamp
        out.publish(self.clock_msg)

    def _tick(self) -> None:
        """Real time: every command since the last tick to the guard, then one step."""
        polled = cast(Polled, self.command_in)
        if not self.intake.drain(polled, self.plant.k, self.tick_ns, self.loop_latency):
            self.late += 1  # the command answering this step did not arrive within T_s
        self._step()

    def _on_command(self, msg: Any) -> None:
        """Lockstep: a command to the guard; the plant steps when it answers the step it
        waits on (a duplicate, a late repeat or one before the start does not)."""
        if self._offer(msg) and self.running and not self.complete:
            if self.stepper.answers(msg.sample_index):
                self._step()

    def _offer(self, msg: Any) -> bool:
        """Lockstep: offer a command's ten voltages to the guard; True if it came from
        the bound controller."""
        return self.intake.offer(msg, _voltages(msg))

    def _step(self) -> None:
        """One period with the guard's voltages for it (what reaches the ten coils)."""
        if self.complete:
            return
        self.stats.cycle()
        u = self.intake.voltage(self.plant.k)
        self.side.hold(u.tolist(), self.load)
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
            if self._tick_timer is not None:
                self._tick_timer.cancel()
            self.watch.cancel()
            k = self.plant.k
            self.note("complete", True, f"run complete: {k + 1} steps ({(k + 1) * self.dt:g} s)")

    def _stamp(self) -> tuple[int, int]:
        """The stamp of the latest step published (sec, nanosec), for the safety topic."""
        return divmod(self.tick_ns[self.plant.k % TICK_RING], 1_000_000_000)

    # ---------------------------------------------------------------- parameters
    def apply_params(self, changed: set[str]) -> None:
        """Loads, current-sensor noise and the guard's bounds from the next step on (the
        rest is FIXED)."""
        v = self.values
        if changed & (set(DISTURBANCE_PARAMS.names()) | set(LOAD_PARAMS.names())):
            self.loads = Loads(LoadSettings.from_values(v))
        if changed & set(CoilCurrentSettings.TABLE.names()):
            amps = CoilCurrentSensor(CoilCurrentSettings.from_values(v), COILS)
            if "sensor_seed" not in changed:
                amps.rng, amps.block, amps.k = self.amps.rng, self.amps.block, self.amps.k
            self.amps = amps
        if changed & set(GUARD_PARAMS.names()):
            self.guard.configure(GuardSettings.from_values(v))
        if "duration" in changed:
            self._set_last_step()
        if "lockstep_timeout" in changed and self.watch.armed and not self.complete:
            self.watch.arm()

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: the step, the pose, the pace (lockstep's
        timeouts, real time's rate and late commands) and the guard's counters."""
        p = self.plant
        g = self.guard
        fields: dict[str, object] = {
            "mode": "lockstep" if self.lockstep else "real time",
            "dof": 6,
            "running": self.running,
            "complete": self.complete,
            "step": p.k,
            "sim_time_s": p.k * self.dt,
            **self.stats.fields(),
            **self.loop_latency.fields("loop"),
            "late_commands": self.late,
            "lockstep_timeouts": self.watch.timeouts,
            "lockstep_resends": self.stepper.resends,
            "bad_commands": self.intake.bad_commands,
            "in_gap": p.in_gap,
            "pose": ", ".join(f"{c:.6g}" for c in p.pose),
            "voltage": ", ".join(f"{u:.6g}" for u in p.u.tolist()),
            "condition_number_max": p.table.condition_max,
            "table_nodes": p.table.nodes,
            **g.fields(),
        }
        self.intake.publish()  # the repeat (SAFETY_REPEAT_S) while nothing changes
        return (*self._level(), fields)

    def _level(self) -> tuple[bytes, str]:
        """The report's level and message: the worst of this window."""
        p, g = self.plant, self.guard
        misses, late, steps, refused = self._window
        new_misses, new_late = self.stats.misses - misses, self.late - late
        new_steps = max(p.k - steps, 1)
        new_refused = g.refused_commands - refused
        self._window = (self.stats.misses, self.late, p.k, g.refused_commands)
        if not p.in_gap:
            return ERROR, "the rod left the gap or reached the lateral stop"
        if g.estopped:
            return ERROR, f"e-stopped ({g.estop_reason}): 0 V on every coil until ~/rearm"
        if new_refused:
            return ERROR, f"refused {new_refused} commands: {g.last_refusal}"
        if not self.running:
            return WARN, "waiting for the 6-DOF loop"
        if self.complete:
            return OK, "run complete"
        if self.watch.timeouts:
            return WARN, f"{self.watch.timeouts} lockstep timeouts"
        if new_misses / new_steps > LATE_WARN_SHARE or new_late / new_steps > LATE_WARN_SHARE:
            return WARN, f"{new_misses} deadline misses, {new_late} late commands"
        if new_late:
            return OK, f"running ({new_late} late commands held)"
        return OK, "running"


def main(args: list[str] | None = None) -> int:
    """Run the `sixdof_plant_sim` executable (one node in its own process)."""
    return main_for(SixDofPlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
