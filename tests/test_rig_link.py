"""RigLink, the host side of the rig link: validation, staleness, e-stop, clamping, fuzz."""

from __future__ import annotations

import math
import select
import socket
import zlib
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from msbs_plant import rig_protocol as rp
from msbs_plant.rig_link import DROP_REASONS, LinkConfig, LinkState, RigLink
from test_rig_protocol import Mutations, mutants, mutations

MS = 1_000_000


class Clock:
    """Injected monotonic clock [ns]; tests move it by hand."""

    def __init__(self) -> None:
        self.now = 1_000 * MS

    def __call__(self) -> int:
        return self.now

    def advance(self, ms: float) -> None:
        self.now += round(ms * MS)


class FakeRig:
    """The rig end of the socket pair: sends raw datagrams, reads the link's commands."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.seq = 0
        self.host: tuple[str, int] | None = None

    def send_raw(self, data: bytes) -> None:
        assert self.host is not None
        self.sock.sendto(data, self.host)

    def send(self, msg: rp.Message, seq: int | None = None) -> bytes:
        if seq is None:
            seq, self.seq = self.seq, self.seq + 1
        data = rp.encode(msg._replace(seq=seq))
        self.send_raw(data)
        return data

    def sample(self, step: int, status: int = 0, command_step: int = rp.NO_STEP,
               seq: int | None = None) -> bytes:
        return self.send(rp.Sample(step, 0.156, 1.0, 2.0, command_step, status), seq)

    def hello(self, session: int, u_max: float = 110.0) -> bytes:
        return self.send(rp.Hello(session, rp.ROLE_RIG, 0, 500_000, MS, u_max, 50.0, 0.0, 0.312))

    def commands(self) -> list[rp.Command]:
        """Every COMMAND the link sent so far (HELLOs skipped)."""
        out = []
        while select.select([self.sock], [], [], 0.2)[0]:
            msg = rp.decode(self.sock.recv(2048))
            if isinstance(msg, rp.Command):
                out.append(msg)
        return out


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def rig() -> Iterator[FakeRig]:
    r = FakeRig()
    yield r
    r.sock.close()


@pytest.fixture
def link(rig: FakeRig, clock: Clock) -> Iterator[RigLink]:
    lk = RigLink(LinkConfig(bind_port=0, rig_port=rig.port), clock=clock, session=0x1234)
    rig.host = lk.address
    yield lk
    lk.close()


def receive(link: RigLink, expected: int) -> list[rp.Sample]:
    """Poll until `expected` more datagrams were received (loopback: no loss)."""
    target = link.counters.received + expected
    out: list[rp.Sample] = []
    while link.counters.received < target:
        assert select.select([link], [], [], 2.0)[0], "datagram did not arrive"
        out += link.poll()
    assert link.counters.consistent()
    return out


def test_starts_waiting_and_sends_hello_and_zero(link: RigLink, rig: FakeRig) -> None:
    assert link.state is LinkState.WAITING
    sent = link.send_command(0, 5.0)
    assert sent.voltage == 0.0 and sent.reason == "waiting" and not sent.flags & rp.CMD_ENABLE
    hello = rp.decode(rig.sock.recv(2048))
    assert isinstance(hello, rp.Hello) and hello.role == rp.ROLE_HOST and hello.session == 0x1234
    [cmd] = rig.commands()
    assert cmd.voltage == 0.0 and cmd.seq == 1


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
    assert link.counters.samples == link.counters.accepted == 5


def test_staleness_and_recovery(rig: FakeRig, clock: Clock) -> None:
    changes: list[tuple[LinkState, LinkState]] = []
    cfg = LinkConfig(bind_port=0, rig_port=rig.port, sample_timeout=0.001)
    with RigLink(cfg, clock=clock, on_state=lambda a, b: changes.append((a, b))) as link:
        rig.host = link.address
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
        assert changes == [(LinkState.WAITING, LinkState.OK), (LinkState.OK, LinkState.STALE),
                           (LinkState.STALE, LinkState.OK)]
        assert (link.counters.stale_events, link.counters.recoveries) == (1, 1)


def test_replayed_and_reordered_datagrams_are_dropped_and_counted(link: RigLink,
                                                                  rig: FakeRig) -> None:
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
    assert (c.received, c.accepted, c.duplicate, c.out_of_order) == (7, 3, 2, 2)


def test_sequence_wraps_and_new_rig_session_resyncs(link: RigLink, rig: FakeRig) -> None:
    rig.seq = rp.U32 - 2
    rig.hello(0xAAAA)
    for seq in (rp.U32 - 1, rp.U32, 0):
        rig.sample(seq & 0xFF, seq=seq)
    receive(link, 4)
    assert link.counters.samples == 3
    rig.seq = 0
    rig.sample(50)  # restarted rig without a HELLO yet: sequence 0 again is a duplicate
    receive(link, 1)
    assert link.counters.duplicate == 1
    rig.hello(0xBBBB)  # rig announces its new session
    rig.sample(51)
    assert [s.step for s in receive(link, 2)] == [51]
    assert link.counters.resyncs == 1 and link.rig_hello.session == 0xBBBB


def test_each_malformed_kind_has_its_own_counter(link: RigLink, rig: FakeRig) -> None:
    good = rp.encode(rp.Sample(1, 0.1, 0.0, 0.0, rp.NO_STEP, 0))
    bad_value = bytearray(good)
    bad_value[28:36] = b"\x00\x00\x00\x00\x00\x00\xf8\x7f"  # NaN position
    body = bytes(bad_value[:-4])
    bad_value = body + zlib.crc32(body).to_bytes(4, "little")
    wrong_version = bytearray(good)
    wrong_version[4] = 9
    wrong_type = bytearray(good)
    wrong_type[5] = 77
    for data in (good[:30], good + b"x", b"NOPE" + good[4:], bytes(wrong_version),
                 bytes(wrong_type), good[:-1] + b"\0", bad_value):
        rig.send_raw(data)
    rig.send(rp.Command(1, 1.0))  # a valid message of a host -> rig type
    rig.send(rp.Hello(7, rp.ROLE_HOST, 0, 1, 1, 1.0, 1.0, 0.0, 1.0))
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.sendto(good, link.address)  # right bytes, wrong sender
    other.close()
    assert receive(link, 10) == []
    c = link.counters
    got = {r: getattr(c, r) for r in DROP_REASONS}
    assert got == {"wrong_source": 1, "truncated": 1, "oversized": 1, "bad_magic": 1,
                   "bad_version": 1, "bad_type": 1, "bad_checksum": 1, "bad_value": 1,
                   "duplicate": 0, "out_of_order": 0, "unexpected_type": 2}
    assert c.accepted == 0 and c.received == 10 and link.state is LinkState.WAITING


def test_commands_are_clamped_and_never_non_finite(link: RigLink, rig: FakeRig) -> None:
    rig.sample(0)
    receive(link, 1)
    assert link.send_command(0, 500.0)[:3] == (110.0, rp.CMD_ENABLE, "clamped")
    assert link.send_command(0, -1e9).voltage == -110.0
    assert link.send_command(0, 110.0).reason == "ok"
    for bad in (math.nan, math.inf, -math.inf):
        assert link.send_command(0, bad)[:3] == (0.0, 0, "nonfinite")
    rig.hello(0x99, u_max=40.0)  # the rig's chopper limit is lower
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
    rig.sample(1, status=rp.ST_ESTOP)  # e.g. the rig's own e-stop button
    receive(link, 2)
    assert link.estopped and link.estop_reason == "rig reported e-stop"
    assert link.send_command(1, 10.0).voltage == 0.0
    rig.sample(2)  # the rig clearing its latch alone does not re-arm the host
    receive(link, 1)
    assert link.estopped and link.counters.rig_estops == 1


def test_hello_every_interval_and_bounded_batches(rig: FakeRig, clock: Clock) -> None:
    cfg = LinkConfig(bind_port=0, rig_port=rig.port, hello_interval=0.5, max_batch=3)
    with RigLink(cfg, clock=clock) as link:
        rig.host = link.address
        for k in range(7):
            rig.sample(k)
        select.select([link], [], [], 2.0)
        assert len(link.poll()) == 3  # a flood cannot hold the caller
        assert len(receive(link, 4)) == 4
        clock.advance(499)
        link.update()
        clock.advance(1)
        link.update()
        hellos = []
        while select.select([rig.sock], [], [], 0.2)[0]:
            hellos.append(rp.decode(rig.sock.recv(2048)))
        assert [type(h) for h in hellos] == [rp.Hello, rp.Hello]


def test_config_and_step_errors_name_the_field(link: RigLink) -> None:
    with pytest.raises(ValueError, match=r"sample_timeout=0 is out of range: allowed \(0, 10\] s"):
        LinkConfig(sample_timeout=0)
    with pytest.raises(ValueError, match="u_max=nan"):
        LinkConfig(u_max=math.nan)
    with pytest.raises(ValueError, match="rig_port=0"):
        LinkConfig(rig_port=0)
    with pytest.raises(ValueError, match="step=-1 is out of range"):
        link.send_command(-1, 0.0)


def test_diagnostics_flatten_state_and_counters(link: RigLink, rig: FakeRig) -> None:
    rig.sample(0, status=rp.ST_WATCHDOG | rp.ST_DISARMED)
    receive(link, 1)
    d = link.diagnostics()
    assert d["state"] == "ok" and d["estopped"] == "false"
    assert d["rig_status"] == "watchdog,disarmed"
    assert d["received"] == "1" and d["bad_checksum"] == "0"
    assert all(isinstance(v, str) for v in d.values())


class ReferenceModel:
    """What the link must accept, from the documented rules alone."""

    def __init__(self) -> None:
        self.filter = rp.SequenceFilter()
        self.session = 0
        self.samples: list[rp.Sample] = []

    def feed(self, data: bytes) -> None:
        try:
            msg = rp.decode(data)
        except rp.ProtocolError:
            return
        if isinstance(msg, rp.Hello) and msg.role == rp.ROLE_RIG:
            if msg.session != self.session:
                self.session = msg.session
                self.filter.reset()
        elif not isinstance(msg, (rp.Sample, rp.Status)):
            return
        if self.filter.check(msg.seq) == rp.SequenceFilter.ACCEPT and isinstance(msg, rp.Sample):
            self.samples.append(msg)


def test_live_link_fuzz(rig: FakeRig) -> None:
    """Random and mutated datagrams at a live RigLink on loopback, with real samples mixed in.

    No exception escapes poll(), every datagram is counted once, and the samples the
    link hands on are exactly those a reference model of the rules accepts.
    """
    model = ReferenceModel()
    with RigLink(LinkConfig(bind_port=0, rig_port=rig.port, sample_timeout=5.0)) as link:
        rig.host = link.address
        sent = 0
        accepted: list[rp.Sample] = []

        @settings(max_examples=80, deadline=None, derandomize=True, database=None)
        @given(mutations)
        def run(m: Mutations) -> None:
            nonlocal sent
            batch = mutants(m, seq=rig.seq)
            rig.seq += 1
            for i in range(0, len(batch), 32):  # stay well inside the socket buffer
                chunk = batch[i:i + 32]
                chunk.append(rp.encode(rp.Sample(rig.seq, 0.15, 1.0, 0.0, rp.NO_STEP, 0,
                                                 rig.seq)))  # a genuine sample
                chunk.append(rp.encode(rp.Sample(0, 0.15, 1.0, 0.0, rp.NO_STEP, 0,
                                                 (rig.seq - 2**20) & rp.U32)))  # a stale one
                rig.seq += 1
                for data in chunk:
                    rig.send_raw(data)
                    model.feed(data)
                sent += len(chunk)
                accepted.extend(receive(link, len(chunk)))

        run()
        c = link.counters
        print(f"live fuzz: {sent} datagrams, accepted {c.accepted} "
              f"({c.samples} samples), dropped {c.dropped}: "
              + ", ".join(f"{r}={getattr(c, r)}" for r in DROP_REASONS if getattr(c, r)))
        assert sent >= 10_000 and c.received == sent and c.consistent()
        assert accepted == model.samples and c.samples == len(accepted)
        assert len(accepted) > 300  # the genuine stream gets through the noise
        for s in accepted:
            assert rp.decode(rp.encode(s)) == s  # canonical: every field passed the checks
            assert all(math.isfinite(v) for v in (s.position, s.current, s.voltage))
