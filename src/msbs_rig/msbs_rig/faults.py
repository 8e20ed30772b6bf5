"""Fault injection of the rig emulator: what it does to the datagrams it sends or receives.

`FaultConfig` holds the settings (the same fields as the FAULT message of
docs/rig-protocol.md, "Fault injection": drop, duplicate, reorder, corrupt, truncate,
oversize, delay, silence; seeded, and the direction they apply to); `FaultInjector`
applies them to one direction's traffic; `TxQueue` holds what the injector of the
traffic a rig sends delays or holds back until it is due (both emulators' transmit
queue: emulator.RigEmulator, emulator_dof6.RigEmulator6). The same seed on the same
traffic gives the same faults, so a failing run can be repeated. No sockets, no clock of
its own: the emulator passes the time and sends what is handed back.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, fields

from msbs_rig import protocol as rp

__all__ = ["DIRECTIONS", "FAULT_MAX_AGE_NS", "FaultConfig", "FaultInjector", "TxQueue"]

# --fault-direction names -> the FAULT message's direction bits.
DIRECTIONS = {"tx": rp.DIR_TX, "rx": rp.DIR_RX, "both": rp.DIR_TX | rp.DIR_RX}
FAULT_MAX_AGE_NS = 10_000_000_000  # a FAULT stamped more than 10 s off the wall clock: refused


@dataclass(frozen=True)
class FaultConfig:
    """Fault-injection settings; the same fields as the FAULT message."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    truncate: float = 0.0
    oversize: float = 0.0
    delay_ms: float = 0.0
    silence_s: float = 0.0
    seed: int = 1
    direction: int = rp.DIR_TX

    def __post_init__(self) -> None:
        if not 0 <= self.seed <= rp.U32:
            raise ValueError(f"fault seed={self.seed!r} is out of range: allowed [0, 2^32 - 1]")
        try:
            rp.check(self.to_message())
        except rp.BadValue as e:
            raise ValueError(str(e).removeprefix("FAULT: ")) from None

    def to_message(self, seq: int = 0, stamp_ns: int = 0) -> rp.Fault:
        """These settings as a FAULT message (to send with `emulator_cli.send_fault`)."""
        return rp.Fault(
            self.drop,
            self.duplicate,
            self.reorder,
            self.corrupt,
            self.truncate,
            self.oversize,
            self.delay_ms,
            self.silence_s,
            self.seed,
            self.direction,
            seq,
            stamp_ns,
        )

    @classmethod
    def from_message(cls, m: rp.Fault) -> FaultConfig:
        """The settings a FAULT message carries (its seq and stamp left out)."""
        return cls(*m[:10])

    @property
    def active(self) -> bool:
        """True if any fault (the eight probabilities and durations) is set."""
        return any(getattr(self, f.name) for f in fields(self)[:8])

    def describe(self) -> str:
        """One line for the log: the faults set, the seed and the direction, or "none"."""
        if not self.active:
            return "none"
        on = [
            f"{f.name}={getattr(self, f.name):g}" for f in fields(self)[:8] if getattr(self, f.name)
        ]
        dirs = [k for k, v in DIRECTIONS.items() if v == self.direction]
        return " ".join(on) + f" seed={self.seed} ({dirs[0]})"


