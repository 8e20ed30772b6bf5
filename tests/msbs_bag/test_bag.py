"""Pure tests of msbs_bag: round trips, refusals, disk full, SIGKILL recovery."""

from __future__ import annotations

import errno
import io
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from bag_messages import TOPICS, make_message

import msbs_bag as bag
from msbs_bag import writer as bag_writer

N = 7


def expected_column(store, msgtype: str, field: str, n: int) -> list:
    return [getattr(make_message(store, msgtype, k), field) for k in range(n)]


def write_all(path: Path, storage: str, n: int = N) -> dict[str, int]:
    """n messages per topic, interleaved, log time = 1 ms steps."""
    store = bag.typestore()
    with bag.BagWriter(path, storage=storage) as writer:
        for topic, msgtype in TOPICS.items():
            writer.add_topic(topic, msgtype)
        for k in range(n):
            for i, (topic, msgtype) in enumerate(TOPICS.items()):
                raw = store.serialize_cdr(make_message(store, msgtype, k), msgtype)
                writer.write(topic, 1_000_000 * (5 * k + i), raw)
    return writer.counts


def check_values(series: dict, n: int) -> None:
    store = bag.typestore()
    assert set(series) == set(TOPICS)
    for topic, msgtype in TOPICS.items():
        cols = series[topic]
        fields = [name for name, _ in store.fielddefs[msgtype][1] if name != "header"]
        for field in fields:
            want = np.asarray(expected_column(store, msgtype, field, n))
            got = cols[field]
            assert got.shape == (n,), (topic, field)
            if got.dtype.kind == "f":
                np.testing.assert_array_equal(got, want.astype(float), err_msg=f"{topic} {field}")
            else:
                assert got.tolist() == want.tolist(), (topic, field)
        i = list(TOPICS).index(topic)
        assert cols["log_time_ns"].tolist() == [1_000_000 * (5 * k + i) for k in range(n)]
        assert cols["stamp_ns"].tolist() == [(100 + k) * 10**9 + 500_000 * k for k in range(n)]
        np.testing.assert_allclose(cols["t"], [100 + k + 5e-4 * k for k in range(n)])
        assert cols["frame_id"].tolist() == ["rod"] * n


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_round_trip_every_msbs_type(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "run"
    counts = write_all(path, storage)
    assert counts == dict.fromkeys(TOPICS, N)

    info = bag.bag_info(path)
    assert info.complete and info.storage == storage
    assert {t: (i.msgtype, i.count) for t, i in info.topics.items()} == {
        t: (m, N) for t, m in TOPICS.items()
    }
    # PyYAML, the bag layer's YAML (rosbags writes this file with ruamel.yaml, its own).
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 8
    assert meta["storage_identifier"] == storage
    assert meta["message_count"] == N * len(TOPICS)
    check_values(bag.read_series(path), N)


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_read_selected_topic_and_raw_messages(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "run"
    write_all(path, storage)
    series = bag.read_series(path, topics=["/msbs/controller/command"])
    assert list(series) == ["/msbs/controller/command"]
    command = TOPICS["/msbs/controller/command"]
    want = expected_column(bag.typestore(), command, "status", N)
    assert series["/msbs/controller/command"]["status"].tolist() == want
    raw = list(bag.read_messages(path, topics=["/msbs/sensors/current"]))
    assert [m[2] for m in raw] == [1_000_000 * (5 * k + 2) for k in range(N)]
    store = bag.typestore()
    msg = store.deserialize_cdr(raw[3][3], raw[3][1])
    assert msg == make_message(store, TOPICS["/msbs/sensors/current"], 3)
    with pytest.raises(bag.BagReadError, match="no topic /nope"):
        bag.read_series(path, topics=["/nope"])


def test_empty_topic_has_empty_columns(tmp_path: Path) -> None:
    path = tmp_path / "quiet"
    with bag.BagWriter(path) as writer:
        writer.add_topic("/msbs/plant/state", TOPICS["/msbs/plant/state"])
    series = bag.read_series(path)
    cols = series["/msbs/plant/state"]
    assert cols["position"].shape == (0,) and cols["position"].dtype == np.float64
    assert cols["step"].dtype == np.uint64


def test_clock_topic_flattens_time(tmp_path: Path) -> None:
    store = bag.typestore()
    clock = store.types["rosgraph_msgs/msg/Clock"]
    time = store.types["builtin_interfaces/msg/Time"]
    msgs = [("/clock", k, clock(clock=time(sec=k, nanosec=500_000))) for k in range(3)]
    bag.write_messages(tmp_path / "c", msgs, storage="sqlite3")
    assert bag.read_series(tmp_path / "c")["/clock"]["clock_ns"].tolist() == [
        k * 10**9 + 500_000 for k in range(3)
    ]


# -- refusals ---------------------------------------------------------------


def snapshot(root: Path) -> dict[str, tuple[bytes, int]]:
    return {
        str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_existing_bag_is_refused_and_untouched(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "run"
    write_all(path, storage)
    before = snapshot(path)
    with pytest.raises(
        bag.BagExistsError, match=f"{path} is an existing bag; refusing to overwrite"
    ):
        bag.BagWriter(path, storage=storage).open()
    assert snapshot(path) == before
    check_values(bag.read_series(path), N)


def test_existing_directory_or_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "notes.txt").write_text("keep me")
    with pytest.raises(bag.BagExistsError, match="is an existing path"):
        bag.BagWriter(tmp_path / "d").open()
    assert [p.name for p in (tmp_path / "d").iterdir()] == ["notes.txt"]
    (tmp_path / "f").write_text("x")
    with pytest.raises(bag.BagExistsError, match="is an existing path"):
        bag.BagWriter(tmp_path / "f").open()
    assert (tmp_path / "f").read_text() == "x"


def test_bad_parent_is_refused(tmp_path: Path) -> None:
    with pytest.raises(bag.BagPathError, match="parent directory .*missing.* does not exist"):
        bag.BagWriter(tmp_path / "missing" / "run").open()
    (tmp_path / "file").write_text("x")
    with pytest.raises(bag.BagPathError, match="parent .*file is not a directory"):
        bag.BagWriter(tmp_path / "file" / "run").open()
    assert not (tmp_path / "missing").exists()


def test_unwritable_parent_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Tests run as root here, so chmod cannot make a directory unwritable:
    # the access check and a failing mkdir are simulated instead.
    monkeypatch.setattr(bag_writer.os, "access", lambda *_: False)
    with pytest.raises(bag.BagPathError, match=f"parent directory {tmp_path} is not writable"):
        bag.BagWriter(tmp_path / "run").open()
    monkeypatch.undo()

    def denied(self: Path, *args: object, **kwargs: object) -> None:
        raise PermissionError(errno.EACCES, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", denied)
    with pytest.raises(bag.BagPathError, match="cannot create it: Permission denied"):
        bag.BagWriter(tmp_path / "run").open()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown bag storage 'rosbag1'"):
        bag.BagWriter("x", storage="rosbag1")
    with pytest.raises(ValueError, match="flush_period must be > 0"):
        bag.BagWriter("x", flush_period=0)


def test_misuse_is_reported(tmp_path: Path) -> None:
    with bag.BagWriter(tmp_path / "b") as writer:
        with pytest.raises(bag.BagWriteError, match="topic /a was not added"):
            writer.write("/a", 0, b"")
        with pytest.raises(
            bag.BagWriteError, match="msbs_interfaces/msg/Nope is not in the typestore"
        ):
            writer.add_topic("/a", "msbs_interfaces/msg/Nope")
        writer.add_topic("/a", TOPICS["/msbs/plant/state"])
        with pytest.raises(bag.BagWriteError, match="was added with type"):
            writer.add_topic("/a", TOPICS["/msbs/sensors/current"])
    with pytest.raises(bag.BagWriteError, match="is closed"):
        writer.write("/a", 0, b"")
    with pytest.raises(bag.BagReadError, match="does not exist"):
        bag.bag_info(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(bag.BagReadError, match="no metadata.yaml and not exactly one"):
        bag.bag_info(tmp_path / "empty")


# -- full disk --------------------------------------------------------------


class FullDisk(io.FileIO):
    """A file on a disk with `budget` bytes free: the raw write fails with ENOSPC."""

    budget = 0

    def write(self, b) -> int:  # type: ignore[override]
        if FullDisk.budget < len(b):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        FullDisk.budget -= len(b)
        return super().write(b)


def write_until_full(path: Path, storage: str) -> tuple[bag.BagWriter, str]:
    store = bag.typestore()
    msgtype = TOPICS["/msbs/plant/state"]
    writer = bag.BagWriter(path, storage=storage, flush_period=1e9)
    writer.open()
    writer.add_topic("/msbs/plant/state", msgtype)
    with pytest.raises(bag.BagDiskFullError) as err:
        for k in range(100_000):
            writer.write(
                "/msbs/plant/state",
                k,
                store.serialize_cdr(make_message(store, msgtype, k % 7), msgtype),
            )
            if k % 50 == 49:
                writer.flush()
    assert not writer.is_open
    return writer, str(err.value)


def test_full_disk_mcap(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Simulated: the .mcap file's raw writes fail with ENOSPC once 20 kB are used.
    real_open = Path.open

    def open_on_small_disk(self: Path, mode: str = "r", *args: object, **kwargs: object):
        if self.suffix == ".mcap" and "x" in mode:
            FullDisk.budget = 20_000
            return io.BufferedWriter(FullDisk(self, "xb"))
        return real_open(self, mode, *args, **kwargs)

    monkeypatch.setattr(Path, "open", open_on_small_disk)
    path = tmp_path / "full"
    writer, message = write_until_full(path, "mcap")
    monkeypatch.undo()
    kept = writer.flushed_counts["/msbs/plant/state"]
    assert f"bag {path}: disk full while" in message
    assert f"{kept} messages flushed before are readable" in message
    assert kept > 0
    with pytest.raises(bag.BagWriteError, match="is closed"):
        writer.write("/msbs/plant/state", 0, b"")
    info = bag.bag_info(path)
    assert not info.complete
    assert info.topics["/msbs/plant/state"].count == kept
    steps = bag.read_series(path)["/msbs/plant/state"]["step"]
    msgtype = TOPICS["/msbs/plant/state"]
    assert steps.tolist() == [
        make_message(bag.typestore(), msgtype, k % 7).step for k in range(kept)
    ]


def test_full_disk_sqlite3(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # A real SQLITE_FULL from sqlite: the database may not grow past 12 pages.
    init = bag_writer._Sqlite3Storage.__init__

    def small_db(self, *args: object) -> None:
        init(self, *args)
        self.conn.execute("PRAGMA max_page_count = 12")

    monkeypatch.setattr(bag_writer._Sqlite3Storage, "__init__", small_db)
    path = tmp_path / "full"
    writer, message = write_until_full(path, "sqlite3")
    kept = writer.flushed_counts["/msbs/plant/state"]
    assert f"bag {path}: disk full while" in message and kept > 0
    info = bag.bag_info(path)
    assert not info.complete and info.storage == "sqlite3"
    assert info.topics["/msbs/plant/state"].count == kept
    steps = bag.read_series(path)["/msbs/plant/state"]["step"]
    msgtype = TOPICS["/msbs/plant/state"]
    assert steps.tolist() == [
        make_message(bag.typestore(), msgtype, k % 7).step for k in range(kept)
    ]


# -- flushing and SIGKILL ---------------------------------------------------


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_periodic_flush_puts_messages_on_disk(tmp_path: Path, storage: str) -> None:
    now = [0.0]
    path = tmp_path / "live"
    store = bag.typestore()
    msgtype = TOPICS["/msbs/sensors/current"]
    writer = bag.BagWriter(path, storage=storage, flush_period=1.0, clock=lambda: now[0])
    writer.open()
    writer.add_topic("/c", msgtype)

    def put(k: int) -> None:
        writer.write("/c", k, store.serialize_cdr(make_message(store, msgtype, k), msgtype))

    def on_disk() -> int:
        return sum(1 for _ in bag.read_messages(path))

    for k in range(10):
        now[0] = 0.09 * k
        put(k)
    assert on_disk() == 0  # still in the chunk / open transaction
    now[0] = 1.0
    put(10)  # the period has passed: this write flushes
    assert on_disk() == 11
    assert writer.flushed_counts == {"/c": 11}
    put(11)
    assert on_disk() == 11
    writer.close()
    assert bag.bag_info(path).topics["/c"].count == 12


KILLED_WRITER = textwrap.dedent(
    """
    import sys
    import msbs_bag as bag
    from bag_messages import TOPICS, make_message

    path, storage, flushed, unflushed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    store = bag.typestore()
    writer = bag.BagWriter(path, storage=storage, flush_period=1e9)
    writer.open()
    for topic, msgtype in TOPICS.items():
        writer.add_topic(topic, msgtype)
    for k in range(flushed + unflushed):
        for i, (topic, msgtype) in enumerate(TOPICS.items()):
            raw = store.serialize_cdr(make_message(store, msgtype, k), msgtype)
            writer.write(topic, 1_000_000 * (5 * k + i), raw)
        if k == flushed - 1:
            writer.flush()
    print("written", flush=True)
    sys.stdin.read()
    """
)


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_sigkill_keeps_what_was_flushed(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "killed"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent), *sys.path])
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(path), storage, str(N), "3"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline() == "written\n"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (path / "metadata.yaml").exists()

    info = bag.bag_info(path)
    assert not info.complete and info.storage == storage
    assert {t: i.count for t, i in info.topics.items()} == dict.fromkeys(TOPICS, N)
    check_values(bag.read_series(path), N)
