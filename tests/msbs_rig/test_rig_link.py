"""RigLink, the host side of the rig link: handshake and authentication, validation,
staleness, e-stop and re-arm, clamping, fuzz."""

from __future__ import annotations

import math
import select
import socket
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from rig_doubles import (
    KEYS,
    MS,
    OTHER_KEYS,
    RATE,
    FakeRig,
    Mutations,
    ReferenceModel,
    mutants,
    mutations,
)

from msbs_rig import protocol as rp
from msbs_rig import session as rs
from msbs_rig.link import DROP_REASONS, LinkConfig, LinkState, RigLink


class Clock:
    """Injected monotonic clock [ns]; tests move it by hand."""

    def __init__(self) -> None:
        self.now = 1_000 * MS

    def __call__(self) -> int:
        return self.now

    def advance(self, ms: float) -> None:
        self.now += round(ms * MS)


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def rig() -> Iterator[FakeRig]:
    r = FakeRig()
    yield r
    r.sock.close()


def connect(link: RigLink, rig: FakeRig) -> None:
    """The handshake: the link is bound to the fake rig's session afterwards."""
    rig.host = link.address
    rig.handshake(link.nonce, link.endpoint.challenge)
    receive(link, 1)
    assert link.bound and link.counters.hellos == 1
    rig.datagrams(0.05)  # the link's HELLOs so far


@pytest.fixture
def unbound(rig: FakeRig, clock: Clock) -> Iterator[RigLink]:
    lk = RigLink(LinkConfig(bind_port=0, rig_port=rig.port), KEYS, clock=clock, nonce=0x1234)
    rig.host = lk.address
    yield lk
    lk.close()


@pytest.fixture
def link(unbound: RigLink, rig: FakeRig) -> RigLink:
    connect(unbound, rig)
    return unbound


def receive(link: RigLink, expected: int) -> list[rp.Sample]:
    """Poll until `expected` more datagrams were received (loopback: no loss)."""
    target = link.counters.received + expected
    out: list[rp.Sample] = []
    while link.counters.received < target:
        assert select.select([link], [], [], 2.0)[0], "datagram did not arrive"
        out += link.poll()
    assert link.counters.consistent()
    return out


def test_starts_with_a_hello_and_sends_commands_only_once_bound(
    unbound: RigLink, rig: FakeRig
) -> None:
    link = unbound
    assert link.state is LinkState.WAITING and not link.bound
    [hello] = rig.datagrams(0.05)
    assert isinstance(hello, rp.Hello) and hello.role == rp.ROLE_HOST
    assert (hello.nonce, hello.peer_nonce) == (0x1234, 0)  # heard no rig yet
    sent = link.send_command(0, 5.0)  # no session key: nothing can go out
    assert sent.seq == -1 and sent.voltage == 0.0 and link.counters.commands_unsent == 1
    rig.handshake(link.nonce, link.endpoint.challenge)
    receive(link, 1)
    assert link.bound and link.diagnostics()["session"] == "bound"
    sent = link.send_command(0, 5.0)
    assert sent.voltage == 0.0 and sent.reason == "waiting" and not sent.flags & rp.CMD_ENABLE
    [cmd] = rig.commands()
    assert cmd.voltage == 0.0 and cmd.seq == sent.seq == 1


def test_accepted_samples_in_order_then_commands_go_out(link: RigLink, rig: FakeRig) -> None:
    for k in range(5):
        rig.sample(k)
    samples = receive(link, 5)
    assert [s.step for s in samples] == list(range(5))
    assert link.state is LinkState.OK and link.last_step == 4
    sent = link.send_command(4, 12.5)
    assert sent == (12.5, rp.CMD_ENABLE, "ok", sent.seq)
    [cmd] = rig.commands()
    assert (cmd.step, cmd.voltage, cmd.flags) == (4, 12.5, rp.CMD_ENABLE)
    assert link.counters.samples == link.counters.accepted - 1 == 5  # and the HELLO


