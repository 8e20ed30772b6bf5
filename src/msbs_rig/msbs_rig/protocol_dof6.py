"""Rig protocol version 4: the 6-DOF rig's ten coils and C1's pose (issue 24).

Version 3 (protocol.py) carries one coil and one position: the x-axis rig, unchanged. This
version carries what the 6-DOF loop exchanges each period (docs/model-6dof.md, Sections 10
and 15): the rig's SAMPLE has the step, C1's pose (x, y, z [m], pitch, yaw [rad], the
loop's axes in msbs.sixdof.sensor.POSE_AXES' order) with one validity bit per axis, the
ten coil currents and the ten voltages applied over the previous period; the host's
COMMAND has the step and ten coil voltages with the ENABLE, ESTOP and REARM flags of
version 3. docs/rig-protocol.md, "Version 4", has the byte tables.

What stays version 3's: the 20-byte header (only its version byte is 4), the 16-byte
keyed BLAKE2s tag and its keys (`protocol.Keys`: HELLO with the pre-shared key, every
other type with the session key of the handshake), the handshake with nonces and
challenges and the sequence window (session.Endpoint: `Endpoint6` is one with this
codec), STATUS as it is, and every field check (no non-finite float on the wire, no
reserved bit, the HELLO's limits in the plant table's ranges).

Negotiation: the HELLO is version 3's plus a coil count (1 or 10). A side speaks one
(version, coils): an authentic HELLO of another version, or of this version with another
coil count, is refused by name and binds nothing (`PeerVersion`, `Endpoint6.receive`'s
WRONG_COILS). A version 3 side refuses every version 4 datagram as it refuses any other
version (`BadVersion`), so neither side binds a session it cannot serve. The data
layout is generic in the coil count (`Codec(coils)`); the 6-DOF rig is 10 coils.

Bad input names what was wrong, one ProtocolError subclass per counter, as in version 3:
Truncated / Oversized (`SAMPLE of 90 bytes, expected 258 (10 coils)`), `WrongCoils` (a
datagram of another coil count, by its size or its count byte), BadTag, BadValue (a NaN
voltage: `COMMAND: non-finite voltages[3]=nan in the payload`), PeerVersion.
`decode_any` decodes a datagram of either version: old datagrams still decode.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, NamedTuple

from msbs_rig import protocol as rp
from msbs_rig import session as rs

__all__ = [
    "COILS",
    "COIL_COUNTS",
    "DECODE_REASON",
    "POSE_ALL_VALID",
    "POSE_AXES",
    "VERSION",
    "WRONG_COILS",
    "Codec",
    "Command6",
    "Endpoint6",
    "Hello6",
    "Message6",
    "PeerVersion",
    "Sample6",
    "WrongCoils",
    "codec",
    "decode_any",
]

VERSION = 4
COILS = 10  # the 6-DOF rig's coils (docs/model-6dof.md, Section 2)
COIL_COUNTS = (1, COILS)  # what a HELLO may offer
POSE_AXES = ("x", "y", "z", "pitch", "yaw")  # msbs.sixdof.sensor.POSE_AXES
POSE_ALL_VALID = (1 << len(POSE_AXES)) - 1  # pose_valid with every axis valid
WRONG_COILS = "wrong_coils"  # Endpoint6.receive's verdict on a HELLO of another coil count


class PeerVersion(rp.BadVersion):
    """An authentic datagram of a protocol version this side knows but does not speak
    (a version 3 peer: the x-axis rig, one coil)."""


class WrongCoils(rp.BadValue):
    """A datagram of another coil count than this side's (by its size or its count byte)."""


