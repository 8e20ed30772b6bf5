"""The rig side of the UDP protocol on top of the core plant model (no ROS needed).

`RigEmulator` stands in for the rig's real-time I/O computer: it samples the CCD and
current sensor models, sends SAMPLE datagrams to the host, applies the newest valid
COMMAND to the coil (zero-order hold) and steps `Plant`. It is as strict as a rig must
be: every datagram authenticated with the pre-shared key and the session of the
handshake (session.py); |u| <= u_max; an e-stop latches until a REARM; its own (local)
e-stop, pressed with `press_estop()` or SIGUSR1, is cleared only at the rig
(`release_estop()`, SIGUSR2), never by a REARM; commands from any other address are
rejected.

The coil is decided as on the plant side (issue 22: plant_sim mirrors the rig): one
`msbs.runtime.coil_guard.CoilGuard` per run, fed with every command of the session's
authenticated host, gives the voltage of each period and holds the latch. Its command
watchdog is the rig's (docs/graph.md, "The plant side owns the coil"): a late command
is held for at most `command_hold` (25 ms, counted `held_periods`), then the held
voltage ramps to 0 V over `safe_ramp` (50 ms, the `watchdog` status bit) and the rig's
e-stop latch is set ("command watchdog") until the host's REARM. Before this, no
command within 2 periods gave 0 V at once: a chop of the whole suspension force, and
the next command lifted the model again with nobody re-arming.

Two timing modes:
- realtime: a 2 kHz steady-clock loop. Period k: sample, send SAMPLE k, apply the
  guard's voltage (the newest valid command, normally the answer to k-1: one period of
  transport delay, as on the rig; a late one held, then the ramp and the latch), step.
  Late periods are counted as overruns and the clock re-synced.
- lockstep: deterministic. Send SAMPLE k, wait for the COMMAND answering k, apply it
  for period k, step (through the guard: always fresh, so the voltage is the command's).
  If it does not come within `lockstep_timeout` (wall clock) the period is stepped with
  0 V and the watchdog bit, and the timeout is reported (the rig waited for a slow
  host: no command was late in plant time, so there is nothing for the guard to hold).

Host gone: a host that bound a session and then fell silent for `host_gone` (3 s of wall
clock, three of its HELLO intervals: a live host, even one without samples, sends
HELLOs and its stale 0 V) while the coil is at 0 V (realtime: the guard has held,
ramped and latched; lockstep: the period timed out) has left. The rig says so in one
line and idles as a rig's I/O computer does with nobody at the host: powered, the coil
latched at 0 V, the model no longer stepped (no SAMPLE, plant time stands still),
waiting on its socket (no polling: a select per HELLO or STATUS period) for a host. The
first datagram a host gets through (its HELLO binding a new session, or a command of
the old one) resumes the loop where it stood, said in one line; the latch stays until
the host's REARM. Before, the rig stepped the model at 0 V at 2 kHz for as long as it
ran, sending every SAMPLE to nobody.

Round trip: the time from a SAMPLE k leaving the rig to the arrival of the first
accepted COMMAND answering k (the host's whole path: its receive, estimator, controller
and send), in `round_trip` (a msbs.runtime.timing.Latency) and in `stats()`; what
bench/bench_rig_roundtrip.py measures.

Fault injection (faults.py) applies to what the rig sends (tx), what it receives (rx)
or both, set in `EmulatorConfig.faults` or at run time by a FAULT datagram
(`rig_emulator --inject ...`, emulator_cli.py), which is accepted from a loopback
address only, tagged with the key and freshly stamped: within 10 s of the wall clock,
after this run's start and after the last one accepted. It logs one line per state
change and a summary when `run()` returns.
"""

from __future__ import annotations

import heapq
import ipaddress
import math
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace

