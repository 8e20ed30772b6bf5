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
import select
import threading
import time
from collections.abc import Callable

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from msbs.params import GATE_PARAMS, MODEL_PARAMS, PLANT_PARAMS, ParamError, ParamTable, Value
from msbs.plant.force import ForceLaw, PlantModel
from msbs.runtime.coil_guard import ESTOP, FRESH, GUARD_PARAMS, HELD, RAMP, CoilGuard, GuardSettings
from msbs.topics import BRIDGE_LINKS, CLOCK, COMMAND, CURRENT, POSITION, STATE
from msbs_graph import wire
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.readiness import StartGate
from msbs_graph.safety import SafetyOutlet, fqn, publisher_problem, unknown_publisher
from msbs_interfaces.msg import CoilCommand, CoilCurrent, PlantState, PositionMeasurement
from msbs_rig import protocol as rp
from msbs_rig.link import DROP_REASONS, LinkConfig, LinkState, RigLink, Sent
from msbs_rig.params import BRIDGE_PARAMS, AddressSpec, TextSpec

__all__ = ["BRIDGE_PARAMS", "AddressSpec", "BridgeNode", "Park", "TextSpec", "main"]

LOCKSTEP_TICK = 0.01  # [s] reader wake-up when no datagram comes, lockstep

# The loop the bridge waits for (lockstep) before it forwards sample 0: the current and
# the position go to the estimator and the controller. Without a ccd_sensor node nobody
# needs /msbs/plant/state, so it is not part of the loop.
LOOP_CHECK_S = 0.02
# While DDS lists a writer of the command topic under its placeholder name (its node not
# known yet), the publisher check looks again at most this often [s] (the report looks
# once a second anyway): a vanished writer has stayed listed so for over 30 s here.
PUBLISHER_RECHECK_S = 0.1
# Real time: the command reader keeps this many messages (the graph's latest-value input
# keeps 1, and DDS keeps that one across all writers), so a second writer's newest command
# cannot hide the bound controller's from the guard (as plant_sim's COMMAND_QUEUE).
COMMAND_QUEUE = 16
# configure: how often the handshake wait looks at the socket [s] (the host answers a
# rig HELLO from there: within this of its arrival).
HANDSHAKE_TICK = 0.02
# deactivate and shutdown wait for the ramp to 0 V at most its length and this [s]: a rig
# that stops sending samples stops the ramp (it is answered per sample), and its own
# watchdog lands the model then.
PARK_MARGIN_S = 1.0
# A managed activate is refused when the rig's newest sample is older than this [s].
ACTIVATE_SAMPLE_AGE_S = 1.0
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


PACK_CURRENT = wire.codec(CoilCurrent).pack
PACK_POSITION = wire.codec(PositionMeasurement).pack
PACK_STATE = wire.codec(PlantState).pack
LINK_PARAMS = ("sample_timeout", "hello_interval", "u_max", "max_batch")
HOLD_PARAMS = ("command_hold", "safe_ramp")
# Read at configure: they change while the bridge is unconfigured only.
CONFIGURE_PARAMS = ("bind_address", "bind_port", "rig_address", "rig_port", "key_file")


class Park:
    """The deactivate ramp: from `u0` [V] to 0 V over `steps` rig steps, one value per
    sample answered, as CoilGuard's watchdog ramp (the same formula, without its latch:
    a deactivate is asked for, not a fault)."""

    def __init__(self, u0: float, steps: int) -> None:
        self.u0 = u0
        self.steps = steps
        self.j = 0  # values given
        self.done = False  # 0 V reached

    def next(self) -> float:
        """The voltage answering the next sample [V]."""
        self.j += 1
        left = 1.0 - self.j / (self.steps + 1)
        if left <= 0.0:
            self.done = True
            return 0.0
        return self.u0 * left


