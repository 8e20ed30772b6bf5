"""rosbag2 bags for the MSBS graph, on the `rosbags` library (no rclpy).

Writing: `BagWriter` stores already-serialized CDR messages in a rosbag2
directory (bag version 8, readable by Jazzy's rosbag2), MCAP storage by
default or sqlite3. It refuses existing paths and bad parents, reports a full
disk as `BagDiskFullError`, and flushes every `flush_period` seconds so that a
SIGKILLed writer leaves everything written before its last flush readable:

* mcap: rosbags keeps the open chunk in memory (and up to 1 MiB of it) and
  the file behind a userspace buffer; a flush closes the chunk, which writes
  it with its message index, and flushes the file to the OS. A killed writer
  leaves no summary, footer or metadata.yaml; the reader then scans the
  chunks in file order and stops at the first torn record.
* sqlite3: rosbags holds one transaction until close; a flush commits it. A
  killed writer leaves the committed rows (plus a hot journal that sqlite
  rolls back when the reader first opens the file) and no metadata.yaml.

Data reaches the OS page cache, not the platter (no fsync): a killed process
loses nothing flushed, a power cut may.

Reading: `bag_info`, `read_messages` and `read_series` open complete bags
with rosbags' reader and fall back to recovery reading for bags without
metadata.yaml (killed writers, full disks).
"""

from __future__ import annotations

import errno
import os
import sqlite3
import struct
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype, Qos
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

BAG_VERSION = 8  # Jazzy's rosbag2 writes and reads version 8
STORAGES = ("mcap", "sqlite3")
DEFAULT_STORAGE = "mcap"
DEFAULT_FLUSH_PERIOD_S = 1.0
INTERFACES_PACKAGE = "msbs_interfaces"
_TIME = "builtin_interfaces/msg/Time"
_HEADER = "std_msgs/msg/Header"

_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}
_DISK_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


class BagError(Exception):
    """Base of the bag errors below."""


class BagPathError(BagError):
    """The output path cannot hold a new bag."""


class BagExistsError(BagPathError):
    """The output path exists already; bags are never overwritten."""


class BagDiskFullError(BagError):
    """The disk filled up while writing; the bag holds what was flushed."""


class BagWriteError(BagError):
    """Writing failed for another reason, or the writer is not usable."""


class BagReadError(BagError):
    """The bag cannot be read."""


# --------------------------------------------------------------------------
# Types


def interfaces_msg_dir() -> Path:
    """Directory of the msbs_interfaces .msg files: installed share, else repo."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:
        pass
    else:
        try:
            share = Path(get_package_share_directory(INTERFACES_PACKAGE)) / "msg"
        except PackageNotFoundError:
            pass
        else:
            if any(share.glob("*.msg")):
                return share
    repo = Path(__file__).resolve().parents[2] / INTERFACES_PACKAGE / "msg"
    if any(repo.glob("*.msg")):
        return repo
    msg = (
        f"cannot find the {INTERFACES_PACKAGE} .msg files: package not in the ament index "
        f"(source install/setup.bash) and {repo} has none"
    )
    raise BagError(msg)


@cache
def typestore() -> Typestore:
    """Jazzy typestore with the msbs_interfaces messages registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted(interfaces_msg_dir().glob("*.msg")):
        name = f"{INTERFACES_PACKAGE}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
    store.register(types)
    return store


# --------------------------------------------------------------------------
# Writing


# The two storages below use rosbags internals (McapWriter.chunk/close_chunk/bio,
# Sqlite3Writer.conn) of the pinned rosbags 0.11.9; the flush and SIGKILL tests
# in tests/test_bag.py fail if an upgrade changes them.
class _McapStorage(McapWriter):
    """rosbags' MCAP writer that can push its pending chunk to the OS."""

    def flush(self) -> None:
        if self.chunk.msgs:  # a chunk of only schema/channel records waits for a message
            self.close_chunk()
        self.bio.flush()


class _Sqlite3Storage(Sqlite3Writer):
    """rosbags' sqlite3 writer that can commit its open transaction."""

    def flush(self) -> None:
        self.conn.commit()


class _FlushingWriter(Writer):
    STORAGE_PLUGINS = {StoragePlugin.MCAP: _McapStorage, StoragePlugin.SQLITE3: _Sqlite3Storage}


