"""Rig UDP protocol: codec round trips, each malformed kind, sequence filter, decoder fuzz."""

from __future__ import annotations

import math
import struct
import zlib
from typing import NamedTuple

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from msbs_plant import rig_protocol as rp

MESSAGES = [
    rp.Sample(12, 0.156, -3.5, 42.0, 11, rp.ST_WATCHDOG | rp.ST_DISARMED, 7, 123456789),
    rp.Sample(0, 0.0, 0.0, 0.0, rp.NO_STEP, rp.ST_CCD_INVALID, rp.U32, 2**64 - 1),
    rp.Command(12, -109.5, 8, 555, rp.CMD_ENABLE),
    rp.Command(2**64 - 2, 0.0, 0, 0, rp.CMD_ESTOP | rp.CMD_REARM),
    rp.Hello(0xDEADBEEF, rp.ROLE_RIG, rp.MODE_LOCKSTEP, 500_000, 1_000_000, 110.0, 50.0, 0.0,
             0.312),
    rp.Hello(1, rp.ROLE_HOST, rp.MODE_REALTIME, 500_000, 1_000_000, 110.0, 0.0, 0.0, 0.0, 3, 4),
    rp.Status(rp.ST_ESTOP, 1, 2, 3, 4, 5, 6, 7, 99, 1000),
    rp.Fault(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 5.0, 2.5, 42, rp.DIR_TX | rp.DIR_RX),
]


def _recrc(body: bytes | bytearray) -> bytes:
    """Replace the trailing CRC so a mutation gets past the checksum check."""
    body = bytes(body[:-4])
    return body + struct.pack("<I", zlib.crc32(body))


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_of_every_message(msg: rp.Message) -> None:
    data = rp.encode(msg)
    assert len(data) == rp.SIZES[type(msg).__name__.upper()]
    assert rp.decode(data) == msg
    assert rp.decode(bytearray(data)) == msg
    assert rp.decode(memoryview(data)) == msg


def test_sizes_and_header_layout_match_the_document() -> None:
    assert rp.HEADER_SIZE == 20
    assert rp.SIZES == {"SAMPLE": 68, "COMMAND": 40, "HELLO": 70, "STATUS": 56, "FAULT": 93}
    data = rp.encode(rp.Command(3, 1.5, seq=0x01020304, stamp_ns=0x1122334455667788,
                                flags=rp.CMD_ENABLE))
    assert data[:4] == b"MSBS"
    assert data[4] == rp.VERSION and data[5] == rp.COMMAND
    assert data[6:8] == b"\x01\x00"
    assert data[8:12] == bytes([4, 3, 2, 1])
    assert data[12:20] == (0x1122334455667788).to_bytes(8, "little")
    assert struct.unpack_from("<Qd", data, 20) == (3, 1.5)
    assert data[-4:] == zlib.crc32(data[:-4]).to_bytes(4, "little")


def test_sequence_numbers_wrap_on_encode() -> None:
    assert rp.decode(rp.encode(rp.Command(1, 0.0, seq=2**32 + 5))).seq == 5


def test_sample_views_for_invalid_values() -> None:
    s = rp.Sample(1, 0.0, 0.0, 0.0, 0, rp.ST_CCD_INVALID)
    assert not s.position_valid and s.current_valid
    assert math.isnan(s.measured_position) and s.measured_current == 0.0
    assert rp.status_names(rp.ST_ESTOP | rp.ST_WATCHDOG) == ["estop", "watchdog"]


SAMPLE = rp.encode(MESSAGES[0])


def _with(data: bytes, offset: int, fmt: str, value: object, fix_crc: bool = True) -> bytes:
    buf = bytearray(data)
    struct.pack_into(fmt, buf, offset, value)
    return _recrc(buf) if fix_crc else bytes(buf)


