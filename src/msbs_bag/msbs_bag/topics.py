"""Which of the graph's topics a recorder records, and why it skips the others."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from rosbags.typesys.store import Typestore

from msbs_bag.msgtypes import typestore

__all__ = ["recordable_topics"]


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
