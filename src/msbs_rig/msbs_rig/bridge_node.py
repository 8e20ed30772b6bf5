"""hardware_bridge (node `plant`): the ROS side of a real rig, a drop-in for plant_sim.

It wraps `RigLink` (link.py: the UDP socket, validation, staleness, e-stop and
clamping, all tested without ROS) and maps it onto the graph's topics:
- every accepted SAMPLE k -> /clock (lockstep only, t = k T_s), CoilCurrent k,
  PositionMeasurement k and PlantState k. On a rig the CCD arrives through the bridge,
  so no `ccd_sensor` node runs: the bridge is the only publisher of /msbs/ccd/position;
- every CoilCommand of the bound controller -> a COMMAND answering its sample_index
  (RigLink clamps to u_max and sends 0 V itself while the link is not OK or e-stopped);
- link state, counters, the coil guard and e-stop -> /diagnostics (at once on each
  change, then 1 Hz);
- `~/estop` and `~/rearm` (std_srvs/Trigger).
The link is authenticated with the pre-shared key in `key_file` (docs/rig-protocol.md).

A managed (lifecycle) node (rclpy.lifecycle, docs/bridge.md "Lifecycle"), as ros2_control
hardware components are: UNCONFIGURED holds no socket; configure does everything that
can fail (the link's parameters, the key, the socket, the HELLO handshake with the rig,
its mode and period) and never sends a COMMAND; INACTIVE reads the rig but publishes
nothing on the loop's topics and takes no command; activate arms (the guard counts from
the next command; a latch is kept) and ACTIVE is the bridge below; deactivate ramps the
coil from the last voltage sent to 0 V over `safe_ramp` (the guard's ramp, answered by
the bridge itself) and keeps it there; cleanup and shutdown send 0 V and close the link.
A failed transition returns FAILURE, logs its reason and keeps it in
`last_transition_error` (and in /diagnostics). `autostart` (default true) walks
configure and activate in the constructor, without waiting for the handshake, so
`ros2 run msbs_rig hardware_bridge` and the rig start in any order as before; `msbs run
--rig` sets it false and drives the transitions over /plant/change_state.

The coil is the plant side's, as in plant_sim: one `CoilGuard` (msbs.runtime.coil_guard,
the same core) decides what reaches the rig. Commands are taken from the bound
controller only (the writer identity in header.frame_id, a node named
`command_publisher`); a second writer, one with no identity or another name is refused,
counted and named, and never reaches the rig, e-stopped or not. Who publishes the
command topic is still checked from discovery, as an ERROR diagnostic naming the node
(it no longer latches: a stray writer must not drop the model). In real time the bridge
answers for a late controller: when a rig sample arrives and the controller has not
answered the sample before it, the guard's voltage goes out (the last command held for
at most `command_hold`, counted degraded; then the ramp over `safe_ramp`; then the latch),
so the rig's own 2-period watchdog never chops the coil while the host is alive
(docs/bridge.md, "Late controller").

E-stop chain (docs/bridge.md): the bridge's latch is the one that reaches the coil, and
the guard's latch is the same one (`_sync_latch`). It latches on `~/estop`, on an e-stop
the rig reports, on the controller's own e-stop (a command whose status turns ESTOP) and
on the guard's command watchdog. While latched every COMMAND is 0 V with ESTOP, which
the rig latches and holds; in real time the bridge answers every sample itself and
forwards no controller command (in lockstep the bound controller's commands, turned into
ESTOP, pace the rig). It publishes the latch on /msbs/safety (TRANSIENT_LOCAL,
msbs_graph.safety.SafetyOutlet), so a controller started later comes up stopped.
`~/rearm` is refused while an input is invalid: the link is not OK, the rig's sample is
invalid or reports its own e-stop, the bound controller does not answer, or it reports
invalid input.
docs/bridge.md has the field mapping and the behaviour under faults.

Threading: a reader thread blocks in select() on the socket and publishes each sample as
soon as it arrives; the executor thread handles commands, services and diagnostics. One
re-entrant lock serialises every RigLink call. A control-rate rclpy timer would add up
to one period (0.5 ms, the rig's whole budget) of transport delay to every sample and
cost 2000 executor wake-ups a second even when idle; select() wakes on the datagram.
The select() timeout (one control period in real time) is the staleness clock: while
STALE the thread sends 0 V for the last step at that rate. In real time it also answers
for a late controller (`_hold`), after it has published the new samples, so that path
costs the controller nothing while it is on time. In lockstep the same thread
holds the samples back until the estimator and controller are connected (the rig
re-offers step 0 until the first command), so no node misses step 0.
"""

from __future__ import annotations

import math
import threading
import time

