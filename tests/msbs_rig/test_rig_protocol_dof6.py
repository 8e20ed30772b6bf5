"""Rig protocol version 4 (ten coils and C1's pose): codec, negotiation, bad input, and the
6-DOF emulator against RigLink6 in lockstep (equal to the offline loop) and real time
(the watchdog lands all ten coils)."""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NamedTuple

import pytest
from conftest import wait_until
from host_witness import retried_on_host_stall
from rig_doubles import KEY, KEYS, OTHER_KEYS, RATE, SESSION

from msbs.sixdof.step import SixDofLoop
from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig import session as rs
from msbs_rig.emulator_dof6 import Emulator6Config, RigEmulator6
from msbs_rig.faults import FaultConfig
from msbs_rig.link import LinkConfig, LinkState
from msbs_rig.link_dof6 import DROP_REASONS, RigLink6

C10 = p6.codec(10)
SAMPLE = p6.Sample6(
    123,
    (0.1222175, -1.425e-4, 1.675e-4, -1.325e-3, 1.45e-3),
    0b10111,  # pitch invalid
    tuple(0.5 * j - 2.25 for j in range(10)),
    tuple(-110.0 + 22.0 * j for j in range(10)),
    122,
    rp.ST_CCD_INVALID | rp.ST_VOLTAGE_LIMITED,
    77,
    987654321,
)
COMMAND = p6.Command6(123, tuple(math.pi * j - 13.0 for j in range(10)), 78, 55, rp.CMD_ENABLE)


# -- codec -----------------------------------------------------------------------------------
@pytest.mark.parametrize("msg", [SAMPLE, COMMAND], ids=["sample", "command"])
def test_both_datagrams_round_trip_bit_exact(msg: p6.Sample6 | p6.Command6) -> None:
    data = C10.encode(msg, KEYS, SESSION)
    assert len(data) == C10.sizes[type(msg).__name__[:-1].upper()]
    back = C10.decode(data, KEYS, SESSION)
    assert back == msg
    assert C10.encode(back, KEYS, SESSION) == data  # bit for bit, both ways
    assert data[4] == p6.VERSION and data[:4] == b"MSBS"
    assert p6.decode_any(data, KEYS, SESSION) == msg


def test_the_layout_is_the_documented_one() -> None:
    assert C10.sizes == {"SAMPLE": 258, "COMMAND": 125, "HELLO": 111, "STATUS": 68}
    data = C10.encode(COMMAND, KEYS, SESSION)
    assert struct.unpack_from("<QB10d", data, 20) == (123, 10, *COMMAND.voltages)
    s = C10.encode(SAMPLE, KEYS, SESSION)
    f = struct.unpack_from("<QB5dB10d10dQI", s, 20)
    assert f[:2] == (123, 10) and f[2:7] == SAMPLE.pose and f[7] == 0b10111
    assert SAMPLE.measured_pose[3] != SAMPLE.measured_pose[3]  # NaN on the invalid axis
    assert SAMPLE.valid == [True, True, True, False, True]


def test_version_3_datagrams_still_decode_unchanged() -> None:
    v3 = rp.Sample(12, 0.156, -3.5, 42.0, 11, 0, 7, 123456789)
    data = rp.encode(v3, KEYS, SESSION)
    assert p6.decode_any(data, KEYS, SESSION) == v3 == rp.decode(data, KEYS, SESSION)


def bad(data: bytes, codec: p6.Codec = C10) -> rp.ProtocolError:
    with pytest.raises(rp.ProtocolError) as e:
        codec.decode(data, KEYS, SESSION)
    return e.value


