"""A witness of the host's own stalls beside a real-time test, and the one retry rule that
uses it.

A real-time figure means something only next to the floor measured in the same run
(BENCHMARKS.md). The project's machines are 2 vCPUs on a shared host. Two things stop a
real-time loop there for tens of milliseconds: the host taking a vCPU away, and the kernel's
RT throttling, which stops every SCHED_FIFO task for sched_rt_period_us - sched_rt_runtime_us
(50 ms here) once they used more than 95 % of a CPU (one process per node at FIFO took ~1.8
of the 2 CPUs; with the load of DEVELOPERS.md, another real-time `msbs run`, the witness saw
50-54 ms stalls on both CPUs, several a minute). CI saw a FIFO-80 controller stall 75 and
150 ms in one suite, and the plant's command watchdog landed the model, as it must. Such a
run says nothing about the fault under test, but the same failure with a quiet host is a
defect.

`HostWitness` runs, on each CPU, a process of its own pinned there at SCHED_FIFO 90 (above
the loop's 80, so that none of the loop's work can delay it; normal scheduling where the
machine refuses), which sleeps to absolute 2 ms deadlines and reports every wake-up later
than `min_ms`. No ROS and no work in its loop: a late wake is the host's.

`retried_on_host_stall` wraps a test: an attempt that fails while the witness saw a stall of
at least `stall_ms` is discarded (a warning names it, its stall and its failure) and the
test runs again with a fresh `tmp_path`, at most `tries` times in all. A failure with no
such stall fails at once, and so does the last attempt, its message naming every stall.

An attempt that raises `Unmade` is discarded too, stall or not: it could not make the
condition it tests (no forged estimate reached the controller in time, so nothing was
there to refuse). It judged nothing, neither pass nor fail; if every attempt is unmade,
the test fails.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PERIOD_NS = 2_000_000
PRIORITY = 90
ALIVE_EVERY = 50  # periods: a report every 0.1 s


# The fields after the kind of each line a witness prints (_witness).
_FIELDS = {"ready": 1, "alive": 1, "stall": 2}


@dataclass(frozen=True)
class Stall:
    """One late wake-up of the witness: its CPU, when it was due, how late it came [ms]."""

    cpu: int
    due_ns: int
    late_ms: float

    def __str__(self) -> str:
        return f"{self.late_ms:.1f} ms on CPU {self.cpu}"


class HostWitness:
    """The witness processes, one per CPU this process may use (module docstring)."""

    def __init__(self, min_ms: float = 5.0) -> None:
        self.min_ms = min_ms
        self.policy: dict[int, str] = {}
        self._alive: dict[int, int] = {}  # CPU -> the monotonic ns of its last report
        self._stalls: list[Stall] = []
        self._lock = threading.Lock()
        self._procs: list[subprocess.Popen[str]] = []
        self._readers: list[threading.Thread] = []
        for cpu in sorted(os.sched_getaffinity(0)):
            proc = subprocess.Popen(
                [sys.executable, __file__, str(cpu), str(min_ms)],
                stdout=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )
            self._procs.append(proc)
            reader = threading.Thread(target=self._read, args=(cpu, proc), daemon=True)
            reader.start()
            self._readers.append(reader)
        deadline = time.monotonic() + 30.0
        while len(self.policy) < len(self._procs) and time.monotonic() < deadline:
            time.sleep(0.01)  # each witness says its scheduling once it runs
        assert len(self.policy) == len(self._procs), f"host witness did not start: {self.policy}"

    def _read(self, cpu: int, proc: subprocess.Popen[str]) -> None:
        # A witness's lines: "ready POLICY", "alive NOW_NS", "stall DUE_NS LATE_NS".
        assert proc.stdout is not None
        for line in proc.stdout:
            kind, *rest = line.split() or [""]
            if len(rest) < _FIELDS.get(kind, 99):
                continue  # a line cut short as the witness is stopped: nothing to read
            with self._lock:
                if kind == "ready":
                    self.policy[cpu] = rest[0]
                elif kind == "alive":
                    self._alive[cpu] = int(rest[0])
                else:
                    self._stalls.append(Stall(cpu, int(rest[0]), int(rest[1]) / 1e6))

    def stalls(self, at_least_ms: float = 0.0) -> list[Stall]:
        """The stalls up to now of at least `at_least_ms` (a stall still going on shows
        once its witness wakes: this waits, up to 5 s, for each to report after now)."""
        now = time.monotonic_ns()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with self._lock:
                if all(self._alive.get(cpu, 0) >= now for cpu in self.policy):
                    break
            time.sleep(0.01)  # the witnesses report every 0.1 s
        with self._lock:
            return [s for s in self._stalls if s.late_ms >= at_least_ms]

    def describe(self) -> str:
        """The witnesses' scheduling and the worst stalls, with what a stall of the
        kernel's real-time throttle length most likely was."""
        stalls = self.stalls()
        worst = sorted(stalls, key=lambda s: -s.late_ms)[:5]
        sched = ", ".join(f"CPU {c}: {p}" for c, p in sorted(self.policy.items()))
        seen = "; ".join(map(str, worst)) if worst else f"none of {self.min_ms:g} ms or more"
        gap = throttle_ms()
        if gap is not None and any(abs(s.late_ms - gap) < 6.0 for s in stalls):
            seen += (
                f" (stalls of ~{gap:g} ms, sched_rt_period_us - sched_rt_runtime_us: most "
                "likely the kernel's RT throttling, every SCHED_FIFO task stopped because "
                "they used more than the real-time budget)"
            )
        return f"host witness ({sched}), {len(stalls)} stalls, worst: {seen}"

    def close(self) -> None:
        for proc in self._procs:
            proc.terminate()
        for proc in self._procs:
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for reader in self._readers:
            reader.join(timeout=5.0)

    def __enter__(self) -> HostWitness:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def throttle_ms() -> float | None:
    """How long the kernel stops SCHED_FIFO tasks past their budget [ms] (None: no
    throttle, or unknown)."""
    try:
        root = Path("/proc/sys/kernel")
        period = int((root / "sched_rt_period_us").read_text())
        runtime = int((root / "sched_rt_runtime_us").read_text())
    except (OSError, ValueError):
        return None
    return None if runtime < 0 else (period - runtime) / 1e3


