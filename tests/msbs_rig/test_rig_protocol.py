"""Rig UDP protocol: codec round trips, authentication, each malformed kind, HELLO
limits, key files, sequence filter and its window, decoder fuzz."""

from __future__ import annotations

import math
import os
import stat
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rig_doubles import KEYS, MS, OTHER_KEYS, RATE, SESSION, Mutations, encode, mutants, mutations
from rig_doubles import with_value as _with  # a changed field, re-tagged

from msbs_rig import protocol as rp

MESSAGES = [
    rp.Sample(12, 0.156, -3.5, 42.0, 11, rp.ST_WATCHDOG | rp.ST_DISARMED, 7, 123456789),
    rp.Sample(0, 0.0, 0.0, 0.0, rp.NO_STEP, rp.ST_CCD_INVALID, rp.U32, 2**64 - 1),
    rp.Command(12, -109.5, 8, 555, rp.CMD_ENABLE),
    rp.Command(2**64 - 2, 0.0, 0, 0, rp.CMD_ESTOP | rp.CMD_REARM),
    rp.Hello(
        0xDEADBEEF,
        0,
        rp.ROLE_RIG,
        rp.MODE_LOCKSTEP,
        500_000,
        1_000_000,
        110.0,
        50.0,
        0.0,
        0.312,
        0xC0FFEE,
        0,
    ),
    rp.Hello(
        1,
        2**64 - 1,
        rp.ROLE_HOST,
        rp.MODE_REALTIME,
        500_000,
        1_000_000,
        110.0,
        0.0,
        0.0,
        0.0,
        2**64 - 1,
        7,
        3,
        4,
    ),
    rp.Status(rp.ST_ESTOP, 1, 2, 3, 4, 5, 6, 7, 99, 1000),
    rp.Fault(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 5.0, 2.5, 42, rp.DIR_TX | rp.DIR_RX),
]


def decode(data: bytes | bytearray | memoryview) -> rp.Message:
    return rp.decode(data, KEYS, SESSION)


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_of_every_message(msg: rp.Message) -> None:
    data = encode(msg)
    assert len(data) == rp.SIZES[type(msg).__name__.upper()]
    assert decode(data) == msg
    assert decode(bytearray(data)) == msg
    assert decode(memoryview(data)) == msg


def test_sizes_and_header_layout_match_the_document() -> None:
    assert rp.HEADER_SIZE == 20 and rp.TAG_SIZE == 16
    assert rp.SIZES == {"SAMPLE": 80, "COMMAND": 52, "HELLO": 110, "STATUS": 68, "FAULT": 105}
    data = encode(
        rp.Command(3, 1.5, seq=0x01020304, stamp_ns=0x1122334455667788, flags=rp.CMD_ENABLE)
    )
    assert data[:4] == b"MSBS"
    assert data[4] == rp.VERSION == 3 and data[5] == rp.COMMAND
    assert data[6:8] == b"\x01\x00"
    assert data[8:12] == bytes([4, 3, 2, 1])
    assert data[12:20] == (0x1122334455667788).to_bytes(8, "little")
    assert struct.unpack_from("<Qd", data, 20) == (3, 1.5)
    assert len(data) == 20 + 16 + 16
    hello = encode(MESSAGES[4])
    assert struct.unpack_from("<QQBBIIddddQQ", hello, 20) == tuple(MESSAGES[4][:12])
    assert len(hello) == 20 + 74 + 16


def test_sequence_numbers_wrap_on_encode() -> None:
    assert decode(encode(rp.Command(1, 0.0, seq=2**32 + 5))).seq == 5


# -- authentication --------------------------------------------------------------------------
@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_nothing_tagged_with_another_key_or_session_decodes(msg: rp.Message) -> None:
    """A forger without the key, or a datagram of another session, fails the tag check;
    one byte changed anywhere fails it too (the CRC of version 1 was no protection)."""
    with pytest.raises(rp.BadTag, match="authentication tag does not match"):
        decode(encode(msg, OTHER_KEYS))
    data = encode(msg)
    if isinstance(msg, (rp.Hello, rp.Fault)):  # tagged with the pre-shared key only
        assert rp.decode(data, KEYS, KEYS.session(5, 6)) == msg
    else:
        with pytest.raises(rp.BadTag):
            rp.decode(data, KEYS, KEYS.session(0x1111, 0x2223))
        with pytest.raises(rp.NoSession, match="before the handshake"):
            rp.decode(data, KEYS)
    for pos in range(20, len(data)):
        flipped = bytearray(data)
        flipped[pos] ^= 0x01
        with pytest.raises(rp.BadTag):
            decode(flipped)


