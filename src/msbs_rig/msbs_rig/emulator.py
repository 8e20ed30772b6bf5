"""Rig side of the UDP protocol on top of the core plant model (no ROS needed).

`rig_emulator` stands in for the rig's real-time I/O computer: it samples the CCD and
current sensor models, sends SAMPLE datagrams to the host, applies the newest valid
COMMAND to the coil (zero-order hold) and steps `Plant`. It is as strict as a rig must
be: every datagram authenticated with the pre-shared key and the session of the
handshake (rig_session); no valid command within `watchdog` -> 0 V and the watchdog
bit; |u| <= u_max; an e-stop latches until a REARM; its own (local) e-stop, pressed
with `press_estop()` or SIGUSR1, is cleared only at the rig (`release_estop()`,
SIGUSR2), never by a REARM; commands from any other address are rejected.

Two timing modes:
- realtime: a 2 kHz steady-clock loop. Period k: sample, send SAMPLE k, apply the
  newest valid command (normally the answer to k-1, one period of transport delay, as
  on the rig), step. Late periods are counted as overruns and the clock re-synced.
- lockstep: deterministic. Send SAMPLE k, wait for the COMMAND answering k, apply it
  for period k, step. If it does not come within `lockstep_timeout` (wall clock) the
  period is stepped with 0 V and the watchdog bit, and the timeout is reported.

Fault injection (drop, duplicate, reorder, corrupt, truncate, oversize, delay, silence;
seeded) applies to what the rig sends (tx), what it receives (rx) or both, set from the
command line or at run time by a FAULT datagram (`rig_emulator --inject ...`), which
is accepted from a loopback address only, tagged with the key and freshly stamped.
It prints one line per state change and a summary at exit.
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import math
import random
import select
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace

from msbs_rig import protocol as rp
from msbs_rig import session as rs
from msbs_plant.disturbance import SCENARIOS, make_profile
from msbs_core.params import (DEFAULT_PRESET, DISTURBANCE_PARAMS, PLANT_PARAMS, PRESETS,
                              SENSOR_PARAMS, ParamError, check_preset, parse_assignment)
from msbs_plant.plant import Plant
from msbs_rig.link import DEFAULT_HOST_PORT, DEFAULT_RIG_PORT, HELLO_REPLY_MIN_NS
from msbs_plant.sensors import CcdSensor, CurrentSensor

TABLE = PLANT_PARAMS + SENSOR_PARAMS + DISTURBANCE_PARAMS
MODES = ("realtime", "lockstep")
DIRECTIONS = {"tx": rp.DIR_TX, "rx": rp.DIR_RX, "both": rp.DIR_TX | rp.DIR_RX}
# The most datagrams per control period a host sends (command, stale 0 V, e-stop, hello).
HOST_DATAGRAMS_PER_PERIOD = 4
FAULT_MAX_AGE_NS = 10_000_000_000  # a FAULT stamped more than 10 s off the wall clock: refused


@dataclass(frozen=True)
class FaultConfig:
    """Fault-injection settings; the same fields as the FAULT message."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    truncate: float = 0.0
    oversize: float = 0.0
    delay_ms: float = 0.0
    silence_s: float = 0.0
    seed: int = 1
    direction: int = rp.DIR_TX

    def __post_init__(self) -> None:
        if not 0 <= self.seed <= rp.U32:
            raise ValueError(f"fault seed={self.seed!r} is out of range: allowed [0, 2^32 - 1]")
        try:
            rp.check(self.to_message())
        except rp.BadValue as e:
            raise ValueError(str(e).removeprefix("FAULT: ")) from None

    def to_message(self, seq: int = 0, stamp_ns: int = 0) -> rp.Fault:
        return rp.Fault(self.drop, self.duplicate, self.reorder, self.corrupt, self.truncate,
                        self.oversize, self.delay_ms, self.silence_s, self.seed, self.direction,
                        seq, stamp_ns)

    @classmethod
    def from_message(cls, m: rp.Fault) -> FaultConfig:
        return cls(*m[:10])

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) for f in fields(self)[:8])

    def describe(self) -> str:
        if not self.active:
            return "none"
        on = [f"{f.name}={getattr(self, f.name):g}" for f in fields(self)[:8]
              if getattr(self, f.name)]
        dirs = [k for k, v in DIRECTIONS.items() if v == self.direction]
        return " ".join(on) + f" seed={self.seed} ({dirs[0]})"


