"""conftest.wait_for_line, the tests' reader of a child's stdout, against the ways a child
writes: several lines in one write (a node's warning and its "started" line: the old
readline-after-select reader waited out its timeout on those, a flake of
test_process::test_a_node_without_real_time_rights_warns_once_and_keeps_running), a line
split across writes, and a child that ends or stays silent."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import wait_for_line


def _child(code: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n" + code],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _finish(proc: subprocess.Popen[str]) -> str:
    proc.kill()
    rest, _ = proc.communicate(timeout=30)
    return rest


def test_two_lines_in_one_write_are_both_seen() -> None:
    proc = _child('sys.stdout.write("a warning\\nnode started (x)\\n"); sys.stdout.flush()\n'
                  "time.sleep(60)")  # fmt: skip
    try:
        out = wait_for_line(proc, "started (", 30.0)
    finally:
        _finish(proc)
    assert out == "a warning\nnode started (x)\n"


def test_a_line_split_across_writes_is_matched_once_whole() -> None:
    proc = _child(
        'sys.stdout.write("node sta"); sys.stdout.flush(); time.sleep(0.3)\n'
        'sys.stdout.write("rted (x)"); sys.stdout.flush(); time.sleep(0.3)\n'
        'sys.stdout.write("\\nafter\\n"); sys.stdout.flush(); time.sleep(60)'
    )
    try:
        out = wait_for_line(proc, "started (", 30.0)
    finally:
        _finish(proc)
    assert out.startswith("node started (x)\n")


def test_what_follows_is_left_for_communicate() -> None:
    proc = _child('print("started (x)", flush=True); time.sleep(0.5); print("shutting down")')
    out = wait_for_line(proc, "started (", 30.0)
    rest, _ = proc.communicate(timeout=30)
    assert out == "started (x)\n"
    assert rest == "shutting down\n"


def test_a_child_that_ends_first_fails_with_its_output() -> None:
    proc = _child('print("only this")')
    with pytest.raises(AssertionError, match=r"no line with 'started \(' .*only this"):
        wait_for_line(proc, "started (", 30.0)
    proc.wait(timeout=30)


def test_a_silent_child_times_out() -> None:
    proc = _child("time.sleep(60)")
    try:
        with pytest.raises(AssertionError, match=r"within 0.5 s"):
            wait_for_line(proc, "started (", 0.5)
    finally:
        _finish(proc)