def test_a_tag_for_one_purpose_is_no_tag_for_another() -> None:
    """HELLO, FAULT and session datagrams use separately derived keys: a HELLO whose type
    byte is turned into FAULT's (same length, had it been) cannot pass; nor can the
    session key of (a, b) stand for (b, a)."""
    body = encode(MESSAGES[4])[: -rp.TAG_SIZE]
    tag_hello = rp.seal(body, KEYS)[-rp.TAG_SIZE :]
    as_fault = bytearray(body)
    as_fault[5] = rp.FAULT
    assert rp.seal(bytes(as_fault), KEYS)[-rp.TAG_SIZE :] != tag_hello
    d = rp.encode(MESSAGES[0], KEYS, KEYS.session(1, 2))
    with pytest.raises(rp.BadTag):
        rp.decode(d, KEYS, KEYS.session(2, 1))


@pytest.mark.parametrize("version", [1, 2])
def test_older_versions_are_refused_by_version(version: int) -> None:
    """Version 1 had no authentication; version 2's HELLO had no challenge (issue 22):
    a peer of either is told so by `bad_version`, not by a length error."""
    old = bytearray(encode(MESSAGES[0]))
    old[4] = version
    with pytest.raises(rp.BadVersion, match=f"version {version} is not the supported version 3"):
        decode(bytes(old))


def test_sample_views_for_invalid_values() -> None:
    s = rp.Sample(1, 0.0, 0.0, 0.0, 0, rp.ST_CCD_INVALID)
    assert not s.position_valid and s.current_valid
    assert math.isnan(s.measured_position) and s.measured_current == 0.0
    assert rp.status_names(rp.ST_ESTOP | rp.ST_WATCHDOG) == ["estop", "watchdog"]


SAMPLE = encode(MESSAGES[0])
RIG_HELLO = encode(MESSAGES[4])
HOST_HELLO = encode(MESSAGES[5])


@pytest.mark.parametrize(
    ("data", "error", "text"),
    [
        (b"", rp.Truncated, "0 bytes is shorter than the 36-byte minimum"),
        (SAMPLE[:35], rp.Truncated, "35 bytes"),
        (SAMPLE[:40], rp.Truncated, "SAMPLE of 40 bytes, expected 80"),
        (SAMPLE + b"\0", rp.Oversized, "SAMPLE of 81 bytes, expected 80"),
        (SAMPLE + bytes(2000), rp.Oversized, "expected 80"),
        (b"XXXX" + SAMPLE[4:], rp.BadMagic, "is not 0x5342534d"),
        (_with(SAMPLE, 4, "<B", 4), rp.BadVersion, "version 4 is not the supported version 3"),
        (_with(SAMPLE, 5, "<B", 9), rp.BadType, "message type 9 is unknown"),
        (_with(SAMPLE, 30, "<B", 0x55, fix_tag=False), rp.BadTag, "SAMPLE: authentication tag"),
        (SAMPLE[:-1] + bytes([SAMPLE[-1] ^ 1]), rp.BadTag, "does not match"),
        (_with(SAMPLE, 28, "<d", math.nan), rp.BadValue, "SAMPLE: non-finite position=nan"),
        (_with(SAMPLE, 36, "<d", math.inf), rp.BadValue, "non-finite current=inf"),
        (_with(SAMPLE, 44, "<d", -math.inf), rp.BadValue, "non-finite voltage=-inf"),
        (_with(SAMPLE, 60, "<I", 1 << 20), rp.BadValue, "reserved status bits"),
        (_with(SAMPLE, 6, "<H", 1), rp.BadValue, "SAMPLE: flags 0x1 not allowed"),
        (_with(encode(MESSAGES[2]), 6, "<H", 8), rp.BadValue, "COMMAND: flags 0x8"),
        (
            _with(encode(MESSAGES[2]), 28, "<d", math.nan),
            rp.BadValue,
            "COMMAND: non-finite voltage=nan",
        ),
        (_with(RIG_HELLO, 20, "<Q", 0), rp.BadValue, "nonce must be non-zero"),
        (_with(RIG_HELLO, 78, "<Q", 0), rp.BadValue, "challenge must be non-zero"),
        (_with(RIG_HELLO, 36, "<B", 7), rp.BadValue, "role 7"),
        (_with(RIG_HELLO, 37, "<B", 3), rp.BadValue, "mode 3"),
        (_with(RIG_HELLO, 38, "<I", 0), rp.BadValue, "control_period_ns=0 is out of range"),
        (_with(RIG_HELLO, 42, "<I", 0), rp.BadValue, "timeout_us=0 is out of range"),
        # A HELLO that silences the coil or announces an absurd chopper, current or gap.
        (_with(RIG_HELLO, 46, "<d", 0.0), rp.BadValue, "u_max=0.0 is out of range [1, 110] V"),
        (_with(RIG_HELLO, 46, "<d", -50.0), rp.BadValue, "u_max=-50.0 is out of range"),
        (_with(RIG_HELLO, 46, "<d", 1e6), rp.BadValue, "u_max=1000000.0 is out of range"),
        (_with(RIG_HELLO, 54, "<d", 0.0), rp.BadValue, "i_max=0.0 is out of range"),
        (_with(RIG_HELLO, 70, "<d", 0.0), rp.BadValue, "x_hi - x_lo=0.0 is out of range"),
        (_with(RIG_HELLO, 62, "<d", -100.0), rp.BadValue, "x_hi - x_lo"),
        (_with(HOST_HELLO, 46, "<d", 0.0), rp.BadValue, "u_max=0.0 is out of range"),
        (_with(HOST_HELLO, 54, "<d", 5.0), rp.BadValue, "a host HELLO has mode, i_max"),
        (_with(encode(MESSAGES[6]), 20, "<I", 1 << 31), rp.BadValue, "STATUS: reserved"),
        (_with(encode(MESSAGES[7]), 20, "<d", 1.5), rp.BadValue, "drop=1.5 is out of range"),
        (_with(encode(MESSAGES[7]), 68, "<d", -1.0), rp.BadValue, "delay_ms=-1.0"),
        (_with(encode(MESSAGES[7]), 76, "<d", 1e9), rp.BadValue, "silence_s"),
        (_with(encode(MESSAGES[7]), 88, "<B", 4), rp.BadValue, "direction=4"),
    ],
    ids=lambda v: v.__name__ if isinstance(v, type) else None,
)
def test_each_malformed_kind_raises_its_error(data: bytes, error: type, text: str) -> None:
    with pytest.raises(
        error,
        match=text.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[").replace("]", r"\]"),
    ) as info:
        decode(data)
    assert isinstance(info.value, rp.ProtocolError) and isinstance(info.value, ValueError)


