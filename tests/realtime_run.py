"""What the real-time graph tests share (tests/graph/test_realtime_faults.py, the one-axis
fault suite, and tests/graph/test_sixdof_realtime.py): a real-time `msbs run` in a process
group of its own, finished with its JSON (killed, and the test failed, if it does not end);
the pid of the process that runs a node, alone or composed in a loop_container; a probe
node's thread that takes what it watches until closed, and its flood of a second writer's
messages; tests/forger.py as a process beside the run (`Forgery`); waiting on a condition
with a bound.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Self

from conftest import child_processes

__all__ = ["FORGER", "STOPPED_S", "Forgery", "MsbsRun", "ProbeThread", "wait_for"]

STOPPED_S = 3.0  # no new step this long: the run ended (ProbeThread.flood)
TAIL = 3  # ProbeThread.flood's last messages, 20 ms apart
FORGER = Path(__file__).with_name("forger.py")


def wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    """Poll `predicate` every 20 ms until it holds; an AssertionError naming `what` after
    `timeout` [s]."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


class MsbsRun:
    """`argv` (an `msbs run ... --json`) started in `cwd` in a session of its own, so that
    a test's end can kill everything it started; `finish` reads its JSON into `out`."""

    def __init__(self, argv: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(
            argv,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.cwd = cwd
        self.out: dict[str, Any] = {}
        self.err = ""
        self.code = -1

    def finish(self, timeout: float = 600.0) -> Self:
        """Wait for the run's end (its whole process group killed after `timeout`, and an
        AssertionError with the end of its stderr); its exit code, stderr and JSON."""
        try:
            out, self.err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            out, self.err = self.proc.communicate()
            raise AssertionError(f"msbs run did not finish: {self.err[-3000:]}") from None
        self.code = self.proc.returncode
        self.out = json.loads(out) if out.strip() else {}
        return self

    def log(self, node: str) -> str:
        """The log of the process that runs `node` (`plant+ccd_sensor.log` composed), in the
        directory the run named on stderr ("node logs in DIR", read at `finish`), else in
        its `log/msbs-run` (the one-axis run's, readable while it runs); "" if none yet."""
        mark = "node logs in "
        named = [ln.split(mark, 1)[1] for ln in self.err.splitlines() if mark in ln]
        logs = (
            Path(named[0].removesuffix("/<node>.log")) if named else self.cwd / "log" / "msbs-run"
        )
        for path in logs.glob("*.log"):
            if node in path.stem.split("+"):
                return path.read_text()
        return ""

    def latched_at(self) -> int:
        """The step at which the plant logged its e-stop latch."""
        text = self.log("plant")
        mark = "e-stop latched at step "
        assert mark in text, text[-2000:]
        return int(text.split(mark, 1)[1].split()[0])

    def pid_of_member(self, member: str, executable: str) -> int:
        """The pid of the run's process that runs `member` (a loop_container --nodes name):
        its own `executable`, or the loop_container whose --nodes names it."""

        def runs(cmd: str) -> bool:
            words = cmd.split()
            if "--nodes" in words:
                return member in words[words.index("--nodes") + 1].split(",")
            return f"/{executable} " in cmd

        found = [p for p, cmd in child_processes(self.proc.pid).items() if runs(cmd)]
        assert len(found) == 1, child_processes(self.proc.pid)
        return found[0]

    def _failures(self) -> list[dict[str, Any]]:
        return list((self.out.get("verdict") or {}).get("failures", []))

    def verdict_failures(self) -> str:
        """The verdict's failures of the JSON, as JSON text (to search and to print)."""
        return json.dumps(self._failures())

    def failure_kinds(self) -> set[str]:
        """The kinds of the verdict's failures of the JSON."""
        return {f["kind"] for f in self._failures()}


class ProbeThread:
    """A probe node's thread: `once()` (a subclass's: take or spin what the probe watches)
    again and again, `pause_s` apart, until `close`; an error `once` raised ends the thread
    and is raised by `close`, so the test fails with it. `step` is the newest plant step the
    probe saw and `step_at` when it last advanced (the subclass keeps both), `at_step`
    waits for one."""

    def __init__(self, pause_s: float = 0.0) -> None:
        self.step = -1
        self.step_at = time.monotonic()
        self.error: Exception | None = None
        self._pause_s = pause_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        """Start the thread (once the subclass's node and readers exist)."""
        self._thread.start()

    def once(self) -> None:
        """One round of taking what the probe watches (a subclass's)."""
        raise NotImplementedError

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.once()
            except Exception as exc:  # a callback's error: kept for close to raise
                self.error = exc
                return
            if self._pause_s:
                self._stop.wait(self._pause_s)  # the reader's queue holds what arrives

    def at_step(self, k: int, timeout: float = 300.0) -> None:
        """Wait until the probe has seen the plant's step `k`."""
        wait_for(lambda: self.step >= k, timeout, f"the plant's step {k}")

    def flood(
        self, publish: Callable[[Any], None], make: Callable[[int], Any], until: Callable[[], bool]
    ) -> int:
        """Publish make(i) with `publish` at about 1 kHz until until(), or until the plant's
        steps stopped for STOPPED_S (the run ended); after until(), TAIL more 20 ms apart:
        a reader counts a lost message only when a later one shows the gap in the sequence
        numbers, and a stall of the plant's process just as the flood ends could otherwise
        lose the last ones uncounted. The count sent."""
        n = 0
        while not until() and time.monotonic() - self.step_at < STOPPED_S:
            publish(make(n))
            n += 1
            time.sleep(0.001)  # pacing of the injected stream, not a wait for a condition
        for _ in range(TAIL if until() else 0):
            time.sleep(0.02)  # pacing, as above
            publish(make(n))
            n += 1
        return n

    def stop(self) -> None:
        """End the thread (before the subclass destroys its node)."""
        self._stop.set()
        self._thread.join(timeout=5.0)

    def raise_error(self) -> None:
        """Raise the error `once` raised, if any (after the node is destroyed)."""
        if self.error is not None:
            raise self.error


class Forgery:
    """tests/forger.py in a session of its own, started before the run so that it is
    matched by the time the run's sample 2000 comes; a context manager that kills it if
    the test ends first (it must not forge into the next attempt's run)."""

    def __init__(self, kind: str, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(FORGER), kind, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.first = self.last = -1
        self.forged = 0
        self.scheduling = ""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.communicate()

    def result(self, timeout: float = 300.0) -> None:
        """Wait for the forger's end (its own bounds end it: the readers not matched, the
        CCD's samples stopped) and keep its first and last forged sample, its count and
        its scheduling; an AssertionError with what it said if it stopped short."""
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the forger did not finish in {timeout:.0f} s") from None
        got = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
        assert self.proc.returncode == 0 and "error" not in got, (
            f"the forger stopped short: {got.get('error', 'no report')}: {got} {err[-2000:]}"
        )
        self.first, self.last, self.forged = int(got["first"]), int(got["last"]), got["forged"]
        self.scheduling = str(got["scheduling"])

    def said(self) -> str:
        """What it did, for a failing assertion's message."""
        return f"forged {self.forged} (samples {self.first}-{self.last}, {self.scheduling})"