def test_bad_inputs_name_what_was_wrong() -> None:
    good = C10.encode(COMMAND, KEYS, SESSION)
    e = bad(good[:-3])
    assert type(e) is rp.Truncated and "COMMAND of 122 bytes, expected 125" in str(e)
    e = bad(good + b"\0")
    assert type(e) is rp.Oversized and "126 bytes, expected 125" in str(e)
    one = p6.codec(1).encode(p6.Command6(1, (2.0,), 1, 0, rp.CMD_ENABLE), KEYS, SESSION)
    e = bad(one)
    assert type(e) is p6.WrongCoils and "size of 1 coil" in str(e) and "has 10" in str(e)
    forged = bytearray(good)
    forged[30] ^= 1
    e = bad(bytes(forged))
    assert type(e) is rp.BadTag and "authentication tag does not match" in str(e)
    e = bad(C10.encode(COMMAND, OTHER_KEYS, OTHER_KEYS.session(0x1111, 0x2222)))
    assert type(e) is rp.BadTag
    nan = bytearray(good[: -rp.TAG_SIZE])
    struct.pack_into("<d", nan, 29 + 3 * 8, math.nan)
    e = bad(rp.seal(nan, KEYS, SESSION))  # a key holder's NaN
    assert type(e) is rp.BadValue and "non-finite voltages[3]=nan" in str(e)
    count = bytearray(good[: -rp.TAG_SIZE])
    count[28] = 9
    e = bad(rp.seal(count, KEYS, SESSION))
    assert type(e) is p6.WrongCoils and "coil count 9" in str(e)
    with pytest.raises(rp.BadValue, match=r"non-finite voltages\[0\]=nan"):
        C10.encode(COMMAND._replace(voltages=(math.nan,) * 10), KEYS, SESSION)
    with pytest.raises(p6.WrongCoils, match="9 voltages, this session has 10"):
        C10.encode(COMMAND._replace(voltages=(0.0,) * 9), KEYS, SESSION)
    with pytest.raises(rp.BadValue, match="ccd_invalid clear but pose_valid"):
        C10.encode(SAMPLE._replace(status=0), KEYS, SESSION)
    e = bad(bytes([*good[:4], 9, *good[5:]]))
    assert type(e) is rp.BadVersion and "version 9 is not spoken here" in str(e)


def test_the_link_counts_each_bad_input_by_name() -> None:
    with pair() as (host, rig):
        handshake(host, rig)
        sample = p6.Sample6(0, (0.1,) * 5, 31, (0.0,) * 10, (0.0,) * 10, 0, 0, seq=50)
        good = rig.ep.encode(sample)
        nan = bytearray(good[: -rp.TAG_SIZE])
        struct.pack_into("<d", nan, 69, math.nan)  # currents[0]
        one = p6.codec(1).encode(
            p6.Sample6(0, (0.1,) * 5, 31, (0.0,), (0.0,), 0, 0), KEYS, rig.ep.mac
        )
        for data in (
            good[:-1],
            good + b"x",
            good[:-1] + bytes([good[-1] ^ 1]),
            rp.seal(nan, KEYS, rig.ep.mac),
            one,
            good,
        ):
            rig.sock.sendto(data, host.address)
        assert wait_until(lambda: polled(host, 6), 10.0)
        c = host.counters
        assert (c["truncated"], c["oversized"], c["bad_tag"]) == (1, 1, 1)
        assert (c["bad_value"], c[p6.WRONG_COILS], c["samples"]) == (1, 1, 1)
        assert host.consistent()


# -- negotiation -----------------------------------------------------------------------------
def hello(ep: rs.Endpoint, now: int = 0) -> rp.Hello | p6.Hello6:
    if ep.role == rp.ROLE_HOST:
        return ep.hello(0, 500_000, 1000, 110.0, now_ns=now)
    return ep.hello(1, 500_000, 1000, 110.0, 50.0, 0.0, 0.3, now_ns=now)


def shake(a: rs.Endpoint, b: rs.Endpoint, rounds: int = 4) -> list[str]:
    """Exchange HELLOs a -> b -> a ... ; the verdicts (or the decode error's class)."""
    out = []
    for r in range(rounds):
        src, dst = (a, b) if r % 2 == 0 else (b, a)
        _, data = src.encode_next(hello(src, r))  # type: ignore[arg-type]
        try:
            out.append(dst.receive(dst.decode(data), r))
        except rp.ProtocolError as e:
            out.append(type(e).__name__ + ": " + str(e))
    return out


def ep6(role: int, coils: int = 10) -> p6.Endpoint6:
    kinds = (p6.Command6,) if role == rp.ROLE_RIG else (p6.Sample6, rp.Status)
    return p6.Endpoint6(KEYS, role, kinds, RATE, coils=coils)


def ep3(role: int) -> rs.Endpoint:
    kinds = (rp.Command,) if role == rp.ROLE_RIG else (rp.Sample, rp.Status)
    return rs.Endpoint(KEYS, role, kinds, RATE)


def test_two_version_4_sides_of_ten_coils_bind() -> None:
    host, rig = ep6(rp.ROLE_HOST), ep6(rp.ROLE_RIG)
    verdicts = shake(host, rig, 5)
    assert rs.BOUND in verdicts and host.bound and rig.bound and host.peer == rig.nonce


