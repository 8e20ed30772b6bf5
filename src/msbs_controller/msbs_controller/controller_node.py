"""dfcf_controller (node `controller`): double-loop PID + DFCF, with the safe output.

One command per CCD sample, answering sample k with the coil voltage u(k):
- real time: computed on arrival of position k with the freshest current and disturbance
  estimate (it never waits for the estimator; that estimate comes from sample k-1, as in
  the offline simulator), so the sensor-to-command path is one hop;
- lockstep: the inputs go through a Sequencer (msbs.loop.lockstep): command k is
  computed once position k, current k and exactly the estimate of sample k-1 are all
  there, strictly in order, so the run is deterministic and equals `msbs sim`; a
  repeated input sends the cached command of its step again (a resend of the plant).

Safety: a non-finite or out-of-gap position or an invalid current gives the safe output
(0 V, safe_output, status) on that very sample. Degrade, do not chop: a late current (its
step more than one period behind or ahead of the position's, as under load) is bridged
with the newest current the controller has, and the cycle is counted `degraded`; only a
current `stale_timeout` periods behind or ahead (another run's, a lost stream) gives the
safe output. A
stale position stream is caught by a steady-clock watchdog of `stale_timeout` periods
that every accepted position sample re-arms, so it costs nothing while samples flow and
fires within `stale_timeout` periods of the last one once the plant's current shows the
plant `stale_timeout` steps on (a stall of the whole process, or the run's end, is no
stale input); it then repeats the safe output every `stale_timeout` periods until
samples return; meanwhile the plant holds the last command
(its own watchdog, msbs.runtime.coil_guard). (Lockstep has no stale inputs: the plant waits,
and reports a timeout.) Every command carries the controller's identity
(msbs.runtime.coil_guard.writer_identity) in header.frame_id: the plant applies commands of
the one controller it has bound, and refuses a second one.

Real time, the sample index (msbs.runtime.sample_index): a backward jump (a plant or rig
restart) is a resync: logged, counted, the loop starts afresh and the sample is
answered; an index more than one second of samples ahead is invalid (the safe output,
counted; it never mutes later samples) unless the next sample confirms the jump; a
duplicate is dropped, and so is a late sample (up to 10 ms behind the last, after it:
a second writer's or a reordered one, counted `late_samples`), which a restart is not.
The disturbance estimate is used only when it is fresh: valid, of sample k-1 or at most
`stale_timeout` periods older (the one-sample delay of the offline simulator is the
newest it can be), and from an estimator whose parameters the whole-loop check has
passed; otherwise the compensation is 0 and the diagnostics say why.

`~/estop` latches 0 V until `~/rearm` (std_srvs/Trigger), and its ESTOP status latches the
plant too. The plant's latch (plant_sim or the hardware bridge: /msbs/safety,
TRANSIENT_LOCAL) is followed: a controller started while it is set comes up e-stopped,
the plant's re-arm (/plant/rearm) clears it, and `~/rearm` is refused meanwhile
(docs/bridge.md, "E-stop chain"). Parameters: one whole-loop
check (msbs.loop.check) with the values the plant and estimator nodes report;
a change that fails it is refused, start-up values that fail it end the node (exit 2).
"""

from __future__ import annotations

import time
from typing import Any

from std_srvs.srv import Trigger

from msbs.control.dfcf import (
    OUT_OF_RANGE,
    STATUS_ESTOP,
    STATUS_INVALID_INPUT,
    STATUS_OK,
    STATUS_STALE_INPUT,
    Command,
    ControllerSettings,
    DfcfController,
)
from msbs.control.params import CONTROLLER_PARAMS
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.loop import check as loop_check
from msbs.loop import lockstep
from msbs.params import LOOP_PARAMS, MODEL_PARAMS, ParamTable, Value
from msbs.runtime import sample_index
from msbs.runtime.coil_guard import writer_identity
from msbs.runtime.timing import Latency, LoopStats, Ticker
from msbs.topics import COMMAND, CURRENT, ESTIMATE, POSITION
from msbs_graph import wire
from msbs_graph.inputs import PositionSample, SampleGate
from msbs_graph.loop_guard import WholeLoopGuard
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.safety import SAFETY, PlantLatch, fqn
from msbs_graph.sequencer import sequence_fields
from msbs_interfaces.msg import (
    CoilCommand,
    CoilCurrent,
    DisturbanceEstimate,
    PositionMeasurement,
)

