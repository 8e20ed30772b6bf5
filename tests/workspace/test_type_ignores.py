"""The type-checker's blind spots in src/ stay few and explained (issue 23: at most 10
`# type: ignore`, each with its reason).

Each ignore must carry its error code and a reason: a comment on the same line after the
ignore, or a comment in the two lines above it. A new ignore beyond the budget, or one
without a reason, fails here with its file and line."""

from __future__ import annotations

import re
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"
BUDGET = 10
IGNORE = re.compile(r"#\s*type:\s*ignore(\[[a-z-, ]+\])?")


def _ignores() -> list[tuple[Path, int, list[str]]]:
    found = []
    for path in sorted(SRC.rglob("*.py")):
        if "build" in path.parts:
            continue
        lines = path.read_text().splitlines()
        for i, line in enumerate(lines):
            if IGNORE.search(line):
                found.append((path, i, lines))
    return found


def _reasoned(lines: list[str], i: int) -> bool:
    tail = IGNORE.split(lines[i], maxsplit=1)[-1]
    if "#" in tail:
        return True
    return any(lines[j].strip().startswith("#") for j in range(max(0, i - 2), i))


def test_src_keeps_within_the_budget_of_type_ignores() -> None:
    found = _ignores()
    where = [f"{p.relative_to(SRC)}:{i + 1}" for p, i, _ in found]
    assert len(found) <= BUDGET, f"{len(found)} type: ignore in src (budget {BUDGET}): {where}"


def test_every_type_ignore_names_its_code_and_its_reason() -> None:
    bad = []
    for path, i, lines in _ignores():
        match = IGNORE.search(lines[i])
        assert match is not None
        if match.group(1) is None or not _reasoned(lines, i):
            bad.append(f"{path.relative_to(SRC)}:{i + 1}: {lines[i].strip()}")
    assert not bad, "type: ignore without an error code or a reason:\n" + "\n".join(bad)