def test_staleness_and_recovery(rig: FakeRig, clock: Clock) -> None:
    changes: list[tuple[LinkState, LinkState]] = []
    cfg = LinkConfig(bind_port=0, rig_port=rig.port, sample_timeout=0.001)
    with RigLink(cfg, KEYS, clock=clock, on_state=lambda a, b: changes.append((a, b))) as link:
        connect(link, rig)
        rig.sample(0)
        receive(link, 1)
        assert link.state is LinkState.OK
        clock.advance(1.0)  # exactly the timeout: still fresh
        assert link.update() is LinkState.OK
        clock.advance(0.001)
        assert link.update() is LinkState.STALE
        sent = link.send_command(0, 30.0)
        assert sent.voltage == 0.0 and sent.reason == "stale" and sent.flags == 0
        assert link.counters.commands_zeroed == 1
        assert link.poll() == [] and link.state is LinkState.STALE  # nothing new: stays stale
        rig.sample(1)
        receive(link, 1)
        assert link.state is LinkState.OK
        assert link.send_command(1, 30.0).voltage == 30.0
        assert changes == [
            (LinkState.WAITING, LinkState.OK),
            (LinkState.OK, LinkState.STALE),
            (LinkState.STALE, LinkState.OK),
        ]
        assert (link.counters.stale_events, link.counters.recoveries) == (1, 1)


def test_replayed_and_reordered_datagrams_are_dropped_and_counted(
    link: RigLink, rig: FakeRig
) -> None:
    first = rig.sample(0, seq=10)
    rig.send_raw(first)  # replay of the same bytes
    rig.sample(2, seq=12)
    rig.sample(1, seq=11)  # older than the newest accepted, never seen
    rig.sample(9, seq=5)  # far older
    rig.sample(2, seq=12)  # duplicate of an accepted one
    rig.sample(3, seq=13)
    samples = receive(link, 7)
    assert [s.seq for s in samples] == [10, 12, 13]
    c = link.counters
    assert (c.received, c.accepted, c.duplicate, c.out_of_order) == (8, 4, 2, 2)


def test_sequence_wraps_and_a_restarted_rig_binds_a_new_session(
    unbound: RigLink, rig: FakeRig
) -> None:
    link = unbound
    rig.seq = rp.U32 - 2  # the handshake's HELLO is U32 - 2, the samples wrap through 0
    connect(link, rig)
    for k in range(3):
        rig.sample(k)
    assert [s.seq for s in receive(link, 3)] == [rp.U32 - 1, rp.U32, 0]
    rig.seq = rp.U32
    rig.sample(9)
    receive(link, 1)
    assert link.counters.duplicate == 1
    before = link.counters.samples
    old_hello = rig.hello()  # recorded by an eavesdropper, replayed below
    receive(link, 1)
    # The rig reboots: new nonce, sequence 0 again. Its session datagrams cannot even be
    # made before the handshake; old-session ones from it fail the tag.
    old_session = rig.ep
    rig.restart(0x5EED)
    rig.hello()  # the restarted rig's first HELLO echoes nothing: binds nothing
    receive(link, 1)
    assert link.counters.unbound_hello == 1 and link.counters.resyncs == 0
    rig.handshake(link.nonce, link.endpoint.challenge)
    rig.sample(51)
    assert [s.step for s in receive(link, 2)] == [51]
    assert link.counters.resyncs == 1 and link.rig_hello.nonce == 0x5EED
    assert link.counters.samples == before + 1
    # The recorded HELLO of the first session does not bring that session back, and a
    # sample recorded in it fails the new session's tag.
    rig.send_raw(old_hello)
    rig.send_raw(old_session.encode(rp.Sample(40, 0.15, 1.0, 0.0, rp.NO_STEP, 0, 999)))
    assert receive(link, 2) == []
    assert (link.counters.old_session, link.counters.bad_tag) == (1, 1)
    assert link.rig_hello.nonce == 0x5EED and link.counters.resyncs == 1


