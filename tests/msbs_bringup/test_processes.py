"""msbs_bringup.processes.stop_all: a process that ignores SIGINT and SIGTERM is killed,
and first prints where its threads are (msbs_core.stacks), so a run's log says where a
node hung on its way out."""

from __future__ import annotations

import signal
import sys
import textwrap
import time
from pathlib import Path

from conftest import wait_until

from msbs_bringup.processes import NodeProcess, stop_all
from msbs_core.stacks import STACKS_SIGNAL

# A process that registers the stack report, ignores both stop signals and hangs in a
# function whose name the report must show.
HUNG = textwrap.dedent(
    """
    import signal, sys, time
    from msbs_core.stacks import report_stacks_on_signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    report_stacks_on_signal()
    def stuck_on_the_way_out():
        print("ready", flush=True)
        while True:
            time.sleep(1)
    stuck_on_the_way_out()
    """
)


def _start(tmp_path: Path, name: str, code: str) -> tuple[NodeProcess, Path]:
    log = tmp_path / f"{name}.log"
    p = NodeProcess(name, [sys.executable, "-c", code], open(log, "w"))
    p.start()
    assert wait_until(lambda: "ready" in log.read_text(), 60.0), log.read_text()
    return p, log


def test_a_process_that_ignores_the_stop_signals_prints_its_stacks_and_is_killed(
    tmp_path: Path,
) -> None:
    hung, log = _start(tmp_path, "hung", HUNG)
    polite, _ = _start(
        tmp_path, "polite", "print('ready', flush=True)\nimport time\ntime.sleep(600)"
    )
    started = time.monotonic()
    killed = stop_all([hung, polite], grace_s=0.5, term_s=0.5)
    assert killed == [hung]
    assert polite.returncode == -signal.SIGINT  # stopped by the first signal, not killed
    assert hung.returncode == -signal.SIGKILL
    text = log.read_text()
    assert "stuck_on_the_way_out" in text and "Current thread" in text, text
    assert time.monotonic() - started < 30.0


def test_processes_that_stop_are_not_reported() -> None:
    p = NodeProcess("quick", [sys.executable, "-c", "pass"])
    p.start()
    assert wait_until(lambda: p.poll() is not None, 60.0)
    assert stop_all([p], grace_s=0.5, term_s=0.5) == []
    assert p.returncode == 0


def test_the_stacks_signal_is_not_a_stop_signal() -> None:
    assert STACKS_SIGNAL not in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
