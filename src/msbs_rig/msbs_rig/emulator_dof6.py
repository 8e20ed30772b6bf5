"""The 6-DOF rig side of the UDP protocol, version 4 (protocol_dof6.py; no ROS needed).

`RigEmulator6` stands in for the 6-DOF rig's I/O computer as `RigEmulator` (emulator.py)
does for the x-axis rig: it samples C1 (the pose) and the ten coil current sensors, sends
a SAMPLE datagram per period, applies the newest valid COMMAND's ten voltages and steps
the plant. The plant side is the offline loop's own (msbs.sixdof.step.SixDofLoop
.from_values: the LoopPlant at its start pose, msbs.sixdof.sensor's PoseSensor and
CoilCurrentSensor, msbs.sixdof.loads; docs/model-6dof.md, Sections 9, 10 and 13), built
from the same values as `msbs sim --dof 6` (msbs.sixdof.simulator.settings_6dof), so a
lockstep run over the link equals the offline loop sample for sample: every float crosses
the wire as an f64.

The coil is decided as the one-axis emulator's is: one CoilGuard, over the ten voltages
(`CoilGuard(settings, np.zeros(10))`: a command is one step's ten voltages, held, ramped
and latched as one), fed with every command of the session's authenticated host.
- realtime: a steady-clock loop at T_s. Period k: sample, send SAMPLE k, apply the
  guard's voltages (the answer to k-1; a late one held for `command_hold`, then every
  coil ramped to 0 V together over `safe_ramp` and the latch set, "command watchdog"),
  step. Commands that arrive during the ramp or while latched are not applied; the
  host's REARM is the first that is.
- lockstep: send SAMPLE k, wait for the COMMAND answering k, apply it for period k, step;
  none within `lockstep_timeout`: the period is stepped with 0 V on all ten coils and the
  watchdog bit. Before the first command the rig offers SAMPLE k again.
E-stop: the host's ESTOP latches, its REARM clears (ignored while the rig's own e-stop,
`press_estop()`, is pressed); while latched all ten coils get 0 V and `estop` is set.

Not here yet (the one-axis emulator has them): fault injection and the FAULT datagram, the
host-gone idle, the round-trip statistics and a command line.
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from msbs.runtime.coil_guard import (
    ESTOP,
    FRESH,
    GUARD_PARAMS,
    HELD,
    RAMP,
    CoilGuard,
    GuardSettings,
    writer_node,
)
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.simulator import settings_6dof
from msbs.sixdof.step import SixDofLoop
from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig import session as rs
from msbs_rig import udp
from msbs_rig.emulator import HOST_DATAGRAMS_PER_PERIOD, HOST_WRITER, RigCounters
from msbs_rig.params import EMULATOR_PARAMS, check_fields, default

__all__ = ["Emulator6Config", "RigEmulator6"]


@dataclass
class Emulator6Config:
    """How the emulated 6-DOF rig runs: its model (preset, scenario, overrides of the
    6-DOF tables: settings_6dof), its socket and the host's, the timing mode and the key.
    The other fields are the ParamSpecs of their names (EMULATOR_PARAMS, GUARD_PARAMS), as
    EmulatorConfig's; `check()` refuses a value out of its range."""

    preset: str = "paper-sim"
    scenario: str = "hover"
    overrides: dict[str, object] = field(default_factory=dict)
    bind: str = default(EMULATOR_PARAMS, "bind")
    port: int = default(EMULATOR_PARAMS, "port")
    host_address: str = default(EMULATOR_PARAMS, "host_address")
    host_port: int = default(EMULATOR_PARAMS, "host_port")
    mode: str = default(EMULATOR_PARAMS, "mode")
    command_hold: float = default(GUARD_PARAMS, "command_hold")
    safe_ramp: float = default(GUARD_PARAMS, "safe_ramp")
    lockstep_timeout: float = default(EMULATOR_PARAMS, "lockstep_timeout")
    status_interval: float = default(EMULATOR_PARAMS, "status_interval")
    hello_interval: float = default(EMULATOR_PARAMS, "hello_interval")
    nonce: int | None = None
    key: bytes | None = field(default=None, repr=False)  # else read from key_file
    key_file: str | None = None

    def values(self) -> dict[str, object]:
        """The model's values: what `msbs sim --dof 6` runs for the same preset, scenario
        and overrides (the controller's entries are the host's business, unused here)."""
        return settings_6dof(self.preset, self.scenario, "dfcf", self.overrides)

    def check(self) -> None:
        """ParamError naming the first setting out of its spec's range."""
        check_fields(self, EMULATOR_PARAMS, GUARD_PARAMS)