class Unmade(AssertionError):
    """An attempt that could not make the condition its test judges (module docstring)."""


def retried_on_host_stall(
    tries: int = 3, stall_ms: float = 20.0
) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Decorate a test (module docstring). Its `tmp_path` argument, if it has one, is a fresh
    directory per attempt; an argument with a `reset()` (the fault suite's probe) is reset
    before each attempt."""

    def wrap(test: Callable[..., None]) -> Callable[..., None]:
        @functools.wraps(test)
        def run(**kwargs: Any) -> None:
            discarded: list[str] = []
            for attempt in range(1, tries + 1):
                args = dict(kwargs)
                if "tmp_path" in args:
                    args["tmp_path"] = Path(kwargs["tmp_path"]) / f"attempt-{attempt}"
                    args["tmp_path"].mkdir()
                for value in args.values():
                    if callable(getattr(value, "reset", None)) and not isinstance(value, Path):
                        value.reset()
                with HostWitness() as witness:
                    try:
                        test(**args)
                        return
                    except AssertionError as exc:
                        stalled = witness.stalls(stall_ms) or isinstance(exc, Unmade)
                        said = witness.describe()
                        if not stalled or attempt == tries:
                            before = "".join(f"\n  discarded: {d}" for d in discarded)
                            raise AssertionError(
                                f"{exc}\n(attempt {attempt} of {tries}; {said}){before}"
                            ) from exc
                        during = "unmade" if isinstance(exc, Unmade) else "during a host stall"
                        why = f"attempt {attempt} failed {during} ({said}): {exc}"
                        discarded.append(why[:600])
                        warnings.warn(why[:2000], stacklevel=1)

        return run  # pytest reads the test's own signature through functools.wraps

    return wrap


def _witness(cpu: int, min_ms: float) -> None:
    """One witness process: pinned to `cpu`, FIFO 90 where allowed; reports late wakes."""
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
        policy = f"SCHED_FIFO-{PRIORITY}"
    except OSError:
        policy = "normal-scheduling"
    print("ready", policy, flush=True)
    min_ns = int(min_ms * 1e6)
    due = time.monotonic_ns() + PERIOD_NS
    n = 0
    while True:
        left = due - time.monotonic_ns()
        if left > 0:
            time.sleep(left / 1e9)
        now = time.monotonic_ns()
        if now - due >= min_ns:
            print("stall", due, now - due, flush=True)
        n += 1
        if n % ALIVE_EVERY == 0:  # so that a reader knows it has every stall up to now
            print("alive", now, flush=True)
        due += PERIOD_NS
        if due <= now:  # overran whole periods: skip them
            due = now + PERIOD_NS


if __name__ == "__main__":
    try:
        _witness(int(sys.argv[1]), float(sys.argv[2]))
    except (KeyboardInterrupt, BrokenPipeError):
        pass