from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from msbs.params import MODEL_PARAMS, ParamTable
from msbs.plant.force import ForceLaw, PlantModel
from msbs.runtime.coil_guard import RAMP, CoilGuard, GuardSettings
from msbs.topics import BRIDGE_LINKS, CLOCK, CURRENT, POSITION, STATE
from msbs_graph import wire
from msbs_graph.loop_node import ERROR, OK, WARN
from msbs_graph.process import main_for
from msbs_graph.readiness import StartGate
from msbs_graph.safety import SafetyOutlet
from msbs_interfaces.msg import CoilCommand, CoilCurrent, PlantState, PositionMeasurement
from msbs_rig import protocol as rp
from msbs_rig.link import DROP_REASONS, LinkConfig, LinkState, RigLink, Sent
from msbs_rig.params import BRIDGE_PARAMS, AddressSpec, TextSpec
from msbs_rig.rig_bridge_node import (
    Park,
    RigBridge,
)

__all__ = ["BRIDGE_PARAMS", "AddressSpec", "BridgeNode", "Park", "TextSpec", "main"]


PACK_CURRENT = wire.codec(CoilCurrent).pack
PACK_POSITION = wire.codec(PositionMeasurement).pack
PACK_STATE = wire.codec(PlantState).pack
LINK_PARAMS = ("sample_timeout", "hello_interval", "u_max", "max_batch")
HOLD_PARAMS = ("command_hold", "safe_ramp")


