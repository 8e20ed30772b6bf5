"""The handshake and the per-session receive rules, shared by both ends of the rig link.

`Endpoint` is one side (the host's `RigLink` or the rig emulator): its random nonce (one
per run) and challenge (new at every bind), the last nonce and challenge it heard from
the peer, the session it is bound to and that session's MAC key and sequence filter.
The rules (docs/rig-protocol.md, "Handshake"):

- every HELLO carries the sender's nonce and challenge and the last peer nonce and
  challenge it heard (0: none);
- a HELLO that does not carry the receiver's own nonce only tells it the peer's nonce
  and challenge, which it echoes in its next HELLO, sent at once (`reply_due`); nothing
  else of it is used (`unbound_hello`). A HELLO recorded in an earlier run of the
  receiver therefore echoes a nonce that is gone and binds nothing;
- a HELLO from a peer run other than the bound one binds the session (rig nonce, host
  nonce) only if it echoes the receiver's nonce and its current challenge: both sides
  derive the key from the pre-shared key and both nonces, and reset the sequence
  filter; the receiver then draws a new challenge. A binding HELLO was therefore made
  after the receiver's last bind: by a live peer, not recorded (or withheld) before it.
  Issue 22: without the challenge, a withheld HELLO of a host run that died bound the
  rig to that dead run when replayed, and the live run was refused from then on. A
  HELLO echoing a retired challenge (`old_session`) binds nothing, and neither does one
  from a peer nonce bound before in this run, so a session that is over, and its
  recorded datagrams, never come back;
- inside the session, every message goes through the sequence filter (duplicate, out
  of order, out of window); the bound peer's HELLOs too, whatever challenge they echo.

What each side sends is numbered and tagged here too (`encode_next`: one sequence
counter per run), and its HELLOs are scheduled here (`hello_due`: every
`hello_interval_ns`, and at once when the echo changed, but at most one answer per
HELLO_REPLY_MIN_NS, so a flood of HELLOs cannot turn into a flood of answers). A new
challenge after a bind is an echo that changed for the peer: it answers at once, so a
live peer that lost the session to a dead run's HELLO takes it back within a round trip.

No sockets, no clock of its own: the callers pass the time, so both ends and the tests
run the same code. The rules are written once, in `SessionEndpoint`, generic in the
version's message and HELLO types; a version provides its codec and its HELLO's
constructor: `Endpoint` speaks version 3 (protocol.py), protocol_dof6.Endpoint6 version 4.
"""

from __future__ import annotations

import hashlib
from typing import Generic, Protocol, Self, TypeVar

from msbs_rig import protocol as rp

__all__ = [
    "ACCEPTED",
    "BOUND",
    "DUPLICATE",
    "HELLO_REPLY_MIN_NS",
    "OLD_SESSION",
    "OUT_OF_ORDER",
    "OUT_OF_WINDOW",
    "UNBOUND_HELLO",
    "UNEXPECTED_TYPE",
    "Endpoint",
    "HelloFields",
    "SessionEndpoint",
]

# Verdicts of `Endpoint.receive`; each but ACCEPTED and BOUND is a drop counter's name.
ACCEPTED = "accepted"
BOUND = "bound"  # accepted, and it bound a new session
UNBOUND_HELLO = "unbound_hello"
OLD_SESSION = "old_session"
DUPLICATE = "duplicate"
OUT_OF_ORDER = "out_of_order"
OUT_OF_WINDOW = "out_of_window"
UNEXPECTED_TYPE = "unexpected_type"
SEQUENCE_VERDICTS = {
    rp.SequenceFilter.DUPLICATE: DUPLICATE,
    rp.SequenceFilter.OUT_OF_ORDER: OUT_OF_ORDER,
    rp.SequenceFilter.OUT_OF_WINDOW: OUT_OF_WINDOW,
}
MAX_PAST_SESSIONS = 4096  # then the endpoint takes a new nonce (a fresh handshake)
HELLO_REPLY_MIN_NS = 5_000_000  # a flood of HELLOs gets at most one answer per 5 ms


class _Numbered(Protocol):
    """A message of any version: a NamedTuple with its sequence number."""

    @property
    def seq(self) -> int: ...

    def _replace(self, *, seq: int) -> Self: ...


