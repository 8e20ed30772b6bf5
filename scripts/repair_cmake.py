"""Point the ROS wheels' exported CMake files at this venv's include directories.

The PyPI ROS 2 wheels were built in a manylinux container, so their exported
``*.cmake`` files name that container's Python and NumPy include directories
(``/opt/python/cp311-cp311/...``). CMake refuses imported targets whose include
directories do not exist, so generating Python bindings for our own messages
fails until those paths name the local ones. Running this again changes nothing.
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

# Longest pattern first: the NumPy path starts with the same build prefix.
_NUMPY_INCLUDE = re.compile(
    r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/_core/include"
)
_PYTHON_INCLUDE = re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+")


def local_includes() -> tuple[str, str]:
    """Return (python include dir, numpy include dir) of the running interpreter."""
    python_include = sysconfig.get_paths()["include"]
    if not (Path(python_include) / "Python.h").is_file():
        sys.exit(
            f"error: Python.h not found in {python_include}; install the Python "
            "development headers (Debian/Ubuntu: apt-get install python3-dev)"
        )
    try:
        import numpy
    except ImportError:
        sys.exit("error: numpy is not installed in this environment (run make setup)")
    return python_include, numpy.get_include()


def repair(prefix: Path) -> list[Path]:
    """Rewrite the build-machine include paths under prefix; return the files changed."""
    python_include, numpy_include = local_includes()
    changed = []
    for path in sorted(prefix.rglob("*.cmake")):
        text = path.read_text(encoding="utf-8", errors="surrogateescape")
        if "/opt/python/" not in text:
            continue
        new = _NUMPY_INCLUDE.sub(numpy_include, text)
        new = _PYTHON_INCLUDE.sub(python_include, new)
        if new != text:
            path.write_text(new, encoding="utf-8", errors="surrogateescape")
            changed.append(path)
    return changed


def main() -> None:
    prefix = Path(sys.argv[1] if len(sys.argv) > 1 else sys.prefix)
    share = prefix / "share"
    if not share.is_dir():
        sys.exit(f"error: {share} does not exist; is {prefix} a venv with the ROS wheels?")
    changed = repair(share)
    print(f"repair_cmake: {len(changed)} CMake file(s) repaired under {share}")


if __name__ == "__main__":
    main()