class Sample6(NamedTuple):
    """Rig -> host, once per control period: C1's pose, the coil currents, what was applied."""

    step: int  # control step k (t = k T_s on the rig clock)
    pose: tuple[float, ...]  # x, y, z [m], pitch, yaw [rad]; 0.0 on an invalid axis
    pose_valid: int  # bit j set: axis POSE_AXES[j] valid
    currents: tuple[float, ...]  # [A], one per coil; all 0.0 when ST_CURRENT_INVALID
    voltages: tuple[float, ...]  # applied over the previous period, after all limits [V]
    command_step: int  # step of the command applied over the previous period, NO_STEP if none
    status: int  # protocol.ST_* bits; ST_CCD_INVALID: some pose axis invalid
    seq: int = 0
    stamp_ns: int = 0
    flags: int = 0

    @property
    def valid(self) -> list[bool]:
        """Per pose axis, whether C1's value is valid (the loop's y_valid)."""
        return [bool(self.pose_valid >> j & 1) for j in range(len(POSE_AXES))]

    @property
    def current_valid(self) -> bool:
        """True unless the rig flags the current samples invalid."""
        return not self.status & rp.ST_CURRENT_INVALID

    @property
    def measured_pose(self) -> list[float]:
        """The pose with NaN on each invalid axis (what the loop and the messages carry)."""
        m = self.pose_valid
        return [v if m >> j & 1 else math.nan for j, v in enumerate(self.pose)]

    @property
    def measured_currents(self) -> list[float]:
        """The currents, NaN when they are invalid."""
        if self.status & rp.ST_CURRENT_INVALID:
            return [math.nan] * len(self.currents)
        return list(self.currents)


class Command6(NamedTuple):
    """Host -> rig: the coil voltages answering sample `step` (CMD_* flags as version 3)."""

    step: int
    voltages: tuple[float, ...]  # [V], one per coil; the rig clamps each to its u_max
    seq: int = 0
    stamp_ns: int = 0
    flags: int = 0


class Hello6(NamedTuple):
    """Version 3's HELLO (protocol.Hello: nonces, challenges, limits) and the coil count
    the sender drives (1 or 10). x_lo, x_hi: the coil gap along x, as version 3."""

    nonce: int
    peer_nonce: int
    role: int
    mode: int
    control_period_ns: int
    timeout_us: int
    u_max: float
    i_max: float
    x_lo: float
    x_hi: float
    challenge: int
    peer_challenge: int
    coils: int
    seq: int = 0
    stamp_ns: int = 0
    flags: int = 0

    def v3(self) -> rp.Hello:
        """The same HELLO as version 3's type, for the handshake's rules (session.py)."""
        return rp.Hello(*self[:12], seq=self.seq, stamp_ns=self.stamp_ns, flags=self.flags)


Message6 = Sample6 | Command6 | Hello6 | rp.Status


def _finite(name: str, field: str, values: Sequence[float]) -> None:
    # One sum is finite whenever every value is (the common case, at 2 kHz); a NaN or an
    # infinity makes it non-finite, and so may an overflow of finite values: look then.
    if math.isfinite(sum(values)):
        return
    for j, v in enumerate(values):
        if not math.isfinite(v):
            raise rp.BadValue(f"{name}: non-finite {field}[{j}]={v!r} in the payload")


def _coils(name: str, field: str, values: Sequence[float], n: int) -> None:
    if len(values) != n:
        raise WrongCoils(f"{name}: {len(values)} {field}, this session has {n} coils")


class _Spec(NamedTuple):
    type_id: int
    name: str
    body: struct.Struct
    size: int
    flag_mask: int


def _spec(type_id: int, name: str, fmt: str, flag_mask: int = 0) -> _Spec:
    body = struct.Struct(rp.HEADER.format + fmt)
    return _Spec(type_id, name, body, body.size + rp.TAG_SIZE, flag_mask)


_HELLO_FMT = "QQBBIIddddQQB"
_STATUS_FMT = "IIIIIIII"
_CMD_FLAGS = rp.CMD_ENABLE | rp.CMD_ESTOP | rp.CMD_REARM