@pytest.mark.parametrize("v4_role", [rp.ROLE_RIG, rp.ROLE_HOST], ids=["v4-rig", "v4-host"])
def test_a_version_3_peer_is_refused_by_name_both_ways(v4_role: int) -> None:
    new = ep6(v4_role)
    old = ep3(rp.ROLE_HOST if v4_role == rp.ROLE_RIG else rp.ROLE_RIG)
    verdicts = shake(old, new, 4)
    # The version 4 side names the version 3 peer; the version 3 side refuses version 4.
    assert verdicts[0].startswith("PeerVersion: HELLO of protocol version 3 (the x-axis rig")
    assert "this side speaks version 4 with 10 coils" in verdicts[0]
    assert verdicts[1] == "BadVersion: protocol version 4 is not the supported version 3"
    assert not new.bound and not old.bound


@pytest.mark.parametrize("coils", [(1, 10), (10, 1)], ids=["host1-rig10", "host10-rig1"])
def test_another_coil_count_is_refused_by_name_both_ways(coils: tuple[int, int]) -> None:
    host, rig = ep6(rp.ROLE_HOST, coils[0]), ep6(rp.ROLE_RIG, coils[1])
    verdicts = shake(host, rig, 4)
    assert verdicts == [p6.WRONG_COILS] * 4
    assert f"the peer drives {coils[0]} coil(s), this side {coils[1]}" in rig.refusal
    assert f"the peer drives {coils[1]} coil(s), this side {coils[0]}" in host.refusal
    assert not host.bound and not rig.bound and rig.heard == 0  # nothing echoed either


# -- the emulator against RigLink6 -----------------------------------------------------------
class FakeRig6(NamedTuple):
    """A bare version 4 rig endpoint on a socket: raw datagrams to a RigLink6."""

    ep: p6.Endpoint6
    sock: socket.socket


@contextmanager
def pair() -> Iterator[tuple[RigLink6, FakeRig6]]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    cfg = LinkConfig(bind_port=0, rig_port=sock.getsockname()[1], sample_timeout=0.5)
    host = RigLink6(cfg, KEYS)
    try:
        yield host, FakeRig6(ep6(rp.ROLE_RIG), sock)
    finally:
        host.close()
        sock.close()


def polled(host: RigLink6, n: int) -> bool:
    host.poll()
    return host.counters["received"] >= n


def handshake(host: RigLink6, rig: FakeRig6) -> None:
    """HELLOs both ways until both are bound; then the host's counters start from 0."""

    def step() -> bool:
        host.poll()
        while select.select([rig.sock], [], [], 0.001)[0]:
            data, _ = rig.sock.recvfrom(2048)
            rig.ep.receive(rig.ep.decode(data), 0)
        _, h = rig.ep.encode_next(hello(rig.ep))  # type: ignore[arg-type]
        rig.sock.sendto(h, host.address)
        host.poll()
        return rig.ep.bound and host.endpoint.bound

    assert wait_until(step, 10.0)
    host.counters.update(dict.fromkeys(host.counters, 0))


@contextmanager
def rig6(**kw: object) -> Iterator[tuple[RigEmulator6, RigLink6, list[str]]]:
    lines: list[str] = []
    emu = RigEmulator6(Emulator6Config(port=0, host_port=9, key=KEY, **kw), log=lines.append)  # type: ignore[arg-type]
    lockstep = kw.get("mode") == "lockstep"
    link = RigLink6(
        LinkConfig(
            bind_port=0,
            rig_port=emu.address[1],
            sample_timeout=0.5 if lockstep else 0.01,
            lockstep=lockstep,
        ),
        KEYS,
    )
    emu.set_host(*link.address)
    try:
        yield emu, link, lines
    finally:
        link.close()
        emu.close()


def drive(
    emu: RigEmulator6,
    link: RigLink6,
    duration: float,
    answer: Callable[[p6.Sample6], tuple[float, ...] | None],
) -> list[p6.Sample6]:
    """Run the emulator for `duration` s of plant time in a thread; answer each sample."""
    samples: list[p6.Sample6] = []
    t = threading.Thread(target=emu.run, kwargs={"duration": duration})
    t.start()
    try:
        while t.is_alive():
            select.select([link], [], [], 0.0005)
            for s in link.poll():
                samples.append(s)
                u = answer(s)
                if u is not None:
                    link.send_command(s.step, u)
    finally:
        emu.stop()
        t.join(30)
    assert not t.is_alive()
    while select.select([link], [], [], 0.05)[0]:
        samples += link.poll()
    assert link.consistent()
    return samples


