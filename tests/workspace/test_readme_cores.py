"""README, "Use the cores without ROS": its code block (the notebook API of msbs.loop)
runs as printed, in about ten lines, prints what the README says it prints, and its
figures are `msbs sim`'s (the command run in-process) to the last digit."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import pytest

from msbs.loop import ClosedLoop
from msbs_bringup.cli import main

README = Path(__file__).resolve().parents[2] / "README.md"
SECTION = "## Use the cores without ROS"


def section(heading: str = SECTION) -> str:
    """The README's text from the line `heading` (a "## " heading) to the next "## " one."""
    text = README.read_text(encoding="utf-8")
    start = text.index(heading + "\n")
    end = text.find("\n## ", start + len(heading))
    return text[start : end if end >= 0 else len(text)]


def test_the_readme_notebook_lines_give_msbs_sim_figures(
    capsys: pytest.CaptureFixture[str],
) -> None:
    sec = section()
    blocks = re.findall(r"```python\n(.*?)```", sec, flags=re.S)
    assert len(blocks) == 1, "the section has exactly one python block"
    code = blocks[0]
    assert "rclpy" not in code
    lines = [ln for ln in code.splitlines() if ln.strip()]
    assert len(lines) <= 10, f"the notebook example is {len(lines)} lines, not about ten"
    scope: dict[str, object] = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, f"{README}:{SECTION}", "exec"), scope)
    # What the README says it prints is what it prints.
    claimed = re.search(r"It prints `([^`]*)` and `([^`]*)`", sec)
    assert claimed is not None, "the README quotes the printed lines"
    assert list(claimed.groups()) == out.getvalue().splitlines()
    # The same run as `msbs sim` (its defaults: paper-sim, square, dfcf, 10 s), to the bit.
    assert main(["sim", "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert (sim["preset"], sim["scenario"], sim["controller"]) == ("paper-sim", "square", "dfcf")
    m = scope["m"]
    assert isinstance(m, dict)
    for key in ("swing_mm", "rms_dev_mm", "max_dev_mm", "voltage_rms_V", "spectral_radius"):
        assert m[key] == sim[key], key
    assert m["held_in_gap"] is True and m["small_signal_stable"] is True
    lin = scope["lin"]
    assert isinstance(lin, ClosedLoop) and lin.spectral_radius() == sim["spectral_radius"]