from msbs.loop.step import PlantSide
from msbs.params import DEFAULT_PRESET, ParamError, Value, check_preset
from msbs.plant.disturbance import SCENARIOS, make_profile
from msbs.plant.model import Plant
from msbs.plant.sensors import CcdSensor, CurrentSensor
from msbs.runtime.burst import BurstLimiter, Line
from msbs.runtime.coil_guard import (
    ESTOP,
    FRESH,
    GUARD_PARAMS,
    HELD,
    IDLE,
    RAMP,
    CoilGuard,
    GuardSettings,
    writer_node,
)
from msbs.runtime.timing import Latency
from msbs.settings import PLANT_SIDE_TABLE, PlantSideSettings
from msbs_rig import protocol as rp
from msbs_rig import session as rs
from msbs_rig import udp
from msbs_rig.faults import FAULT_MAX_AGE_NS, FaultConfig, FaultInjector
from msbs_rig.params import EMULATOR_PARAMS, check_fields, default

__all__ = [
    "HOST_GONE_RANGE",
    "HOST_WRITER",
    "MODES",
    "TABLE",
    "EmulatorConfig",
    "RigCounters",
    "RigEmulator",
]

# The parameters the emulated rig's model takes: the plant side of the loop (its plant,
# sensors and disturbance), the one table of msbs.settings.
TABLE = PLANT_SIDE_TABLE
MODES = EMULATOR_PARAMS["mode"].choices
# The most datagrams per control period a host sends (command, stale 0 V, e-stop, hello).
HOST_DATAGRAMS_PER_PERIOD = 4
# Samples whose send time is kept for the round trip: an answer more than this many
# periods late is not timed (it is late by any measure).
ROUND_TRIP_RING = 64
# The writer identity the coil guard binds. Every command the emulator offers it is the
# session's authenticated host (session.py: one peer per handshake, from `host` only),
# so one fixed identity: the guard's own writer check has nothing left to refuse, and
# a host restart (a new session) is the same writer, its latch kept.
HOST_WRITER = "/rig_host#session"
# The range of EmulatorConfig.host_gone [s] (the CLI's help): its spec's.
_HOST_GONE = EMULATOR_PARAMS["host_gone"]
HOST_GONE_RANGE = (float(_HOST_GONE.lo or 0.0), float(_HOST_GONE.hi or 0.0))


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


@dataclass
class EmulatorConfig:
    """How the emulated rig runs: its model (preset, scenario, overrides of
    PLANT_SIDE_TABLE), its socket and the host's address, the timing mode, fault
    injection and the key. Every other field is the ParamSpec of its name
    (EMULATOR_PARAMS; the watchdog's `command_hold` and `safe_ramp`: GUARD_PARAMS):
    defaults, units and ranges there; `check()` refuses a value out of its range."""

    preset: str = DEFAULT_PRESET
    scenario: str | None = None
    overrides: dict[str, object] = field(default_factory=dict)
    bind: str = default(EMULATOR_PARAMS, "bind")
    port: int = default(EMULATOR_PARAMS, "port")  # 0: any free port (tests)
    host_address: str = default(EMULATOR_PARAMS, "host_address")
    host_port: int = default(EMULATOR_PARAMS, "host_port")
    mode: str = default(EMULATOR_PARAMS, "mode")
    # Realtime command watchdog (CoilGuard): a late command is held this long [s], then
    # ramped to 0 V over safe_ramp [s] and latched.
    command_hold: float = default(GUARD_PARAMS, "command_hold")
    safe_ramp: float = default(GUARD_PARAMS, "safe_ramp")
    lockstep_timeout: float = default(EMULATOR_PARAMS, "lockstep_timeout")  # [s] wall clock
    # A bound host silent this long [s, wall clock] with the coil at 0 V is gone: the rig
    # idles until a host is heard (module docstring).
    host_gone: float = default(EMULATOR_PARAMS, "host_gone")
    faults: FaultConfig = field(default_factory=FaultConfig)
    silence_at: float = default(EMULATOR_PARAMS, "silence_at")  # [s] after start
    status_interval: float = default(EMULATOR_PARAMS, "status_interval")  # [s]
    hello_interval: float = default(EMULATOR_PARAMS, "hello_interval")  # [s]
    nonce: int | None = None
    key: bytes | None = field(default=None, repr=False)  # else read from key_file
    key_file: str | None = None  # None or "": rp.DEFAULT_KEY_FILE
    round_trip_from: float = default(EMULATOR_PARAMS, "round_trip_from")  # [s] plant time

    def params(self) -> dict[str, Value]:
        """Preset defaults, then the scenario, then the overrides, all validated."""
        check_preset(self.preset)
        merged: dict[str, object] = {}
        if self.scenario is not None:
            if self.scenario not in SCENARIOS:
                raise ParamError(
                    f"scenario={self.scenario!r} is unknown: allowed one of " + ", ".join(SCENARIOS)
                )
            merged.update(SCENARIOS[self.scenario])
        merged.update(self.overrides)
        return TABLE.resolve(self.preset, merged)

    def settings(self) -> PlantSideSettings:
        """The emulated rig's model, typed: `params()` as the plant side's settings."""
        return PlantSideSettings.from_values(self.params())

    def check(self) -> None:
        """ParamError (a ValueError) naming the first setting out of its spec's range (the
        model: `params()`)."""
        check_fields(self, EMULATOR_PARAMS, GUARD_PARAMS)


