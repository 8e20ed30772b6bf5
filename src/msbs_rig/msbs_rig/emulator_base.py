"""The rig side's UDP plumbing, shared by the one-axis and the 6-DOF emulators (no ROS).

`EmulatorBase` is what `RigEmulator` (emulator.py, protocol version 3, one coil) and
`RigEmulator6` (emulator_dof6.py, version 4, ten coils) have in common: the socket and the
host it serves (`address`, `set_host`, commands accepted from that address only), the
session endpoint of the handshake (session.py), the coil's `CoilGuard` whose latch is the
rig's e-stop (`estop`, `press_estop`, the host's ESTOP and REARM flags), the two period
loops (real time at T_s on the steady clock; lockstep: SAMPLE k, wait for the COMMAND
answering k, step), the drop counting of every datagram refused (`RigCounters`, `refused`
by reason) and HELLO and STATUS on their schedules. The differences are the coil count
(1: the guard holds a float; 10: an array of ten voltages, ramped and latched as one) and
the codec (the endpoint class and the command type). What a period does with the plant
(`_send_sample`, `_offer`, `_advance`) is each emulator's own; the one-axis emulator adds
fault injection, the host-gone idle and the round trip through the hooks below
(`_on_raw`, `_emit`, `_flush`, `_wake`, `_host_gone`, `_answered`).
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np

from msbs.runtime.coil_guard import ESTOP, IDLE, CoilGuard, GuardSettings, writer_node
from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig import session as rs
from msbs_rig import udp

__all__ = ["HOST_DATAGRAMS_PER_PERIOD", "HOST_WRITER", "EmulatorBase", "RigCounters"]

# The most datagrams per control period a host sends (command, stale 0 V, e-stop, hello).
HOST_DATAGRAMS_PER_PERIOD = 4
# The writer identity the coil guard binds. Every command the emulator offers it is the
# session's authenticated host (session.py: one peer per handshake, from `host` only),
# so one fixed identity: the guard's own writer check has nothing left to refuse, and
# a host restart (a new session) is the same writer, its latch kept.
HOST_WRITER = "/rig_host#session"
# The counter of each session verdict that refuses a datagram (session.py).
_VERDICT_COUNTER = {
    rs.DUPLICATE: "duplicates",
    rs.OUT_OF_ORDER: "out_of_order",
    rs.OUT_OF_WINDOW: "out_of_window",
    rs.UNBOUND_HELLO: "unbound_hellos",
    rs.OLD_SESSION: "old_sessions",
}


@dataclass
class RigCounters:
    """What the emulated rig counted in one run (`run()` returns them)."""

    samples_sent: int = 0
    datagrams_sent: int = 0  # after fault injection
    commands_accepted: int = 0
    commands_rejected: int = 0  # bad datagram or tag, wrong address or type, future step
    duplicates: int = 0
    out_of_order: int = 0
    out_of_window: int = 0  # sequence number further ahead than the host can have sent
    hellos: int = 0
    unbound_hellos: int = 0  # a host HELLO not echoing this rig's nonce: nothing bound
    old_sessions: int = 0  # a HELLO binding a session of this run that is over: refused
    faults_refused: int = 0  # FAULT from off the machine, badly tagged, stale or replayed
    unsent: int = 0  # samples or statuses not sent: no session yet
    late_commands: int = 0  # lockstep: valid command answering an older step
    held_periods: int = 0  # realtime: a late command held (within command_hold): degraded
    watchdog_trips: int = 0  # realtime: the guard's ramps started; lockstep: into timeouts
    watchdog_periods: int = 0  # periods no command answered in time: the ramp's, or 0 V
    lockstep_timeouts: int = 0
    clamped: int = 0
    overruns: int = 0
    fault_messages: int = 0
    resyncs: int = 0
    send_errors: int = 0
    host_gone: int = 0  # times the host fell silent past host_gone: the rig idled

    def as_dict(self) -> dict[str, int]:
        """Counter name -> value."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _Stepped(Protocol):
    """What the loops read of a plant: its step and its time."""

    @property
    def k(self) -> int: ...
    @property
    def t(self) -> float: ...


class _Config(Protocol):
    """The fields of an emulator's config the base reads (EmulatorConfig, Emulator6Config)."""

    bind: str
    port: int
    host_address: str
    host_port: int
    mode: str
    command_hold: float
    safe_ramp: float
    lockstep_timeout: float
    status_interval: float
    hello_interval: float
    nonce: int | None
    key: bytes | None
    key_file: str | None


