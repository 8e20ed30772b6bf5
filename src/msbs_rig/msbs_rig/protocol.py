"""Binary UDP protocol between the host (hardware bridge) and the rig I/O computer.

Every datagram is one fixed-size message: a 20-byte header, a payload whose size the
message type fixes, and a 16-byte authentication tag over everything before it.
Little-endian, no padding. docs/rig-protocol.md has the byte tables and the rules; this
module is the only place that packs, unpacks or authenticates the bytes.

Authentication: both ends hold one 32-byte pre-shared key (`load_key`, `make_key`). The
tag is keyed BLAKE2s truncated to 128 bits (RFC 7693 keyed mode: a MAC by design, half
the cost of HMAC-SHA256 in CPython here, see bench/bench_rig_codec.py). HELLO and FAULT
are tagged with keys derived from the pre-shared key alone; every other datagram with a
per-session key derived from the key and both sides' random nonces (`Keys.session`), so
nothing recorded in one session is accepted in another. Which HELLO binds a session is
the link's business (session.py, for link.py and emulator.py): the codec only
authenticates.

`decode` returns a typed message or raises a ProtocolError subclass naming what was
wrong. The wire never carries a non-finite float: an invalid sensor value is sent as
0.0 with its status bit set, so NaN or inf in a payload always means a broken sender.
All structs are compiled once at import: this runs at 2 kHz in Python.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import stat
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from msbs.params import PLANT_PARAMS

__all__ = [
    "CMD_ENABLE",
    "CMD_ESTOP",
    "CMD_REARM",
    "COMMAND",
    "DEFAULT_HOST_PORT",
    "DEFAULT_KEY_FILE",
    "DEFAULT_RIG_PORT",
    "DIR_RX",
    "DIR_TX",
    "FAULT",
    "HEADER",
    "HEADER_SIZE",
    "HELLO",
    "KEY_FAULT",
    "KEY_HELLO",
    "KEY_SESSION",
    "KEY_SIZE",
    "MAGIC",
    "MAX_SIZE",
    "MAX_TIMEOUT_US",
    "MIN_SIZE",
    "MODE_LOCKSTEP",
    "MODE_REALTIME",
    "NO_STEP",
    "RECV_BUFFER",
    "ROLE_HOST",
    "ROLE_RIG",
    "SAMPLE",
    "SIZES",
    "STATUS",
    "STATUS_BITS",
    "STATUS_MASK",
    "ST_CCD_INVALID",
    "ST_CURRENT_INVALID",
    "ST_CURRENT_LIMITED",
    "ST_DISARMED",
    "ST_ESTOP",
    "ST_FAULT_INJECTION",
    "ST_LOCAL_ESTOP",
    "ST_OUT_OF_GAP",
    "ST_VOLTAGE_LIMITED",
    "ST_WATCHDOG",
    "TAG_SIZE",
    "TYPE_NAMES",
    "U32",
    "VERSION",
    "BadLength",
    "BadMagic",
    "BadTag",
    "BadType",
    "BadValue",
    "BadVersion",
    "Command",
    "Fault",
    "Hello",
    "KeyFileError",
    "Keys",
    "Message",
    "NoSession",
    "Oversized",
    "ProtocolError",
    "Sample",
    "SequenceFilter",
    "Status",
    "Truncated",
    "check",
    "decode",
    "encode",
    "key_path",
    "load_key",
    "make_key",
    "new_nonce",
    "seal",
    "status_names",
]

MAGIC = 0x5342534D  # b"MSBS" read little-endian
VERSION = 3  # refused: 1 (CRC-32 only, no authentication), 2 (HELLO without a challenge)

HEADER = struct.Struct("<IBBHIQ")  # magic, version, type, flags, seq, stamp_ns
TAG_SIZE = 16  # keyed BLAKE2s, 128 bits
KEY_SIZE = 32
HEADER_SIZE = HEADER.size  # 20
MIN_SIZE = HEADER_SIZE + TAG_SIZE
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
ST_LOCAL_ESTOP = 1 << 9  # the rig's own e-stop (button, interlock): a host REARM cannot clear it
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
    ST_LOCAL_ESTOP: "local_estop",
}
STATUS_MASK = sum(STATUS_BITS)

NO_STEP = 0xFFFFFFFFFFFFFFFF  # SAMPLE.command_step before any command was applied
U32 = 0xFFFFFFFF

DEFAULT_RIG_PORT = 47100  # UDP port the rig listens on
DEFAULT_HOST_PORT = 47101  # UDP port the host (the bridge) listens on

ROLE_RIG = 0
ROLE_HOST = 1
MODE_REALTIME = 0
MODE_LOCKSTEP = 1

DIR_TX = 1  # fault injection on what the rig sends (samples, hello, status)
DIR_RX = 2  # fault injection on what the rig receives (commands)


class ProtocolError(ValueError):
    """A datagram that is not a valid message; subclasses say which check failed."""


class BadMagic(ProtocolError):
    """The first four bytes are not b'MSBS': not a datagram of this protocol."""


class BadVersion(ProtocolError):
    """A protocol version this end does not speak (version 1 is refused)."""


class BadType(ProtocolError):
    """A message type byte this end does not know or does not accept."""


class BadLength(ProtocolError):
    """The datagram's size is not its type's."""


class Truncated(BadLength):
    """Shorter than the header and tag, or than its type's size."""


