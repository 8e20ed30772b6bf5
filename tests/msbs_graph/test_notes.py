"""msbs_graph.notes: a state logged once per change, at its level, burst-limited."""

from __future__ import annotations

from typing import Any

import pytest

from msbs_graph import notes
from msbs_graph.notes import ERROR, OK, WARN, Notes


class FakeLogger:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, text: str) -> None:
        self.lines.append(("info", text))

    def warning(self, text: str) -> None:
        self.lines.append(("warning", text))

    def error(self, text: str) -> None:
        self.lines.append(("error", text))


@pytest.fixture
def clock(monkeypatch: Any) -> list[int]:
    now = [0]
    monkeypatch.setattr(notes.time, "monotonic_ns", lambda: now[0])
    return now


def test_a_state_is_logged_once_per_change_at_its_level(clock: list[int]) -> None:
    log = FakeLogger()
    n = Notes(log)
    assert n.note("status", 1, "controlling", OK)
    assert not n.note("status", 1, "controlling again", OK)  # the same value: silent
    assert n.note("status", 2, "stale input", WARN)
    assert n.note("estop", True, "e-stopped", ERROR)
    assert log.lines == [
        ("info", "controlling"),
        ("warning", "stale input"),
        ("error", "e-stopped"),
    ]
    assert n.states == {"status": 2, "estop": True}


def test_a_flapping_state_logs_four_lines_then_the_latest_with_its_count(
    clock: list[int],
) -> None:
    log = FakeLogger()
    n = Notes(log)
    for i in range(10):
        clock[0] = i * 1_000_000
        assert n.note("gap", i, f"change {i}", WARN)  # changed, logged or held
    assert [t for _lvl, t in log.lines] == [f"change {i}" for i in range(4)]
    n.flush()  # the window is not over: nothing more
    assert len(log.lines) == 4
    clock[0] = 1_000_000_000
    n.flush()
    assert log.lines[-1] == ("warning", "change 9 (6 changes of gap not logged)")
    n.flush()
    assert len(log.lines) == 5