def _is_disk_full(exc: BaseException) -> bool:
    if isinstance(exc, sqlite3.Error):
        return getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL
    return isinstance(exc, OSError) and exc.errno in _DISK_FULL_ERRNOS


def check_output_path(path: str | Path) -> Path:
    """Return `path` as a Path if a new bag can be created there, else raise."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        what = "an existing bag" if (path / "metadata.yaml").exists() else "an existing path"
        msg = f"bag output {path} is {what}; refusing to overwrite it (choose a new name)"
        raise BagExistsError(msg)
    parent = path.parent
    if not parent.exists():
        msg = f"bag output {path}: parent directory {parent} does not exist"
        raise BagPathError(msg)
    if not parent.is_dir():
        msg = f"bag output {path}: parent {parent} is not a directory"
        raise BagPathError(msg)
    if not os.access(parent, os.W_OK | os.X_OK):
        msg = f"bag output {path}: parent directory {parent} is not writable"
        raise BagPathError(msg)
    return path


class BagWriter:
    """Writes serialized CDR messages to a new rosbag2 directory.

    Use as a context manager, or call open() and close(). Topics must be
    added (add_topic) before their first write. Errors leave the writer
    closed; what was flushed before stays readable with read_messages().
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: str = DEFAULT_STORAGE,
        flush_period: float = DEFAULT_FLUSH_PERIOD_S,
        store: Typestore | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if storage not in _PLUGINS:
            msg = f"unknown bag storage {storage!r}; expected one of {', '.join(STORAGES)}"
            raise ValueError(msg)
        if not flush_period > 0:
            msg = f"flush_period must be > 0 s, got {flush_period!r}"
            raise ValueError(msg)
        self.path = Path(path)
        self.storage = storage
        self.flush_period = float(flush_period)
        self._store = store if store is not None else typestore()
        self._clock = clock
        self._writer: _FlushingWriter | None = None
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.flushed_counts: dict[str, int] = {}
        self._last_flush = 0.0
        self._closed = False

    # -- lifecycle

    def open(self) -> None:
        if self._writer is not None or self._closed:
            msg = f"bag writer for {self.path} was opened already"
            raise BagWriteError(msg)
        check_output_path(self.path)
        writer = _FlushingWriter(
            self.path, version=BAG_VERSION, storage_plugin=_PLUGINS[self.storage]
        )
        try:
            writer.open()
        except WriterError as exc:  # lost a race with another creator of the path
            raise BagExistsError(f"bag output {self.path}: {exc}") from None
        except PermissionError as exc:
            msg = f"bag output {self.path}: cannot create it: {exc.strerror}"
            raise BagPathError(msg) from None
        except (OSError, sqlite3.Error) as exc:
            self._closed = True
            if _is_disk_full(exc):
                raise BagDiskFullError(
                    f"bag output {self.path}: disk full while creating it"
                ) from None
            raise BagWriteError(f"bag output {self.path}: cannot create it: {exc}") from None
        self._writer = writer
        self.flush()  # the file header, so that even an early kill leaves a valid empty bag

    def close(self) -> None:
        """Flush, write the MCAP summary / commit, and write metadata.yaml."""
        writer = self._writer
        if writer is None:
            return
        try:
            writer.close()
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc, "closing")
        self._writer = None
        self._closed = True
        self.flushed_counts = dict(self.counts)

    def abort(self) -> None:
        """Close the files without summary or metadata (what was flushed stays)."""
        writer, self._writer = self._writer, None
        self._closed = True
        if writer is not None and writer.storage is not None:
            storage, writer.storage = writer.storage, None
            try:
                storage.abort()
            except (OSError, sqlite3.Error):
                pass  # the file is closed either way; the error is reported by the caller

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- writing

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> None:
        """Declare a topic and its type (e.g. 'msbs_interfaces/msg/PlantState')."""
        writer = self._require_open()
        if topic in self._types:
            if self._types[topic] != msgtype:
                msg = f"topic {topic} was added with type {self._types[topic]}, not {msgtype}"
                raise BagWriteError(msg)
            return
        if msgtype not in self._store.fielddefs:
            msg = f"topic {topic}: message type {msgtype} is not in the typestore"
            raise BagWriteError(msg)
        try:
            conn = writer.add_connection(
                topic, msgtype, typestore=self._store, offered_qos_profiles=list(qos)
            )
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc, f"adding topic {topic}")
        self._connections[topic] = conn
        self._types[topic] = msgtype
        self.counts[topic] = 0
        self.flushed_counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message; flushes when flush_period has passed."""
        writer = self._require_open()
        conn = self._connections.get(topic)
        if conn is None:
            msg = f"topic {topic} was not added to bag {self.path} (call add_topic first)"
            raise BagWriteError(msg)
        try:
            writer.write(conn, timestamp_ns, data)
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc, f"writing to {topic}")
        self.counts[topic] += 1
        if self._clock() - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Make everything written so far survive a killed process."""
        writer = self._require_open()
        assert writer.storage is not None
        try:
            writer.storage.flush()  # type: ignore[attr-defined]
        except (OSError, sqlite3.Error) as exc:
            self._fail(exc, "flushing")
        self._last_flush = self._clock()
        self.flushed_counts = dict(self.counts)

    # -- helpers

    def _require_open(self) -> _FlushingWriter:
        if self._writer is None:
            state = "closed" if self._closed else "not open"
            msg = f"bag writer for {self.path} is {state}"
            raise BagWriteError(msg)
        return self._writer

    def _fail(self, exc: BaseException, doing: str) -> None:
        self.abort()
        kept = sum(self.flushed_counts.values())
        if _is_disk_full(exc):
            msg = (
                f"bag {self.path}: disk full while {doing}; stopped writing, "
                f"{kept} messages flushed before are readable"
            )
            raise BagDiskFullError(msg) from None
        msg = (
            f"bag {self.path}: error while {doing}: {exc}; stopped writing, {kept} messages flushed"
        )
        raise BagWriteError(msg) from exc


