"""The bag errors: every failure to write or read a bag is a BagError naming the path."""

from __future__ import annotations

__all__ = [
    "BagDiskFullError",
    "BagError",
    "BagExistsError",
    "BagPathError",
    "BagReadError",
    "BagWriteError",
]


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
