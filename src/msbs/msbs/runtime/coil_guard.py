"""The plant side's hold on the coil: command watchdog, e-stop latch and bound writer.

One pure core shared by `plant_sim` (msbs_plant.plant_node) and `hardware_bridge`
(msbs_rig.bridge_node), so the simulated plant and a rig behave alike: whatever the
graph sends, the voltage that reaches the coil over step k is `CoilGuard.voltage(k)`.
The rules (docs/graph.md, "Fault table"):

- **Bound writer.** Commands are taken from one writer only: the first controller that
  announces itself (the identity in every command's `header.frame_id`, `<node fqn>#<token>`,
  made once per controller process by `writer_identity`) whose node name is
  `command_publisher`. Any other writer (a second controller, a stray `ros2 topic pub`, a
  writer with no identity) is refused, counted and named, e-stopped or not. The bound
  writer is replaced only by a writer of the expected name once the bound one has been
  silent for `command_hold` (a restarted controller); that never clears a latch.
- **Nothing unseen goes uncounted.** A writer's commands that never reach the plant (sent
  before the plant's reader had matched it, or lost on the way) cannot be refused, but the
  transport numbers each writer's messages: `offer(..., seq=n)` counts the numbers skipped
  per writer (`unseen_by`), so a second writer's whole stream is accounted for as refused
  plus unseen, none of it applied.
- **Watchdog, degrade then land.** The command answering step k is fresh at step k. A
  command up to `command_hold` old is held (the zero-order hold bridges a late command:
  the step is counted `degraded`). Past that bound the safe policy starts: the held voltage
  ramps linearly to 0 V over `safe_ramp`, then the coil stays de-energised and the latch
  is set ("command watchdog"), so nothing drives the coil again until a re-arm at the plant.
- **Latch.** An e-stop (the plant's `~/estop`, the controller's own e-stop status, or the
  watchdog) gives 0 V at once and is kept until `rearm()`, which is refused while the
  bound controller is not answering, or reports a bad input (`release()` clears it
  without these checks, for the rig emulator, whose host checks before its REARM).

Why this safe policy for a magnetically suspended model: the suspension is open-loop
unstable, so no fixed voltage holds the rod for long (a held voltage lost it in 0.3-0.7 s
here); "the last voltage forever" drives it into a stop with the coil still energised. A
short hold rides out a late command without a jolt (a step to 0 V removes the whole
suspension force within one coil time constant, a 1.6-3.2 ms current step here, and is a
fault in itself). Beyond a bound the only state that stays safe without a controller is
the de-energised coil with the model resting on its support, the state a facility lands
its model in; the ramp takes the current down smoothly instead of chopping it, and the
latch keeps a controller that comes back (or a second one) from lifting the model
without an operator's re-arm.

No rclpy and no clock of its own: steps come from the caller (the plant's step counter),
and wall time (for the silence of a writer) as `now_ns` arguments, so the same core runs
in a simulated plant, a bridge thread or a test, and every decision is reproducible.

One coil or several: `CoilGuard(settings)` guards one voltage (a float: plant_sim, the
bridge); `CoilGuard(settings, np.zeros(10))` guards a vector of coil voltages (the 6-DOF
plant's ten coils) with the same rules, applied to the whole vector at once: a command is
the ten voltages of one step, held as one, ramped linearly to 0 V together (each coil's
voltage times the same factor) and latched to all zeros.
"""

from __future__ import annotations

import copy
import os
import secrets
from dataclasses import dataclass
from typing import Generic, TypeVar, cast, overload

import numpy as np
import numpy.typing as npt

from msbs.params import PLANT_PARAMS, ParamTable, Settings, spec

__all__ = [
    "ESTOP",
    "FRESH",
    "GUARD_PARAMS",
    "HELD",
    "IDLE",
    "RAMP",
    "CoilGuard",
    "GuardSettings",
    "writer_identity",
    "writer_node",
]