def stamped_types(store: Typestore | None = None) -> set[str]:
    """Types whose CDR starts with a Time (a Header's stamp, or Clock's clock)."""
    store = store if store is not None else typestore()
    out = set()
    for name, (_, fields) in store.fielddefs.items():
        if fields and fields[0][1][0] == Nodetype.NAME and fields[0][1][1] in (_HEADER, _TIME):
            out.add(name)
    return out


def cdr_stamp_ns(raw: bytes | memoryview) -> int:
    """The leading builtin_interfaces/Time of a CDR message (see stamped_types), in ns."""
    if len(raw) < 12:
        raise ValueError(f"CDR message of {len(raw)} bytes is too short to hold a time stamp")
    order = "<" if raw[1] & 1 else ">"  # encapsulation id: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack_from(order + "iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


def recordable_topics(
    graph: Iterable[tuple[str, Sequence[str]]],
    wanted: Sequence[str] = (),
    *,
    prefix: str = "/msbs/",
    extra: Sequence[str] = (),
    store: Typestore | None = None,
) -> tuple[dict[str, str], dict[str, str]]:
    """Split the graph's (topic, types) into ({topic: type} to record, {topic: why not}).

    With `wanted` empty, every topic under `prefix` plus `extra` is chosen;
    otherwise exactly the wanted ones that exist. A topic is skipped (with the
    reason) if it has several types or a type the typestore lacks.
    """
    store = store if store is not None else typestore()
    chosen: dict[str, str] = {}
    skipped: dict[str, str] = {}
    for topic, types in graph:
        if wanted:
            if topic not in wanted:
                continue
        elif not (topic.startswith(prefix) or topic in extra):
            continue
        if len(types) != 1:
            skipped[topic] = f"has {len(types)} types ({', '.join(types)})"
        elif types[0] not in store.fielddefs:
            skipped[topic] = f"type {types[0]} is not in the typestore"
        else:
            chosen[topic] = types[0]
    return chosen, skipped


def write_messages(
    path: str | Path,
    messages: Iterable[tuple[str, int, object]],
    *,
    storage: str = DEFAULT_STORAGE,
    store: Typestore | None = None,
) -> dict[str, int]:
    """Serialize and write (topic, timestamp_ns, message) tuples; returns counts.

    Convenience for tests and tools; the recorder writes raw bytes instead.
    """
    store = store if store is not None else typestore()
    with BagWriter(path, storage=storage, store=store) as bag:
        for topic, stamp, msg in messages:
            msgtype = type(msg).__msgtype__  # type: ignore[attr-defined]
            bag.add_topic(topic, msgtype)
            bag.write(topic, stamp, store.serialize_cdr(msg, msgtype))
    return dict(bag.counts)


