"""Test doubles of the rig link (msbs_rig's protocol, session and link), shared by the rig
tests (tests/msbs_rig: test_rig_protocol, test_rig_session, test_rig_link,
test_rig_emulator, test_bridge) and the bridge's integration tests (tests/graph:
test_bridge_loop, test_bridge_lifecycle).

They live here, not in one of those test modules, because a test module is importable
from another only when pytest has collected its directory (prepend import mode puts a test
file's own directory on sys.path); tests/ itself is always there (tests/conftest.py). Pure,
like the rig link: msbs_rig's pure modules, msbs, hypothesis; no rclpy.

- KEY, KEYS, OTHER_KEYS, SESSION, RATE: one pre-shared key, an attacker's, a session
  between two nonces, and the datagram rate the sequence filters are sized for;
- encode, retag, with_value: tagging (and re-tagging a changed datagram) with them;
- Mutations, mutations, mutants: the fuzz's draw and its expansion into ~250 datagrams;
- FakeRig: the rig end of a UDP socket pair (handshake, samples, raw datagrams);
- ReferenceModel: what a link must accept, from the same rules without the socket.
"""

from __future__ import annotations

import math
import select
import socket
import struct
from typing import NamedTuple

from hypothesis import strategies as st

from msbs.params import PLANT_PARAMS
from msbs_rig import protocol as rp
from msbs_rig import session as rs

# One pre-shared key for the rig tests, a second one as the attacker's, and a session
# between two nonces.
KEY = bytes(range(32))
KEYS = rp.Keys(KEY)
OTHER_KEYS = rp.Keys(bytes(range(1, 33)))
SESSION = KEYS.session(0x1111, 0x2222)
RATE = 8000.0  # datagrams/s for the sequence filters here (4 per 0.5 ms period)
MS = 1_000_000  # [ns]
RIG_NONCE = 0xABCDEF  # the fake rig's nonce unless a test restarts it with another


def encode(msg: rp.Message, keys: rp.Keys = KEYS, session: object = None) -> bytes:
    """Tagged with `keys`, session types with `session` (default: SESSION's nonces)."""
    return rp.encode(msg, keys, session or keys.session(0x1111, 0x2222))  # type: ignore[arg-type]


def retag(data: bytes | bytearray, session: object = None) -> bytes:
    """Replace the trailing tag so a mutation authenticates (a key holder's mistake)."""
    return rp.seal(bytes(data[: -rp.TAG_SIZE]), KEYS, session or SESSION)  # type: ignore[arg-type]


def with_value(
    data: bytes, offset: int, fmt: str, value: object, fix_tag: bool = True, session: object = None
) -> bytes:
    """`data` with `value` packed as `fmt` at `offset`, re-tagged unless `fix_tag` is False."""
    buf = bytearray(data)
    struct.pack_into(fmt, buf, offset, value)
    return retag(buf, session) if fix_tag else bytes(buf)


# -- fuzz ------------------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
u32 = st.integers(0, rp.U32)
u64 = st.integers(0, 2**64 - 1)
prob = st.floats(0.0, 1.0)
U_MAX_HI = float(PLANT_PARAMS["u_max"].hi)  # type: ignore[arg-type] - HELLO follows the spec