class FaultInjector:
    """Turns one outgoing (or incoming) datagram into zero or more (due_ns, bytes).

    The random draws come from `seed`, so the same traffic gets the same faults. A
    reordered datagram is held back and released right after the next one, or after
    MAX_HOLD_NS if no next one comes.
    """

    MAX_HOLD_NS = 10_000_000

    def __init__(self, cfg: FaultConfig, now_ns: int, silence_from_ns: int | None = None) -> None:
        self.faulted = 0
        self.flushed = 0  # reordered datagrams released late but not overtaken
        self.held: tuple[int, list[tuple[int, bytes]]] | None = None
        self.configure(cfg, now_ns, silence_from_ns)

    def configure(self, cfg: FaultConfig, now_ns: int, silence_from_ns: int | None = None) -> None:
        self.cfg = cfg
        self.rng = random.Random(cfg.seed)
        self.delay_ns = round(cfg.delay_ms * 1e6)
        start = now_ns if silence_from_ns is None else silence_from_ns
        self.silence_from = start
        self.silence_until = start + round(cfg.silence_s * 1e9)

    def silent(self, now_ns: int) -> bool:
        return self.silence_from <= now_ns < self.silence_until

    def process(self, data: bytes, now_ns: int) -> list[tuple[int, bytes]]:
        cfg = self.cfg
        if self.silent(now_ns):
            self.faulted += 1
            return []
        r = self.rng.random
        if cfg.drop and r() < cfg.drop:
            self.faulted += 1
            return []
        altered = False
        if cfg.corrupt and r() < cfg.corrupt:
            buf = bytearray(data)
            for _ in range(self.rng.randint(1, 3)):
                buf[self.rng.randrange(len(buf))] ^= self.rng.randint(1, 255)
            data, altered = bytes(buf), True
        if cfg.truncate and r() < cfg.truncate:
            data, altered = data[: self.rng.randrange(len(data))], True
        if cfg.oversize and r() < cfg.oversize:
            data, altered = data + self.rng.randbytes(self.rng.randint(1, 64)), True
        copies = 1
        if cfg.duplicate and r() < cfg.duplicate:
            copies, altered = 2, True
        out = [(now_ns + self.delay_ns, data)] * copies
        if cfg.reorder and self.held is None and r() < cfg.reorder:
            self.held = (now_ns, out)
            self.faulted += 1
            return []
        if altered:
            self.faulted += 1
        if self.held is not None:
            out = out + [(now_ns + self.delay_ns, d) for _, d in self.held[1]]
            self.held = None
        return out

    def flush(self, now_ns: int) -> list[tuple[int, bytes]]:
        """Release a held datagram that waited MAX_HOLD_NS for a successor."""
        if self.held is not None and now_ns - self.held[0] >= self.MAX_HOLD_NS:
            out = [(now_ns + self.delay_ns, d) for _, d in self.held[1]]
            self.held = None
            self.flushed += 1
            return out
        return []


@dataclass
class RigCounters:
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
    watchdog_trips: int = 0  # transitions into the watchdog state
    watchdog_periods: int = 0  # periods stepped with 0 V for lack of a command
    lockstep_timeouts: int = 0
    clamped: int = 0
    overruns: int = 0
    fault_messages: int = 0
    resyncs: int = 0
    send_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class EmulatorConfig:
    preset: str = DEFAULT_PRESET
    scenario: str | None = None
    overrides: dict[str, object] = field(default_factory=dict)
    bind: str = "127.0.0.1"
    port: int = DEFAULT_RIG_PORT  # 0: any free port (tests)
    host_address: str = "127.0.0.1"
    host_port: int = DEFAULT_HOST_PORT
    mode: str = "realtime"
    watchdog: float | None = None  # [s], None: 2 control periods
    lockstep_timeout: float = 0.1  # [s] wall clock
    faults: FaultConfig = field(default_factory=FaultConfig)
    silence_at: float = 0.0  # [s] after start, for faults.silence_s
    status_interval: float = 0.1  # [s]
    hello_interval: float = 1.0  # [s]
    nonce: int | None = None
    key: bytes | None = field(default=None, repr=False)  # else read from key_file
    key_file: str | None = None  # None or "": rp.DEFAULT_KEY_FILE

    def params(self) -> dict[str, object]:
        """Preset defaults, then the scenario, then the overrides, all validated."""
        check_preset(self.preset)
        merged: dict[str, object] = {}
        if self.scenario is not None:
            if self.scenario not in SCENARIOS:
                raise ParamError(f"scenario={self.scenario!r} is unknown: allowed one of "
                                 + ", ".join(SCENARIOS))
            merged.update(SCENARIOS[self.scenario])
        merged.update(self.overrides)
        return TABLE.resolve(self.preset, merged)  # type: ignore[return-value]

    def check(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode={self.mode!r} is unknown: allowed one of {', '.join(MODES)}")
        for name, lo, hi in (("watchdog", 1e-4, 10.0), ("lockstep_timeout", 1e-3, 600.0),
                             ("silence_at", 0.0, 1e6), ("status_interval", 1e-3, 60.0),
                             ("hello_interval", 1e-3, 60.0)):
            v = getattr(self, name)
            if v is None and name == "watchdog":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name}={v!r} is out of range: allowed [{lo:g}, {hi:g}] s")
        for name in ("port", "host_port"):
            v = getattr(self, name)
            if not 0 <= v <= 65535:
                raise ValueError(f"{name}={v!r} is out of range: allowed [0, 65535]")


