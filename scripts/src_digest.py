"""Print a digest of what a colcon build of src/ depends on (the build stamp).

The workspace builds with --symlink-install: ament_python packages are installed
as develop links into src/<pkg>/<pkg>/, so editing a module there needs no rebuild
and its content is left out. Everything else counts: the set of files (new
modules, launch and config files, messages) and the content of every other file
(package.xml, setup.py, setup.cfg, CMakeLists.txt, msg/*.msg, YAML, launch files).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

_SKIP_DIRS = {"__pycache__", ".pytest_cache", ".ruff_cache", ".mypy_cache"}
_SKIP_SUFFIXES = {".pyc", ".pyo"}


def _tracked(root: Path) -> list[Path]:
    files = []
    for path in root.rglob("*"):
        rel = path.relative_to(root)
        if any(part in _SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts):
            continue
        if path.is_file() and path.suffix not in _SKIP_SUFFIXES:
            files.append(path)
    return sorted(files)


def _content_matters(rel: Path) -> bool:
    # Only modules inside a package's own module tree (src/<pkg>/<pkg>/**.py) are
    # reached through the develop link; setup.py, launch files and the rest are
    # installed files.
    in_module_tree = len(rel.parts) > 2 and rel.parts[0] == rel.parts[1]
    return not (rel.suffix == ".py" and in_module_tree)


def digest(root: Path) -> str:
    """Return the hex sha256 over the file list of root and the build-relevant contents."""
    if not root.is_dir():
        raise FileNotFoundError(f"source directory {root} does not exist")
    h = hashlib.sha256()
    for path in _tracked(root):
        rel = path.relative_to(root)
        h.update(rel.as_posix().encode() + b"\0")
        if _content_matters(rel):
            h.update(hashlib.sha256(path.read_bytes()).digest())
        h.update(b"\n")
    return h.hexdigest()


def main() -> None:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("src")
    try:
        print(digest(root))
    except FileNotFoundError as exc:
        sys.exit(f"error: {exc}")


if __name__ == "__main__":
    main()
