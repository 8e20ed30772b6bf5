"""Disturbance force compensation (paper Section 5, Eq. 25) and the safe output.

Modes: `none` (the PID baseline), `voltage` (the paper: u = u_PID - k_m f_d_hat, k_m in
V/N, applied along the coil pair's force direction so the sign holds for either current
convention), `current` (i_ref += k_m' f_d_hat / g(y): cancels f_d through the current
loop, with k_m' = 1 meaning full cancellation whatever the coil gain).

The controller never lets a bad sample reach the integrator: a non-finite position, a
position outside the coil gap (0, d) (msbs.plant.force.ForceLaw.in_gap, the estimator's
test too) or an invalid current freezes the loop state. Such a sample is answered with
the last command, held (``Command.degraded``, counted as ``held_samples``) for at most
``input_hold``; past that, like a stale input or a latched e-stop, with the safe output
(0 V, flagged). A held voltage for a few periods is what the plant side does with a late
command (msbs.runtime.coil_guard): a step to 0 V is a jolt to a suspended model, and one
dropout gave one (issue 22, "degrade, do not chop").

Nor does it apply a compensation it cannot believe (issue 22): a non-finite estimate, or
a compensation term beyond `compensation_limit` [V] (voltage mode) or
`compensation_current_limit` [A] (current mode), is refused: that cycle runs as the PID
baseline (compensation 0), with ``Command.compensation_refused`` set and the refusal
counted in ``DfcfController.counts``. Refusing rather than clamping: a clamped garbage
estimate is still garbage at full scale (a 1e6 N estimate clamped pinned the output at
-110 V for 55-114 steps), while the PID alone is the paper's stable baseline.

The cores, used like python-control (README, "Use the cores without ROS"): each is built
from a typed, frozen value object made from the parameter tables (`Gains`,
`ControllerSettings` here, `EstimatorSettings`, `PlantSettings`, `PlantModel`, ...:
``X.from_table(preset, overrides)`` or ``X.from_values(values)``), and

    one argument order for every update: the signals first, in the order they flow
    through the loop (position y [m], coil current I [A], then the block's further
    input, the controller's disturbance estimate f_hat [N]), the validity flags last, in
    the same order (y_valid, i_valid; True by default).

So ``DfcfController.update(y, current, f_hat, y_valid, i_valid)``,
``Estimator.update(y, current, y_valid, i_valid)`` (the oracle's too),
``DoubleLoop.update(y, current)``, and the plant, which has no flags,
``Plant.step(u, f_d)`` (voltage, then disturbance); sensors return ``(value, valid)``.
The linearised loop of all three is msbs.loop.stability.ClosedLoop.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import ClassVar, Final

from msbs.control.double_loop import DoubleLoop, Gains
from msbs.control.params import CONTROLLER_PARAMS
from msbs.params import ParamTable, Settings
from msbs.plant.force import ForceLaw, PlantModel

# Same values as msbs_interfaces/CoilCommand STATUS_* (the message mirrors the core).
STATUS_OK = 0
STATUS_STALE_INPUT = 1
STATUS_INVALID_INPUT = 2
STATUS_ESTOP = 3
MODES = {"none": 0, "voltage": 1, "current": 2}  # CoilCommand MODE_*
# DfcfController.counts: what the controller refused, by kind (monotonic per instance).
OUT_OF_RANGE: Final = "out_of_range_positions"  # finite, valid-flagged, outside (0, d)
COMPENSATION_REFUSED: Final = "compensation_refusals"  # beyond its bound, or non-finite
HELD: Final = "held_samples"  # invalid samples answered with the held command (input_hold)


@dataclass(slots=True)
class Command:
    """One control step's output: the coil voltage [V] and what went into it.

    ``current_reference`` [A] is i_ref, ``compensation`` the added term (V in voltage
    mode, A in current mode: 0 when refused), ``status`` one of STATUS_*;
    ``safe_output`` marks the safe 0 V; ``compensation_refused`` that this step's
    compensation was refused (non-finite estimate, or beyond its bound; the term asked
    is ``DfcfController.refused``). The controller reuses one Command: copy it to keep a
    step's values. ``degraded``: an invalid sample answered with the last command, held
    (``status`` says why: STATUS_INVALID_INPUT)."""

    voltage: float = 0.0
    current_reference: float = 0.0
    compensation: float = 0.0
    saturated: bool = False
    safe_output: bool = True
    status: int = STATUS_OK
    compensation_refused: bool = False
    degraded: bool = False


@dataclass(frozen=True, slots=True)
class ExcitationSettings(Settings):
    """The identification signal's kind (none, prbs, chirp) and shape (CONTROLLER_PARAMS)."""

    TABLE: ClassVar[ParamTable] = CONTROLLER_PARAMS
    excitation: str
    excitation_amplitude: float
    excitation_hold: float
    excitation_f1: float
    excitation_sweep: float
    excitation_seed: int