class Codec:
    """Encode and decode version 4 datagrams for `coils` coils (structs compiled once).

    `encode(msg, keys, session)` and `decode(data, keys, session)` as protocol.py's:
    HELLO tagged with the pre-shared key's HELLO state, the rest with the session's;
    `encode` refuses what `decode` would (BadValue, WrongCoils), so neither side sends
    what the other refuses."""

    __slots__ = ("_by_type", "_other", "coils", "command", "hello", "sample", "sizes", "status")

    def __init__(self, coils: int) -> None:
        if coils not in COIL_COUNTS:
            raise ValueError(f"coils={coils!r}: version 4 carries 1 or {COILS} coils")
        self.coils = n = coils
        self.sample = _spec(rp.SAMPLE, "SAMPLE", f"QB5dB{n}d{n}dQI")
        self.command = _spec(rp.COMMAND, "COMMAND", f"QB{n}d", _CMD_FLAGS)
        self.hello = _spec(rp.HELLO, "HELLO", _HELLO_FMT)
        self.status = _spec(rp.STATUS, "STATUS", _STATUS_FMT)
        specs = (self.sample, self.command, self.hello, self.status)
        self._by_type = {s.type_id: s for s in specs}
        self.sizes = {s.name: s.size for s in specs}
        # The sizes of the other coil count's SAMPLE and COMMAND: named WrongCoils.
        m = COILS if n == 1 else 1
        self._other = {
            rp.SAMPLE: struct.calcsize("<" + rp.HEADER.format[1:] + f"QB5dB{m}d{m}dQI")
            + rp.TAG_SIZE,
            rp.COMMAND: struct.calcsize("<" + rp.HEADER.format[1:] + f"QB{m}d") + rp.TAG_SIZE,
        }

    # -- encode ---------------------------------------------------------------------
    def check(self, msg: Message6) -> None:
        """Raise BadValue (WrongCoils) for a field `decode` would refuse."""
        self._CHECKS[type(msg)](self, msg)

    def _check_sample(self, m: Sample6) -> None:
        n = self.coils
        if len(m.pose) != len(POSE_AXES):
            raise rp.BadValue(f"SAMPLE: pose has {len(m.pose)} values, expected 5 (x..yaw)")
        _coils("SAMPLE", "currents", m.currents, n)
        _coils("SAMPLE", "voltages", m.voltages, n)
        _finite("SAMPLE", "pose", m.pose)
        _finite("SAMPLE", "currents", m.currents)
        _finite("SAMPLE", "voltages", m.voltages)
        if m.pose_valid & ~POSE_ALL_VALID:
            raise rp.BadValue(f"SAMPLE: pose_valid {m.pose_valid:#x} has bits above the 5 axes")
        if m.status & ~rp.STATUS_MASK:
            raise rp.BadValue(f"SAMPLE: reserved status bits set: {m.status:#x}")
        if bool(m.status & rp.ST_CCD_INVALID) != (m.pose_valid != POSE_ALL_VALID):
            raise rp.BadValue(
                f"SAMPLE: ccd_invalid {'set' if m.status & rp.ST_CCD_INVALID else 'clear'}"
                f" but pose_valid={m.pose_valid:#04x} (set iff some axis is invalid)"
            )

    def _check_command(self, m: Command6) -> None:
        if m.flags & ~_CMD_FLAGS:
            raise rp.BadValue(f"COMMAND: flags {m.flags:#x} not allowed")
        _coils("COMMAND", "voltages", m.voltages, self.coils)
        _finite("COMMAND", "voltages", m.voltages)

    def _check_hello(self, m: Hello6) -> None:
        if m.coils not in COIL_COUNTS:
            raise rp.BadValue(f"HELLO: coils={m.coils} is not 1 or {COILS}")
        rp.check(m.v3())

    def _check_status(self, m: rp.Status) -> None:
        rp.check(m)

    _CHECKS: ClassVar[dict[type, Callable[[Codec, Any], None]]] = {
        Sample6: _check_sample,
        Command6: _check_command,
        Hello6: _check_hello,
        rp.Status: _check_status,
    }

    def encode(self, msg: Message6, keys: rp.Keys, session: hashlib.blake2s | None) -> bytes:
        """Check, pack (seq, stamp_ns, flags in the header) and tag `msg`."""
        self.check(msg)
        if isinstance(msg, Sample6):
            s = self.sample
            head: tuple[Any, ...] = (msg.step, self.coils, *msg.pose, msg.pose_valid)
            payload = (*head, *msg.currents, *msg.voltages, msg.command_step, msg.status)
        elif isinstance(msg, Command6):
            s, payload = self.command, (msg.step, self.coils, *msg.voltages)
        elif isinstance(msg, Hello6):
            s, payload = self.hello, tuple(msg[:13])
        else:
            s, payload = self.status, tuple(msg[:8])
        mac = keys.hello if s.type_id == rp.HELLO else _session(s, session)
        mac = mac.copy()
        body = s.body.pack(
            rp.MAGIC, VERSION, s.type_id, msg.flags, msg.seq & rp.U32, msg.stamp_ns, *payload
        )
        mac.update(body)
        return body + mac.digest()

    # -- decode ---------------------------------------------------------------------
    def decode(
        self,
        data: bytes | bytearray | memoryview,
        keys: rp.Keys,
        session: hashlib.blake2s | None = None,
    ) -> Message6:
        """Parse and authenticate one version 4 datagram of this codec's coil count.

        Checks in version 3's order: length, magic, version (an authentic version 3
        datagram: PeerVersion, by name), type, exact size (another coil count's:
        WrongCoils), key, tag, flags, fields (the count byte: WrongCoils)."""
        n = len(data)
        if n < rp.MIN_SIZE:
            raise rp.Truncated(
                f"datagram of {n} bytes is shorter than the {rp.MIN_SIZE}-byte minimum"
            )
        magic, version, type_id, flags, seq, stamp = rp.HEADER.unpack_from(data, 0)
        if magic != rp.MAGIC:
            raise rp.BadMagic(f"magic {magic:#010x} is not {rp.MAGIC:#010x} (b'MSBS')")
        if version != VERSION:
            self._refuse_version(data, version, keys, session)
        s = self._by_type.get(type_id)
        if s is None:
            raise rp.BadType(f"message type {type_id} is unknown in version 4 (known: 1-4)")
        if n != s.size:
            if n == self._other.get(type_id):
                m = COILS if self.coils == 1 else 1
                raise WrongCoils(
                    f"{s.name} of {n} bytes is the size of {m} coil(s): this session has"
                    f" {self.coils} (expected {s.size} bytes)"
                )
            kind = rp.Truncated if n < s.size else rp.Oversized
            raise kind(f"{s.name} of {n} bytes, expected {s.size} ({self.coils} coils)")
        mac = (keys.hello if type_id == rp.HELLO else _session(s, session)).copy()
        view = memoryview(data)
        mac.update(view[: n - rp.TAG_SIZE])
        if not hmac.compare_digest(mac.digest(), view[n - rp.TAG_SIZE :]):
            raise rp.BadTag(
                f"{s.name}: authentication tag does not match (another key or "
                "session, or altered in transit)"
            )
        if flags & ~s.flag_mask:
            raise rp.BadValue(f"{s.name}: flags {flags:#x} not allowed")
        f = s.body.unpack_from(data, 0)[6:]
        msg = self._parse(type_id, f, seq, stamp, flags)
        self.check(msg)
        return msg

    def _parse(
        self, type_id: int, f: tuple[Any, ...], seq: int, stamp: int, flags: int
    ) -> Message6:
        if type_id == rp.HELLO:
            hello: Hello6 = Hello6._make((*f, seq, stamp, flags))
            return hello
        if type_id == rp.STATUS:
            status: rp.Status = rp.Status._make((*f, seq, stamp, flags))
            return status
        if f[1] != self.coils:
            name = "SAMPLE" if type_id == rp.SAMPLE else "COMMAND"
            raise WrongCoils(f"{name}: coil count {f[1]}, this session has {self.coils}")
        n = self.coils
        if type_id == rp.COMMAND:
            return Command6(f[0], f[2:], seq, stamp, flags)
        return Sample6(
            f[0], f[2:7], f[7], f[8 : 8 + n], f[8 + n : 8 + 2 * n], f[-2], f[-1], seq, stamp, flags
        )

    def _refuse_version(
        self,
        data: bytes | bytearray | memoryview,
        version: int,
        keys: rp.Keys,
        session: hashlib.blake2s | None,
    ) -> None:
        """Raise for a datagram of another version: PeerVersion naming both when it is an
        authentic version 3 one (rp.decode authenticates it first), else BadVersion."""
        if version == rp.VERSION:
            msg = rp.decode(data, keys, session)  # raises its own error if not authentic
            raise PeerVersion(
                f"{type(msg).__name__.upper()} of protocol version 3 (the x-axis rig, 1 coil):"
                f" this side speaks version 4 with {self.coils} coils"
            )
        raise rp.BadVersion(
            f"protocol version {version} is not spoken here (3: the x-axis rig, 1 coil;"
            f" 4: {self.coils} coils, this side)"
        )


