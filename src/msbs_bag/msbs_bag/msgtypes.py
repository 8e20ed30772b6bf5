"""The message types a bag can hold: Jazzy's typestore plus the msbs_interfaces messages,
and the CDR time stamp that leads the stamped ones."""

from __future__ import annotations

import struct
from functools import cache
from pathlib import Path
from typing import Any

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from msbs_bag.errors import BagError

__all__ = [
    "HEADER",
    "INTERFACES_PACKAGE",
    "TIME",
    "cdr_stamp_ns",
    "interfaces_msg_dir",
    "stamped_types",
    "typestore",
]

INTERFACES_PACKAGE = "msbs_interfaces"
TIME = "builtin_interfaces/msg/Time"
HEADER = "std_msgs/msg/Header"


def interfaces_msg_dir() -> Path:
    """Directory of the msbs_interfaces .msg files: installed share, else repo."""
    try:
        from ament_index_python.packages import (  # a source checkout may not have it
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


def stamped_types(store: Typestore | None = None) -> set[str]:
    """Types whose CDR starts with a Time (a Header's stamp, or Clock's clock)."""
    store = store if store is not None else typestore()
    out = set()
    for name, (_, fields) in store.fielddefs.items():
        if fields and fields[0][1][0] == Nodetype.NAME and fields[0][1][1] in (HEADER, TIME):
            out.add(name)
    return out


def cdr_stamp_ns(raw: bytes | memoryview) -> int:
    """The leading builtin_interfaces/Time of a CDR message (see stamped_types), in ns."""
    if len(raw) < 12:
        raise ValueError(f"CDR message of {len(raw)} bytes is too short to hold a time stamp")
    order = "<" if raw[1] & 1 else ">"  # encapsulation id: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack_from(order + "iI", raw, 4)
    return sec * 1_000_000_000 + nanosec