@pytest.mark.parametrize(("data", "error", "text"), [
    (b"", rp.Truncated, "0 bytes is shorter than the 24-byte minimum"),
    (SAMPLE[:23], rp.Truncated, "23 bytes"),
    (SAMPLE[:40], rp.Truncated, "SAMPLE of 40 bytes, expected 68"),
    (SAMPLE + b"\0", rp.Oversized, "SAMPLE of 69 bytes, expected 68"),
    (SAMPLE + bytes(2000), rp.Oversized, "expected 68"),
    (b"XXXX" + SAMPLE[4:], rp.BadMagic, "is not 0x5342534d"),
    (_with(SAMPLE, 4, "<B", 2), rp.BadVersion, "version 2 is not the supported version 1"),
    (_with(SAMPLE, 5, "<B", 9), rp.BadType, "message type 9 is unknown"),
    (_with(SAMPLE, 30, "<B", 0x55, fix_crc=False), rp.BadChecksum, "SAMPLE: CRC-32"),
    (SAMPLE[:-1] + bytes([SAMPLE[-1] ^ 1]), rp.BadChecksum, "does not match"),
    (_with(SAMPLE, 28, "<d", math.nan), rp.BadValue, "SAMPLE: non-finite position=nan"),
    (_with(SAMPLE, 36, "<d", math.inf), rp.BadValue, "non-finite current=inf"),
    (_with(SAMPLE, 44, "<d", -math.inf), rp.BadValue, "non-finite voltage=-inf"),
    (_with(SAMPLE, 60, "<I", 1 << 20), rp.BadValue, "reserved status bits"),
    (_with(SAMPLE, 6, "<H", 1), rp.BadValue, "SAMPLE: flags 0x1 not allowed"),
    (_with(rp.encode(MESSAGES[2]), 6, "<H", 8), rp.BadValue, "COMMAND: flags 0x8"),
    (_with(rp.encode(MESSAGES[2]), 28, "<d", math.nan), rp.BadValue,
     "COMMAND: non-finite voltage=nan"),
    (_with(rp.encode(MESSAGES[4]), 20, "<I", 0), rp.BadValue, "session must be non-zero"),
    (_with(rp.encode(MESSAGES[4]), 24, "<B", 7), rp.BadValue, "role 7"),
    (_with(rp.encode(MESSAGES[4]), 25, "<B", 3), rp.BadValue, "mode 3"),
    (_with(rp.encode(MESSAGES[4]), 26, "<I", 0), rp.BadValue, "control_period_ns"),
    (_with(rp.encode(MESSAGES[6]), 20, "<I", 1 << 31), rp.BadValue, "STATUS: reserved"),
    (_with(rp.encode(MESSAGES[7]), 20, "<d", 1.5), rp.BadValue, "drop=1.5 is out of range"),
    (_with(rp.encode(MESSAGES[7]), 68, "<d", -1.0), rp.BadValue, "delay_ms=-1.0"),
    (_with(rp.encode(MESSAGES[7]), 76, "<d", 1e9), rp.BadValue, "silence_s"),
    (_with(rp.encode(MESSAGES[7]), 88, "<B", 4), rp.BadValue, "direction=4"),
], ids=lambda v: v.__name__ if isinstance(v, type) else None)
def test_each_malformed_kind_raises_its_error(data: bytes, error: type, text: str) -> None:
    with pytest.raises(error, match=text.replace("(", r"\(").replace(")", r"\)")) as info:
        rp.decode(data)
    assert isinstance(info.value, rp.ProtocolError) and isinstance(info.value, ValueError)


def test_bad_length_kinds_share_a_base() -> None:
    assert issubclass(rp.Truncated, rp.BadLength) and issubclass(rp.Oversized, rp.BadLength)


@pytest.mark.parametrize("msg", [
    rp.Sample(1, math.nan, 0.0, 0.0, 0, 0),
    rp.Sample(1, 0.1, 0.0, math.inf, 0, 0),
    rp.Sample(1, 0.1, 0.0, 0.0, 0, 1 << 30),
    rp.Command(1, math.nan),
    rp.Command(1, 1.0, flags=0x80),
    rp.Fault(2.0, 0, 0, 0, 0, 0, 0, 0, 1, rp.DIR_TX),
    rp.Hello(0, rp.ROLE_RIG, 0, 1, 1, 1.0, 1.0, 0.0, 1.0),
])
def test_encode_refuses_what_decode_would_refuse(msg: rp.Message) -> None:
    with pytest.raises(rp.BadValue):
        rp.encode(msg)


# -- sequence filter -----------------------------------------------------------------------
def test_sequence_filter_accepts_once_and_only_newer() -> None:
    f = rp.SequenceFilter()
    acc, dup, old = f.ACCEPT, f.DUPLICATE, f.OUT_OF_ORDER
    verdicts = [f.check(s) for s in (10, 11, 11, 13, 12, 11, 9, 14, 14)]
    assert verdicts == [acc, acc, dup, acc, old, dup, old, acc, dup]


def test_sequence_filter_wraps_around_u32() -> None:
    f = rp.SequenceFilter()
    seqs = [rp.U32 - 1, rp.U32, 0, 1]
    assert [f.check(s) for s in seqs] == [f.ACCEPT] * 4
    assert f.check(rp.U32) == f.DUPLICATE
    assert f.check(rp.U32 - 2) == f.OUT_OF_ORDER