# --------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagInfo:
    path: Path
    storage: str
    complete: bool  # False: no metadata.yaml (writer killed or disk full), recovered by scanning
    topics: dict[str, TopicInfo]

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())


@dataclass(frozen=True)
class _Source:
    file: Path  # bag directory (complete) or storage file
    storage: str
    complete: bool


def _locate(path: str | Path) -> _Source:
    path = Path(path)
    if not path.exists():
        raise BagReadError(f"bag {path} does not exist")
    if path.is_file():
        if path.suffix not in _SUFFIXES:
            raise BagReadError(f"bag {path}: not a .mcap or .db3 file")
        return _Source(path, _SUFFIXES[path.suffix], complete=False)
    files = sorted(p for p in path.iterdir() if p.suffix in _SUFFIXES)
    if (path / "metadata.yaml").exists():
        storage = _SUFFIXES[files[0].suffix] if files else "unknown"
        return _Source(path, storage, complete=True)
    if len(files) != 1:
        found = ", ".join(p.name for p in files) or "none"
        msg = f"bag {path}: no metadata.yaml and not exactly one .mcap/.db3 file (found {found})"
        raise BagReadError(msg)
    return _Source(files[0], _SUFFIXES[files[0].suffix], complete=False)


def _recover_sqlite(file: Path) -> None:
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


class _McapScan:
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
            _, _, size, _ = struct.unpack_from("<QQQI", body, 0)
            compression, pos = _mcap_string(body, 28)
            if compression:
                raise BagReadError(
                    f"bag {self.file}: unindexed {compression} chunks are not supported"
                )
            (csize,) = struct.unpack_from("<Q", body, pos)
            start = pos + 8
            yield from _mcap_records(body, start, start + csize)

    def messages(self) -> Iterator[tuple[str, str, int, bytes]]:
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


class _Opened:
    """An open bag: topic list (None until scanned) and a one-shot message iterator."""

    def __init__(self, path: str | Path, topics: set[str] | None) -> None:
        self.src = _locate(path)
        self.path = Path(path)
        self._topics = topics
        self._reader: Reader | None = None
        self._scan: _McapScan | None = None
        if self.src.storage == "sqlite3" and not self.src.complete:
            _recover_sqlite(self.src.file)
        try:
            self._reader = self._open_reader()
        except BagReadError:
            if self.src.complete or self.src.storage != "mcap":
                raise
            self._scan = _McapScan(self.src.file)  # no summary/footer: writer did not close

    def _open_reader(self) -> Reader:
        try:
            reader = Reader(self.src.file)
            reader.open()
        except (ReaderError, OSError, sqlite3.Error, KeyError, ValueError, AssertionError) as exc:
            # rosbags checks some of the file layout with assert
            raise BagReadError(f"bag {self.src.file}: cannot open: {exc}") from None
        return reader

    @property
    def infos(self) -> list[TopicInfo] | None:
        if self._reader is None:
            return None
        return [TopicInfo(c.topic, c.msgtype, c.msgcount) for c in self._reader.connections]

    def messages(self) -> Iterator[tuple[str, str, int, bytes]]:
        wanted = self._topics
        if self._scan is not None:
            yield from (m for m in self._scan.messages() if wanted is None or m[0] in wanted)
            return
        assert self._reader is not None
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        try:
            for conn, stamp, raw in self._reader.messages(connections=conns):
                yield conn.topic, conn.msgtype, stamp, raw
        except (ReaderError, OSError) as exc:
            raise BagReadError(f"bag {self.src.file}: read failed: {exc}") from None

    def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()
        self._scan = None

    def __enter__(self) -> _Opened:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _merge_info(path: Path, src: _Source, infos: Iterable[TopicInfo]) -> BagInfo:
    topics: dict[str, TopicInfo] = {}
    for t in infos:  # one topic may have several connections
        prev = topics.get(t.name)
        topics[t.name] = TopicInfo(t.name, t.msgtype, t.count + (prev.count if prev else 0))
    return BagInfo(path, src.storage, src.complete, dict(sorted(topics.items())))


