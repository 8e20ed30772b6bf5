"""The parts both hardware bridges share (a node module: it runs rclpy): the one-axis
`hardware_bridge` (bridge_node.py, protocol version 3) and the 6-DOF
`sixdof_hardware_bridge` (sixdof_bridge_node.py, version 4, ten coils).

`RigBridge` is a managed (lifecycle) LoopNode (docs/bridge.md, "Lifecycle"): configure
opens the link and waits for the rig's handshake (its HELLO checked: mode and period),
activate arms, deactivate lands the coils, cleanup and shutdown send 0 V and close the
link; a failed transition returns FAILURE and keeps its reason. The reader thread blocks
in select() on the link's socket and runs the bridge's `_cycle` per wake-up. The e-stop
chain: one latch, the link's (which also takes the rig's own reports), mirrored in the
coil guard (`_sync_latch`); `~/estop` latches it, `~/rearm` clears it only when the link
and the guard allow (`rearm_refusal`); published on the safety topic. Who publishes the
command topic is checked from discovery (`_check_publishers`).

What a bridge provides: its link (`_open_link`, `_session_up`, `_link_rearm`,
`_link_counts`, `_zero_out`), its reader cycle (`_cycle`), its landing (`_land`), its
counters (`_reset_counts`), its topics (COMMAND_TOPIC, the outlets) and its messages: a
sample's measurements (`_publish_sample`), a missing sample's (`_publish_invalid`) and
a sample's plant state (`_state_of`, the bytes only: RigBridge stamps the sample, reads
the rig's status bits for it and publishes it, `_publish`, `_publish_state`,
`_publish_marker`). The one-axis bridge's module docstring has the whole behaviour; the
6-DOF bridge's the differences.
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from msbs.params import GATE_PARAMS, PLANT_PARAMS, ParamError, ParamTable, Value
from msbs.runtime.coil_guard import ESTOP, FRESH, GUARD_PARAMS, HELD, RAMP, CoilGuard
from msbs.runtime.timing import Ticker
from msbs.topics import COMMAND
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.safety import SafetyOutlet, fqn, publisher_problem, unknown_publisher
from msbs_rig import protocol as rp
from msbs_rig.link import LinkConfig, LinkState
from msbs_rig.params import BRIDGE_PARAMS

__all__ = [
    "ACTIVATE_SAMPLE_AGE_S",
    "COMMAND_QUEUE",
    "CONFIGURE_PARAMS",
    "FAILURE",
    "HANDSHAKE_TICK",
    "LOCKSTEP_TICK",
    "LOOP_CHECK_S",
    "PARK_MARGIN_S",
    "PUBLISHER_RECHECK_S",
    "SUCCESS",
    "Park",
    "ReaderTicker",
    "RigBridge",
]

LOCKSTEP_TICK = 0.01  # [s] reader wake-up when no datagram comes, lockstep
# While DDS lists a writer of the command topic under its placeholder name (its node not
# known yet), the publisher check looks again at most this often [s] (the report looks
# once a second anyway): a vanished writer has stayed listed so for over 30 s here.
PUBLISHER_RECHECK_S = 0.1
# configure: how often the handshake wait looks at the socket [s] (the host answers a
# rig HELLO from there: within this of its arrival).
HANDSHAKE_TICK = 0.02
# A managed activate is refused when the rig's newest sample is older than this [s].
ACTIVATE_SAMPLE_AGE_S = 1.0
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE
# Read at configure: they change while the bridge is unconfigured only.
CONFIGURE_PARAMS = ("bind_address", "bind_port", "rig_address", "rig_port", "key_file")


# The loop the bridge waits for (lockstep) before it forwards sample 0 is looked at at
# most this often [s].
LOOP_CHECK_S = 0.02
# Real time: the command reader keeps this many messages (the graph's latest-value input
# keeps 1, and DDS keeps that one across all writers), so a second writer's newest command
# cannot hide the bound controller's from the guard (as plant_sim's COMMAND_QUEUE).
COMMAND_QUEUE = 16
# deactivate and shutdown wait for the ramp to 0 V at most its length and this [s]: a rig
# that stops sending samples stops the ramp (it is answered per sample), and its own
# watchdog lands the model then.
PARK_MARGIN_S = 1.0


class Park:
    """The deactivate ramp: from `u0` [V] to 0 V over `steps` rig steps, one value per
    sample answered, as CoilGuard's watchdog ramp (the same formula, without its latch:
    a deactivate is asked for, not a fault)."""

    def __init__(self, u0: Any, steps: int) -> None:
        self.u0 = u0
        self.steps = steps
        self.j = 0  # values given
        self.done = False  # 0 V reached

    def next(self) -> Any:
        """The voltage answering the next sample [V] (each coil's, for an array `u0`)."""
        self.j += 1
        left = 1.0 - self.j / (self.steps + 1)
        if left <= 0.0:
            self.done = True
            return 0.0
        return self.u0 * left


class RigBridge(LoopNode, LifecycleNode):
    """A hardware bridge's lifecycle, reader, e-stop chain and checks (module doc). The
    subclass's constructor sets the attributes these read (guard, safety, lock, values'
    link parameters, the reader's state) before any transition."""

    # Both bridges' parameters: the graph's, the link's (BRIDGE_PARAMS), the coil guard's,
    # the start gate's and the rig's T_s and u_max. The link's own (CONFIGURE_PARAMS) are
    # not FIXED: they change while unconfigured.
    TABLE = ParamTable.union(
        GRAPH_PARAMS,
        BRIDGE_PARAMS,
        GUARD_PARAMS,
        GATE_PARAMS,
        PLANT_PARAMS.subset(("control_period", "u_max")),
    )
    FIXED = ("control_period", "command_publisher", "autostart")
    COMMAND_TOPIC = COMMAND  # the topic the bound controller's commands come on
    # False: the reader thread runs the cycle and publishes (the one-axis bridge, as
    # measured in docs/bridge.md). True: under spin_nodes (msbs_graph.process) the reader
    # is a ReaderTicker of the spin loop, so every message the bridge publishes leaves
    # from the spin loop's thread, as msbs_graph.local_bus's in-process hand-off requires
    # (a composed 6-DOF rig run: container.local_delivery); built into another executor
    # (the tests), the reader thread as before.
    HANDOFF = False
    guard: CoilGuard[Any]
    safety: SafetyOutlet
    lock: threading.RLock
    _link: Any
    dt: float
    period_ns: int
    command_in: Any
    held: int  # accepted samples not published (the loop not up, not active)
    loop_errors: int
    foreign: str  # publisher_problem() of the command topic
    _command_pubs: int
    _pubs_checked: float
    _park: Any
    _thread: threading.Thread | None
    gate: Any  # the lockstep start's StartGate
    clock_out: Any  # /clock's outlet (lockstep), else None
    _state_due: tuple[Any, int, int] | None  # the sample whose state is still to go out
    state_out: Any  # the plant state's outlet (each bridge's message type)
    _parked: threading.Event  # the deactivate ramp reached 0 V
    _sent_step: int  # the step the last COMMAND sent answered
    active: bool
    clock_msg: Any

    # ---------------------------------------------------------------- what a bridge provides
    @property
    def link(self) -> Any:
        """The rig link (RuntimeError before the first configure; after a cleanup, the
        closed one, for its counters)."""
        if self._link is None:
            raise RuntimeError(f"{self.get_name()} is unconfigured: no rig link yet")
        return self._link

    def _open_link(self, cfg: LinkConfig, keys: rp.Keys) -> Any:
        """The link of `cfg` with `keys` (OSError if its socket cannot be bound)."""
        raise NotImplementedError

    def _session_up(self, link: Any) -> bool:
        """The handshake is done: bound, the rig's HELLO seen and a sample or status in it."""
        raise NotImplementedError

    def _link_rearm(self) -> bool:
        """Clear the link's latch (its refusal was checked); True if it did."""
        raise NotImplementedError

    def _link_counts(self) -> dict[str, int]:
        """The link's counters, for the final line."""
        raise NotImplementedError

    def _zero_out(self) -> str:
        """Send 0 V (every coil) for the last step; what went out, said."""
        raise NotImplementedError

    def _no_rig(self, link: Any) -> str:
        """Why no handshake came."""
        raise NotImplementedError

    def _reset_counts(self) -> None:
        raise NotImplementedError

    def _park_start(self) -> Any:
        """The voltage(s) the deactivate ramp starts from: the last sent."""
        raise NotImplementedError

    def _coils_text(self, u0: Any) -> str:
        """The coil(s) ramped from `u0`, said."""
        raise NotImplementedError

    def _land(self) -> TransitionCallbackReturn:
        """Stop forwarding and ramp the coil(s) from the last voltage(s) sent to 0 V over
        `safe_ramp` (one factor on every coil, as the guard's ramp), each sample answered
        by the bridge; wait (bounded) until 0 V went out."""
        link = self.link
        with self.lock:
            if not self.active:
                return SUCCESS
            self.active = False
            self._publish_state()
            u0 = self.guard.off if link.estopped else self._park_start()
            driven = bool(np.any(u0))
            self._park = park = Park(u0, self.guard.ramp_steps if driven else 0)
            self._parked.clear()
            last = link.last_sample
            if not driven:  # nothing to ramp: 0 V from here on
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
                self._send(link.last_step, self.guard.off)
            text = (
                f"inactive: ramped {self._coils_text(u0)} to 0 V at rig step "
                f"{link.last_step}; no command is taken"
                if landed
                else f"inactive: no rig sample within {bound:g} s to ramp on: sent 0 V "
                "(the rig's own watchdog lands the model)"
            )
        self.note("lifecycle", "inactive", text, OK if landed else WARN)
        self._diagnose()
        return SUCCESS

    def _send(self, step: int, u: Any) -> None:
        """Send voltage(s) `u` answering `step` through the link, noted (`_sent`)."""
        raise NotImplementedError

    def _link_state(self) -> LinkState:
        """The link's state (WAITING, OK, STALE)."""
        raise NotImplementedError

    def _publish_sample(self, s: Any, sec: int, nsec: int) -> None:
        """Sample `s`'s measurements on the loop's topics, stamped (sec, nsec)."""
        raise NotImplementedError

    def _state_of(self, s: Any, sec: int, nsec: int, in_gap: bool, limited: bool) -> bytes:
        """Sample `s` as the plant state message (its CDR bytes, msbs_graph.wire), stamped
        (sec, nsec); `in_gap` and `limited` are what the rig's status says of the rod and
        the coil current(s) (`_publish_state`)."""
        raise NotImplementedError

    def _publish(self, s: Any) -> None:
        """Sample k -> /clock (lockstep), the measurements (`_publish_sample`), then the
        state.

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
        self._publish_sample(s, sec, nsec)
        self.forwarded += 1
        self._due_step = s.step
        self._state_due = (s, sec, nsec)
        if self.lockstep:
            self._publish_state()

    def _publish_invalid(self, step: int, sec: int, nsec: int) -> None:
        """`step`'s measurements on the loop's topics, every value invalid (NaN,
        valid=false), stamped (sec, nsec)."""
        raise NotImplementedError

    def _publish_marker(self, step: int) -> None:
        """The sample that did not come (the link went stale): `step`'s measurements,
        every value invalid (`_publish_invalid`). The controller answers it too (its safe
        output), so it is the sample whose answer is due."""
        sec, nsec = self._stamp(step)
        self._publish_invalid(step, sec, nsec)
        self._due_step = step
        self.markers += 1

    def _forward(self, msg: Any) -> None:
        """A command to the guard and the rig (under the lock)."""
        raise NotImplementedError

    # ---------------------------------------------------------------- shared state
    def _init_lifecycle(self) -> None:
        """Lifecycle: the link exists from configure to cleanup (kept, closed, after it
        for the final report); `active` lets samples out and commands in."""
        self._link = None
        self.configured = False
        self.active = False
        self._driven = False  # activated on this link: its close sends 0 V
        self._park = None  # deactivated: the ramp to 0 V (Park), then 0 V
        self._parked = threading.Event()
        self.last_transition_error = ""
        self.inactive_commands = 0  # commands that came while not active (dropped)
        self._autostarting = False
        self._loop_checked = 0.0
        self._stop = threading.Event()
        self._thread = None
        self.foreign = ""  # publisher_problem() of the command topic
        self._command_pubs = -1  # command publisher count at the last check (-1: look again)
        self._pubs_checked = 0.0  # steady clock of the last look at the graph
        self._reader: ReaderTicker | None = None  # HANDOFF under spin_nodes

    def _command_inlet(self, msg_type: type) -> Any:
        """The bound controller's commands on COMMAND_TOPIC, to `_on_command`: lockstep the
        graph's reliable, ordered input; real time best effort keeping COMMAND_QUEUE, so a
        second writer's newest command cannot hide the bound controller's from the guard."""
        return self.inlet(
            msg_type,
            self.COMMAND_TOPIC,
            self._on_command,
            None
            if self.lockstep
            else QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=COMMAND_QUEUE,
                reliability=ReliabilityPolicy.BEST_EFFORT,
            ),
        )

    def _reset_common(self) -> None:
        """The counts of one link both bridges keep (from its configure)."""
        self.bad_commands = 0
        self.loop_errors = 0
        self.forwarded = 0  # accepted samples published
        self.held = 0  # accepted and not published: the loop not up (lockstep), not active
        self.markers = 0  # invalid samples published when the link went stale
        self.last_reason = "none"
        self._stale_sent_ns = 0
        self._hello_checked: Any = None  # the rig HELLO _check_hello last saw
        self._state_due = None  # see _publish
        self.bridge_answers = 0  # real time: COMMANDs sent for a late controller (_hold)
        self._due_step = -1  # real time: the newest sample published (its answer is due)
        self._sent_ns = 0  # steady clock of the last COMMAND sent through _sent
        self._sent_step = -1  # the step it answered

    def _bridge_fields(self) -> dict[str, object]:
        """The report's fields both bridges have."""
        return {
            "lifecycle": self.lifecycle_state,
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

    def _publish_state(self) -> None:
        """The state of the last published sample, once (called under the lock): the
        bridge's message (`_state_of`) on `state_out`. The rig's status bits say whether
        the rod is in the gap and the current limited, for either bridge's message (the
        6-DOF rig has one current-limited bit for its ten coils)."""
        due = self._state_due
        if due is None:
            return
        self._state_due = None
        s, sec, nsec = due
        st = s.status
        self.state_out.publish(
            self._state_of(
                s, sec, nsec, not st & rp.ST_OUT_OF_GAP, bool(st & rp.ST_CURRENT_LIMITED)
            )
        )

    @property
    def lifecycle_state(self) -> str:
        """The lifecycle state's label: unconfigured, inactive, active, finalized, or a
        transition's (configuring, ...) while one runs."""
        # rclpy 7.1 has no public accessor for it; its state machine has.
        return str(self._state_machine.current_state[1])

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
            link = self._open_link(cfg, keys)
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
        if self.HANDOFF and self.tickers is not None:
            self._reader = ReaderTicker(self, link, LOCKSTEP_TICK if self.lockstep else self.dt)
            self.tickers.append(self._reader)
            self._thread = None
        else:
            self._thread = threading.Thread(target=self._read, name="rig-reader", daemon=True)
            self._thread.start()
        return SUCCESS

    def _handshake(self, link: Any, timeout: float) -> str:
        """Wait up to `timeout` [s] until the session is bound on both sides (the rig's
        HELLO bound ours, and a SAMPLE or STATUS came in it: the rig sends those only
        once bound too) and its HELLO matches; '' then, else what came instead."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                for s in link.poll():
                    self.held += 1
                    self._watch_status(s)
                self._sync_latch()
                if self._session_up(link):
                    break
            left = deadline - time.monotonic()
            if left <= 0:
                return f"no handshake with the rig within {timeout:g} s: " + self._no_rig(link)
            select.select([link], [], [], min(left, HANDSHAKE_TICK))
        problems = self._hello_problems(link.rig_hello)
        if problems:
            return "the rig's HELLO does not match this bridge: " + "; ".join(problems)
        return ""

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

    def _read(self) -> None:
        """The reader thread: the cycle per wake-up (a datagram, or the tick without one)."""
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
                self._reader_error(exc)

    def _ticked(self, stop: threading.Event) -> None:
        """ReaderTicker's wake-up, on the spin loop: the cycle (errors counted)."""
        try:
            with self.lock:
                if not stop.is_set():
                    self._cycle()
        except Exception as exc:
            if not stop.is_set() and self.context.ok():
                self._reader_error(exc)

    def _reader_error(self, exc: Exception) -> None:
        self.loop_errors += 1
        self.note("reader_error", type(exc).__name__, f"reader error, continuing: {exc!r}", ERROR)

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
            if why is None and self._link_rearm():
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
            fqn(i.node_namespace, i.node_name)
            for i in self.get_publishers_info_by_topic(self.COMMAND_TOPIC)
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
        """/msbs/safety (the bridge's safety topic) on every change of the latch, and every
        SAFETY_REPEAT_S while it stays (called under the lock; the reader calls it every
        cycle)."""
        self._publish_latch(self.safety)

    def _publish_latch(self, outlet: SafetyOutlet) -> None:
        """/msbs/safety on every change of the latch, and every SAFETY_REPEAT_S while it
        stays (called under the lock; the reader calls it every cycle)."""
        link = self._link
        if link is None or not self.configured:  # no link: the guard's latch
            outlet.update(self.guard.estopped, self.guard.estop_reason, self.stamp)
            return
        st = link.last_sample.status if link.last_sample is not None else 0
        outlet.update(
            link.estopped,
            link.estop_reason,
            self.stamp,
            link.rearm_pending,
            bool(st & rp.ST_ESTOP),
            bool(st & rp.ST_LOCAL_ESTOP),
        )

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

    def stop_link(self) -> None:
        """Stop the reader, send 0 V for the last step if the coil was driven on this
        link (activated: never after a configure alone), close the socket (idempotent)."""
        self._stop.set()
        if self._reader is not None:
            self._reader.cancel()  # spin_nodes drops it
            self._reader = None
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
            counts = " ".join(f"{k}={v}" for k, v in self._link_counts().items() if v)
            if self._driven:
                self.get_logger().info(
                    f"{self._zero_out()} on the way out; link counters: {counts}"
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

    # ---------------------------------------------------------------- the reader and the loop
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
                    self._send(s.step, self.guard.off)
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
        if self._link_state() is LinkState.STALE and (self.active or self._park is not None):
            now = time.monotonic_ns()
            if now - self._stale_sent_ns >= self.period_ns:
                self._stale_sent_ns = now
                self._send(link.last_step, self.guard.off)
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
        self._send(g.cmd_k, u)

    def _park_answer(self, step: int) -> None:
        """Deactivated: answer sample `step` with the ramp's next value (0 V once it is
        over). Real time keeps answering 0 V, so the rig's command watchdog neither holds
        a stale voltage nor latches; lockstep stops once 0 V went out (the rig steps on
        with 0 V at each of its lockstep timeouts). Called under the lock."""
        park = self._park
        assert park is not None
        if park.done and self.lockstep:
            return
        self._send(step, park.next())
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

    def _watch_status(self, s: Any) -> None:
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

    def _on_command(self, msg: Any) -> None:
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


class ReaderTicker(Ticker):
    """The rig reader as a Ticker of spin_nodes' loop (RigBridge.HANDOFF): `run_due` waits
    in select() on the link's socket until a datagram comes or the reader's tick is up,
    runs the bridge's cycle then, and asks the loop to go on at once (0 ns left), so the
    loop takes its in-process deliveries (msbs_graph.local_bus.drain: the estimator, the
    controller and the command back to the bridge) and the executor's events (spin_once
    with no wait) between two waits. The loop's one thread is then always in select() on
    the socket, in the cycle, or in those: a datagram is read as it comes, with no thread
    hop (a reader thread ringing the executor over an in-process topic measured 223 us
    p50 from arrival to the callback here, and 35 % of a CPU at 1 kHz). The other
    tickers and services of the process wait at most one tick."""

    __slots__ = ("bridge", "last_ns", "link", "stop", "tick_ns")

    def __init__(self, bridge: RigBridge, link: Any, tick_s: float) -> None:
        super().__init__(tick_s, lambda: None)  # its own run_due: no periodic callback
        self.bridge = bridge
        self.link = link
        self.stop = bridge._stop  # this link's: a later configure makes a new one
        self.tick_ns = self.period_ns
        self.last_ns = time.monotonic_ns()

    def run_due(self, now: int) -> int:
        """Wait for a datagram (at most until the tick), run the cycle; 0: go on now."""
        if not self.active or self.stop.is_set():
            self.active = False
            return self.tick_ns
        wait = max(self.last_ns + self.tick_ns - now, 0)
        try:
            ready = select.select([self.link], [], [], wait * 1e-9)[0]
        except (OSError, ValueError):  # closed under us: the link is going
            self.active = False
            return self.tick_ns
        now = time.monotonic_ns()
        if ready or now - self.last_ns >= self.tick_ns:
            self.last_ns = now
            self.bridge._ticked(self.stop)
        return 0
