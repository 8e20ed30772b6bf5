"""2 kHz by default (issue 22, item 5): the process layout and scheduling `msbs run` picks
when not told, and the one line that says what it picked and why.

Real time: the loop composed in one process (`--compose all`, the balance in its own)
under the real-time settings where the machine permits them (`thread_priority` 80:
SCHED_FIFO; `cpu_dma_latency` 0: idle CPUs poll; docs/graph.md, "Real-time scheduling").
On this project's 2-vCPU machine that is the only layout measured to hold 2 kHz: 98.9-99.4
% of commands in their period against 23-35 % for the old default (one process per node,
normal scheduling), 63-95 % one process per node under the same settings and 97-98 % with
`--compose pairs` (BENCHMARKS.md, "Against the floor"); every extra process on the loop's
path is a hop whose receiving threads must be woken and scheduled within the 500 us
period. No machine has been measured on which separate processes hold it, so the loop is
composed whatever the CPU count, which the line states. With `--respawn` the layout is
`pairs`: a restartable process needs a process of its own apart from the plant's (in
`all` a crash of the controller takes the plant with it).

Lockstep keeps one process per node and normal scheduling: it is not paced by a clock,
its results are the same in every layout (tests/graph/test_compose.py), `make demo` and
the respawn tests rely on its processes, and under SCHED_FIFO it would take the machine
(a lockstep node takes the real-time settings only when given: docs/graph.md).

When the loop runs under SCHED_FIFO (priority P > SUPPORT_BELOW, chosen or given) the
loop's reliable readers in other processes, the recorder and the runner's own monitor,
run under SCHED_FIFO at P - SUPPORT_BELOW: at normal scheduling, ordinary load on the
machine starved them, the loop's writers then spent their time repairing what those
readers had missed, and the run collapsed (60 s default run with a bag beside three busy
processes: 1.6 % of commands in time, 100,656 messages lost from the bag; with both at
FIFO 70: 76 % in time, none lost).

An explicit `--compose` wins, and so does each of `thread_priority` and `cpu_dma_latency`
given with `--set`, one by one.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field

from msbs.runtime.realtime import CPU_DMA_LATENCY

__all__ = [
    "RT_LATENCY_US",
    "RT_PRIORITY",
    "SUPPORT_BELOW",
    "Choice",
    "choose",
    "cpu_count",
    "probe_fifo",
    "probe_latency",
]

# "Real time: what `msbs run` asks for" of docs/running.md and docs/graph.md, the values measured in
# BENCHMARKS.md (its "rt" rows and their floor).
RT_PRIORITY = 80
RT_LATENCY_US = 0
# The recorder and the runner run this much below a SCHED_FIFO loop (module docstring).
SUPPORT_BELOW = 10
SCHEDULING = ("thread_priority", "cpu_dma_latency")


@dataclass(frozen=True)
class Choice:
    """What a run uses: the layout, the scheduling parameters added to the user's --set
    (name -> value; empty: none added), the SCHED_FIFO priority of the recorder and the
    runner (0: normal scheduling), and the line saying what and why."""

    compose: str
    settings: dict[str, int] = field(default_factory=dict)
    line: str = ""
    support_priority: int = 0


def cpu_count() -> int:
    """The CPUs this process may run on (its affinity), as the nodes it starts will."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def probe_fifo(priority: int = RT_PRIORITY) -> str | None:
    """None if a thread of this process may take SCHED_FIFO at `priority` (tried on a
    short-lived thread of its own, so the runner's scheduling is left alone; the node
    processes it starts have the same rights), else why not."""
    why: list[str | None] = []

    def attempt() -> None:
        try:
            # pid 0 is the calling thread only (Linux): it ends right after.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            why.append(None)
        except (OSError, AttributeError) as exc:
            why.append(getattr(exc, "strerror", None) or str(exc))

    t = threading.Thread(target=attempt, name="msbs-fifo-probe")
    t.start()
    t.join()
    if why and why[0] is None:
        return None
    return (
        f"SCHED_FIFO {priority} refused ({why[0] if why else 'not tried'}; needs CAP_SYS_NICE "
        f"or an RLIMIT_RTPRIO of at least {priority})"
    )