class RigEmulator6:
    """The emulated 6-DOF rig. `run()` blocks (a thread in tests); `stop()` ends it."""

    FLUSH_NS = 1_000_000

    def __init__(
        self, config: Emulator6Config | None = None, log: Callable[[str], None] | None = None
    ) -> None:
        self.config = cfg = config or Emulator6Config()
        cfg.check()
        self.values: Mapping[str, object] = cfg.values()
        loop = SixDofLoop.from_values(self.values)  # its plant side and loads: the offline loop's
        self.side = loop.plant_side
        assert loop.loads is not None
        self.loads = loop.loads
        self.log = log or (lambda line: print(line, flush=True))
        plant = self.plant
        self.period_ns = round(plant.dt * 1e9)
        self.coils = p6.COILS
        self.u_max = float(plant.coils.u_max[0])
        self._zero = np.zeros(self.coils)
        self.guard = CoilGuard(
            GuardSettings(
                command_hold=float(cfg.command_hold),
                safe_ramp=float(cfg.safe_ramp),
                command_publisher=writer_node(HOST_WRITER),
                control_period=plant.dt,
            ),
            self._zero,
        )
        self._guard_cmd: p6.Command6 | None = None
        self.lockstep = cfg.mode == "lockstep"
        self.keys = rp.Keys(cfg.key if cfg.key is not None else rp.load_key(cfg.key_file))
        self.endpoint = p6.Endpoint6(
            self.keys,
            rp.ROLE_RIG,
            (p6.Command6,),
            HOST_DATAGRAMS_PER_PERIOD * 1e9 / self.period_ns,
            cfg.nonce,
            round(cfg.hello_interval * 1e9),
        )
        self.counters = RigCounters()
        self.refused: dict[str, int] = {}  # decode errors and WRONG_COILS, by reason
        self.host = udp.resolve(cfg.host_address, cfg.host_port)
        self._stop = threading.Event()
        self._buf = bytearray(rp.RECV_BUFFER)
        self._t0 = time.monotonic_ns()
        self.cmd: p6.Command6 | None = None  # newest accepted command
        self.step_cmd: p6.Command6 | None = None  # lockstep: the one answering step k
        self.local_estop = False
        self.last_voltages: tuple[float, ...] = (0.0,) * self.coils
        self.last_cmd_step = rp.NO_STEP
        self._app_bits = rp.ST_WATCHDOG
        self._states: dict[str, str] = {"command": "waiting"}
        self._measured: tuple[int, list[float], list[bool], list[float], bool] = (
            -1,
            [],
            [],
            [],
            False,
        )
        self.status_word = 0
        self._next_status = self._t0
        self.sock = udp.bind(cfg.bind, cfg.port)

    # -- public -----------------------------------------------------------------------
    @property
    def plant(self) -> LoopPlant:
        """The 6-DOF plant the rig steps (the loop's LoopPlant)."""
        return self.side.plant

    @property
    def address(self) -> tuple[str, int]:
        """The bound (address, port)."""
        return self.sock.getsockname()

    def set_host(self, address: str, port: int) -> None:
        """Where samples go and the only source commands are accepted from."""
        self.host = udp.resolve(address, port)

    def stop(self) -> None:
        """Ask `run()` to return at the next period."""
        self._stop.set()

    @property
    def estop(self) -> bool:
        """The rig's e-stop latch (all ten coils at 0 V)."""
        return self.guard.estopped

    def press_estop(self) -> None:
        """The rig's own e-stop: 0 V until released here and re-armed by the host."""
        self.local_estop = True

    def release_estop(self) -> None:
        """Release the rig's own e-stop; the latch stays until the host's REARM."""
        self.local_estop = False

    def close(self) -> None:
        """Close the socket (after `run()` returned)."""
        self.sock.close()

    def run(self, duration: float | None = None) -> RigCounters:
        """Run until stop() or for `duration` s of plant time; returns the counters."""
        plant = self.plant
        steps = None if duration is None else plant.k + round(duration * 1e9 / self.period_ns)
        me, host = self.address, self.host
        self.log(
            f"[rig6] {self.config.mode} mode, {self.coils} coils, protocol version"
            f" {p6.VERSION}, listening on {me[0]}:{me[1]}, host {host[0]}:{host[1]}"
        )
        now = time.monotonic_ns()
        self._drain(now)
        if self.endpoint.last_hello_ns < self._t0:
            self._send_hello(now)
        try:
            (self._run_lockstep if self.lockstep else self._run_realtime)(steps)
        finally:
            c = self.counters.as_dict()
            self.log(
                f"[rig6] stopped at step {plant.k}: "
                + " ".join(f"{k}={v}" for k, v in {**c, **self.refused}.items() if v)
            )
        return self.counters

    # -- loops ------------------------------------------------------------------------
    def _run_realtime(self, steps: int | None) -> None:
        period = self.period_ns
        next_t = time.monotonic_ns()
        while not self._stop.is_set() and (steps is None or self.plant.k < steps):
            self._pump(next_t)
            now = time.monotonic_ns()
            if now - next_t > 5 * period:
                self.counters.overruns += 1
                next_t = now
            self._send_sample(now - self._t0, now)
            self._advance()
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
                self._state("lockstep", "waiting", "lockstep: waiting for the host")
                self._periodic(time.monotonic_ns())
                continue
            if not got:
                self.counters.lockstep_timeouts += 1
                self._state(
                    "lockstep",
                    "timeout",
                    f"lockstep: no command for step {k} within "
                    f"{self.config.lockstep_timeout:g} s, stepping with 0 V on all coils",
                )
            else:
                self._state("lockstep", "ok", f"lockstep: command for step {k} arrived")
                cmd = self.step_cmd
                assert cmd is not None
                self._offer(cmd, k, time.monotonic_ns())
            self._advance(timed_out=not got)
            self._periodic(time.monotonic_ns())

    def _pump(self, deadline: int, lockstep: bool = False) -> bool:
        """Receive and handle datagrams until `deadline` (or the lockstep command)."""
        while True:
            now = time.monotonic_ns()
            self._drain(now)
            if lockstep and self.step_cmd is not None:
                return True
            if self._stop.is_set() or now >= deadline:
                return False
            wait = min(max(deadline - now, 0), 50_000_000) / 1e9
            select.select([self.sock], [], [], wait)

    # -- receive ----------------------------------------------------------------------
    def _drain(self, now: int) -> None:
        for _ in range(1024):
            try:
                n, src = self.sock.recvfrom_into(self._buf)
            except BlockingIOError:
                return
            except OSError:
                self.counters.commands_rejected += 1
                return
            self._on_datagram(bytes(self._buf[:n]), src, now)

    def _refuse(self, reason: str, text: str) -> None:
        self.counters.commands_rejected += 1
        self.refused[reason] = self.refused.get(reason, 0) + 1
        if reason in ("peer_version", p6.WRONG_COILS):  # a peer this rig cannot serve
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
        if verdict == p6.WRONG_COILS:
            self._refuse(p6.WRONG_COILS, ep.refusal)
            return
        if ep.hello_due(now):
            self._send_hello(now)
        if verdict is rs.BOUND:
            c.hellos += 1
            if ep.sessions > 1:
                c.resyncs += 1
                self._state("host", str(ep.peer), f"host restarted (nonce {ep.peer:#x})")
            return
        if verdict is not rs.ACCEPTED:
            name = {
                rs.DUPLICATE: "duplicates",
                rs.OUT_OF_ORDER: "out_of_order",
                rs.OUT_OF_WINDOW: "out_of_window",
                rs.UNBOUND_HELLO: "unbound_hellos",
                rs.OLD_SESSION: "old_sessions",
            }.get(verdict, "commands_rejected")
            setattr(c, name, getattr(c, name) + 1)
            return
        if isinstance(msg, p6.Command6):
            self._on_command(msg, now)
        else:
            c.hellos += 1

    def _on_command(self, cmd: p6.Command6, now: int) -> None:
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
                self._state("estop", "latched", f"e-stop latched by host at step {k}")
        elif cmd.flags & rp.CMD_REARM and guard.estopped:
            if self.local_estop:
                self._state("estop", "local", "REARM ignored: the rig's own e-stop is pressed")
            else:
                guard.release()
                self._state("estop", "clear", f"e-stop cleared by host at step {k}")
        self.cmd = cmd
        if not self.lockstep:
            self._offer(cmd, cmd.step + 1, now)  # due over the period after its sample's
        if cmd.step == k:
            if self.step_cmd is None:
                self.step_cmd = cmd
        elif self.lockstep:
            c.late_commands += 1

    # -- the coils --------------------------------------------------------------------
    def _offer(self, cmd: p6.Command6, step: int, now: int) -> None:
        """Offer `cmd` to the guard for period `step` at what the rig applies: 0 V without
        ENABLE, else each coil clamped to ±u_max as the plant clamps (the same floats)."""
        if cmd.flags & rp.CMD_ENABLE:
            um = self.u_max
            v = np.array([um if x > um else -um if x < -um else x for x in cmd.voltages])
        else:
            v = self._zero.copy()
        self.guard.offer(HOST_WRITER, step, v, 0, now)
        if self.guard.cmd_k == step:
            self._guard_cmd = cmd

    def _advance(self, timed_out: bool = False) -> None:
        """Step the plant over one period with the guard's ten voltages (lockstep timeout:
        0 V on all ten outside the guard, as the one-axis emulator)."""
        plant = self.plant
        c = self.counters
        bits = 0
        shown: p6.Command6 | None = None
        applied = False
        if timed_out:
            v = self._zero
        else:
            if self.local_estop and not self.guard.estopped:
                self.guard.estop("the rig's own e-stop")
            was, latched = self.guard.state, self.guard.estopped
            v = self.guard.voltage(plant.k)
            state = self.guard.state
            if state in (FRESH, HELD):
                shown, applied = self._guard_cmd, True
                c.held_periods += state == HELD
            elif state == ESTOP and self.lockstep:
                shown = self.step_cmd
            if state == RAMP and was != RAMP:
                c.watchdog_trips += 1
                self._state(
                    "command",
                    "watchdog",
                    f"command watchdog: no new command after period {self.guard.cmd_k}:"
                    f" ramping all {self.coils} coils to 0 V, then latched",
                )
            if self.guard.estopped and not latched:
                self._state("estop", "watchdog", f"{self.guard.estop_reason}: 0 V until re-armed")
        if shown is None:
            bits |= rp.ST_WATCHDOG
            c.watchdog_periods += 1
        else:
            self._state("command", "ok", "commands arriving")
            if not shown.flags & rp.CMD_ENABLE:
                bits |= rp.ST_DISARMED
            elif applied and max(abs(x) for x in shown.voltages) > self.u_max:
                bits |= rp.ST_VOLTAGE_LIMITED
                c.clamped += 1
        self.side.hold(v.tolist(), self.loads.axes(plant.t))
        if not plant.in_gap:
            self._state("gap", "out", f"rod left the gap at step {plant.k}")
        self._app_bits = bits
        self.last_voltages = tuple(plant.u.tolist())
        self.last_cmd_step = shown.step if shown is not None else rp.NO_STEP

    # -- send -------------------------------------------------------------------------
    def _tx(self, msg: p6.Message6) -> bool:
        if not isinstance(msg, p6.Hello6) and not self.endpoint.bound:
            self.counters.unsent += 1
            return False
        _, data = self.endpoint.encode_next(msg)
        try:
            self.sock.sendto(data, self.host)
            self.counters.datagrams_sent += 1
        except OSError:
            self.counters.send_errors += 1
        return True

    def _send_sample(self, stamp_ns: int, now: int) -> None:
        plant = self.plant
        if self._measured[0] != plant.k:  # one measurement per step (a lockstep resend)
            self._measured = (plant.k, *self.side.sample())
        _, y, y_ok, i, i_ok = self._measured
        mask = sum(1 << j for j, ok in enumerate(y_ok) if ok)
        status = self._app_bits
        if mask != p6.POSE_ALL_VALID:
            status |= rp.ST_CCD_INVALID
        if not i_ok:
            status |= rp.ST_CURRENT_INVALID
        if self.local_estop:
            status |= rp.ST_LOCAL_ESTOP | rp.ST_ESTOP
        if self.guard.estopped:
            status |= rp.ST_ESTOP
        if plant.current_limited.any():
            status |= rp.ST_CURRENT_LIMITED
        if not plant.in_gap:
            status |= rp.ST_OUT_OF_GAP
        self.status_word = status
        pose = tuple(v if ok else 0.0 for v, ok in zip(y, y_ok, strict=True))
        currents = tuple(i) if i_ok else (0.0,) * self.coils
        sample = p6.Sample6(
            plant.k, pose, mask, currents, self.last_voltages, self.last_cmd_step, status
        )
        if self._tx(sample._replace(stamp_ns=stamp_ns)):
            self.counters.samples_sent += 1

    def _send_hello(self, now: int) -> None:
        p = self.plant
        if self.lockstep:
            wd = round(self.config.lockstep_timeout * 1e6)
        else:
            wd = max(1, round(self.guard.hold_steps * self.period_ns / 1e3))
        hello = self.endpoint.hello(
            int(self.lockstep),
            self.period_ns,
            wd,
            self.u_max,
            float(p.coils.i_max.min()),
            0.0,
            float(p.x_hi),
            stamp_ns=now - self._t0,
            now_ns=now,
        )
        self._tx(hello)

    def _periodic(self, now: int) -> None:
        if self.endpoint.hello_due(now):
            self._send_hello(now)
        if now >= self._next_status:
            self._next_status = now + round(self.config.status_interval * 1e9)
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
                    0,
                    0,
                    now - self._t0,
                )
            )

    def _state(self, key: str, value: str, text: str) -> None:
        """Record a state and log `text` when it changed (the first "ok" quietly)."""
        if self._states.get(key) == value:
            return
        first = key not in self._states
        self._states[key] = value
        if text and not (first and value in ("ok", "clear")):
            self.log(f"[rig6 {self.plant.t:9.4f} s] {text}")
