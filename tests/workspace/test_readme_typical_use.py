"""README, "Typical use": every command of its code block runs as printed, in order, from a
copy of what a fresh clone holds, exits 0 and writes what it says it writes; no link in
the README leaves the repository, and none in docs/ leaves its tree.

The commands run in a temporary directory holding the clone's `bags/` folder (its tracked
README only), so the bags, reports and figures they write land there and a later command
can read only what an earlier one wrote. Needs the built workspace (`msbs` on PATH, as
under scripts/in-env), not ros2cli or launch.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import WORKSPACE
from test_readme_cores import README, section

TYPICAL_USE = "## Typical use"
# A 3 s lockstep run took 40 s of wall time at load 10 on the 2-vCPU machine; a hung
# command is caught long before pytest's own faulthandler_timeout.
COMMAND_TIMEOUT_S = 600.0
# Links in Markdown: [text](target) and ![alt](target).
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def typical_use_commands() -> list[str]:
    """The command lines of the section's one ```bash block (continuations joined)."""
    blocks = re.findall(r"```bash\n(.*?)```", section(TYPICAL_USE), flags=re.S)
    assert len(blocks) == 1, "Typical use has exactly one ```bash block"
    joined = blocks[0].replace("\\\n", " ")
    return [line.strip() for line in joined.splitlines() if line.strip()]


def option_values(argv: list[str], option: str) -> list[str]:
    """Every value given to `option` in `argv` (`--opt VALUE` or `--opt=VALUE`)."""
    values = []
    for i, arg in enumerate(argv):
        if arg == option and i + 1 < len(argv):
            values.append(argv[i + 1])
        elif arg.startswith(option + "="):
            values.append(arg.split("=", 1)[1])
    return values


def check_outputs(argv: list[str], stdout: str, cwd: Path) -> None:
    """What the command claims to write is there, and holds what it should."""
    where = " ".join(argv)
    if "--json" in argv:
        summary = json.loads(stdout)
        assert math.isfinite(summary["swing_mm"]), where
        assert summary["held_in_gap"] is True, where
    for name in option_values(argv, "--plot"):
        assert (cwd / name).stat().st_size > 0, f"{where}: no {name}"
    for name in option_values(argv, "--csv"):
        rows = (cwd / name).read_text().splitlines()
        assert len(rows) > 1000, f"{where}: {name} holds {len(rows)} lines"
    for name in option_values(argv, "--bag"):
        bag = cwd / name
        assert (bag / "metadata.yaml").is_file(), f"{where}: no bag at {name}"
        run = json.loads((bag / "msbs-run.json").read_text())
        assert run["verdict"]["status"] == "ok", (where, run["verdict"])
    for name in option_values(argv, "--out"):
        out = cwd / name
        assert out.is_dir() and any(out.iterdir()), f"{where}: nothing in {name}"
        if argv[1] == "report":
            bags = [Path(a).name for a in argv[2:] if a.startswith("bags/")]
            metrics = json.loads((out / "metrics.json").read_text())
            assert sorted(metrics) == sorted(bags), (where, sorted(metrics))
        if argv[1] == "replay":
            replay = json.loads((out / "replay.json").read_text())
            assert replay["steps"] > 0, where


def test_typical_use_is_short_and_only_msbs_commands() -> None:
    commands = typical_use_commands()
    assert 5 <= len(commands) <= 8, commands
    for line in commands:
        argv = shlex.split(line, comments=True)
        assert argv[0] == "msbs", line
        # Nothing a fresh clone lacks: no placeholder such as bags/demo-<time>.
        assert not any("<" in a or ">" in a for a in argv), line


@pytest.mark.slow
def test_typical_use_runs_as_printed_in_order(tmp_path: Path) -> None:
    # What a fresh clone has that the commands may touch: bags/ with its tracked README.
    (tmp_path / "bags").mkdir()
    shutil.copy(WORKSPACE / "bags" / "README.md", tmp_path / "bags" / "README.md")
    assert shutil.which("msbs"), "msbs is not on PATH: run under scripts/in-env"
    env = dict(os.environ)
    for line in typical_use_commands():
        argv = shlex.split(line, comments=True)
        # A path the command reads must be one an earlier command wrote (the order).
        for arg in argv[2:]:
            if arg.startswith("bags/") and arg not in option_values(argv, "--bag"):
                assert (tmp_path / arg).is_dir(), f"{line}: reads {arg} before any command wrote it"
        proc = subprocess.run(
            argv,
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=COMMAND_TIMEOUT_S,
        )
        assert proc.returncode == 0, f"{line}: exit {proc.returncode}\n{proc.stderr[-3000:]}"
        check_outputs(argv, proc.stdout, tmp_path)


def markdown_files() -> list[Path]:
    """The README and every page under docs/ (the SROS2 folder holds no Markdown pages)."""
    return [README, *sorted((WORKSPACE / "docs").rglob("*.md"))]


def test_no_link_leaves_the_repository() -> None:
    # The README links nothing outside the repository, not even the web; no page under
    # docs/ reaches outside the tree by a relative path (a clone has nothing beside it).
    root = WORKSPACE.resolve()
    leaving = []
    for page in markdown_files():
        for target in LINK.findall(page.read_text(encoding="utf-8")):
            path = target.split("#", 1)[0]
            web = re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("//")
            if web and page == README:
                leaving.append(f"README.md: {target}")
            elif not web and path and not (page.parent / path).resolve().is_relative_to(root):
                leaving.append(f"{page.relative_to(root)}: {target}")
    assert not leaving, "links that leave the repository:\n" + "\n".join(leaving)


def test_every_readme_link_resolves() -> None:
    text = README.read_text(encoding="utf-8")
    missing = [
        t
        for t in LINK.findall(text)
        if not t.startswith("#") and not (README.parent / t.split("#", 1)[0]).exists()
    ]
    assert not missing, f"README links to missing files: {missing}"
