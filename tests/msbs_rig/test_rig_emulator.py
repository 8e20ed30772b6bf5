"""Rig emulator against RigLink on loopback: closed loop, determinism, each fault, CLI."""

from __future__ import annotations

import itertools
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import wait_until
from host_witness import retried_on_host_stall
from rig_doubles import KEY, KEYS, OTHER_KEYS, RATE

import msbs_rig
from msbs.loop.step import PlantSide
from msbs.plant.disturbance import DisturbanceSettings, make_profile
from msbs.plant.force import ForceLaw, PlantModel
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings
from msbs.runtime.coil_guard import ESTOP, IDLE, RAMP, CoilGuard
from msbs_rig import protocol as rp
from msbs_rig import session as rs
from msbs_rig.emulator import EmulatorConfig, RigEmulator
from msbs_rig.emulator_cli import send_fault
from msbs_rig.faults import FaultConfig
from msbs_rig.link import DROP_REASONS, LinkConfig, LinkState, RigLink


class PdLoop:
    """Test controller: PD on position -> force -> current reference, inner current loop.

    g(x) < 0 across the gap (a positive current pushes the rod towards coil 0), so the
    current reference is the wanted force divided by g(y), which carries the sign.
    """

    def __init__(self, p: dict, wn: float = 40.0, zeta: float = 0.9, kc: float | None = None):
        self.law = ForceLaw(PlantModel.from_values(p))
        self.m = float(p["mass"])
        self.r_hat = float(p["resistance"])
        self.dt = float(p["control_period"])
        self.ref = float(p["coil_distance"]) / 2.0
        self.wn, self.zeta = wn, zeta
        self.kc = kc if kc is not None else 2000.0 * float(p["inductance"])  # 2000 rad/s
        self.prev: float | None = None
        self.vel = 0.0

    def __call__(self, y: float, i: float) -> float:
        if self.prev is not None:  # filtered backward difference, ~170 Hz corner
            self.vel += 0.3 * ((y - self.prev) / self.dt - self.vel)
        self.prev = y
        force = self.m * (self.wn**2 * (self.ref - y) - 2 * self.zeta * self.wn * self.vel)
        i_ref = force / self.law.gain(y)
        return self.kc * (i_ref - i) + self.r_hat * i


def direct_run(p: dict, steps: int) -> list[float]:
    """The same plant, sensors, disturbance and controller with no network in between."""
    plant = Plant(PlantSettings.from_values(p))
    side = PlantSide(
        plant,
        CcdSensor(CcdSettings.from_values(p)),
        CurrentSensor(CurrentSensorSettings.from_values(p)),
    )
    profile = make_profile(DisturbanceSettings.from_values(p))
    ctl = PdLoop(p)
    um = float(p["u_max"])
    ys = []
    for _ in range(steps):
        y, _, i, _ = side.sample()
        ys.append(y)
        u = ctl(y, i)
        side.hold(max(-um, min(um, u)), profile(plant.t))
    return ys


@dataclass
class Run:
    emu: RigEmulator
    link: RigLink
    lines: list[str]
    samples: list[rp.Sample] = field(default_factory=list)
    sent: list[tuple[int, float, str]] = field(default_factory=list)