PACK_COMMAND = wire.codec(CoilCommand).pack
# The estimator names an estimate may carry: the `estimator` parameter's choices, i.e. the
# one list msbs.estimation.params.ESTIMATORS.
ESTIMATOR_NAMES = frozenset(ESTIMATOR_PARAMS["estimator"].choices)

MODES = {
    "none": CoilCommand.MODE_NONE,
    "voltage": CoilCommand.MODE_VOLTAGE,
    "current": CoilCommand.MODE_CURRENT,
}

STATUS_TEXT = {
    STATUS_OK: "controlling",
    STATUS_STALE_INPUT: "stale input (past stale_timeout): safe output (0 V) until samples return",
    STATUS_INVALID_INPUT: "invalid input (non-finite or out-of-gap position, invalid "
    "current or sample index): the last command held for input_hold, then the safe "
    "output (0 V)",
    STATUS_ESTOP: "e-stop latched: 0 V until ~/rearm",
}


class ControllerNode(LoopNode):
    """The `controller` node: the DFCF (or PID/LESO) law of msbs.control.dfcf on the graph.

    Takes /msbs/ccd/position, /msbs/coil/current and /msbs/estimator/disturbance, publishes
    /msbs/controller/command (real time: on each position sample, with a stale-input watchdog;
    lockstep: command k from the inputs of step k through msbs.loop.lockstep), and offers the
    /controller/estop and /controller/rearm services.
    """

    TABLE = ParamTable.union(GRAPH_PARAMS, LOOP_PARAMS, CONTROLLER_PARAMS)
    FIXED = ("control_period", "d_cutoff", *MODEL_PARAMS.names())

    def __init__(self, node_name: str = "controller", **kwargs: object) -> None:
        self.estimator_kind = ESTIMATOR_PARAMS["estimator"].default  # until one reports
        super().__init__(node_name, **kwargs)
        v = self.values
        self.ctl = DfcfController(ControllerSettings.from_values(v))
        self.dt = float(v["control_period"])
        self.stale = float(v["stale_timeout"])
        self.loop_guard = WholeLoopGuard(
            self, loop_check.CONTROLLER, unsafe="no estimate is used until it passes"
        )
        self.guard = self.loop_guard.guard
        self.gate = SampleGate(
            self.note, self.dt, resync="the loop starts afresh", rejected="safe output"
        )
        # The freshest estimate (real time): its value, sample index and valid flag.
        self.e_val = 0.0
        self.e_k = -1
        self.e_ok = False
        self.estimate_use = "no estimate yet"  # why the compensation is off, or "fresh"
        self.pos = PositionSample(self)
        self.i = 0.0
        self.i_ok = False
        self.i_k = -1
        self.f_hat = 0.0  # the freshest estimate (real time)
        self.answered_k = -1
        self.stats = LoopStats(self.dt, deadlines=not self.lockstep)
        # Real time: sample stamp (the instant x(k) held) -> command handed to DDS.
        self.latency = Latency()
        self.y_rx_ns = 0  # steady clock, of the last position sample
        self.counts = {
            "stale_events": 0,
            "invalid_samples": 0,
            "saturated_cycles": 0,
            "safe_cycles": 0,
            "skipped_samples": 0,
            "index_resyncs": 0,
            "invalid_indices": 0,
            "duplicate_samples": 0,
            "late_samples": 0,
            "estimate_unused_cycles": 0,
            "degraded_cycles": 0,
            "held_samples": 0,
            "out_of_range_positions": 0,
            "compensation_refusals": 0,
        }
        self._out_of_range_seen = 0  # self.ctl.counts[OUT_OF_RANGE] already counted
        self.last_refusal = ""
        self._window = dict(self.counts)
        self.status = -1  # of the last command sent; a change is logged once
        self.last = Command(safe_output=False)  # the last command sent
        self.raw = b""  # ... as published (a lockstep resend repeats it)
        self.target = 0.0
        self.mode = CoilCommand.MODE_NONE
        self._describe_mode()
        self.out = self.outlet(CoilCommand, COMMAND)
        # Who this controller is, in every command (the plant binds one controller).
        self.identity = writer_identity(fqn(self.get_namespace(), self.get_name()))
        self.get_logger().info(f"commands carry the writer identity {self.identity}")
        # Lockstep: every input is executed in order. Real time: only the position is; the
        # freshest current and estimate are taken when it arrives (a dispatch per message
        # is the main cost at 2 kHz).
        self.seq: lockstep.Sequencer | None = None
        if self.lockstep:
            self.seq = self.sequenced(
                {
                    "position": (PositionMeasurement, POSITION, 0),
                    "current": (CoilCurrent, CURRENT, 0),
                    "estimate": (DisturbanceEstimate, ESTIMATE, 1),
                },
                self.out,
            )
        else:
            self.current_in = self.polled(CoilCurrent, CURRENT)
            self.estimate_in = self.polled(DisturbanceEstimate, ESTIMATE)
            self.position_in = self.inlet(PositionMeasurement, POSITION, self._on_position)
        self.estop_srv = self.create_service(Trigger, "~/estop", self._estop)
        self.rearm_srv = self.create_service(Trigger, "~/rearm", self._rearm)
        # The plant side's latch (plant_sim or the hardware bridge: the e-stop chain).
        self.plant_latch = PlantLatch(
            self, lambda: self.ctl.estop(), lambda: self.ctl.rearm(), SAFETY
        )
        self.watchdog: Any = None  # a Ticker or a ROS timer (LoopNode.periodic), real time
        self._arm_watchdog()

    def _arm_watchdog(self) -> None:
        if self.lockstep:
            return
        if self.watchdog is not None:
            self.watchdog.cancel()
            if not isinstance(self.watchdog, Ticker):
                self.destroy_timer(self.watchdog)
        # Under spin_nodes a Ticker of its loop: re-armed by every sample with a plain
        # store. A ROS timer's reset() wakes the EventsExecutor's timer thread each time
        # (2.7-3.5 wake-ups and 25-40 us of that thread per period here).
        self.watchdog = self.periodic(self.stale * self.dt, self._watch)

    # ---------------------------------------------------------------- lockstep
    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        """Command k from position k, current k and the estimate of k - 1 (lockstep)."""
        self._on_current(inputs["current"])
        est = inputs["estimate"]
        # Exactly the estimate of sample k-1; none before sample 0 (f_hat(-1) = 0).
        self.f_hat = 0.0 if est is None else self._take_estimate(est)
        self.pos.take(inputs["position"])
        self._control(k)
        return self.raw

    def lockstep_restart(self, k: int) -> None:
        """Start the controller afresh at step k (a late joiner going back)."""
        self._restart()

    def _restart(self) -> None:
        """The loop starts afresh (a restart of the plant or rig, a late join in
        lockstep); an e-stop is kept."""
        estopped = self.ctl.estopped
        self.ctl = DfcfController(ControllerSettings.from_values(self.values))
        self._out_of_range_seen = 0
        if estopped:
            self.ctl.estop()
        self.answered_k = -1
        self.i_k = -1
        self.e_k = -1

    # ---------------------------------------------------------------- real time
    def _on_current(self, msg: Any) -> None:
        self.i = msg.current
        self.i_ok = msg.valid
        self.i_k = msg.sample_index

    def _take_estimate(self, msg: Any) -> float:
        if msg.estimator != self.estimator_kind and msg.estimator in ESTIMATOR_NAMES:
            self.estimator_kind = msg.estimator
        return msg.disturbance_estimate

    def _on_position(self, msg: Any) -> None:
        k = msg.sample_index
        verdict = self.gate.offer(k, self.answered_k)
        counts = self.counts
        if verdict is sample_index.DUPLICATE:  # answered already: no answer, no re-arm
            counts["duplicate_samples"] += 1
            return
        if verdict is sample_index.LATE:  # after a newer one: no answer, no re-arm
            counts["late_samples"] += 1
            return
        if verdict is sample_index.REJECT:
            counts["invalid_indices"] += 1
            if not self.ctl.estopped:
                # The rejected index is not trusted: the answer carries the last good one.
                self._send(self.ctl.safe(STATUS_INVALID_INPUT), max(self.answered_k, 0))
            return
        if verdict is sample_index.RESYNC:
            counts["index_resyncs"] += 1
            self._restart()
        self.pos.take(msg)
        self.watchdog.reset()
        self.y_rx_ns = time.monotonic_ns()
        c = self.current_in.latest()
        if c is not None:
            self._on_current(c)
        e = self.estimate_in.latest()
        if e is not None:
            self.e_val = self._take_estimate(e)
            self.e_k = e.sample_index
            self.e_ok = e.valid
        self.f_hat = self._fresh_estimate(k)
        self._control(k)

    def _fresh_estimate(self, k: int) -> float:
        """The estimate to compensate with at sample k (real time): 0 unless it is fresh."""
        if not self.loop_guard.passed:
            use = "the whole-loop check has not passed with the estimator's values"
        elif self.e_k < 0:
            use = "no estimate yet"
        elif not self.e_ok:
            use = "the estimate is marked invalid"
        elif not 0 <= k - self.e_k <= self.stale:
            use = "the estimate is stale"
        else:
            use = "fresh"
        if use != "fresh" and self.mode != CoilCommand.MODE_NONE:
            self.counts["estimate_unused_cycles"] += 1
            self.note(
                "estimate",
                use,
                f"compensation off: {use} (the estimate of sample {self.e_k} at sample {k})",
                WARN,
            )  # logged on a change of `use`
        elif use == "fresh":
            self.note("estimate", use, "compensation on: the estimate is fresh")
        self.estimate_use = use
        return self.e_val if use == "fresh" else 0.0

    # ---------------------------------------------------------------- output
    def _control(self, k: int) -> None:
        if self.answered_k >= 0 and k > self.answered_k + 1:
            self.counts["skipped_samples"] += k - self.answered_k - 1
        self.stats.cycle()
        age = k - self.i_k
        # The current comes straight from the plant, the position through the CCD node, so
        # in real time the current of k+1 often arrives before position k: a current a
        # few periods ahead is the loop's own, one far behind or ahead (another run's,
        # a lost stream) is stale.
        if not -self.stale < age < self.stale:
            cmd = self.ctl.safe(STATUS_STALE_INPUT)
        else:
            if not -1 <= age <= 1:  # late, within the bound: bridged with the newest current
                self.counts["degraded_cycles"] += 1
            pos = self.pos
            cmd = self.ctl.update(pos.y, self.i, self.f_hat, pos.ok, self.i_ok)
            oor = self.ctl.counts[OUT_OF_RANGE]
            if oor != self._out_of_range_seen:  # a position outside the gap: refused
                self.counts["out_of_range_positions"] += oor - self._out_of_range_seen
                self._out_of_range_seen = oor
                self._refused("position", self.ctl.refusal)
        if not self.lockstep:
            sec, nsec = self.stamp
            self.latency.add(time.time_ns() - sec * 1_000_000_000 - nsec)
        self._send(cmd, k)

    def _send(self, c: Command, k: int) -> None:
        self.answered_k = k
        counts = self.counts
        if c.saturated:
            counts["saturated_cycles"] += 1
        if c.compensation_refused:
            counts["compensation_refusals"] += 1
            self._refused("compensation", self.ctl.refusal)
        if c.degraded:  # an invalid sample answered with the held command (input_hold)
            counts["held_samples"] += 1
        if c.safe_output:
            counts["safe_cycles"] += 1
            if c.status == STATUS_INVALID_INPUT:
                counts["invalid_samples"] += 1
        if c.status != self.status:
            if c.status == STATUS_STALE_INPUT:
                counts["stale_events"] += 1
            level = OK if c.status == STATUS_OK else ERROR if c.status == STATUS_ESTOP else WARN
            self.note("status", c.status, f"{STATUS_TEXT[c.status]} (sample {k})", level)
            self.status = c.status
        self.last = c
        self.raw = raw = PACK_COMMAND(
            *self.stamp,
            self.identity,
            k,
            c.voltage,
            c.current_reference,
            c.compensation,
            c.saturated,
            c.safe_output,
            c.status,
            self.target,
            self.mode,
        )
        self.out.publish(raw)

    def _refused(self, what: str, why: str) -> None:
        """An implausible input refused by the core: named once per kind and reason."""
        self.last_refusal = why
        self.note(f"refused_{what}", why, f"refused: {why}", WARN)

    def _watch(self) -> None:
        """No position sample for `stale_timeout` periods (real time) while the plant
        has moved on: its current is `stale_timeout` steps past the last position."""
        if self.pos.k < 0 or self.ctl.estopped:
            return  # nothing sent yet (the plant holds 0 V), or e-stopped already
        if time.monotonic_ns() - self.y_rx_ns < self.stale * self.dt * 1e9:
            return  # a timer event queued just before a sample re-armed the watchdog
        c = self.current_in.latest()
        if c is not None:
            self._on_current(c)
        if self.i_k - self.pos.k < self.stale:
            # The plant has not moved on either: its process stalled with this one (a
            # composed loop on a loaded machine: 20 ms of wall time, no step missed) or
            # the run ended. No step went unanswered, so nothing is stale; a plant side
            # that stops hearing from us has its own watchdog (msbs.runtime.coil_guard).
            return
        self._send(self.ctl.safe(STATUS_STALE_INPUT), max(self.i_k, self.answered_k))

    def _estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.ctl.estop()
        self._send(self.ctl.safe(STATUS_ESTOP), max(self.answered_k, 0))
        response.success = True
        response.message = STATUS_TEXT[STATUS_ESTOP]
        return response

    @property
    def bridge_estopped(self) -> bool:
        """The plant side holds the e-stop latch (msbs_graph.safety.PlantLatch)."""
        return self.plant_latch.estopped

    def _rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        refusal = self.plant_latch.rearm_refusal()
        if refusal:
            response.success = False
            response.message = refusal
            return response
        was = self.ctl.estopped
        self.ctl.rearm()
        response.success = True
        response.message = (
            "re-armed: control resumes with the next good sample"
            if was
            else "not e-stopped; nothing to re-arm"
        )
        if was:
            self.get_logger().info(response.message)
        return response

    # ---------------------------------------------------------------- parameters
    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """The whole-loop check (msbs.loop.check) on the would-be values, with
        the values the plant and estimator nodes last reported."""
        return self.loop_guard.check(new, changed)

    def _describe_mode(self) -> None:
        """The command's target and compensation mode: set when they change, not per cycle."""
        self.target = float(self.values["target"])
        self.mode = MODES[str(self.values["compensation"])]

    def apply_params(self, changed: set[str]) -> None:
        """Rebuild the control law from the changed parameters (between two cycles)."""
        self.loop_guard.applied(self.values)
        self.ctl.configure(ControllerSettings.from_values(self.values))
        self._describe_mode()
        if "stale_timeout" in changed:
            self.stale = float(self.values["stale_timeout"])
            self._arm_watchdog()

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The diagnostics of this window: status, counts, latency and the effort figures."""
        c = self.counts
        new = {k: c[k] - self._window[k] for k in c}
        self._window = dict(c)
        m = self.last
        fields: dict[str, object] = {
            **self.stats.fields(),
            **self.latency.fields("sample_to_command"),
            "sample": self.answered_k,
            **c,
            "status": int(m.status),
            "safe_output": m.safe_output,
            "estopped": self.ctl.estopped,
            "voltage": m.voltage,
            "compensation": self.values["compensation"],
            "estimator": self.estimator_kind,
            "estimate_use": self.estimate_use,
            **self.loop_guard.fields(),
            "rejected_indices": self.gate.counts["rejected"],
            "last_refusal": self.last_refusal,
            **sequence_fields(self.seq),
        }
        if self.ctl.estopped:
            return ERROR, "e-stopped", fields
        if m.safe_output or new["stale_events"] or new["invalid_samples"]:
            return (
                WARN,
                STATUS_TEXT[m.status] if m.safe_output else "safe output this window",
                fields,
            )
        if new["held_samples"]:
            return (
                WARN,
                f"{new['held_samples']} invalid samples answered with the held command",
                fields,
            )
        if new["compensation_refusals"] or new["out_of_range_positions"]:
            return (
                WARN,
                f"refused {new['compensation_refusals']} compensations, "
                f"{new['out_of_range_positions']} positions: {self.last_refusal}",
                fields,
            )
        if new["invalid_indices"] or new["index_resyncs"] or new["late_samples"]:
            return (
                WARN,
                (
                    f"{new['index_resyncs']} resyncs, {new['invalid_indices']} invalid "
                    f"sample indices, {new['late_samples']} late samples"
                ),
                fields,
            )
        if (failure := self.loop_guard.failure()) is not None:
            return ERROR, failure, fields
        if new["estimate_unused_cycles"]:
            return WARN, f"compensation off: {self.estimate_use}", fields
        if new["saturated_cycles"]:
            return WARN, f"saturated {new['saturated_cycles']} cycles", fields
        if self.answered_k < 0:
            return OK, "waiting for samples", fields
        if new["degraded_cycles"]:
            return OK, f"controlling ({new['degraded_cycles']} cycles on a late current)", fields
        return OK, "controlling", fields


def main(args: list[str] | None = None) -> int:
    """Run the `dfcf_controller` executable (one node in its own process)."""
    return main_for(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