def test_lockstep_with_the_6dof_controller_equals_the_offline_loop() -> None:
    steps = 200
    with rig6(mode="lockstep", scenario="y-step") as (emu, link, _lines):
        values = emu.values
        host = SixDofLoop.from_values(values).controls  # the host's estimator + controller
        commands: dict[int, tuple[float, ...]] = {}

        def answer(s: p6.Sample6) -> tuple[float, ...] | None:
            if s.step in commands:  # a lockstep re-offer of sample 0 (same measurement)
                return commands[s.step]
            c = host.update(s.measured_pose, s.measured_currents, s.valid, s.current_valid)
            commands[s.step] = tuple(c.voltages)
            return commands[s.step]

        samples = drive(emu, link, steps * 5e-4, answer)
        assert emu.plant.k == steps and emu.counters.lockstep_timeouts == 0
    offline = SixDofLoop.from_values(values)
    by_step = {s.step: s for s in samples}
    assert sorted(by_step) == list(range(steps))
    for k in range(steps):
        p = offline.advance()
        s = by_step[k]
        assert (
            s.measured_pose == p.y
            or [a == b or (a != a and b != b) for a, b in zip(s.measured_pose, p.y, strict=True)]
            == [True] * 5
        ), k
        assert list(s.currents) == p.currents_measured, k
        assert list(commands[k]) == p.command.voltages, k
        if k + 1 in by_step:  # what the rig applied over period k (after the clamp)
            um = emu.u_max
            applied = [min(max(v, -um), um) for v in p.command.voltages]
            assert list(by_step[k + 1].voltages) == applied, k
            assert by_step[k + 1].command_step == k
    assert emu.plant.pose == offline.plant.pose  # the true pose after 200 steps, bit for bit
    assert emu.plant.in_gap and abs(emu.plant.pose[1]) < 1e-3  # held


@retried_on_host_stall()
def test_the_watchdog_lands_all_ten_coils_when_commands_stop() -> None:
    hold, ramp = 0.01, 0.02
    with rig6(mode="realtime", command_hold=hold, safe_ramp=ramp) as (emu, link, lines):
        host = SixDofLoop.from_values(emu.values).controls
        stop_at: list[int] = []

        def answer(s: p6.Sample6) -> tuple[float, ...] | None:
            if s.step >= 200:  # the host stops answering: 100 ms of plant time in
                stop_at[:] = stop_at or [s.step]
                return None
            c = host.update(s.measured_pose, s.measured_currents, s.valid, s.current_valid)
            return tuple(c.voltages)

        samples = drive(emu, link, 0.25, answer)
    after = [s for s in samples if s.step > stop_at[0] + 2]
    ramping = [s for s in after if s.status & rp.ST_WATCHDOG and not s.status & rp.ST_ESTOP]
    latched = [s for s in after if s.status & rp.ST_ESTOP]
    assert ramping and latched, lines
    assert emu.counters.watchdog_trips == 1 and emu.estop
    assert "command watchdog" in emu.guard.estop_reason
    # The ramp scales all ten together (one factor), down to 0 V on every coil. Judged on
    # every ramp sample the host received with a voltage left (a host stall can cost it
    # samples: the count of those received is in the message).
    start = ramping[0].step  # the held vector: the last one applied before the ramp
    held = next(
        s
        for s in reversed(samples)
        if s.step < start and not s.status & rp.ST_WATCHDOG and any(s.voltages)
    )
    energised = [s for s in ramping if any(s.voltages)]
    assert energised, f"no ramp sample with a voltage received ({len(ramping)} ramp samples)"
    for s in energised:
        ratios = {round(a / b, 9) for a, b in zip(s.voltages, held.voltages, strict=True) if b}
        assert len(ratios) == 1 and 0.0 < ratios.pop() < 1.0, (s.step, s.voltages)
    assert all(s.voltages == (0.0,) * 10 for s in latched[1:])
    assert all(s.command_step == rp.NO_STEP for s in latched[1:])
    assert any("ramping all 10 coils to 0 V" in line for line in lines)
    assert link.estopped  # the host latched on the rig's e-stop
    assert link.state() is not LinkState.WAITING


def test_the_host_estop_latches_ten_coils_and_rearm_clears_it() -> None:
    with rig6(mode="lockstep") as (emu, link, _lines):
        host = SixDofLoop.from_values(emu.values).controls
        seen: dict[int, tuple[float, ...]] = {}

        def answer(s: p6.Sample6) -> tuple[float, ...] | None:
            if s.step == 40:
                link.estop()
            if s.step == 80:
                assert link.rearm() == ""
            if s.step not in seen:
                c = host.update(s.measured_pose, s.measured_currents, s.valid, s.current_valid)
                seen[s.step] = tuple(c.voltages)
            return seen[s.step]

        samples = drive(emu, link, 0.06, answer)
    by = {s.step: s for s in samples}
    assert all(by[k].status & rp.ST_ESTOP for k in range(42, 81))
    assert all(by[k].voltages == (0.0,) * 10 for k in range(42, 81))
    assert not by[100].status & rp.ST_ESTOP and any(by[100].voltages)
    assert not emu.estop and not link.estopped


