"""Timing of the 2 kHz loop, without rclpy: cycle statistics, latency histograms and the
deadline-driven periodic tick that graph.spin_nodes runs."""

from __future__ import annotations

import bisect
import itertools
import math
import time
from collections.abc import Callable


class LoopStats:
    """Cycle count, rates, deadline misses (in real time, a cycle that starts more than
    1.5 periods after the previous one; lockstep has no deadlines), in real time the
    jitter of the cycle interval (|interval - period|), and the CPU time the whole process
    (every thread: the executor's, the middleware's) spent per cycle.

    The CPU figure runs from the first cycle to the latest of every CPU_EVERY-th cycle, so
    neither the start-up (imports, discovery) nor the idle time after the run counts; the
    process clock is a system call, so it is read once per CPU_EVERY cycles only."""

    CPU_EVERY = 256  # cycles (0.128 s at 2 kHz) between two reads of the process clock

    __slots__ = (
        "cpu_cycles",
        "cpu_first_ns",
        "cpu_ns",
        "cycles",
        "first_ns",
        "jitter",
        "last_ns",
        "late_ns",
        "misses",
        "period_ns",
        "window_cycles",
        "window_start",
    )

    def __init__(self, period_s: float, deadlines: bool = True) -> None:
        self.period_ns = int(period_s * 1e9)
        self.late_ns = int(period_s * 1.5e9) if deadlines else 1 << 62
        self.cycles = 0
        self.misses = 0
        self.last_ns = 0
        self.first_ns = 0
        self.window_cycles = 0
        self.window_start = time.monotonic()
        self.jitter = Latency() if deadlines else None
        self.cpu_first_ns = 0  # process CPU time at the first cycle
        self.cpu_ns = 0  # ... and at the latest CPU_EVERY-th cycle, and the cycles then
        self.cpu_cycles = 0

    def cycle(self) -> None:
        """Count one cycle now: its interval against the period (a deadline miss, the
        jitter)."""
        now = time.monotonic_ns()
        if self.last_ns:
            interval = now - self.last_ns
            if interval > self.late_ns:
                self.misses += 1
            if self.jitter is not None:
                self.jitter.add(abs(interval - self.period_ns))
        else:
            self.first_ns = now
            self.cpu_first_ns = time.process_time_ns()
        self.last_ns = now
        self.cycles += 1
        if not self.cycles % self.CPU_EVERY:
            self.cpu_ns = time.process_time_ns()
            self.cpu_cycles = self.cycles

    def rate(self) -> float:
        """Cycles per second since the last call (the diagnostics window)."""
        now = time.monotonic()
        dt = now - self.window_start
        rate = (self.cycles - self.window_cycles) / dt if dt > 0.0 else 0.0
        self.window_start = now
        self.window_cycles = self.cycles
        return rate

    def mean_rate(self) -> float:
        """Cycles per second from the first cycle to the last."""
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.cycles - 1) / span if span > 0.0 else 0.0

    def cpu_per_cycle_us(self) -> float:
        """Process CPU time per cycle [us] since the first cycle (NaN before CPU_EVERY)."""
        if self.cpu_cycles < 2:
            return math.nan
        return (self.cpu_ns - self.cpu_first_ns) / (self.cpu_cycles - 1) / 1e3

    def fields(self) -> dict[str, object]:
        """The window's figures as diagnostics key values."""
        out: dict[str, object] = {
            "rate_hz": self.rate(),
            "mean_rate_hz": self.mean_rate(),
            "cycles": self.cycles,
            "deadline_misses": self.misses,
            "process_cpu_per_cycle_us": self.cpu_per_cycle_us(),
        }
        if self.jitter is not None:
            out["jitter_p99_us"] = self.jitter.percentile_us(99.0)
            out["jitter_max_us"] = self.jitter.max_ns / 1e3 if self.jitter.n else math.nan
        return out


