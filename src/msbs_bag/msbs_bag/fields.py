"""A bag's messages as named numpy columns with their arrays kept: `read_fields` gives
{topic: {field: array}} for the fields asked by dotted name, a scalar field one value per
message (n,), a fixed-size array field one row per message (n, width).

`read_series` (msbs_bag.series) flattens the scalar fields of every message and leaves the
arrays out; the 6-DOF messages (docs/model-6dof.md Section 15: ten coil currents, five
estimates, a bool per axis) are mostly arrays, so their reports read them here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys.store import Typestore

from msbs_bag.errors import BagReadError
from msbs_bag.msgtypes import typestore
from msbs_bag.reader import OpenBag

__all__ = ["LOG_TIME", "read_fields"]

LOG_TIME = "log_time_ns"  # the column of the time the recorder stored each message at


def _getter(path: str) -> Any:
    """The dotted field `path` of a deserialized message ('pose.position.x')."""
    names = path.split(".")

    def get(msg: Any) -> Any:
        for name in names:
            msg = getattr(msg, name)
        return msg

    return get


def _column(topic: str, name: str, values: list[Any]) -> np.ndarray:
    """One field's values of every message as an array; BagReadError naming the field
    when its rows differ in shape (an unbounded sequence of varying length)."""
    try:
        return np.asarray(values)
    except ValueError:
        raise BagReadError(f"{topic}: field {name} has rows of different lengths") from None


def read_fields(
    path: str | Path,
    wanted: Mapping[str, Sequence[str]],
    store: Typestore | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """{topic: {field: array}} of every message of each topic in `wanted` (topic -> the
    dotted fields to read), in storage order, plus LOG_TIME per topic. BagReadError
    names a topic the bag does not hold or a field its type does not have."""
    store = store if store is not None else typestore()
    getters = {t: [(f, _getter(f)) for f in fields] for t, fields in wanted.items()}
    rows: dict[str, dict[str, list[Any]]] = {t: {f: [] for f in wanted[t]} for t in wanted}
    stamps: dict[str, list[int]] = {t: [] for t in wanted}
    seen: set[str] = set()
    with OpenBag(path, set(wanted)) as bag:
        for topic, msgtype, log_time, raw in bag.messages():
            msg = store.deserialize_cdr(raw, msgtype)
            seen.add(topic)
            stamps[topic].append(log_time)
            for name, get in getters[topic]:
                try:
                    rows[topic][name].append(get(msg))
                except AttributeError:
                    raise BagReadError(
                        f"bag {path}: {topic} ({msgtype}) has no field {name}"
                    ) from None
        known = {i.name for i in bag.infos or []} | seen
    if missing := sorted(set(wanted) - known):
        raise BagReadError(f"bag {path}: no topic {', '.join(missing)}")
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, cols in rows.items():
        series = {LOG_TIME: np.asarray(stamps[topic], dtype=np.int64)}
        series.update((name, _column(topic, name, v)) for name, v in cols.items())
        out[topic] = series
    return out