def _session(s: _Spec, session: hashlib.blake2s | None) -> hashlib.blake2s:
    if session is None:
        raise rp.NoSession(f"{s.name} before the handshake: no session key yet")
    return session


_CODECS = {n: Codec(n) for n in COIL_COUNTS}


def codec(coils: int = COILS) -> Codec:
    """The version 4 codec of `coils` coils (1 or 10), built once."""
    if coils not in _CODECS:
        raise ValueError(f"coils={coils!r}: version 4 carries 1 or {COILS} coils")
    return _CODECS[coils]


def decode_any(
    data: bytes | bytearray | memoryview,
    keys: rp.Keys,
    session: hashlib.blake2s | None = None,
    coils: int = COILS,
) -> rp.Message | Message6:
    """Decode a datagram of either version: version 3 with protocol.decode (unchanged),
    version 4 with the codec of `coils`; anything else BadVersion (or what fails first)."""
    if len(data) > 4 and data[4] == rp.VERSION:
        return rp.decode(data, keys, session)
    return codec(coils).decode(data, keys, session)


# The drop counter of each decode error: version 3's (the host link's) and version 4's two.
DECODE_REASON: dict[type, str] = {
    rp.Truncated: "truncated",
    rp.Oversized: "oversized",
    rp.BadMagic: "bad_magic",
    rp.BadVersion: "bad_version",
    PeerVersion: "peer_version",
    rp.BadType: "bad_type",
    rp.NoSession: "no_session",
    rp.BadTag: "bad_tag",
    rp.BadValue: "bad_value",
    WrongCoils: WRONG_COILS,
}