def test_sequence_filter_window_edges_and_reset() -> None:
    f = rp.SequenceFilter()
    f.check(1000)
    f.check(1000 + 63)
    assert f.check(1000) == f.DUPLICATE  # 63 behind: still in the window
    f.check(1000 + 64)
    assert f.check(1000) == f.OUT_OF_ORDER  # 64 behind: beyond the window
    assert f.check(1000 + 64 + 2**31) == f.OUT_OF_ORDER  # half the space ahead counts as behind
    f.reset()
    assert f.check(5) == f.ACCEPT


# -- fuzz ------------------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
u32 = st.integers(0, rp.U32)
u64 = st.integers(0, 2**64 - 1)
prob = st.floats(0.0, 1.0)


def valid_messages() -> st.SearchStrategy[rp.Message]:
    hdr = {"seq": u32, "stamp_ns": u64, "flags": st.just(0)}
    return st.one_of(
        st.builds(rp.Sample, u64, finite, finite, finite, u64, st.integers(0, rp.STATUS_MASK),
                  **hdr),
        st.builds(rp.Command, u64, finite, **{**hdr, "flags": st.integers(0, 7)}),
        st.builds(rp.Hello, st.integers(1, rp.U32), st.integers(0, 1), st.integers(0, 1),
                  st.integers(1, rp.U32), u32, finite, finite, finite, finite, **hdr),
        st.builds(rp.Status, st.integers(0, rp.STATUS_MASK), u32, u32, u32, u32, u32, u32, u32,
                  **hdr),
        st.builds(rp.Fault, prob, prob, prob, prob, prob, prob, st.floats(0.0, 10000.0),
                  st.floats(0.0, 3600.0), u32, st.integers(1, 3), **hdr),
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
    Mutations, valid_messages(), st.integers(1, 255), st.integers(0, 255),
    st.binary(min_size=1, max_size=64), st.sampled_from([math.nan, math.inf, -math.inf]),
    st.lists(st.binary(max_size=200), max_size=4), st.integers(0, 255), st.binary(max_size=100))


def mutants(m: Mutations, seq: int | None = None) -> list[bytes]:
    """The valid datagram, and every single-position mutation of it of each kind.

    Drawing the kind and position per datagram through hypothesis costs ~2 ms each;
    sweeping positions keeps 10^4 datagrams within seconds and still covers every byte.
    With `seq`, the message carries that sequence number and no mutation behind a valid
    CRC touches it, so a live receiver sees a plausible stream.
    """
    msg = m.msg if seq is None else m.msg._replace(seq=seq)
    data = rp.encode(msg)
    n = len(data)
    out = [data, data + m.tail, *m.raw]
    for pos in range(n):
        flipped = bytearray(data)
        flipped[pos] ^= m.xor
        out.append(bytes(flipped))  # caught by a header check or the CRC
        out.append(data[:pos])  # every truncation
    for pos in range(4, n - 4):  # any byte behind a valid CRC: reaches the field checks
        if seq is not None and 8 <= pos < 12:
            continue
        buf = bytearray(data)
        buf[pos] = m.byte
        out.append(_recrc(buf))
    for pos in range(rp.HEADER_SIZE, n - 11):  # a non-finite double at every offset
        out.append(_with(data, pos, "<d", m.bad_float))
    body = rp.HEADER.pack(rp.MAGIC, rp.VERSION, m.header_type, 0, 0, 0)
    out.append(_recrc(body + m.header_payload + b"\0\0\0\0"))
    return out


def check_decode(data: bytes) -> str:
    """The decoder's contract on any input; returns the outcome's name."""
    try:
        msg = rp.decode(data)
    except rp.ProtocolError as e:
        assert str(e)
        return type(e).__name__
    # Accepted means canonical: re-encoding gives the same bytes, so every field passed
    # the same checks a sender's encode applies (finite floats, known bits, ranges).
    assert rp.encode(msg) == data
    return "accepted"


def test_decoder_fuzz_no_exception_escapes_nothing_malformed_is_accepted() -> None:
    outcomes: dict[str, int] = {}

    @settings(max_examples=120, deadline=None, derandomize=True, database=None)
    @given(mutations)
    def run(m: Mutations) -> None:
        for data in mutants(m):
            name = check_decode(data)
            outcomes[name] = outcomes.get(name, 0) + 1

    run()
    total = sum(outcomes.values())
    print(f"decoder fuzz: {total} datagrams, outcomes {outcomes}")
    assert total >= 10_000
    # The generator reaches every check, so the fuzz exercises all of them.
    for name in ("accepted", "Truncated", "Oversized", "BadMagic", "BadVersion", "BadType",
                 "BadChecksum", "BadValue"):
        assert outcomes.get(name, 0) > 0, name


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.binary(max_size=120))
def test_decoder_on_arbitrary_bytes(data: bytes) -> None:
    check_decode(data)