class EmulatorBase:
    """An emulated rig's socket, host, session, coil latch and period loops (module doc).

    A subclass builds its model, then calls `__init__` with its config, the control period,
    the coil count and its codec (the endpoint class, the command type), and provides
    `plant`, `_send_sample`, `_offer`, `_advance`, `_hello_limits` and `_summary`.
    """

    FLUSH_NS = 1_000_000
    TAG = "rig"  # the log lines' prefix
    ZERO_TEXT = "0 V"  # what a lockstep timeout applies, as the log says it

    def __init__(
        self,
        config: _Config,
        log: Callable[[str], None] | None,
        control_period: float,
        coils: int,
        endpoint: type[rs.SessionEndpoint[Any, Any]],
        command: type,
    ) -> None:
        cfg = config
        self.log = log or (lambda line: print(line, flush=True))
        self.period_ns = round(control_period * 1e9)
        self.coils = coils
        settings = GuardSettings(
            command_hold=float(cfg.command_hold),
            safe_ramp=float(cfg.safe_ramp),
            command_publisher=writer_node(HOST_WRITER),
            control_period=control_period,
        )
        # The coil: the plant side's core. Its latch is the rig's e-stop latch (`estop`):
        # the host's ESTOP, the rig's own e-stop, the watchdog. Ten coils are one command.
        self.guard: CoilGuard[Any] = (
            CoilGuard(settings) if coils == 1 else CoilGuard(settings, np.zeros(coils))
        )
        self._guard_cmd: Any = None  # the command the guard holds
        self.command_type = command
        self.lockstep = cfg.mode == "lockstep"
        self.keys = rp.Keys(cfg.key if cfg.key is not None else rp.load_key(cfg.key_file))
        self.endpoint = endpoint(
            self.keys,
            rp.ROLE_RIG,
            (command,),
            HOST_DATAGRAMS_PER_PERIOD * 1e9 / self.period_ns,
            cfg.nonce,
            round(cfg.hello_interval * 1e9),
        )
        self.counters = RigCounters()
        self.refused: dict[str, int] = {}  # datagrams refused, by reason
        self.host = udp.resolve(cfg.host_address, cfg.host_port)
        self._stop = threading.Event()
        self._t0 = time.monotonic_ns()
        self.cmd: Any = None  # newest accepted command
        self.step_cmd: Any = None  # lockstep: the command answering step k
        self.local_estop = False  # the rig's own e-stop: cleared only at the rig
        self.last_cmd_step = rp.NO_STEP
        self._app_bits = rp.ST_WATCHDOG  # application bits of the previous period
        self._states: dict[str, str] = {"command": "waiting"}
        self.status_word = 0
        self._next_status = self._t0
        self.host_rx_ns = self._t0  # the last datagram the session's host got through
        self._mode_config = cfg
        self.sock = udp.bind(cfg.bind, cfg.port)

    # -- what a subclass provides -------------------------------------------------------
    @property
    def plant(self) -> _Stepped:
        """The plant the rig steps."""
        raise NotImplementedError

    def _send_sample(self, stamp_ns: int, now: int) -> None:
        raise NotImplementedError

    def _offer(self, cmd: Any, step: int, now: int) -> None:
        raise NotImplementedError

    def _advance(self, timed_out: bool = False) -> None:
        raise NotImplementedError

    def _hello_limits(self) -> tuple[float, float, float, float]:
        """u_max [V], i_max [A], x_lo, x_hi [m]: what the rig's HELLO announces."""
        raise NotImplementedError

    def _banner(self) -> str:
        raise NotImplementedError

    def _summary(self) -> str:
        raise NotImplementedError

    # -- public -----------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The bound (address, port); the real port when `port` was 0."""
        return self.sock.getsockname()

    def set_host(self, address: str, port: int) -> None:
        """Where samples go and the only source commands are accepted from."""
        self.host = udp.resolve(address, port)

    def stop(self) -> None:
        """Ask `run()` to return at the next period (safe from a signal handler or thread)."""
        self._stop.set()

    @property
    def nonce(self) -> int:
        """This rig run's handshake nonce."""
        return self.endpoint.nonce

    @property
    def estop(self) -> bool:
        """The rig's e-stop latch (status `estop`, 0 V on every coil): set by the host's
        ESTOP, the rig's own e-stop or the command watchdog; cleared by the host's REARM."""
        return self.guard.estopped

    def press_estop(self) -> None:
        """The rig's own e-stop (button): 0 V, `local_estop` and `estop` in the status,
        until `release_estop()` here and then a REARM from the host. Signal-safe."""
        self.local_estop = True

    def release_estop(self) -> None:
        """Release the rig's own e-stop; the host latch (`estop`) stays until a REARM."""
        self.local_estop = False

    def close(self) -> None:
        """Close the socket (after `run()` returned)."""
        self.sock.close()

    def run(self, duration: float | None = None, wait_for_host: bool = False) -> RigCounters:
        """Run until stop() or for `duration` seconds of plant time; returns the counters.
        `wait_for_host` (real time): the model is held at its step until the host's first
        command answers it (`_first_period`); lockstep always waits so."""
        steps = None if duration is None else self.plant.k + round(duration * 1e9 / self.period_ns)
        self.log(self._banner())
        now = time.monotonic_ns()
        self._on_start(now)
        self._drain(now)  # a host that is up already: answer its HELLO (binds it at once)
        if self.endpoint.last_hello_ns < self._t0:
            self._send_hello(now)
        try:
            if wait_for_host and not self.lockstep and not self._first_period():
                return self.counters
            (self._run_lockstep if self.lockstep else self._run_realtime)(steps)
        finally:
            self._on_stop()
            self.log(self._summary())
        return self.counters

    # -- hooks (the one-axis emulator's faults, idle and round trip) ---------------------
    def _on_start(self, now: int) -> None:
        """Before the first period."""

    def _on_stop(self) -> None:
        """After the last period, before the summary."""

    def _on_raw(self, data: bytes, src: tuple[str, int], now: int) -> None:
        """A datagram as received (before any receive-side fault)."""
        self._on_datagram(data, src, now)

    def _emit(self, data: bytes, now: int) -> None:
        """A tagged datagram to the host (after any send-side fault)."""
        self._sendto(data)

    def _flush(self, now: int) -> None:
        """Send and handle what fault injection holds back until `now`."""

    def _wake(self, now: int, deadline: int) -> int:
        """When `_pump` must look again at the latest (a held datagram's due time)."""
        return deadline

    def _host_gone(self, now: int, at_zero: bool) -> bool:
        """True when the host has left and the rig should idle (`_idle`)."""
        return False

    def _idle(self, now: int) -> None:
        """Wait for a host (only called when `_host_gone` said so)."""

    def _answered(self, cmd: Any, now: int) -> None:
        """An accepted command answering `cmd.step` (the round trip)."""

    def _faulted(self) -> int:
        """Datagrams fault injection changed (the STATUS field)."""
        return 0

    # -- loops ------------------------------------------------------------------------
    def _first_period(self) -> bool:
        """Real time, waiting for the host: SAMPLE k offered again every period (HELLO and
        STATUS on their schedules, nothing stepped) until the host's first command
        answers it, then that period stepped with it (the HELLO says real time
        throughout); the period clock starts after it. False if stopped first."""
        k = self.plant.k
        self.step_cmd = None
        while not self._stop.is_set():
            now = time.monotonic_ns()
            self._send_sample(now - self._t0, now)
            self._periodic(now)
            if self._pump(now + self.period_ns, lockstep=True):
                self._state("first_command", "in", f"the host's first command answered step {k}")
                self._advance()  # fresh: offered for the period after step k's sample
                return True
        return False

    def _run_realtime(self, steps: int | None) -> None:
        period = self.period_ns
        next_t = time.monotonic_ns()
        while not self._stop.is_set() and (steps is None or self.plant.k < steps):
            self._pump(next_t)
            if self._stop.is_set():
                break
            now = time.monotonic_ns()
            if self._host_gone(now, self.guard.state in (ESTOP, IDLE)):
                self._idle(now)
                next_t = time.monotonic_ns()  # the clock starts again: no overrun
                continue
            if now - next_t > 5 * period:
                self.counters.overruns += 1
                self._state(
                    "timing",
                    "overrun",
                    f"overrun: {(now - next_t) / 1e6:.2f} ms late, clock re-synced",
                )
                next_t = now
            else:
                self._state("timing", "ok", "")
            self._send_sample(now - self._t0, now)
            self._advance()  # the guard's voltage: the commands were offered on arrival
            self._periodic(now)
            next_t += period

    def _run_lockstep(self, steps: int | None) -> None:
        timeout = round(self._mode_config.lockstep_timeout * 1e9)
        while not self._stop.is_set() and (steps is None or self.plant.k < steps):
            k = self.plant.k
            self.step_cmd = None
            now = time.monotonic_ns()
            if self._host_gone(now, self._states.get("lockstep") == "timeout"):
                self._idle(now)  # then SAMPLE k again, to the host that came
                continue
            self._send_sample(k * self.period_ns, now)
            got = self._pump(now + timeout, lockstep=True)
            if self._stop.is_set():
                break
            if not got and self.cmd is None:
                # No host yet: hold the plant and offer the sample again, so the run does
                # not depend on which process started first.
                self._state(
                    "lockstep",
                    "waiting",
                    f"lockstep: waiting for the host at {self.host[0]}:{self.host[1]}",
                )
                self._periodic(time.monotonic_ns())
                continue
            if got:
                self._state("lockstep", "ok", f"lockstep: command for step {k} arrived, running")
                self._offer(self.step_cmd, k, time.monotonic_ns())  # fresh: applied over k
            else:
                self.counters.lockstep_timeouts += 1
                self._state(
                    "lockstep",
                    "timeout",
                    f"lockstep: no command for step {k} within"
                    f" {self._mode_config.lockstep_timeout:g} s, stepping with {self.ZERO_TEXT}",
                )
            self._advance(timed_out=not got)
            self._periodic(time.monotonic_ns())

    def _pump(self, deadline: int, lockstep: bool = False, heard: int | None = None) -> bool:
        """Receive, apply and send due datagrams until `deadline` (or the lockstep command,
        or, with `heard`, a datagram of the host after the one it got through at `heard`)."""
        while True:
            now = time.monotonic_ns()
            self._drain(now)
            self._flush(now)
            if lockstep and self.step_cmd is not None:
                return True
            if heard is not None and self.host_rx_ns != heard:
                return True
            if self._stop.is_set() or now >= deadline:
                return False
            wait = min(max(self._wake(now, deadline) - now, 0), 50_000_000) / 1e9
            select.select([self.sock], [], [], wait)

    # -- receive ----------------------------------------------------------------------
    def _drain(self, now: int) -> None:
        recv = self.sock.recvfrom
        for _ in range(1024):
            try:
                # Into new bytes at once (recvfrom_into a buffer, then a copy, cost more).
                data, src = recv(rp.RECV_BUFFER)
            except BlockingIOError:
                return
            except OSError:
                self.counters.commands_rejected += 1
                return
            self._on_raw(data, src, now)

    def _refuse(self, reason: str, text: str) -> None:
        """A datagram refused for `reason` (counted); a peer this rig cannot serve (another
        protocol version or coil count) is said once, by name."""
        self.counters.commands_rejected += 1
        self.refused[reason] = self.refused.get(reason, 0) + 1
        if reason in ("peer_version", p6.WRONG_COILS):
            self._state("peer", reason, f"refused the host: {text}")

    def _on_datagram(self, data: bytes, src: tuple[str, int], now: int) -> None:
        c = self.counters
        if src != self.host:
            self._refuse("wrong_source", "")
            return
        ep = self.endpoint
        try:
            msg = ep.decode(data)
        except rp.ProtocolError as e:
            self._refuse(p6.DECODE_REASON.get(type(e), "bad_value"), str(e))
            return
        verdict = ep.receive(msg, now)
        if verdict == p6.WRONG_COILS:  # only a version 4 endpoint says so
            self._refuse(p6.WRONG_COILS, getattr(ep, "refusal", ""))
            return
        if verdict is rs.ACCEPTED or verdict is rs.BOUND:
            self.host_rx_ns = now  # the host is there (the host-gone idle)
        if ep.hello_due(now):
            self._send_hello(now)
        if verdict is rs.BOUND:
            c.hellos += 1
            if ep.sessions > 1:
                c.resyncs += 1
                self._state(
                    "host",
                    str(ep.peer),
                    f"host restarted (nonce {ep.peer:#x}): new session, sequence check reset",
                )
            return
        if verdict is not rs.ACCEPTED:
            counter = _VERDICT_COUNTER.get(verdict, "commands_rejected")
            setattr(c, counter, getattr(c, counter) + 1)
            return
        if isinstance(msg, self.command_type):
            self._on_command(msg, now)
        else:
            c.hellos += 1

    def _on_command(self, cmd: Any, now: int) -> None:
        """An accepted COMMAND: its ESTOP and REARM flags on the latch, then offered to the
        guard (real time: due over the period after its sample's) or kept for step k."""
        c = self.counters
        k = self.plant.k
        if cmd.step > k:
            c.commands_rejected += 1
            return
        c.commands_accepted += 1
        guard = self.guard
        if cmd.flags & rp.CMD_ESTOP:
            if not guard.estopped:
                guard.estop("the host's ESTOP")
                self._state(
                    "estop", "latched", f"e-stop latched by host at step {k}: 0 V until re-armed"
                )
        elif cmd.flags & rp.CMD_REARM and guard.estopped:
            if self.local_estop:
                self._state(
                    "estop",
                    "local",
                    f"REARM from the host ignored at step {k}: the rig's own e-stop is pressed",
                )
            else:
                # The host checked its re-arm (the link's rearm refusal) and is answering:
                # no second check here, as before the guard.
                guard.release()
                self._state("estop", "clear", f"e-stop cleared by host at step {k}")
        self.cmd = cmd
        if not self.lockstep:
            # Due over the period after its sample's (one period of transport delay):
            # the answer to k-1 is fresh at period k, one answering older steps is late.
            self._offer(cmd, cmd.step + 1, now)
        self._answered(cmd, now)
        if cmd.step == k:
            # Lockstep applies the first answer: a later one for the same step (a
            # stale host's 0 V) must not make the run depend on timing. Its e-stop
            # flag still latched above.
            if self.step_cmd is None:
                self.step_cmd = cmd
        elif self.lockstep:
            c.late_commands += 1

    # -- send -------------------------------------------------------------------------
    def _tx(self, msg: Any, now: int) -> bool:
        """Tag and send `msg`; False if it needs a session key and the handshake has not
        given one yet."""
        if not isinstance(msg, (rp.Hello, p6.Hello6)) and not self.endpoint.bound:
            self.counters.unsent += 1
            return False
        _, data = self.endpoint.encode_next(msg)
        self._emit(data, now)
        return True

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.host)
            self.counters.datagrams_sent += 1
        except OSError:
            self.counters.send_errors += 1

    def _send_hello(self, now: int) -> None:
        if self.lockstep:
            wd = round(self._mode_config.lockstep_timeout * 1e6)
        else:  # the hold the guard keeps (whole periods); the wire's range starts at 1 us
            wd = max(1, round(self.guard.hold_steps * self.period_ns / 1e3))
        u_max, i_max, x_lo, x_hi = self._hello_limits()
        hello = self.endpoint.hello(
            int(self.lockstep),
            self.period_ns,
            wd,
            u_max,
            i_max,
            x_lo,
            x_hi,
            stamp_ns=now - self._t0,
            now_ns=now,
        )
        self._tx(hello, now)

    def _periodic(self, now: int) -> None:
        """HELLO and STATUS when due."""
        if self.endpoint.hello_due(now):
            self._send_hello(now)
        if now >= self._next_status:
            self._next_status = now + round(self._mode_config.status_interval * 1e9)
            c, w = self.counters, rp.U32
            self._tx(
                rp.Status(
                    self.status_word,
                    c.commands_accepted & w,
                    c.commands_rejected & w,
                    c.duplicates & w,
                    c.out_of_order & w,
                    c.watchdog_trips & w,
                    c.lockstep_timeouts & w,
                    self._faulted() & w,
                    0,
                    now - self._t0,
                ),
                now,
            )

    # -- reporting ----------------------------------------------------------------------
    def _state(self, key: str, value: str, text: str) -> bool:
        """Record a state; log `text` when it changed (the first "ok" quietly). True if
        it changed."""
        if self._states.get(key) == value:
            return False
        first = key not in self._states
        self._states[key] = value
        if text and not (first and value in ("ok", "yes", "clear")):
            self.log(f"[{self.TAG} {self.plant.t:9.4f} s] {text}")
        return True