def valid_messages() -> st.SearchStrategy[rp.Message]:
    """Every message kind with every field drawn from its valid range."""
    hdr = {"seq": u32, "stamp_ns": u64, "flags": st.just(0)}
    return st.one_of(
        st.builds(
            rp.Sample, u64, finite, finite, finite, u64, st.integers(0, rp.STATUS_MASK), **hdr
        ),
        st.builds(rp.Command, u64, finite, **{**hdr, "flags": st.integers(0, 7)}),
        st.builds(
            rp.Hello,
            u64.filter(bool),
            u64,
            st.just(rp.ROLE_RIG),
            st.integers(0, 1),
            st.integers(100_000, 10_000_000),
            st.integers(1, rp.MAX_TIMEOUT_US),
            st.floats(1.0, U_MAX_HI),
            st.floats(0.1, 500.0),
            st.just(0.0),
            st.floats(0.01, 5.0),
            u64.filter(bool),
            u64,
            **hdr,
        ),
        st.builds(
            rp.Hello,
            u64.filter(bool),
            u64,
            st.just(rp.ROLE_HOST),
            st.just(0),
            st.integers(100_000, 10_000_000),
            st.integers(1, rp.MAX_TIMEOUT_US),
            st.floats(1.0, U_MAX_HI),
            st.just(0.0),
            st.just(0.0),
            st.just(0.0),
            u64.filter(bool),
            u64,
            **hdr,
        ),
        st.builds(
            rp.Status, st.integers(0, rp.STATUS_MASK), u32, u32, u32, u32, u32, u32, u32, **hdr
        ),
        st.builds(
            rp.Fault,
            prob,
            prob,
            prob,
            prob,
            prob,
            prob,
            st.floats(0.0, 10000.0),
            st.floats(0.0, 3600.0),
            u32,
            st.integers(1, 3),
            **hdr,
        ),
    )


class Mutations(NamedTuple):
    """What one fuzz example draws; `mutants` expands it into ~250 datagrams."""

    msg: rp.Message
    xor: int
    byte: int
    tail: bytes
    bad_float: float
    raw: list[bytes]
    header_type: int
    header_payload: bytes


mutations = st.builds(
    Mutations,
    valid_messages(),
    st.integers(1, 255),
    st.integers(0, 255),
    st.binary(min_size=1, max_size=64),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.lists(st.binary(max_size=200), max_size=4),
    st.integers(0, 255),
    st.binary(max_size=100),
)


def mutants(m: Mutations, seq: int | None = None, session: object = None) -> list[bytes]:
    """The valid datagram, and every single-position mutation of it of each kind.

    Drawing the kind and position per datagram through hypothesis costs ~2 ms each;
    sweeping positions keeps 10^4 datagrams within seconds and still covers every byte.
    With `seq`, the message carries that sequence number and no mutation behind a valid
    tag touches it, so a live receiver sees a plausible stream; `session` is the session
    MAC state to tag with (default SESSION).
    """
    msg = m.msg if seq is None else m.msg._replace(seq=seq)
    data = encode(msg, KEYS, session)
    n = len(data)
    out = [data, data + m.tail, *m.raw, encode(msg, OTHER_KEYS)]  # ..., a forgery
    for pos in range(n):
        flipped = bytearray(data)
        flipped[pos] ^= m.xor
        out.append(bytes(flipped))  # caught by a header check or the tag
        out.append(data[:pos])  # every truncation
    for pos in range(4, n - rp.TAG_SIZE):  # any byte behind a valid tag: the field checks
        if seq is not None and 8 <= pos < 12:
            continue
        buf = bytearray(data)
        buf[pos] = m.byte
        out.append(retag(buf, session))
    for pos in range(rp.HEADER_SIZE, n - rp.TAG_SIZE - 7):  # a non-finite double anywhere
        out.append(with_value(data, pos, "<d", m.bad_float, session=session))
    body = rp.HEADER.pack(rp.MAGIC, rp.VERSION, m.header_type, 0, 0, 0)
    out.append(rp.seal(body + m.header_payload, KEYS, session or SESSION))  # type: ignore[arg-type]
    return out


