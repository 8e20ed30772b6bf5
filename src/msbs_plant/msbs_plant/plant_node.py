"""plant_sim (node `plant`): the simulated axial axis, its disturbance and current sensor.

Each step k it publishes the true state x(k) (the CCD node samples that) and the coil
current sample I(k), then holds the latest coil voltage over the period (zero-order hold).
Real time: a steady periodic tick at 1/T_s (timing.Ticker under spin_nodes) steps the
plant with whatever command arrived last. Lockstep: the plant publishes /clock and
advances only when the command answering step k has arrived; if none comes within
`lockstep_timeout` it sends steps k-1 and k again, which carry every dependency of
command k (msbs.loop.lockstep explains why that recovers any lost message). The plant
starts (step 0) only once the whole loop is connected, so no node misses the first step.

The coil is the plant side's (msbs.runtime.coil_guard, shared with hardware_bridge): a
command is applied only if it comes from the bound controller (its identity in
header.frame_id); in real time a late command is held for at most `command_hold`
(degraded, counted), then the watchdog ramps the coil to 0 V over `safe_ramp` and
latches. The latch (`~/estop`, the controller's e-stop, the watchdog) is published on
/msbs/safety (TRANSIENT_LOCAL) and kept until `~/rearm` here (std_srvs/Trigger): the
intake, the latch's notes and both services are msbs_graph.coil_intake, as the 6-DOF plant's.
docs/graph.md's fault table says what the coil gets for each fault.
"""

from __future__ import annotations

import time
from typing import Any, cast

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from msbs import topics
from msbs.loop import lockstep
from msbs.params import DISTURBANCE_PARAMS, GATE_PARAMS, PLANT_PARAMS, ParamTable, spec
from msbs.plant.disturbance import DisturbanceSettings, make_profile
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CURRENT_SENSOR_PARAMS, CurrentSensor, CurrentSensorSettings
from msbs.runtime.coil_guard import GUARD_PARAMS, CoilGuard, GuardSettings
from msbs.runtime.timing import Latency, LoopStats
from msbs.topics import CLOCK, COMMAND, CURRENT, STATE
from msbs_graph import wire
from msbs_graph.coil_intake import CoilIntake
from msbs_graph.endpoints import Polled
from msbs_graph.lockstep_watch import LockstepWatch
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.loop_values import LoopValues
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.readiness import StartGate
from msbs_interfaces.msg import CoilCommand, CoilCurrent, PlantState

NODE_PARAMS = ParamTable(
    (
        spec(
            "lockstep_timeout",
            "s",
            0.5,
            1e-3,
            3600.0,
            "lockstep: wall time to wait for the command of the current step before the plant "
            "reports it and resends the step",
        ),
        spec(
            "duration",
            "s",
            0.0,
            0.0,
            1e6,
            "stop stepping after this much simulated time (the last state is step "
            "round(duration / T_s) - 1); 0: run until stopped",
        ),
    )
)

# Lockstep: how far (messages per topic) a waited-for recorder may fall behind before the
# plant waits for it. Well inside the publishers' history (qos.PUBLISH_DEPTH) and the
# recorder's reader queue, so nothing it has not taken is ever overwritten.
MAX_MONITOR_LAG = 1000
FLOW_CHECK_STEPS = 100
PACK_CURRENT = wire.codec(CoilCurrent).pack
PACK_STATE = wire.codec(PlantState).pack
TICK_RING = 16  # real time: publish times of the last steps, for the loop latency
# Real time: the command input keeps this many messages between two ticks, so a second
# writer's newest message cannot hide the bound controller's (each is offered to the guard).
COMMAND_QUEUE = 16
# A window whose late commands stay under this share is reported OK: under load a healthy
# real-time loop always has a few (each one held by the guard and counted degraded).
LATE_WARN_SHARE = 0.05


