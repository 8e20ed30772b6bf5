"""A bag as numpy columns: `read_series` gives {topic: {field: array}} for analysis."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from msbs_bag.errors import BagReadError
from msbs_bag.msgtypes import HEADER, TIME, typestore
from msbs_bag.reader import OpenBag

__all__ = ["read_series"]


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
    for name, (node, field_arg) in store.fielddefs[msgtype][1]:
        # rosbags types the argument by node kind as one union: BASE (type, size), NAME str.
        arg: Any = field_arg
        col = f"{prefix}{name}"
        if node == Nodetype.BASE:
            cols.append((col, _attr(name), _DTYPES[arg[0]]))
        elif node == Nodetype.NAME and arg == HEADER and not prefix:
            cols.append(("stamp_ns", lambda m: _stamp_ns(m.header.stamp), np.int64))
            cols.append(("frame_id", lambda m: m.header.frame_id, np.str_))
        elif node == Nodetype.NAME and arg == TIME:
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
    with OpenBag(path, wanted) as bag:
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
        series: dict[str, np.ndarray[Any, Any]] = {
            "log_time_ns": np.asarray(stamps.get(topic, []), dtype=np.int64)
        }
        for col, get, dtype in _columns(store, msgtype):
            series[col] = np.asarray([get(m) for m in msgs], dtype=dtype)
        if "stamp_ns" in series:
            series["t"] = series["stamp_ns"] * 1e-9
        out[topic] = series
    return out