class BridgeNode(RigBridge):
    """The `hardware_bridge` node (`plant`): RigLink on the graph's topics, a managed
    (lifecycle) node (module doc; its lifecycle, reader and e-stop chain: RigBridge)."""

    TABLE = ParamTable.union(RigBridge.TABLE, MODEL_PARAMS)  # and the force law's model

    def __init__(self, node_name: str = "plant", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        v = self.values
        self.dt = float(v["control_period"])
        self.period_ns = round(self.dt * 1e9)
        self.law = ForceLaw(PlantModel.from_values(v))
        self.lock = threading.RLock()
        self.running = not self.lockstep  # lockstep: forward samples once the loop is up
        self._reset_counts()
        self.gate = StartGate(self, str(self.values["wait_for"]), BRIDGE_LINKS)
        self.clock_msg = Clock()
        self.clock_out = self.outlet(Clock, CLOCK) if self.lockstep else None
        self.current_out = self.outlet(CoilCurrent, CURRENT)
        self.position_out = self.outlet(PositionMeasurement, POSITION)
        self.state_out = self.outlet(PlantState, STATE)
        # The plant side's hold on the coil (bound writer, watchdog, latch), as plant_sim's;
        # its latch is the link's (_sync_latch), published on /msbs/safety. It lives as long
        # as the node, so no transition clears a latch: only ~/rearm does.
        self.guard = CoilGuard(GuardSettings.from_values(v))
        self.safety = SafetyOutlet(self)
        self._init_lifecycle()
        self.command_in = self._command_inlet(CoilCommand)
        self._publish_safety()
        self.estop_srv = self.create_service(Trigger, "~/estop", self._estop)
        self.rearm_srv = self.create_service(Trigger, "~/rearm", self._rearm)
        if v["autostart"]:
            self._autostart()

    def _reset_counts(self) -> None:
        """The counts of one link (from its configure): forwarded + held = its samples."""
        self._reset_common()
        self._sent_u = 0.0  # and the voltage that went out (the deactivate ramp's start)
        self._window = (0, 0)  # degraded_steps, bridge_answers at the last report

    @property
    def link(self) -> RigLink:
        """The rig link (RuntimeError before the first configure; after a cleanup, the
        closed one, for its counters)."""
        if self._link is None:
            raise RuntimeError("hardware_bridge is unconfigured: no rig link yet")
        return self._link

    # ---------------------------------------------------------------- RigBridge's hooks
    def _open_link(self, cfg: LinkConfig, keys: rp.Keys) -> RigLink:
        return RigLink(cfg, keys, on_state=self._on_link_state)

    def _session_up(self, link: RigLink) -> bool:
        c = link.counters
        return link.bound and link.rig_hello is not None and bool(c.samples or c.statuses)

    def _link_rearm(self) -> bool:
        return self.link.rearm()

    def _link_counts(self) -> dict[str, int]:
        return self.link.counters.as_dict()

    def _zero_out(self) -> str:
        link = self.link
        sent = link.send_command(link.last_step, 0.0)
        return f"sent {sent.voltage:g} V for step {link.last_step}"

    # ---------------------------------------------------------------- lifecycle
    def _send(self, step: int, u: float) -> None:
        self._sent(self.link.send_command(step, u), step)

    def _link_state(self) -> LinkState:
        return self.link.state

    def _no_rig(self, link: RigLink) -> str:
        """Why no handshake came, from what the link counted."""
        c = link.counters
        rig = f"{link.rig[0]}:{link.rig[1]}"
        host, port = link.address
        if c.bad_tag:
            return (
                f"{c.bad_tag} datagram(s) from the rig at {rig} failed authentication "
                f"(bad_tag): key_file {self.values['key_file'] or rp.DEFAULT_KEY_FILE!s} is "
                "not the rig's key"
            )
        if c.received == 0:
            return (
                f"nothing came from the rig at {rig} (is the rig or rig_emulator running, "
                f"and does it send to {host}:{port}?)"
            )
        if c.wrong_source == c.received:
            return (
                f"{c.received} datagram(s) came from other addresses, none from {rig} "
                "(rig_address, rig_port)"
            )
        drops = ", ".join(f"{r} {getattr(c, r)}" for r in DROP_REASONS if getattr(c, r))
        if not link.bound:
            return f"the rig at {rig} answered but bound no session (dropped: {drops or 'none'})"
        return f"the session with {rig} bound, but no sample or status came in it"

    def _park_start(self) -> float:
        return self._sent_u

    def _coils_text(self, u0: float) -> str:
        return f"the coil from {u0:.4g} V"

    # ---------------------------------------------------------------- start-up (lockstep)
    # ---------------------------------------------------------------- samples in
    def _publish_sample(self, s: rp.Sample, sec: int, nsec: int) -> None:
        """Sample k's current and position."""
        k = s.step
        self.current_out.publish(
            PACK_CURRENT(sec, nsec, "", k, s.measured_current, s.current_valid)
        )
        self.position_out.publish(
            PACK_POSITION(sec, nsec, "", k, s.measured_position, s.position_valid)
        )

    def _state_of(self, s: rp.Sample, sec: int, nsec: int, in_gap: bool, limited: bool) -> bytes:
        """The PlantState of sample `s`: the measured position and current, the voltage
        the rig applied and the force law's F_em of the two. The rig measures no velocity
        (the estimator's x2_hat does) and no disturbance (that is what the estimator is
        for): NaN."""
        x, i = s.measured_position, s.measured_current
        f_em = self.law.force(x, i) if math.isfinite(x) and math.isfinite(i) else math.nan
        return PACK_STATE(
            sec, nsec, "", s.step, x, math.nan, i, s.voltage, f_em, math.nan, in_gap, limited
        )

    def _publish_invalid(self, step: int, sec: int, nsec: int) -> None:
        """Current and position of `step`, NaN and valid=false."""
        self.current_out.publish(PACK_CURRENT(sec, nsec, "", step, math.nan, False))
        self.position_out.publish(PACK_POSITION(sec, nsec, "", step, math.nan, False))

    # ---------------------------------------------------------------- commands out
    def _forward(self, msg: CoilCommand) -> None:
        """A command -> the guard -> the rig (under the lock). `msg` is the wire record
        (msbs_graph.wire): the Header's frame_id carries the writer identity."""
        link, g = self.link, self.guard
        self._sync_latch()
        step = msg.sample_index
        voltage = msg.voltage
        bad_step = step >= rp.NO_STEP
        if bad_step:
            step, voltage = link.last_step, 0.0  # not a step: 0 V for the last one
        finite = math.isfinite(voltage)  # RigLink sends a non-finite one as 0 V, counted
        why = g.offer(
            msg.frame_id,
            step,
            voltage if finite else 0.0,
            msg.status,
            time.monotonic_ns(),
            msg.safe_output,
        )
        if why:
            self.note(
                "refused",
                msg.frame_id,
                f"refused a command for step {msg.sample_index}: {why}; it never reaches the rig",
                ERROR,
            )  # logged once per writer
            self._check_publishers()  # name the node behind it, if discovery knows it
            return
        self.note("bound", g.bound, f"the coil takes commands from {g.bound} only")
        if g.estopped and not link.estopped:
            self._guard_latched()  # the controller's own e-stop
        if bad_step:
            self.bad_commands += 1
            self.note(
                "bad_command",
                True,
                f"command for step {msg.sample_index} is out of range; sending 0 V for the "
                "last step",
                WARN,
            )
        if self.lockstep:
            # The guard's state of this step (fresh, or latched: RigLink sends ESTOP then);
            # the command itself goes out as it came, so lockstep runs stay as they were.
            g.voltage(step)
        elif link.estopped or g.state == RAMP:
            return  # held by the guard: the reader answers the samples (_cycle, _hold)
        self._sent(link.send_command(step, voltage), step)

    def _sent(self, sent: Sent, step: int) -> None:
        """Note what went out answering `step` (RigLink.send_command's `sent`)."""
        reason = sent.reason
        if reason == "nonfinite":
            self.note("nonfinite", True, "non-finite coil voltage commanded: sent 0 V", WARN)
        self.last_reason = reason
        self._sent_ns = time.monotonic_ns()
        self._sent_u = sent.voltage
        self._sent_step = step

    # ---------------------------------------------------------------- e-stop chain
    # ---------------------------------------------------------------- parameters
    def apply_params(self, changed: set[str]) -> None:
        """Run-time changes: the force law's model parameters, the link's limits and the
        guard's hold and ramp (from the next sample on; a ramp under way keeps its start)."""
        with self.lock:
            if changed & set(MODEL_PARAMS.names()):
                self.law = ForceLaw(PlantModel.from_values(self.values))
            if changed & set(HOLD_PARAMS):
                g, fresh = self.guard, CoilGuard(GuardSettings.from_values(self.values))
                g.settings, g.hold_steps, g.ramp_steps = (
                    fresh.settings,
                    fresh.hold_steps,
                    fresh.ramp_steps,
                )
            if changed & set(LINK_PARAMS) and self.configured:
                cfg = self._link_config()
                self.link.reconfigure(
                    cfg.sample_timeout, cfg.hello_interval, cfg.u_max, cfg.max_batch
                )

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The 1 Hz diagnostics: level, message and the link's and bridge's fields."""
        with self.lock:
            link, g = self._link, self.guard
            state = self.lifecycle_state
            self._sync_latch()
            self._check_publishers()
            degraded, answers = self._window
            new_degraded = g.degraded_steps - degraded
            new_answers = self.bridge_answers - answers
            self._window = (g.degraded_steps, self.bridge_answers)
            fields: dict[str, object] = self._bridge_fields()
            if link is not None:  # the open link's, or the last one's (closed) counts
                fields["sample_timeout_s"] = link.config.sample_timeout
                fields.update(link.diagnostics())
                if not self.configured:
                    fields["state"] = "closed"
            # The guard's keys, as plant_sim's (estopped, estop_reason: the one latch).
            fields.update(g.fields())
            # On a rig the bridge is the CCD: a second publisher (a ccd_sensor started
            # by habit) would feed the loop simulated positions.
            n_pos = self.count_publishers(POSITION)
            fields["position_publishers"] = n_pos
            extra = (
                (
                    f"{n_pos - 1} other node(s) publish {POSITION}: do not run ccd_sensor "
                    "with the bridge"
                )
                if n_pos > 1
                else ""
            )
            if extra or self._states.get("position_publishers"):
                self.note(
                    "position_publishers",
                    extra,
                    extra or f"only the bridge publishes {POSITION} again",
                    WARN if extra else OK,
                )
            if self.last_transition_error:
                return ERROR, self.last_transition_error, fields
            if g.estopped:
                return ERROR, f"e-stopped ({g.estop_reason}): 0 V until ~/rearm", fields
            if link is None or not self.configured:
                return WARN, f"{state}: no rig link (configure opens it)", fields
            last = link.last_sample
            if link.estopped:
                return ERROR, f"e-stopped ({link.estop_reason}): 0 V until ~/rearm", fields
            if last is not None and last.status & rp.ST_OUT_OF_GAP:
                return ERROR, "the rod left the coil gap", fields
            if self.foreign:
                return ERROR, f"{self.foreign} (their commands are refused)", fields
            if g.refused_commands:
                return ERROR, f"refused {g.refused_commands} commands: {g.last_refusal}", fields
            if extra:
                return WARN, extra, fields
            if link.state is LinkState.STALE:
                return WARN, "link stale: no valid sample, commanding 0 V", fields
            if link.state is LinkState.WAITING:
                return WARN, f"waiting for the rig at {link.rig[0]}:{link.rig[1]}", fields
            if not self.active:
                return (
                    WARN,
                    f"{state}: link ok, "
                    + (
                        "the coil ramped to 0 V (deactivated)"
                        if self._park is not None
                        else "the coil not driven"
                    )
                    + ": activate to run",
                    fields,
                )
            if not self.running:
                return WARN, "waiting for the loop", fields
            if self._states.get("hello"):
                return WARN, f"rig mismatch: {self._states['hello']}", fields
            if new_degraded:
                return (
                    OK,
                    f"link ok ({new_degraded} late controller answers held, "
                    f"{new_answers} sent by the bridge)",
                    fields,
                )
            return OK, "link ok", fields

    # ---------------------------------------------------------------- shutdown


def main(args: list[str] | None = None) -> int:
    """Run `hardware_bridge` in its own process; the exit code."""
    return main_for(BridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