def probe_latency(path: str = CPU_DMA_LATENCY) -> str | None:
    """None if this process may write `path` (the PM QoS request the nodes hold), else
    why not."""
    if os.access(path, os.W_OK):
        return None
    if not os.path.exists(path):
        return f"{path} does not exist"
    return f"{path} is not writable (needs root or a udev rule giving write access)"


def choose(
    *,
    lockstep: bool,
    respawn: bool,
    compose: str | None,
    given: Mapping[str, str],
    cpus: int,
    fifo_refused: str | None,
    latency_refused: str | None,
) -> Choice:
    """The layout and scheduling of a run (module docstring): `compose` is the user's
    --compose (None: not given), `given` the user's --set (name -> value text), `cpus`
    the CPUs available, `fifo_refused` and `latency_refused` why the machine refuses
    SCHED_FIFO and the cpu_dma_latency request (None: permitted)."""
    everything_given = bool(compose) and all(n in given for n in SCHEDULING)
    tail = "" if everything_given else "; --compose and --set override"
    if lockstep:
        return _lockstep_choice(compose, given, tail)
    settings, said = _real_time_settings(given, fifo_refused, latency_refused)
    layout, why = _real_time_layout(compose, respawn, cpus)
    if settings:
        why += "; the real-time settings are permitted here"
    try:
        priority = int(given.get("thread_priority", settings.get("thread_priority", 0)))
    except ValueError:
        priority = 0  # refused with its reason when the nodes' parameters are made
    support = priority - SUPPORT_BELOW if priority > SUPPORT_BELOW and not fifo_refused else 0
    if support:
        why += (
            f"; the recorder and the runner's monitor at SCHED_FIFO {support}, below the "
            "loop, so they keep up with it"
        )
    line = f"msbs run: real time, --compose {layout}, {', '.join(said)}: {why}{tail}"
    return Choice(layout, settings, line, support)


def _lockstep_choice(compose: str | None, given: Mapping[str, str], tail: str) -> Choice:
    """A lockstep run: one process per node unless --compose, scheduling only as given."""
    layout = compose or "none"
    sched = (
        "scheduling as given"
        if set(SCHEDULING) & set(given)
        else "normal scheduling (a lockstep node takes the real-time settings only when given)"
    )
    why = (
        "as given"
        if compose
        else "lockstep is not paced by a clock, its results are the same in every layout"
    )
    return Choice(layout, {}, f"msbs run: lockstep, --compose {layout}, {sched}: {why}{tail}")


def _real_time_settings(
    given: Mapping[str, str], fifo_refused: str | None, latency_refused: str | None
) -> tuple[dict[str, int], list[str]]:
    """The real-time settings a run takes where the user gave none and the machine
    permits them, and what is said of each."""
    settings: dict[str, int] = {}
    said: list[str] = []
    for name, value, refused in (
        ("thread_priority", RT_PRIORITY, fifo_refused),
        ("cpu_dma_latency", RT_LATENCY_US, latency_refused),
    ):
        if name in given:
            said.append(f"{name} as given")
        elif refused:
            said.append(f"no {name}: {refused}")
        else:
            settings[name] = value
            said.append(f"{name}={value}")
    return settings, said


def _real_time_layout(compose: str | None, respawn: bool, cpus: int) -> tuple[str, str]:
    """A real-time run's layout and why: as given, pairs with --respawn, else all."""
    if compose:
        return compose, "the layout as given"
    if respawn:
        return "pairs", (
            "--respawn: the control side in a process apart from the plant's, so it can "
            "restart (composed in one process, the loop holds 2 kHz best; pairs next, "
            "BENCHMARKS.md)"
        )
    return "all", (
        f"the loop in one process ({cpus} CPU{'s' if cpus != 1 else ''} here) under the "
        "real-time settings is the layout measured to hold 2 kHz (BENCHMARKS.md: "
        "98.9-99.4 % of commands in time; one process per node, normal scheduling, "
        "23-35 %)"
    )
