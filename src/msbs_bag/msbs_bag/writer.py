"""Writing a bag: `BagWriter` stores already-serialized CDR messages in a new rosbag2
directory (bag version 8, readable by Jazzy's rosbag2), MCAP storage by default or sqlite3.

It refuses existing paths and bad parents, reports a full disk as `BagDiskFullError`, and
flushes every `flush_period` seconds so that a SIGKILLed writer leaves everything written
before its last flush readable (msbs_bag.scan reads it back):

* mcap: rosbags keeps the open chunk in memory (and up to 1 MiB of it) and the file behind
  a userspace buffer; a flush closes the chunk, which writes it with its message index, and
  flushes the file to the OS. A killed writer leaves no summary, footer or metadata.yaml.
* sqlite3: rosbags holds one transaction until close; a flush commits it. A killed writer
  leaves the committed rows (plus a hot journal that sqlite rolls back when the reader
  first opens the file) and no metadata.yaml.

Data reaches the OS page cache, not the platter (no fsync): a killed process loses nothing
flushed, a power cut may.
"""

from __future__ import annotations

import errno
import os
import sqlite3
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Final

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys.store import Typestore

from msbs_bag.errors import BagDiskFullError, BagExistsError, BagPathError, BagWriteError
from msbs_bag.msgtypes import typestore

__all__ = [
    "BAG_VERSION",
    "DEFAULT_FLUSH_PERIOD_S",
    "DEFAULT_STORAGE",
    "STORAGES",
    "BagWriter",
    "check_output_path",
    "write_messages",
]

BAG_VERSION: Final = 8  # Jazzy's rosbag2 writes and reads version 8
STORAGES = ("mcap", "sqlite3")
DEFAULT_STORAGE = "mcap"
DEFAULT_FLUSH_PERIOD_S = 1.0

_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_DISK_FULL_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


# The two storages below use rosbags internals (McapWriter.chunk/close_chunk/bio,
# Sqlite3Writer.conn) of the pinned rosbags 0.11.9; the flush and SIGKILL tests
# in tests/msbs_bag/test_bag.py fail if an upgrade changes them.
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
    STORAGE_PLUGINS: Mapping[StoragePlugin, type] = {
        StoragePlugin.MCAP: _McapStorage,
        StoragePlugin.SQLITE3: _Sqlite3Storage,
    }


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
        """Create the bag (BagWriteError if it was opened before or the path is refused,
        check_output_path)."""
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
        """True between open() and close()."""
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
        storage = writer.storage
        # Typed as rosbags' plugin base, which has no flush: _FlushingWriter installs one
        # of these two, which do.
        assert isinstance(storage, _McapStorage | _Sqlite3Storage)
        try:
            storage.flush()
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
            # rosbags' generated message classes carry their type name as a class
            # attribute their (untyped) dataclass declarations do not show.
            msgtype = type(msg).__msgtype__  # type: ignore[attr-defined]
            bag.add_topic(topic, msgtype)
            bag.write(topic, stamp, store.serialize_cdr(msg, msgtype))
    return dict(bag.counts)
