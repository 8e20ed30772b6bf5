"""msbs.runtime.stacks: a process prints its threads' stacks on STACKS_SIGNAL and goes on,
and a finished process stuck in its teardown prints them and exits with EXIT_STUCK."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from msbs.runtime import stacks


def _python(code: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_a_stuck_teardown_prints_where_and_exits_with_exit_stuck() -> None:
    proc = _python(
        """
        import time
        from msbs.runtime.stacks import exit_if_stuck
        def a_teardown_that_hangs():
            exit_if_stuck(0.5)
            time.sleep(600)
        a_teardown_that_hangs()
        """
    )
    started = time.monotonic()
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == stacks.EXIT_STUCK, err
    assert "a_teardown_that_hangs" in err and "Timeout" in err, err
    assert time.monotonic() - started < 60


def test_a_teardown_in_time_keeps_its_exit_code() -> None:
    proc = _python(
        """
        import sys
        from msbs.runtime.stacks import exit_if_stuck
        exit_if_stuck(30)
        sys.exit(3)
        """
    )
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 3 and "Timeout" not in err, err


def test_the_stacks_signal_reports_and_the_process_goes_on() -> None:
    proc = _python(
        """
        import sys, time
        from msbs.runtime.stacks import report_stacks_on_signal
        report_stacks_on_signal()
        def waiting_for_the_signal():
            print("ready", flush=True)
            time.sleep(2)
            print("went on", flush=True)
        waiting_for_the_signal()
        """
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(stacks.STACKS_SIGNAL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "went on" in out, err
    assert "waiting_for_the_signal" in err, err


def test_the_stacks_signal_is_none_of_the_stop_signals() -> None:
    assert stacks.STACKS_SIGNAL not in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)


def test_a_teardown_limit_must_be_positive() -> None:
    with pytest.raises(ValueError, match="seconds must be positive"):
        stacks.exit_if_stuck(0)