class Oversized(BadLength):
    """Longer than its type's size."""


class BadTag(ProtocolError):
    """The authentication tag does not match: another key, another session, or altered."""


class NoSession(ProtocolError):
    """A session-keyed message arrived before the handshake gave this side a session key."""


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
        """True unless the rig flags the CCD sample invalid."""
        return not self.status & ST_CCD_INVALID

    @property
    def current_valid(self) -> bool:
        """True unless the rig flags the current sample invalid."""
        return not self.status & ST_CURRENT_INVALID

    @property
    def measured_position(self) -> float:
        """Position, NaN when the CCD sample is invalid (what the ROS messages carry)."""
        return math.nan if self.status & ST_CCD_INVALID else self.position

    @property
    def measured_current(self) -> float:
        """Current, NaN when the current sample is invalid (what the ROS messages carry)."""
        return math.nan if self.status & ST_CURRENT_INVALID else self.current


class Command(NamedTuple):
    """Host -> rig: the voltage answering sample `step`."""

    step: int
    voltage: float  # [V], the rig clamps to its u_max
    seq: int = 0
    stamp_ns: int = 0  # host clock
    flags: int = 0  # CMD_* bits


class Hello(NamedTuple):
    """Either direction, at start, every second and when what it echoes changes: the
    handshake (nonces, challenges) and the limits.

    A HELLO binds a session only when its `peer_nonce` is the receiver's own nonce and
    its `peer_challenge` the receiver's current challenge, which the receiver draws anew
    at every bind: a binding HELLO was made after the receiver's last bind, by a live
    peer, not recorded before it. The session key comes from both nonces
    (docs/rig-protocol.md, "Handshake"). The challenge fields come last and default to
    0 so that a HELLO built field by field reads as before; `encode` refuses a zero
    `challenge`.
    """

    nonce: int  # the sender's random u64, non-zero, new at every start
    peer_nonce: int  # the last nonce the sender heard from its peer; 0 if none yet
    role: int  # ROLE_RIG or ROLE_HOST
    mode: int  # MODE_REALTIME or MODE_LOCKSTEP (rig); 0 from the host
    control_period_ns: int
    timeout_us: int  # rig: command watchdog or lockstep timeout; host: sample timeout
    u_max: float  # [V]
    i_max: float  # [A]
    x_lo: float  # coil gap [m]
    x_hi: float
    challenge: int = 0  # the sender's random u64, non-zero, new at start and every bind
    peer_challenge: int = 0  # the last challenge the sender heard from its peer; 0 if none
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


def _limits(name: str) -> tuple[float, float]:
    """The allowed range of a plant parameter (each HELLO field checked here has one)."""
    s = PLANT_PARAMS[name]
    assert s.lo is not None and s.hi is not None, f"{name} has no range in PLANT_PARAMS"
    return float(s.lo), float(s.hi)


# HELLO limits: the plant table's ranges (one definition), so a HELLO cannot announce what
# no rig of this project may have: u_max 0 (a silenced coil), a 1e9 V chopper, no gap.
_PERIOD_LO, _PERIOD_HI = _limits("control_period")
_U_MAX = _limits("u_max")
_I_MAX = _limits("i_max")
_GAP = _limits("coil_distance")
_GAP_HI = _GAP[1]
MAX_TIMEOUT_US = 600_000_000  # 600 s: the longest lockstep timeout the emulator takes


def _in(m: Hello, name: str, value: float, lo: float, hi: float, unit: str) -> None:
    if not lo <= value <= hi:
        raise BadValue(f"HELLO: {name}={value!r} is out of range [{lo:g}, {hi:g}] {unit}")


