"""A 6-DOF run's bag (`msbs run --dof 6 --lockstep --bag DIR`, docs/model-6dof.md Section
19): the run's settings kept in its custom_data beside the nodes' parameters
(msbs_bag.meta), and the check of its message counts against the plant's steps.

The one-axis bag keeps every node's start-up parameters (`msbs_parameters`); a 6-DOF run is
`settings_6dof(preset, scenario, controller, overrides)`, so its bag also keeps those
choices and every resolved value (`msbs_dof6_run`, YAML: floats round-trip exactly, so
`msbs report` and `msbs replay` rebuild the run's very values). The topics it holds are
named by its callers (msbs_report.report_dof6: this package does not import msbs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import yaml

from msbs_bag.errors import BagReadError

__all__ = ["RUN_KEY", "count_problems", "read_run", "stamp_run"]

RUN_KEY = "msbs_dof6_run"


def _metadata(path: str | Path) -> tuple[Path, dict[str, object]]:
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        raise BagReadError(f"bag {path}: no metadata.yaml (not a closed rosbag2 bag)")
    try:
        doc = yaml.safe_load(meta.read_text())
        doc["rosbag2_bagfile_information"]
    except (yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagReadError(f"bag {path}: unreadable metadata.yaml ({exc})") from None
    return meta, doc


def stamp_run(path: str | Path, run: Mapping[str, object]) -> None:
    """Keep the run's choices and values (`run`: preset, scenario, controller, duration_s,
    mode, values, ...) in the bag's custom_data under RUN_KEY (after the recorder closed
    it; msbs_bag.meta.stamp adds the nodes' parameters)."""
    meta, doc = _metadata(path)
    info = doc["rosbag2_bagfile_information"]
    assert isinstance(info, dict)
    custom = dict(info.get("custom_data") or {})
    custom[RUN_KEY] = yaml.safe_dump(dict(run), sort_keys=False)
    info["custom_data"] = custom
    tmp = meta.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
    tmp.replace(meta)  # atomic, as msbs_bag.meta.stamp


def read_run(path: str | Path) -> dict[str, object]:
    """The run record `stamp_run` kept; BagReadError when the bag has none (a one-axis
    bag, or one the recorder wrote alone) saying what it is."""
    _meta, doc = _metadata(path)
    info = doc["rosbag2_bagfile_information"]
    custom = (info.get("custom_data") if isinstance(info, dict) else None) or {}
    if RUN_KEY not in custom:
        raise BagReadError(
            f"bag {path}: no 6-DOF run record ({RUN_KEY} in its metadata.yaml): it was not "
            "written by msbs run --dof 6 --bag"
        )
    run = yaml.safe_load(custom[RUN_KEY])
    if not isinstance(run, dict) or not isinstance(run.get("values"), dict):
        raise BagReadError(f"bag {path}: custom_data {RUN_KEY} holds no run values")
    return run


def count_problems(
    topics: Sequence[str], counts: Mapping[str, int], steps: Mapping[str, np.ndarray], n: int
) -> tuple[list[str], list[str]]:
    """(losses, repeats): each of the loop's `topics` whose messages miss some of steps
    0..n-1, and each that holds a step more than once (a lockstep resend after a timeout
    sends steps k-1 and k again: repeats, not a loss), in words (`counts`: messages per
    topic, `steps`: the step of each message)."""
    losses, repeats = [], []
    for topic in topics:
        got = int(counts.get(topic, 0))
        k = np.asarray(steps.get(topic, np.zeros(0)), dtype=np.int64)
        held = np.unique(k[(k >= 0) & (k < n)])
        if missing := n - held.size:
            first = int(np.setdiff1d(np.arange(n), held)[0])
            losses.append(
                f"{topic}: {got} messages hold {held.size} of the {n} steps, {missing} "
                f"missing (the first: step {first})"
            )
        if extra := got - held.size:
            repeats.append(f"{topic}: {extra} messages repeat a step or lie past the run")
    return losses, repeats
