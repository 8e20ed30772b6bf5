"""dfcf_controller (node `controller`): double-loop PID + DFCF, with the safe output.

One command per CCD sample, answering sample k with the coil voltage u(k):
- real time: computed on arrival of position k with the freshest current and disturbance
  estimate (it never waits for the estimator; that estimate comes from sample k-1, as in
  the offline simulator), so the sensor-to-command path is one hop;
- lockstep: the inputs go through a Sequencer (msbs_plant.lockstep): command k is
  computed once position k, current k and exactly the estimate of sample k-1 are all
  there, strictly in order, so the run is deterministic and equals `msbs sim`; a
  repeated input sends the cached command of its step again (a resend of the plant).

Safety: a non-finite or out-of-gap position or an invalid current gives the safe output
(0 V, safe_output, status) on that very sample. A stale current (its step `stale_timeout`
periods behind the position's) does too. A stale position stream is caught by a
steady-clock watchdog of `stale_timeout` periods that every position sample re-arms, so
it costs nothing while samples flow and fires within `stale_timeout` periods of the last
one; it then repeats the safe output every `stale_timeout` periods until samples return.
(Lockstep has no stale inputs: the plant waits, and reports a timeout.)
`~/estop` latches 0 V until `~/rearm` (std_srvs/Trigger). On a rig the hardware bridge's
latch (/msbs/safety, TRANSIENT_LOCAL) is followed: a controller started while it is set
comes up e-stopped, the bridge's re-arm clears it, and `~/rearm` is refused meanwhile
(docs/bridge.md, "E-stop chain"). Parameter changes are refused
when the core's small-signal check finds the would-be loop unstable.
"""

from __future__ import annotations

import time
from typing import Any

from msbs_estimator.params import ESTIMATOR_PARAMS
from msbs_interfaces.msg import CoilCommand, CoilCurrent, DisturbanceEstimate, \
    PositionMeasurement, SafetyState
from msbs_plant.graph import COMMAND, CURRENT, ERROR, ESTIMATE, GRAPH_PARAMS, OK, POSITION, \
    WARN, LoopNode, main_for, sequence_fields
from msbs_plant import lockstep, wire
from msbs_plant.params import MODEL_PARAMS, PLANT_PARAMS, ParamTable, Value, spec
from msbs_plant.safety import SAFETY, safety_qos
from msbs_plant.timing import Latency, LoopStats
from std_srvs.srv import Trigger

from msbs_controller.dfcf import (STATUS_ESTOP, STATUS_INVALID_INPUT, STATUS_OK,
                                  STATUS_STALE_INPUT, Command, DfcfController)
from msbs_controller.params import CONTROLLER_MODES, CONTROLLER_PARAMS
from msbs_controller.stability import check_stable

NODE_PARAMS = ParamTable((
    spec("stale_timeout", "periods", 2.0, 1.0, 1000.0,
         "safe output when no position (or current) sample came for this many control "
         "periods"),
))
PACK_COMMAND = wire.codec(CoilCommand).pack

MODES = {"none": CoilCommand.MODE_NONE, "voltage": CoilCommand.MODE_VOLTAGE,
         "current": CoilCommand.MODE_CURRENT}

STATUS_TEXT = {
    STATUS_OK: "controlling",
    STATUS_STALE_INPUT: "stale input: safe output (0 V) until samples return",
    STATUS_INVALID_INPUT: "invalid input (non-finite or out-of-gap position, or invalid "
                          "current): safe output (0 V)",
    STATUS_ESTOP: "e-stop latched: 0 V until ~/rearm",
}