@dataclass(frozen=True, slots=True)
class ControllerSettings(Settings):
    """Everything a DfcfController is built from (CONTROLLER_PARAMS: units, defaults and
    ranges there): the double loop's `gains`, the compensation mode (none, voltage: Eq.
    25 with ``k_m`` [V/N], current: ``k_m_current``) and its bounds
    (``compensation_limit`` [V], ``compensation_current_limit`` [A]), the identification
    signal, the control period and the plant model the controller carries.

    ``ControllerSettings.from_table("paper-sim", {"compensation": "voltage", "k_m": 90})``
    """

    TABLE: ClassVar[ParamTable] = CONTROLLER_PARAMS
    gains: Gains
    compensation: str
    k_m: float
    k_m_current: float
    compensation_limit: float
    compensation_current_limit: float
    input_hold: float
    identification: ExcitationSettings
    control_period: float
    model: PlantModel


class Excitation:
    """The identification signal added to u (msbs identify): PRBS or chirp, off by default.

    A function of the controller's own cycle count, so a run is reproducible."""

    def __init__(self, settings: ExcitationSettings, dt: float) -> None:
        self.kind = settings.excitation
        self.amp = settings.excitation_amplitude
        self.dt = dt
        self.hold = max(round(settings.excitation_hold / self.dt), 1)
        self.f1 = settings.excitation_f1
        self.sweep = settings.excitation_sweep
        self.rng = random.Random(settings.excitation_seed)
        self.k = 0
        self.level = 0.0

    def next(self) -> float:
        """The signal's next sample [V] (one per control step)."""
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
    """The paper's controller: the double loop (Eq. 16) with disturbance force
    compensation (Eq. 25), the safe output and an e-stop latch.

    ``DfcfController(ControllerSettings.from_table("paper-sim"))``; each
    ``update(y, current, f_hat, y_valid, i_valid)`` answers sample k with a Command.
    ``counts`` counts the refusals by kind (OUT_OF_RANGE, COMPENSATION_REFUSED) over the
    instance's life; ``refused`` is the last refused compensation term (V or A; NaN for a
    non-finite estimate) and ``refusal`` names the last refusal in words."""

    def __init__(self, settings: ControllerSettings) -> None:
        self.loop = DoubleLoop(settings.gains, ForceLaw(settings.model), settings.control_period)
        self.cmd = Command()
        self.estopped = False
        self._was_safe = True
        self.counts = {OUT_OF_RANGE: 0, COMPENSATION_REFUSED: 0, HELD: 0}
        self.invalid_run = 0  # invalid samples in a row (the hold's length so far)
        self.refused = 0.0
        self.refusal = ""
        self.configure(settings)

    def configure(self, settings: ControllerSettings) -> None:
        """Apply new gains, compensation and excitation at run time, keeping the loop
        state (the period, the velocity filter and the model stay those of the start)."""
        self.settings = settings
        self.loop.configure(settings.gains)
        self.mode = settings.compensation
        self.k_m = settings.k_m
        self.k_mc = settings.k_m_current
        self.comp_limit = settings.compensation_limit
        self.comp_current_limit = settings.compensation_current_limit
        self.hold_steps = round(settings.input_hold / settings.control_period)
        self.excitation = (
            Excitation(settings.identification, self.loop.dt)
            if settings.identification.excitation != "none"
            else None
        )

    def estop(self) -> None:
        """Latch the e-stop: 0 V from the next update until `rearm`."""
        self.estopped = True

    def rearm(self) -> None:
        """Clear the e-stop latch."""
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
        c.compensation_refused = False
        c.degraded = False
        self._was_safe = True
        return c

    def _invalid(self) -> Command:
        """An invalid sample: the last command held while the run of them is at most
        `input_hold` long (degraded, counted) and the last command was no safe output;
        else the safe output. The loop state stays frozen either way, and the velocity
        history is forgotten at the next valid sample (a gap in the data)."""
        self.invalid_run += 1
        c = self.cmd
        if self.invalid_run > self.hold_steps or c.safe_output:
            return self.safe(STATUS_INVALID_INPUT)
        self.counts[HELD] += 1
        c.status = STATUS_INVALID_INPUT
        c.compensation_refused = False
        c.degraded = True
        self._was_safe = True  # restart the velocity filter on the next valid sample
        return c

    def update(
        self,
        y: float,
        current: float,
        f_hat: float = 0.0,
        y_valid: bool = True,
        i_valid: bool = True,
    ) -> Command:
        """Answer sample k: position `y` [m], coil current `current` [A], the freshest
        disturbance estimate `f_hat` [N] (of sample k-1; a non-finite one is refused) and
        the samples' validity. Returns the (reused) Command: the voltage; the last command
        held (degraded) for a sample that is invalid or outside the gap, within
        `input_hold`; else the safe output, as when the e-stop is latched; a compensation
        that is refused leaves the PID's voltage (compensation_refused)."""
        if self.estopped:
            return self.safe(STATUS_ESTOP)
        loop = self.loop
        if not (y_valid and i_valid and loop.law.in_gap(y) and math.isfinite(current)):
            if y_valid and math.isfinite(y) and not loop.law.in_gap(y):
                self.counts[OUT_OF_RANGE] += 1
                self.refusal = f"position {y:g} m outside the gap (0, {loop.law.d:g}) m"
            return self._invalid()  # NaN fails the range test too
        self.invalid_run = 0
        if self._was_safe:
            loop.restart()
            self._was_safe = False
        comp = 0.0
        refused = False
        ex = self.excitation.next() if self.excitation is not None else 0.0
        if self.mode == "voltage":
            comp = loop.sign * self.k_m * f_hat
            if not -self.comp_limit <= comp <= self.comp_limit:  # NaN too
                comp, refused = self._refuse(comp, f_hat, "V", self.comp_limit)
            u = loop.update(y, current, u_extra=comp + ex)
        elif self.mode == "current":
            g = loop.law.gain(y)
            comp = self.k_mc * f_hat / g
            if not -self.comp_current_limit <= comp <= self.comp_current_limit:
                comp, refused = self._refuse(comp, f_hat, "A", self.comp_current_limit)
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
        c.compensation_refused = refused
        c.degraded = False
        return c

    def _refuse(self, comp: float, f_hat: float, unit: str, limit: float) -> tuple[float, bool]:
        """A compensation term `comp` [unit] beyond `limit` or from a non-finite estimate:
        counted and named; this cycle applies none (0, refused)."""
        self.counts[COMPENSATION_REFUSED] += 1
        self.refused = comp if math.isfinite(f_hat) else math.nan
        self.refusal = (
            f"compensation {comp:.4g} {unit} (estimate {f_hat:.4g} N) beyond its "
            f"{limit:g} {unit} bound: not applied"
            if math.isfinite(f_hat)
            else f"non-finite estimate {f_hat!r}: no compensation"
        )
        return 0.0, True