class Latency:
    """Latencies in a histogram: 10 us bins up to 5 ms, 1 ms bins up to 100 ms, longer
    ones in the last bin. O(1) and allocation-free per sample at 2 kHz; p50 / p99 / max
    since the start, computed in one C pass over 596 bins (the diagnostics run between
    two 500 us cycles). A percentile beyond 100 ms is reported as the maximum."""

    FINE_NS = 10_000
    FINE = 500  # bins of FINE_NS: up to 5 ms
    COARSE_NS = 1_000_000
    COARSE = 95  # then bins of COARSE_NS: up to 100 ms
    BINS = FINE + COARSE

    __slots__ = ("counts", "max_ns", "n")

    def __init__(self) -> None:
        self.counts = [0] * (self.BINS + 1)
        self.n = 0
        self.max_ns = 0

    def add(self, ns: int) -> None:
        """Count one latency of `ns` nanoseconds (a negative one as 0)."""
        if ns < 0:
            ns = 0  # clocks of two processes a few us apart
        i = ns // self.FINE_NS
        if i >= self.FINE:
            i = min(self.FINE + (ns - self.FINE * self.FINE_NS) // self.COARSE_NS, self.BINS)
        self.counts[i] += 1
        self.n += 1
        if ns > self.max_ns:
            self.max_ns = ns

    def upper_us(self, i: int) -> float:
        """Upper edge of bin i in us (the maximum for the last bin)."""
        if i < self.FINE:
            return (i + 1) * self.FINE_NS / 1e3
        if i < self.BINS:
            return (self.FINE * self.FINE_NS + (i - self.FINE + 1) * self.COARSE_NS) / 1e3
        return self.max_ns / 1e3

    def percentiles_us(self, *qs: float) -> list[float]:
        """Upper edge of the bin holding each q-th percentile (NaN with no samples),
        never above the maximum."""
        if not self.n:
            return [math.nan] * len(qs)
        cum = list(itertools.accumulate(self.counts))
        top = self.max_ns / 1e3
        return [
            min(self.upper_us(bisect.bisect_left(cum, max(q / 100.0 * self.n, 1e-9))), top)
            for q in qs
        ]

    def percentile_us(self, q: float) -> float:
        """The q-th percentile in us (see percentiles_us)."""
        return self.percentiles_us(q)[0]

    def fields(self, name: str) -> dict[str, object]:
        """`<name>_p50_us`, `<name>_p99_us`, `<name>_max_us` and `<name>_samples` for the
        diagnostics."""
        p50, p99 = self.percentiles_us(50.0, 99.0)
        return {
            f"{name}_p50_us": p50,
            f"{name}_p99_us": p99,
            f"{name}_max_us": self.max_ns / 1e3 if self.n else math.nan,
            f"{name}_samples": self.n,
        }


class Ticker:
    """A periodic callback that `spin_nodes` runs from its own loop at absolute steady-clock
    deadlines (phase kept, missed periods skipped), as ros2_control's update loop does.

    A ROS timer under the EventsExecutor fires from the executor's timer thread, which
    wakes the executor thread in turn: two wake-ups per period and their scheduling
    jitter, which at 2 kHz eats the budget of the command that must arrive before the
    next tick. The loop here waits for events with the time left to the deadline as the
    timeout, so the tick comes out of that one wait."""

    __slots__ = ("active", "callback", "next_ns", "period_ns")

    def __init__(self, period_s: float, callback: Callable[[], None]) -> None:
        self.period_ns = round(period_s * 1e9)
        self.next_ns = time.monotonic_ns() + self.period_ns
        self.callback = callback
        self.active = True

    def cancel(self) -> None:
        """Stop the ticker: spin_nodes runs it no more."""
        self.active = False

    def reset(self) -> None:
        """Start the period afresh from now (a watchdog re-armed).

        Like a ROS timer's reset(), but a plain store: no wake-up of any thread.
        """
        self.next_ns = time.monotonic_ns() + self.period_ns

    def run_due(self, now: int) -> int:
        """Run the callback if its deadline has come; the ns left to the next deadline."""
        if now >= self.next_ns:
            self.next_ns += self.period_ns
            if self.next_ns <= now:  # overran whole periods: skip them, keep the phase
                self.next_ns += ((now - self.next_ns) // self.period_ns + 1) * self.period_ns
            self.callback()
            now = time.monotonic_ns()
        return self.next_ns - now
