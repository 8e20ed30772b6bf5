"""The loop's messages as CDR bytes, packed and unpacked with precompiled structs.

At 2 kHz rclpy's conversion between a Python message and its C form is the largest
single cost of a hop: a take builds the message, its Header and Time through their
Python constructors and sets every field through a property (17 % of the loop process's
CPU in a py-spy profile), a publish reads them all back (10 %). The loop nodes therefore
publish and take serialized messages (rclpy `publish(bytes)`, `raw=True`
subscriptions) through a codec built from the message type's own field list, so the
topics still carry the standard msbs_interfaces types: `ros2 topic echo`, bags and any
typed node see no difference. tests/msbs_graph/test_wire.py checks every codec byte for byte
against rclpy.serialization.

A message is a flat named tuple (the Header's fields as stamp_sec, stamp_nanosec,
frame_id, then the message's own fields in order; a fixed-size array of primitives as
one field per element, `current_0` ... `current_9`). XCDR1 (plain CDR), as Fast DDS and
rclpy write it: a 4-byte encapsulation header (CDR little- or big-endian), each
primitive aligned to its size (8 at most) from the end of that header, a string as a
uint32 length including its NUL, the bytes and the NUL.

Speed: a loop node packs five to seven messages of 14-68 fields per 500 us period in a
composed process (the 6-DOF graph, docs/model-6dof.md Section 17), so the general path (a
struct per segment between strings, looked up per call) cost 2.6-4.3 us per message each
way. A message's layout depends only on its strings' lengths, so `pack` compiles one
struct for the whole message per string values seen (a node's frame_id and the estimator
name are the same in every message: one call of struct.pack) and `unpack` one per string
length of a one-string little-endian message; the bytes are the general path's (its
padding, its NULs), which still judges anything amiss and names it.
"""

from __future__ import annotations

import functools
import importlib
import re
import struct
from collections import namedtuple
from typing import Any

_PRIMITIVES = {
    "boolean": "?",
    "byte": "B",
    "octet": "B",
    "char": "B",
    "uint8": "B",
    "int8": "b",
    "uint16": "H",
    "int16": "h",
    "uint32": "I",
    "int32": "i",
    "uint64": "Q",
    "int64": "q",
    "float": "f",
    "double": "d",
}
_LE = b"\x00\x01\x00\x00"  # CDR_LE encapsulation, options 0
_STRING = "string"
_U32 = struct.Struct("<I")
# How many string values (packing) and string lengths (unpacking) a codec keeps a compiled
# whole-message struct for; past that, the general path (a recorder of many writers).
FAST_KEYS = 64
_FIXED_ARRAY = re.compile(r"(\w+)\[(\d+)\]")  # e.g. double[10]; not sequence<> or [<=n]


class WireError(ValueError):
    """Bytes that are not a well-formed message of the codec's type (or values that do
    not fit it); the message says which type and what was wrong."""


def _flatten(type_name: str, prefix: str = "") -> list[tuple[str, str]]:
    """[(flat name, primitive or 'string')] of a 'pkg/Type' message, nested types inlined."""
    pkg, name = type_name.split("/")
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
    out: list[tuple[str, str]] = []
    for field, kind in cls.get_fields_and_field_types().items():
        flat = f"{prefix}{field}" if prefix or field != "header" else ""
        if kind in _PRIMITIVES or kind == _STRING:
            out.append((flat or field, kind))
        elif (fixed := _FIXED_ARRAY.fullmatch(kind)) and fixed[1] in _PRIMITIVES:
            # A fixed-size array of primitives (the 6-DOF messages' float64[10], bool[5]):
            # CDR writes it as its elements in a row, aligned to the element's size, which
            # is exactly the bytes of that many separate fields, `name_0` ... `name_{n-1}`.
            out += [(f"{flat or field}_{j}", fixed[1]) for j in range(int(fixed[2]))]
        elif "/" in kind and "[" not in kind and "<" not in kind:
            out += _flatten(kind, f"{flat}_" if flat else "")
        else:
            raise TypeError(
                f"{type_name}.{field}: {kind} has no wire codec (sequences, bounded "
                "strings and arrays of messages are not used by the loop messages)"
            )
    return out


def _record_type(name: str, fields: tuple[str, ...]) -> type[tuple[Any, ...]]:
    """The namedtuple class `name` with `fields` (mypy types a namedtuple made from
    run-time names only through a call like this one)."""
    return namedtuple(name, fields)


