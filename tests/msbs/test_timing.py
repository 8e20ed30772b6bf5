"""Loop timing (msbs.runtime.timing): the loop-latency histogram (Latency: bins,
percentiles against numpy, negative and overflowing latencies), the steady Ticker and
the jitter of LoopStats.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.runtime import timing

# ------------------------------------------------------------------------- Latency

L = timing.Latency


def _bin_of(ns: int) -> int:
    """The bin a latency goes to: FINE_NS bins up to FINE, then COARSE_NS bins, then the
    overflow bin (a reference for timing.Latency.add, written from its docstring)."""
    ns = max(ns, 0)
    if ns < L.FINE * L.FINE_NS:
        return ns // L.FINE_NS
    return min(L.FINE + (ns - L.FINE * L.FINE_NS) // L.COARSE_NS, L.BINS)


def _width_us(ns: float) -> float:
    return (L.FINE_NS if ns < L.FINE * L.FINE_NS else L.COARSE_NS) / 1e3


def _expected_us(values_ns: np.ndarray, q: float) -> float:
    """Upper edge of the bin holding the nearest-rank q-th percentile, capped at the
    maximum (the maximum itself beyond the last regular bin)."""
    v = int(np.percentile(values_ns, q, method="inverted_cdf"))
    top = float(values_ns.max()) / 1e3
    i = _bin_of(v)
    if i == L.BINS:
        return top
    edge = (
        (i + 1) * L.FINE_NS if i < L.FINE else L.FINE * L.FINE_NS + (i - L.FINE + 1) * L.COARSE_NS
    )
    return min(edge / 1e3, top)


def test_latency_bins_are_10_us_up_to_5_ms_and_end_at_100_ms() -> None:
    # The resolution the docs promise for a 2 kHz loop's latencies.
    assert L.FINE_NS == 10_000 and L.FINE * L.FINE_NS == 5_000_000
    assert L.FINE * L.FINE_NS + L.COARSE * L.COARSE_NS == 100_000_000
    assert len(L().counts) == L.BINS + 1


def _random_latencies(kind: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "uniform":  # dense, all in the 10 us bins: 20000 over 5 ms
        return rng.integers(0, 5_000_000, 20_000)
    # Skewed like a loop latency: most around 300 us, a sparse tail to some 20 ms.
    values = np.concatenate(
        [rng.normal(300e3, 60e3, 5000).clip(0), rng.exponential(2e6, 300)]
    ).astype(np.int64)
    rng.shuffle(values)
    return values


@pytest.mark.parametrize("kind", ["uniform", "skewed"])
@pytest.mark.parametrize("seed", [1, 2])
def test_latency_percentiles_match_numpy_within_one_bin(kind: str, seed: int) -> None:
    values = _random_latencies(kind, seed)
    lat = L()
    for v in values:
        lat.add(int(v))
    assert lat.n == len(values)
    ordered = np.sort(values)
    n = len(values)
    top = float(values.max()) / 1e3
    qs = (0.5, 1.0, 10.0, 25.0, 50.0, 75.0, 90.0, 99.0, 99.9)
    got_all = lat.percentiles_us(*qs)
    for q, got in zip(qs, got_all, strict=True):
        assert got == lat.percentile_us(q)
        ref = float(np.percentile(values, q)) / 1e3
        # numpy interpolates between neighbours, the histogram takes a sample (nearest
        # rank): they may differ by the spacing of the samples around that rank.
        h = (n - 1) * q / 100.0
        gap = (
            float(ordered[min(math.ceil(h) + 1, n - 1)] - ordered[max(math.floor(h) - 1, 0)]) / 1e3
        )
        # The upper edge of the bin: never below the percentile, at most a bin above,
        # never above the maximum.
        assert ref - gap <= got <= ref + _width_us(ref * 1e3) + gap, (q, got, ref, gap)
        assert got <= top
        if kind == "uniform":  # within one 10 us bin of numpy
            assert ref - 1.0 <= got <= ref + 10.0 + 1.0, (q, got, ref)
        assert got == pytest.approx(_expected_us(values, q), abs=1e-9), q
    assert lat.max_ns == int(values.max())  # the max is exact, not binned
    f = lat.fields("loop")
    assert f["loop_max_us"] == values.max() / 1e3
    assert f["loop_p50_us"] == lat.percentile_us(50.0)
    assert f["loop_p99_us"] == lat.percentile_us(99.0)
    assert f["loop_samples"] == len(values)


def test_latency_percentiles_are_upper_bin_edges_capped_at_the_max() -> None:
    lat = L()
    for ns in (0, 9_999):  # both in the first bin
        lat.add(ns)
    assert lat.percentile_us(50.0) == 9.999  # the bin's edge, 10 us, is above the max
    lat.add(10_000)  # the second bin starts at exactly 10 us
    lat.add(30_000)
    assert lat.percentile_us(50.0) == 10.0  # 2 of 4 in the first bin
    assert lat.percentile_us(75.0) == 20.0
    assert lat.percentile_us(100.0) == 30.0 == lat.fields("x")["x_max_us"]
    lat = L()
    for ns in (7_500_000, 7_600_000, 50_000_000):  # 1 ms bins beyond 5 ms
        lat.add(ns)
    assert lat.percentile_us(50.0) == 8_000.0
    assert lat.percentile_us(99.0) == 50_000.0


def test_negative_latencies_count_as_zero() -> None:
    lat = L()
    lat.add(-5_000)  # clocks of two processes a few us apart
    lat.add(-(10**9))
    lat.add(25_000)
    assert lat.n == 3 and lat.max_ns == 25_000 and lat.counts[0] == 2
    assert lat.percentile_us(50.0) == 10.0  # the first bin
    assert lat.percentile_us(99.0) == 25.0
    lat = L()
    lat.add(-1)
    assert lat.max_ns == 0 and lat.fields("a")["a_max_us"] == 0.0
    assert lat.percentile_us(50.0) == 0.0


def test_latencies_beyond_100_ms_report_the_max() -> None:
    lat = L()
    lat.add(100_000_000 - 1)  # the last regular bin, 99 .. 100 ms
    lat.add(100_000_000 - 1)
    lat.add(99_000_000)
    assert lat.counts[L.BINS - 1] == 3 and lat.counts[L.BINS] == 0
    lat.add(100_000_000)  # the first overflow
    assert lat.counts[L.BINS] == 1
    assert lat.percentile_us(50.0) == 100_000.0
    lat = L()
    for _ in range(90):
        lat.add(1_000_000)  # 1 ms
    for ns in (150_000_000, 400_000_000) * 5:  # 10 in the overflow bin
        lat.add(ns)
    assert lat.counts[L.BINS] == 10
    assert lat.percentile_us(50.0) == 1_010.0
    assert lat.percentile_us(90.0) == 1_010.0
    assert lat.percentile_us(95.0) == 400_000.0  # overflow: the max, not a bin edge
    assert lat.percentile_us(99.0) == 400_000.0
    f = lat.fields("s")
    assert f["s_p99_us"] == 400_000.0 and f["s_max_us"] == 400_000.0 and f["s_samples"] == 100


def test_no_samples_gives_nan() -> None:
    lat = L()
    assert math.isnan(lat.percentile_us(50.0))
    f = lat.fields("sample_to_command")
    assert list(f) == [
        "sample_to_command_p50_us",
        "sample_to_command_p99_us",
        "sample_to_command_max_us",
        "sample_to_command_samples",
    ]
    assert math.isnan(f["sample_to_command_p50_us"])
    assert math.isnan(f["sample_to_command_p99_us"])
    assert math.isnan(f["sample_to_command_max_us"])
    assert f["sample_to_command_samples"] == 0


# ------------------------------------------------------------- Ticker, LoopStats jitter


def test_ticker_runs_at_its_deadlines_keeps_the_phase_and_skips_missed_periods(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    clock = [1_000_000_000]
    monkeypatch.setattr(timing.time, "monotonic_ns", lambda: clock[0])
    ran: list[int] = []
    t = timing.Ticker(0.0005, lambda: ran.append(clock[0]))
    assert t.next_ns == 1_000_500_000
    assert t.run_due(clock[0]) == 500_000 and not ran  # not due: the ns left
    clock[0] = 1_000_500_010  # 10 ns late: runs, the next deadline keeps the phase
    assert t.run_due(clock[0]) == 499_990 and ran == [1_000_500_010]
    assert t.next_ns == 1_001_000_000
    clock[0] = 1_002_700_000  # overran 3 whole periods: one run, the phase kept
    left = t.run_due(clock[0])
    assert len(ran) == 2 and t.next_ns == 1_003_000_000 and left == 300_000
    t.cancel()
    assert not t.active


def test_loop_stats_jitter_is_the_distance_from_the_period(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [5_000_000_000]
    monkeypatch.setattr(timing.time, "monotonic_ns", lambda: clock[0])
    stats = timing.LoopStats(0.0005)
    for interval in (0, 500_000, 530_000, 470_000, 900_000):  # the first sets the start
        clock[0] += interval
        stats.cycle()
    assert stats.cycles == 5 and stats.misses == 1  # 900 us > 1.5 periods
    assert stats.jitter is not None and stats.jitter.n == 4
    assert stats.jitter.max_ns == 400_000
    f = stats.fields()
    assert f["jitter_max_us"] == 400.0 and f["jitter_p99_us"] == 400.0
    lockstep = timing.LoopStats(0.0005, deadlines=False)
    assert lockstep.jitter is None and "jitter_p99_us" not in lockstep.fields()


def test_ticker_reset_starts_the_period_afresh(monkeypatch: pytest.MonkeyPatch) -> None:
    # The controller's watchdog: every sample re-arms it, so it fires only a whole
    # period after the last one.
    clock = [1_000_000_000]
    monkeypatch.setattr(timing.time, "monotonic_ns", lambda: clock[0])
    ran: list[int] = []
    t = timing.Ticker(0.005, lambda: ran.append(clock[0]))
    clock[0] += 4_000_000  # a sample 4 ms in: the deadline moves from 5 to 9 ms
    t.reset()
    assert t.next_ns == 1_009_000_000
    assert t.run_due(1_005_000_000) == 4_000_000 and not ran
    clock[0] = 1_009_000_000
    t.run_due(clock[0])
    assert ran == [1_009_000_000]


def test_loop_stats_cpu_per_cycle_counts_only_the_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    # A fake process clock: 1 s of start-up before the first cycle, then 40 us per cycle,
    # then 5 s idle after the last: the figure is the 40 us, neither start-up nor idle.
    cpu = [1_000_000_000]
    monkeypatch.setattr(timing.time, "process_time_ns", lambda: cpu[0])
    stats = timing.LoopStats(0.0005)
    every = timing.LoopStats.CPU_EVERY
    for _ in range(every - 1):
        stats.cycle()
        cpu[0] += 40_000
    assert math.isnan(stats.fields()["process_cpu_per_cycle_us"])  # too few cycles yet
    for _ in range(3 * every + 7):
        stats.cycle()
        cpu[0] += 40_000
    cpu[0] += 5_000_000_000
    assert stats.fields()["process_cpu_per_cycle_us"] == pytest.approx(40.0)
