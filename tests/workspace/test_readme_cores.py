"""README, "Use the cores without ROS": its code block runs as printed, holds the model
in the gap at the target against the load, and prints what the README says it prints."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
SECTION = "## Use the cores without ROS"


def section(heading: str = SECTION) -> str:
    """The README's text from the line `heading` (a "## " heading) to the next "## " one."""
    text = README.read_text(encoding="utf-8")
    start = text.index(heading + "\n")
    end = text.find("\n## ", start + len(heading))
    return text[start : end if end >= 0 else len(text)]


def test_the_readme_cores_example_holds_the_model_in_the_gap() -> None:
    sec = section()
    blocks = re.findall(r"```python\n(.*?)```", sec, flags=re.S)
    assert len(blocks) == 1, "the section has exactly one python block"
    code = blocks[0]
    assert "rclpy" not in code
    scope: dict[str, object] = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, f"{README}:{SECTION}", "exec"), scope)
    plant, est, ctl_s = scope["plant"], scope["est"], scope["ctl_s"]
    target = ctl_s.gains.target  # type: ignore[attr-defined]
    assert plant.in_gap  # type: ignore[attr-defined]
    # Held at the target against the 0.3 N load (measured 0.8 mm off after 2 s of it),
    # with the load estimated (0.300 N).
    assert abs(plant.x - target) < 2e-3  # type: ignore[attr-defined]
    assert est.disturbance == pytest.approx(0.3, abs=0.01)  # type: ignore[attr-defined]
    # What the README says it prints is what it prints.
    claimed = re.search(r"It prints `([^`]*)` and `([^`]*)`", sec)
    assert claimed is not None, "the README quotes the printed lines"
    assert list(claimed.groups()) == out.getvalue().splitlines()