class PlantNode(LoopNode):
    """The `plant` node: integrates the coil and rod (msbs.plant.model, Eqs. 10-14) under the
    disturbance profile, applies /msbs/controller/command with a zero-order hold, and
    publishes /msbs/plant/state and /msbs/coil/current; in lockstep it paces the loop (one
    step per command, /clock) and starts only when the start gate shows every link matched.
    """

    TABLE = ParamTable.union(
        GRAPH_PARAMS,
        NODE_PARAMS,
        GATE_PARAMS,
        PLANT_PARAMS,
        DISTURBANCE_PARAMS,
        CURRENT_SENSOR_PARAMS,
        GUARD_PARAMS,
    )
    FIXED = ("control_period", "x0", "command_publisher")

    def __init__(self, node_name: str = "plant", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        v = self.values
        self.plant = Plant(PlantSettings.from_values(v))
        # The plant's physics, for the estimator's and controller's whole-loop check (the
        # plant checks nothing itself: a change of its physics is the experiment).
        self.loop_values = LoopValues(self, "plant", None)
        self.loop_values.publish(v)
        self.amp = CurrentSensor(CurrentSensorSettings.from_values(v))
        self.profile = make_profile(DisturbanceSettings.from_values(v))
        self.dt = self.plant.dt
        self.period_ns = round(self.dt * 1e9)
        self.f_d = 0.0
        # The plant side's hold on the coil: bound writer, watchdog, latch.
        self.guard = CoilGuard(GuardSettings.from_values(v))
        self.late = 0
        self.running = False
        self.complete = False
        self._set_last_step()
        self.stats = LoopStats(self.dt, deadlines=not self.lockstep)
        # Real time: the tick that published state k -> the command answering k received
        # here (the whole loop: plant -> CCD -> controller -> plant).
        self.loop_latency = Latency()
        self.tick_ns = [0] * TICK_RING
        self._window = (0, 0, 0, 0, 0)
        self.gate = StartGate(self, str(self.values["wait_for"]))
        self._held: float | None = None  # lockstep: a command held while a monitor catches up
        self._hold_timer: Any = None
        self.monitor_waits = 0
        self.stepper = lockstep.Stepper()
        self.watch = LockstepWatch(
            self,
            self.stepper,
            step=lambda: self.plant.k,
            progress=lambda: self.stats.cycles,
            resend=lambda j: self._send(*self.sent[j]),
            waiting=lambda: self._held is not None,  # held back for a monitor: not stalled
        )
        # Lockstep: steps k-1 and k as published (state, current, clock), for a resend.
        self.sent: dict[int, tuple[bytes, bytes, tuple[int, int]]] = {}
        self.clock_msg = Clock()
        self.clock_out = self.outlet(Clock, CLOCK) if self.lockstep else None
        self.current_out = self.outlet(CoilCurrent, CURRENT)
        self.state_out = self.outlet(PlantState, STATE)
        # Real time: the command is only needed at the tick, so it is taken then (the
        # newest one) rather than dispatched 2000 times a second.
        self.command_in = (
            self.inlet(CoilCommand, COMMAND, self._take_command)
            if self.lockstep
            else self.polled(
                CoilCommand,
                COMMAND,
                QoSProfile(
                    history=HistoryPolicy.KEEP_LAST,
                    depth=COMMAND_QUEUE,
                    reliability=ReliabilityPolicy.BEST_EFFORT,
                ),
            )
        )
        # The guard's intake: commands, the latch on /msbs/safety, ~/estop and ~/rearm.
        self.intake = CoilIntake(self, self.guard, lambda: self.plant.k, self._stamp)
        self._tick_timer: Any = None  # a Ticker or a ROS timer (LoopNode.periodic)
        self._start_timer = self.create_timer(0.02, self._wait_for_loop, clock=self.steady)

    # ---------------------------------------------------------------- start-up
    def _loop_missing(self) -> list[str]:
        return self.gate.missing(self.readiness_counts())

    def _wait_for_loop(self) -> None:
        missing = self._loop_missing()
        if missing:
            self.note("loop", "waiting", "waiting for the loop: " + ", ".join(missing))
            return
        self._start_timer.cancel()
        self.running = True
        mode = "lockstep" if self.lockstep else "real time"
        self.note(
            "loop", "running", f"loop complete: starting at step 0 ({mode}, {1.0 / self.dt:g} Hz)"
        )
        self._publish()
        if self.lockstep:
            self.watch.arm()
        else:
            self._tick_timer = self.periodic(self.dt, self._tick)
        self._check_complete()

    # ---------------------------------------------------------------- the loop
    def _publish(self) -> None:
        """Publish step k: the true state, the current sample, then /clock (lockstep).

        The state goes first: it starts the CCD -> controller -> plant chain, while the
        current goes straight to the controller and the estimator (one hop, so it is still
        there before position k; lockstep waits for both anyway). State first shortened
        the real-time loop by 20-30 us (p50 290-320 -> 260-280 us, separate processes).
        /clock only moves sim clocks of tools that use it (recorder, rqt)."""
        p = self.plant
        k = p.k
        self.f_d = f_d = self.profile(k * self.dt)
        ns = k * self.period_ns if self.lockstep else time.time_ns()
        self.tick_ns[k % TICK_RING] = ns
        self.stamp = sec, nsec = divmod(ns, 1_000_000_000)
        i_m, i_ok = self.amp.sample(p.i)
        current = PACK_CURRENT(sec, nsec, "", k, i_m, i_ok)
        state = PACK_STATE(
            sec, nsec, "", k, p.x, p.v, p.i, p.u, p.em_force, f_d, p.in_gap, p.current_limited
        )
        self._send(state, current, (sec, nsec))
        if self.lockstep:
            self.sent[k] = (state, current, (sec, nsec))
            self.sent.pop(k - 2, None)

    def _send(self, state: bytes, current: bytes, stamp: tuple[int, int]) -> None:
        self.state_out.publish(state)
        self.current_out.publish(current)
        if self.clock_out is not None:
            c = self.clock_msg.clock
            c.sec, c.nanosec = stamp
            self.clock_out.publish(self.clock_msg)

    def _advance(self, u: float) -> None:
        if self.complete:
            return
        if (
            self.lockstep
            and self.gate.monitors
            and self.plant.k % FLOW_CHECK_STEPS == 0
            and self._monitor_lag() > MAX_MONITOR_LAG
        ):
            self._hold(u)
            return
        self._step(u)

    def _step(self, u: float) -> None:
        self.stats.cycle()
        u = self.intake.voltage(self.plant.k)  # what reaches the coil over this step
        self.plant.step(u, self.f_d)
        self.stepper.advance()
        self._publish()
        self._check_complete()
        if not self.plant.in_gap:
            self.note(
                "in_gap",
                False,
                f"the rod left the coil gap at step {self.plant.k} "
                f"(x = {self.plant.x:.4f} m); it rests on the stop",
                ERROR,
            )

    def _monitor_lag(self) -> int:
        return topics.recorder_lag(self.state_out.sent, self.gate.board.reports, self.gate.monitors)

    def _hold(self, u: float) -> None:
        """Lockstep: keep command k until every waited-for monitor has caught up."""
        self._held = u
        self.monitor_waits += 1
        self.note(
            "monitor_wait",
            True,
            f"lockstep: waiting at step {self.plant.k} for a "
            f"monitor {self._monitor_lag()} messages behind",
            WARN,
        )
        self._hold_timer = self.create_timer(0.005, self._release, clock=self.steady)

    def _release(self) -> None:
        if self._monitor_lag() > MAX_MONITOR_LAG // 2:
            return
        self.destroy_timer(self._hold_timer)
        self._hold_timer = None
        u, self._held = self._held, None
        assert u is not None  # the hold timer runs only while _hold keeps a command
        self.note("monitor_wait", False, f"lockstep: monitors caught up at step {self.plant.k}")
        self._step(u)

    def _set_last_step(self) -> None:
        duration = float(self.values["duration"])
        self.last_step = round(duration / self.dt) - 1 if duration > 0.0 else -1

    def _check_complete(self) -> None:
        if 0 <= self.last_step <= self.plant.k:
            self.complete = True
            if self._tick_timer is not None:
                self._tick_timer.cancel()
            self.watch.cancel()
            self.note(
                "complete",
                True,
                f"run complete: {self.plant.k + 1} steps "
                f"({(self.plant.k + 1) * self.dt:g} s simulated)",
            )

    def _tick(self) -> None:
        # Real time: every command since the last tick to the guard (the bound writer's
        # newest is the one applied), the loop latency of those answering recent steps.
        polled = cast(Polled, self.command_in)
        if not self.intake.drain(polled, self.plant.k, self.tick_ns, self.loop_latency):
            self.late += 1  # the command answering this step did not arrive within T_s
        self._advance(0.0)  # the guard decides the voltage (_step)

    def _take_command(self, msg: Any) -> None:
        """Lockstep: a command to the guard, executed as it arrives (the plant steps when
        it answers the step it waits on)."""
        if (
            self.intake.offer(msg, msg.voltage)
            and self.running
            and self._held is None
            and self.stepper.answers(msg.sample_index)
        ):
            self._advance(0.0)  # the guard decides the voltage (_step)

    def _stamp(self) -> tuple[int, int]:
        """The stamp of the latest step published (sec, nanosec), for /msbs/safety."""
        return divmod(self.tick_ns[self.plant.k % TICK_RING], 1_000_000_000)

    # ---------------------------------------------------------------- parameters
    def apply_params(self, changed: set[str]) -> None:
        """Apply changed run-time parameters (disturbance, sensor) from the next step on."""
        v = self.values
        if changed & set(DISTURBANCE_PARAMS.names()):
            self.profile = make_profile(DisturbanceSettings.from_values(v))
        if changed & set(CURRENT_SENSOR_PARAMS.names()):
            amp = CurrentSensor(CurrentSensorSettings.from_values(v))
            if "sensor_seed" not in changed:
                amp.rng = self.amp.rng  # keep the noise sequence going
            self.amp = amp
        if changed & set(PLANT_PARAMS.names()):
            old, new = self.plant, Plant(PlantSettings.from_values(v))
            new.x, new.v, new.i, new.u, new.f_d, new.k, new.in_gap = (
                old.x,
                old.v,
                old.i,
                old.u,
                old.f_d,
                old.k,
                old.in_gap,
            )
            self.plant = new
            self.loop_values.publish(v)
        if changed & set(GUARD_PARAMS.names()):
            self.guard.configure(GuardSettings.from_values(v))
        if "duration" in changed:
            self._set_last_step()
        if "lockstep_timeout" in changed and self.watch.armed and not self.complete:
            self.watch.arm()

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: step, rates, latency and the lockstep pace."""
        p = self.plant
        misses, late, timeouts, steps, refused = self._window
        new_misses = self.stats.misses - misses
        new_late = self.late - late
        new_timeouts = self.watch.timeouts - timeouts
        new_steps = max(p.k - steps, 1)
        g = self.guard
        new_refused = g.refused_commands - refused
        self._window = (self.stats.misses, self.late, self.watch.timeouts, p.k, g.refused_commands)
        self.intake.publish()  # the repeat (SAFETY_REPEAT_S) while nothing changes
        fields: dict[str, object] = {
            "mode": "lockstep" if self.lockstep else "real time",
            "running": self.running,
            "complete": self.complete,
            "step": p.k,
            "sim_time_s": p.k * self.dt,
            **self.stats.fields(),
            **self.loop_latency.fields("loop"),
            "late_commands": self.late,
            "lockstep_timeouts": self.watch.timeouts,
            "lockstep_resends": self.stepper.resends,
            "monitor_waits": self.monitor_waits,
            "bad_commands": self.intake.bad_commands,
            "in_gap": p.in_gap,
            "current_limited": p.current_limited,
            "voltage": p.u,
            "position": p.x,
            **g.fields(),
        }
        if not p.in_gap:
            return ERROR, "the rod left the coil gap", fields
        if g.estopped:
            return ERROR, f"e-stopped ({g.estop_reason}): 0 V until ~/rearm", fields
        if new_refused:
            return ERROR, f"refused {new_refused} commands: {g.last_refusal}", fields
        if not self.running:
            return WARN, "waiting for the loop", fields
        if self.complete:
            return OK, "run complete", fields
        if new_timeouts:
            return WARN, f"{new_timeouts} lockstep timeouts", fields
        if new_misses / new_steps > LATE_WARN_SHARE or new_late / new_steps > LATE_WARN_SHARE:
            return WARN, f"{new_misses} deadline misses, {new_late} late commands", fields
        if new_late:
            return OK, f"running ({new_late} late commands held)", fields
        return OK, "running", fields


def main(args: list[str] | None = None) -> int:
    """Run the `plant_sim` executable (one node in its own process)."""
    return main_for(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