class _Handshake(Protocol):
    """The fields of a HELLO of any version that the handshake's rules read."""

    @property
    def nonce(self) -> int: ...

    @property
    def peer_nonce(self) -> int: ...

    @property
    def role(self) -> int: ...

    @property
    def challenge(self) -> int: ...

    @property
    def peer_challenge(self) -> int: ...

    @property
    def seq(self) -> int: ...


M = TypeVar("M", bound=_Numbered)  # a version's message union
# A HELLO's first twelve fields (protocol.Hello's order: nonces, role, mode, period,
# timeout, the limits, challenges), shared by every version.
HelloFields = tuple[int, int, int, int, int, int, float, float, float, float, int, int]
H = TypeVar("H", bound=_Handshake)  # its HELLO


class SessionEndpoint(Generic[M, H]):
    """One side of the link: nonce, handshake state, session key, sequence filter; the
    rules of the module docstring, for a version whose messages are M and HELLOs H. A
    subclass provides `decode`, `encode`, `hello_type` and `_new_hello`."""

    hello_type: type[H]

    __slots__ = (
        "challenge",
        "expected",
        "filter",
        "heard",
        "heard_challenge",
        "hello_interval_ns",
        "keys",
        "last_hello_ns",
        "mac",
        "next_hello_ns",
        "nonce",
        "past",
        "peer",
        "peer_role",
        "reply_due",
        "role",
        "sessions",
        "tx_seq",
    )

    def __init__(
        self,
        keys: rp.Keys,
        role: int,
        expected: tuple[type, ...],
        max_rate: float,
        nonce: int | None = None,
        hello_interval_ns: int = 1_000_000_000,
    ) -> None:
        """`expected`: the message types the peer sends besides HELLO; `max_rate`: the
        most datagrams per second it sends (the sequence window); `hello_interval_ns`:
        the period of this side's HELLO (the first is due at once)."""
        self.keys = keys
        self.role = role
        self.peer_role = rp.ROLE_HOST if role == rp.ROLE_RIG else rp.ROLE_RIG
        self.expected = expected
        self.nonce = nonce or rp.new_nonce()
        self.challenge = rp.new_nonce()  # what a binding HELLO must echo; new at every bind
        self.heard = 0  # the peer's nonce from its last authentic HELLO: what we echo
        self.heard_challenge = 0  # and its challenge then
        self.peer = 0  # the peer nonce of the bound session; 0: not bound
        self.mac: hashlib.blake2s | None = None
        self.filter = rp.SequenceFilter(max_rate)
        self.past: set[int] = set()  # peer nonces bound before in this run
        self.reply_due = False  # our echo changed: send a HELLO now
        self.sessions = 0  # sessions bound in this run
        self.tx_seq = 0  # the sequence number of the next datagram this side sends
        self.hello_interval_ns = hello_interval_ns
        self.next_hello_ns = 0  # clock of the callers (ns)
        self.last_hello_ns = -HELLO_REPLY_MIN_NS

    @property
    def bound(self) -> bool:
        """True once a handshake gave this side a session key."""
        return self.mac is not None

    def decode(self, data: bytes | bytearray | memoryview) -> M:
        """Authenticate and parse with this side's keys (ProtocolError if not valid)."""
        raise NotImplementedError

    def encode(self, msg: M) -> bytes:
        """Tag with this side's keys; a session type before the handshake: NoSession."""
        raise NotImplementedError

    def _new_hello(self, fields: HelloFields, seq: int, stamp_ns: int) -> H:
        """The version's HELLO of version 3's twelve `fields` (protocol.Hello's order)."""
        raise NotImplementedError

    def encode_next(self, msg: M) -> tuple[int, bytes]:
        """`msg` numbered with this side's next sequence number and tagged: (seq, bytes).
        A session type before the handshake: NoSession (the number is used up)."""
        seq = self.tx_seq
        self.tx_seq = (seq + 1) & rp.U32
        return seq, self.encode(msg._replace(seq=seq))

    def hello_due(self, now_ns: int) -> bool:
        """True when this side should send a HELLO at now_ns: its interval is over, or
        the peer's nonce changed (`reply_due`) and the last HELLO is HELLO_REPLY_MIN_NS old."""
        return now_ns >= self.next_hello_ns or (
            self.reply_due and now_ns - self.last_hello_ns >= HELLO_REPLY_MIN_NS
        )

    def hello(
        self,
        mode: int,
        control_period_ns: int,
        timeout_us: int,
        u_max: float,
        i_max: float = 0.0,
        x_lo: float = 0.0,
        x_hi: float = 0.0,
        seq: int = 0,
        stamp_ns: int = 0,
        now_ns: int | None = None,
    ) -> H:
        """This side's HELLO, echoing the last peer nonce and challenge heard; with
        `now_ns` (the time it is sent) the next one is scheduled from it (`hello_due`)."""
        self.reply_due = False
        if now_ns is not None:
            self.last_hello_ns = now_ns
            self.next_hello_ns = now_ns + self.hello_interval_ns
        fields: HelloFields = (
            self.nonce,
            self.heard,
            self.role,
            mode,
            control_period_ns,
            timeout_us,
            u_max,
            i_max,
            x_lo,
            x_hi,
            self.challenge,
            self.heard_challenge,
        )
        return self._new_hello(fields, seq, stamp_ns)

    def receive(self, msg: M, now_ns: int) -> str:
        """The verdict on an authentic message (one `decode` returned) arriving at now_ns."""
        if isinstance(msg, self.hello_type):
            if msg.role != self.peer_role:
                return UNEXPECTED_TYPE
            if msg.nonce != self.heard or msg.challenge != self.heard_challenge:
                self.heard = msg.nonce
                self.heard_challenge = msg.challenge
                self.reply_due = True
            if msg.peer_nonce != self.nonce:
                return UNBOUND_HELLO
            if msg.nonce != self.peer:
                # A HELLO made before our last bind echoes a retired challenge: it
                # proves nothing about the peer being alive now (issue 22).
                if msg.peer_challenge != self.challenge or msg.nonce in self.past:
                    return OLD_SESSION
                if len(self.past) >= MAX_PAST_SESSIONS:
                    self._start_over()
                    return UNBOUND_HELLO
                self._bind(msg.nonce)
                self.filter.check(msg.seq, now_ns)
                return BOUND
        elif not isinstance(msg, self.expected):
            return UNEXPECTED_TYPE
        verdict = self.filter.check(msg.seq, now_ns)
        return ACCEPTED if verdict == rp.SequenceFilter.ACCEPT else SEQUENCE_VERDICTS[verdict]

    def _start_over(self) -> None:
        """Bound the memory of past sessions: a fresh nonce makes every one of them
        unbindable anyway (they were all bound to the old nonce); a new handshake follows."""
        self.past.clear()
        self.nonce = rp.new_nonce()
        self.challenge = rp.new_nonce()
        self.peer = 0
        self.mac = None
        self.reply_due = True

    def _bind(self, peer: int) -> None:
        """Bind the session (our nonce, `peer`) and retire the challenge it echoed, so
        that no HELLO made before this moment can bind another session."""
        if self.peer:
            self.past.add(self.peer)
        self.peer = peer
        rig, host = (self.nonce, peer) if self.role == rp.ROLE_RIG else (peer, self.nonce)
        self.mac = self.keys.session(rig, host)
        self.filter.reset()
        self.challenge = rp.new_nonce()
        self.reply_due = True  # the peer may not have bound yet: it needs our echo
        self.sessions += 1


class Endpoint(SessionEndpoint[rp.Message, rp.Hello]):
    """Version 3's side of the link (protocol.py's codec and HELLO)."""

    __slots__ = ()
    hello_type = rp.Hello

    def decode(self, data: bytes | bytearray | memoryview) -> rp.Message:
        """Authenticate and parse with this side's keys (ProtocolError if not valid)."""
        return rp.decode(data, self.keys, self.mac)

    def encode(self, msg: rp.Message) -> bytes:
        """Tag with this side's keys; a session type before the handshake: NoSession."""
        return rp.encode(msg, self.keys, self.mac)

    def _new_hello(self, fields: HelloFields, seq: int, stamp_ns: int) -> rp.Hello:
        return rp.Hello(*fields, seq=seq, stamp_ns=stamp_ns)
