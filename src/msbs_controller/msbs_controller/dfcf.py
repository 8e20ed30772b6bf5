"""Disturbance force compensation (paper Section 5, Eq. 25) and the safe output.

Modes: `none` (the PID baseline), `voltage` (the paper: u = u_PID - k_m f_d_hat, k_m in
V/N, applied along the coil pair's force direction so the sign holds for either current
convention), `current` (i_ref += k_m' f_d_hat / g(y): cancels f_d through the current
loop, with k_m' = 1 meaning full cancellation whatever the coil gain).

The controller never lets a bad sample reach the integrator: a non-finite position, a
position outside the coil gap, an invalid current, a stale input or a latched e-stop all
give the safe output (0 V, flagged) and freeze the loop state.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass

from msbs_controller.double_loop import DoubleLoop

# Same values as msbs_interfaces/CoilCommand STATUS_* (the message mirrors the core).
STATUS_OK = 0
STATUS_STALE_INPUT = 1
STATUS_INVALID_INPUT = 2
STATUS_ESTOP = 3
MODES = {"none": 0, "voltage": 1, "current": 2}  # CoilCommand MODE_*


@dataclass(slots=True)
class Command:
    voltage: float = 0.0
    current_reference: float = 0.0
    compensation: float = 0.0
    saturated: bool = False
    safe_output: bool = True
    status: int = STATUS_OK


class Excitation:
    """The identification signal added to u (msbs identify): PRBS or chirp, off by default.

    A function of the controller's own cycle count, so a run is reproducible."""

    def __init__(self, p: Mapping[str, object]) -> None:
        self.kind = str(p["excitation"])
        self.amp = float(p["excitation_amplitude"])  # type: ignore[arg-type]
        self.dt = float(p["control_period"])  # type: ignore[arg-type]
        self.hold = max(int(round(float(p["excitation_hold"]) / self.dt)), 1)  # type: ignore[arg-type]
        self.f1 = float(p["excitation_f1"])  # type: ignore[arg-type]
        self.sweep = float(p["excitation_sweep"])  # type: ignore[arg-type]
        self.rng = random.Random(int(p["excitation_seed"]))  # type: ignore[call-overload]
        self.k = 0
        self.level = 0.0

    def next(self) -> float:
        k = self.k
        self.k += 1
        if self.kind == "prbs":
            if k % self.hold == 0:
                self.level = self.amp if self.rng.random() < 0.5 else -self.amp
            return self.level
        if self.kind == "chirp":  # exponential sweep f0 -> f1 over `sweep` seconds
            f0 = 0.1
            t = (k * self.dt) % self.sweep
            rate = math.log(self.f1 / f0) / self.sweep
            return self.amp * math.sin(2.0 * math.pi * f0 * (math.exp(rate * t) - 1.0) / rate)
        return 0.0


class DfcfController:
    def __init__(self, p: Mapping[str, object]) -> None:
        self.loop = DoubleLoop(p)
        self.x_hi = self.loop.law.d
        self.cmd = Command()
        self.estopped = False
        self._was_safe = True
        self.configure(p)

    def configure(self, p: Mapping[str, object]) -> None:
        self.loop.configure(p)
        self.mode = str(p["compensation"])
        self.k_m = float(p["k_m"])  # type: ignore[arg-type]
        self.k_mc = float(p["k_m_current"])  # type: ignore[arg-type]
        self.excitation = Excitation(p) if p["excitation"] != "none" else None

    def estop(self) -> None:
        self.estopped = True

    def rearm(self) -> None:
        self.estopped = False

    def safe(self, status: int) -> Command:
        """Hold 0 V with the reason flagged; the loop state stays frozen."""
        c = self.cmd
        c.voltage = 0.0
        c.current_reference = 0.0
        c.compensation = 0.0
        c.saturated = False
        c.safe_output = True
        c.status = status
        self._was_safe = True
        return c

    def update(self, y: float, y_valid: bool, current: float, i_valid: bool,
               f_hat: float = 0.0) -> Command:
        if self.estopped:
            return self.safe(STATUS_ESTOP)
        if not (y_valid and i_valid and 0.0 < y < self.x_hi and math.isfinite(current)):
            return self.safe(STATUS_INVALID_INPUT)  # NaN fails the range test too
        loop = self.loop
        if self._was_safe:
            loop.restart()
            self._was_safe = False
        if not math.isfinite(f_hat):
            f_hat = 0.0
        comp = 0.0
        ex = self.excitation.next() if self.excitation is not None else 0.0
        if self.mode == "voltage":
            comp = loop.sign * self.k_m * f_hat
            u = loop.update(y, current, u_extra=comp + ex)
        elif self.mode == "current":
            g = loop.law.gain(y)
            comp = self.k_mc * f_hat / g
            u = loop.update(y, current, i_extra=comp, u_extra=ex)
        else:
            u = loop.update(y, current, u_extra=ex)
        c = self.cmd
        c.voltage = u
        c.current_reference = loop.i_ref
        c.compensation = comp
        c.saturated = loop.saturated
        c.safe_output = False
        c.status = STATUS_OK
        return c