def test_bad_length_kinds_share_a_base() -> None:
    assert issubclass(rp.Truncated, rp.BadLength) and issubclass(rp.Oversized, rp.BadLength)


@pytest.mark.parametrize(
    "msg",
    [
        rp.Sample(1, math.nan, 0.0, 0.0, 0, 0),
        rp.Sample(1, 0.1, 0.0, math.inf, 0, 0),
        rp.Sample(1, 0.1, 0.0, 0.0, 0, 1 << 30),
        rp.Command(1, math.nan),
        rp.Command(1, 1.0, flags=0x80),
        rp.Fault(2.0, 0, 0, 0, 0, 0, 0, 0, 1, rp.DIR_TX),
        rp.Hello(0, 0, rp.ROLE_RIG, 0, 500_000, 1, 1.0, 1.0, 0.0, 1.0, 1),
        rp.Hello(5, 0, rp.ROLE_RIG, 0, 500_000, 1, 1.0, 1.0, 0.0, 1.0),  # no challenge
        rp.Hello(5, 0, rp.ROLE_RIG, 0, 500_000, 1, 0.0, 1.0, 0.0, 1.0, 1),
    ],
)
def test_encode_refuses_what_decode_would_refuse(msg: rp.Message) -> None:
    with pytest.raises(rp.BadValue):
        encode(msg)


# -- key files -------------------------------------------------------------------------------
def test_make_key_writes_an_owner_only_key_that_loads(tmp_path: Path) -> None:
    path = rp.make_key(tmp_path / "sub" / "rig.key")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    key = rp.load_key(path)
    assert len(key) == 32 and rp.load_key(str(path)) == key
    other = rp.make_key(tmp_path / "other.key")
    assert other != path and rp.load_key(other) != key
    with pytest.raises(rp.KeyFileError, match="exists already: not overwritten"):
        rp.make_key(path)
    assert rp.load_key(path) == key


@pytest.mark.parametrize(
    ("content", "mode", "message"),
    [
        (None, 0o600, "does not exist: generate one with `rig_emulator --make-key"),
        ("ab" * 32 + "\n", 0o644, "accessible by group or others (mode 0644): run `chmod 600"),
        ("ab" * 32, 0o640, "mode 0640"),
        ("ab" * 32, 0o602, "mode 0602"),
        ("ab" * 16, 0o600, "holds 16 bytes, expected 32 (64 hex digits)"),
        ("ab" * 33, 0o600, "holds 33 bytes"),
        ("zz" * 32, 0o600, "is not hex"),
        ("", 0o600, "holds 0 bytes"),
    ],
)
def test_a_bad_key_file_is_refused_saying_what_to_do(
    tmp_path: Path, content: str | None, mode: int, message: str
) -> None:
    path = tmp_path / "rig.key"
    if content is not None:
        path.write_text(content)
        os.chmod(path, mode)
    with pytest.raises(rp.KeyFileError, match=message.replace("(", r"\(").replace(")", r"\)")):
        rp.load_key(path)


