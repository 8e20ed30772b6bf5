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

The socket, the host, the session, the latch and both period loops are EmulatorBase's
(emulator_base.py), shared with the one-axis emulator: the coil count and the codec are
the differences. `stats()` (`rig_emulator --dof 6 --stats`): the counters, the rate and
the process's CPU per step, and whether the rod was held (its gap, its pose's range).
Fault injection (faults.py, `Emulator6Config.faults`) on what the rig sends: drop,
duplicate, reorder, corrupt, truncate, oversize, delay and silence, seeded, the one-axis
emulator's FaultInjector. Not here yet (the one-axis emulator has them): faults on what
it receives, the FAULT datagram (`--inject`), the host-gone idle and the round trip.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from msbs.params import ParamError
from msbs.runtime.coil_guard import (
    ESTOP,
    FRESH,
    GUARD_PARAMS,
    HELD,
    RAMP,
)
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.simulator import settings_6dof
from msbs.sixdof.step import SixDofLoop
from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig.emulator_base import HOST_WRITER, EmulatorBase
from msbs_rig.faults import FaultConfig, FaultInjector, TxQueue
from msbs_rig.params import EMULATOR_PARAMS, check_fields, default

__all__ = ["Emulator6Config", "RigEmulator6"]

# The stats' split of the CPU per step (sampling, the model) times one period in this many.
_SPLIT_EVERY = 8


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
    # What the rig sends (tx only so far: FaultConfig.direction must be DIR_TX), the
    # silence from silence_at [s] after the start.
    faults: FaultConfig = field(default_factory=FaultConfig)
    silence_at: float = default(EMULATOR_PARAMS, "silence_at")

    def values(self) -> dict[str, object]:
        """The model's values: what `msbs sim --dof 6` runs for the same preset, scenario
        and overrides (the controller's entries are the host's business, unused here)."""
        return settings_6dof(self.preset, self.scenario, "dfcf", self.overrides)

    def check(self) -> None:
        """ParamError naming the first setting out of its spec's range, or faults on what
        the 6-DOF rig receives (not offered yet)."""
        check_fields(self, EMULATOR_PARAMS, GUARD_PARAMS)
        if self.faults.active and self.faults.direction != rp.DIR_TX:
            raise ParamError(
                "fault direction rx or both: the 6-DOF rig injects faults into what it "
                "sends only (tx) so far"
            )