def test_each_malformed_kind_has_its_own_counter(link: RigLink, rig: FakeRig) -> None:
    good = rig.encode(rp.Sample(1, 0.1, 0.0, 0.0, rp.NO_STEP, 0))
    bad_value = rp.seal(
        good[:28] + b"\x00\x00\x00\x00\x00\x00\xf8\x7f" + good[36:-16], KEYS, rig.ep.mac
    )  # NaN position, tagged by a key holder
    wrong_version = bytearray(good)
    wrong_version[4] = 9
    wrong_type = bytearray(good)
    wrong_type[5] = 77
    for data in (
        good[:30],
        good + b"x",
        b"NOPE" + good[4:],
        bytes(wrong_version),
        bytes(wrong_type),
        good[:-1] + b"\0",
        bad_value,
    ):
        rig.send_raw(data)
    rig.send(rp.Command(1, 1.0))  # a valid message of a host -> rig type
    rig.send(rp.Hello(7, link.nonce, rp.ROLE_HOST, 0, 500_000, 1, 1.0, 0.0, 0.0, 0.0, 1))
    rig.send_raw(
        rp.encode(
            rp.Sample(2, 0.1, 0.0, 0.0, rp.NO_STEP, 0, 50),
            OTHER_KEYS,
            OTHER_KEYS.session(rig.ep.nonce, link.nonce),
        )
    )  # a forgery
    rig.send(rp.Sample(3, 0.1, 0.0, 0.0, rp.NO_STEP, 0), seq=rig.seq + 2**30)  # far ahead
    rig.send(rp.Hello(8, 0, rp.ROLE_RIG, 0, 500_000, 1, 1.0, 1.0, 0.0, 0.3, 1))  # unbound
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.sendto(good, link.address)  # right bytes, wrong sender
    other.close()
    assert receive(link, 13) == []
    c = link.counters
    got = {r: getattr(c, r) for r in DROP_REASONS}
    assert got == {
        "wrong_source": 1,
        "truncated": 1,
        "oversized": 1,
        "bad_magic": 1,
        "bad_version": 1,
        "bad_type": 1,
        "no_session": 0,
        "bad_tag": 2,
        "bad_value": 1,
        "unbound_hello": 1,
        "old_session": 0,
        "duplicate": 0,
        "out_of_order": 0,
        "out_of_window": 1,
        "unexpected_type": 2,
    }
    assert c.accepted == 1 and c.received == 14 and link.state is LinkState.WAITING


def test_session_datagrams_before_the_handshake_are_no_session(
    unbound: RigLink, rig: FakeRig
) -> None:
    """A recorded sample, or one of a rig that has not shaken hands with this host run,
    is refused before anything in it is looked at."""
    other = rs.Endpoint(KEYS, rp.ROLE_RIG, (rp.Command,), RATE)
    other.receive(
        rp.Hello(
            99, other.nonce, rp.ROLE_HOST, 0, 500_000, 1, 1.0, 0.0, 0.0, 0.0, 1, other.challenge
        ),
        0,
    )
    rig.send_raw(other.encode(rp.Sample(1, 0.1, 0.0, 0.0, rp.NO_STEP, 0)))
    assert receive(unbound, 1) == [] and unbound.counters.no_session == 1


def test_a_far_future_sequence_number_does_not_hijack_the_session(
    link: RigLink, rig: FakeRig
) -> None:
    """Issue 12: from the rig's address one datagram with seq + 2^30 made the real rig
    look out of order for days. Even a key holder's such datagram is out of window now."""
    rig.sample(1)
    rig.sample(2, seq=rig.seq + 2**30)
    for k in range(3, 8):
        rig.sample(k)
    assert [s.step for s in receive(link, 7)] == [1, 3, 4, 5, 6, 7]
    assert link.counters.out_of_window == 1 and link.counters.out_of_order == 0


def test_a_hello_cannot_silence_the_coil_or_raise_the_limit(link: RigLink, rig: FakeRig) -> None:
    """Issue 12: a HELLO with u_max 0 silenced the coil. Such a HELLO (even tagged by a
    key holder) is refused by value; the limit stays what it was."""
    rig.sample(0)
    receive(link, 1)
    hello = rig.ep.hello(0, 500_000, MS, 110.0, 50.0, 0.0, 0.312, seq=rig.seq)
    rig.seq += 1
    with pytest.raises(rp.BadValue, match="u_max=0.0 is out of range"):
        rp.encode(hello._replace(u_max=0.0), KEYS)
    for u in (0.0, -5.0, 1e9):
        data = bytearray(rp.encode(hello, KEYS))
        data[46:54] = rp.struct.pack("<d", u)
        rig.send_raw(rp.seal(bytes(data[:-16]), KEYS))
    receive(link, 3)
    assert link.counters.bad_value == 3 and link.u_max == 110.0
    assert link.send_command(0, 50.0).voltage == 50.0