# -- the rig end of a link -------------------------------------------------------------------
class FakeRig:
    """The rig end of the socket pair: the rig's handshake, raw datagrams, the link's
    commands. `restart()` is a rig reboot: a new nonce, sequence numbers from 0."""

    def __init__(self, keys: rp.Keys = KEYS, nonce: int = RIG_NONCE) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.keys = keys
        self.restart(nonce)
        self.host: tuple[str, int] | None = None

    def restart(self, nonce: int) -> None:
        """A rig reboot: a new endpoint with `nonce`, sequence numbers from 0."""
        self.ep = rs.Endpoint(self.keys, rp.ROLE_RIG, (rp.Command,), RATE, nonce)
        self.seq = 0

    def send_raw(self, data: bytes) -> None:
        """Send `data` as it is to the host."""
        assert self.host is not None
        self.sock.sendto(data, self.host)

    def encode(self, msg: rp.Message, seq: int | None = None) -> bytes:
        """`msg` tagged for this rig's session, with `seq` or the next sequence number."""
        if seq is None:
            seq, self.seq = self.seq, self.seq + 1
        return self.ep.encode(msg._replace(seq=seq))

    def send(self, msg: rp.Message, seq: int | None = None) -> bytes:
        """Encode `msg` (see `encode`), send it; returns the datagram."""
        data = self.encode(msg, seq)
        self.send_raw(data)
        return data

    def sample(
        self, step: int, status: int = 0, command_step: int = rp.NO_STEP, seq: int | None = None
    ) -> bytes:
        """Send a SAMPLE of `step` (position 0.156 m, 1 A, 2 V)."""
        return self.send(rp.Sample(step, 0.156, 1.0, 2.0, command_step, status), seq)

    def hello(self, u_max: float = 110.0, seq: int | None = None) -> bytes:
        """Send this rig's HELLO announcing `u_max` [V]."""
        return self.send(self.ep.hello(0, 500_000, MS, u_max, 50.0, 0.0, 0.312), seq)

    def handshake(self, host_nonce: int, host_challenge: int) -> bytes:
        """Answer the host's HELLO (`host_nonce`, `host_challenge`) with one echoing
        both, which binds the host; bind this side as the host's reply (echoing this
        side's challenge) would. Returns the HELLO sent."""
        self.ep.receive(
            rp.Hello(
                host_nonce, 0, rp.ROLE_HOST, 0, 500_000, MS, 110.0, 0.0, 0.0, 0.0, host_challenge
            ),
            0,
        )
        sent = self.hello()
        self.ep.receive(
            rp.Hello(
                host_nonce,
                self.ep.nonce,
                rp.ROLE_HOST,
                0,
                500_000,
                MS,
                110.0,
                0.0,
                0.0,
                0.0,
                host_challenge,
                self.ep.challenge,
                seq=2**31,
            ),
            0,
        )
        assert self.ep.bound
        return sent

    def datagrams(self, timeout: float = 0.2) -> list[rp.Message]:
        """Everything the link sent so far, decoded with this rig's keys."""
        out = []
        while select.select([self.sock], [], [], timeout)[0]:
            out.append(self.ep.decode(self.sock.recv(2048)))
        return out

    def commands(self) -> list[rp.Command]:
        """Every COMMAND the link sent so far (HELLOs skipped)."""
        return [m for m in self.datagrams() if isinstance(m, rp.Command)]


class ReferenceModel:
    """What the link must accept: the same rules (rig_session.Endpoint, tested on its own
    in test_rig_session.py) without the socket, counting and dispatch around them."""

    def __init__(self, host_nonce: int, host_challenge: int) -> None:
        self.ep = rs.Endpoint(KEYS, rp.ROLE_HOST, (rp.Sample, rp.Status), RATE, host_nonce)
        self.ep.challenge = host_challenge  # the link's, which the rig's HELLO echoes
        self.samples: list[rp.Sample] = []

    def feed(self, data: bytes) -> None:
        """Take one datagram as the link would; keep the samples it accepts."""
        try:
            msg = self.ep.decode(data)
        except rp.ProtocolError:
            return
        verdict = self.ep.receive(msg, 0)
        if verdict in (rs.ACCEPTED, rs.BOUND) and isinstance(msg, rp.Sample):
            self.samples.append(msg)