def test_a_directory_is_no_key_and_keys_check_their_length(tmp_path: Path) -> None:
    with pytest.raises(rp.KeyFileError, match="not a regular file"):
        rp.load_key(tmp_path)
    with pytest.raises(rp.KeyFileError, match="a rig key is 32 bytes, got 31"):
        rp.Keys(bytes(31))
    assert rp.key_path("") == Path(os.path.expanduser(rp.DEFAULT_KEY_FILE))


# -- sequence filter -----------------------------------------------------------------------
def test_sequence_filter_accepts_once_and_only_newer() -> None:
    f = rp.SequenceFilter(RATE)
    acc, dup, old = f.ACCEPT, f.DUPLICATE, f.OUT_OF_ORDER
    verdicts = [f.check(s, 0) for s in (10, 11, 11, 13, 12, 11, 9, 14, 14)]
    assert verdicts == [acc, acc, dup, acc, old, dup, old, acc, dup]


def test_sequence_filter_wraps_around_u32() -> None:
    f = rp.SequenceFilter(RATE)
    seqs = [rp.U32 - 1, rp.U32, 0, 1]
    assert [f.check(s, 0) for s in seqs] == [f.ACCEPT] * 4
    assert f.check(rp.U32, 0) == f.DUPLICATE
    assert f.check(rp.U32 - 2, 0) == f.OUT_OF_ORDER


def test_sequence_filter_window_edges_and_reset() -> None:
    f = rp.SequenceFilter(RATE)
    f.check(1000, 0)
    f.check(1000 + 63, 0)
    assert f.check(1000, 0) == f.DUPLICATE  # 63 behind: still in the window
    f.check(1000 + 64, 0)
    assert f.check(1000, 0) == f.OUT_OF_ORDER  # 64 behind: beyond the window
    assert f.check(1000 + 64 + 2**31, 0) == f.OUT_OF_ORDER  # half the space ahead: behind
    f.reset()
    assert f.check(5, 0) == f.ACCEPT


def test_a_far_future_sequence_number_cannot_take_over_the_stream() -> None:
    """Issue 12: one datagram with seq + 2^30 made every later genuine datagram look old
    ("out of order for days at 2 kHz"). Ahead is bounded by what the peer can have sent:
    AHEAD_BASE plus `max_rate` per second since the newest accepted."""
    f = rp.SequenceFilter(RATE)
    assert f.check(100, 0) == f.ACCEPT
    assert f.check(100 + 2**30, 1 * MS) == f.OUT_OF_WINDOW
    assert f.check(101, 1 * MS) == f.ACCEPT  # the genuine stream goes on
    assert f.check(101 + f.AHEAD_BASE, 1 * MS) == f.ACCEPT  # a burst of losses: fine
    base = 101 + f.AHEAD_BASE
    # One second later the peer can have sent AHEAD_BASE + 8000 more, not one more.
    assert f.check(base + f.AHEAD_BASE + 8001, 1001 * MS) == f.OUT_OF_WINDOW
    assert f.check(base + f.AHEAD_BASE + 8000, 1001 * MS) == f.ACCEPT
    # A peer silent for an hour has sent at most RATE * 3600 more: that is accepted.
    base += f.AHEAD_BASE + 8000
    assert f.check(base + 8000 * 3600, 3601 * 1000 * MS) == f.ACCEPT
    with pytest.raises(ValueError, match="max_rate=0"):
        rp.SequenceFilter(0)


# -- fuzz ------------------------------------------------------------------------------------
def check_decode(data: bytes) -> str:
    """The decoder's contract on any input; returns the outcome's name."""
    try:
        msg = decode(data)
    except rp.ProtocolError as e:
        assert str(e)
        return type(e).__name__
    # Accepted means canonical: re-encoding gives the same bytes, tag included, so the
    # datagram was made with the key and every field passed the checks a sender's
    # encode applies (finite floats, known bits, ranges).
    assert encode(msg) == data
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
    for name in (
        "accepted",
        "Truncated",
        "Oversized",
        "BadMagic",
        "BadVersion",
        "BadType",
        "BadTag",
        "BadValue",
    ):
        assert outcomes.get(name, 0) > 0, name


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.binary(max_size=120))
def test_decoder_on_arbitrary_bytes(data: bytes) -> None:
    check_decode(data)