@pytest.fixture
def fast_thread_switch() -> Iterator[None]:
    """Real-time tests run rig and host in one process: switch threads every 0.1 ms."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    yield
    sys.setswitchinterval(old)


@contextmanager
def rig_and_host(link_kw: dict | None = None, **emu_kw: object) -> Iterator[Run]:
    emu_kw.setdefault("preset", "rig")
    emu_kw.setdefault("mode", "lockstep")
    lines: list[str] = []
    emu = RigEmulator(EmulatorConfig(port=0, host_port=9, key=KEY, **emu_kw), log=lines.append)
    link_kw = dict(link_kw or {})
    if emu_kw["mode"] == "lockstep":
        # The rig waits for the host here, so a late sample means a slow host; the
        # default 1 ms would zero answers whenever the test process is descheduled.
        link_kw.setdefault("sample_timeout", 0.5)
    link = RigLink(LinkConfig(bind_port=0, rig_port=emu.address[1], **link_kw), KEYS)
    emu.set_host(*link.address)
    try:
        yield Run(emu, link, lines)
    finally:
        link.close()
        emu.close()


def drive(
    run: Run,
    duration: float,
    hook: Callable[[Run, rp.Sample], bool] | None = None,
    idle_zero: bool = True,
    host_waits_for: Callable[[Run], bool] | None = None,
) -> None:
    """Run the emulator for `duration` s of plant time in a thread and close the loop.

    Like the bridge node: every accepted sample goes to the controller and its answer
    to send_command; while the link is not OK, 0 V goes out at the poll rate. `hook` may
    act on a sample first and return False to leave it unanswered. `host_waits_for`: the
    host starts only once it holds (a late host), checked with a generous bound.
    """
    ctl = PdLoop(run.emu.p)
    t = threading.Thread(target=run.emu.run, kwargs={"duration": duration})
    t.start()
    if host_waits_for is not None:
        assert wait_until(lambda: host_waits_for(run), 60.0), "the late host's condition"
    try:
        while t.is_alive():
            select.select([run.link], [], [], 0.0005)
            for s in run.link.poll():
                run.samples.append(s)
                if hook is not None and not hook(run, s):
                    continue
                u = ctl(s.measured_position, s.measured_current)
                sent = run.link.send_command(s.step, u)
                run.sent.append((s.step, sent.voltage, sent.reason))
            if idle_zero and run.link.state is not LinkState.OK and run.link.last_sample:
                sent = run.link.send_command(run.link.last_step, 0.0)
                run.sent.append((run.link.last_step, sent.voltage, sent.reason))
    finally:
        run.emu.stop()
        t.join(10)
    while select.select([run.link], [], [], 0.05)[0]:
        run.samples += run.link.poll()
    assert run.link.counters.consistent()


def in_gap(run: Run) -> bool:
    lo, hi = run.emu.plant.x_lo, run.emu.plant.x_hi
    return run.emu.plant.in_gap and all(
        lo < s.position < hi for s in run.samples if s.position_valid
    )


# -- closed loop and determinism -------------------------------------------------------------
@pytest.mark.parametrize("preset", ["rig", "paper-sim"])
def test_lockstep_pd_keeps_the_rod_in_the_gap_and_matches_the_direct_run(preset: str) -> None:
    with rig_and_host(preset=preset, scenario="square", lockstep_timeout=2.0) as run:
        drive(run, 2.5)
    n = round(2.5 / 0.0005)
    assert [s.step for s in run.samples] == list(range(n))
    assert in_gap(run)
    ys = [s.position for s in run.samples]
    assert ys == direct_run(run.emu.p, n)  # bit for bit: lockstep adds nothing
    loaded = ys[round(1.0 / 0.0005) :]
    swing = max(loaded) - min(loaded)
    assert 1e-4 < swing < 0.01  # the 0.3 N square load moves the rod, the loop holds it
    assert run.emu.counters.lockstep_timeouts == 0 and run.emu.counters.watchdog_periods == 0
    assert all(s.status == 0 for s in run.samples[1:])
    assert not any("watchdog:" in line or "no command for step" in line for line in run.lines)


def test_lockstep_does_not_depend_on_who_starts_first() -> None:
    # The rig offers sample 0 again every lockstep_timeout while no host has answered; the
    # timeout is generous (a loaded machine stalls the host thread for tens of ms, and a
    # timeout after the host came would step with 0 V), and the waits are on conditions.
    with rig_and_host(scenario="square", lockstep_timeout=0.25) as run:
        t = threading.Thread(target=run.emu.run, kwargs={"duration": 0.05})
        t.start()
        assert wait_until(lambda: run.emu.counters.unsent >= 2, 60.0)  # offered again
        run.emu.stop()
        t.join(5)
    assert any("waiting for the host" in line for line in run.lines)
    assert run.emu.plant.k == 0  # held, not stepped with 0 V
    with rig_and_host(scenario="square", lockstep_timeout=0.25) as late:
        drive(late, 0.2, host_waits_for=lambda r: r.emu.counters.unsent >= 2)
    first: dict[int, float] = {}
    for s in late.samples:  # sample 0 arrived several times (offered again, same values)
        first.setdefault(s.step, s.position)
    # The rig offered sample 0 again while it waited (before the handshake completed, an
    # offer cannot be sent: no session key yet), and ran the same run once the host came.
    assert len(late.samples) >= 400 and late.emu.counters.unsent >= 2
    assert late.emu.counters.lockstep_timeouts == 0
    assert any("waiting for the host" in line for line in late.lines)
    assert list(first.values()) == direct_run(late.emu.p, 400)


def test_delay_in_lockstep_changes_nothing_but_latency() -> None:
    faults = FaultConfig(delay_ms=2.0, direction=rp.DIR_TX | rp.DIR_RX)
    with rig_and_host(scenario="step", faults=faults, lockstep_timeout=2.0) as run:
        drive(run, 0.1)
    assert [s.position for s in run.samples] == direct_run(run.emu.p, 200)
    assert all(s.status == rp.ST_FAULT_INJECTION for s in run.samples[1:])
    assert run.emu.counters.lockstep_timeouts == 0


def test_duplicates_are_dropped_on_both_sides_without_effect() -> None:
    faults = FaultConfig(duplicate=0.2, seed=3, direction=rp.DIR_TX | rp.DIR_RX)
    with rig_and_host(scenario="square", faults=faults, lockstep_timeout=2.0) as run:
        drive(run, 0.3)
    assert [s.position for s in run.samples] == direct_run(run.emu.p, 600)
    assert run.link.counters.duplicate == run.emu.tx_faults.faulted > 50
    assert run.emu.counters.duplicates == run.emu.rx_faults.faulted > 50


# -- faults that lose datagrams ----------------------------------------------------------------
def check_lost_steps_were_zero_volt(run: Run) -> int:
    """A sample that never reached the host got no answer: the rig stepped it with 0 V."""
    steps = [s.step for s in run.samples]
    assert steps == sorted(set(steps))  # in order, once each
    by_step = {s.step: s for s in run.samples}
    lost = [k for k in range(steps[-1]) if k not in by_step]
    for k in lost:
        nxt = by_step.get(k + 1)
        if nxt is not None:
            assert nxt.status & rp.ST_WATCHDOG
            assert nxt.voltage == 0.0 and nxt.command_step == rp.NO_STEP
    return len(lost)


@pytest.mark.parametrize(
    ("kind", "counters"),
    [
        ("drop", ()),
        ("truncate", ("truncated",)),
        ("oversize", ("oversized",)),
        (
            "corrupt",
            (
                "bad_magic",
                "bad_version",
                "bad_type",
                "bad_tag",
                "bad_value",
                "truncated",
                "oversized",
            ),
        ),
    ],
)
def test_lost_samples_are_counted_and_the_rig_steps_with_zero_volt(
    kind: str, counters: tuple[str, ...]
) -> None:
    faults = FaultConfig(**{kind: 0.03}, seed=11)
    with rig_and_host(scenario="square", faults=faults, lockstep_timeout=0.02) as run:
        drive(run, 0.2)
    faulted = run.emu.tx_faults.faulted
    assert faulted > 3
    if counters:  # every altered datagram is caught, by the check its kind reaches
        assert sum(getattr(run.link.counters, c) for c in counters) == faulted
        assert run.link.counters.dropped == faulted
    else:
        assert run.link.counters.received == run.emu.counters.datagrams_sent
    lost = check_lost_steps_were_zero_volt(run)
    assert 1 <= lost <= faulted
    assert run.emu.counters.lockstep_timeouts >= lost
    assert any("lockstep: no command for step" in line for line in run.lines)
    assert in_gap(run)


def test_lost_commands_trip_the_rig_watchdog() -> None:
    faults = FaultConfig(drop=0.03, seed=5, direction=rp.DIR_RX)
    # 0.25 s for the lockstep timeout: a dropped command never comes, while an answer the
    # loaded test process was 20 ms late with timed out too (15 timeouts for 10 drops).
    with rig_and_host(scenario="square", faults=faults, lockstep_timeout=0.25) as run:
        drive(run, 0.2, idle_zero=False)  # the host sends nothing but answers
    rig = run.emu.counters
    # Each timeout is a dropped command (a dropped HELLO costs none: at most 2 spare).
    assert rig.lockstep_timeouts >= 1 and run.emu.rx_faults.faulted >= rig.lockstep_timeouts - 2
    tripped = [s for s in run.samples[1:] if s.status & rp.ST_WATCHDOG]
    # Each watchdog period shows in the next sample, so one in the last step shows in none.
    assert rig.watchdog_periods - 1 <= len(tripped) <= rig.watchdog_periods
    assert all(s.voltage == 0.0 and s.command_step == rp.NO_STEP for s in tripped)
    c = run.link.counters
    # Nothing the rig sent was lost; its first HELLO may be unbound (echoing no host
    # nonce) when the rx fault dropped the host's first HELLO.
    assert c.dropped == c.unbound_hello <= 1, {r: getattr(c, r) for r in DROP_REASONS}
    assert in_gap(run)


def test_rx_corruption_is_rejected_by_the_rig() -> None:
    faults = FaultConfig(corrupt=0.05, truncate=0.02, seed=2, direction=rp.DIR_RX)
    with rig_and_host(scenario="none", faults=faults, lockstep_timeout=0.02) as run:
        drive(run, 0.2, idle_zero=False)
    assert run.emu.counters.commands_rejected == run.emu.rx_faults.faulted > 5
    assert run.emu.counters.lockstep_timeouts >= 1 and in_gap(run)


def test_reorder_in_realtime_is_counted_as_out_of_order(fast_thread_switch: None) -> None:
    with rig_and_host(mode="realtime", faults=FaultConfig(reorder=0.05, seed=4)) as run:
        drive(run, 0.4)
    c = run.link.counters
    inj = run.emu.tx_faults  # held datagrams are overtaken unless the rig stalled 10 ms
    assert c.out_of_order == inj.faulted - inj.flushed and inj.faulted > 10
    steps = [s.step for s in run.samples]
    assert steps == sorted(steps) and c.consistent()


def test_silence_makes_the_host_stale_then_it_recovers(fast_thread_switch: None) -> None:
    # 15 ms: shorter than the rig's command hold (25 ms), so its watchdog holds the
    # host's stale 0 V and fresh commands take over again (a longer silence latches:
    # test_a_long_silence_latches_the_rig_instead_of_lifting_the_model_again).
    faults = FaultConfig(silence_s=0.015)
    with rig_and_host(mode="realtime", faults=faults, silence_at=0.1) as run:
        drive(run, 0.4)
    c = run.link.counters
    assert c.stale_events >= 1 and c.recoveries >= 1
    assert any(reason == "stale" and v == 0.0 for _, v, reason in run.sent)
    assert any("silence (tx) for 0.015 s" in line for line in run.lines)
    assert any("silence (tx) over" in line for line in run.lines)
    # the gap in the steps the host saw is the silence, 30 periods
    steps = [s.step for s in run.samples]
    gap = max(b - a for a, b in itertools.pairwise(steps))
    # At most the 30 periods of the silence; fewer when the loop overran and re-synced its
    # clock (a loaded machine), but every missing step is a sample the silence dropped
    # (the rig's tx faults also count its silenced status datagrams).
    assert 2 <= gap <= 40
    assert gap - 1 <= run.emu.tx_faults.faulted
    after = run.samples[steps.index(next(b for a, b in itertools.pairwise(steps) if b - a == gap))]
    assert after.voltage == 0.0  # what the rig applied while the host held 0 V or nothing
    assert after.status & (rp.ST_DISARMED | rp.ST_WATCHDOG)
    assert not run.emu.estop and run.emu.counters.watchdog_trips == 0
    assert in_gap(run)


class RecordingPlant(Plant):
    """The emulator's plant, keeping the voltage applied over every step (index = step)
    and, given the emulator's guard, its state over that step (`states`: fresh, degraded,
    ramp, estop, idle; the guard decides the voltage just before the plant steps)."""

    def __init__(self, p: dict, guard: CoilGuard[float] | None = None) -> None:
        super().__init__(PlantSettings.from_values(p))
        self.us: list[float] = []
        self.states: list[str] = []
        self._guard = guard

    def step(self, u: float, f_d: float) -> None:
        self.us.append(u)
        if self._guard is not None:
            self.states.append(self._guard.state)
        super().step(u, f_d)


def entered(states: list[str], state: str) -> list[int]:
    """The periods at which the guard went into `state` (from another one)."""
    return [k for k in range(1, len(states)) if states[k] == state != states[k - 1]]


@retried_on_host_stall()
def test_a_silent_host_gets_hold_then_ramp_then_zero_volt_latched_until_rearmed(
    fast_thread_switch: None,
) -> None:
    """Issue 22: the rig's command watchdog is the plant side's (CoilGuard). The host goes
    silent at sample 300: its last command is held for command_hold, ramped linearly to
    0 V over safe_ramp, then 0 V is latched (`estop`); the host's commands when it comes
    back do not lift the model (it latches on the rig's `estop`), its REARM clears the
    latch and the host's commands drive the coil again. Before: 0 V two periods after the
    last command, then that command's successor applied as if nothing had happened.

    Judged in the rig's periods on what it applied and reported, never on when: a loaded
    suite's host answered up to 24 periods late (12 ms; the test ran in one process with
    the rig, and its thread was descheduled), past the 10 ms hold this test had, so the
    rig landed it again after the re-arm (as it must) and the samples from 10 periods
    after the re-arm were still `estop` (2 of 13 runs under scripts/with-load; a third
    took a held, clamped voltage equal to u_j for command j). Now the hold is 30 ms, the
    REARM is judged from the period the rig took it, and a later landing must follow an
    answer of the host late past the hold (measured here); the host re-arms again."""
    hold, ramp = 60, 20  # periods at 2 kHz
    quiet = range(300, 300 + hold + ramp + 40)  # the host's silence: past hold and ramp
    rearms: list[int] = []
    lags: list[tuple[int, int]] = []  # (sample answered, periods the rig was ahead by then)

    def host(run: Run, s: rp.Sample) -> bool:
        if s.step in quiet:
            return False  # silent: no command at all
        lags.append((s.step, run.emu.plant.k - s.step))
        if run.link.estopped and s.step >= quiet.stop + 20 and run.link.rearm():
            rearms.append(s.step)  # refused (the link stale): at the next sample
        return True

    with rig_and_host(
        {"sample_timeout": 0.5},  # late polls here do not make the host send 0 V (stale)
        mode="realtime",
        scenario="none",
        command_hold=hold * 0.0005,
        safe_ramp=ramp * 0.0005,
    ) as run:
        plant = RecordingPlant(run.emu.p, run.emu.guard)
        run.emu.plant = plant
        drive(run, 0.4, hook=host, idle_zero=False)
    emu, us, states = run.emu, plant.us, plant.states
    by = {s.step: s for s in run.samples}
    trips = entered(states, RAMP)
    late = [(st, lag) for st, lag in lags if lag >= hold - 2]  # the host's answers that late
    # The host's last command before the silence answers sample j, due over period j + 1.
    j, u_j, _ = max((s for s in run.sent if s[0] < quiet.start), key=lambda s: s[0])
    assert u_j != 0.0, "the host's last command before the silence was 0 V: nothing held"
    trip = j + 1 + hold + 1  # the first period past the hold
    assert trips and trips[0] == trip, f"landed at {trips}, not after {j}: host late {late}"
    first = next(k for k in range(j + 1, trip) if by[k + 1].command_step == j)  # j arrived
    assert us[first:trip] == [u_j] * (trip - first)  # held (counted held_periods)
    assert us[trip : trip + ramp] == pytest.approx(
        [u_j * (1 - i / (ramp + 1)) for i in range(1, ramp + 1)]
    )  # ramped linearly, never a step to 0 V
    assert rearms, "the host never saw the rig's latch"
    # The period the rig took the first REARM (it arrives after the sample it answers).
    k0 = next((k for k in range(trip + ramp, len(states)) if states[k] != ESTOP), None)
    assert k0 is not None, f"the REARM at sample {rearms[0]} never cleared the latch"
    assert k0 > rearms[0] and states[trip + ramp : k0] == [ESTOP] * (k0 - trip - ramp)
    print(
        f"silent host: command {j} ({u_j:.3f} V) held over periods {first}-{trip - 1},"
        f" ramped over {trip}-{trip + ramp - 1}, 0 V latched from {trip + ramp}, re-armed"
        f" at sample {rearms[0]}, taken at period {k0}; landings {trips}, host late {late}"
    )
    assert all(u == 0.0 for u in us[trip + ramp : k0])  # latched: 0 V
    # What the rig reported: each sample k + 1 describes period k.
    for k in range(first, trip):
        assert by[k + 1].command_step == j and not by[k + 1].status & rp.ST_WATCHDOG
    for k in range(trip, trip + ramp):
        assert by[k + 1].status & rp.ST_WATCHDOG and by[k + 1].command_step == rp.NO_STEP
        assert by[k + 1].voltage == pytest.approx(us[k]) and not by[k + 1].status & rp.ST_ESTOP
    assert all(by[k].status & rp.ST_ESTOP for k in range(trip + ramp + 1, k0))
    # Re-armed: no latch, and the coil follows the host's commands (each period the one
    # the sample names, the host's voltage for it) until the end or a later landing.
    end = next((t for t in trips if t > k0), len(us))
    assert not any(by[k].status & rp.ST_ESTOP for k in range(k0, end + 1) if k in by)
    sent = {step: v for step, v, _ in run.sent}
    driven = [k for k in range(k0, end) if k + 1 in by and by[k + 1].command_step != rp.NO_STEP]
    assert [us[k] for k in driven] == [sent[by[k + 1].command_step] for k in driven]
    assert any(us[k] != 0.0 for k in driven), "the host's commands never drove the coil again"
    # A later landing is the rig's answer to a host late past the hold, never its own.
    for t in trips[1:]:
        assert any(t - hold - 4 <= st <= t for st, _ in late), f"landed at {t}, host {late}"
    c = emu.counters
    assert c.watchdog_trips == len(trips) and c.held_periods >= hold and c.watchdog_periods >= ramp
    assert emu.guard.held_commands > 0  # the host's commands after the silence: not applied
    assert any("command watchdog: no new command for 30 ms" in line for line in run.lines)
    assert any("command watchdog: no command for 40 ms" in line for line in run.lines)
    assert any("e-stop cleared by host" in line for line in run.lines)
    if len(trips) == 1:  # not landed again: re-armed to the end, the rod suspended
        assert not emu.estop and not run.link.estopped and not run.link.rearm_pending
        assert run.link.counters.rig_estops == 1
        assert in_gap(run)


@retried_on_host_stall()
def test_a_rearm_in_a_command_older_than_the_hold_clears_the_latch_but_never_applies_it(
    fast_thread_switch: None,
) -> None:
    """A REARM carried by a command that is older than the hold when it arrives (a host
    late at its re-arm) clears the latch, but that stale command never reaches the coil:
    0 V until the host's next command in time, which drives the coil. Before: the guard
    took it, ramped the landed coil from its voltage (energised again, from a command of
    0.1 s before), refused the host's fresh commands during the ramp and latched again
    (the host latched on it too: `rig reported e-stop`), the re-arm lost."""
    hold, ramp = 100, 20  # periods at 2 kHz: the punctual host is never held past it
    stale_v = 7.5  # [V] the late REARM command's: no answer of the PD is this
    rearmed: list[int] = []

    def host(run: Run, s: rp.Sample) -> bool:
        link = run.link
        if s.step >= 200 and not link.estopped and not rearmed:
            link.estop("the test's e-stop")
        elif link.estopped and s.step >= 240 and not rearmed:
            # Late at its re-arm: the rig has run on two holds when the REARM answers s.
            assert wait_until(lambda: run.emu.plant.k > s.step + 2 * hold + 1, 30.0)
            if link.rearm():
                rearmed.append(s.step)
                link.send_command(s.step, stale_v)
                # Nothing more until the rig has stepped on after taking it: the REARM alone.
                assert wait_until(lambda: not run.emu.estop, 30.0), "the REARM was not taken"
                k = run.emu.plant.k
                assert wait_until(lambda: run.emu.plant.k > k + 1, 30.0)
            return False
        # Re-armed, it drops the samples it is late for, as a host catching up must: it
        # answers none more than half the hold old. It answered its backlog in order, and
        # its first command in time came exactly at the hold's edge (100 periods late,
        # measured in 3 of 3 runs, at period 475-483), so one period more of delay landed
        # the rod: CI's "ramped at [485]", with 0 stalls of 5 ms.
        return not rearmed or run.emu.plant.k - s.step <= hold // 2

    with rig_and_host(
        {"sample_timeout": 0.5},  # late polls here do not make the host send 0 V (stale)
        mode="realtime",
        scenario="none",
        command_hold=hold * 0.0005,
        safe_ramp=ramp * 0.0005,
    ) as run:
        plant = RecordingPlant(run.emu.p, run.emu.guard)
        run.emu.plant = plant
        # 1 s: the rig still runs when a starved host (nice 19 beside busy loops) re-arms.
        drive(run, 1.0, hook=host, idle_zero=False)
    emu, us, states = run.emu, plant.us, plant.states
    assert rearmed, "the host never re-armed"
    k0 = next((k for k in range(rearmed[0], len(states)) if states[k] != ESTOP), None)
    assert k0 is not None, "the stale REARM never cleared the latch"
    assert RAMP not in states, (
        f"ramped from a stale command at {entered(states, RAMP)}; latched again:"
        f" {emu.estop}, the host: {run.link.estop_reason!r}"
    )
    assert emu.stale_commands >= 1 and emu.guard.watchdog_trips == 0, run.lines
    # Released: from then on each period the host's command the sample names (one
    # answering a sample after the re-arm), or none and 0 V (idle), never the stale one.
    by = {s.step: s for s in run.samples}
    sent = {step: v for step, v, _ in run.sent}
    shown = {k: by[k + 1].command_step for k in range(k0, len(us)) if k + 1 in by}
    driven = [k for k, step in shown.items() if step != rp.NO_STEP]
    assert driven and all(shown[k] >= rearmed[0] for k in driven), (rearmed, shown)
    assert [us[k] for k in driven] == [sent[shown[k]] for k in driven]
    assert all(us[k] == 0.0 and states[k] == IDLE for k in shown if k not in driven)
    assert any(u != 0.0 for u in us[k0:]) and not any(u == stale_v for u in us)
    assert not any(by[k].status & rp.ST_ESTOP for k in range(k0, max(by) + 1))
    assert not emu.estop and not run.link.estopped and not run.link.rearm_pending
    assert emu.counters.watchdog_trips == 0 and run.link.counters.rig_estops == 0
    assert any("e-stop cleared by host" in line for line in run.lines)
    assert in_gap(run)


def test_a_long_silence_latches_the_rig_instead_of_lifting_the_model_again(
    fast_thread_switch: None,
) -> None:
    """A 0.1 s tx silence: the host, stale, answers its last sample with 0 V all along.
    Those commands answer an ever older sample, so past the hold they are not fresh: the
    rig ramps (from 0 V) and latches, and the host's commands after the silence do not
    lift the model (before: the first one was applied at once, no re-arm)."""
    faults = FaultConfig(silence_s=0.1)
    with rig_and_host(
        mode="realtime", faults=faults, silence_at=0.1, command_hold=0.01, safe_ramp=0.01
    ) as run:
        drive(run, 0.4)
    steps = [s.step for s in run.samples]
    gap, end = max((b - a, b) for a, b in itertools.pairwise(steps))
    assert gap > 41  # longer than hold and ramp: 41 periods
    after = [s for s in run.samples if s.step >= end]
    assert after and all(s.status & rp.ST_ESTOP and s.voltage == 0.0 for s in after)
    assert run.emu.estop and run.emu.counters.watchdog_trips == 1
    assert run.link.estopped and run.link.estop_reason == "rig reported e-stop"
    assert any("command watchdog" in line and "0 V until re-armed" in line for line in run.lines)


def test_a_gone_host_leaves_the_rig_idle_at_zero_volt_until_a_host_comes(
    fast_thread_switch: None,
) -> None:
    """Issue 25: the host drives, then leaves without a word (its HELLO every 60 s). Past
    the hold and ramp the rig latches 0 V, and host_gone later says so in one line and
    idles: no step of the model, next to no CPU, until a restarted host's handshake
    resumes it at the step where it stood, still latched. Before, it stepped the model at
    0 V at 2 kHz, sending every sample to nobody, for as long as it ran."""
    with rig_and_host(
        {"hello_interval": 60.0},
        mode="realtime",
        scenario="none",
        command_hold=0.01,
        safe_ramp=0.01,
        host_gone=0.2,
    ) as run:
        emu, link = run.emu, run.link
        ctl = PdLoop(emu.p)
        t = threading.Thread(target=emu.run)
        t.start()
        try:

            def host_until_gone() -> bool:
                for s in link.poll():
                    if s.step < 400:  # 0.2 s of driving, then silence
                        link.send_command(s.step, ctl(s.measured_position, s.measured_current))
                return any("host gone" in line for line in run.lines)

            assert wait_until(host_until_gone, 60.0, poll_s=0.0002), run.lines
            gone = next(line for line in run.lines if "host gone" in line)
            k = emu.plant.k
            assert f"idle at step {k}, the model not stepped" in gone, gone
            assert "coil at 0 V and latched (command watchdog" in gone, gone
            assert emu.estop and emu.counters.host_gone == 1
            # Idle for five of its STATUS periods (0.1 s each): no step, little CPU.
            clock = time.pthread_getcpuclockid(t.ident)  # type: ignore[arg-type]
            cpu0, wall0, sent0 = time.clock_gettime(clock), time.monotonic(), emu.counters
            sent0_n = sent0.datagrams_sent
            assert wait_until(lambda: emu.counters.datagrams_sent >= sent0_n + 5, 30.0)
            cpu, wall = time.clock_gettime(clock) - cpu0, time.monotonic() - wall0
            assert emu.plant.k == k and emu.counters.samples_sent == sent0.samples_sent
            assert cpu < 0.1 * wall, (cpu, wall)
            print(f"idle rig: {cpu * 1e3:.1f} ms CPU in {wall * 1e3:.0f} ms, at step {k}")
            # A host restarts on the same port: the handshake wakes the rig, latched.
            port = link.address[1]
            link.close()
            run.link = link = RigLink(LinkConfig(bind_port=port, rig_port=emu.address[1]), KEYS)
            first: list[rp.Sample] = []

            def sampled() -> bool:
                first.extend(link.poll())
                return bool(first)

            assert wait_until(sampled, 30.0, poll_s=0.0005), run.lines
            assert first[0].step == k and first[0].status & rp.ST_ESTOP
            back = next(line for line in run.lines if "host heard again" in line)
            assert f"resuming at step {k}, 0 V latched until the host re-arms" in back, back
            assert sum("host gone" in line for line in run.lines) == 1
        finally:
            emu.stop()
            t.join(10)
        assert not t.is_alive()


def test_a_gone_host_in_lockstep_idles_the_rig_after_host_gone() -> None:
    """Lockstep: the host answers 100 steps and leaves; the rig steps the timeouts at 0 V
    only until host_gone, then idles (before: a 0 V step every lockstep_timeout, for
    ever)."""
    with rig_and_host(
        {"hello_interval": 60.0}, scenario="none", lockstep_timeout=0.05, host_gone=0.3
    ) as run:
        emu, link = run.emu, run.link
        ctl = PdLoop(emu.p)
        t = threading.Thread(target=emu.run)
        t.start()
        try:

            def host_until_gone() -> bool:
                for s in link.poll():
                    if s.step < 100:  # 100 steps answered, then silence
                        link.send_command(s.step, ctl(s.measured_position, s.measured_current))
                return emu.counters.host_gone == 1

            assert wait_until(host_until_gone, 60.0, poll_s=0.0002), run.lines
            k, timeouts = emu.plant.k, emu.counters.lockstep_timeouts
            assert 1 <= timeouts <= 0.3 / 0.05 + 2, timeouts
            assert f"idle at step {k}" in next(ln for ln in run.lines if "host gone" in ln)
            sent = emu.counters.datagrams_sent
            assert wait_until(lambda: emu.counters.datagrams_sent >= sent + 3, 30.0)
            assert emu.plant.k == k and emu.counters.lockstep_timeouts == timeouts
        finally:
            emu.stop()
            t.join(10)
        assert not t.is_alive()


# -- e-stop, limits, control message -----------------------------------------------------------
def test_estop_through_the_link_latches_the_rig_until_rearmed() -> None:
    def operator(run: Run, s: rp.Sample) -> bool:
        if s.step == 100:
            run.link.estop()
        if s.step == 200:
            assert run.link.rearm()
        return True

    with rig_and_host(scenario="none", lockstep_timeout=2.0) as run:
        drive(run, 0.3, hook=operator)
    by = {s.step: s for s in run.samples}
    assert all(by[k].status & rp.ST_ESTOP and by[k].voltage == 0.0 for k in range(102, 201))
    assert not by[100].status & rp.ST_ESTOP and not any(
        by[k].status & rp.ST_ESTOP for k in range(205, 600)
    )
    assert any(by[k].voltage != 0.0 for k in range(205, 600))
    assert any("e-stop latched by host" in line for line in run.lines)
    assert any("e-stop cleared by host" in line for line in run.lines)
    assert not run.link.estopped and not run.link.rearm_pending and in_gap(run)


class RawHost:
    """A host made of a socket and an Endpoint: answers the rig's handshake itself."""

    def __init__(self, keys: rp.Keys = KEYS) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5)
        self.ep = rs.Endpoint(keys, rp.ROLE_HOST, (rp.Sample, rp.Status), RATE)
        self.seq = 0
        self.rig: tuple[str, int] | None = None

    def send(self, msg: rp.Message, sock: socket.socket | None = None) -> bytes:
        assert self.rig is not None
        data = self.ep.encode(msg._replace(seq=self.seq))
        self.seq += 1
        (sock or self.sock).sendto(data, self.rig)
        return data

    def hello(self) -> bytes:
        return self.send(self.ep.hello(0, 500_000, 1000, 110.0))

    def next_sample(self) -> rp.Sample:
        """The next SAMPLE from the rig, doing the handshake on the way."""
        while True:
            msg = self.ep.decode(self.sock.recv(2048))
            self.ep.receive(msg, 0)
            if self.ep.reply_due:
                self.hello()
            if isinstance(msg, rp.Sample):
                return msg

    def close(self) -> None:
        self.sock.close()