class Codec:
    """Pack and unpack one message type: `pack(*fields) -> bytes`, `unpack(raw) -> Record`.

    The fields between two strings form a segment, whose struct depends only on the
    alignment it starts at (offset % 8), so each is compiled once per alignment seen.
    """

    def __init__(self, msg_type: type) -> None:
        self.msg_type = msg_type
        self.name = msg_type.__name__
        module = msg_type.__module__.split(".")[0]
        flat = _flatten(f"{module}/{self.name}")
        self.fields = tuple(n for n, _ in flat)
        self._codes = tuple(_PRIMITIVES.get(kind) for _n, kind in flat)  # None: a string
        # The record type is built at run time from the message definition.
        self.record: Any = _record_type(self.name, self.fields)
        # Segments: a tuple of struct codes (fixed run) or None (a string).
        self._segments: list[tuple[str, ...] | None] = []
        run: list[str] = []
        for _n, kind in flat:
            if kind == _STRING:
                if run:
                    self._segments.append(tuple(run))
                    run = []
                self._segments.append(None)
            else:
                run.append(_PRIMITIVES[kind])
        if run:
            self._segments.append(tuple(run))
        self._structs: dict[tuple[int, int, str], struct.Struct] = {}
        # The fast paths (module docstring, "Speed"): one struct for the whole message,
        # per string values packed (a node's frame_id is the same every message) and per
        # string length unpacked (messages with one string, little-endian).
        self._strings = tuple(i for i, code in enumerate(self._codes) if code is None)
        self._packers: dict[tuple[str, ...], tuple[struct.Struct, tuple[bytes, ...]]] = {}
        self._unpackers: dict[int, struct.Struct] = {}
        # Where the one string's length sits in the bytes (after the encapsulation).
        self._length_at = -1
        if len(self._strings) == 1:
            first = 0 if self._segments[0] is None else self._struct(0, 0, "<").size
            self._length_at = 4 + first + (-first % 4)

    def _struct(self, seg: int, align: int, order: str) -> struct.Struct:
        key = (seg, align, order)
        st = self._structs.get(key)
        if st is None:
            fmt = [order]
            off = align
            codes = self._segments[seg]
            # Only a fixed run has a struct (the caller skips a string's None segment).
            assert codes is not None
            for code in codes:
                size = struct.calcsize(order + code)
                pad = -off % size
                fmt.append("x" * pad + code)
                off += pad + size
            st = self._structs[key] = struct.Struct("".join(fmt))
        return st

    def _layout(self, lengths: tuple[int, ...], pack: bool) -> struct.Struct:
        """The little-endian struct of the whole message (after the encapsulation) whose
        strings are `lengths` bytes long with their NUL: to pack, each string (its length
        and bytes) is one blob; to unpack, its bytes without the length and the NUL."""
        fmt = ["<4s"] if pack else ["<"]
        off = 0
        strings = iter(lengths)
        for code in self._codes:
            if code is None:
                n = next(strings)
                pad = -off % 4
                fmt.append("x" * pad + (f"{4 + n}s" if pack else f"4x{n - 1}sx"))
                off += pad + 4 + n
            else:
                size = struct.calcsize("<" + code)
                pad = -off % size
                fmt.append("x" * pad + code)
                off += pad + size
        return struct.Struct("".join(fmt))

    def _packer(self, texts: tuple[Any, ...]) -> tuple[struct.Struct, tuple[bytes, ...]] | None:
        """The whole-message struct and string blobs for these string values (compiled
        once; None for values the general path must judge, or past FAST_KEYS of them)."""
        if len(self._packers) >= FAST_KEYS or not all(type(t) is str for t in texts):
            return None
        try:
            encoded = [t.encode("utf-8") for t in texts]
        except UnicodeError:
            return None
        blobs = tuple(struct.pack("<I", len(e) + 1) + e for e in encoded)
        st = self._layout(tuple(len(e) + 1 for e in encoded), pack=True)
        got = self._packers[texts] = (st, blobs)
        return got

    def pack(self, *values: Any) -> bytes:
        """The CDR bytes (little-endian) of a message with these flat field values."""
        strings = self._strings
        if len(values) == len(self.fields):
            key = tuple(map(values.__getitem__, strings))
            fast = self._packers.get(key) or self._packer(key)
            if fast is not None:
                st, blobs = fast
                args = list(values)
                for i, blob in zip(strings, blobs, strict=True):
                    args[i] = blob
                try:
                    return st.pack(_LE, *args)
                except (struct.error, TypeError, OverflowError):
                    raise WireError(self._misfit(values)) from None
        return self._pack(values)

    def _pack(self, values: tuple[Any, ...]) -> bytes:
        """pack's general path: segment by segment (and every refusal's message)."""
        if len(values) != len(self.fields):
            raise WireError(
                f"{self.name}: {len(values)} values for {len(self.fields)} "
                f"fields ({', '.join(self.fields)})"
            )
        parts = [_LE]
        off = 0
        i = 0
        try:
            for seg, codes in enumerate(self._segments):
                if codes is None:
                    text = values[i].encode("utf-8") + b"\x00"
                    pad = -off % 4
                    parts.append(b"\x00" * pad + struct.pack("<I", len(text)) + text)
                    off += pad + 4 + len(text)
                    i += 1
                else:
                    st = self._struct(seg, off % 8, "<")
                    parts.append(st.pack(*values[i : i + len(codes)]))
                    off += st.size
                    i += len(codes)
        except (struct.error, AttributeError, TypeError, OverflowError, UnicodeError):
            raise WireError(self._misfit(values)) from None
        return b"".join(parts)

    def _misfit(self, values: tuple[Any, ...]) -> str:
        """Which value does not fit its field (the error path only: one field at a time)."""
        for name, code, v in zip(self.fields, self._codes, values, strict=True):
            try:
                if code is None:
                    v.encode("utf-8")
                else:
                    struct.pack("<" + code, v)
            except (struct.error, AttributeError, TypeError, OverflowError, UnicodeError) as exc:
                return f"{self.name}: value {v!r} for {name} does not fit ({exc})"
        return f"{self.name}: values do not fit"

    def unpack(self, raw: bytes) -> Any:
        """The record of serialized message `raw` (either CDR byte order)."""
        at = self._length_at
        if at > 0 and len(raw) >= at + 4 and raw[0] == 0 and raw[1] == 1:
            (n,) = _U32.unpack_from(raw, at)
            st = self._unpackers.get(n) or self._unpacker(n)
            # Anything amiss (short, no NUL, not UTF-8) goes the general way, which names it.
            if st is not None and st.size + 4 <= len(raw) and raw[at + 3 + n] == 0:
                values = list(st.unpack_from(raw, 4))
                i = self._strings[0]
                try:
                    values[i] = values[i].decode("utf-8")
                except UnicodeDecodeError:
                    pass
                else:
                    return self.record._make(values)
        return self._unpack(raw)

    def _unpacker(self, n: int) -> struct.Struct | None:
        """The whole-message struct of a one-string message whose string is `n` bytes with
        its NUL (compiled once; None for n < 1 or past FAST_KEYS lengths)."""
        if n < 1 or len(self._unpackers) >= FAST_KEYS:
            return None
        st = self._unpackers[n] = self._layout((n,), pack=False)
        return st

    def _unpack(self, raw: bytes) -> Any:
        """unpack's general path: segment by segment, either byte order (and every
        refusal's message)."""
        if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
            raise WireError(
                f"{self.name}: not a CDR message (encapsulation {raw[:4].hex() or 'missing'})"
            )
        order = "<" if raw[1] == 1 else ">"
        values: list[Any] = []
        off = 0
        try:
            for seg, codes in enumerate(self._segments):
                if codes is None:
                    off += -off % 4
                    (n,) = struct.unpack_from(order + "I", raw, 4 + off)
                    start = 8 + off
                    if n < 1 or start + n > len(raw) or raw[start + n - 1] != 0:
                        raise WireError(
                            f"{self.name}: string field {self.fields[len(values)]}"
                            f" of length {n} overruns or lacks its NUL"
                        )
                    values.append(raw[start : start + n - 1].decode("utf-8"))
                    off += 4 + n
                else:
                    st = self._struct(seg, off % 8, order)
                    values += st.unpack_from(raw, 4 + off)
                    off += st.size
        except (struct.error, UnicodeDecodeError) as exc:
            raise WireError(f"{self.name}: malformed message of {len(raw)} bytes ({exc})") from None
        return self.record._make(values)


@functools.cache
def codec(msg_type: type) -> Codec:
    """The one codec of `msg_type` (compiled once per process)."""
    return Codec(msg_type)