def _check_hello(m: Hello) -> None:
    _finite(m, "u_max", "i_max", "x_lo", "x_hi")
    if m.nonce == 0:
        raise BadValue("HELLO: nonce must be non-zero")
    if m.challenge == 0:
        raise BadValue("HELLO: challenge must be non-zero")
    if m.role not in (ROLE_RIG, ROLE_HOST):
        raise BadValue(f"HELLO: role {m.role} is not 0 (rig) or 1 (host)")
    if m.mode not in (MODE_REALTIME, MODE_LOCKSTEP):
        raise BadValue(f"HELLO: mode {m.mode} is not 0 (realtime) or 1 (lockstep)")
    _in(m, "control_period_ns", m.control_period_ns, _PERIOD_LO * 1e9, _PERIOD_HI * 1e9, "ns")
    _in(m, "timeout_us", m.timeout_us, 1, MAX_TIMEOUT_US, "us")
    _in(m, "u_max", m.u_max, *_U_MAX, "V")
    if m.role == ROLE_HOST:
        if m.mode or m.i_max or m.x_lo or m.x_hi:
            raise BadValue("HELLO: a host HELLO has mode, i_max, x_lo and x_hi 0")
        return
    _in(m, "i_max", m.i_max, *_I_MAX, "A")
    _in(m, "x_hi - x_lo", m.x_hi - m.x_lo, *_GAP, "m")
    if not -_GAP_HI <= m.x_lo <= _GAP_HI:
        raise BadValue(f"HELLO: x_lo={m.x_lo!r} is out of range [{-_GAP_HI:g}, {_GAP_HI:g}] m")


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


# Which key tags a type: the pre-shared key's HELLO or FAULT key, or the session key.
KEY_HELLO = 0
KEY_FAULT = 1
KEY_SESSION = 2


class _Spec(NamedTuple):
    type_id: int
    name: str
    cls: type
    payload: struct.Struct
    body: struct.Struct  # header + payload
    size: int  # whole datagram
    flag_mask: int
    check: Callable[[Any], None]  # raises BadValue; takes the message of `cls`
    key: int  # KEY_*


def _spec(
    type_id: int,
    name: str,
    cls: type,
    fmt: str,
    flag_mask: int,
    check: Callable[[Any], None],
    key: int = KEY_SESSION,
) -> _Spec:
    payload = struct.Struct("<" + fmt)
    body = struct.Struct(HEADER.format + fmt)
    return _Spec(type_id, name, cls, payload, body, body.size + TAG_SIZE, flag_mask, check, key)


_SPECS: dict[int, _Spec] = {
    s.type_id: s
    for s in (
        _spec(SAMPLE, "SAMPLE", Sample, "QdddQI", 0, _check_sample),
        _spec(
            COMMAND, "COMMAND", Command, "Qd", CMD_ENABLE | CMD_ESTOP | CMD_REARM, _check_command
        ),
        _spec(HELLO, "HELLO", Hello, "QQBBIIddddQQ", 0, _check_hello, KEY_HELLO),
        _spec(STATUS, "STATUS", Status, "IIIIIIII", 0, _check_status),
        _spec(FAULT, "FAULT", Fault, "ddddddddIB", 0, _check_fault, KEY_FAULT),
    )
}
_BY_CLASS: dict[type, _Spec] = {s.cls: s for s in _SPECS.values()}
SIZES: dict[str, int] = {s.name: s.size for s in _SPECS.values()}
MAX_SIZE = max(SIZES.values())
TYPE_NAMES: dict[int, str] = {s.type_id: s.name for s in _SPECS.values()}


# -- keys ------------------------------------------------------------------------------------
DEFAULT_KEY_FILE = "~/.config/msbs/rig.key"


class KeyFileError(ValueError):
    """A key file that cannot be used; the message says why and what to do."""


def _mac(key: bytes, person: bytes) -> hashlib.blake2s:
    return hashlib.blake2s(key=key, digest_size=TAG_SIZE, person=person)