# What the coil gets at a step (CoilGuard.state).
IDLE = "idle"  # no command yet: 0 V (the plant has not been driven)
FRESH = "fresh"  # the command answering this step
HELD = "degraded"  # a late command, held within command_hold
RAMP = "ramp"  # the watchdog fired: ramping to 0 V
ESTOP = "estop"  # latched: 0 V until a re-arm

# What the guard holds: one coil's voltage, or a vector of coil voltages (module docstring).
Volts = TypeVar("Volts", float, npt.NDArray[np.float64])

# Same values as msbs_interfaces/CoilCommand STATUS_* (the core mirrors the message).
STATUS_STALE_INPUT = 1
STATUS_INVALID_INPUT = 2
STATUS_ESTOP = 3

# A re-arm needs the bound controller answering: a command from it within this long.
REARM_COMMAND_AGE_NS = 500_000_000

GUARD_PARAMS = ParamTable(
    (
        spec(
            "command_hold",
            "s",
            0.025,
            0.0,
            1.0,
            "plant side: a late command is held (counted degraded) while it is at most this "
            "old; past it the safe policy ramps the coil to 0 V and latches (real time)",
        ),
        spec(
            "safe_ramp",
            "s",
            0.05,
            0.0,
            10.0,
            "plant side: the watchdog's ramp of the held voltage to 0 V (0: straight to 0 V)",
        ),
        spec(
            "command_publisher",
            "",
            "/controller",
            None,
            None,
            "plant side: the node (fully qualified name) whose commands drive the coil; its "
            "first identity binds, any other writer is refused; '' = any named writer binds",
        ),
    )
)


@dataclass(frozen=True, slots=True)
class GuardSettings(Settings):
    """The guard's parameters (GUARD_PARAMS) and the control period [s]."""

    TABLE = GUARD_PARAMS + PLANT_PARAMS.subset(("control_period",))
    command_hold: float
    safe_ramp: float
    command_publisher: str
    control_period: float


def writer_identity(node_fqn: str) -> str:
    """A controller's identity for this process: `<node fqn>#<pid>-<random hex>`.

    A claim, not a proof (plain DDS authenticates nobody; SROS2 does): it tells two
    writers of the same name apart, and a restarted controller from the one it replaces.
    """
    return f"{node_fqn}#{os.getpid()}-{secrets.token_hex(4)}"


def writer_node(identity: str) -> str:
    """The node name an identity claims ('' for a writer with no identity)."""
    return identity.partition("#")[0] if "#" in identity else ""


