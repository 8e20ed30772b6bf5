"""The simulated plant side's command intake: one part for plant_sim and the 6-DOF plant.

Around the plant side's `msbs.runtime.coil_guard.CoilGuard` (docs/graph.md, "Fault
table"; one coil or the ten of the 6-DOF rod, docs/model-6dof.md Section 17) it does what
both plant nodes do with a command and with the latch:

- `offer`: a command's voltage (each coil's) to the guard with its writer identity
  (header.frame_id) and, when known, its DDS publication sequence number (the guard counts
  the numbers skipped as unseen); a non-finite voltage is replaced by 0 V first (each
  non-finite one of the ten), counted in `bad_commands` and noted; a refusal is noted once
  per writer, the bound writer once per binding;
- `drain` (real time, once per tick): every command a polled input holds since the last
  tick offered in arrival order (a second writer's newest must not hide the bound
  controller's), each of the bound writer's answering one of the last steps timed into
  the loop latency (the step's publication -> the command's reception); no allocation of
  its own, nothing logged per cycle;
- `voltage`: the guard's voltage for step k (the watchdog may latch there);
- every change of the latch is noted and published on the safety topic (SafetyOutlet,
  TRANSIENT_LOCAL), and `publish` repeats it (the 1 Hz report calls it);
- the `~/estop` and `~/rearm` services (std_srvs/Trigger): latch at once; re-arm only as
  `CoilGuard.rearm` allows (the bound controller answering with valid input).

The hardware bridge keeps its own: its latch is the rig link's (msbs_rig.bridge_node).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from operator import attrgetter
from typing import Any, Generic, cast

import numpy as np
from std_srvs.srv import Trigger

from msbs.runtime.coil_guard import CoilGuard, Volts
from msbs.runtime.timing import Latency
from msbs_graph.endpoints import Polled
from msbs_graph.loop_node import ERROR, WARN, LoopNode
from msbs_graph.safety import SAFETY, SafetyOutlet

__all__ = ["CoilIntake"]


class CoilIntake(Generic[Volts]):
    """`node`'s command intake around `guard` (module docstring). `step()`: the plant's
    current step (for the notes); `stamp()`: its (sec, nanosec) for the safety message;
    `topic`: the safety topic (SAFETY; the 6-DOF plant's SIXDOF_SAFETY); `voltage_of`:
    a command record's voltage (each coil's), for `drain` (default: its `voltage`
    field, the one-coil CoilCommand's). The services are created and the latch's first
    state published here."""

    def __init__(
        self,
        node: LoopNode,
        guard: CoilGuard[Volts],
        step: Callable[[], int],
        stamp: Callable[[], tuple[int, int]],
        topic: str = SAFETY,
        voltage_of: Callable[[Any], Volts] = attrgetter("voltage"),
    ) -> None:
        self.node = node
        self.guard: CoilGuard[Volts] = guard
        self.step = step
        self.stamp = stamp
        self.voltage_of: Callable[[Any], Volts] = voltage_of
        # The one word the notes of one coil and of several differ in.
        self.coil = "coils" if isinstance(guard.off, np.ndarray) else "coil"
        self.safety = SafetyOutlet(node, topic=topic)
        self.bad_commands = 0  # commands with a non-finite voltage (0 V applied instead)
        self._bound: str | None = None  # the bound writer last noted
        self.estop_srv = node.create_service(Trigger, "~/estop", self.on_estop)
        self.rearm_srv = node.create_service(Trigger, "~/rearm", self.on_rearm)
        self.publish()

    # ---------------------------------------------------------------- commands in
    def offer(self, msg: Any, u: Volts, seq: int | None = None) -> bool:
        """Offer command `msg` (a wire record: frame_id, sample_index, status,
        safe_output) with voltage `u` to the guard (`seq`: its DDS publication sequence
        number, if known); True if it came from the bound writer."""
        u = self._finite(u, msg.sample_index)
        guard = self.guard
        was = guard.estopped
        why = guard.offer(
            msg.frame_id,
            msg.sample_index,
            u,
            msg.status,
            time.monotonic_ns(),
            msg.safe_output,
            seq,
        )
        if guard.estopped != was:
            self.latched()  # the controller's own e-stop
        if why:
            self.node.note(
                "refused",
                msg.frame_id,
                f"refused a command for step {msg.sample_index}: {why}; "
                f"it never reaches the {self.coil}",
                ERROR,
            )  # logged once per writer
            return False
        if guard.bound != self._bound:  # the note's text is built once per binding only
            self._bound = guard.bound
            self.node.note("bound", guard.bound, f"only {guard.bound} drives the {self.coil}")
        return True

    def drain(self, polled: Polled, k: int, sent_ns: Sequence[int], latency: Latency) -> bool:
        """Real time, at the tick of step `k`: offer every command `polled` holds, oldest
        first, with its DDS sequence number; for each of the bound writer's that answers
        one of the last len(`sent_ns`) steps, add (its reception - its step's publication)
        to `latency` (`sent_ns[j % len(sent_ns)]`: when step j was published, ns, the
        clock of `Polled.received_ns`). True if the command answering step k has arrived
        (else the tick is late: the guard holds the last one or ramps).

        The 2 kHz path: nothing allocated here beyond what `offer` does, nothing logged
        (the notes say a change once)."""
        voltage_of = self.voltage_of
        ring = len(sent_ns)
        while (m := polled.take()) is not None:
            if self.offer(m, voltage_of(m), polled.received_seq):
                j = m.sample_index
                if 0 <= k - j < ring:
                    latency.add(polled.received_ns - sent_ns[j % ring])
        return self.guard.cmd_k == k

    def _finite(self, u: Volts, k: int) -> Volts:
        """`u` with 0 V for each non-finite voltage (counted and noted)."""
        if isinstance(u, np.ndarray):
            # One sum: the cheap test of ten values (of floats: ndarray.sum costs 1.7 us,
            # this 0.4).
            if math.isfinite(sum(u.tolist())):
                return u
            fixed = cast(Volts, np.where(np.isfinite(u), u, 0.0))
        elif math.isfinite(u):
            return u
        else:
            fixed = self.guard.off  # 0 V (a float: immutable)
        self.bad_commands += 1
        self.node.note(
            "bad_command",
            True,
            f"non-finite coil voltage commanded at step {k}: 0 V in place of each non-finite value",
            WARN,
        )
        return fixed

    # ---------------------------------------------------------------- the coil
    def voltage(self, k: int) -> Volts:
        """The guard's voltage for step k (what reaches the coil); a latch it sets (the
        watchdog) is noted and published."""
        guard = self.guard
        was = guard.estopped
        u = guard.voltage(k)
        if guard.estopped != was:
            self.latched()
        return u

    # ---------------------------------------------------------------- the latch
    def latched(self) -> None:
        """The guard latched (or cleared): say so and publish it on the safety topic."""
        g = self.guard
        k = self.step()
        if g.estopped:
            self.node.note(
                "estop",
                "latched",
                f"e-stop latched at step {k} ({g.estop_reason}): 0 V on the {self.coil} "
                "until /plant/rearm",
                ERROR,
            )
        else:
            self.node.note("estop", "clear", f"re-armed at step {k}: commands pass again")
        self.publish()

    def publish(self) -> None:
        """The latch on the safety topic if it changed or its repeat is due."""
        self.safety.update(self.guard.estopped, self.guard.estop_reason, self.stamp())

    def on_estop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """`~/estop`: latch now (the first reason is kept)."""
        was = self.guard.estopped
        self.guard.estop("~/estop service")
        if not was:
            self.latched()
        response.success = True
        response.message = (
            f"e-stop latched ({self.guard.estop_reason}): 0 V on the {self.coil} until ~/rearm"
        )
        return response

    def on_rearm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """`~/rearm`: clear the latch if the guard allows it (else say why, still latched)."""
        if not self.guard.estopped:
            response.success = True
            response.message = "not e-stopped; nothing to re-arm"
            return response
        reason = self.guard.estop_reason
        why = self.guard.rearm(time.monotonic_ns())
        response.success = not why
        if why:
            response.message = f"re-arm refused: {why}; still e-stopped ({reason})"
            self.node.note("rearm_refused", why, response.message, WARN)
        else:
            response.message = f"re-armed (was: {reason}): the next command drives the {self.coil}"
            self.latched()
        return response
