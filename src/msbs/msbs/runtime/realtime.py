"""Real-time set-up of a loop process (no rclpy): SCHED_FIFO for every thread and locked
memory, as a 2 kHz rig needs and as ros2_control's controller_manager does
(`thread_priority`, `lock_memory`), and the CPUs' idle latency (`cpu_dma_latency`).

On a shared 2-core machine a woken loop thread otherwise waits behind other runnable
threads for milliseconds (Linux time slices), which is the p99 of the graph's hops; a
SCHED_FIFO thread preempts them at once. The kernel's RT throttling
(/proc/sys/kernel/sched_rt_runtime_us, 95 % by default) still leaves the rest of the
system its share if a loop thread ever spins.

Everything taken here is given back by `release()` (the spin loop's exit: a normal stop,
SIGINT/SIGTERM or an exception), and by the kernel when the process dies any other way:
scheduling and locked memory belong to the process's threads, and the PM QoS request
lives exactly as long as the file descriptor that made it (Linux,
Documentation/power/pm_qos_interface.rst: "the request is removed when the file
descriptor is closed"), which the kernel closes at any exit, SIGKILL and crashes too.
"""

from __future__ import annotations

import ctypes
import os
import struct

PRIORITY_MAX = 99
_MCL_CURRENT = 1
_MCL_FUTURE = 2
# What set_fifo_priority changed (tid, policy and priority before), for release().
_fifo_before: list[tuple[int, int, int]] = []
_memory_locked = False


def set_fifo_priority(priority: int) -> str | None:
    """Put every thread of this process under SCHED_FIFO at `priority` (1..99); threads
    they start later inherit it. Returns None, or why it could not (then nothing of the
    process's scheduling changed)."""
    if not 1 <= priority <= PRIORITY_MAX:
        raise ValueError(f"thread priority {priority} is outside 1..{PRIORITY_MAX}")
    tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
    done: list[tuple[int, int, int]] = []  # tid, policy and priority it had before
    for tid in tids:
        try:
            before = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            for t, policy, prio in done:  # all or nothing: back to what each thread had
                try:
                    os.sched_setscheduler(t, policy, os.sched_param(prio))
                except OSError:
                    pass
            return (
                f"SCHED_FIFO priority {priority} refused ({exc.strerror}; needs "
                f"CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {priority}: ulimit -r, "
                "rtprio in /etc/security/limits.conf)"
            )
        done.append(before)
    _fifo_before[:] = done
    return None


CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
_latency_fd: int | None = None  # the PM QoS request holds while this stays open


def hold_cpu_latency(us: int, path: str | None = None) -> str | None:
    """Ask the kernel (PM QoS) to keep every CPU's idle-state exit latency at or below
    `us` microseconds for as long as this process runs, as cyclictest and tuned's
    latency-performance profile do; 0 makes idle CPUs poll instead of halting. On this
    project's 2-vCPU VM that took an empty SCHED_FIFO 2 kHz loop's wake-up p99 from 128
    to 35 us. Returns None, or why it could not."""
    global _latency_fd
    if us < 0:
        raise ValueError(f"cpu_dma_latency {us} us is negative")
    path = path if path is not None else CPU_DMA_LATENCY
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        return (
            f"{path} cannot be opened ({exc.strerror}; needs write access to it: root, "
            "or a udev rule giving the user's group write): CPU idle states unchanged"
        )
    try:
        os.write(fd, struct.pack("i", us))
    except OSError as exc:
        os.close(fd)
        return f"{path} refused {us} us ({exc.strerror}): CPU idle states unchanged"
    if _latency_fd is not None:
        os.close(_latency_fd)  # the newer request replaces this process's older one
    _latency_fd = fd
    return None


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page fault in the loop. Returns None, or
    why it could not."""
    global _memory_locked
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return (
            f"mlockall refused ({os.strerror(err)}; needs CAP_IPC_LOCK or an "
            "RLIMIT_MEMLOCK as large as the process: ulimit -l)"
        )
    _memory_locked = True
    return None


def release() -> list[str]:
    """Give back what this process took: close the PM QoS request (the CPUs' idle states
    are the system's again at once), put the threads that set_fifo_priority changed back
    to the policy they had, unlock memory. Returns what was released (for a log line);
    safe to call when nothing was taken, and twice."""
    global _latency_fd, _memory_locked
    done: list[str] = []
    if _latency_fd is not None:
        os.close(_latency_fd)
        _latency_fd = None
        done.append("cpu_dma_latency")
    if _fifo_before:
        # The threads it changed get what they had; threads started since inherited
        # SCHED_FIFO and go back to normal scheduling.
        before = {tid: (policy, prio) for tid, policy, prio in _fifo_before}
        for tid in (int(t) for t in os.listdir("/proc/self/task")):
            try:
                if os.sched_getscheduler(tid) == os.SCHED_FIFO:
                    policy, prio = before.get(tid, (os.SCHED_OTHER, 0))
                    os.sched_setscheduler(tid, policy, os.sched_param(prio))
            except OSError:
                pass  # the thread ended meanwhile: nothing to give back
        _fifo_before.clear()
        done.append("SCHED_FIFO")
    if _memory_locked:
        ctypes.CDLL("libc.so.6", use_errno=True).munlockall()
        _memory_locked = False
        done.append("locked memory")
    return done


def scheduling() -> tuple[str, int]:
    """(policy name, priority) of the calling thread, for diagnostics."""
    policy = os.sched_getscheduler(0)
    names = {
        os.SCHED_OTHER: "other",
        os.SCHED_FIFO: "fifo",
        os.SCHED_RR: "rr",
        os.SCHED_BATCH: "batch",
        os.SCHED_IDLE: "idle",
    }
    return names.get(policy, str(policy)), os.sched_getparam(0).sched_priority
