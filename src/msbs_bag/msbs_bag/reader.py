"""Reading a bag: `bag_info` and `read_messages` open a complete bag with rosbags' reader
and fall back to recovery reading (msbs_bag.scan) for a bag without
metadata.yaml (a killed writer, a full disk)."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from msbs_bag.errors import BagReadError
from msbs_bag.scan import McapScan, Source, locate, recover_sqlite

__all__ = ["BagInfo", "OpenBag", "TopicInfo", "bag_info", "read_messages"]


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: its name, message type and message count."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagInfo:
    """What a bag holds: its storage, whether it was closed properly, and its topics."""

    path: Path
    storage: str
    complete: bool  # False: no metadata.yaml (writer killed or disk full), recovered by scanning
    topics: dict[str, TopicInfo]

    @property
    def message_count(self) -> int:
        """The messages of every topic together."""
        return sum(t.count for t in self.topics.values())


class OpenBag:
    """An open bag: topic list (None until scanned) and a one-shot message iterator."""

    def __init__(self, path: str | Path, topics: set[str] | None) -> None:
        self.src = locate(path)
        self.path = Path(path)
        self._topics = topics
        self._reader: Reader | None = None
        self._scan: McapScan | None = None
        if self.src.storage == "sqlite3" and not self.src.complete:
            recover_sqlite(self.src.file)
        try:
            self._reader = self._open_reader()
        except BagReadError:
            if self.src.complete or self.src.storage != "mcap":
                raise
            self._scan = McapScan(self.src.file)  # no summary/footer: writer did not close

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
        """Each topic's name, type and message count from the bag's index; None for a bag
        recovered by scanning (no index)."""
        if self._reader is None:
            return None
        return [TopicInfo(c.topic, c.msgtype, c.msgcount) for c in self._reader.connections]

    def messages(self) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, receive time ns, CDR bytes) of each message of the wanted
        topics, in storage order; BagReadError naming the bag if reading fails."""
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
        """Close the bag; safe to call twice."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()
        self._scan = None

    def __enter__(self) -> OpenBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _merge_info(path: Path, src: Source, infos: Iterable[TopicInfo]) -> BagInfo:
    topics: dict[str, TopicInfo] = {}
    for t in infos:  # one topic may have several connections
        prev = topics.get(t.name)
        topics[t.name] = TopicInfo(t.name, t.msgtype, t.count + (prev.count if prev else 0))
    return BagInfo(path, src.storage, src.complete, dict(sorted(topics.items())))


def bag_info(path: str | Path) -> BagInfo:
    """Topics with types and message counts (counted by scanning if recovered)."""
    with OpenBag(path, None) as bag:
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
    with OpenBag(path, set(topics) if topics is not None else None) as bag:
        yield from bag.messages()
