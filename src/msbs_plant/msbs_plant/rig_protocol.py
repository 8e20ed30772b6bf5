"""Binary UDP protocol between the host (hardware bridge) and the rig I/O computer.

Every datagram is one fixed-size message: a 20-byte header, a payload whose size the
message type fixes, and a CRC-32 (zlib) over everything before it. Little-endian,
no padding. docs/rig-protocol.md has the byte tables and the rules; this module is the
only place that packs or unpacks the bytes.

`decode` returns a typed message or raises a ProtocolError subclass naming what was
wrong. The wire never carries a non-finite float: an invalid sensor value is sent as
0.0 with its status bit set, so NaN or inf in a payload always means a broken sender.
All structs are compiled once at import: this runs at 2 kHz in Python.
"""

from __future__ import annotations

import math
import struct
import zlib
from typing import NamedTuple

MAGIC = 0x5342534D  # b"MSBS" read little-endian
VERSION = 1

HEADER = struct.Struct("<IBBHIQ")  # magic, version, type, flags, seq, stamp_ns
CRC = struct.Struct("<I")
HEADER_SIZE = HEADER.size  # 20
MIN_SIZE = HEADER_SIZE + CRC.size
RECV_BUFFER = 2048  # larger than any message, so an oversized datagram is seen as such

# Message types.
SAMPLE = 1
COMMAND = 2
HELLO = 3
STATUS = 4
FAULT = 5

# COMMAND flags (header flags field).
CMD_ENABLE = 0x1  # apply the voltage; without it the rig applies 0 V (disarmed)
CMD_ESTOP = 0x2  # latch the rig's e-stop: 0 V until a REARM
CMD_REARM = 0x4  # clear the rig's e-stop latch (ignored if ESTOP is also set)

# SAMPLE / STATUS status word bits.
ST_CCD_INVALID = 1 << 0
ST_CURRENT_INVALID = 1 << 1
ST_ESTOP = 1 << 2
ST_VOLTAGE_LIMITED = 1 << 3
ST_CURRENT_LIMITED = 1 << 4
ST_OUT_OF_GAP = 1 << 5
ST_WATCHDOG = 1 << 6
ST_FAULT_INJECTION = 1 << 7
ST_DISARMED = 1 << 8
STATUS_BITS = {
    ST_CCD_INVALID: "ccd_invalid",
    ST_CURRENT_INVALID: "current_invalid",
    ST_ESTOP: "estop",
    ST_VOLTAGE_LIMITED: "voltage_limited",
    ST_CURRENT_LIMITED: "current_limited",
    ST_OUT_OF_GAP: "out_of_gap",
    ST_WATCHDOG: "watchdog",
    ST_FAULT_INJECTION: "fault_injection",
    ST_DISARMED: "disarmed",
}
STATUS_MASK = sum(STATUS_BITS)

NO_STEP = 0xFFFFFFFFFFFFFFFF  # SAMPLE.command_step before any command was applied
U32 = 0xFFFFFFFF

ROLE_RIG = 0
ROLE_HOST = 1
MODE_REALTIME = 0
MODE_LOCKSTEP = 1

DIR_TX = 1  # fault injection on what the rig sends (samples, hello, status)
DIR_RX = 2  # fault injection on what the rig receives (commands)


class ProtocolError(ValueError):
    """A datagram that is not a valid message; subclasses say which check failed."""


class BadMagic(ProtocolError):
    pass


class BadVersion(ProtocolError):
    pass


class BadType(ProtocolError):
    pass


class BadLength(ProtocolError):
    pass


class Truncated(BadLength):
    pass


class Oversized(BadLength):
    pass


class BadChecksum(ProtocolError):
    pass


class BadValue(ProtocolError):
    """Checksum fine but a field is not allowed: non-finite float, reserved bits, range."""


class Sample(NamedTuple):
    """Rig -> host, once per control period."""

    step: int  # control step k of this sample (t = k T_s on the rig clock)
    position: float  # CCD position [m]; 0.0 when ST_CCD_INVALID
    current: float  # coil current [A]; 0.0 when ST_CURRENT_INVALID
    voltage: float  # voltage applied over the previous period, after limits [V]
    command_step: int  # step of the command applied over the previous period, NO_STEP if none
    status: int  # ST_* bits
    seq: int = 0
    stamp_ns: int = 0  # rig clock
    flags: int = 0

    @property
    def position_valid(self) -> bool:
        return not self.status & ST_CCD_INVALID

    @property
    def current_valid(self) -> bool:
        return not self.status & ST_CURRENT_INVALID

    @property
    def measured_position(self) -> float:
        """Position, NaN when the CCD sample is invalid (what the ROS messages carry)."""
        return math.nan if self.status & ST_CCD_INVALID else self.position

    @property
    def measured_current(self) -> float:
        return math.nan if self.status & ST_CURRENT_INVALID else self.current


