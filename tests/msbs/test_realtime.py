"""Real-time scheduling of a loop process (msbs.runtime.realtime): SCHED_FIFO for every
thread or none, locked memory, the calling thread's policy, and the cpu_dma_latency
(PM QoS) request.

Every change of scheduling or memory locking that can really happen runs in a child
process: the pytest process keeps normal scheduling and unlocked memory.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import textwrap
import threading
from typing import Any

import pytest

from msbs.runtime import realtime

PRIORITY = 10


def run_child(code: str, timeout: float = 60.0) -> dict[str, Any]:
    """Run `code` in a fresh interpreter (same environment); it prints one JSON line."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


# A prologue for the children: a second thread that waits, and the policy of every thread.
_THREADS = """
import json, os, threading
from msbs.runtime import realtime

release = threading.Event()
worker = threading.Thread(target=release.wait, daemon=True)
worker.start()

def policies():
    out = {}
    for t in os.listdir("/proc/self/task"):
        tid = int(t)
        out[t] = [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]
    return out

def in_new_thread(fn):
    box = []
    t = threading.Thread(target=lambda: box.append(fn()))
    t.start()
    t.join()
    return box[0]
"""


# ------------------------------------------------------------------ set_fifo_priority


@pytest.mark.parametrize("priority", [0, -1, 100, 1000])
def test_set_fifo_priority_refuses_a_priority_outside_1_to_99(priority: int) -> None:
    before = os.sched_getscheduler(0)
    with pytest.raises(ValueError, match=rf"{priority}.*1\.\.99"):
        realtime.set_fifo_priority(priority)
    assert os.sched_getscheduler(0) == before  # nothing was tried


def test_set_fifo_priority_puts_every_thread_under_fifo_or_none() -> None:
    r = run_child(
        _THREADS
        + f"""
before = policies()
why = realtime.set_fifo_priority({PRIORITY})
after = policies()
later = in_new_thread(realtime.scheduling)  # a thread started afterwards
print(json.dumps({{"why": why, "before": before, "after": after, "later": later,
                  "main": realtime.scheduling()}}))
"""
    )
    before, after = r["before"], r["after"]
    assert len(after) >= 2  # the main thread and the worker at least
    assert all(p == [os.SCHED_OTHER, 0] for p in before.values()), before
    if r["why"] is None:  # root, CAP_SYS_NICE or an rtprio limit (this machine: root)
        assert all(p == [os.SCHED_FIFO, PRIORITY] for p in after.values()), after
        assert r["main"] == ["fifo", PRIORITY]
        assert r["later"] == ["fifo", PRIORITY]  # inherited by threads started later
    else:  # refused: said why, and not one thread changed
        assert "SCHED_FIFO" in r["why"] and str(PRIORITY) in r["why"]
        assert after == before
        assert r["main"] == ["other", 0] and r["later"] == ["other", 0]


def test_a_refusal_by_the_kernel_is_reported_and_changes_nothing() -> None:
    # An unprivileged user without an rtprio limit: what a laptop gives (also as root here).
    r = run_child(
        _THREADS
        + """
import resource
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))
if os.geteuid() == 0:  # root keeps CAP_SYS_NICE: become nobody (imports are done)
    os.setgroups([])
    os.setgid(65534)
    os.setuid(65534)
before = policies()
why = realtime.set_fifo_priority(10)
after = policies()
print(json.dumps({"why": why, "before": before, "after": after,
                  "lock": realtime.lock_memory(),
                  "vmlck": [l for l in open("/proc/self/status") if l.startswith("VmLck")]}))
"""
    )
    why = r["why"]
    assert why is not None and "SCHED_FIFO" in why and "refused" in why
    assert "priority 10" in why and "not permitted" in why.lower()
    assert r["after"] == r["before"]
    assert all(p == [os.SCHED_OTHER, 0] for p in r["after"].values())
    assert r["lock"] is not None and "mlockall refused" in r["lock"]
    assert r["vmlck"][0].split()[1] == "0"


def test_a_refusal_on_a_later_thread_rolls_the_earlier_ones_back() -> None:
    # The first thread really gets SCHED_FIFO (or is refused, if the machine refuses it),
    # the second one is refused: all or nothing, the first is back to SCHED_OTHER.
    r = run_child(
        _THREADS
        + f"""
import errno
real = os.sched_setscheduler
calls = []

def flaky(tid, policy, param):
    calls.append([tid, policy, param.sched_priority])
    if policy == os.SCHED_FIFO and len({{c[0] for c in calls}}) == 2:
        raise PermissionError(errno.EPERM, "Operation not permitted")
    return real(tid, policy, param)

tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
before = policies()
os.sched_setscheduler = flaky
why = realtime.set_fifo_priority({PRIORITY})
os.sched_setscheduler = real
print(json.dumps({{"why": why, "calls": calls, "tids": tids, "before": before,
                  "after": policies()}}))
"""
    )
    why, calls, tids = r["why"], r["calls"], r["tids"]
    assert why is not None and "SCHED_FIFO" in why and "Operation not permitted" in why
    assert r["after"] == r["before"]  # nothing of the process's scheduling changed
    assert all(p == [os.SCHED_OTHER, 0] for p in r["after"].values())
    fifo = [c for c in calls if c[1] == os.SCHED_FIFO]
    assert fifo[0] == [tids[0], os.SCHED_FIFO, PRIORITY]
    if len(fifo) == 2:  # the first one was granted: it alone is put back, once
        assert fifo[1] == [tids[1], os.SCHED_FIFO, PRIORITY]
        assert calls[2:] == [[tids[0], os.SCHED_OTHER, 0]]
    else:  # the machine refused the very first thread: nothing to undo
        assert calls == fifo