def _resolve(address: str, port: int) -> tuple[str, int]:
    info = socket.getaddrinfo(address, port, socket.AF_INET, socket.SOCK_DGRAM)
    return str(info[0][4][0]), port


class RigEmulator:
    """The emulated rig. `run()` blocks (run it in a thread in tests); `stop()` ends it."""

    def __init__(self, config: EmulatorConfig | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        self.config = cfg = config or EmulatorConfig()
        cfg.check()
        self.p = p = cfg.params()
        self.log = log or (lambda line: print(line, flush=True))
        self.plant = Plant(p)
        self.ccd = CcdSensor(p)
        self.current_sensor = CurrentSensor(p)
        self.profile = make_profile(p)
        self.period_ns = round(float(p["control_period"]) * 1e9)  # type: ignore[arg-type]
        wd = cfg.watchdog if cfg.watchdog is not None else 2 * float(p["control_period"])  # type: ignore[arg-type]
        self.watchdog_ns = round(wd * 1e9)
        self.lockstep = cfg.mode == "lockstep"
        self.keys = rp.Keys(cfg.key if cfg.key is not None else rp.load_key(cfg.key_file))
        self.endpoint = rs.Endpoint(self.keys, rp.ROLE_RIG, (rp.Command,),
                                    HOST_DATAGRAMS_PER_PERIOD * 1e9 / self.period_ns, cfg.nonce)
        self.counters = RigCounters()
        self.host = _resolve(cfg.host_address, cfg.host_port)
        self._stop = threading.Event()
        self._last_hello = -HELLO_REPLY_MIN_NS
        self._fault_stamp = 0  # wall-clock stamp of the last accepted FAULT
        self._tx_seq = 0
        self._tx_pending: list[tuple[int, int, bytes]] = []
        self._rx_pending: list[tuple[int, int, bytes, tuple[str, int]]] = []
        self._order = 0
        self._buf = bytearray(rp.RECV_BUFFER)
        self._t0 = time.monotonic_ns()
        now = self._t0
        self.tx_faults = FaultInjector(FaultConfig(), now)
        self.rx_faults = FaultInjector(FaultConfig(), now)
        self._set_faults(cfg.faults, now, now + round(cfg.silence_at * 1e9), announce=False)
        self.cmd: rp.Command | None = None  # newest accepted command
        self.cmd_rx_ns = 0
        self.step_cmd: rp.Command | None = None  # lockstep: the command answering step k
        self.estop = False  # latched by the host's ESTOP, cleared by its REARM
        self.local_estop = False  # the rig's own e-stop: cleared only at the rig
        self.last_voltage = 0.0
        self.last_cmd_step = rp.NO_STEP
        self._app_bits = rp.ST_WATCHDOG  # application bits of the previous period
        self._states: dict[str, str] = {"command": "waiting"}
        self._log_window: dict[str, tuple[int, int]] = {}
        self._held_log: dict[str, tuple[int, str]] = {}
        self.status_word = 0
        self._measured: tuple[int, float, bool, float, bool] = (-1, 0.0, False, 0.0, False)
        self._next_status = now
        self._next_hello = now
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            self.sock.bind(_resolve(cfg.bind, cfg.port))
        except OSError:
            self.sock.close()
            raise

    # -- public -----------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def set_host(self, address: str, port: int) -> None:
        """Where samples go and the only source commands are accepted from."""
        self.host = _resolve(address, port)

    def stop(self) -> None:
        """Ask `run()` to return at the next period (safe from a signal handler or thread)."""
        self._stop.set()

    @property
    def nonce(self) -> int:
        return self.endpoint.nonce

    def press_estop(self) -> None:
        """The rig's own e-stop (button): 0 V, `local_estop` and `estop` in the status,
        until `release_estop()` here and then a REARM from the host. Signal-safe."""
        self.local_estop = True

    def release_estop(self) -> None:
        """Release the rig's own e-stop; the host latch (`estop`) stays until a REARM."""
        self.local_estop = False

    def close(self) -> None:
        self.sock.close()

    @property
    def faults_active(self) -> bool:
        now = time.monotonic_ns()
        return (self.tx_faults.cfg.active or self.rx_faults.cfg.active
                or self.tx_faults.silent(now) or self.rx_faults.silent(now))

    def run(self, duration: float | None = None) -> RigCounters:
        """Run until stop() or for `duration` seconds of plant time; returns the counters."""
        steps = None if duration is None else self.plant.k + round(duration * 1e9 / self.period_ns)
        cfg = self.config
        me, host = self.address, self.host
        self.log(f"[rig] {cfg.mode} mode, preset {cfg.preset}, scenario {cfg.scenario or 'none'},"
                 f" listening on {me[0]}:{me[1]}, host {host[0]}:{host[1]},"
                 + (f" lockstep timeout {cfg.lockstep_timeout:g} s" if self.lockstep
                    else f" watchdog {self.watchdog_ns / 1e6:g} ms"))
        if self.tx_faults.cfg.active or self.rx_faults.cfg.active:
            self.log(f"[rig] faults: {self._faults_text()}")
        now = time.monotonic_ns()
        if cfg.faults.silence_s:  # the configured silence counts from the start of the run
            self._set_faults(cfg.faults, now, now + round(cfg.silence_at * 1e9), announce=False)
        self._drain(now)  # a host that is up already: answer its HELLO (binds it at once)
        if self._last_hello < self._t0:
            self._send_hello(now)
        try:
            if self.lockstep:
                self._run_lockstep(steps)
            else:
                self._run_realtime(steps)
        finally:
            self._flush_tx(time.monotonic_ns() + 10 * self.FLUSH_NS)
            self._flush_log(time.monotonic_ns() + self.LOG_HOLD_NS)
            c = self.counters
            self.log(f"[rig] stopped at step {self.plant.k} (t={self.plant.t:.4f} s): "
                     + " ".join(f"{k}={v}" for k, v in c.as_dict().items() if v))
        return self.counters

    FLUSH_NS = 1_000_000

    # -- loops ------------------------------------------------------------------------
    def _run_realtime(self, steps: int | None) -> None:
        period = self.period_ns
        next_t = time.monotonic_ns()
        while not self._stop.is_set() and (steps is None or self.plant.k < steps):
            self._pump(next_t)
            if self._stop.is_set():
                break
            now = time.monotonic_ns()
            if now - next_t > 5 * period:
                self.counters.overruns += 1
                self._state("timing", "overrun", f"overrun: {(now - next_t) / 1e6:.2f} ms late,"
                            " clock re-synced")
                next_t = now
            else:
                self._state("timing", "ok", "")
            self._send_sample(now - self._t0, now)
            cmd = self.cmd
            fresh = cmd is not None and now - self.cmd_rx_ns <= self.watchdog_ns
            self._advance(cmd if fresh else None)
            self._periodic(now)
            next_t += period

    def _run_lockstep(self, steps: int | None) -> None:
        timeout = round(self.config.lockstep_timeout * 1e9)
        while not self._stop.is_set() and (steps is None or self.plant.k < steps):
            k = self.plant.k
            self.step_cmd = None
            now = time.monotonic_ns()
            self._send_sample(k * self.period_ns, now)
            got = self._pump(now + timeout, lockstep=True)
            if self._stop.is_set():
                break
            if not got and self.cmd is None:
                # No host yet: hold the plant and offer the sample again, so the run does
                # not depend on which process started first.
                self._state("lockstep", "waiting", f"lockstep: waiting for the host at"
                            f" {self.host[0]}:{self.host[1]}")
                self._periodic(time.monotonic_ns())
                continue
            if got:
                self._state("lockstep", "ok", f"lockstep: command for step {k} arrived, running")
            else:
                self.counters.lockstep_timeouts += 1
                self._state("lockstep", "timeout",
                            f"lockstep: no command for step {k} within"
                            f" {self.config.lockstep_timeout:g} s, stepping with 0 V")
            self._advance(self.step_cmd if got else None)
            self._periodic(time.monotonic_ns())

    def _pump(self, deadline: int, lockstep: bool = False) -> bool:
        """Receive, apply and send due datagrams until `deadline` (or the lockstep command)."""
        sock = self.sock
        while True:
            now = time.monotonic_ns()
            self._drain(now)
            self._flush_rx(now)
            self._flush_tx(now)
            if lockstep and self.step_cmd is not None:
                return True
            if self._stop.is_set() or now >= deadline:
                return False
            wake = deadline
            if self._tx_pending:
                wake = min(wake, self._tx_pending[0][0])
            if self._rx_pending:
                wake = min(wake, self._rx_pending[0][0])
            if self.tx_faults.held is not None or self.rx_faults.held is not None:
                wake = min(wake, now + self.FLUSH_NS)
            wait = min(max(wake - now, 0), 50_000_000) / 1e9
            select.select([sock], [], [], wait)

    # -- receive ----------------------------------------------------------------------
    def _drain(self, now: int) -> None:
        buf = self._buf
        for _ in range(1024):
            try:
                n, src = self.sock.recvfrom_into(buf)
            except BlockingIOError:
                return
            except OSError:
                self.counters.commands_rejected += 1
                return
            data = bytes(buf[:n])
            if n >= rp.MIN_SIZE and data[5] == rp.FAULT:
                self._on_fault_datagram(data, src, now)
            elif self._injecting(self.rx_faults, now):
                for due, d in self.rx_faults.process(data, now):
                    self._order += 1
                    heapq.heappush(self._rx_pending, (due, self._order, d, src))
            else:
                self._on_datagram(data, src, now)

    def _flush_rx(self, now: int) -> None:
        for due, d in self.rx_faults.flush(now):
            self._order += 1
            heapq.heappush(self._rx_pending, (due, self._order, d, self.host))
        pending = self._rx_pending
        while pending and pending[0][0] <= now:
            _, _, data, src = heapq.heappop(pending)
            self._on_datagram(data, src, now)

    def _on_fault_datagram(self, data: bytes, src: tuple[str, int], now: int) -> None:
        """A FAULT: from this machine only, tagged with the key, stamped within
        FAULT_MAX_AGE_NS of the wall clock and newer than the last one (no replay)."""
        def refuse(why: str) -> None:
            self.counters.faults_refused += 1
            self._state("fault_rx", why, f"refused FAULT datagram from {src[0]}:{src[1]}: {why}")

        try:
            loopback = ipaddress.ip_address(src[0]).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            refuse("not from a loopback address")
            return
        try:
            msg = rp.decode(data, self.keys)
        except rp.ProtocolError as e:
            refuse(str(e))
            return
        wall = time.time_ns()
        if abs(wall - msg.stamp_ns) > FAULT_MAX_AGE_NS or msg.stamp_ns <= self._fault_stamp:
            refuse("stale or replayed (stamp not new and within 10 s of this clock)")
            return
        self._fault_stamp = msg.stamp_ns
        self.counters.fault_messages += 1
        self._set_faults(FaultConfig.from_message(msg), now, None, announce=True)  # type: ignore[arg-type]

    def _on_datagram(self, data: bytes, src: tuple[str, int], now: int) -> None:
        c = self.counters
        if src != self.host:
            c.commands_rejected += 1
            return
        ep = self.endpoint
        try:
            msg = ep.decode(data)
        except rp.ProtocolError:
            c.commands_rejected += 1
            return
        verdict = ep.receive(msg, now)
        if ep.reply_due and now - self._last_hello >= HELLO_REPLY_MIN_NS:
            self._send_hello(now)
        if verdict is rs.BOUND:
            c.hellos += 1
            if ep.sessions > 1:
                c.resyncs += 1
                self._state("host", str(ep.peer), f"host restarted (nonce {ep.peer:#x}): "
                            "new session, sequence check reset")
            return
        if verdict is not rs.ACCEPTED:
            counter = {rs.DUPLICATE: "duplicates", rs.OUT_OF_ORDER: "out_of_order",
                       rs.OUT_OF_WINDOW: "out_of_window", rs.UNBOUND_HELLO: "unbound_hellos",
                       rs.OLD_SESSION: "old_sessions"}.get(verdict, "commands_rejected")
            setattr(c, counter, getattr(c, counter) + 1)
            return
        if not isinstance(msg, rp.Command):
            c.hellos += 1
            return
        cmd = msg
        k = self.plant.k
        if cmd.step > k:
            c.commands_rejected += 1
            return
        c.commands_accepted += 1
        if cmd.flags & rp.CMD_ESTOP:
            if not self.estop:
                self.estop = True
                self._state("estop", "latched",
                            f"e-stop latched by host at step {k}: 0 V until re-armed")
        elif cmd.flags & rp.CMD_REARM and self.estop:
            if self.local_estop:
                self._state("estop", "local", f"REARM from the host ignored at step {k}: "
                            "the rig's own e-stop is pressed")
            else:
                self.estop = False
                self._state("estop", "clear", f"e-stop cleared by host at step {k}")
        self.cmd = cmd
        self.cmd_rx_ns = now
        if cmd.step == k:
            # Lockstep applies the first answer: a later one for the same step (a
            # stale host's 0 V) must not make the run depend on timing. Its e-stop
            # flag still latched above.
            if self.step_cmd is None:
                self.step_cmd = cmd
        elif self.lockstep:
            c.late_commands += 1

    # -- send -------------------------------------------------------------------------
    def _tx(self, msg: rp.Message, now: int) -> bool:
        """Tag and send `msg` (through the fault injector); False if it needs a session
        key and the handshake has not given one yet."""
        if not isinstance(msg, rp.Hello) and not self.endpoint.bound:
            self.counters.unsent += 1
            return False
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & rp.U32
        data = self.endpoint.encode(msg._replace(seq=seq))
        inj = self.tx_faults
        if not self._injecting(inj, now):
            self._sendto(data)
            return True
        for due, d in inj.process(data, now):
            if due <= now:
                self._sendto(d)
            else:
                self._order += 1
                heapq.heappush(self._tx_pending, (due, self._order, d))
        return True

    @staticmethod
    def _injecting(inj: FaultInjector, now: int) -> bool:
        return inj.cfg.active or inj.held is not None or inj.silent(now)

    def _flush_tx(self, now: int) -> None:
        for due, d in self.tx_faults.flush(now):
            self._order += 1
            heapq.heappush(self._tx_pending, (due, self._order, d))
        pending = self._tx_pending
        while pending and pending[0][0] <= now:
            self._sendto(heapq.heappop(pending)[2])

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.host)
            self.counters.datagrams_sent += 1
        except OSError:
            self.counters.send_errors += 1

    def _send_sample(self, stamp_ns: int, now: int) -> None:
        plant = self.plant
        if self._measured[0] != plant.k:
            # One measurement per step: a lockstep resend repeats it, so the noise
            # sequence (and the run) does not depend on when the host came up.
            self._measured = (plant.k, *self.ccd.sample(plant.x),
                              *self.current_sensor.sample(plant.i))
        _, y, y_ok, i, i_ok = self._measured
        status = self._app_bits
        if not y_ok:
            status |= rp.ST_CCD_INVALID
        if not i_ok:
            status |= rp.ST_CURRENT_INVALID
        if self.local_estop:
            status |= rp.ST_LOCAL_ESTOP
            if not self.estop:
                self.estop = True
                self._state("estop", "pressed", f"local e-stop pressed at step {plant.k}: 0 V "
                            "until released here and re-armed by the host")
        elif self._states.get("estop") == "pressed":
            self._state("estop", "released", f"local e-stop released at step {plant.k}: "
                        "0 V until the host re-arms")
        if self.estop:
            status |= rp.ST_ESTOP
        if plant.current_limited:
            status |= rp.ST_CURRENT_LIMITED
        if not plant.in_gap:
            status |= rp.ST_OUT_OF_GAP
        if self.faults_active:
            status |= rp.ST_FAULT_INJECTION
        self.status_word = status
        if self._tx(rp.Sample(plant.k, y if y_ok else 0.0, i if i_ok else 0.0,
                              self.last_voltage, self.last_cmd_step, status, 0, stamp_ns), now):
            self.counters.samples_sent += 1

    def _send_hello(self, now: int) -> None:
        self._next_hello = now + round(self.config.hello_interval * 1e9)
        self._last_hello = now
        p = self.plant
        wd = self.config.lockstep_timeout * 1e6 if self.lockstep else self.watchdog_ns / 1e3
        self._tx(self.endpoint.hello(int(self.lockstep), self.period_ns, round(wd), p.u_max,
                                     p.i_max, p.x_lo, p.x_hi, stamp_ns=now - self._t0), now)

    def _periodic(self, now: int) -> None:
        if self._held_log:
            self._flush_log(now)
        if now >= self._next_hello or (self.endpoint.reply_due
                                       and now - self._last_hello >= HELLO_REPLY_MIN_NS):
            self._send_hello(now)
        if now >= self._next_status:
            self._next_status = now + round(self.config.status_interval * 1e9)
            c = self.counters
            w = rp.U32
            self._tx(rp.Status(self.status_word, c.commands_accepted & w,
                               c.commands_rejected & w, c.duplicates & w, c.out_of_order & w,
                               c.watchdog_trips & w, c.lockstep_timeouts & w,
                               (self.tx_faults.faulted + self.rx_faults.faulted) & w, 0,
                               now - self._t0), now)
        for name, inj in (("tx", self.tx_faults), ("rx", self.rx_faults)):
            if inj.silent(now):
                self._state(f"silence_{name}", "on",
                            f"silence ({name}) for {inj.cfg.silence_s:g} s")
            elif self._states.get(f"silence_{name}") == "on":
                self._state(f"silence_{name}", "off", f"silence ({name}) over")

    # -- plant ------------------------------------------------------------------------
    def _advance(self, cmd: rp.Command | None) -> None:
        """Apply `cmd` (None: watchdog) for one period and step the plant."""
        plant = self.plant
        bits = 0
        v = 0.0
        if cmd is None:
            bits |= rp.ST_WATCHDOG
            self.counters.watchdog_periods += 1
            if self._states["command"] == "ok":
                self.counters.watchdog_trips += 1
                self._state("command", "watchdog",
                            "watchdog: no valid command in time, applying 0 V")
        else:
            self._state("command", "ok", f"commands arriving from {self.host[0]}:{self.host[1]}")
            if not cmd.flags & rp.CMD_ENABLE:
                bits |= rp.ST_DISARMED
                self._state("armed", "no", "disarmed: host sends commands without ENABLE, 0 V")
            else:
                self._state("armed", "yes", "armed")
                if not self.estop and not self.local_estop:
                    v = cmd.voltage
                    um = plant.u_max
                    if v > um or v < -um:
                        v = um if v > 0 else -um
                        bits |= rp.ST_VOLTAGE_LIMITED
                        self.counters.clamped += 1
        f_d = self.profile(plant.t)
        plant.step(v, f_d)
        if not plant.in_gap:
            self._state("gap", "out", f"rod left the gap at step {plant.k}, x={plant.x:.4f} m")
        self._app_bits = bits
        self.last_voltage = plant.u
        self.last_cmd_step = cmd.step if cmd is not None else rp.NO_STEP

    # -- reporting ----------------------------------------------------------------------
    LOG_HOLD_NS = 1_000_000_000
    LOG_BURST = 4

    def _state(self, key: str, value: str, text: str) -> bool:
        """Record a state; print `text` when it changed. True if it changed.

        A state that flaps (the watchdog on a loaded machine) prints at most LOG_BURST
        lines per second per key; the rest are counted and the latest is printed with
        the count when the second is over.
        """
        if self._states.get(key) == value:
            return False
        first = key not in self._states
        self._states[key] = value
        if not text or (first and value in ("ok", "yes", "clear")):
            return True
        now = time.monotonic_ns()
        start, count = self._log_window.get(key, (now, 0))
        if now - start >= self.LOG_HOLD_NS:
            self._flush_log(now)
            start, count = now, 0
        if count < self.LOG_BURST:
            self.log(f"[rig {self.plant.t:9.4f} s] {text}")
        else:
            n = self._held_log.get(key, (0, ""))[0]
            self._held_log[key] = (n + 1, text)
        self._log_window[key] = (start, count + 1)
        return True

    def _flush_log(self, now: int) -> None:
        for key, (n, text) in list(self._held_log.items()):
            if now - self._log_window[key][0] >= self.LOG_HOLD_NS:
                del self._held_log[key]
                self.log(f"[rig {self.plant.t:9.4f} s] {text} (latest of {n} more changes"
                         " in the last second)")

    def _faults_text(self) -> str:
        parts = []
        if self.tx_faults.cfg.active:
            parts.append("tx " + self.tx_faults.cfg.describe())
        if self.rx_faults.cfg.active:
            parts.append("rx " + self.rx_faults.cfg.describe())
        return "; ".join(parts) or "none"

    def _set_faults(self, cfg: FaultConfig, now: int, silence_from: int | None,
                    announce: bool) -> None:
        off = FaultConfig()
        self.tx_faults.configure(cfg if cfg.direction & rp.DIR_TX else off, now, silence_from)
        rx = cfg if cfg.direction & rp.DIR_RX else off
        self.rx_faults.configure(replace(rx, seed=(rx.seed + 1) & rp.U32), now, silence_from)
        if announce:
            self.log(f"[rig {self.plant.t:9.4f} s] faults set: {self._faults_text()}")


