"""Shared by the bench scripts: the machine and its load, per-process CPU/RSS sampling,
JSON output (each script's `bench/results/<name>.json`, and under `make bench` one file for
the whole run, `bench/results/bench-<MSBS_BENCH_RUN>.json`, every script's results in it)."""

from __future__ import annotations

import itertools
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
TICK = os.sysconf("SC_CLK_TCK")


def machine() -> dict[str, object]:
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "date": time.strftime("%Y-%m-%d %H:%M %Z"),
        "load": os.getloadavg(),
    }


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(
                (line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "?"
            )
    except OSError:
        return "?"


def cpu_busy() -> Callable[[], float]:
    """Start watching the whole machine's CPUs; the returned function gives the share (%)
    of all CPU time that was busy (not idle or iowait) since, from /proc/stat."""

    def read() -> tuple[int, int]:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return sum(v), v[3] + v[4]

    total0, idle0 = read()

    def busy() -> float:
        total, idle = read()
        dt = total - total0
        return 100.0 * (1.0 - (idle - idle0) / dt) if dt > 0 else float("nan")

    return busy


def write(name: str, data: dict[str, object]) -> Path:
    """Write results/<name>.json; under make bench (MSBS_BENCH_RUN set) also add them to
    that run's results/bench-<run>.json."""
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    dds = {"dds": _DOMAIN.summary()} if _DOMAIN is not None else {}
    record = {"machine": machine(), **dds, **data}
    path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {path}")
    run = os.environ.get("MSBS_BENCH_RUN")
    if run:
        whole = RESULTS / f"bench-{run}.json"
        all_: dict[str, object] = json.loads(whole.read_text()) if whole.exists() else {}
        all_[name] = record
        whole.write_text(json.dumps(all_, indent=2) + "\n")
    return path


_DOMAIN = None


def isolated_env() -> dict[str, str]:
    """The environment with a DDS domain of this bench's own (unless ROS_DOMAIN_ID is set)
    and discovery on localhost: a graph on the same domain (a test suite, another run)
    would mix its messages and diagnostics into the figures. The domain is claimed once
    (msbs_bringup.domain: a lock held until the bench exits) and shared by its runs."""
    global _DOMAIN
    from msbs_bringup import domain

    if _DOMAIN is None:
        _DOMAIN = domain.claim()
        print(f"bench: DDS domain {_DOMAIN.describe()}", file=sys.stderr)
    env = dict(os.environ)
    _DOMAIN.apply(env)
    return env


def _children(pid: int) -> list[int]:
    """Child processes of `pid` (of every thread of it), from /proc/<pid>/task/*/children:
    much cheaper than reading every /proc/<n>/stat on a busy machine, 10 times a second."""
    out = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
        except OSError:
            continue
    return out


def _sample(pid: int) -> tuple[str, float, int] | None:
    """(executable name, CPU seconds, peak RSS kB) of a live process."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
        with open(f"/proc/{pid}/status") as f:
            hwm = next(int(line.split()[1]) for line in f if line.startswith("VmHWM"))
    except (OSError, StopIteration):
        return None
    exe = next((Path(a.decode()).name for a in argv[1:2] if a), Path(argv[0].decode()).name)
    if b"--nodes" in argv[:-1]:  # a loop_container: name it by its nodes
        exe += "[" + argv[argv.index(b"--nodes") + 1].decode() + "]"
    cpu = (int(fields[11]) + int(fields[12])) / TICK
    return exe, cpu, hwm


class Sampled:
    """What sample_run saw of one child process: its name, peak RSS and its CPU seconds
    over time (monotonic s, CPU s) every SAMPLE_S."""

    def __init__(self) -> None:
        self.exe = ""
        self.rss_peak_kb = 0
        self.series: list[tuple[float, float]] = []

    def cpu_at(self, t: float) -> float:
        """CPU seconds at monotonic time t, interpolated between samples (clamped)."""
        pts = self.series
        if t <= pts[0][0]:
            return pts[0][1]
        for (t0, c0), (t1, c1) in itertools.pairwise(pts):
            if t <= t1:
                return c0 + (c1 - c0) * (t - t0) / (t1 - t0) if t1 > t0 else c1
        return pts[-1][1]

    def figures(
        self, window: tuple[float, float] | None, cycles_per_s: float | None
    ) -> dict[str, float]:
        """CPU seconds and share over its life, peak RSS and, given the window in which the
        loop ran (monotonic s) and its rate, the CPU per control period within it (start-up,
        discovery and shutdown left out)."""
        first, (last, c_last) = self.series[0][0], self.series[-1]
        out = {
            "cpu_s": c_last,
            "cpu_pct": 100.0 * c_last / max(last - first, 1e-9),
            "rss_peak_mb": self.rss_peak_kb / 1024.0,
        }
        if window is not None and cycles_per_s:
            t0, t1 = max(window[0], first), min(window[1], last)
            if t1 - t0 > 4 * SAMPLE_S:
                cpu = self.cpu_at(t1) - self.cpu_at(t0)
                out["run_cpu_pct"] = 100.0 * cpu / (t1 - t0)
                out["cpu_us_per_cycle"] = 1e6 * cpu / ((t1 - t0) * cycles_per_s)
        return out


SAMPLE_S = 0.1


def run_sampled(
    argv: list[str], timeout: float
) -> tuple[subprocess.CompletedProcess, dict[str, dict[str, float]]]:
    """Run `argv`, sampling its child processes: per executable its CPU seconds, CPU share
    and peak RSS over its whole life (Sampled.figures; sample_run has the time series)."""
    proc, per, _wall = sample_run(argv, timeout)
    return proc, {exe: rec.figures(None, None) for exe, rec in per.items()}


def sample_run(
    argv: list[str], timeout: float
) -> tuple[subprocess.CompletedProcess, dict[str, Sampled], float]:
    """Run `argv`, sampling its child processes every SAMPLE_S: per executable the CPU
    seconds over time and the peak RSS. Also returns the wall time it took."""
    t_start = time.monotonic()
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=isolated_env()
    )
    seen: dict[int, Sampled] = {}
    end = t_start + timeout
    while proc.poll() is None and time.monotonic() < end:
        for pid in _children(proc.pid):
            s = _sample(pid)
            if s is None:
                continue
            rec = seen.setdefault(pid, Sampled())
            # The name from the latest sample: one taken between fork and exec shows the
            # runner's own argv (`-m`), which would hide that node under the wrong name.
            rec.exe, rec.rss_peak_kb = s[0], max(rec.rss_peak_kb, s[2])
            rec.series.append((time.monotonic(), s[1]))
        time.sleep(SAMPLE_S)
    if proc.poll() is None:
        # Out of time: SIGTERM first, so the runner stops its nodes and reports; then kill.
        proc.terminate()
        try:
            out, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
    else:
        out, err = proc.communicate()
    wall = time.monotonic() - t_start
    per = {rec.exe: rec for rec in seen.values()}
    return subprocess.CompletedProcess(argv, proc.returncode, out, err), per, wall


def msbs(*args: str) -> list[str]:
    return [sys.executable, "-m", "msbs_bringup.cli", *args]