def test_rig_clamps_and_needs_enable_and_the_right_sender() -> None:
    lines: list[str] = []
    emu = RigEmulator(
        EmulatorConfig(
            preset="rig", mode="lockstep", port=0, host_port=9, lockstep_timeout=0.05, key=KEY
        ),
        log=lines.append,
    )
    host = RawHost()
    host.rig = emu.address
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    emu.set_host(*host.sock.getsockname())
    host.hello()
    t = threading.Thread(target=emu.run, kwargs={"duration": 0.003})
    t.start()
    answers = [
        (500.0, rp.CMD_ENABLE),
        (-1e6, rp.CMD_ENABLE),
        (50.0, 0),
        (12.0, rp.CMD_ENABLE),
        None,
        (0.0, rp.CMD_ENABLE),
    ]
    samples = []
    try:
        while len(samples) < 6:
            msg = host.next_sample()
            samples.append(msg)
            answer = answers[msg.step]
            if answer is None:  # from a stranger (with the key!): rejected, the step times out
                host.send(rp.Command(msg.step, 10.0, 0, 0, rp.CMD_ENABLE), stranger)
            else:
                host.send(rp.Command(msg.step, answer[0], 0, 0, answer[1]))
    finally:
        t.join(5)
        host.close()
        stranger.close()
        emu.close()
    got = [
        (s.voltage, s.status & (rp.ST_VOLTAGE_LIMITED | rp.ST_DISARMED | rp.ST_WATCHDOG))
        for s in samples[1:]
    ]
    assert got == [
        (110.0, rp.ST_VOLTAGE_LIMITED),
        (-110.0, rp.ST_VOLTAGE_LIMITED),
        (0.0, rp.ST_DISARMED),
        (12.0, 0),
        (0.0, rp.ST_WATCHDOG),
    ]
    assert emu.counters.commands_rejected == 1 and emu.counters.clamped == 2