class RigEmulator:
    """The emulated rig. `run()` blocks (run it in a thread in tests); `stop()` ends it."""

    def __init__(
        self, config: EmulatorConfig | None = None, log: Callable[[str], None] | None = None
    ) -> None:
        self.config = cfg = config or EmulatorConfig()
        cfg.check()
        self.p = cfg.params()  # the model's values, flat (as a node reports them)
        self.model = model = PlantSideSettings.from_values(self.p)  # typed
        self.log = log or (lambda line: print(line, flush=True))
        # The plant half of the loop's period (msbs.loop.step): sample, then hold; the
        # plant and its sensors are the side's (`plant`, `ccd`, `current_sensor`).
        self.side = PlantSide(
            Plant(model.plant), CcdSensor(model.ccd), CurrentSensor(model.current_sensor)
        )
        self.profile = make_profile(model.disturbance)
        self.period_ns = round(model.plant.control_period * 1e9)
        # The coil: the plant side's core (module docstring). Its latch is the rig's
        # e-stop latch (`estop`): the host's ESTOP, the rig's own e-stop, the watchdog.
        self.guard = CoilGuard(
            GuardSettings(
                command_hold=float(cfg.command_hold),
                safe_ramp=float(cfg.safe_ramp),
                command_publisher=writer_node(HOST_WRITER),
                control_period=model.plant.control_period,
            )
        )
        self._guard_cmd: rp.Command | None = None  # the command the guard holds
        self.lockstep = cfg.mode == "lockstep"
        self.keys = rp.Keys(cfg.key if cfg.key is not None else rp.load_key(cfg.key_file))
        self.endpoint = rs.Endpoint(
            self.keys,
            rp.ROLE_RIG,
            (rp.Command,),
            HOST_DATAGRAMS_PER_PERIOD * 1e9 / self.period_ns,
            cfg.nonce,
            round(cfg.hello_interval * 1e9),
        )
        self.counters = RigCounters()
        self.host = udp.resolve(cfg.host_address, cfg.host_port)
        self._stop = threading.Event()
        # Wall-clock stamp a FAULT must beat: the last accepted one's, and at first this
        # run's start (taken before the socket exists, so every FAULT that can reach
        # this run was stamped after it). Issue 22: from 0, a FAULT recorded up to
        # FAULT_MAX_AGE_NS before a restart was accepted once after it.
        self._fault_stamp = time.time_ns()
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
        self.local_estop = False  # the rig's own e-stop: cleared only at the rig
        self.last_voltage = 0.0
        self.last_cmd_step = rp.NO_STEP
        self._app_bits = rp.ST_WATCHDOG  # application bits of the previous period
        self._states: dict[str, str] = {"command": "waiting"}
        self._burst: BurstLimiter[None] = BurstLimiter()  # the state lines' burst limit
        self.status_word = 0
        self._measured: tuple[int, float, bool, float, bool] = (-1, 0.0, False, 0.0, False)
        self.round_trip = Latency()  # SAMPLE k sent -> first COMMAND answering k accepted
        self._sent_step = [-1] * ROUND_TRIP_RING  # the step sent in each slot, -1: answered
        self._sent_ns = [0] * ROUND_TRIP_RING
        self._timed_from = round(cfg.round_trip_from * 1e9 / self.period_ns)  # first step
        self.timed = 0  # samples whose answer is timed (from _timed_from, resends not)
        self.answered_in_period = 0  # of those, answered within one control period
        self._next_status = now
        self.host_rx_ns = now  # the last datagram the session's host got through
        self._host_gone_ns = round(cfg.host_gone * 1e9)
        self.sock = udp.bind(cfg.bind, cfg.port)

    # -- public -----------------------------------------------------------------------
    @property
    def plant(self) -> Plant:
        """The plant model the rig steps (its plant side's; a test may put its own)."""
        return self.side.plant

    @plant.setter
    def plant(self, plant: Plant) -> None:
        self.side.plant = plant

    @property
    def ccd(self) -> CcdSensor | None:
        """The CCD model sampling the plant (None: the true position)."""
        return self.side.ccd

    @ccd.setter
    def ccd(self, ccd: CcdSensor | None) -> None:
        self.side.ccd = ccd

    @property
    def current_sensor(self) -> CurrentSensor | None:
        """The current sensor model sampling the coil (None: the true current)."""
        return self.side.current_sensor

    @current_sensor.setter
    def current_sensor(self, sensor: CurrentSensor | None) -> None:
        self.side.current_sensor = sensor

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
        """The rig's e-stop latch (status `estop`, 0 V): set by the host's ESTOP, the
        rig's own e-stop or the command watchdog; cleared by the host's REARM only."""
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

    @property
    def faults_active(self) -> bool:
        """True while any fault injection (or a silence) is in force."""
        now = time.monotonic_ns()
        return (
            self.tx_faults.cfg.active
            or self.rx_faults.cfg.active
            or self.tx_faults.silent(now)
            or self.rx_faults.silent(now)
        )

    def run(self, duration: float | None = None) -> RigCounters:
        """Run until stop() or for `duration` seconds of plant time; returns the counters."""
        steps = None if duration is None else self.plant.k + round(duration * 1e9 / self.period_ns)
        cfg = self.config
        me, host = self.address, self.host
        self.log(
            f"[rig] {cfg.mode} mode, preset {cfg.preset}, scenario {cfg.scenario or 'none'},"
            f" listening on {me[0]}:{me[1]}, host {host[0]}:{host[1]},"
            + (
                f" lockstep timeout {cfg.lockstep_timeout:g} s"
                if self.lockstep
                else f" command watchdog: hold {cfg.command_hold * 1e3:g} ms, then a ramp to"
                f" 0 V over {cfg.safe_ramp * 1e3:g} ms and the latch"
            )
        )
        if self.tx_faults.cfg.active or self.rx_faults.cfg.active:
            self.log(f"[rig] faults: {self._faults_text()}")
        now = time.monotonic_ns()
        if cfg.faults.silence_s:  # the configured silence counts from the start of the run
            self._set_faults(cfg.faults, now, now + round(cfg.silence_at * 1e9), announce=False)
        self._drain(now)  # a host that is up already: answer its HELLO (binds it at once)
        if self.endpoint.last_hello_ns < self._t0:
            self._send_hello(now)
        try:
            if self.lockstep:
                self._run_lockstep(steps)
            else:
                self._run_realtime(steps)
        finally:
            self._flush_tx(time.monotonic_ns() + 10 * self.FLUSH_NS)
            self._write_log(self._burst.drain())
            c = self.counters
            rt = self.round_trip
            self.log(
                f"[rig] stopped at step {self.plant.k} (t={self.plant.t:.4f} s): "
                + " ".join(f"{k}={v}" for k, v in c.as_dict().items() if v)
                + (
                    " round_trip p50/p99/max {:.0f}/{:.0f}/{:.0f} us".format(
                        *rt.percentiles_us(50.0, 99.0), rt.max_ns / 1e3
                    )
                    if rt.n
                    else ""
                )
            )
        return self.counters

    def stats(self) -> dict[str, object]:
        """The counters and the round trip, a flat dict for JSON: p50, p99, p99.9, max
        (us) of the answers timed, the samples timed and the share of them not answered
        within one control period (late or never: `round_trip_late_pct`)."""
        rt = self.round_trip
        late = 100.0 * (1.0 - self.answered_in_period / self.timed) if self.timed else math.nan
        return {
            **self.counters.as_dict(),
            **rt.fields("round_trip"),
            "round_trip_p99_9_us": rt.percentile_us(99.9),
            "round_trip_timed": self.timed,
            "round_trip_in_period": self.answered_in_period,
            "round_trip_late_pct": late,
            "mode": self.config.mode,
            "estop_reason": self.guard.estop_reason,
            "steps": self.plant.k,
            "control_period_us": self.period_ns / 1e3,
        }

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
        timeout = round(self.config.lockstep_timeout * 1e9)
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
            else:
                self.counters.lockstep_timeouts += 1
                self._state(
                    "lockstep",
                    "timeout",
                    f"lockstep: no command for step {k} within"
                    f" {self.config.lockstep_timeout:g} s, stepping with 0 V",
                )
            cmd = self.step_cmd
            if got and cmd is not None:
                self._offer(cmd, k, time.monotonic_ns())  # fresh: applied over step k
            self._advance(timed_out=not got)
            self._periodic(time.monotonic_ns())

    def _pump(self, deadline: int, lockstep: bool = False, heard: int | None = None) -> bool:
        """Receive, apply and send due datagrams until `deadline` (or the lockstep command,
        or, with `heard`, a datagram of the host after the one it got through at `heard`)."""
        sock = self.sock
        while True:
            now = time.monotonic_ns()
            self._drain(now)
            self._flush_rx(now)
            self._flush_tx(now)
            if lockstep and self.step_cmd is not None:
                return True
            if heard is not None and self.host_rx_ns != heard:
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

    def _host_gone(self, now: int, at_zero: bool) -> bool:
        """The session's host has left: bound once, silent for host_gone, and the coil at
        0 V (`at_zero`: the guard landed it, or lockstep's timeout gave 0 V)."""
        return at_zero and self.endpoint.bound and now - self.host_rx_ns >= self._host_gone_ns

    def _idle(self, now: int) -> None:
        """The host is gone: say so, step nothing, wait on the socket (HELLO and STATUS on
        their schedule) until a host gets a datagram through or stop()."""
        self.counters.host_gone += 1
        k, host = self.plant.k, self.host
        self.log(
            f"[rig {self.plant.t:9.4f} s] host gone: nothing from {host[0]}:{host[1]} for"
            f" {(now - self.host_rx_ns) / 1e9:.1f} s, coil at 0 V"
            + (f" and latched ({self.guard.estop_reason})" if self.guard.estopped else "")
            + f": idle at step {k}, the model not stepped, waiting for a host"
        )
        heard = self.host_rx_ns
        while not self._stop.is_set():
            now = time.monotonic_ns()
            self._periodic(now)
            wake = min(self.endpoint.next_hello_ns, self._next_status)
            if self._pump(max(wake, now + self.FLUSH_NS), heard=heard):
                break
        if self._stop.is_set():
            return
        self.log(
            f"[rig {self.plant.t:9.4f} s] host heard again (session {self.endpoint.sessions}):"
            f" resuming at step {k}"
            + (", 0 V latched until the host re-arms" if self.guard.estopped else "")
        )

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
        FAULT_MAX_AGE_NS of the wall clock, after this run started and after the last
        accepted one (so no FAULT is accepted twice, in this run or another)."""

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
        if not isinstance(msg, rp.Fault):  # a HELLO, tagged with the key, sent here
            refuse(f"a {type(msg).__name__.upper()}, not a FAULT")
            return
        wall = time.time_ns()
        if abs(wall - msg.stamp_ns) > FAULT_MAX_AGE_NS or msg.stamp_ns <= self._fault_stamp:
            refuse(
                "stale or replayed (stamp not within 10 s of this clock, or not after"
                " this run's start and the last FAULT)"
            )
            return
        self._fault_stamp = msg.stamp_ns
        self.counters.fault_messages += 1
        self._set_faults(FaultConfig.from_message(msg), now, None, announce=True)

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
        if verdict is rs.ACCEPTED or verdict is rs.BOUND:
            self.host_rx_ns = now  # the host is there (the host-gone idle, `_idle`)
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
            counter = {
                rs.DUPLICATE: "duplicates",
                rs.OUT_OF_ORDER: "out_of_order",
                rs.OUT_OF_WINDOW: "out_of_window",
                rs.UNBOUND_HELLO: "unbound_hellos",
                rs.OLD_SESSION: "old_sessions",
            }.get(verdict, "commands_rejected")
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
                # The host checked its re-arm (RigLink.rearm_refusal) and is answering:
                # no second check here, as before the guard.
                guard.release()
                self._state("estop", "clear", f"e-stop cleared by host at step {k}")
        self.cmd = cmd
        self.cmd_rx_ns = now
        if not self.lockstep:
            # Due over the period after its sample's (one period of transport delay):
            # the answer to k-1 is fresh at period k, one answering older steps is late.
            self._offer(cmd, cmd.step + 1, now)
        slot = cmd.step % ROUND_TRIP_RING
        if self._sent_step[slot] == cmd.step:
            rt = now - self._sent_ns[slot]
            self.round_trip.add(rt)
            if rt <= self.period_ns:
                self.answered_in_period += 1
            self._sent_step[slot] = -1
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
        _, data = self.endpoint.encode_next(msg)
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
            self._measured = (plant.k, *self.side.sample())
        _, y, y_ok, i, i_ok = self._measured
        status = self._app_bits
        if not y_ok:
            status |= rp.ST_CCD_INVALID
        if not i_ok:
            status |= rp.ST_CURRENT_INVALID
        if self.local_estop:
            status |= rp.ST_LOCAL_ESTOP
            self._latch_local()
        elif self._states.get("estop") == "pressed":
            self._state(
                "estop",
                "released",
                f"local e-stop released at step {plant.k}: 0 V until the host re-arms",
            )
        if self.estop:
            status |= rp.ST_ESTOP
        if plant.current_limited:
            status |= rp.ST_CURRENT_LIMITED
        if not plant.in_gap:
            status |= rp.ST_OUT_OF_GAP
        if self.faults_active:
            status |= rp.ST_FAULT_INJECTION
        self.status_word = status
        if self._tx(
            rp.Sample(
                plant.k,
                y if y_ok else 0.0,
                i if i_ok else 0.0,
                self.last_voltage,
                self.last_cmd_step,
                status,
                0,
                stamp_ns,
            ),
            now,
        ):
            self.counters.samples_sent += 1
            if plant.k >= self._timed_from:
                # A lockstep resend restarts the clock: the answer is to the offer it got.
                slot = plant.k % ROUND_TRIP_RING
                if self._sent_step[slot] != plant.k:
                    self.timed += 1
                self._sent_step[slot] = plant.k
                self._sent_ns[slot] = time.monotonic_ns()

    def _send_hello(self, now: int) -> None:
        p = self.plant
        if self.lockstep:
            wd = round(self.config.lockstep_timeout * 1e6)
        else:  # the hold the guard keeps (whole periods); the wire's range starts at 1 us
            wd = max(1, round(self.guard.hold_steps * self.period_ns / 1e3))
        self._tx(
            self.endpoint.hello(
                int(self.lockstep),
                self.period_ns,
                wd,
                p.u_max,
                p.i_max,
                p.x_lo,
                p.x_hi,
                stamp_ns=now - self._t0,
                now_ns=now,
            ),
            now,
        )

    def _periodic(self, now: int) -> None:
        if self._burst.held:
            self._write_log(self._burst.due(now))
        if self.endpoint.hello_due(now):
            self._send_hello(now)
        if now >= self._next_status:
            self._next_status = now + round(self.config.status_interval * 1e9)
            c = self.counters
            w = rp.U32
            self._tx(
                rp.Status(
                    self.status_word,
                    c.commands_accepted & w,
                    c.commands_rejected & w,
                    c.duplicates & w,
                    c.out_of_order & w,
                    c.watchdog_trips & w,
                    c.lockstep_timeouts & w,
                    (self.tx_faults.faulted + self.rx_faults.faulted) & w,
                    0,
                    now - self._t0,
                ),
                now,
            )
        for name, inj in (("tx", self.tx_faults), ("rx", self.rx_faults)):
            if inj.silent(now):
                self._state(
                    f"silence_{name}", "on", f"silence ({name}) for {inj.cfg.silence_s:g} s"
                )
            elif self._states.get(f"silence_{name}") == "on":
                self._state(f"silence_{name}", "off", f"silence ({name}) over")

    # -- plant ------------------------------------------------------------------------
    def _offer(self, cmd: rp.Command, step: int, now: int) -> None:
        """Offer `cmd` to the guard as the command for period `step`, at the voltage the
        rig applies for it: 0 V without ENABLE (`disarmed`), else clamped to ±u_max."""
        v = 0.0
        if cmd.flags & rp.CMD_ENABLE:
            um = self.plant.u_max
            v = cmd.voltage
            if v > um or v < -um:
                v = um if v > 0 else -um
        guard = self.guard
        guard.offer(HOST_WRITER, step, v, 0, now)
        if guard.cmd_k == step:  # taken (held ones while latched never reach the coil)
            self._guard_cmd = cmd

    def _latch_local(self) -> None:
        """The rig's own e-stop is pressed: latch (once; a REARM alone does not clear it)."""
        if not self.guard.estopped:
            self.guard.estop("the rig's own e-stop")
            self._state(
                "estop",
                "pressed",
                f"local e-stop pressed at step {self.plant.k}: 0 V "
                "until released here and re-armed by the host",
            )

    def _answering(self, k: int) -> rp.Command | None:
        """Realtime, while latched: the host's newest command if it answers period k in
        time (within the hold), the one the status describes (0 V applied for it)."""
        cmd = self.cmd
        if cmd is not None and k - (cmd.step + 1) <= self.guard.hold_steps:
            return cmd
        return None

    def _advance(self, timed_out: bool = False) -> None:
        """Step the plant over one period with the guard's voltage.

        `timed_out` (lockstep): no answer within lockstep_timeout, so 0 V outside the
        guard, as before it (a slow host, not a late command: plant time waited).
        """
        plant = self.plant
        c = self.counters
        bits = 0
        v = 0.0
        shown: rp.Command | None = None  # the command answering this period, if any
        applied = False  # its voltage reached the coil (not latched)
        if timed_out:
            bits |= rp.ST_WATCHDOG
            c.watchdog_periods += 1
            if self._states["command"] == "ok":
                c.watchdog_trips += 1
                self._state(
                    "command", "watchdog", "watchdog: no valid command in time, applying 0 V"
                )
        else:
            if self.local_estop:  # pressed since the sample went out
                self._latch_local()
            guard = self.guard
            was, latched = guard.state, guard.estopped
            v = guard.voltage(plant.k)
            state = guard.state
            if state in (FRESH, HELD):
                shown, applied = self._guard_cmd, True
                if state == HELD:
                    c.held_periods += 1
            elif state == ESTOP:
                shown = self.step_cmd if self.lockstep else self._answering(plant.k)
            if state == RAMP and was != RAMP:
                c.watchdog_trips += 1
                self._state(
                    "command",
                    "watchdog",
                    f"command watchdog: no new command for {self.config.command_hold * 1e3:g}"
                    f" ms after period {guard.cmd_k}: ramping {guard.u:.4g} V to 0 V over"
                    f" {self.config.safe_ramp * 1e3:g} ms, then latched",
                )
            if guard.estopped and not latched:
                self._state("estop", "watchdog", f"{guard.estop_reason}: 0 V until re-armed")
            if shown is None:
                bits |= rp.ST_WATCHDOG
                c.watchdog_periods += 1
                if state == ESTOP:
                    self._state("command", "none", "no valid command in time (e-stopped: 0 V)")
        if shown is not None:
            self._state("command", "ok", f"commands arriving from {self.host[0]}:{self.host[1]}")
            if not shown.flags & rp.CMD_ENABLE:
                bits |= rp.ST_DISARMED
                self._state("armed", "no", "disarmed: host sends commands without ENABLE, 0 V")
            else:
                self._state("armed", "yes", "armed")
                um = plant.u_max
                if applied and (shown.voltage > um or shown.voltage < -um):
                    bits |= rp.ST_VOLTAGE_LIMITED
                    c.clamped += 1
        self.side.hold(v, self.profile(plant.t))  # the period's voltage, zero-order hold
        if not plant.in_gap:
            self._state("gap", "out", f"rod left the gap at step {plant.k}, x={plant.x:.4f} m")
        self._app_bits = bits
        self.last_voltage = plant.u
        self.last_cmd_step = shown.step if shown is not None else rp.NO_STEP

    # -- reporting ----------------------------------------------------------------------
    def _state(self, key: str, value: str, text: str) -> bool:
        """Record a state; print `text` when it changed. True if it changed.

        A state that flaps (the watchdog on a loaded machine) prints at most BURST lines
        per second per key (msbs.runtime.burst); the rest are counted and the latest is
        printed with the count when the second is over.
        """
        if self._states.get(key) == value:
            return False
        first = key not in self._states
        self._states[key] = value
        if not text or (first and value in ("ok", "yes", "clear")):
            return True
        self._write_log(self._burst.offer(key, text, None, time.monotonic_ns()))
        return True

    def _write_log(self, lines: list[Line[None]]) -> None:
        for _key, text, _level, left_out in lines:
            more = f" (latest of {left_out} more changes in the last second)" if left_out else ""
            self.log(f"[rig {self.plant.t:9.4f} s] {text}{more}")

    def _faults_text(self) -> str:
        parts = []
        if self.tx_faults.cfg.active:
            parts.append("tx " + self.tx_faults.cfg.describe())
        if self.rx_faults.cfg.active:
            parts.append("rx " + self.rx_faults.cfg.describe())
        return "; ".join(parts) or "none"

    def _set_faults(
        self, cfg: FaultConfig, now: int, silence_from: int | None, announce: bool
    ) -> None:
        off = FaultConfig()
        self.tx_faults.configure(cfg if cfg.direction & rp.DIR_TX else off, now, silence_from)
        rx = cfg if cfg.direction & rp.DIR_RX else off
        self.rx_faults.configure(replace(rx, seed=(rx.seed + 1) & rp.U32), now, silence_from)
        if announce:
            self.log(f"[rig {self.plant.t:9.4f} s] faults set: {self._faults_text()}")