class BridgeNode(LoopNode, LifecycleNode):
    """The `hardware_bridge` node (`plant`): RigLink on the graph's topics, a managed
    (lifecycle) node (module doc)."""

    TABLE = ParamTable.union(
        GRAPH_PARAMS,
        BRIDGE_PARAMS,
        GUARD_PARAMS,
        GATE_PARAMS,
        PLANT_PARAMS.subset(("control_period", "u_max")),
        MODEL_PARAMS,
    )
    # The link's own (CONFIGURE_PARAMS) are not here: they change while unconfigured.
    FIXED = ("control_period", "command_publisher", "autostart")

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
        self.foreign = ""  # publisher_problem() of the command topic
        self._command_pubs = -1  # command publisher count at the last check (-1: look again)
        self._pubs_checked = 0.0  # steady clock of the last look at the graph
        # Lifecycle: the link exists from configure to cleanup (kept, closed, after it for
        # the final report); `active` lets samples out and commands in.
        self._link: RigLink | None = None
        self.configured = False
        self.active = False
        self._driven = False  # activated on this link: its close sends 0 V
        self._park: Park | None = None  # deactivated: the ramp to 0 V, then 0 V
        self._parked = threading.Event()
        self.last_transition_error = ""
        self.inactive_commands = 0  # commands that came while not active (dropped)
        self._autostarting = False
        self.command_in = self.inlet(
            CoilCommand,
            COMMAND,
            self._on_command,
            None  # lockstep: the graph's reliable, ordered input
            if self.lockstep
            else QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=COMMAND_QUEUE,
                reliability=ReliabilityPolicy.BEST_EFFORT,
            ),
        )
        self._publish_safety()
        self.estop_srv = self.create_service(Trigger, "~/estop", self._estop)
        self.rearm_srv = self.create_service(Trigger, "~/rearm", self._rearm)
        self._loop_checked = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if v["autostart"]:
            self._autostart()

    def _reset_counts(self) -> None:
        """The counts of one link (from its configure): forwarded + held = its samples."""
        self.bad_commands = 0
        self.loop_errors = 0
        self.forwarded = 0  # accepted samples published
        self.held = 0  # accepted and not published: the loop not up (lockstep), not active
        self.markers = 0  # invalid samples published when the link went stale
        self.last_reason = "none"
        self._stale_sent_ns = 0
        self._hello_checked: rp.Hello | None = None  # the rig HELLO _check_hello last saw
        self._state_due: tuple[rp.Sample, int, int] | None = None  # see _publish
        self.bridge_answers = 0  # real time: COMMANDs sent for a late controller (_hold)
        self._due_step = -1  # real time: the newest sample published (its answer is due)
        self._sent_ns = 0  # steady clock of the last COMMAND sent through _sent
        self._sent_step = -1  # the step it answered
        self._sent_u = 0.0  # and the voltage that went out (the deactivate ramp's start)
        self._window = (0, 0)  # degraded_steps, bridge_answers at the last report

    @property
    def link(self) -> RigLink:
        """The rig link (RuntimeError before the first configure; after a cleanup, the
        closed one, for its counters)."""
        if self._link is None:
            raise RuntimeError("hardware_bridge is unconfigured: no rig link yet")
        return self._link

    @property
    def lifecycle_state(self) -> str:
        """The lifecycle state's label: unconfigured, inactive, active, finalized, or a
        transition's (configuring, ...) while one runs."""
        # rclpy 7.1 has no public accessor for it; its state machine has.
        return str(self._state_machine.current_state[1])

    # ---------------------------------------------------------------- lifecycle
    def _autostart(self) -> None:
        """configure and activate now, without waiting for the handshake (`autostart`);
        a failure is the start-up refusal it always was (ParamError: exit 2)."""
        self._autostarting = True
        try:
            if self.trigger_configure() != SUCCESS:
                raise ParamError(self.last_transition_error or "configure failed")
            if self.trigger_activate() != SUCCESS:
                raise ParamError(self.last_transition_error or "activate failed")
        finally:
            self._autostarting = False

    def _failed(self, transition: str, why: str) -> TransitionCallbackReturn:
        """A refused transition: its reason logged, kept and reported at once."""
        self.last_transition_error = f"{transition} failed: {why}"
        self.get_logger().error(self.last_transition_error)
        self._diagnose()
        return FAILURE

    def _run(
        self, transition: str, body: Callable[[], TransitionCallbackReturn]
    ) -> TransitionCallbackReturn:
        """`body` of `transition`; an exception out of it (a bug: the expected failures
        return FAILURE) is logged with its reason and kept, then rclpy's ERROR path
        (on_error: the link closed, UNCONFIGURED). rclpy itself would swallow it."""
        try:
            return body()
        except Exception as exc:
            self.last_transition_error = f"{transition} failed: {exc!r}"
            self.get_logger().error(f"{transition} raised {exc!r}")
            raise

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """UNCONFIGURED -> INACTIVE (`_configure`)."""
        return self._run("configure", self._configure)

    def _configure(self) -> TransitionCallbackReturn:
        """UNCONFIGURED -> INACTIVE: check the link's parameters, load the key, open the
        socket, and (managed) wait for the rig's handshake and check its HELLO. Nothing
        is sent but HELLOs: the coil is not driven."""
        v = self.values
        try:
            keys = rp.Keys(rp.load_key(str(v["key_file"])))
        except rp.KeyFileError as exc:
            return self._failed("configure", f"key_file: {exc}")
        try:
            cfg = self._link_config()
        except ValueError as exc:
            return self._failed("configure", str(exc))
        try:
            link = RigLink(cfg, keys, on_state=self._on_link_state)
        except OSError as exc:
            return self._failed(
                "configure",
                f"bind_address:bind_port={v['bind_address']}:{v['bind_port']} "
                f"cannot be bound: {exc.strerror or exc}",
            )
        with self.lock:
            self._link = link
            self._reset_counts()
            self._driven = False
            self._park = None
            self.running = not self.lockstep
        if not self._autostarting:
            why = self._handshake(link, float(v["handshake_timeout"]))
            if why:
                with self.lock:
                    link.close()
                return self._failed("configure", why)
        host, port = link.address
        self.get_logger().info(
            f"configured: listening on {host}:{port}, rig {v['rig_address']}:{v['rig_port']}"
            f" ({'session bound' if link.bound else 'handshake when the rig answers'}), "
            f"{'lockstep' if self.lockstep else 'real time'}, sample timeout "
            f"{link.config.sample_timeout * 1e3:g} ms, u_max {link.u_max:g} V; the coil is "
            "not driven until activate"
        )
        self.configured = True
        self.last_transition_error = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="rig-reader", daemon=True)
        self._thread.start()
        return SUCCESS

    def _handshake(self, link: RigLink, timeout: float) -> str:
        """Wait up to `timeout` [s] until the session is bound on both sides (the rig's
        HELLO bound ours, and a SAMPLE or STATUS came in it: the rig sends those only
        once bound too) and its HELLO matches; '' then, else what came instead."""
        deadline = time.monotonic() + timeout
        c = link.counters
        while True:
            with self.lock:
                for s in link.poll():
                    self.held += 1
                    self._watch_status(s)
                self._sync_latch()
                if link.bound and link.rig_hello is not None and (c.samples or c.statuses):
                    break
            left = deadline - time.monotonic()
            if left <= 0:
                return f"no handshake with the rig within {timeout:g} s: " + self._no_rig(link)
            select.select([link], [], [], min(left, HANDSHAKE_TICK))
        problems = self._hello_problems(link.rig_hello)
        if problems:
            return "the rig's HELLO does not match this bridge: " + "; ".join(problems)
        return ""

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

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """INACTIVE -> ACTIVE (`_activate`)."""
        return self._run("activate", self._activate)

    def _activate(self) -> TransitionCallbackReturn:
        """INACTIVE -> ACTIVE: samples go out and the bound controller's commands reach
        the rig; the guard counts from its next command. A latch stays latched (only
        ~/rearm clears it). Managed, refused when the rig has stopped sending (no sample
        for ACTIVATE_SAMPLE_AGE_S; a short stale period is the link's own business)."""
        link = self.link
        with self.lock:
            age = (time.monotonic_ns() - link.last_sample_ns) * 1e-9
            if not self._autostarting and (link.last_sample is None or age > ACTIVATE_SAMPLE_AGE_S):
                return self._failed(
                    "activate",
                    f"no sample from the rig at {link.rig[0]}:{link.rig[1]} for "
                    f"{ACTIVATE_SAMPLE_AGE_S:g} s: has it stopped?",
                )
            if self.guard.estopped and not link.estopped:
                link.estop(self.guard.estop_reason)  # a latch kept over the transitions
            self._sync_latch()
            self.guard.resync()
            self._due_step = -1
            self._park = None
            self.running = not self.lockstep
            self._loop_checked = 0.0
            self.active = self._driven = True
            self.last_transition_error = ""
        self.note("lifecycle", "active", f"active at rig step {link.last_step}: commands flow")
        self._diagnose()
        return SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """ACTIVE -> INACTIVE: the coil ramps to 0 V (Park) and stays there."""
        self._run("deactivate", self._land)
        return SUCCESS

    def _land(self) -> TransitionCallbackReturn:
        """Stop forwarding and ramp the coil from the last voltage sent to 0 V over
        `safe_ramp`, each sample answered by the bridge; wait (bounded) until 0 V went out."""
        link = self.link
        with self.lock:
            if not self.active:
                return SUCCESS
            self.active = False
            self._publish_state()
            u0 = 0.0 if link.estopped else self._sent_u
            self._park = park = Park(u0, self.guard.ramp_steps if u0 else 0)
            self._parked.clear()
            last = link.last_sample
            if not u0:  # nothing to ramp: 0 V from here on
                park.done = True
                self._parked.set()
            elif last is not None and self._sent_step < last.step:
                # Lockstep: the rig waits for the answer to its newest sample; the
                # controller's is not taken any more, so the ramp's first value answers it.
                self._park_answer(min(last.step, rp.NO_STEP - 1))
        bound = (self.guard.ramp_steps + 2) * self.dt + PARK_MARGIN_S
        landed = self._parked.wait(bound)
        with self.lock:
            if not landed:  # the rig stopped sending: 0 V for its last step now
                self._sent(link.send_command(link.last_step, 0.0), link.last_step)
            text = (
                f"inactive: ramped the coil from {u0:.4g} V to 0 V at rig step "
                f"{link.last_step}; no command is taken"
                if landed
                else f"inactive: no rig sample within {bound:g} s to ramp on: sent 0 V "
                "(the rig's own watchdog lands the model)"
            )
        self.note("lifecycle", "inactive", text, OK if landed else WARN)
        self._diagnose()
        return SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """INACTIVE -> UNCONFIGURED: 0 V (if the coil was driven) and the link closed."""
        self.stop_link()
        self.note("lifecycle", "unconfigured", "unconfigured: rig link closed")
        self._diagnose()
        return SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Any state -> FINALIZED: an active coil ramps to 0 V first; the link closed."""
        if self.active:
            self._land()
        self.stop_link()
        return SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: 0 V, the link closed, back to UNCONFIGURED."""
        self.active = False
        self.stop_link()
        if not self.last_transition_error:
            self.last_transition_error = f"error in a transition from {state.label}"
        self.get_logger().error(f"{self.last_transition_error}: unconfigured, link closed")
        return SUCCESS

    def _link_config(self) -> LinkConfig:
        # Every field by its parameter's name; sample_timeout 0 (auto) resolved there.
        return LinkConfig.from_values(self.values, lockstep=self.lockstep)

    # ---------------------------------------------------------------- start-up (lockstep)
    def _loop_missing(self) -> list[str]:
        return self.gate.missing(self.readiness_counts())

    def _wait_for_loop(self) -> None:
        """Lockstep: start forwarding once the loop is up (the reader calls this)."""
        now = time.monotonic()
        if now - self._loop_checked < LOOP_CHECK_S:
            return
        self._loop_checked = now
        missing = self._loop_missing()
        if missing:
            self.note("loop", "waiting", "waiting for the loop: " + ", ".join(missing))
            return
        self.running = True
        self.note("loop", "running", "loop complete: forwarding rig samples")
        # The rig holds step 0 until the first command: answer the latest offer now.
        if self.link.last_sample is not None:
            self.held -= 1
            self._publish(self.link.last_sample)

    # ---------------------------------------------------------------- samples in
    def _read(self) -> None:
        tick = LOCKSTEP_TICK if self.lockstep else self.dt
        link = self.link
        stop = self._stop  # this link's: a later configure makes a new one
        while not stop.is_set():
            try:
                select.select([link], [], [], tick)
                with self.lock:
                    if stop.is_set():
                        break
                    self._cycle()
            except Exception as exc:
                if stop.is_set() or not self.context.ok():
                    break
                self.loop_errors += 1
                self.note(
                    "reader_error", type(exc).__name__, f"reader error, continuing: {exc!r}", ERROR
                )

    def _cycle(self) -> None:
        link = self.link
        forwarding = self.active and self.running
        if self.active and not self.running:
            self._wait_for_loop()
            forwarding = self.running
        due = self._due_step  # the newest sample the controller has had: answered by now?
        samples = link.poll()
        self._sync_latch()  # the rig may have reported an e-stop (or restarted in a re-arm)
        if not samples:
            self._publish_state()  # no command came for it within this wake-up
        for s in samples:
            if s.step < self._due_step:
                self._rig_restarted(s.step)
                due = -1
            if forwarding:
                self._publish(s)
                if link.estopped and not self.lockstep:
                    # The bridge answers, 0 V and ESTOP, controller or not. (Lockstep: the
                    # controller's commands, sent as ESTOP, pace the rig; without one the
                    # rig times out each step with 0 V, and it holds its latch.)
                    self._sent(link.send_command(s.step, 0.0), s.step)
                    self._publish_state()
            else:
                self.held += 1
                if self._park is not None:  # deactivated: the ramp to 0 V, then 0 V
                    self._park_answer(min(s.step, rp.NO_STEP - 1))
            self._watch_status(s)
        if samples and due >= 0 and forwarding and not self.lockstep:
            self._hold(due)
        self._publish_safety()
        # Stale: 0 V for the last step at the control rate, once the coil has been driven
        # (never before the first activate: configure drives nothing).
        if link.state is LinkState.STALE and (self.active or self._park is not None):
            now = time.monotonic_ns()
            if now - self._stale_sent_ns >= self.period_ns:
                self._stale_sent_ns = now
                self._sent(link.send_command(link.last_step, 0.0), link.last_step)
        hello = link.rig_hello
        if hello is not None and hello is not self._hello_checked:
            self._hello_checked = hello
            self._check_hello(hello)

    def _hold(self, due: int) -> None:
        """Real time: a new rig sample arrived, so the answer to sample `due` (the newest
        published before it) is due now. If the bound controller has not answered it, the
        guard's voltage goes out for the command it holds (docs/bridge.md, "Late
        controller"): held within command_hold (counted degraded), then the ramp, then
        the latch. Called under the lock, after the new samples are published."""
        g = self.guard
        if g.cmd_k < 0 and not g.estopped:
            return  # no command since start-up or the re-arm: the rig gives 0 V itself
        u = g.voltage(due)
        state = g.state
        if state == FRESH:
            return  # answered: the controller's command went out as it arrived
        if state == ESTOP:
            if not self.link.estopped:
                self._guard_latched()  # the watchdog's ramp ended: the link latches too
            return  # latched: every sample is answered with ESTOP (_cycle)
        # HELD: the rig holds the last command itself while it is under 2 periods old, so
        # it is sent again only when nothing went out for a period (what keeps the rig's
        # watchdog fed); a ramp value is new at every step and always goes out.
        if state == HELD and time.monotonic_ns() - self._sent_ns < self.period_ns:
            return
        self.bridge_answers += 1
        self._sent(self.link.send_command(g.cmd_k, u), g.cmd_k)

    def _park_answer(self, step: int) -> None:
        """Deactivated: answer sample `step` with the ramp's next value (0 V once it is
        over). Real time keeps answering 0 V, so the rig's command watchdog neither holds
        a stale voltage nor latches; lockstep stops once 0 V went out (the rig steps on
        with 0 V at each of its lockstep timeouts). Called under the lock."""
        park = self._park
        assert park is not None
        if park.done and self.lockstep:
            return
        self._sent(self.link.send_command(step, park.next()), step)
        if park.done:
            self._parked.set()

    def _rig_restarted(self, step: int) -> None:
        """A sample step behind the last one: a new rig session (RigLink accepts nothing
        older within one). The controller's step count starts afresh, so the guard's
        command step no longer says how late it is: the next command counts from new.
        A ramp under way has no meaning on the new steps: it ends in the latch at once."""
        g = self.guard
        if g.state == RAMP and not g.estopped:
            g.estop(f"rig restarted at step {step} during the command watchdog's ramp")
            self._guard_latched()
        g.resync()
        self._due_step = -1

    def _stamp(self, step: int) -> tuple[int, int]:
        ns = step * self.period_ns if self.lockstep else time.time_ns()
        return divmod(ns, 1_000_000_000)

    def _publish(self, s: rp.Sample) -> None:
        """Sample k -> /clock (lockstep), current, position, then the state.

        In real time the state (for recorders and monitors; nothing in the loop reads it)
        waits until command k is sent (`_publish_state`, from `_on_command`), or until
        the reader's next wake-up (the next datagram, at most one period) if no command
        answers: published at once it held the GIL the controller needs, 20-30 us of
        every round trip. Lockstep keeps the order."""
        self._publish_state()  # the previous sample's, if no command answered it
        self.stamp = sec, nsec = self._stamp(s.step)
        if self.clock_out is not None:
            c = self.clock_msg.clock
            c.sec, c.nanosec = sec, nsec
            self.clock_out.publish(self.clock_msg)
        x = s.measured_position
        i = s.measured_current
        k = s.step
        self.current_out.publish(PACK_CURRENT(sec, nsec, "", k, i, s.current_valid))
        self.position_out.publish(PACK_POSITION(sec, nsec, "", k, x, s.position_valid))
        self.forwarded += 1
        self._due_step = k
        self._state_due = (s, sec, nsec)
        if self.lockstep:
            self._publish_state()

    def _publish_state(self) -> None:
        """The PlantState of the last published sample, once (called under the lock)."""
        due = self._state_due
        if due is None:
            return
        self._state_due = None
        s, sec, nsec = due
        x, i = s.measured_position, s.measured_current
        f_em = self.law.force(x, i) if math.isfinite(x) and math.isfinite(i) else math.nan
        # The rig measures no velocity (the estimator's x2_hat does) and no disturbance
        # (that is what the estimator is for): NaN.
        self.state_out.publish(
            PACK_STATE(
                sec,
                nsec,
                "",
                s.step,
                x,
                math.nan,
                i,
                s.voltage,
                f_em,
                math.nan,
                not s.status & rp.ST_OUT_OF_GAP,
                bool(s.status & rp.ST_CURRENT_LIMITED),
            )
        )

    def _publish_marker(self, step: int) -> None:
        """The sample that did not come: current and position of `step`, valid=false."""
        sec, nsec = self._stamp(step)
        self.current_out.publish(PACK_CURRENT(sec, nsec, "", step, math.nan, False))
        self.position_out.publish(PACK_POSITION(sec, nsec, "", step, math.nan, False))
        self._due_step = step  # the controller answers it too (its safe output)
        self.markers += 1

    def _watch_status(self, s: rp.Sample) -> None:
        st = s.status
        in_gap = not st & rp.ST_OUT_OF_GAP
        # Per sample, on the reader's path to the controller: the text only on a change.
        if self._states.get("in_gap") != in_gap:
            self.note(
                "in_gap",
                in_gap,
                f"rig: rod in the gap (step {s.step})"
                if in_gap
                else f"rig: rod out of the gap at step {s.step}",
                OK if in_gap else ERROR,
            )
        if st & rp.ST_ESTOP and self.link.estopped:
            self.note(
                "estop",
                "latched",
                f"e-stop latched ({self.link.estop_reason}): 0 V until ~/rearm",
                ERROR,
            )

    def _hello_problems(self, h: rp.Hello | None) -> list[str]:
        """Where the rig's HELLO disagrees with this bridge (its mode, its period)."""
        problems: list[str] = []
        if h is None:
            return problems
        if bool(h.mode == rp.MODE_LOCKSTEP) != self.lockstep:
            problems.append(
                f"rig runs {'lockstep' if h.mode else 'real time'}, the bridge "
                f"{'lockstep' if self.lockstep else 'real time'}"
            )
        if h.control_period_ns != self.period_ns:
            problems.append(
                f"rig period {h.control_period_ns} ns, control_period {self.period_ns} ns"
            )
        return problems

    def _check_hello(self, h: rp.Hello) -> None:
        text = "; ".join(self._hello_problems(h))
        self.note(
            "hello",
            text,
            f"rig HELLO: {text}"
            if text
            else f"rig HELLO: nonce {h.nonce:#x}, u_max {h.u_max:g} V, gap "
            f"[{h.x_lo:g}, {h.x_hi:g}] m",
            WARN if text else OK,
        )

    def _on_link_state(self, old: LinkState, new: LinkState) -> None:
        # Called by RigLink under self.lock, from either thread.
        if new is LinkState.STALE:
            self.note(
                "link",
                new.value,
                f"link stale: no valid sample for {self.link.config.sample_timeout * 1e3:g}"
                f" ms after step {self.link.last_step}; commanding 0 V",
                WARN,
            )
            if self.active and self.running:
                self._publish_marker(self.link.last_step + 1)
        elif new is LinkState.OK:
            self.note(
                "link",
                new.value,
                f"link ok: samples from the rig (step "
                f"{self.link.last_step})"
                + (" after a stale period" if old is LinkState.STALE else ""),
            )
        self._diagnose()  # at once: the 1 Hz report would hide a short stale period

    # ---------------------------------------------------------------- commands out
    def _on_command(self, msg: CoilCommand) -> None:
        with self.lock:
            if not self.active:
                # Not active: no command reaches the rig (none is offered to the guard).
                self.inactive_commands += 1
                self.note(
                    "inactive_commands",
                    self.lifecycle_state,
                    f"{self.lifecycle_state}: commands are not taken until activate",
                )
                return
            try:
                self._forward(msg)
            finally:
                self._publish_state()  # off the round trip: after the command went out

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
    def _sync_latch(self) -> None:
        """One latch: the link's (which also takes the rig's own reports) mirrored in the
        guard, so the guard answers 0 V and holds the bound writer's commands meanwhile."""
        link = self._link
        if link is not None and link.estopped and not self.guard.estopped:
            self.guard.estop(link.estop_reason)

    def _guard_latched(self) -> None:
        """The guard latched (the controller's e-stop, the command watchdog): latch the
        link with its reason (0 V and ESTOP to the rig at once), say so, publish it."""
        reason = self.guard.estop_reason
        self.link.estop(reason)
        self.note(
            "estop",
            "latched",
            f"e-stop latched at rig step {self.link.last_step} ({reason}): 0 V until /plant/rearm",
            ERROR,
        )
        self._publish_safety()
        self._diagnose()

    def _estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.lock:
            if not self.configured:
                # No link: the guard keeps the latch, and activate passes it on to the rig.
                if not self.guard.estopped:
                    self.guard.estop("~/estop service")
                    self.note(
                        "estop", "latched", "e-stop latched by ~/estop: 0 V until ~/rearm", ERROR
                    )
                reason = self.guard.estop_reason
            else:
                if not self.link.estopped:  # the first reason is kept, as in the guard
                    self.link.estop(reason="~/estop service")
                    self.note(
                        "estop", "latched", "e-stop latched by ~/estop: 0 V until ~/rearm", ERROR
                    )
                self._sync_latch()
                reason = self.link.estop_reason
            self._publish_safety()
            self._diagnose()
        response.success = True
        response.message = f"e-stop latched ({reason}): 0 V until ~/rearm"
        return response

    def rearm_refusal(self) -> str | None:
        """Why `~/rearm` is refused now (None: allowed): RigLink's reasons (link not OK,
        invalid sample, the rig's own e-stop), then the guard's (the bound controller
        must answer and not report stale or invalid input)."""
        why = self.link.rearm_refusal()
        if why:
            return why
        return self.guard.rearm_refusal(time.monotonic_ns()) or None

    def _rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.lock:
            if not self.active:
                # Not driving: nothing would confirm the re-arm (the rig and the bound
                # controller answer only while active); the latch stays.
                response.success = not self.guard.estopped
                response.message = (
                    f"re-arm refused: the bridge is {self.lifecycle_state}: activate first; "
                    f"still e-stopped ({self.guard.estop_reason})"
                    if self.guard.estopped
                    else "not e-stopped; nothing to re-arm"
                )
                return response
            link = self.link
            self._sync_latch()
            if not link.estopped:
                response.success = True
                response.message = "not e-stopped; nothing to re-arm"
                return response
            why = self.rearm_refusal()
            if why is None and link.rearm():
                self.guard.rearm(time.monotonic_ns())  # allowed: rearm_refusal said so
                response.success = True
                response.message = "re-armed: commands pass again once the rig confirms"
                self.note("estop", "clear", response.message)
            else:
                response.success = False
                response.message = f"re-arm refused: {why}; still e-stopped ({link.estop_reason})"
                self.note("rearm_refused", why, response.message, WARN)
            self._publish_safety()
            self._diagnose()
        return response

    def _check_publishers(self) -> None:
        """Who publishes the command topic (a diagnostic; the guard decides what reaches
        the coil), looked at when the matched count changes. A writer DDS still lists
        under its placeholder name is not known yet: not foreign, and looked at again
        (at most every PUBLISHER_RECHECK_S) until it has a name."""
        expected = str(self.values["command_publisher"])
        if not expected:
            return
        n = self.command_in.get_publisher_count()
        if n == self._command_pubs:
            return
        now = time.monotonic()
        if self._command_pubs < 0 and now - self._pubs_checked < PUBLISHER_RECHECK_S:
            return
        self._pubs_checked = now
        names = [
            fqn(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(COMMAND)
        ]
        # Graph and matching can disagree for a moment, and a placeholder is named later:
        # look again next time then.
        known = len(names) == n and not any(unknown_publisher(name) for name in names)
        self._command_pubs = n if known else -1
        problem = publisher_problem(names, expected)
        if problem != self.foreign:
            self.note(
                "command_publishers",
                problem,
                f"{problem} (their commands are refused: only the bound {expected} drives the coil)"
                if problem
                else f"the command topic is published by {expected} only",
                ERROR if problem else OK,
            )
        self.foreign = problem

    def _publish_safety(self) -> None:
        """/msbs/safety on every change of the latch, and every SAFETY_REPEAT_S while it
        stays (called under the lock; the reader calls it every cycle)."""
        link = self._link
        if link is None or not self.configured:  # no link: the guard's latch
            self.safety.update(self.guard.estopped, self.guard.estop_reason, self.stamp)
            return
        st = link.last_sample.status if link.last_sample is not None else 0
        self.safety.update(
            link.estopped,
            link.estop_reason,
            self.stamp,
            link.rearm_pending,
            bool(st & rp.ST_ESTOP),
            bool(st & rp.ST_LOCAL_ESTOP),
        )

    # ---------------------------------------------------------------- parameters
    def check_params(self, new: dict[str, Value], changed: set[str]) -> str | None:
        """The link's own parameters change only while unconfigured: configure reads them."""
        link_params = sorted(changed & set(CONFIGURE_PARAMS))
        state = self.lifecycle_state
        if link_params and state != "unconfigured":
            return (
                f"{', '.join(link_params)}: read at configure, so changed only while the "
                f"bridge is unconfigured (it is {state}: deactivate and cleanup first)"
            )
        return None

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
            fields: dict[str, object] = {
                "lifecycle": state,
                "last_transition_error": self.last_transition_error or "none",
                "mode": "lockstep" if self.lockstep else "real time",
                "running": self.active and self.running,
                "last_command": self.last_reason,
                "forwarded": self.forwarded,
                "held": self.held,
                "inactive_commands": self.inactive_commands,
                "bad_commands": self.bad_commands,
                "stale_markers": self.markers,
                "reader_errors": self.loop_errors,
                "bridge_answers": self.bridge_answers,
                "command_publishers": self.foreign or "ok",
            }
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
    def stop_link(self) -> None:
        """Stop the reader, send 0 V for the last step if the coil was driven on this
        link (activated: never after a configure alone), close the socket (idempotent)."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread.is_alive() and threading.current_thread() is not thread:
            thread.join(2.0)
        with self.lock:
            link = self._link
            self.active = False
            self.configured = False
            if link is None or link.sock.fileno() < 0:
                return
            if self.context.ok():
                self._publish_state()
            counts = " ".join(f"{k}={v}" for k, v in link.counters.as_dict().items() if v)
            if self._driven:
                sent = link.send_command(link.last_step, 0.0)
                self.get_logger().info(
                    f"sent {sent.voltage:g} V for step {link.last_step} on the way out; "
                    f"link counters: {counts}"
                )
            else:
                self.get_logger().info(
                    f"closed the rig link; the coil was not driven on it; link counters: {counts}"
                )
            link.close()

    def close(self) -> None:
        """The shutdown transition (an active coil ramps to 0 V; 0 V out, the link
        closed), then the node's own close (the final report)."""
        self._finalize()
        super().close()

    def _finalize(self) -> None:
        """Shut down from whatever state the node is in (idempotent)."""
        if self.lifecycle_state in ("unconfigured", "inactive", "active"):
            try:
                self.trigger_shutdown()
            except Exception as exc:  # a transition under way: close the link anyway
                self.get_logger().warning(f"shutdown transition: {exc!r}")
        self.stop_link()

    def destroy_node(self) -> None:
        """Shut down first: the reader must not publish on destroyed publishers."""
        self._finalize()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run `hardware_bridge` in its own process; the exit code."""
    return main_for(BridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