# -- fault injection on what the 6-DOF rig sends --------------------------------------------
def faulted_run(faults: FaultConfig) -> tuple[RigEmulator6, RigLink6, list[p6.Sample6]]:
    """1.5 s of the real-time rig at 200 Hz with `faults` on what it sends, the link
    answering every sample with 0 V (what the rod does is not the question here)."""
    with rig6(faults=faults, hello_interval=0.05, overrides={"control_period": 0.005}) as (
        emu,
        link,
        _lines,
    ):
        samples = drive(emu, link, 1.5, lambda s: (0.0,) * p6.COILS)
        return emu, link, samples


def refused(link: RigLink6) -> dict[str, int]:
    """The link's drops by reason, but the handshake's own: the rig's first HELLO, sent
    before it heard the host's, echoes no nonce (UNBOUND_HELLO, faults or not)."""
    c = link.counters
    return {r: c[r] for r in DROP_REASONS if c[r] and r != rs.UNBOUND_HELLO}


def test_corrupted_truncated_and_oversized_samples_are_each_refused_by_the_link() -> None:
    emu, link, samples = faulted_run(FaultConfig(corrupt=0.2, truncate=0.05, oversize=0.05))
    c = link.counters
    dropped = refused(link)
    # Every datagram the rig sent arrived; every one its faults changed was refused, by
    # its reason (the tag, the size, the header), none accepted. (An intact one refused:
    # no_session, a SAMPLE that came before the HELLO binding it, when that was refused.)
    faulted = emu.tx_faults.faulted
    assert c["received"] == emu.counters.datagrams_sent
    assert faulted > 10
    assert sum(dropped.values()) >= faulted, dropped
    assert c["accepted"] <= c["received"] - faulted
    assert set(dropped) <= set(p6.DECODE_REASON.values()), dropped  # no session verdict
    assert link.consistent()
    # The samples refused are the steps missing between the ones accepted: counted.
    steps = [s.step for s in samples]
    assert c["missed_steps"] > 0
    assert len(set(steps)) + c["missed_steps"] == steps[-1] - steps[0] + 1


def test_dropped_samples_are_counted_as_missed_steps() -> None:
    emu, link, samples = faulted_run(FaultConfig(drop=0.1, seed=7))
    c = link.counters
    steps = [s.step for s in samples]
    # Nothing arrived altered (no_session: a SAMPLE before the HELLO that binds its
    # session, when a HELLO was dropped, is the only refusal).
    assert set(refused(link)) <= {"no_session"}, refused(link)
    assert c["received"] == emu.counters.datagrams_sent  # what was not dropped arrived
    assert 0 < c["missed_steps"] <= emu.tx_faults.faulted
    assert len(set(steps)) + c["missed_steps"] == steps[-1] - steps[0] + 1
    assert emu.stats()["faulted"] == emu.tx_faults.faulted


def test_the_6dof_rig_refuses_faults_on_what_it_receives() -> None:
    with pytest.raises(ValueError, match=r"fault direction rx or both: .* \(tx\) so far"):
        Emulator6Config(port=0, key=KEY, faults=FaultConfig(drop=0.1, direction=rp.DIR_RX)).check()


def test_a_command_older_than_the_hold_never_reaches_the_ten_coils() -> None:
    # The one-axis rig's rule (emulator.RigEmulator._offer): a late REARM's stale voltage
    # was ramped on the landed coil and the rig latched again. Offered directly to the
    # guard's intake, so the test judges the rule, not a loaded machine's timing.
    with rig6() as (emu, _link, _lines):
        hold = emu.guard.hold_steps
        emu.plant.k = hold + 10  # the rig is past the hold of a command for period 0
        stale = p6.Command6(step=0, voltages=(5.0,) * 10, flags=rp.CMD_ENABLE)
        taken_before = emu.guard.cmd_k
        emu._offer(stale, 0, 0)
        assert emu.stale_commands == 1 and emu.guard.cmd_k == taken_before
        fresh = p6.Command6(step=hold + 10, voltages=(5.0,) * 10, flags=rp.CMD_ENABLE)
        emu._offer(fresh, hold + 10, 0)
        assert emu.stale_commands == 1 and emu.guard.cmd_k == hold + 10
        assert emu.stats()["stale_commands"] == 1