class CoilGuard(Generic[Volts]):
    """The plant side's watchdog, latch and writer binding (module docstring).

    Call order per real-time step k: `offer(...)` for each command that arrived, then
    `voltage(k)` once. Lockstep: `offer` the command answering k, then `voltage(k)` (always
    fresh, so lockstep runs equal `msbs sim`). `off`: the coils' 0 V, whose type (a float,
    or an array of coil voltages) is the type of every voltage offered and given.
    """

    @overload
    def __init__(self: CoilGuard[float], settings: GuardSettings) -> None: ...
    @overload
    def __init__(
        self: CoilGuard[npt.NDArray[np.float64]],
        settings: GuardSettings,
        off: npt.NDArray[np.float64],
    ) -> None: ...
    def __init__(self, settings: GuardSettings, off: float | npt.NDArray[np.float64] = 0.0) -> None:
        self.configure(settings)
        self.off: Volts = cast(Volts, off)  # the overloads pair `off` with the guard's type
        self.bound = ""  # the bound writer's identity
        self.bound_rx_ns = 0  # wall clock of its last command
        self.u: Volts = self.off  # the last accepted command: voltage, the step it answers, status
        self.cmd_k = -1
        self.cmd_status = -1
        self.cmd_safe = False  # the last command taken was the controller's safe output
        self.estopped = False
        self.estop_reason = ""
        self.state = IDLE
        self._ramp_from: Volts = self.off
        self._ramp_k = 0  # first step of the ramp
        # Counters (the plant's diagnostics and the run's verdict).
        self.degraded_steps = 0
        self.safe_steps = 0  # steps under the safe policy: the ramp and the latch
        self.safe_output_steps = 0  # steps applying the controller's own safe output
        self.watchdog_trips = 0
        self.held_commands = 0  # from the bound writer while latched: not applied
        self.refused_commands = 0
        self.refused_by: dict[str, int] = {}
        self.rebinds = 0
        self.last_refusal = ""
        self.unseen_by: dict[str, int] = {}  # per writer: its messages never received
        self._last_seq: dict[str, int] = {}

    def configure(self, settings: GuardSettings) -> None:
        """New bounds (a run-time change of command_hold or safe_ramp), from the next step."""
        self.settings = settings
        dt = settings.control_period
        self.hold_steps = round(settings.command_hold / dt)
        self.ramp_steps = round(settings.safe_ramp / dt)

    def resync(self) -> None:
        """The step count starts afresh (a plant or rig restart): the last command's step
        no longer says how late it is, so the next command counts from new."""
        self.cmd_k = -1

    # ---------------------------------------------------------------- commands in
    def offer(
        self,
        writer: str,
        k: int,
        u: Volts,
        status: int,
        now_ns: int,
        safe_output: bool | None = None,
        seq: int | None = None,
    ) -> str:
        """A command from `writer` answering step `k` with `u` [V] (each coil's) and `status`;
        `safe_output`: it is the controller's safe output (None: it is when its status is
        a stale or invalid input). A held command answers an invalid sample with a
        voltage (the controller's input_hold): invalid status, no safe output. `seq`: the
        transport's sequence number of the message in its writer's stream (DDS's
        publication sequence number, from 1), if known: the numbers skipped are counted
        unseen for that writer.

        Returns "" when it is taken, else why it is refused (counted, with the writer).
        A command of the bound writer while latched is not refused but held (counted);
        its ESTOP status latches the plant ("the controller's e-stop").
        """
        if seq is not None:
            self._count_unseen(writer or "<no identity>", seq)
        why = self._admit(writer, now_ns)
        if why:
            self.refused_commands += 1
            name = writer or "<no identity>"
            self.refused_by[name] = self.refused_by.get(name, 0) + 1
            self.last_refusal = why
            return why
        self.bound_rx_ns = now_ns
        prev, self.cmd_status = self.cmd_status, status
        self.cmd_safe = (
            status in (STATUS_STALE_INPUT, STATUS_INVALID_INPUT)
            if safe_output is None
            else safe_output
        )
        if status == STATUS_ESTOP and prev != STATUS_ESTOP and not self.estopped:
            self.estop("the controller's e-stop")
        if self.estopped or self.state == RAMP:
            self.held_commands += 1
            return ""
        if k >= self.cmd_k:  # a late duplicate of an older step never replaces a newer one
            self.u, self.cmd_k = u, k
        return ""

    def _count_unseen(self, name: str, seq: int) -> None:
        last = self._last_seq.get(name, 0)
        if seq > last + 1:
            self.unseen_by[name] = self.unseen_by.get(name, 0) + seq - last - 1
        if seq > last:
            self._last_seq[name] = seq
        elif self.unseen_by.get(name, 0) > 0:
            self.unseen_by[name] -= 1  # a reordered message, counted skipped, came after all

    def _admit(self, writer: str, now_ns: int) -> str:
        """Empty if `writer` may drive the coil (binding it if none is bound), else why not."""
        expected = self.settings.command_publisher
        if not writer or "#" not in writer:
            return "a command with no writer identity (not from an msbs controller)"
        if writer == self.bound:
            return ""
        if expected and writer_node(writer) != expected:
            return f"a command from {writer_node(writer)}, not {expected}"
        silent_ns = now_ns - self.bound_rx_ns
        if not self.bound or silent_ns >= self.settings.command_hold * 1e9:
            if self.bound:
                self.rebinds += 1
            self.bound = writer
            return ""
        return f"a second writer ({writer}) while {self.bound} is bound"

    # ---------------------------------------------------------------- the coil
    def voltage(self, k: int) -> Volts:
        """The voltage [V] (each coil's) to apply over step k, and `state` set to what it is."""
        if self.estopped:
            self.state = ESTOP
            self.safe_steps += 1
            return self._zero()
        if self.state == RAMP:
            return self._ramp(k)
        if self.cmd_k < 0:
            self.state = IDLE
            return self._zero()
        age = k - self.cmd_k
        if age <= self.hold_steps:
            if self.cmd_safe:
                self.safe_output_steps += 1  # the controller itself says it cannot control
            if age <= 0:
                self.state = FRESH
            else:
                self.state = HELD
                self.degraded_steps += 1
            return self.u
        self.watchdog_trips += 1
        self.state = RAMP
        self._ramp_from, self._ramp_k = self.u, k
        return self._ramp(k)

    def _zero(self) -> Volts:
        # 0 V on every coil: a copy, so that a caller keeping it cannot change `off`.
        return copy.copy(self.off)

    def _ramp(self, k: int) -> Volts:
        self.safe_steps += 1
        left = 1.0 - (k - self._ramp_k + 1) / (self.ramp_steps + 1)
        if left <= 0.0:
            ms = (self.hold_steps + self.ramp_steps) * self.settings.control_period * 1e3
            self.estop(
                f"command watchdog: no command for {ms:g} ms after step {self.cmd_k} "
                f"(held {self.settings.command_hold * 1e3:g} ms, ramped to 0 V)"
            )
            self.state = ESTOP
            return self._zero()
        return self._ramp_from * left

    # ---------------------------------------------------------------- the latch
    def estop(self, reason: str) -> None:
        """Latch: 0 V from the next step until `rearm()`; the first reason is kept."""
        if not self.estopped:
            self.estopped = True
            self.estop_reason = reason

    def rearm_refusal(self, now_ns: int) -> str:
        """Why a re-arm is refused now ("" if allowed): the bound controller must be
        answering (a command within 0.5 s) and not report a stale or invalid input."""
        if not self.bound:
            return "no controller has sent a command yet: is it running?"
        age_ns = now_ns - self.bound_rx_ns
        if age_ns > REARM_COMMAND_AGE_NS:
            return f"no command from {self.bound} for {age_ns / 1e9:.1f} s: is it running?"
        if self.cmd_status in (STATUS_STALE_INPUT, STATUS_INVALID_INPUT):
            return f"{self.bound} reports stale or invalid input (safe output)"
        return ""

    def rearm(self, now_ns: int) -> str:
        """Clear the latch ("" on success, else why refused; the latch stays)."""
        if not self.estopped:
            return ""
        why = self.rearm_refusal(now_ns)
        if why:
            return why
        self.release()
        return ""

    def release(self) -> None:
        """Clear the latch without `rearm()`'s checks (nothing to do when not latched).

        For a plant side whose re-arm is decided elsewhere: the rig emulator clears it on
        the host's REARM (the host checks before it sends one, and a REARM arrives in a
        command, so its writer is answering). As after `rearm()`, commands held while
        latched are never applied: the next fresh one is.
        """
        if not self.estopped:
            return
        self.estopped = False
        self.estop_reason = ""
        # Commands held while latched are never applied: the next fresh one is.
        self.cmd_k = -1
        self.state = IDLE

    def _unseen_note(self, writer: str) -> str:
        n = self.unseen_by.get(writer, 0)
        return f", {n} more never received" if n else ""

    def fields(self) -> dict[str, object]:
        """The guard's counters and state, for the plant's /diagnostics."""
        return {
            "coil": self.state,
            "estopped": self.estopped,
            "estop_reason": self.estop_reason,
            "degraded_steps": self.degraded_steps,
            "safe_steps": self.safe_steps,
            "safe_output_steps": self.safe_output_steps,
            "watchdog_trips": self.watchdog_trips,
            "held_commands": self.held_commands,
            "refused_commands": self.refused_commands,
            "refused_writers": ", ".join(
                f"{w} ({n}{self._unseen_note(w)})" for w, n in sorted(self.refused_by.items())
            ),
            "refused_unseen": sum(self.unseen_by.get(w, 0) for w in self.refused_by),
            "unseen_commands": sum(self.unseen_by.values()),
            "bound_writer": self.bound,
            "rebinds": self.rebinds,
        }
