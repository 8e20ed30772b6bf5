"""hardware_bridge (node `plant`): the ROS side of a real rig, a drop-in for plant_sim.

It wraps `RigLink` (link.py: the UDP socket, validation, staleness, e-stop and
clamping, all tested without ROS) and maps it onto the graph's topics:
- every accepted SAMPLE k -> /clock (lockstep only, t = k T_s), CoilCurrent k,
  PositionMeasurement k and PlantState k. On a rig the CCD arrives through the bridge,
  so no `ccd_sensor` node runs: the bridge is the only publisher of /msbs/ccd/position;
- every CoilCommand -> a COMMAND answering its sample_index (RigLink clamps to u_max and
  sends 0 V itself while the link is not OK or e-stopped);
- link state, counters and e-stop -> /diagnostics (at once on each change, then 1 Hz);
- `~/estop` and `~/rearm` (std_srvs/Trigger).
The link is authenticated with the pre-shared key in `key_file` (docs/rig-protocol.md).

E-stop chain (docs/bridge.md): the bridge's latch is the one that reaches the coil. It
latches on `~/estop`, on an e-stop the rig reports, on the controller's own e-stop (a
command whose status turns ESTOP) and on an unexpected publisher of the command topic.
While latched every COMMAND is 0 V with ESTOP, which the rig latches and holds; in real
time the bridge answers every sample itself and forwards no controller command (in
lockstep the controller's commands, turned into ESTOP, pace the rig). It publishes the
latch on /msbs/safety
(TRANSIENT_LOCAL), so a controller started later comes up stopped. `~/rearm` is refused
while an input is invalid: the link is not OK, the rig's sample is invalid or reports
its own e-stop, no controller answers, or it reports invalid input.
docs/bridge.md has the field mapping and the behaviour under faults.

Threading: a reader thread blocks in select() on the socket and publishes each sample as
soon as it arrives; the executor thread handles commands, services and diagnostics. One
re-entrant lock serialises every RigLink call. A control-rate rclpy timer would add up
to one period (0.5 ms, the rig's whole budget) of transport delay to every sample and
cost 2000 executor wake-ups a second even when idle; select() wakes on the datagram.
The select() timeout (one control period in real time) is the staleness clock: while
STALE the thread sends 0 V for the last step at that rate. In lockstep the same thread
holds the samples back until the estimator and controller are connected (the rig
re-offers step 0 until the first command), so no node misses step 0.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import select
import socket
import threading
import time

from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from msbs_core.force import ForceLaw, PlantModel
from msbs_core.params import (
    GATE_PARAMS,
    MODEL_PARAMS,
    PLANT_PARAMS,
    ParamError,
    ParamSpec,
    ParamTable,
    Value,
    spec,
)
from msbs_core.topics import BRIDGE_LINKS, CLOCK, COMMAND, CURRENT, POSITION, STATE
from msbs_graph import wire
from msbs_graph.loop_node import ERROR, OK, WARN, LoopNode
from msbs_graph.parameters import GRAPH_PARAMS
from msbs_graph.process import main_for
from msbs_graph.readiness import StartGate
from msbs_graph.safety import SAFETY, SAFETY_REPEAT_S, fqn, publisher_problem, safety_qos
from msbs_interfaces.msg import (
    CoilCommand,
    CoilCurrent,
    PlantState,
    PositionMeasurement,
    SafetyState,
)
from msbs_rig import protocol as rp
from msbs_rig.link import DEFAULT_HOST_PORT, DEFAULT_RIG_PORT, LinkConfig, LinkState, RigLink

__all__ = ["BRIDGE_PARAMS", "AddressSpec", "BridgeNode", "TextSpec", "main"]

# sample_timeout = 0 picks these: the rig waits for the host in lockstep, so there a late
# sample means a slow host, not a lost rig; real time gets the 2 control periods.
AUTO_TIMEOUT_PERIODS = 2
AUTO_TIMEOUT_LOCKSTEP = 0.5  # [s], above the emulator's 0.1 s lockstep timeout
LOCKSTEP_TICK = 0.01  # [s] reader wake-up when no datagram comes, lockstep

# The loop the bridge waits for (lockstep) before it forwards sample 0: the current and
# the position go to the estimator and the controller. Without a ccd_sensor node nobody
# needs /msbs/plant/state, so it is not part of the loop.
LOOP_CHECK_S = 0.02
# A re-arm needs a controller answering: a command from it within this long (steady
# clock). Wall time, not steps: in lockstep a latched bridge answers the rig itself, so
# the rig runs ahead of a controller that is alive and well.
REARM_COMMAND_AGE_S = 0.5


@dataclasses.dataclass(frozen=True)
class AddressSpec(ParamSpec):
    """An IPv4 address or host name, checked by resolving it."""

    def range_text(self) -> str:
        """What the value may be, for error messages and the parameter description."""
        return "an IPv4 address or a resolvable host name"

    def check(self, value: object) -> Value:
        """`value` if it is an IPv4 address or resolves to one, else ParamError."""
        bad = ParamError(f"{self.name}={value!r} is not valid: allowed {self.range_text()}")
        if not isinstance(value, str) or not value.strip():
            raise bad
        try:
            ipaddress.IPv4Address(value)
        except ValueError:
            try:
                socket.getaddrinfo(value, None, socket.AF_INET, socket.SOCK_DGRAM)
            except (OSError, UnicodeError):
                raise bad from None
        return value


def _address(name: str, default: str, description: str) -> AddressSpec:
    return AddressSpec(name, "", description, default)


@dataclasses.dataclass(frozen=True)
class TextSpec(ParamSpec):
    """Any string (a path, a node name): checked where it is used, with its own error."""

    def range_text(self) -> str:
        """What the value may be, for error messages and the parameter description."""
        return "a string"


BRIDGE_PARAMS = ParamTable(
    (
        _address(
            "bind_address",
            "127.0.0.1",
            "address the bridge listens on (loopback by default: a rig needs it set)",
        ),
        spec(
            "bind_port",
            "",
            DEFAULT_HOST_PORT,
            0,
            65535,
            "UDP port the bridge listens on (0: any free port)",
        ),
        _address(
            "rig_address",
            "127.0.0.1",
            "the rig's address: commands go there, and only datagrams from it and "
            "rig_port are accepted",
        ),
        spec("rig_port", "", DEFAULT_RIG_PORT, 1, 65535, "the rig's UDP port"),
        spec(
            "sample_timeout",
            "s",
            0.0,
            0.0,
            10.0,
            "no accepted sample for this long: 0 V out, link stale; 0 = auto: 2 control "
            "periods in real time, 0.5 s in lockstep",
        ),
        spec("hello_interval", "s", 1.0, 0.01, 60.0, "period of the HELLO to the rig"),
        spec(
            "max_batch",
            "",
            256,
            1,
            100000,
            "datagrams read per wake-up, so a flood cannot starve the command path",
        ),
        TextSpec(
            "key_file",
            "",
            f"the pre-shared rig key (64 hex digits, mode 0600; '' = {rp.DEFAULT_KEY_FILE});"
            " make one with `rig_emulator --make-key PATH`",
            "",
        ),
        TextSpec(
            "command_publisher",
            "",
            "the only node allowed to publish the command topic (fully qualified name); "
            "any other publisher latches the e-stop; '' = no check",
            "/controller",
        ),
    )
)
PACK_CURRENT = wire.codec(CoilCurrent).pack
PACK_POSITION = wire.codec(PositionMeasurement).pack
PACK_STATE = wire.codec(PlantState).pack
LINK_PARAMS = ("sample_timeout", "hello_interval", "u_max", "max_batch")


class BridgeNode(LoopNode):
    """The `hardware_bridge` node (`plant`): RigLink on the graph's topics (module doc)."""

    TABLE = ParamTable.union(
        GRAPH_PARAMS,
        BRIDGE_PARAMS,
        GATE_PARAMS,
        PLANT_PARAMS.subset(("control_period", "u_max")),
        MODEL_PARAMS,
    )
    FIXED = (
        "control_period",
        "bind_address",
        "bind_port",
        "rig_address",
        "rig_port",
        "key_file",
        "command_publisher",
    )

    def __init__(self, node_name: str = "plant", **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        v = self.values
        self.dt = float(v["control_period"])
        self.period_ns = round(self.dt * 1e9)
        self.law = ForceLaw(PlantModel.from_values(v))
        self.lock = threading.RLock()
        self.running = not self.lockstep  # lockstep: forward samples once the loop is up
        self.bad_commands = 0
        self.loop_errors = 0
        self.forwarded = 0  # accepted samples published
        self.held = 0  # accepted before the loop was up (lockstep), not published
        self.markers = 0  # invalid samples published when the link went stale
        self.last_reason = "none"
        self._stale_sent_ns = 0
        self._hello_checked: rp.Hello | None = None  # the rig HELLO _check_hello last saw
        self._state_due: tuple[rp.Sample, int, int] | None = None  # see _publish
        self.gate = StartGate(self, str(self.values["wait_for"]), BRIDGE_LINKS)
        self.clock_msg = Clock()
        self.clock_out = self.outlet(Clock, CLOCK) if self.lockstep else None
        self.current_out = self.outlet(CoilCurrent, CURRENT)
        self.position_out = self.outlet(PositionMeasurement, POSITION)
        self.state_out = self.outlet(PlantState, STATE)
        try:
            keys = rp.Keys(rp.load_key(str(v["key_file"])))
        except rp.KeyFileError as exc:
            raise ParamError(f"key_file: {exc}") from None
        # E-stop chain: the latch on /msbs/safety, and what the controller last said.
        self.safety_out = self.create_publisher(SafetyState, SAFETY, safety_qos())
        self._safety: tuple[object, ...] | None = None
        self._safety_sent = 0.0  # steady clock of the last /msbs/safety message
        self.cmd_step = -1  # sample_index of the last command from the controller
        self.cmd_rx_ns = 0  # steady clock at its arrival
        self.cmd_status = -1  # its status (CoilCommand.STATUS_*)
        self.held_commands = 0  # not forwarded: e-stopped
        self.foreign_commands = 0  # not forwarded: an unexpected publisher on the topic
        self.foreign = ""  # publisher_problem() of the command topic
        self._command_pubs = -1  # command publisher count at the last check
        try:
            self.link = RigLink(self._link_config(), keys, on_state=self._on_link_state)
        except OSError as exc:
            raise ParamError(
                f"bind_address:bind_port={v['bind_address']}:{v['bind_port']} "
                f"cannot be bound: {exc.strerror or exc}"
            ) from None
        host, port = self.link.address
        self.get_logger().info(
            f"listening on {host}:{port}, rig {v['rig_address']}:{v['rig_port']}, "
            f"{'lockstep' if self.lockstep else 'real time'}, sample timeout "
            f"{self.link.config.sample_timeout * 1e3:g} ms, u_max {self.link.u_max:g} V"
        )
        self.command_in = self.inlet(CoilCommand, COMMAND, self._on_command)
        self._publish_safety()
        self.estop_srv = self.create_service(Trigger, "~/estop", self._estop)
        self.rearm_srv = self.create_service(Trigger, "~/rearm", self._rearm)
        self._loop_checked = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="rig-reader", daemon=True)
        self._thread.start()

    def _link_config(self) -> LinkConfig:
        v = self.values
        timeout = float(v["sample_timeout"])
        if timeout == 0.0:
            timeout = AUTO_TIMEOUT_LOCKSTEP if self.lockstep else AUTO_TIMEOUT_PERIODS * self.dt
        return LinkConfig(
            bind_address=str(v["bind_address"]),
            bind_port=int(v["bind_port"]),
            rig_address=str(v["rig_address"]),
            rig_port=int(v["rig_port"]),
            sample_timeout=timeout,
            u_max=float(v["u_max"]),
            hello_interval=float(v["hello_interval"]),
            max_batch=int(v["max_batch"]),
            control_period=self.dt,
        )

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
        while not self._stop.is_set():
            try:
                select.select([link], [], [], tick)
                with self.lock:
                    if self._stop.is_set():
                        break
                    self._cycle()
            except Exception as exc:
                if self._stop.is_set() or not self.context.ok():
                    break
                self.loop_errors += 1
                self.note(
                    "reader_error", type(exc).__name__, f"reader error, continuing: {exc!r}", ERROR
                )

    def _cycle(self) -> None:
        link = self.link
        if not self.running:
            self._wait_for_loop()
        samples = link.poll()
        if not samples:
            self._publish_state()  # no command came for it within this wake-up
        for s in samples:
            if self.running:
                self._publish(s)
                if link.estopped and not self.lockstep:
                    # The bridge answers, 0 V and ESTOP, controller or not. (Lockstep: the
                    # controller's commands, sent as ESTOP, pace the rig; without one the
                    # rig times out each step with 0 V, and it holds its latch.)
                    self._sent(link.send_command(s.step, 0.0))
                    self._publish_state()
            else:
                self.held += 1
            self._watch_status(s)
        self._publish_safety()
        if link.state is LinkState.STALE:
            now = time.monotonic_ns()
            if now - self._stale_sent_ns >= self.period_ns:
                self._stale_sent_ns = now
                self._sent(link.send_command(link.last_step, 0.0))
        hello = link.rig_hello
        if hello is not None and hello is not self._hello_checked:
            self._hello_checked = hello
            self._check_hello(hello)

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

    def _check_hello(self, h: rp.Hello) -> None:
        problems = []
        if bool(h.mode == rp.MODE_LOCKSTEP) != self.lockstep:
            problems.append(
                f"rig runs {'lockstep' if h.mode else 'real time'}, the bridge "
                f"{'lockstep' if self.lockstep else 'real time'}"
            )
        if h.control_period_ns != self.period_ns:
            problems.append(
                f"rig period {h.control_period_ns} ns, control_period {self.period_ns} ns"
            )
        text = "; ".join(problems)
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
            if self.running:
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
            try:
                self._forward(msg)
            finally:
                self._publish_state()  # off the round trip: after the command went out

    def _forward(self, msg: CoilCommand) -> None:
        """A command from the controller -> the rig (under the lock)."""
        link = self.link
        self._check_publishers()
        if self.foreign:
            self.foreign_commands += 1
            if not link.estopped:
                link.estop(self.foreign)
                self.note("estop", "latched", f"e-stop latched: {self.foreign}", ERROR)
            self._publish_safety()
            return
        prev, self.cmd_status, self.cmd_step = self.cmd_status, msg.status, msg.sample_index
        self.cmd_rx_ns = time.monotonic_ns()
        if (
            msg.status == CoilCommand.STATUS_ESTOP
            and prev != CoilCommand.STATUS_ESTOP
            and not link.estopped
        ):
            link.estop("the controller's e-stop")
            self.note(
                "estop",
                "latched",
                "e-stop latched by the controller's e-stop: 0 V until /plant/rearm",
                ERROR,
            )
        if link.estopped and not self.lockstep:
            self.held_commands += 1  # the reader answers the samples with ESTOP
            self._publish_safety()
            return
        step = msg.sample_index
        if step >= rp.NO_STEP:
            self.bad_commands += 1
            self.note(
                "bad_command",
                True,
                f"command for step {step} is out of range; sending 0 V for the last step",
                WARN,
            )
            step, voltage = self.link.last_step, 0.0
        else:
            voltage = msg.voltage
        self._sent(self.link.send_command(step, voltage))

    def _sent(self, sent: object) -> None:
        reason = sent.reason  # type: ignore[attr-defined]
        if reason == "nonfinite":
            self.note("nonfinite", True, "non-finite coil voltage commanded: sent 0 V", WARN)
        self.last_reason = reason

    def _estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.lock:
            self.link.estop(reason="~/estop service")
            self.note("estop", "latched", "e-stop latched by ~/estop: 0 V until ~/rearm", ERROR)
            self._publish_safety()
            self._diagnose()
        response.success = True
        response.message = "e-stop latched: 0 V until ~/rearm"
        return response

    def rearm_refusal(self) -> str | None:
        """Why `~/rearm` is refused now (None: allowed): RigLink's reasons (link not OK,
        invalid sample, the rig's own e-stop), then the command path's."""
        link = self.link
        why = link.rearm_refusal()
        if why:
            return why
        self._check_publishers()
        if self.foreign:
            return self.foreign
        if self.cmd_step < 0:
            return "no command from the controller yet: is it running?"
        age = (time.monotonic_ns() - self.cmd_rx_ns) / 1e9
        if age > REARM_COMMAND_AGE_S:
            return (
                f"no command from the controller for {age:.1f} s (last for step "
                f"{self.cmd_step}): is it running?"
            )
        if self.cmd_status in (CoilCommand.STATUS_STALE_INPUT, CoilCommand.STATUS_INVALID_INPUT):
            return "the controller reports stale or invalid input (safe output)"
        return None

    def _rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.lock:
            if not self.link.estopped:
                response.success = True
                response.message = "not e-stopped; nothing to re-arm"
                return response
            why = self.rearm_refusal()
            if why is None and self.link.rearm():
                response.success = True
                response.message = "re-armed: commands pass again once the rig confirms"
                self.note("estop", "clear", response.message)
            else:
                response.success = False
                response.message = (
                    f"re-arm refused: {why}; still e-stopped ({self.link.estop_reason})"
                )
                self.note("rearm_refused", why, response.message, WARN)
            self._publish_safety()
            self._diagnose()
        return response

    # ---------------------------------------------------------------- e-stop chain
    def _check_publishers(self) -> None:
        """Who publishes the command topic, checked when the matched count changes."""
        expected = str(self.values["command_publisher"])
        n = self.command_in.get_publisher_count()  # type: ignore[attr-defined]
        if n == self._command_pubs or not expected:
            return
        names = [
            fqn(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(COMMAND)
        ]
        # Graph and matching can disagree for a moment: look again next time then.
        self._command_pubs = n if len(names) == n else -1
        problem = publisher_problem(names, expected)
        if problem != self.foreign:
            self.note(
                "command_publishers",
                problem,
                problem or f"the command topic is published by {expected} only",
                ERROR if problem else OK,
            )
        self.foreign = problem

    def _publish_safety(self) -> None:
        """/msbs/safety on every change of the latch, and every SAFETY_REPEAT_S while it
        stays (called under the lock; the reader calls it every cycle)."""
        link = self.link
        st = link.last_sample.status if link.last_sample is not None else 0
        state = (
            link.estopped,
            link.rearm_pending,
            bool(st & rp.ST_ESTOP),
            bool(st & rp.ST_LOCAL_ESTOP),
            link.estop_reason,
        )
        now = time.monotonic()
        if state == self._safety and now - self._safety_sent < SAFETY_REPEAT_S:
            return
        self._safety, self._safety_sent = state, now
        msg = SafetyState(
            estopped=state[0],
            rearm_pending=state[1],
            rig_estop=state[2],
            rig_local_estop=state[3],
            reason=state[4],
        )
        msg.header.stamp.sec, msg.header.stamp.nanosec = self.stamp
        msg.header.frame_id = "plant"
        self.safety_out.publish(msg)

    # ---------------------------------------------------------------- parameters
    def apply_params(self, changed: set[str]) -> None:
        """Run-time changes: the force law's model parameters and the link's limits."""
        with self.lock:
            if changed & set(MODEL_PARAMS.names()):
                self.law = ForceLaw(PlantModel.from_values(self.values))
            if changed & set(LINK_PARAMS):
                cfg = self._link_config()
                self.link.reconfigure(
                    cfg.sample_timeout, cfg.hello_interval, cfg.u_max, cfg.max_batch
                )

    def report(self) -> tuple[bytes, str, dict[str, object]]:
        """The 1 Hz diagnostics: level, message and the link's and bridge's fields."""
        with self.lock:
            link = self.link
            fields: dict[str, object] = {
                "mode": "lockstep" if self.lockstep else "real time",
                "running": self.running,
                "sample_timeout_s": link.config.sample_timeout,
                "last_command": self.last_reason,
                "forwarded": self.forwarded,
                "held": self.held,
                "bad_commands": self.bad_commands,
                "stale_markers": self.markers,
                "reader_errors": self.loop_errors,
                "held_commands": self.held_commands,
                "foreign_commands": self.foreign_commands,
                "command_publishers": self.foreign or "ok",
                **link.diagnostics(),
            }
            self._check_publishers()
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
            last = link.last_sample
            if link.estopped:
                return ERROR, f"e-stopped ({link.estop_reason}): 0 V until ~/rearm", fields
            if last is not None and last.status & rp.ST_OUT_OF_GAP:
                return ERROR, "the rod left the coil gap", fields
            if extra:
                return WARN, extra, fields
            if link.state is LinkState.STALE:
                return WARN, "link stale: no valid sample, commanding 0 V", fields
            if link.state is LinkState.WAITING:
                return WARN, f"waiting for the rig at {link.rig[0]}:{link.rig[1]}", fields
            if not self.running:
                return WARN, "waiting for the loop", fields
            if self._states.get("hello"):
                return WARN, f"rig mismatch: {self._states['hello']}", fields
            return OK, "link ok", fields

    # ---------------------------------------------------------------- shutdown
    def stop_link(self) -> None:
        """Stop the reader, send 0 V for the last step, close the socket (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(2.0)
        with self.lock:
            if self.link.sock.fileno() < 0:
                return
            if self.context.ok():
                self._publish_state()
            sent = self.link.send_command(self.link.last_step, 0.0)
            self.get_logger().info(
                f"sent {sent.voltage:g} V for step {self.link.last_step} on the way out; "
                "link counters: "
                + " ".join(f"{k}={v}" for k, v in self.link.counters.as_dict().items() if v)
            )
            self.link.close()

    def close(self) -> None:
        """Stop the link (0 V out), then the node's own close."""
        self.stop_link()
        super().close()

    def destroy_node(self) -> None:
        """Stop the link first: the reader must not publish on destroyed publishers."""
        self.stop_link()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run `hardware_bridge` in its own process; the exit code."""
    return main_for(BridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