# -- command line -------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rig_emulator",
        description="Emulated MSBS rig: the rig side of the UDP protocol (docs/rig-protocol.md) on "
                    "the core plant model. Prints one line per state change.")
    ap.add_argument("--preset", default=DEFAULT_PRESET, choices=PRESETS, help="parameter preset")
    ap.add_argument("--scenario", choices=list(SCENARIOS), help="disturbance scenario")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a plant, sensor or disturbance parameter (repeatable)")
    ap.add_argument("--bind", default="127.0.0.1", help="address to listen on (default loopback)")
    ap.add_argument("--port", type=int, default=DEFAULT_RIG_PORT, help="UDP port to listen on")
    ap.add_argument("--host-address", default="127.0.0.1", help="where the host (bridge) listens")
    ap.add_argument("--host-port", type=int, default=DEFAULT_HOST_PORT)
    ap.add_argument("--mode", choices=MODES, default="realtime")
    ap.add_argument("--watchdog", type=float,
                    help="command watchdog [s] (default 2 control periods)")
    ap.add_argument("--lockstep-timeout", type=float, default=0.1, help="[s] wall clock")
    ap.add_argument("--duration", type=float, help="run for this much plant time [s], then exit")
    g = ap.add_argument_group("fault injection (also at run time with --inject)")
    for name in ("drop", "duplicate", "reorder", "corrupt", "truncate", "oversize"):
        g.add_argument(f"--{name}", type=float, default=0.0, metavar="P",
                       help=f"probability to {name} a datagram")
    g.add_argument("--delay", type=float, default=0.0, metavar="MS", help="delay every datagram")
    g.add_argument("--silence", type=float, default=0.0, metavar="S", help="send nothing for S s")
    g.add_argument("--silence-at", type=float, default=0.0, metavar="T",
                   help="start the silence T s after start (with --inject: on arrival)")
    g.add_argument("--fault-seed", type=int, default=1)
    g.add_argument("--fault-direction", choices=list(DIRECTIONS), default="tx",
                   help="tx: what the rig sends, rx: what it receives")
    g.add_argument("--inject", action="store_true",
                   help="send these fault settings to the emulator at --bind:--port and exit "
                        "(it takes them from a loopback address only, tagged with the key)")
    k = ap.add_argument_group("key (docs/rig-protocol.md, \"The key\")")
    k.add_argument("--key-file", default="", metavar="PATH",
                   help=f"the pre-shared rig key (default {rp.DEFAULT_KEY_FILE}); the bridge's "
                        "key_file must be the same key")
    k.add_argument("--make-key", metavar="PATH", nargs="?", const="",
                   help=f"write a new random key to PATH (default {rp.DEFAULT_KEY_FILE}), "
                        "mode 0600, and exit; never overwrites")
    return ap


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    overrides: dict[str, object] = {}
    for text in args.set:
        name, value = parse_assignment(text)
        TABLE[name]  # unknown names fail here with the list of known ones
        overrides[name] = value
    faults = FaultConfig(args.drop, args.duplicate, args.reorder, args.corrupt, args.truncate,
                         args.oversize, args.delay, args.silence, args.fault_seed,
                         DIRECTIONS[args.fault_direction])
    cfg = EmulatorConfig(args.preset, args.scenario, overrides, args.bind, args.port,
                         args.host_address, args.host_port, args.mode, args.watchdog,
                         args.lockstep_timeout, faults, args.silence_at,
                         key_file=args.key_file)
    cfg.check()
    cfg.params()
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"duration={args.duration!r} must be a positive number of seconds")
    return cfg


