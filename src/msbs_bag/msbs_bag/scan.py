"""Recovery reading of bags a writer left without metadata.yaml (killed, disk full).

`locate` finds the storage file; an MCAP file without summary or footer is read by
`McapScan` in file order, chunk by chunk, up to the first torn record (MCAP spec,
https://mcap.dev/spec); a sqlite3 file's hot journal is rolled back first
(`recover_sqlite`), since rosbags opens it read-only.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from msbs_bag.errors import BagReadError

__all__ = ["SUFFIXES", "McapScan", "Source", "locate", "recover_sqlite"]

SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


@dataclass(frozen=True)
class Source:
    """Where a bag's messages are, in which storage, and whether it was closed properly."""

    file: Path  # bag directory (complete) or storage file
    storage: str
    complete: bool


def locate(path: str | Path) -> Source:
    """The bag at `path` (a bag directory or a lone .mcap/.db3 file), or BagReadError."""
    path = Path(path)
    if not path.exists():
        raise BagReadError(f"bag {path} does not exist")
    if path.is_file():
        if path.suffix not in SUFFIXES:
            raise BagReadError(f"bag {path}: not a .mcap or .db3 file")
        return Source(path, SUFFIXES[path.suffix], complete=False)
    files = sorted(p for p in path.iterdir() if p.suffix in SUFFIXES)
    if (path / "metadata.yaml").exists():
        storage = SUFFIXES[files[0].suffix] if files else "unknown"
        return Source(path, storage, complete=True)
    if len(files) != 1:
        found = ", ".join(p.name for p in files) or "none"
        msg = f"bag {path}: no metadata.yaml and not exactly one .mcap/.db3 file (found {found})"
        raise BagReadError(msg)
    return Source(files[0], SUFFIXES[files[0].suffix], complete=False)


def recover_sqlite(file: Path) -> None:
    """Roll back a hot journal left by a killed writer (rosbags reads immutable)."""
    journal = file.with_name(file.name + "-journal")
    if not journal.exists():
        return
    try:
        conn = sqlite3.connect(file)
        try:
            conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise BagReadError(
            f"bag {file}: cannot roll back the journal of a killed writer: {exc}"
        ) from None


# MCAP record opcodes (https://mcap.dev/spec)
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _mcap_string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return buf[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


def _mcap_records(buf: bytes, pos: int, end: int) -> Iterator[tuple[int, bytes]]:
    """Complete (opcode, body) records in buf[pos:end]; stops at a torn one."""
    while pos + 9 <= end:
        op = buf[pos]
        (size,) = struct.unpack_from("<Q", buf, pos + 1)
        if pos + 9 + size > end:
            return
        yield op, buf[pos + 9 : pos + 9 + size]
        pos += 9 + size


class McapScan:
    """Linear reader for an MCAP file without summary or footer."""

    def __init__(self, file: Path) -> None:
        self.file = file
        self.data = file.read_bytes()
        if len(self.data) < len(_MCAP_MAGIC) and _MCAP_MAGIC.startswith(self.data):
            self.data = _MCAP_MAGIC  # killed before anything reached the disk: empty
        if not self.data.startswith(_MCAP_MAGIC):
            raise BagReadError(f"bag {file}: not an MCAP file (bad magic)")
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str]] = {}  # id -> (topic, msgtype)

    def records(self) -> Iterator[tuple[int, bytes]]:
        """Top-level and in-chunk records in file order."""
        for op, body in _mcap_records(self.data, len(_MCAP_MAGIC), len(self.data)):
            if op in (_OP_FOOTER, _OP_DATA_END):
                return
            if op != _OP_CHUNK:
                yield op, body
                continue
            _, _, _size, _ = struct.unpack_from("<QQQI", body, 0)
            compression, pos = _mcap_string(body, 28)
            if compression:
                raise BagReadError(
                    f"bag {self.file}: unindexed {compression} chunks are not supported"
                )
            (csize,) = struct.unpack_from("<Q", body, pos)
            start = pos + 8
            yield from _mcap_records(body, start, start + csize)

    def messages(self) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, log time ns, CDR bytes) of each message record, schemas and
        channels read on the way."""
        for op, body in self.records():
            if op == _OP_SCHEMA:
                (sid,) = struct.unpack_from("<H", body, 0)
                self.schemas[sid], _ = _mcap_string(body, 2)
            elif op == _OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, _ = _mcap_string(body, 4)
                self.channels[cid] = (topic, self.schemas.get(sid, ""))
            elif op == _OP_MESSAGE:
                cid, _, log_time, _ = struct.unpack_from("<HIQQ", body, 0)
                topic, msgtype = self.channels[cid]
                yield topic, msgtype, log_time, body[22:]
