"""BurstLimiter: at most `burst` logged changes per key per window, the latest of the rest
with its count once the window is over (msbs.runtime.burst)."""

from __future__ import annotations

import pytest

from msbs.runtime.burst import BURST, WINDOW_NS, BurstLimiter, Line

MS = 1_000_000


def test_the_first_changes_of_a_window_are_logged_the_rest_held_and_counted() -> None:
    b: BurstLimiter[str] = BurstLimiter(burst=3, window_ns=1000 * MS)
    logged = [b.offer("status", f"change {i}", "warn", i * MS) for i in range(7)]
    assert logged[:3] == [[Line("status", f"change {i}", "warn", 0)] for i in range(3)]
    assert logged[3:] == [[], [], [], []]
    assert b.held == {"status": (4, "change 6", "warn")}
    # Not over yet: nothing is due.
    assert b.due(999 * MS) == []
    # Over: the latest held change, with how many were left out, once.
    assert b.due(1000 * MS) == [Line("status", "change 6", "warn", 4)]
    assert b.due(2000 * MS) == [] and not b.held


def test_a_change_after_the_window_logs_what_was_held_first_then_itself() -> None:
    b: BurstLimiter[int] = BurstLimiter(burst=1, window_ns=10)
    assert b.offer("k", "a", 1, 0) == [Line("k", "a", 1, 0)]
    assert b.offer("k", "b", 2, 5) == []
    assert b.offer("k", "c", 3, 6) == []
    assert b.offer("k", "d", 4, 10) == [Line("k", "c", 3, 2), Line("k", "d", 4, 0)]
    # The new window opened at 10: the next change within it is held again.
    assert b.offer("k", "e", 5, 15) == []
    assert b.held["k"] == (1, "e", 5)


def test_keys_are_limited_each_on_its_own() -> None:
    b: BurstLimiter[None] = BurstLimiter(burst=2, window_ns=100)
    for t in range(5):
        b.offer("a", f"a{t}", None, t)
    assert b.offer("b", "b0", None, 5) == [Line("b", "b0", None, 0)]
    assert set(b.held) == {"a"} and b.held["a"][0] == 3


def test_a_window_over_flushes_every_key_whose_window_is_over() -> None:
    # The emulator's rule: a key opening a new window first says what any other key,
    # whose window is over too, still held back.
    b: BurstLimiter[None] = BurstLimiter(burst=1, window_ns=100)
    b.offer("a", "a0", None, 0)
    b.offer("a", "a1", None, 1)
    b.offer("b", "b0", None, 0)
    b.offer("b", "b1", None, 2)
    got = b.offer("a", "a2", None, 150)
    assert got == [Line("a", "a1", None, 1), Line("b", "b1", None, 1), Line("a", "a2", None, 0)]
    assert not b.held


def test_a_first_change_of_a_key_flushes_nothing_else() -> None:
    b: BurstLimiter[None] = BurstLimiter(burst=1, window_ns=100)
    b.offer("a", "a0", None, 0)
    b.offer("a", "a1", None, 1)
    assert b.offer("b", "b0", None, 500) == [Line("b", "b0", None, 0)]
    assert "a" in b.held  # left for due() or a's next change


def test_drain_gives_everything_held_whatever_the_window() -> None:
    b: BurstLimiter[None] = BurstLimiter(burst=1, window_ns=WINDOW_NS)
    b.offer("a", "a0", None, 0)
    b.offer("a", "a1", None, 1)
    b.offer("a", "a2", None, 2)
    assert b.drain() == [Line("a", "a2", None, 2)]
    assert b.drain() == [] and not b.held


def test_the_defaults_are_four_changes_a_second() -> None:
    b: BurstLimiter[None] = BurstLimiter()
    assert (b.burst, b.window_ns) == (BURST, WINDOW_NS) == (4, 1_000_000_000)
    logged = sum(len(b.offer("k", str(i), None, i * MS)) for i in range(50))
    assert logged == 4


@pytest.mark.parametrize(("burst", "window"), [(0, 10), (1, 0), (-1, 10), (1, -5)])
def test_a_bad_burst_or_window_is_refused_by_name(burst: int, window: int) -> None:
    with pytest.raises(ValueError, match="burst must be >= 1 and window_ns > 0"):
        BurstLimiter(burst=burst, window_ns=window)