def send_fault(cfg: FaultConfig, address: str, port: int, keys: rp.Keys) -> bytes:
    """Send `cfg` as a FAULT to the emulator at address:port, tagged with `keys` and
    stamped with the wall clock (the emulator refuses old or repeated stamps)."""
    data = rp.encode(cfg.to_message(0, time.time_ns()), keys)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(data, _resolve(address, port))
    return data


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        cfg = config_from_args(args)
    except (ParamError, ValueError) as e:
        ap.error(str(e))
    if args.make_key is not None:
        try:
            path = rp.make_key(args.make_key)
        except (rp.KeyFileError, OSError) as e:
            print(f"rig_emulator: {e}", file=sys.stderr)
            return 1
        print(f"wrote a new rig key to {path} (mode 0600); give the bridge the same file: "
              f"-p key_file:={path}")
        return 0
    try:
        key = rp.load_key(args.key_file)
    except rp.KeyFileError as e:
        print(f"rig_emulator: {e}", file=sys.stderr)
        return 2
    keys = rp.Keys(key)
    cfg = replace(cfg, key=key)
    if args.inject:
        send_fault(cfg.faults, args.bind, args.port, keys)
        print(f"sent FAULT to {args.bind}:{args.port}: {cfg.faults.describe()}")
        return 0
    emu: RigEmulator | None = None
    stop_early = threading.Event()

    def on_signal(*_: object) -> None:
        stop_early.set()
        if emu is not None:
            emu.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    # The rig's own e-stop button: SIGUSR1 presses it, SIGUSR2 releases it.
    signal.signal(signal.SIGUSR1, lambda *_: emu.press_estop() if emu else None)
    signal.signal(signal.SIGUSR2, lambda *_: emu.release_estop() if emu else None)
    try:
        emu = RigEmulator(cfg)
    except OSError as e:
        print(f"rig_emulator: cannot bind {args.bind}:{args.port}: {e.strerror}", file=sys.stderr)
        return 1
    try:
        if not stop_early.is_set():
            emu.run(args.duration)
    finally:
        emu.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