class Command(NamedTuple):
    """Host -> rig: the voltage answering sample `step`."""

    step: int
    voltage: float  # [V], the rig clamps to its u_max
    seq: int = 0
    stamp_ns: int = 0  # host clock
    flags: int = 0  # CMD_* bits


class Hello(NamedTuple):
    """Either direction, at start and every second: announces a session and the limits.

    A HELLO with a new `session` resets the receiver's sequence check, so a restarted
    peer (whose sequence numbers start again at 0) is accepted again.
    """

    session: int  # random, non-zero, new at every start
    role: int  # ROLE_RIG or ROLE_HOST
    mode: int  # MODE_REALTIME or MODE_LOCKSTEP (rig); 0 from the host
    control_period_ns: int
    timeout_us: int  # rig: command watchdog or lockstep timeout; host: sample timeout
    u_max: float  # [V]
    i_max: float  # [A]
    x_lo: float  # coil gap [m]
    x_hi: float
    seq: int = 0
    stamp_ns: int = 0
    flags: int = 0


class Status(NamedTuple):
    """Rig -> host, 10 Hz: the rig's own counters (wrap at 2^32)."""

    status: int
    commands_accepted: int
    commands_rejected: int  # failed to decode or came from the wrong address
    duplicates: int
    out_of_order: int
    watchdog_trips: int
    lockstep_timeouts: int
    faulted_datagrams: int  # datagrams the fault injector dropped or altered
    seq: int = 0
    stamp_ns: int = 0
    flags: int = 0


class Fault(NamedTuple):
    """Control -> rig emulator: replace its fault-injection settings (not for a real rig)."""

    drop: float  # probabilities per datagram, [0, 1]
    duplicate: float
    reorder: float
    corrupt: float
    truncate: float
    oversize: float
    delay_ms: float  # [0, 10000]
    silence_s: float  # [0, 3600], starts when the message arrives
    seed: int
    direction: int  # DIR_TX | DIR_RX bits, non-zero
    seq: int = 0
    stamp_ns: int = 0
    flags: int = 0


Message = Sample | Command | Hello | Status | Fault


def _finite(msg: Message, *names: str) -> None:
    for name in names:
        v = getattr(msg, name)
        if not math.isfinite(v):
            raise BadValue(f"{type(msg).__name__.upper()}: non-finite {name}={v!r} in the payload")


def _check_sample(m: Sample) -> None:
    _finite(m, "position", "current", "voltage")
    if m.status & ~STATUS_MASK:
        raise BadValue(f"SAMPLE: reserved status bits set: {m.status:#x}")


def _check_command(m: Command) -> None:
    _finite(m, "voltage")


def _check_hello(m: Hello) -> None:
    _finite(m, "u_max", "i_max", "x_lo", "x_hi")
    if m.session == 0:
        raise BadValue("HELLO: session must be non-zero")
    if m.role not in (ROLE_RIG, ROLE_HOST):
        raise BadValue(f"HELLO: role {m.role} is not 0 (rig) or 1 (host)")
    if m.mode not in (MODE_REALTIME, MODE_LOCKSTEP):
        raise BadValue(f"HELLO: mode {m.mode} is not 0 (realtime) or 1 (lockstep)")
    if m.control_period_ns == 0:
        raise BadValue("HELLO: control_period_ns must be positive")


def _check_status(m: Status) -> None:
    if m.status & ~STATUS_MASK:
        raise BadValue(f"STATUS: reserved status bits set: {m.status:#x}")


_FAULT_PROBS = ("drop", "duplicate", "reorder", "corrupt", "truncate", "oversize")


def _check_fault(m: Fault) -> None:
    _finite(m, *m._fields[:8])
    for name in _FAULT_PROBS:
        p = getattr(m, name)
        if not 0.0 <= p <= 1.0:
            raise BadValue(f"FAULT: {name}={p!r} is out of range [0, 1]")
    if not 0.0 <= m.delay_ms <= 10000.0:
        raise BadValue(f"FAULT: delay_ms={m.delay_ms!r} is out of range [0, 10000]")
    if not 0.0 <= m.silence_s <= 3600.0:
        raise BadValue(f"FAULT: silence_s={m.silence_s!r} is out of range [0, 3600]")
    if not m.direction or m.direction & ~(DIR_TX | DIR_RX):
        raise BadValue(f"FAULT: direction={m.direction} must be 1 (tx), 2 (rx) or 3 (both)")


class _Spec(NamedTuple):
    type_id: int
    name: str
    cls: type
    payload: struct.Struct
    body: struct.Struct  # header + payload
    size: int  # whole datagram
    flag_mask: int
    check: object  # callable(msg) -> None, raises BadValue


def _spec(type_id: int, name: str, cls: type, fmt: str, flag_mask: int, check: object) -> _Spec:
    payload = struct.Struct("<" + fmt)
    body = struct.Struct(HEADER.format + fmt)
    return _Spec(type_id, name, cls, payload, body, body.size + CRC.size, flag_mask, check)