class Endpoint6(rs.SessionEndpoint[Message6, Hello6]):
    """The handshake's side (session.SessionEndpoint) speaking version 4 with `coils`
    coils: the same handshake, session key and sequence window, this module's codec, and
    HELLOs that carry the coil count.

    An authentic HELLO offering another coil count binds nothing and is not echoed: the
    verdict is WRONG_COILS and `refusal` says what was offered against what this side
    drives. A version 3 peer's HELLO does not decode here (PeerVersion)."""

    __slots__ = ("codec", "coils", "refusal")
    hello_type = Hello6

    def __init__(
        self,
        keys: rp.Keys,
        role: int,
        expected: tuple[type, ...],
        max_rate: float,
        nonce: int | None = None,
        hello_interval_ns: int = 1_000_000_000,
        coils: int = COILS,
    ) -> None:
        """As session.Endpoint's; `coils`: the coil count this side drives (1 or 10)."""
        super().__init__(keys, role, expected, max_rate, nonce, hello_interval_ns)
        self.codec = codec(coils)
        self.coils = coils
        self.refusal = ""  # why the last refused HELLO was refused

    def decode(self, data: bytes | bytearray | memoryview) -> Message6:
        """Authenticate and parse a version 4 datagram (ProtocolError if not valid)."""
        return self.codec.decode(data, self.keys, self.mac)

    def encode(self, msg: Message6) -> bytes:
        """Tag with this side's keys; a session type before the handshake: NoSession."""
        return self.codec.encode(msg, self.keys, self.mac)

    def _new_hello(self, fields: rs.HelloFields, seq: int, stamp_ns: int) -> Hello6:
        return Hello6(*fields, self.coils, seq=seq, stamp_ns=stamp_ns)

    def receive(self, msg: Message6, now_ns: int) -> str:
        """SessionEndpoint.receive, after the coil count of a HELLO (WRONG_COILS)."""
        if isinstance(msg, Hello6) and msg.coils != self.coils:
            self.refusal = f"the peer drives {msg.coils} coil(s), this side {self.coils}: refused"
            return WRONG_COILS
        return super().receive(msg, now_ns)