def test_fault_control_message_at_run_time() -> None:
    def operator(run: Run, s: rp.Sample) -> bool:
        if s.step == 100:
            send_fault(FaultConfig(duplicate=1.0), *run.emu.address, KEYS)
        if s.step == 300:
            send_fault(FaultConfig(), *run.emu.address, KEYS)
        return True

    with rig_and_host(scenario="none", lockstep_timeout=2.0) as run:
        drive(run, 0.25, hook=operator)
    assert run.emu.counters.fault_messages == 2
    assert any("faults set: tx duplicate=1 seed=1 (tx)" in line for line in run.lines)
    assert any("faults set: none" in line for line in run.lines)
    assert 150 <= run.link.counters.duplicate <= 250
    flagged = [s.step for s in run.samples if s.status & rp.ST_FAULT_INJECTION]
    assert flagged and 100 <= min(flagged) and max(flagged) <= 302


def test_fault_settings_are_validated() -> None:
    with pytest.raises(ValueError, match=r"drop=1.5 is out of range \[0, 1\]"):
        FaultConfig(drop=1.5)
    with pytest.raises(ValueError, match="delay_ms"):
        FaultConfig(delay_ms=math.inf)
    with pytest.raises(ValueError, match="mode='fast' is out of range: allowed one of realtime"):
        RigEmulator(EmulatorConfig(mode="fast", port=0))
    with pytest.raises(ValueError, match="mass=50.0 is out of range"):
        RigEmulator(EmulatorConfig(overrides={"mass": 50.0}, port=0))