_SPECS: dict[int, _Spec] = {s.type_id: s for s in (
    _spec(SAMPLE, "SAMPLE", Sample, "QdddQI", 0, _check_sample),
    _spec(COMMAND, "COMMAND", Command, "Qd", CMD_ENABLE | CMD_ESTOP | CMD_REARM, _check_command),
    _spec(HELLO, "HELLO", Hello, "IBBIIdddd", 0, _check_hello),
    _spec(STATUS, "STATUS", Status, "IIIIIIII", 0, _check_status),
    _spec(FAULT, "FAULT", Fault, "ddddddddIB", 0, _check_fault),
)}
_BY_CLASS: dict[type, _Spec] = {s.cls: s for s in _SPECS.values()}
SIZES: dict[str, int] = {s.name: s.size for s in _SPECS.values()}
MAX_SIZE = max(SIZES.values())
TYPE_NAMES: dict[int, str] = {s.type_id: s.name for s in _SPECS.values()}


def encode(msg: Message) -> bytes:
    """Pack `msg` (its seq, stamp_ns and flags go into the header) and append the CRC.

    Raises BadValue for anything `decode` would refuse, so no sender can put a
    non-finite or out-of-range value on the wire; struct.error for integers that do
    not fit their field.
    """
    check(msg)
    spec = _BY_CLASS[type(msg)]
    n = len(msg) - 3
    body = spec.body.pack(MAGIC, VERSION, spec.type_id, msg[-1], msg[-3] & U32, msg[-2], *msg[:n])
    return body + CRC.pack(zlib.crc32(body))


def check(msg: Message) -> None:
    """Raise BadValue if `msg` has a field `decode` would refuse (what `encode` checks)."""
    spec = _BY_CLASS[type(msg)]
    if msg.flags & ~spec.flag_mask:
        raise BadValue(f"{spec.name}: flags {msg.flags:#x} not allowed")
    spec.check(msg)  # type: ignore[operator]


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Parse one datagram; raises the ProtocolError subclass of the first failed check.

    Checks run in this order: minimum length, magic, version, type, exact length for
    the type, CRC, flags, field values.
    """
    n = len(data)
    if n < MIN_SIZE:
        raise Truncated(f"datagram of {n} bytes is shorter than the {MIN_SIZE}-byte minimum")
    magic, version, type_id, flags, seq, stamp = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise BadMagic(f"magic {magic:#010x} is not {MAGIC:#010x} (b'MSBS')")
    if version != VERSION:
        raise BadVersion(f"protocol version {version} is not the supported version {VERSION}")
    spec = _SPECS.get(type_id)
    if spec is None:
        raise BadType(f"message type {type_id} is unknown (known: {sorted(TYPE_NAMES)})")
    if n != spec.size:
        kind = Truncated if n < spec.size else Oversized
        raise kind(f"{spec.name} of {n} bytes, expected {spec.size}")
    (crc,) = CRC.unpack_from(data, n - 4)
    actual = zlib.crc32(memoryview(data)[: n - 4])
    if crc != actual:
        raise BadChecksum(f"{spec.name}: CRC-32 {crc:#010x} does not match computed {actual:#010x}")
    if flags & ~spec.flag_mask:
        raise BadValue(f"{spec.name}: flags {flags:#x} not allowed")
    msg = spec.cls(*spec.payload.unpack_from(data, HEADER_SIZE), seq, stamp, flags)
    spec.check(msg)  # type: ignore[operator]
    return msg


def status_names(status: int) -> list[str]:
    """Names of the set ST_* bits, lowest first."""
    return [name for bit, name in STATUS_BITS.items() if status & bit]


_WINDOW_MASK = (1 << 64) - 1


class SequenceFilter:
    """Accepts each sequence number at most once and never one older than the newest.

    Sequence numbers are u32 and wrap; "newer" is serial-number arithmetic (RFC 1982):
    up to 2^31 - 1 ahead. A 64-entry bitmap behind the newest tells a repeat
    (duplicate / replay) from an old number never seen (out of order); anything
    further behind is out of order. Both are rejected: the controller only wants the
    newest sample. `reset` is for a peer that announced a new session.
    """

    ACCEPT = 0
    DUPLICATE = 1
    OUT_OF_ORDER = 2
    WINDOW = 64

    __slots__ = ("newest", "seen")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.newest = -1
        self.seen = 0  # bit b set: newest - b was accepted

    def check(self, seq: int) -> int:
        """Classify `seq` and, if accepted, record it."""
        if self.newest < 0:
            self.newest = seq
            self.seen = 1
            return self.ACCEPT
        ahead = (seq - self.newest) & U32
        if ahead == 0:
            return self.DUPLICATE
        if ahead < 0x80000000:
            self.seen = ((self.seen << ahead) | 1) & _WINDOW_MASK if ahead < self.WINDOW else 1
            self.newest = seq
            return self.ACCEPT
        behind = 0x100000000 - ahead
        if behind < self.WINDOW and self.seen >> behind & 1:
            return self.DUPLICATE
        return self.OUT_OF_ORDER
