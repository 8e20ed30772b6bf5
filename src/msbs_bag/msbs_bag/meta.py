"""What produced a bag: every node's parameters and the msbs version, kept in the bag's
rosbag2 `custom_data` (metadata.yaml, a string -> string map, as `ros2 bag info` shows).

`msbs run --bag` stamps the bag after the recorder closed it (`stamp`); `msbs report`
reads it back (`read`). Keys: `msbs_version`, `msbs_command` (the settings in words) and
`msbs_parameters` (YAML: node -> name -> value, the values each node was started with;
a later `ros2 param set` during the run is not in it).
"""

from __future__ import annotations

import importlib.metadata
import subprocess
from collections.abc import Mapping
from pathlib import Path

import yaml

import msbs_bag as bag

VERSION_KEY = "msbs_version"
PARAMS_KEY = "msbs_parameters"
COMMAND_KEY = "msbs_command"


def version() -> str:
    """The msbs version (that of the msbs_bringup distribution, which installs the `msbs`
    command), with the git commit when run from a checkout."""
    try:
        v = importlib.metadata.version("msbs_bringup")
    except importlib.metadata.PackageNotFoundError:
        v = "unknown"
    try:
        rev = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        if rev.returncode == 0 and rev.stdout.strip():
            v += f" ({rev.stdout.strip()})"
    except (OSError, subprocess.SubprocessError):
        pass
    return v


def stamp(path: str | Path, parameters: Mapping[str, Mapping[str, object]], command: str) -> None:
    """Add the parameters, the command and the version to the bag's custom_data.

    Raises bag.BagReadError when the bag has no metadata.yaml (the recorder did not
    close it): there is then nowhere rosbag2 tools would look."""
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        raise bag.BagReadError(f"bag {path}: no metadata.yaml, parameters not stored")
    doc = yaml.safe_load(meta.read_text())
    info = doc["rosbag2_bagfile_information"]
    custom = dict(info.get("custom_data") or {})
    custom[VERSION_KEY] = version()
    custom[COMMAND_KEY] = command
    custom[PARAMS_KEY] = yaml.safe_dump(
        {n: dict(p) for n, p in parameters.items()}, sort_keys=False
    )
    info["custom_data"] = custom
    tmp = meta.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
    tmp.replace(meta)  # atomic: a crash leaves the old metadata, never half of it


def read(path: str | Path) -> dict[str, object]:
    """{'version', 'command', 'parameters' (node -> name -> value)}; empty when the bag
    carries none (recorded by the recorder alone, or not closed)."""
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        return {}
    try:
        custom = (
            yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"].get("custom_data") or {}
        )
    except (yaml.YAMLError, KeyError, TypeError) as exc:
        raise bag.BagReadError(f"bag {path}: unreadable metadata.yaml ({exc})") from None
    if PARAMS_KEY not in custom:
        return {}
    params = yaml.safe_load(custom[PARAMS_KEY])
    if not isinstance(params, dict):
        raise bag.BagReadError(f"bag {path}: custom_data {PARAMS_KEY} is not a mapping")
    return {
        "version": custom.get(VERSION_KEY),
        "command": custom.get(COMMAND_KEY),
        "parameters": params,
    }


def parameters(meta: Mapping[str, object]) -> dict[str, dict[str, object]]:
    """Every node's parameters as `read` gives them (node -> name -> value); {} when the
    bag stores none."""
    stored = meta.get("parameters")
    if not isinstance(stored, dict):
        return {}
    return {str(node): p for node, p in stored.items() if isinstance(p, dict)}


def value(meta: Mapping[str, object], name: str) -> object | None:
    """A parameter's value as stored (the first node that declares it), else None."""
    for params in parameters(meta).values():
        if name in params:
            return params[name]
    return None


def number(meta: Mapping[str, object], name: str) -> float | None:
    """A numeric parameter's value as stored (`value`), as a float; None if no node
    declares it. BagReadError if what is stored is not a number."""
    v = value(meta, name)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise bag.BagReadError(f"bag parameter {name}={v!r}: not a number")
    return float(v)
