"""Real-time scheduling of a loop process (no rclpy): SCHED_FIFO for every thread, and
locked memory, as a 2 kHz rig needs and as ros2_control's controller_manager does
(`thread_priority`, `lock_memory`).

On a shared 2-core machine a woken loop thread otherwise waits behind other runnable
threads for milliseconds (Linux time slices), which is the p99 of the graph's hops; a
SCHED_FIFO thread preempts them at once. The kernel's RT throttling
(/proc/sys/kernel/sched_rt_runtime_us, 95 % by default) still leaves the rest of the
system its share if a loop thread ever spins.
"""

from __future__ import annotations

import ctypes
import os
import threading

PRIORITY_MAX = 99
_MCL_CURRENT = 1
_MCL_FUTURE = 2


def set_fifo_priority(priority: int, caller: int | None = None) -> str | None:
    """Put every thread of this process under SCHED_FIFO at `priority` (1..99), the
    calling thread at `caller` if given; threads started later inherit their creator's.
    Returns None, or why it could not (then nothing of the process's scheduling
    changed)."""
    for p in (priority, priority if caller is None else caller):
        if not 1 <= p <= PRIORITY_MAX:
            raise ValueError(f"thread priority {p} is outside 1..{PRIORITY_MAX}")
    me = threading.get_native_id()
    tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
    done: list[tuple[int, int, int]] = []  # tid, policy and priority it had before
    for tid in tids:
        try:
            before = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            wanted = caller if caller is not None and tid == me else priority
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(wanted))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            for t, policy, prio in done:  # all or nothing: back to what each thread had
                try:
                    os.sched_setscheduler(t, policy, os.sched_param(prio))
                except OSError:
                    pass
            top = max(priority, caller or 0)
            return (f"SCHED_FIFO priority {top} refused ({exc.strerror}); needs root, "
                    "CAP_SYS_NICE or an rtprio limit (ulimit -r)")
        done.append(before)
    return None


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page fault in the loop. Returns None, or
    why it could not."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return f"mlockall refused ({os.strerror(err)}); needs root or a memlock limit"
    return None


def scheduling() -> tuple[str, int]:
    """(policy name, priority) of the calling thread, for diagnostics."""
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "other", os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr",
             os.SCHED_BATCH: "batch", os.SCHED_IDLE: "idle"}
    return names.get(policy, str(policy)), os.sched_getparam(0).sched_priority