def bag_info(path: str | Path) -> BagInfo:
    """Topics with types and message counts (counted by scanning if recovered)."""
    with _Opened(path, None) as bag:
        if (infos := bag.infos) is not None:
            return _merge_info(bag.path, bag.src, infos)
        counts: dict[str, list[Any]] = {}
        for topic, msgtype, _, _ in bag.messages():
            counts.setdefault(topic, [msgtype, 0])[1] += 1
        return _merge_info(bag.path, bag.src, (TopicInfo(t, v[0], v[1]) for t, v in counts.items()))


def read_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield (topic, msgtype, log_time_ns, cdr_bytes) in storage order."""
    with _Opened(path, set(topics) if topics is not None else None) as bag:
        yield from bag.messages()


# numpy dtypes of ROS base types
_DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64, "string": np.str_, "wstring": np.str_,
}  # fmt: skip


def _columns(
    store: Typestore, msgtype: str, prefix: str = ""
) -> list[tuple[str, Callable[[Any], Any], Any]]:
    """(column, getter, dtype) for the scalar fields of msgtype, nested ones flattened.

    A header becomes stamp_ns and frame_id; other Time fields become <name>_ns.
    Arrays and sequences are left out.
    """
    cols: list[tuple[str, Callable[[Any], Any], Any]] = []
    for name, (node, arg) in store.fielddefs[msgtype][1]:
        col = f"{prefix}{name}"
        if node == Nodetype.BASE:
            cols.append((col, _attr(name), _DTYPES[arg[0]]))
        elif node == Nodetype.NAME and arg == _HEADER and not prefix:
            cols.append(("stamp_ns", lambda m: _stamp_ns(m.header.stamp), np.int64))
            cols.append(("frame_id", lambda m: m.header.frame_id, np.str_))
        elif node == Nodetype.NAME and arg == _TIME:
            cols.append((f"{col}_ns", _chain(_attr(name), _stamp_ns), np.int64))
        elif node == Nodetype.NAME:
            for sub, get, dtype in _columns(store, arg, f"{col}."):
                cols.append((sub, _chain(_attr(name), get), dtype))
    return cols


def _attr(name: str) -> Callable[[Any], Any]:
    return lambda m: getattr(m, name)


def _chain(first: Callable[[Any], Any], then: Callable[[Any], Any]) -> Callable[[Any], Any]:
    return lambda m: then(first(m))


def _stamp_ns(t: Any) -> int:
    return t.sec * 1_000_000_000 + t.nanosec


def read_series(
    path: str | Path,
    topics: Iterable[str] | None = None,
    store: Typestore | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """Per-topic columns of every message: {topic: {field: array}}.

    Each topic has log_time_ns (time the recorder wrote, int64 ns); messages
    with a header also stamp_ns (header.stamp, int64 ns), t (header stamp in
    float seconds) and frame_id; then one column per scalar field, nested
    messages flattened as 'a.b'. Topics whose type is not in the typestore
    are left out unless asked for by name (then BagReadError).
    """
    store = store if store is not None else typestore()
    wanted = set(topics) if topics is not None else None
    rows: dict[str, list[Any]] = {}
    stamps: dict[str, list[int]] = {}
    types: dict[str, str] = {}
    with _Opened(path, wanted) as bag:
        for info in bag.infos or []:
            types.setdefault(info.name, info.msgtype)
        for topic, msgtype, log_time, raw in bag.messages():
            types.setdefault(topic, msgtype)
            if msgtype not in store.fielddefs:
                continue
            rows.setdefault(topic, []).append(store.deserialize_cdr(raw, msgtype))
            stamps.setdefault(topic, []).append(log_time)
    if wanted is not None:
        if missing := sorted(wanted - types.keys()):
            raise BagReadError(f"bag {path}: no topic {', '.join(missing)}")
        if unknown := sorted(t for t in wanted if types[t] not in store.fielddefs):
            raise BagReadError(f"bag {path}: type of {', '.join(unknown)} is not in the typestore")
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, msgtype in sorted(types.items()):
        if msgtype not in store.fielddefs or (wanted is not None and topic not in wanted):
            continue
        msgs = rows.get(topic, [])
        series = {"log_time_ns": np.asarray(stamps.get(topic, []), dtype=np.int64)}
        for col, get, dtype in _columns(store, msgtype):
            series[col] = np.asarray([get(m) for m in msgs], dtype=dtype)
        if "stamp_ns" in series:
            series["t"] = series["stamp_ns"] * 1e-9
        out[topic] = series
    return out