def test_commands_are_clamped_and_never_non_finite(link: RigLink, rig: FakeRig) -> None:
    rig.sample(0)
    receive(link, 1)
    assert link.send_command(0, 500.0)[:3] == (110.0, rp.CMD_ENABLE, "clamped")
    assert link.send_command(0, -1e9).voltage == -110.0
    assert link.send_command(0, 110.0).reason == "ok"
    for bad in (math.nan, math.inf, -math.inf):
        assert link.send_command(0, bad)[:3] == (0.0, 0, "nonfinite")
    rig.hello(u_max=40.0)  # the rig's chopper limit is lower
    receive(link, 1)
    assert link.u_max == 40.0 and link.send_command(0, 100.0).voltage == 40.0
    volts = [c.voltage for c in rig.commands()]  # decoded, so all on the wire were valid
    assert volts == [110.0, -110.0, 110.0, 0.0, 0.0, 0.0, 40.0]
    assert (link.counters.commands_clamped, link.counters.commands_nonfinite) == (3, 3)


def test_estop_latches_until_rearm_and_rig_confirms(link: RigLink, rig: FakeRig) -> None:
    rig.sample(0)
    receive(link, 1)
    assert link.rearm() is False  # nothing to re-arm
    link.estop()
    [now] = rig.commands()  # sent at once, not at the next controller command
    assert now.flags == rp.CMD_ESTOP and now.voltage == 0.0
    for k in range(3):
        rig.sample(k + 1, status=rp.ST_ESTOP, command_step=k)
        receive(link, 1)
        sent = link.send_command(k + 1, 50.0)
        assert sent[:3] == (0.0, rp.CMD_ESTOP, "estop")
    assert link.rearm() is True and not link.estopped
    sent = link.send_command(4, 50.0)
    assert sent.voltage == 50.0 and sent.flags == rp.CMD_ENABLE | rp.CMD_REARM
    # A sample taken before the rig applied the REARM command still shows the e-stop:
    # that must not latch the host again, and REARM keeps going out.
    rig.sample(5, status=rp.ST_ESTOP, command_step=3)
    receive(link, 1)
    assert not link.estopped and link.send_command(5, 50.0).flags & rp.CMD_REARM
    rig.sample(6, status=0, command_step=4)  # the rig applied command 4 (REARM): confirmed
    receive(link, 1)
    assert link.send_command(6, 50.0).flags == rp.CMD_ENABLE
    assert link.counters.estops == 1 and link.counters.rig_estops == 0


def test_estop_reported_by_the_rig_latches_the_host(link: RigLink, rig: FakeRig) -> None:
    rig.sample(0)
    rig.sample(1, status=rp.ST_ESTOP)  # e.g. latched by an earlier host run
    receive(link, 2)
    assert link.estopped and link.estop_reason == "rig reported e-stop"
    assert link.send_command(1, 10.0).voltage == 0.0
    rig.sample(2)  # the rig clearing its latch alone does not re-arm the host
    receive(link, 1)
    assert link.estopped and link.counters.rig_estops == 1


def test_rearm_is_refused_while_an_input_is_invalid_or_the_rig_holds_its_own_stop(
    link: RigLink, rig: FakeRig, clock: Clock
) -> None:
    rig.sample(0)
    receive(link, 1)
    link.estop()
    for status, why in (
        (rp.ST_ESTOP | rp.ST_CCD_INVALID, "not valid: ccd_invalid"),
        (rp.ST_ESTOP | rp.ST_OUT_OF_GAP, "not valid: out_of_gap"),
        (rp.ST_ESTOP | rp.ST_LOCAL_ESTOP, "its own e-stop (local_estop)"),
    ):
        rig.sample(1, status=status)
        receive(link, 1)
        assert why in (link.rearm_refusal() or "") and link.rearm() is False
        assert link.estopped
    clock.advance(10)  # no sample for longer than the sample timeout
    link.update()
    assert link.rearm_refusal() == "link stale: no fresh valid sample from the rig"
    rig.sample(2, status=rp.ST_ESTOP)
    receive(link, 1)
    assert link.rearm_refusal() is None and link.rearm() is True