class Keys:
    """The MAC states derived from one pre-shared key; `session` derives a session's.

    Each purpose has its own BLAKE2s personalisation, so a tag made for one can never
    pass as another (a HELLO tag as a FAULT tag, or one session's as another's).
    Keyed states are built once and copied per datagram (0.3 us instead of 0.5 us).
    """

    __slots__ = ("_key", "fault", "hello")

    def __init__(self, key: bytes) -> None:
        if not isinstance(key, bytes) or len(key) != KEY_SIZE:
            raise KeyFileError(
                f"a rig key is {KEY_SIZE} bytes, got "
                f"{len(key) if isinstance(key, bytes) else type(key).__name__}"
            )
        self._key = key
        self.hello = _mac(key, b"msbsHELO")
        self.fault = _mac(key, b"msbsFALT")

    def session(self, rig_nonce: int, host_nonce: int) -> hashlib.blake2s:
        """MAC state of the session of these two nonces (the same on both sides)."""
        seed = struct.pack("<QQ", rig_nonce, host_nonce)
        k = hashlib.blake2s(seed, key=self._key, digest_size=KEY_SIZE, person=b"msbsSESS")
        return _mac(k.digest(), b"msbsDATA")


def new_nonce() -> int:
    """A random non-zero u64 from the OS, new at every start of a side."""
    return int.from_bytes(os.urandom(8), "little") or 1


def key_path(path: str | os.PathLike[str] | None) -> Path:
    """The key file to use: `path`, or DEFAULT_KEY_FILE when it is empty or None."""
    return Path(os.path.expanduser(str(path) if path else DEFAULT_KEY_FILE))


def load_key(path: str | os.PathLike[str] | None) -> bytes:
    """Read a key file: 64 hex digits (32 bytes), one line, readable by its owner only.

    Refused with a message that says what to do: missing, not a regular file, readable
    or writable by group or others (as ssh refuses such a private key), wrong length or
    not hex.
    """
    p = key_path(path)
    make = f"generate one with `rig_emulator --make-key {p}` and copy it to both ends"
    try:
        st = p.stat()
    except FileNotFoundError:
        raise KeyFileError(f"rig key file {p} does not exist: {make}") from None
    except OSError as e:
        raise KeyFileError(f"rig key file {p} cannot be read: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"rig key file {p} is not a regular file")
    if st.st_mode & 0o077:
        raise KeyFileError(
            f"rig key file {p} is accessible by group or others (mode "
            f"{stat.S_IMODE(st.st_mode):04o}): run `chmod 600 {p}`"
        )
    try:
        text = p.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as e:
        raise KeyFileError(f"rig key file {p} cannot be read as text: {e}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(
            f"rig key file {p} is not hex: expected {2 * KEY_SIZE} hex digits on one line; {make}"
        ) from None
    if len(key) != KEY_SIZE:
        raise KeyFileError(
            f"rig key file {p} holds {len(key)} bytes, expected {KEY_SIZE} "
            f"({2 * KEY_SIZE} hex digits); {make}"
        )
    return key


def make_key(path: str | os.PathLike[str] | None) -> Path:
    """Write a new random key to `path` (mode 0600, parent made 0700); never overwrites."""
    p = key_path(path)
    p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"rig key file {p} exists already: not overwritten") from None
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(os.urandom(KEY_SIZE).hex() + "\n")
    return p


# -- codec -----------------------------------------------------------------------------------
def _mac_for(spec: _Spec, keys: Keys, session: hashlib.blake2s | None) -> hashlib.blake2s:
    if spec.key == KEY_SESSION:
        if session is None:
            raise NoSession(f"{spec.name} before the handshake: no session key yet")
        return session
    return keys.hello if spec.key == KEY_HELLO else keys.fault


def encode(msg: Message, keys: Keys, session: hashlib.blake2s | None = None) -> bytes:
    """Pack `msg` (its seq, stamp_ns and flags go into the header) and append the tag.

    HELLO and FAULT are tagged with `keys`, every other type with `session` (NoSession
    without one). Raises BadValue for anything `decode` would refuse, so no sender can
    put a non-finite or out-of-range value on the wire; struct.error for integers that
    do not fit their field.
    """
    check(msg)
    spec = _BY_CLASS[type(msg)]
    mac = _mac_for(spec, keys, session).copy()
    n = len(msg) - 3
    body = spec.body.pack(MAGIC, VERSION, spec.type_id, msg[-1], msg[-3] & U32, msg[-2], *msg[:n])
    mac.update(body)
    return body + mac.digest()


def seal(body: bytes | bytearray, keys: Keys, session: hashlib.blake2s | None = None) -> bytes:
    """`body` (header and payload, no tag) with the tag of the type in its header byte 5.

    For senders of raw bytes: test benches and fuzzers that need a datagram which
    authenticates but carries fields `encode` would refuse. An unknown type gets the
    HELLO key's tag (it fails the type check first anyway).
    """
    spec = _SPECS.get(body[5]) if len(body) > 5 else None
    mac = keys.hello if spec is None else _mac_for(spec, keys, session)
    mac = mac.copy()
    mac.update(body)
    return bytes(body) + mac.digest()