class ControllerNode(LoopNode):
    TABLE = ParamTable.union(GRAPH_PARAMS, NODE_PARAMS, CONTROLLER_PARAMS)
    FIXED = ("control_period", "d_cutoff", *MODEL_PARAMS.names())

    def __init__(self, node_name: str = "controller", **kwargs: object) -> None:
        self.estimator_kind = "td"
        super().__init__(node_name, **kwargs)
        v = self.values
        self.ctl = DfcfController(v)
        self.dt = float(v["control_period"])  # type: ignore[arg-type]
        self.stale = float(v["stale_timeout"])  # type: ignore[arg-type]
        reason = self.check_params(dict(v), set(CONTROLLER_PARAMS.names()))
        if reason:
            self.get_logger().warning(f"start-up parameters: {reason}")
        self.y = 0.0
        self.y_ok = False
        self.y_k = -1
        self.i = 0.0
        self.i_ok = False
        self.i_k = -1
        self.f_hat = 0.0  # the freshest estimate (real time)
        self.answered_k = -1
        self.stats = LoopStats(self.dt, deadlines=not self.lockstep)
        # Real time: sample stamp (the instant x(k) held) -> command handed to DDS.
        self.latency = Latency()
        self.y_rx_ns = 0  # steady clock, of the last position sample
        self.counts = {"stale_events": 0, "invalid_samples": 0, "saturated_cycles": 0,
                       "safe_cycles": 0, "skipped_samples": 0}
        self._window = dict(self.counts)
        self.status = -1  # of the last command sent; a change is logged once
        self.last = Command(safe_output=False)  # the last command sent
        self.raw = b""  # ... as published (a lockstep resend repeats it)
        self.target = 0.0
        self.mode = CoilCommand.MODE_NONE
        self._describe_mode()
        self.out = self.outlet(CoilCommand, COMMAND)
        # Lockstep: every input is executed in order. Real time: only the position is; the
        # freshest current and estimate are taken when it arrives (a dispatch per message
        # is the main cost at 2 kHz).
        self.seq: lockstep.Sequencer | None = None
        if self.lockstep:
            self.seq = self.sequenced({"position": (PositionMeasurement, POSITION, 0),
                                       "current": (CoilCurrent, CURRENT, 0),
                                       "estimate": (DisturbanceEstimate, ESTIMATE, 1)},
                                      self.out)
        else:
            self.current_in = self.polled(CoilCurrent, CURRENT)
            self.estimate_in = self.polled(DisturbanceEstimate, ESTIMATE)
            self.position_in = self.inlet(PositionMeasurement, POSITION, self._on_position)
        self.estop_srv = self.create_service(Trigger, "~/estop", self._estop)
        self.rearm_srv = self.create_service(Trigger, "~/rearm", self._rearm)
        self.bridge_estopped = False  # the hardware bridge's latch (e-stop chain)
        self.safety_in = self.create_subscription(SafetyState, SAFETY, self._on_safety,
                                                  safety_qos())
        self.watchdog = None
        self._arm_watchdog()

    def _arm_watchdog(self) -> None:
        if self.lockstep:
            return
        if self.watchdog is not None:
            self.destroy_timer(self.watchdog)
        self.watchdog = self.create_timer(self.stale * self.dt, self._watch, clock=self.steady)

    # ---------------------------------------------------------------- lockstep
    def lockstep_step(self, k: int, inputs: dict[str, Any]) -> bytes:
        self._on_current(inputs["current"])
        est = inputs["estimate"]
        # Exactly the estimate of sample k-1; none before sample 0 (f_hat(-1) = 0).
        self.f_hat = 0.0 if est is None else self._take_estimate(est)
        self._take_position(inputs["position"])
        self._control(k)
        return self.raw

    def lockstep_restart(self, k: int) -> None:
        estopped = self.ctl.estopped  # the loop starts afresh, the e-stop stays
        self.ctl = DfcfController(self.values)
        if estopped:
            self.ctl.estop()
        self.answered_k = -1

    # ---------------------------------------------------------------- real time
    def _on_current(self, msg: Any) -> None:
        self.i = msg.current
        self.i_ok = msg.valid
        self.i_k = msg.sample_index

    def _take_estimate(self, msg: Any) -> float:
        if msg.estimator != self.estimator_kind and msg.estimator in ("td", "leso"):
            self.estimator_kind = msg.estimator
        return msg.disturbance_estimate

    def _take_position(self, msg: Any) -> None:
        self.y = msg.position
        self.y_ok = msg.valid
        self.y_k = msg.sample_index
        self.stamp = (msg.stamp_sec, msg.stamp_nanosec)

    def _on_position(self, msg: Any) -> None:
        k = msg.sample_index
        self._take_position(msg)
        self.watchdog.reset()  # type: ignore[union-attr]
        self.y_rx_ns = time.monotonic_ns()
        c = self.current_in.latest()  # type: ignore[attr-defined]
        if c is not None:
            self._on_current(c)
        e = self.estimate_in.latest()  # type: ignore[attr-defined]
        if e is not None:
            self.f_hat = self._take_estimate(e)
        if k > self.answered_k:  # else a newer step was already answered (stale): drop it
            self._control(k)

    # ---------------------------------------------------------------- output
    def _control(self, k: int) -> None:
        if self.answered_k >= 0 and k > self.answered_k + 1:
            self.counts["skipped_samples"] += k - self.answered_k - 1
        self.stats.cycle()
        if k - self.i_k >= self.stale:
            cmd = self.ctl.safe(STATUS_STALE_INPUT)
        else:
            cmd = self.ctl.update(self.y, self.y_ok, self.i, self.i_ok, self.f_hat)
        if not self.lockstep:
            sec, nsec = self.stamp
            self.latency.add(time.time_ns() - sec * 1_000_000_000 - nsec)
        self._send(cmd, k)

    def _send(self, c: Command, k: int) -> None:
        self.answered_k = k
        counts = self.counts
        if c.saturated:
            counts["saturated_cycles"] += 1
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
        self.raw = raw = PACK_COMMAND(*self.stamp, "", k, c.voltage, c.current_reference,
                                      c.compensation, c.saturated, c.safe_output, c.status,
                                      self.target, self.mode)
        self.out.publish(raw)

    def _watch(self) -> None:
        """No position sample for `stale_timeout` periods (real time)."""
        if self.y_k < 0 or self.ctl.estopped:
            return  # nothing sent yet (the plant holds 0 V), or e-stopped already
        if time.monotonic_ns() - self.y_rx_ns < self.stale * self.dt * 1e9:
            return  # a timer event queued just before a sample re-armed the watchdog
        c = self.current_in.latest()  # type: ignore[attr-defined]
        if c is not None:
            self._on_current(c)
        self._send(self.ctl.safe(STATUS_STALE_INPUT), max(self.i_k, self.answered_k))

    def _estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.ctl.estop()
        self._send(self.ctl.safe(STATUS_ESTOP), max(self.answered_k, 0))
        response.success = True
        response.message = STATUS_TEXT[STATUS_ESTOP]
        return response

    def _on_safety(self, msg: SafetyState) -> None:
        """Follow the bridge's latch: latch with it, clear with its re-arm."""
        if msg.estopped and not self.bridge_estopped:
            self.bridge_estopped = True
            self.ctl.estop()
            self.note("bridge_estop", True, f"the bridge is e-stopped ({msg.reason}): 0 V "
                                            "until /plant/rearm", ERROR)
        elif not msg.estopped and self.bridge_estopped:
            self.bridge_estopped = False
            self.ctl.rearm()
            self.note("bridge_estop", False, "the bridge re-armed: control resumes")

    def _rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.bridge_estopped:
            response.success = False
            response.message = ("re-arm refused: the bridge holds the e-stop; re-arm with "
                                "/plant/rearm")
            return response
        was = self.ctl.estopped
        self.ctl.rearm()
        response.success = True
        response.message = ("re-armed: control resumes with the next good sample" if was
                            else "not e-stopped; nothing to re-arm")
        if was:
            self.get_logger().info(response.message)
        return response

    # ---------------------------------------------------------------- parameters
    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """The core's stability check on the would-be values, with the preset's plant and
        the estimator the estimator node reports (its other parameters at their values
        for that estimator in CONTROLLER_MODES)."""
        if not changed & set(CONTROLLER_PARAMS.names()):
            return None
        preset = self.params.preset
        basis: dict[str, object] = {**PLANT_PARAMS.defaults(preset),
                                    **ESTIMATOR_PARAMS.defaults(preset)}
        basis["estimator"] = self.estimator_kind
        for mode in CONTROLLER_MODES.values():
            if mode.get("estimator") == self.estimator_kind:
                basis.update({n: (v[preset] if isinstance(v, dict) else v)
                              for n, v in mode.items()
                              if n in ESTIMATOR_PARAMS and n not in CONTROLLER_PARAMS})
                break
        basis.update(new)
        try:
            return check_stable(basis)
        except (ValueError, ArithmeticError) as exc:
            return f"the stability check could not run: {exc}"

    def _describe_mode(self) -> None:
        """The command's target and compensation mode: set when they change, not per cycle."""
        self.target = float(self.values["target"])  # type: ignore[arg-type]
        self.mode = MODES[str(self.values["compensation"])]

    def apply_params(self, changed: set[str]) -> None:
        self.ctl.configure(self.values)
        self._describe_mode()
        if "stale_timeout" in changed:
            self.stale = float(self.values["stale_timeout"])  # type: ignore[arg-type]
            self._arm_watchdog()

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        c = self.counts
        new = {k: c[k] - self._window[k] for k in c}
        self._window = dict(c)
        m = self.last
        fields: dict[str, object] = {
            **self.stats.fields(), **self.latency.fields("sample_to_command"),
            "sample": self.answered_k, **c, "status": int(m.status),
            "safe_output": m.safe_output, "estopped": self.ctl.estopped,
            "voltage": m.voltage, "compensation": self.values["compensation"],
            "estimator": self.estimator_kind, **sequence_fields(self.seq)}
        if self.ctl.estopped:
            return ERROR, "e-stopped", fields
        if m.safe_output or new["stale_events"] or new["invalid_samples"]:
            return WARN, STATUS_TEXT[m.status] if m.safe_output else "safe output this window", \
                fields
        if new["saturated_cycles"]:
            return WARN, f"saturated {new['saturated_cycles']} cycles", fields
        return OK, "controlling" if self.answered_k >= 0 else "waiting for samples", fields


def main(args: list[str] | None = None) -> int:
    return main_for(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