def test_the_rigs_own_estop_is_never_answered_with_rearm(link: RigLink, rig: FakeRig) -> None:
    """The rig's e-stop button pressed while a host re-arm is under way: the host
    latches again at once and its commands carry ESTOP, not REARM."""
    rig.sample(0)
    receive(link, 1)
    link.estop()
    rig.sample(1, status=rp.ST_ESTOP, command_step=0)
    receive(link, 1)
    assert link.rearm()
    assert link.send_command(1, 5.0).flags & rp.CMD_REARM
    rig.sample(2, status=rp.ST_ESTOP | rp.ST_LOCAL_ESTOP, command_step=0)  # button pressed
    receive(link, 1)
    assert link.estopped and not link.rearm_pending
    assert link.estop_reason == "rig reports its own e-stop (local_estop)"
    sent = link.send_command(2, 5.0)
    assert sent.flags == rp.CMD_ESTOP and sent.voltage == 0.0
    # The rig applied a REARM command and still reports its stop (a rig without the
    # local bit): the host latches instead of insisting.
    rig.sample(3, status=rp.ST_ESTOP)
    receive(link, 1)
    assert link.rearm() and link.send_command(3, 5.0).flags & rp.CMD_REARM
    rig.sample(4, status=rp.ST_ESTOP, command_step=3)
    receive(link, 1)
    assert link.estopped and link.estop_reason == "rig kept its e-stop after REARM"
    assert link.send_command(4, 5.0).flags == rp.CMD_ESTOP


def test_a_rig_reboot_during_a_rearm_does_not_clear_the_rigs_estop(
    link: RigLink, rig: FakeRig
) -> None:
    """Issue 12: the rebooted rig's steps start at 0, below the host's re-arm step, so
    `rearm_pending` stayed set; the rig's own e-stop pressed next was ignored and the
    next command carried ENABLE|REARM. Now the resync ends the re-arm with the host
    latched, and no REARM goes out while the rig reports its own stop."""
    for k in range(1000, 1003):
        rig.sample(k, status=rp.ST_ESTOP if k > 1000 else 0, command_step=k - 1)
        receive(link, 1)
        if k == 1000:
            link.estop()
    assert link.rearm()
    assert link.send_command(1002, 5.0).flags & rp.CMD_REARM  # re-arm step 1002
    rig.datagrams(0.05)
    rig.restart(0xB007)  # the rig reboots before it applied the REARM
    rig.hello()
    receive(link, 1)
    rig.handshake(link.nonce, link.endpoint.challenge)
    receive(link, 1)
    assert link.counters.resyncs == 1
    assert link.estopped and not link.rearm_pending
    assert link.estop_reason == "rig restarted during a re-arm: re-arm again"
    rig.sample(0, status=rp.ST_ESTOP | rp.ST_LOCAL_ESTOP)  # the operator presses the rig's
    receive(link, 1)  # e-stop
    rig.datagrams(0.05)
    for k in range(1, 4):
        rig.sample(k, status=rp.ST_ESTOP | rp.ST_LOCAL_ESTOP, command_step=k - 1)
        receive(link, 1)
        assert link.send_command(k, 5.0).flags == rp.CMD_ESTOP
    assert link.rearm() is False and "own e-stop" in (link.rearm_refusal() or "")
    assert not any(c.flags & rp.CMD_REARM for c in rig.commands())


def test_hello_every_interval_and_bounded_batches(rig: FakeRig, clock: Clock) -> None:
    cfg = LinkConfig(bind_port=0, rig_port=rig.port, hello_interval=0.5, max_batch=3)
    with RigLink(cfg, KEYS, clock=clock) as link:
        connect(link, rig)
        for k in range(7):
            rig.sample(k)
        select.select([link], [], [], 2.0)
        assert len(link.poll()) == 3  # a flood cannot hold the caller
        assert len(receive(link, 4)) == 4
        clock.advance(5)  # the answer to the handshake, held back by the 5 ms rate limit
        link.update()
        clock.advance(499)
        link.update()
        clock.advance(1)
        link.update()
        hellos = rig.datagrams()
        assert [type(h) for h in hellos] == [rp.Hello, rp.Hello]
        assert all(h.peer_nonce == rig.ep.nonce for h in hellos)  # echo the bound rig