class FaultInjector:
    """Turns one outgoing (or incoming) datagram into zero or more (due_ns, bytes).

    The random draws come from `seed`, so the same traffic gets the same faults. A
    reordered datagram is held back and released right after the next one, or after
    MAX_HOLD_NS if no next one comes.
    """

    MAX_HOLD_NS = 10_000_000

    def __init__(self, cfg: FaultConfig, now_ns: int, silence_from_ns: int | None = None) -> None:
        self.faulted = 0
        self.flushed = 0  # reordered datagrams released late but not overtaken
        self.held: tuple[int, list[tuple[int, bytes]]] | None = None
        self.configure(cfg, now_ns, silence_from_ns)

    def configure(self, cfg: FaultConfig, now_ns: int, silence_from_ns: int | None = None) -> None:
        """New settings from `now_ns`, the random draws restarted from their seed; the
        silence starts at `silence_from_ns` (None: now)."""
        self.cfg = cfg
        self.rng = random.Random(cfg.seed)
        self.delay_ns = round(cfg.delay_ms * 1e6)
        start = now_ns if silence_from_ns is None else silence_from_ns
        self.silence_from = start
        self.silence_until = start + round(cfg.silence_s * 1e9)

    def silent(self, now_ns: int) -> bool:
        """True inside the configured silence: every datagram is dropped."""
        return self.silence_from <= now_ns < self.silence_until

    def process(self, data: bytes, now_ns: int) -> list[tuple[int, bytes]]:
        """The datagrams to deliver for `data` arriving at now_ns, each with its due time
        (ns): none (dropped, held back, silence), one (maybe altered) or two (duplicated,
        or with a held one released after it)."""
        cfg = self.cfg
        if self.silent(now_ns):
            self.faulted += 1
            return []
        r = self.rng.random
        if cfg.drop and r() < cfg.drop:
            self.faulted += 1
            return []
        altered = False
        if cfg.corrupt and r() < cfg.corrupt:
            buf = bytearray(data)
            for _ in range(self.rng.randint(1, 3)):
                buf[self.rng.randrange(len(buf))] ^= self.rng.randint(1, 255)
            data, altered = bytes(buf), True
        if cfg.truncate and r() < cfg.truncate:
            data, altered = data[: self.rng.randrange(len(data))], True
        if cfg.oversize and r() < cfg.oversize:
            data, altered = data + self.rng.randbytes(self.rng.randint(1, 64)), True
        copies = 1
        if cfg.duplicate and r() < cfg.duplicate:
            copies, altered = 2, True
        out = [(now_ns + self.delay_ns, data)] * copies
        if cfg.reorder and self.held is None and r() < cfg.reorder:
            self.held = (now_ns, out)
            self.faulted += 1
            return []
        if altered:
            self.faulted += 1
        if self.held is not None:
            out = out + [(now_ns + self.delay_ns, d) for _, d in self.held[1]]
            self.held = None
        return out

    def flush(self, now_ns: int) -> list[tuple[int, bytes]]:
        """Release a held datagram that waited MAX_HOLD_NS for a successor."""
        if self.held is not None and now_ns - self.held[0] >= self.MAX_HOLD_NS:
            out = [(now_ns + self.delay_ns, d) for _, d in self.held[1]]
            self.held = None
            self.flushed += 1
            return out
        return []


class TxQueue:
    """The datagrams a rig's send-side `faults` (a FaultInjector) delayed or held back,
    each sent when due: a heap of (due ns, order, datagram), `order` the push count, so
    datagrams due at the same time leave in the order they were queued.

    `push` queues one; `release(now)` first queues the reordered datagram the injector
    let go after waiting MAX_HOLD_NS (FaultInjector.flush), then hands back, due time
    first, every queued datagram due by `now`; `wake(now, deadline)` is when its owner
    must look again at the latest. What goes through the injector and what is sent at
    once is the owner's (its `_emit`)."""

    __slots__ = ("_heap", "_order", "faults", "flush_ns")

    def __init__(self, faults: FaultInjector, flush_ns: int) -> None:
        self.faults = faults
        self.flush_ns = flush_ns  # how soon to look again while the injector holds one back
        self._heap: list[tuple[int, int, bytes]] = []
        self._order = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, due_ns: int, data: bytes) -> None:
        """Queue `data` to be sent at `due_ns`."""
        self._order += 1
        heapq.heappush(self._heap, (due_ns, self._order, data))

    def release(self, now_ns: int) -> list[bytes]:
        """The datagrams due by `now_ns`, in due order (a held one let go queued first)."""
        for due, d in self.faults.flush(now_ns):
            self.push(due, d)
        heap = self._heap
        out = []
        while heap and heap[0][0] <= now_ns:
            out.append(heapq.heappop(heap)[2])
        return out

    def wake(self, now_ns: int, deadline_ns: int) -> int:
        """The earlier of `deadline_ns`, the next due time and, while the injector holds
        a datagram back, `now_ns` + flush_ns."""
        wake = min(deadline_ns, self._heap[0][0]) if self._heap else deadline_ns
        if self.faults.held is not None:
            wake = min(wake, now_ns + self.flush_ns)
        return wake