def test_a_thread_that_ends_meanwhile_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    # A fake kernel: the pytest process's own scheduling is never touched.
    release = threading.Event()
    worker = threading.Thread(target=release.wait, daemon=True)
    worker.start()
    try:
        tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
        gone = tids[1]
        state: dict[int, tuple[int, int]] = {}

        def fake(tid: int, policy: int, param: Any) -> None:
            if tid == gone:
                raise ProcessLookupError(errno.ESRCH, "No such process")
            state[tid] = (policy, param.sched_priority)

        monkeypatch.setattr(os, "sched_setscheduler", fake)
        monkeypatch.setattr(realtime, "_fifo_before", [])  # what release() would undo
        assert realtime.set_fifo_priority(42) is None
    finally:
        release.set()
        worker.join()
    assert gone not in state
    assert set(state) == set(tids) - {gone}
    assert all(v == (os.SCHED_FIFO, 42) for v in state.values())


def test_a_refusal_reports_why_and_restores_every_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    release = threading.Event()
    workers = [threading.Thread(target=release.wait, daemon=True) for _ in range(3)]
    for w in workers:
        w.start()
    try:
        tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
        assert len(tids) >= 4
        refused = tids[2]
        state = {t: (os.SCHED_OTHER, 0) for t in tids}

        def fake(tid: int, policy: int, param: Any) -> None:
            if tid == refused and policy == os.SCHED_FIFO:
                raise PermissionError(errno.EPERM, "Operation not permitted")
            state[tid] = (policy, param.sched_priority)

        monkeypatch.setattr(os, "sched_setscheduler", fake)
        why = realtime.set_fifo_priority(99)
    finally:
        release.set()
        for w in workers:
            w.join()
    assert why is not None
    assert "SCHED_FIFO priority 99 refused (Operation not permitted;" in why
    assert "CAP_SYS_NICE" in why and "RLIMIT_RTPRIO of at least 99" in why and "ulimit -r" in why
    assert all(v == (os.SCHED_OTHER, 0) for v in state.values()), state


# ------------------------------------------------------------ lock_memory, scheduling


def test_lock_memory_locks_or_says_why() -> None:
    r = run_child("""
import json
from msbs.runtime import realtime
why = realtime.lock_memory()
vmlck = next(l for l in open("/proc/self/status") if l.startswith("VmLck"))
print(json.dumps({"why": why, "vmlck_kb": int(vmlck.split()[1])}))
""")
    if r["why"] is None:
        assert r["vmlck_kb"] > 0  # the process's pages are locked
    else:
        assert "mlockall refused" in r["why"] and r["vmlck_kb"] == 0


def test_scheduling_names_the_calling_thread_s_policy() -> None:
    assert realtime.scheduling() == ("other", 0)  # pytest keeps normal scheduling
    r = run_child("""
import json, os
from msbs.runtime import realtime
out = {}
os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
out["batch"] = realtime.scheduling()
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
out["idle"] = realtime.scheduling()
print(json.dumps(out))
""")
    assert r == {"batch": ["batch", 0], "idle": ["idle", 0]}


# ----------------------------------------------------------- cpu_dma_latency (PM QoS)


def test_hold_cpu_latency_writes_the_request_and_keeps_it_open(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    import struct

    monkeypatch.setattr(realtime, "_latency_fd", None)
    path = tmp_path / "cpu_dma_latency"
    path.write_bytes(b"")
    assert realtime.hold_cpu_latency(0, str(path)) is None
    first = realtime._latency_fd
    assert first is not None and os.fstat(first).st_size == 4
    assert struct.unpack("i", path.read_bytes()) == (0,)
    # A second request replaces the first: the old descriptor is closed, the new one held.
    assert realtime.hold_cpu_latency(25, str(path)) is None
    assert realtime._latency_fd not in (None, first)
    with pytest.raises(OSError):
        os.fstat(first)
    assert struct.unpack("i", path.read_bytes()[:4]) == (25,)
    os.close(realtime._latency_fd)  # type: ignore[arg-type]


def test_hold_cpu_latency_refusal_and_bad_value(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(realtime, "_latency_fd", None)
    missing = tmp_path / "no" / "cpu_dma_latency"
    why = realtime.hold_cpu_latency(0, str(missing))
    assert why is not None and str(missing) in why and "unchanged" in why
    assert realtime._latency_fd is None
    with pytest.raises(ValueError, match="-1"):
        realtime.hold_cpu_latency(-1)