# -- command line ---------------------------------------------------------------------------
def emulator_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "msbs_rig.emulator_cli", *args]


ENV = {
    **os.environ,
    "PYTHONPATH": os.pathsep.join(
        [str(Path(msbs_rig.__file__).resolve().parent.parent), os.environ.get("PYTHONPATH", "")]
    ),
}


def cli(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        emulator_cmd(*args), capture_output=True, text=True, env=ENV, timeout=timeout
    )


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> str:
    """KEY in a key file as an operator keeps it (mode 0600)."""
    path = tmp_path_factory.mktemp("key") / "rig.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    return str(path)


def test_cli_help() -> None:
    r = cli("--help")
    assert r.returncode == 0
    for flag in (
        "--preset",
        "--scenario",
        "--set",
        "--mode",
        "--inject",
        "--drop",
        "--silence",
        "--host-port",
        "--duration",
        "--command-hold",
        "--safe-ramp",
    ):
        assert flag in r.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "mass=99"], "mass='99' is out of range: allowed [0.001, 10] kg"),
        (["--set", "bogus=1"], "unknown parameter 'bogus'"),
        (["--set", "mass"], "expected name=value, got 'mass'"),
        (["--drop", "2"], "drop=2.0 is out of range [0, 1]"),
        (["--scenario", "hurricane"], "invalid choice: 'hurricane'"),
        (["--duration", "-1"], "duration=-1.0 must be a positive"),
        (["--command-hold", "2"], "command_hold=2.0 is out of range: allowed [0, 1] s"),
        (["--safe-ramp", "-1"], "safe_ramp=-1.0 is out of range: allowed [0, 10] s"),
    ],
)
def test_cli_rejects_bad_settings_naming_them(args: list[str], message: str) -> None:
    r = cli(*args)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr


def test_cli_runs_for_duration_and_reports_a_busy_port(key_file: str) -> None:
    port = free_port()
    r = cli(
        "--port",
        str(port),
        "--host-port",
        str(free_port()),
        "--duration",
        "0.1",
        "--scenario",
        "step",
        "--set",
        "mass=0.08",
        "--key-file",
        key_file,
    )
    assert r.returncode == 0, r.stderr
    out = r.stdout.splitlines()
    assert out[0].startswith("[rig] realtime mode, preset paper-sim, scenario step")
    assert out[-1].startswith("[rig] stopped at step 200 ")
    assert len(out) < 20  # state changes, not cycles
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        r = cli("--port", str(busy.getsockname()[1]), "--duration", "0.1", "--key-file", key_file)
    assert r.returncode == 1 and "cannot bind" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_exits_cleanly_on_signal(sig: signal.Signals, key_file: str) -> None:
    proc = subprocess.Popen(
        emulator_cmd(
            "--port", str(free_port()), "--host-port", str(free_port()), "--key-file", key_file
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    assert proc.stdout is not None
    first = proc.stdout.readline()  # running
    assert first.startswith("[rig] realtime mode")
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert "[rig] stopped at step" in out


def test_cli_inject_reaches_a_running_emulator(key_file: str) -> None:
    with rig_and_host(scenario="none", lockstep_timeout=2.0) as run:

        def operator(run: Run, s: rp.Sample) -> bool:
            if s.step == 50:
                r = cli(
                    "--inject",
                    "--duplicate",
                    "1",
                    "--fault-direction",
                    "both",
                    "--fault-seed",
                    "9",
                    "--port",
                    str(run.emu.address[1]),
                    "--key-file",
                    key_file,
                )
                assert r.returncode == 0 and "sent FAULT" in r.stdout
            return True

        drive(run, 0.05, hook=operator)
    assert any(
        "faults set: tx duplicate=1 seed=9 (both); rx duplicate=1 seed=10 (both)" in line
        for line in run.lines
    )


def test_cli_makes_a_key_and_refuses_a_missing_or_unsafe_one(tmp_path: Path) -> None:
    path = tmp_path / "keys" / "rig.key"
    r = cli("--make-key", str(path))
    assert r.returncode == 0 and f"wrote a new rig key to {path} (mode 0600)" in r.stdout
    assert path.stat().st_mode & 0o777 == 0o600 and len(rp.load_key(path)) == 32
    r = cli("--make-key", str(path))
    assert r.returncode == 1 and "exists already: not overwritten" in r.stderr
    r = cli("--key-file", str(tmp_path / "none.key"), "--duration", "0.01")
    assert (
        r.returncode == 2
        and "does not exist: generate one with `rig_emulator --make-key" in r.stderr
        and "Traceback" not in r.stderr
    )
    path.chmod(0o644)
    r = cli("--key-file", str(path), "--duration", "0.01")
    assert r.returncode == 2 and "run `chmod 600" in r.stderr and "Traceback" not in r.stderr


# -- authentication at the rig ---------------------------------------------------------------
def test_fault_datagrams_need_loopback_the_key_and_a_fresh_stamp() -> None:
    """Issue 12: the emulator took FAULT datagrams from any address. Now only from a
    loopback address, tagged with the key, stamped within 10 s and newer than the last."""
    lines: list[str] = []
    emu = RigEmulator(EmulatorConfig(port=0, key=KEY), log=lines.append)
    try:

        def fault(cfg: FaultConfig, keys: rp.Keys = KEYS, stamp: int | None = None) -> bytes:
            return rp.encode(cfg.to_message(0, time.time_ns() if stamp is None else stamp), keys)

        now = time.monotonic_ns()
        good = fault(FaultConfig(drop=0.5))
        emu._on_fault_datagram(good, ("192.0.2.7", 40000), now)  # off the machine
        emu._on_fault_datagram(fault(FaultConfig(drop=0.5), OTHER_KEYS), ("127.0.0.1", 1), now)
        emu._on_fault_datagram(
            fault(FaultConfig(drop=0.5), stamp=time.time_ns() - 60 * 10**9), ("127.0.0.1", 1), now
        )
        assert emu.counters.faults_refused == 3 and not emu.tx_faults.cfg.active
        emu._on_fault_datagram(good, ("127.0.0.1", 1), now)
        assert emu.counters.fault_messages == 1 and emu.tx_faults.cfg.drop == 0.5
        emu._on_fault_datagram(fault(FaultConfig()), ("127.0.0.1", 1), now)
        emu._on_fault_datagram(good, ("127.0.0.1", 1), now)  # replayed
        assert emu.counters.faults_refused == 4 and not emu.tx_faults.cfg.active
        assert any("not from a loopback address" in line for line in lines)
        assert any("stale or replayed" in line for line in lines)
    finally:
        emu.close()


def test_a_fault_recorded_before_a_restart_is_refused_after_it() -> None:
    """Issue 22: the last FAULT's stamp started at 0 in every run, so a FAULT recorded
    up to 10 s before an emulator restart was accepted once after it. A FAULT must now
    be stamped after the run started."""
    first = RigEmulator(EmulatorConfig(port=0, key=KEY), log=lambda _: None)
    recorded = rp.encode(FaultConfig(drop=1.0).to_message(0, time.time_ns()), KEYS)
    try:
        first._on_fault_datagram(recorded, ("127.0.0.1", 1), time.monotonic_ns())
        assert first.counters.fault_messages == 1 and first.tx_faults.cfg.drop == 1.0
    finally:
        first.close()
    lines: list[str] = []
    second = RigEmulator(EmulatorConfig(port=0, key=KEY), log=lines.append)  # the restart
    try:
        second._on_fault_datagram(recorded, ("127.0.0.1", 1), time.monotonic_ns())
        assert second.counters.fault_messages == 0 and second.counters.faults_refused == 1
        assert not second.tx_faults.cfg.active
        assert any("stale or replayed" in line for line in lines)
        fresh = rp.encode(FaultConfig(drop=0.25).to_message(0, time.time_ns()), KEYS)
        second._on_fault_datagram(fresh, ("127.0.0.1", 1), time.monotonic_ns())
        assert second.counters.fault_messages == 1 and second.tx_faults.cfg.drop == 0.25
    finally:
        second.close()


def test_a_withheld_hello_cannot_lock_the_rig_out_of_the_live_bridge() -> None:
    """Issue 22, end to end: a host run's HELLO that answers the rig is withheld; the
    run dies; the next one (the bridge) binds and runs the loop. One replay of the
    withheld HELLO from the host's address made the rig bind the dead run and reject
    every command of the live one (260 in 3.2 s, lockstep timeouts at 0 V) until a
    restart. Now it is an old session's HELLO and the loop does not notice it."""
    lines: list[str] = []
    emu = RigEmulator(
        EmulatorConfig(
            preset="rig",
            scenario="none",
            mode="lockstep",
            port=0,
            host_port=9,
            lockstep_timeout=0.3,
            key=KEY,
        ),
        log=lines.append,
    )
    dead = RawHost()
    dead.rig = emu.address
    emu.set_host(*dead.sock.getsockname())
    try:
        dead.hello()
        # The rig's receive path, run here before its loop starts: it answers at once.
        assert wait_until(
            lambda: emu._drain(time.monotonic_ns()) or emu.counters.unbound_hellos == 1, 10.0
        )
        dead.ep.receive(dead.ep.decode(dead.sock.recv(2048)), 0)
        assert dead.ep.bound and dead.ep.reply_due
        withheld = dead.ep.encode(dead.ep.hello(0, 500_000, 1000, 110.0)._replace(seq=dead.seq))
    finally:
        dead.close()  # the host run dies
    link = RigLink(LinkConfig(bind_port=0, rig_port=emu.address[1], sample_timeout=0.5), KEYS)
    emu.set_host(*link.address)
    run = Run(emu, link, lines)

    replayed: list[int] = []

    def attacker(run: Run, s: rp.Sample) -> bool:
        if s.step == 20 and not replayed:
            replayed.append(s.step)
            run.link.sock.sendto(withheld, run.emu.address)  # from the host's address
        return True

    try:
        drive(run, 0.03, hook=attacker)
    finally:
        link.close()
        emu.close()
    c = emu.counters
    assert replayed and c.old_sessions == 1
    assert c.resyncs == 0 and not any("host restarted" in line for line in lines)
    assert emu.endpoint.peer == link.nonce and emu.endpoint.sessions == 1
    assert c.commands_rejected == 0 and c.commands_accepted >= 60
    assert run.samples[-1].step == 59 and emu.plant.k == 60 and link.counters.bad_tag == 0
    assert in_gap(run)


def test_the_rig_takes_nothing_without_the_key_or_the_session() -> None:
    """A host without the key gets no session, so no sample and no command; a host with
    the key gets them. The stranger's datagrams are counted as rejected."""
    emu = RigEmulator(
        EmulatorConfig(
            preset="rig", mode="lockstep", port=0, host_port=9, lockstep_timeout=0.02, key=KEY
        ),
        log=lambda _: None,
    )
    forger = RawHost(OTHER_KEYS)
    forger.rig = emu.address
    emu.set_host(*forger.sock.getsockname())
    t = threading.Thread(target=emu.run, kwargs={"duration": 0.01})
    t.start()
    try:
        forger.hello()
        forger.sock.settimeout(0.3)
        got = []
        with pytest.raises(TimeoutError):
            while True:  # only HELLOs come, and they fail the forger's tag check
                data = forger.sock.recv(2048)
                got.append(data[5])
                with pytest.raises(rp.BadTag):
                    forger.ep.decode(data)
        assert got and set(got) == {rp.HELLO}
        assert emu.counters.commands_rejected >= 1 and emu.counters.samples_sent == 0
        assert emu.plant.k == 0 and not emu.endpoint.bound
    finally:
        emu.stop()
        t.join(5)
        forger.close()
        emu.close()


def test_the_rigs_own_estop_holds_until_released_there_and_rearmed() -> None:
    """The rig's e-stop button: 0 V, `local_estop`; the host latches, its re-arm is
    refused and no REARM reaches the rig; after the release at the rig, the host's
    re-arm clears the rig's latch."""

    def operator(run: Run, s: rp.Sample) -> bool:
        if s.step == 100:
            run.emu.press_estop()
        if s.step == 200:
            assert not run.link.rearm() and "own e-stop" in (run.link.rearm_refusal() or "")
            run.emu.release_estop()
        if s.step == 210:
            assert run.link.rearm(), run.link.rearm_refusal()
        return True

    with rig_and_host(scenario="none", lockstep_timeout=2.0) as run:
        drive(run, 0.3, hook=operator)
    by = {s.step: s for s in run.samples}
    assert all(by[k].status & rp.ST_LOCAL_ESTOP and by[k].voltage == 0.0 for k in range(102, 200))
    assert all(by[k].status & rp.ST_ESTOP and by[k].voltage == 0.0 for k in range(102, 211))
    assert not any(by[k].status & rp.ST_ESTOP for k in range(215, 600))
    assert any("local e-stop pressed" in line for line in run.lines)
    assert any("e-stop cleared by host" in line for line in run.lines)
    assert run.link.counters.rig_estops == 1 and not run.link.estopped