class RigEmulator6(EmulatorBase):
    """The emulated 6-DOF rig. `run()` blocks (a thread in tests); `stop()` ends it. The
    socket, the host, the latch and the period loops are EmulatorBase's (ten coils,
    protocol version 4)."""

    TAG = "rig6"
    ZERO_TEXT = "0 V on all coils"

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
        plant = self.plant
        super().__init__(cfg, log, plant.dt, p6.COILS, p6.Endpoint6, p6.Command6)
        self.u_max = float(plant.coils.u_max[0])
        # plant.current_limited's limit, as floats (the sample's check reads the plant's
        # currents as floats: no array per period); one float when every coil's is the same.
        limits = (plant.coils.i_max * (1.0 - 1e-9)).tolist()
        self._i_limit: float | list[float] = limits[0] if len(set(limits)) == 1 else limits
        self._zero = np.zeros(self.coils)
        self.stale_commands = 0  # real time: commands older than the hold on arrival (_offer)
        self.last_voltages: tuple[float, ...] = (0.0,) * self.coils
        self._measured: tuple[int, list[float], list[bool], list[float], bool] = (
            -1,
            [],
            [],
            [],
            False,
        )
        # What the run did, as the stats say it: its steps' wall and CPU time (from the
        # first period), the step the rod left the gap at, the largest |y|, |z| [m] of the
        # true pose and its x range over the steps in the gap once lifted (lift_start +
        # lift_time).
        self._run_from: tuple[int, int, float] | None = None  # (step, wall ns, CPU s)
        self._run_to: tuple[int, int, float] | None = None
        self.left_gap_at = -1
        v = self.values
        lifted = float(str(v.get("lift_start", 0.0))) + float(str(v.get("lift_time", 0.0)))
        on_support = v.get("support", "none") != "none"
        self._held_from = round(lifted / plant.dt) if on_support else 0
        self.extremes = [math.inf, -math.inf, 0.0, 0.0]  # x min, x max, |y| max, |z| max
        # Thread CPU [ns] in _send_sample (with its send) and _advance, and the calls timed:
        # one period in _SPLIT_EVERY (a thread clock read is a system call, ~1.2 us each).
        self.cpu_ns = [0, 0]
        self.cpu_timed = [0, 0]
        now = time.monotonic_ns()
        self.tx_faults = FaultInjector(cfg.faults, now, now + round(cfg.silence_at * 1e9))
        self.tx_queue = TxQueue(self.tx_faults, self.FLUSH_NS)  # what tx_faults delayed
        # No fault configured (the 6-DOF rig takes no FAULT at run time: its faults are the
        # config's): every datagram goes straight out, and a real-time period wakes once
        # (_pump): nothing is held back to send between two periods.
        self._faults_on = cfg.faults.active

    # -- public -----------------------------------------------------------------------
    @property
    def plant(self) -> LoopPlant:
        """The 6-DOF plant the rig steps (the loop's LoopPlant)."""
        return self.side.plant

    def _banner(self) -> str:
        me, host = self.address, self.host
        return (
            f"[rig6] {self.config.mode} mode, {self.coils} coils, protocol version"
            f" {p6.VERSION}, listening on {me[0]}:{me[1]}, host {host[0]}:{host[1]}"
        )

    def _summary(self) -> str:
        c = self.counters.as_dict()
        st = self.stats()
        return (
            f"[rig6] stopped at step {self.plant.k}: "
            + " ".join(f"{k}={v}" for k, v in {**c, **self.refused}.items() if v)
            + (f" stale_commands={self.stale_commands}" if self.stale_commands else "")
            + f" rate={st['rate_hz']:.1f}Hz cpu_per_step={st['cpu_per_step_us']:.1f}us"
            + f" (sample {st['cpu_sample_us']:.1f}, model {st['cpu_step_us']:.1f})"
        )

    def _on_start(self, now: int) -> None:
        self._run_from = None  # the first period sets it (after any wait for the host)

    def _on_stop(self) -> None:
        self._run_to = (self.plant.k, time.monotonic_ns(), time.process_time())

    def stats(self) -> dict[str, object]:
        """The counters and what the run did, a flat dict for JSON (`--stats`): the steps
        and their rate [Hz] of wall time, the emulator process's CPU per step [us] (its
        socket, codec, guard, sensors and model alike), whether the rod stayed in the gap
        (`left_gap_at`: the step it left, -1 never), the true pose's x range and largest
        |y|, |z| [mm] over the steps once lifted (`lift_start` + `lift_time`;
        hover: every step)."""
        a, b = self._run_from, self._run_to
        if a is None:
            steps, rate, cpu = 0, math.nan, math.nan
        else:
            b = b or (self.plant.k, time.monotonic_ns(), time.process_time())
            steps = b[0] - a[0]
            rate = steps / ((b[1] - a[1]) * 1e-9) if b[1] > a[1] else math.nan
            cpu = (b[2] - a[2]) / steps * 1e6 if steps else math.nan
        x_lo, x_hi, y, z = self.extremes
        return {
            **self.counters.as_dict(),
            **{f"refused_{k}": v for k, v in self.refused.items()},
            "mode": self.config.mode,
            "steps": steps,
            "control_period_us": self.period_ns / 1e3,
            "rate_hz": rate,
            "cpu_per_step_us": cpu,
            # Of it: sampling and sending SAMPLE k, and stepping the model (the rest is
            # receiving, HELLO and STATUS, and waiting); each the mean over the periods
            # timed (one in _SPLIT_EVERY).
            "cpu_sample_us": self._cpu_us(0) if steps else math.nan,
            "cpu_step_us": self._cpu_us(1) if steps else math.nan,
            "estop_reason": self.guard.estop_reason,
            "stale_commands": self.stale_commands,
            "faults": self.tx_faults.cfg.describe(),
            "faulted": self.tx_faults.faulted,
            "in_gap": bool(self.plant.in_gap),
            "left_gap_at": self.left_gap_at,
            "x_range_mm": [x_lo * 1e3, x_hi * 1e3] if x_lo <= x_hi else None,
            "y_max_mm": y * 1e3,
            "z_max_mm": z * 1e3,
        }

    # -- fault injection (what the rig sends) ---------------------------------------------
    def _emit(self, data: bytes, now: int) -> None:
        """A tagged datagram to the host through the send-side faults (faults.py): dropped,
        altered, duplicated, held back for reordering or delayed, as configured."""
        if not self._faults_on:  # (no silence either: silence_s is one of the faults)
            self._sendto(data)
            return
        for due, d in self.tx_faults.process(data, now):
            self.tx_queue.push(due, d)
        self._flush(now)

    def _flush(self, now: int) -> None:
        """Send what the faults held back and is due by `now`."""
        for d in self.tx_queue.release(now):
            self._sendto(d)

    def _pump(self, deadline: int, lockstep: bool = False, heard: int | None = None) -> bool:
        """EmulatorBase._pump; in real time without faults, one wake per period: sleep to
        `deadline`, then take every datagram that came (the period's command among them).

        Why: waking on each arrival cost the period a second wake-up (a select() and an
        empty receive: ~90 of the step's ~350 us of CPU at 2 kHz here), and changed
        nothing: a command is applied from the next period on, and `plant.k` is the same
        all through the wait, so the guard gets the same offers in the same order before
        the period's `voltage()`. The lockstep wait and the first period's wait for the
        host (`lockstep=True`) and a run with faults (datagrams due between periods) keep
        the base's select() loop."""
        if lockstep or heard is not None or self._faults_on:
            return super()._pump(deadline, lockstep, heard)
        now = time.monotonic_ns()
        while now < deadline and not self._stop.is_set():
            time.sleep(min(deadline - now, 50_000_000) / 1e9)  # 50 ms: stop() heard soon
            now = time.monotonic_ns()
        self._drain(now)
        return False

    def _wake(self, now: int, deadline: int) -> int:
        return self.tx_queue.wake(now, deadline)

    def _faulted(self) -> int:
        """Datagrams the faults dropped or changed (the STATUS field, `stats`)."""
        return self.tx_faults.faulted

    def _track(self) -> None:
        """After a step: the rod's gap and pose figures (stats)."""
        plant = self.plant
        if self._run_from is None:
            self._run_from = (plant.k - 1, time.monotonic_ns(), time.process_time())
            self.cpu_ns[0] = self.cpu_timed[0] = 0  # the waiting's samples left out
        if not plant.in_gap:
            if self.left_gap_at < 0:
                self.left_gap_at = plant.k
            return
        if plant.k <= self._held_from:
            return
        x, y, z = plant.pose[:3]
        e = self.extremes
        e[0], e[1] = min(e[0], x), max(e[1], x)
        e[2], e[3] = max(e[2], abs(y)), max(e[3], abs(z))

    # -- the coils --------------------------------------------------------------------
    def _offer(self, cmd: p6.Command6, step: int, now: int) -> None:
        """Offer `cmd` to the guard for period `step` at what the rig applies: 0 V without
        ENABLE, else each coil clamped to ±u_max as the plant clamps (the same floats).

        A command already older than the hold when it arrives never reaches the coils,
        counted `stale_commands`: the one-axis rig's rule (emulator.RigEmulator._offer),
        where a late REARM's stale voltage was ramped on the landed coil and the rig
        latched again. Lockstep: always fresh."""
        if step < self.plant.k - self.guard.hold_steps:
            self.stale_commands += 1
            return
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
        if self.plant.k % _SPLIT_EVERY:
            self._step(timed_out)
        else:
            t0 = time.thread_time_ns()
            self._step(timed_out)
            self.cpu_ns[1] += time.thread_time_ns() - t0
            self.cpu_timed[1] += 1
        self._track()

    def _step(self, timed_out: bool) -> None:
        """_advance's period: the guard's voltages applied, the model stepped."""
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
            elif applied and (
                max(shown.voltages) > self.u_max or min(shown.voltages) < -self.u_max
            ):
                bits |= rp.ST_VOLTAGE_LIMITED
                c.clamped += 1
        u = v.tolist()
        self.side.hold(u, self.loads.axes(plant.t))
        if not plant.in_gap:
            self._state("gap", "out", f"rod left the gap at step {plant.k}")
        self._app_bits = bits
        # What the plant applied (plant.u, without its array): `u` is within +-u_max (the
        # offer clamps as the plant does, the ramp only scales down, the rest is 0 V), so
        # the plant's own clamp left it as it is.
        self.last_voltages = tuple(u)
        self.last_cmd_step = shown.step if shown is not None else rp.NO_STEP

    # -- send -------------------------------------------------------------------------
    def _send_sample(self, stamp_ns: int, now: int) -> None:
        if self.plant.k % _SPLIT_EVERY:
            self._sample(stamp_ns, now)
            return
        t0 = time.thread_time_ns()
        self._sample(stamp_ns, now)
        self.cpu_ns[0] += time.thread_time_ns() - t0
        self.cpu_timed[0] += 1

    def _sample(self, stamp_ns: int, now: int) -> None:
        """_send_sample's work: C1 and the current sensors sampled, SAMPLE k sent."""
        plant = self.plant
        if self._measured[0] != plant.k:  # one measurement per step (a lockstep resend)
            self._measured = (plant.k, *self.side.sample())
        _, y, y_ok, i, i_ok = self._measured
        status = self._app_bits
        # Per period on the rig's clock: the common case (every axis valid) without the
        # per-axis loops (the sample's whole cost here was 44 us of which these ~6).
        if all(y_ok):
            mask, pose = p6.POSE_ALL_VALID, tuple(y)
        else:
            mask = sum(1 << j for j, ok in enumerate(y_ok) if ok)
            pose = tuple(v if ok else 0.0 for v, ok in zip(y, y_ok, strict=True))
            status |= rp.ST_CCD_INVALID
        if not i_ok:
            status |= rp.ST_CURRENT_INVALID
        if self.local_estop:
            status |= rp.ST_LOCAL_ESTOP | rp.ST_ESTOP
        if self.guard.estopped:
            status |= rp.ST_ESTOP
        if self._current_limited(plant.currents):
            status |= rp.ST_CURRENT_LIMITED
        if not plant.in_gap:
            status |= rp.ST_OUT_OF_GAP
        self.status_word = status
        currents = tuple(i) if i_ok else (0.0,) * self.coils
        sample = p6.Sample6(
            plant.k,
            pose,
            mask,
            currents,
            self.last_voltages,
            self.last_cmd_step,
            status,
            0,
            stamp_ns,
        )
        if self._tx(sample, now):
            self.counters.samples_sent += 1

    def _cpu_us(self, which: int) -> float:
        """The mean thread CPU [us] of _send_sample (0) or _advance (1) over the calls timed."""
        n = self.cpu_timed[which]
        return self.cpu_ns[which] / n / 1e3 if n else math.nan

    def _current_limited(self, currents: list[float]) -> bool:
        """plant.current_limited on the plant's currents as floats (the same comparisons)."""
        lim = self._i_limit
        if isinstance(lim, float):
            return max(map(abs, currents)) >= lim
        return any(abs(i) >= c for i, c in zip(currents, lim, strict=True))

    def _hello_limits(self) -> tuple[float, float, float, float]:
        return self.u_max, float(self.plant.coils.i_max.min()), 0.0, float(self.plant.x_hi)
