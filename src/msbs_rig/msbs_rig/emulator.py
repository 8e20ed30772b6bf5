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
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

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
    RAMP,
)
from msbs.runtime.timing import Latency
from msbs.settings import PLANT_SIDE_TABLE, PlantSideSettings
from msbs_rig import protocol as rp
from msbs_rig import session as rs
from msbs_rig.emulator_base import HOST_WRITER, EmulatorBase, RigCounters
from msbs_rig.faults import FAULT_MAX_AGE_NS, FaultConfig, FaultInjector, TxQueue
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
# Samples whose send time is kept for the round trip: an answer more than this many
# periods late is not timed (it is late by any measure).
ROUND_TRIP_RING = 64
# The range of EmulatorConfig.host_gone [s] (the CLI's help): its spec's.
_HOST_GONE = EMULATOR_PARAMS["host_gone"]
HOST_GONE_RANGE = (float(_HOST_GONE.lo or 0.0), float(_HOST_GONE.hi or 0.0))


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


class RigEmulator(EmulatorBase):
    """The emulated rig. `run()` blocks (run it in a thread in tests); `stop()` ends it.
    The socket, the host, the latch and the period loops are EmulatorBase's (one coil,
    protocol version 3)."""

    def __init__(
        self, config: EmulatorConfig | None = None, log: Callable[[str], None] | None = None
    ) -> None:
        self.config = cfg = config or EmulatorConfig()
        cfg.check()
        self.p = cfg.params()  # the model's values, flat (as a node reports them)
        self.model = model = PlantSideSettings.from_values(self.p)  # typed
        # The plant half of the loop's period (msbs.loop.step): sample, then hold; the
        # plant and its sensors are the side's (`plant`, `ccd`, `current_sensor`).
        self.side = PlantSide(
            Plant(model.plant), CcdSensor(model.ccd), CurrentSensor(model.current_sensor)
        )
        self.profile = make_profile(model.disturbance)
        # Wall-clock stamp a FAULT must beat: the last accepted one's, and at first this
        # run's start (taken before the socket exists, so every FAULT that can reach
        # this run was stamped after it). Issue 22: from 0, a FAULT recorded up to
        # FAULT_MAX_AGE_NS before a restart was accepted once after it.
        self._fault_stamp = time.time_ns()
        super().__init__(cfg, log, model.plant.control_period, 1, rs.Endpoint, rp.Command)
        self._rx_pending: list[tuple[int, int, bytes, tuple[str, int]]] = []
        self._order = 0  # of the received datagrams the faults hold back (_rx_pending)
        now = self._t0
        self.tx_faults = FaultInjector(FaultConfig(), now)
        self.tx_queue = TxQueue(self.tx_faults, self.FLUSH_NS)  # what tx_faults delayed
        self.rx_faults = FaultInjector(FaultConfig(), now)
        self._set_faults(cfg.faults, now, now + round(cfg.silence_at * 1e9), announce=False)
        self.cmd_rx_ns = 0
        self.last_voltage = 0.0
        self._burst: BurstLimiter[None] = BurstLimiter()  # the state lines' burst limit
        self._measured: tuple[int, float, bool, float, bool] = (-1, 0.0, False, 0.0, False)
        self.round_trip = Latency()  # SAMPLE k sent -> first COMMAND answering k accepted
        self._sent_step = [-1] * ROUND_TRIP_RING  # the step sent in each slot, -1: answered
        self._sent_ns = [0] * ROUND_TRIP_RING
        self._timed_from = round(cfg.round_trip_from * 1e9 / self.period_ns)  # first step
        self.timed = 0  # samples whose answer is timed (from _timed_from, resends not)
        self.answered_in_period = 0  # of those, answered within one control period
        self._host_gone_ns = round(cfg.host_gone * 1e9)
        # Real time: commands past the hold on arrival, never offered to the coil (`_offer`).
        self.stale_commands = 0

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
    def faults_active(self) -> bool:
        """True while any fault injection (or a silence) is in force."""
        now = time.monotonic_ns()
        return (
            self.tx_faults.cfg.active
            or self.rx_faults.cfg.active
            or self.tx_faults.silent(now)
            or self.rx_faults.silent(now)
        )

    def _banner(self) -> str:
        cfg = self.config
        me, host = self.address, self.host
        return (
            f"[rig] {cfg.mode} mode, preset {cfg.preset}, scenario {cfg.scenario or 'none'},"
            f" listening on {me[0]}:{me[1]}, host {host[0]}:{host[1]},"
            + (
                f" lockstep timeout {cfg.lockstep_timeout:g} s"
                if self.lockstep
                else f" command watchdog: hold {cfg.command_hold * 1e3:g} ms, then a ramp to"
                f" 0 V over {cfg.safe_ramp * 1e3:g} ms and the latch"
            )
        )

    def _on_start(self, now: int) -> None:
        cfg = self.config
        if self.tx_faults.cfg.active or self.rx_faults.cfg.active:
            self.log(f"[rig] faults: {self._faults_text()}")
        if cfg.faults.silence_s:  # the configured silence counts from the start of the run
            self._set_faults(cfg.faults, now, now + round(cfg.silence_at * 1e9), announce=False)

    def _on_stop(self) -> None:
        self._flush_tx(time.monotonic_ns() + 10 * self.FLUSH_NS)
        self._write_log(self._burst.drain())

    def _summary(self) -> str:
        c = self.counters
        rt = self.round_trip
        return (
            f"[rig] stopped at step {self.plant.k} (t={self.plant.t:.4f} s): "
            + " ".join(f"{k}={v}" for k, v in c.as_dict().items() if v)
            + (f" stale_commands={self.stale_commands}" if self.stale_commands else "")
            + (
                " round_trip p50/p99/max {:.0f}/{:.0f}/{:.0f} us".format(
                    *rt.percentiles_us(50.0, 99.0), rt.max_ns / 1e3
                )
                if rt.n
                else ""
            )
        )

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
            "stale_commands": self.stale_commands,
            "mode": self.config.mode,
            "estop_reason": self.guard.estop_reason,
            "steps": self.plant.k,
            "control_period_us": self.period_ns / 1e3,
        }

    # -- the base's hooks: fault injection, the host-gone idle ------------------------
    def _flush(self, now: int) -> None:
        self._flush_rx(now)
        self._flush_tx(now)

    def _wake(self, now: int, deadline: int) -> int:
        wake = self.tx_queue.wake(now, deadline)
        if self._rx_pending:
            wake = min(wake, self._rx_pending[0][0])
        if self.rx_faults.held is not None:
            wake = min(wake, now + self.FLUSH_NS)
        return wake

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
    def _on_raw(self, data: bytes, src: tuple[str, int], now: int) -> None:
        if len(data) >= rp.MIN_SIZE and data[5] == rp.FAULT:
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

    def _answered(self, cmd: rp.Command, now: int) -> None:
        """The round trip of the first accepted command answering `cmd.step`."""
        self.cmd_rx_ns = now
        slot = cmd.step % ROUND_TRIP_RING
        if self._sent_step[slot] == cmd.step:
            rt = now - self._sent_ns[slot]
            self.round_trip.add(rt)
            if rt <= self.period_ns:
                self.answered_in_period += 1
            self._sent_step[slot] = -1

    # -- send -------------------------------------------------------------------------
    def _emit(self, data: bytes, now: int) -> None:
        """Send through the fault injector (held or delayed datagrams go out later)."""
        inj = self.tx_faults
        if not self._injecting(inj, now):
            self._sendto(data)
            return
        for due, d in inj.process(data, now):
            if due <= now:
                self._sendto(d)
            else:
                self.tx_queue.push(due, d)

    @staticmethod
    def _injecting(inj: FaultInjector, now: int) -> bool:
        return inj.cfg.active or inj.held is not None or inj.silent(now)

    def _flush_tx(self, now: int) -> None:
        for d in self.tx_queue.release(now):
            self._sendto(d)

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

    def _hello_limits(self) -> tuple[float, float, float, float]:
        p = self.plant
        return p.u_max, p.i_max, p.x_lo, p.x_hi

    def _faulted(self) -> int:
        return self.tx_faults.faulted + self.rx_faults.faulted

    def _periodic(self, now: int) -> None:
        if self._burst.held:
            self._write_log(self._burst.due(now))
        super()._periodic(now)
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
        rig applies for it: 0 V without ENABLE (`disarmed`), else clamped to ±u_max.

        Real time: a command already older than the hold when it arrives (due over a period
        more than `command_hold` before the one to come) never reaches the coil, counted
        `stale_commands`. Taken, the guard would ramp from a voltage the coil never had:
        after a REARM carried by a late command it energised the landed coil with that
        stale voltage, refused the fresh commands behind it during the ramp and latched
        again (the re-arm lost: a host late past the hold as it re-armed). Lockstep: always
        fresh."""
        if step < self.plant.k - self.guard.hold_steps:
            self.stale_commands += 1
            return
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
