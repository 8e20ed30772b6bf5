"""Shared by the bench scripts: the machine, per-process CPU/RSS sampling, JSON output."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
TICK = os.sysconf("SC_CLK_TCK")


def machine() -> dict[str, object]:
    return {"platform": platform.platform(), "python": platform.python_version(),
            "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M")}


def write(name: str, data: dict[str, object]) -> Path:
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    dds = {"dds": _DOMAIN.summary()} if _DOMAIN is not None else {}
    path.write_text(json.dumps({"machine": machine(), **dds, **data}, indent=2) + "\n")
    print(f"wrote {path}")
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
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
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


def run_sampled(argv: list[str], timeout: float) -> tuple[subprocess.CompletedProcess, dict]:
    """Run `argv`, sampling its child processes every 0.25 s: per executable the CPU
    seconds, peak RSS and lifetime (the last sample before each exits)."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=isolated_env())
    seen: dict[int, dict[str, object]] = {}
    end = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < end:
        for pid in _children(proc.pid):
            s = _sample(pid)
            if s is None:
                continue
            rec = seen.setdefault(pid, {"first": time.monotonic()})
            # The name from the latest sample: one taken between fork and exec shows the
            # runner's own argv (`-m`), which would hide that node under the wrong name.
            rec.update(exe=s[0], cpu_s=s[1], rss_peak_kb=s[2], last=time.monotonic())
        time.sleep(0.25)
    if proc.poll() is None:
        proc.kill()
    out, err = proc.communicate()
    per: dict[str, dict[str, float]] = {}
    for rec in seen.values():
        life = max(float(rec["last"]) - float(rec["first"]), 1e-9)  # type: ignore[arg-type]
        per[str(rec["exe"])] = {"cpu_s": float(rec["cpu_s"]),  # type: ignore[arg-type]
                                "cpu_pct": 100.0 * float(rec["cpu_s"]) / life,  # type: ignore[arg-type]
                                "rss_peak_mb": int(rec["rss_peak_kb"]) / 1024.0}  # type: ignore[call-overload]
    return subprocess.CompletedProcess(argv, proc.returncode, out, err), per


def msbs(*args: str) -> list[str]:
    return [sys.executable, "-m", "msbs_bringup.cli", *args]