def test_config_and_step_errors_name_the_field(link: RigLink) -> None:
    with pytest.raises(ValueError, match=r"sample_timeout=-1 is out of range: allowed \[0, 10\] s"):
        LinkConfig(sample_timeout=-1)
    # 0 is the spec's auto: 2 control periods in real time, 0.5 s in lockstep.
    assert LinkConfig(sample_timeout=0).sample_timeout == 2 * LinkConfig().control_period
    assert LinkConfig(sample_timeout=0, lockstep=True).sample_timeout == 0.5
    with pytest.raises(ValueError, match="u_max=nan"):
        LinkConfig(u_max=math.nan)
    with pytest.raises(ValueError, match="rig_port=0"):
        LinkConfig(rig_port=0)
    with pytest.raises(ValueError, match="step=-1 is out of range"):
        link.send_command(-1, 0.0)
    with pytest.raises(ValueError, match="RigLink needs the rig key"):
        RigLink(LinkConfig(bind_port=0))


def test_diagnostics_flatten_state_and_counters(link: RigLink, rig: FakeRig) -> None:
    rig.sample(0, status=rp.ST_WATCHDOG | rp.ST_DISARMED)
    receive(link, 1)
    d = link.diagnostics()
    assert d["state"] == "ok" and d["estopped"] == "false"
    assert d["rig_status"] == "watchdog,disarmed"
    assert d["received"] == "2" and d["bad_tag"] == "0" and d["session"] == "bound"
    assert all(isinstance(v, str) for v in d.values())


# The nonces of rig_doubles.SESSION, so its mutants are tagged for this session.
FUZZ_RIG_NONCE, FUZZ_HOST_NONCE = 0x1111, 0x2222


def test_live_link_fuzz(rig: FakeRig) -> None:
    """Random and mutated datagrams at a live RigLink on loopback, with real samples mixed in.

    No exception escapes poll(), every datagram is counted once, and the samples the
    link hands on are exactly those a reference model of the rules accepts.
    """
    rig.restart(FUZZ_RIG_NONCE)
    with RigLink(
        LinkConfig(bind_port=0, rig_port=rig.port, sample_timeout=5.0), KEYS, nonce=FUZZ_HOST_NONCE
    ) as link:
        model = ReferenceModel(FUZZ_HOST_NONCE, link.endpoint.challenge)
        rig.host = link.address
        model.feed(rig.handshake(link.nonce, link.endpoint.challenge))
        receive(link, 1)
        sent = 1
        accepted: list[rp.Sample] = []

        @settings(max_examples=80, deadline=None, derandomize=True, database=None)
        @given(mutations)
        def run(m: Mutations) -> None:
            nonlocal sent
            batch = mutants(m, seq=rig.seq)
            rig.seq += 1
            for i in range(0, len(batch), 32):  # stay well inside the socket buffer
                chunk = batch[i : i + 32]
                chunk.append(
                    rig.encode(rp.Sample(rig.seq, 0.15, 1.0, 0.0, rp.NO_STEP, 0), rig.seq)
                )  # a genuine sample
                chunk.append(
                    rig.encode(
                        rp.Sample(0, 0.15, 1.0, 0.0, rp.NO_STEP, 0), (rig.seq - 2**20) & rp.U32
                    )
                )  # a stale one
                rig.seq += 1
                for data in chunk:
                    rig.send_raw(data)
                    model.feed(data)
                sent += len(chunk)
                accepted.extend(receive(link, len(chunk)))

        run()
        c = link.counters
        print(
            f"live fuzz: {sent} datagrams, accepted {c.accepted} "
            f"({c.samples} samples), dropped {c.dropped}: "
            + ", ".join(f"{r}={getattr(c, r)}" for r in DROP_REASONS if getattr(c, r))
        )
        assert sent >= 10_000 and c.received == sent and c.consistent()
        assert accepted == model.samples and c.samples == len(accepted)
        assert len(accepted) > 300  # the genuine stream gets through the noise
        for s in accepted:
            assert rig.ep.decode(rig.encode(s, s.seq)) == s  # canonical: passed every check
            assert all(math.isfinite(v) for v in (s.position, s.current, s.voltage))