def check(msg: Message) -> None:
    """Raise BadValue if `msg` has a field `decode` would refuse (what `encode` checks)."""
    spec = _BY_CLASS[type(msg)]
    if msg.flags & ~spec.flag_mask:
        raise BadValue(f"{spec.name}: flags {msg.flags:#x} not allowed")
    spec.check(msg)


def decode(
    data: bytes | bytearray | memoryview, keys: Keys, session: hashlib.blake2s | None = None
) -> Message:
    """Parse and authenticate one datagram; raises the ProtocolError of the first failed check.

    Checks run in this order: minimum length, magic, version, type, exact length for
    the type, a key for the type (NoSession), the tag (BadTag), flags, field values.
    Nothing of an unauthenticated datagram is parsed beyond its header.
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
    mac = _mac_for(spec, keys, session).copy()
    view = memoryview(data)
    mac.update(view[: n - TAG_SIZE])
    if not hmac.compare_digest(mac.digest(), view[n - TAG_SIZE :]):
        raise BadTag(
            f"{spec.name}: authentication tag does not match (another key or "
            "session, or altered in transit)"
        )
    if flags & ~spec.flag_mask:
        raise BadValue(f"{spec.name}: flags {flags:#x} not allowed")
    msg = spec.cls(*spec.payload.unpack_from(data, HEADER_SIZE), seq, stamp, flags)
    spec.check(msg)
    return msg


def status_names(status: int) -> list[str]:
    """Names of the set ST_* bits, lowest first."""
    return [name for bit, name in STATUS_BITS.items() if status & bit]


_WINDOW_MASK = (1 << 64) - 1


class SequenceFilter:
    """Accepts each sequence number at most once, never one older than the newest, and
    never one further ahead than the peer can have sent.

    Sequence numbers are u32 and wrap; "newer" is serial-number arithmetic (RFC 1982).
    A 64-entry bitmap behind the newest tells a repeat (duplicate / replay) from an old
    number never seen (out of order); anything further behind is out of order. Ahead,
    the window is AHEAD_BASE plus `max_rate` per second since the newest was accepted:
    a sender cannot have used more numbers than that, so a datagram with seq + 2^30
    (which would make every later genuine one look old) is OUT_OF_WINDOW, while a peer
    that was silent for hours is still accepted. `reset` is for a new session.
    """

    ACCEPT = 0
    DUPLICATE = 1
    OUT_OF_ORDER = 2
    OUT_OF_WINDOW = 3
    WINDOW = 64
    AHEAD_BASE = 4096

    __slots__ = ("newest", "newest_ns", "rate_per_ns", "seen")

    def __init__(self, max_rate: float) -> None:
        """`max_rate`: the most datagrams per second the peer sends (all types)."""
        if not (math.isfinite(max_rate) and max_rate > 0):
            raise ValueError(f"max_rate={max_rate!r} must be a positive datagram rate")
        self.rate_per_ns = max_rate / 1e9
        self.reset()

    def reset(self) -> None:
        """Forget every number seen: a new session starts from its first datagram."""
        self.newest = -1
        self.seen = 0  # bit b set: newest - b was accepted
        self.newest_ns = 0

    def check(self, seq: int, now_ns: int) -> int:
        """Classify `seq` arriving at `now_ns` (monotonic) and, if accepted, record it."""
        if self.newest < 0:
            self.newest = seq
            self.seen = 1
            self.newest_ns = now_ns
            return self.ACCEPT
        ahead = (seq - self.newest) & U32
        if ahead == 0:
            return self.DUPLICATE
        if ahead < 0x80000000:
            if (
                ahead > self.AHEAD_BASE
                and ahead > self.AHEAD_BASE + (now_ns - self.newest_ns) * self.rate_per_ns
            ):
                return self.OUT_OF_WINDOW
            self.seen = ((self.seen << ahead) | 1) & _WINDOW_MASK if ahead < self.WINDOW else 1
            self.newest = seq
            self.newest_ns = now_ns
            return self.ACCEPT
        behind = 0x100000000 - ahead
        if behind < self.WINDOW and self.seen >> behind & 1:
            return self.DUPLICATE
        return self.OUT_OF_ORDER
