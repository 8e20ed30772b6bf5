"""Disturbance estimators: the paper's TD chain (Eqs. 21-24) and a linear ESO (Gao).

Both take the measured position y(k) and coil current I(k) and estimate f_d in
m x'' = g(x) I - f_d: ``update(y, current, y_valid=True, i_valid=True)``, the order of
every core's update (msbs.control.dfcf). Invalid or non-finite inputs, and a position
outside the gap (0, d) (msbs.plant.force.ForceLaw.in_gap, the controller's test too),
leave the state untouched and mark the estimate invalid, so one bad sample never
poisons the filters.

Plausibility (issue 22): an estimate is valid only if the plant could meet it,
|f_d_hat| <= estimate_force_margin * max |g| * i_max, and it changed by at most
estimate_rate_limit [N/s] since the previous one. One that fails is refused (invalid,
never clamped and used), counted, and the estimator re-initialised: its state is what
produced the value. So is a gap in valid samples longer than estimate_max_gap (a sensor
gap: ``skip(n)`` tells it of samples that never came): its state is stale. A shorter
gap is bridged: the state is advanced through the missed periods on the straight line
between the samples either side of it (Estimator._bridge). After a
re-initialisation the estimate stays invalid for estimate_window while it re-converges.
An invalid estimate carries the last valid one (``disturbance``); ``refusal`` names why
it is invalid, ``counts`` counts each kind. Neither check engages on a fault-free run
(the margins are in msbs.estimation.params).

``make_estimator(EstimatorSettings.from_table("paper-sim", {"estimator": "leso"}))``
builds one; the settings are the ESTIMATOR_PARAMS table's (units, defaults, ranges there),
the estimators the one list msbs.estimation.params.ESTIMATORS.
"""

from __future__ import annotations

import functools
import importlib
import math
from dataclasses import dataclass
from typing import ClassVar, Final

from msbs.estimation.params import ESTIMATOR_PARAMS, estimator_kind
from msbs.estimation.td import TrackingDifferentiator
from msbs.filters import LowPass
from msbs.params import ParamTable, Settings
from msbs.plant.calibration import force_law
from msbs.plant.force import PlantModel

# Why an estimate is invalid (Estimator.refusal), also the keys of Estimator.counts.
INVALID_INPUT: Final = "invalid_input"  # a flag, a non-finite value: the state held
OUT_OF_RANGE: Final = "out_of_range_position"  # a position outside the gap: held
IMPLAUSIBLE_FORCE: Final = "implausible_force"  # beyond the force bound: re-initialised
IMPLAUSIBLE_RATE: Final = "implausible_rate"  # changed too fast: re-initialised
SETTLING: Final = "settling"  # re-converging after a re-initialisation
REASONS: Final = (INVALID_INPUT, OUT_OF_RANGE, IMPLAUSIBLE_FORCE, IMPLAUSIBLE_RATE, SETTLING)
# Why the estimator was re-initialised (Estimator.reinit_cause).
GAP: Final = "gap"


@dataclass(frozen=True, slots=True)
class EstimatorSettings(Settings):
    """Which estimator, its tuning and the plant model it carries (ESTIMATOR_PARAMS).

    ``r0``, ``h``, ``h0_factor`` and ``accel_cutoff`` tune the TD chain (Eqs. 19-24),
    ``leso_bandwidth`` and ``leso_filter_cutoff`` the LESO; ``calibration_file`` (may be
    empty) replaces the model's g(x) by a calibrated one (msbs.plant.calibration);
    ``estimate_force_margin`` (with ``i_max``), ``estimate_rate_limit``,
    ``estimate_max_gap`` and ``estimate_window`` are the plausibility checks."""

    TABLE: ClassVar[ParamTable] = ESTIMATOR_PARAMS
    estimator: str
    r0: float
    h: float
    h0_factor: float
    accel_cutoff: float
    leso_bandwidth: float
    leso_filter_cutoff: float
    estimate_force_margin: float
    estimate_rate_limit: float
    estimate_max_gap: float
    estimate_window: float
    control_period: float
    i_max: float
    model: PlantModel
    calibration_file: str


class Estimator:
    """Common outputs of the disturbance estimators and their plausibility checks;
    subclasses implement `_update` and `_reset`.

    After each update: ``position``, ``velocity``, ``acceleration`` (the estimator's),
    ``em_force`` = g I [N], ``disturbance`` = f_d_hat [N] (the last valid one while
    invalid), ``valid`` and ``refusal`` (one of REASONS, "" when valid). ``counts``
    counts every reason and the re-initialisations (``reinits``); ``last_refusal`` says
    the last out-of-range position, refused estimate or re-initialisation in words;
    ``force_bound`` [N], ``rate_bound`` [N per period], ``max_gap`` and ``window``
    [periods] are the checks' bounds."""

    name = ""

    def __init__(self, settings: EstimatorSettings) -> None:
        self.settings = settings
        # The calibrated g(x) when a calibration file is set.
        self.law = force_law(settings.model, settings.calibration_file)
        self.m = settings.model.mass
        self.position = math.nan
        self.velocity = math.nan
        self.acceleration = math.nan
        self.em_force = math.nan
        self.disturbance = 0.0
        self.valid = False
        self.refusal = ""
        self.force_bound = settings.estimate_force_margin * self.law.peak_gain() * settings.i_max
        self.rate_bound = settings.estimate_rate_limit * settings.control_period
        dt = settings.control_period
        self.max_gap = max(round(settings.estimate_max_gap / dt), 1)
        self.window = max(round(settings.estimate_window / dt), 1)
        self.counts = dict.fromkeys((*REASONS, "reinits"), 0)
        self.reinit_cause = ""  # of the last re-initialisation: GAP or a refusal
        self.last_refusal = ""
        self.started = False  # a valid sample has been taken (a gap before it is no gap)
        self.gap = 0  # samples since the last one taken: invalid, or never arrived (skip)
        # The last sample taken (two floats, not a tuple: no allocation per sample).
        self.y_taken = self.i_taken = math.nan
        self.settling = 0  # samples left before a re-initialised estimate counts again
        self.last = math.nan  # the estimate computed last (valid or not): the rate check

    def skip(self, n: int) -> None:
        """`n` samples never arrived (a gap in the sample index): they count towards the
        gap that re-initialises the estimator, like invalid ones."""
        self.gap += n

    def update(self, y: float, current: float, y_valid: bool = True, i_valid: bool = True) -> float:
        """Take sample k: position `y` [m], coil current `current` [A] and their validity;
        returns the disturbance estimate f_d_hat [N] (the last valid one when this
        sample's is invalid: see `valid` and `refusal`)."""
        if not (y_valid and i_valid and self.law.in_gap(y) and math.isfinite(current)):
            # NaN fails in_gap too; a finite, flagged-valid y outside the gap is its own kind.
            if y_valid and math.isfinite(y) and not self.law.in_gap(y):
                self.last_refusal = f"position {y:g} m outside the gap (0, {self.law.d:g}) m"
                return self._refuse(OUT_OF_RANGE)
            return self._refuse(INVALID_INPUT)
        steps = self.gap + 1  # periods since the sample taken before this one
        if self.gap > self.max_gap and self.started:
            self.last_refusal = (
                f"no valid sample for {self.gap} periods (more than {self.max_gap}): re-initialised"
            )
            self.reinit(GAP)
        elif self.gap and math.isfinite(self.y_taken):
            self._bridge(y, current)
        self.gap = 0
        self.y_taken, self.i_taken = y, current
        self.started = True
        f = self._update(y, current)
        last = self.last
        self.last = f
        if self.settling:
            self.settling -= 1
            return self._refuse(SETTLING, gap=False)
        if not -self.force_bound <= f <= self.force_bound:  # NaN fails too
            self.last_refusal = (
                f"estimate {f:.4g} N beyond the {self.force_bound:.3g} N bound "
                "(the force the coils can exert, with its margin): re-initialised"
            )
            return self._implausible(IMPLAUSIBLE_FORCE)
        if abs(f - last) > self.rate_bound * steps:  # False after a re-initialisation (NaN)
            dt = self.settings.control_period
            self.last_refusal = (
                f"estimate {last:.4g} -> {f:.4g} N in {steps} period(s): "
                f"{abs(f - last) / (steps * dt):.4g} N/s, beyond the "
                f"{self.rate_bound / dt:g} N/s bound: re-initialised"
            )
            return self._implausible(IMPLAUSIBLE_RATE)
        self.valid = True
        self.refusal = ""
        self.disturbance = f
        return f

    def _bridge(self, y: float, current: float) -> None:
        """Advance the state through the `gap` samples missed since the last one taken,
        on the straight line from that sample to this one (position and current).

        Why: the filters assume one period per sample. Fed this sample as if it followed
        the last one at once, the TD took the whole move of the gap as one period's and
        its catch-up reached the estimate: after 39 missed samples of the paper-sim square
        load, valid estimates 2.1 N off an estimator that lost none (the load is 0.3 N;
        the LESO 1.7 N). Bridged, 0.06 N (LESO 0.14 N), within the estimators' own lag;
        both endpoints are measured, so the line is an interpolation, not a guess."""
        y0, i0 = self.y_taken, self.i_taken
        n = self.gap + 1
        for j in range(1, n):
            a = j / n
            self._update(y0 + (y - y0) * a, i0 + (current - i0) * a)

    def _refuse(self, why: str, gap: bool = True) -> float:
        """Mark this sample's estimate invalid for `why` (counted) and hold the last valid
        one; `gap`: the sample was not taken (it extends the gap)."""
        self.valid = False
        self.refusal = why
        self.counts[why] += 1
        if gap:
            self.gap += 1
        return self.disturbance

    def _implausible(self, why: str) -> float:
        """An estimate the plant could not produce: refused, and the state re-initialised."""
        self._refuse(why, gap=False)
        self.reinit(why)
        return self.disturbance

    def reinit(self, cause: str) -> None:
        """Re-initialise the state (re-primed by the next valid sample) and hold the
        estimate invalid for `window` samples while it re-converges; `cause` is GAP or
        the refusal that led here."""
        self._reset()
        self.last = math.nan
        self.y_taken = self.i_taken = math.nan  # nothing to bridge from: the state is new
        self.settling = self.window
        self.reinit_cause = cause
        self.counts["reinits"] += 1

    def _update(self, y: float, current: float) -> float:
        """Advance the estimator with a valid sample; returns its estimate f_d_hat [N]."""
        raise NotImplementedError

    def states(self) -> list[tuple[object, str]]:
        """Its dynamic states as (object, attribute), in a fixed order: what the linearised
        loop (msbs.loop.stability) perturbs, so a new estimator brings its own."""
        raise NotImplementedError

    def _reset(self) -> None:
        """Put the state back to that of a new estimator (primed by the next sample)."""
        raise NotImplementedError


class TdEstimator(Estimator):
    """Paper Section 4: TD velocity, its derivative low-passed (Eq. 21), then Eq. 24.

    Differencing x2_hat once more gives exactly fh, so `accel_cutoff` is the whole
    choice between "fh as acceleration" (a high cutoff) and the paper's filtered chain.
    """

    name = "td"

    def __init__(self, settings: EstimatorSettings) -> None:
        super().__init__(settings)
        self._reset()

    def _reset(self) -> None:
        s = self.settings
        self.td = TrackingDifferentiator(s.r0, s.h, s.h * s.h0_factor)
        self.accel = LowPass(s.accel_cutoff, s.control_period)

    def states(self) -> list[tuple[object, str]]:
        """The TD's x1, x2 and the acceleration filter's output."""
        return [(self.td, "x1"), (self.td, "x2"), (self.accel, "y")]

    def _update(self, y: float, current: float) -> float:
        td = self.td
        a = self.accel.update(td.update(y))
        self.position = td.x1
        self.velocity = td.x2
        self.acceleration = a
        self.em_force = self.law.gain(td.x1) * current  # Eq. 23
        return self.em_force - self.m * a  # Eq. 24: f_d = F_em - m x''


class LesoEstimator(Estimator):
    """Third-order linear ESO for x'' = b0 I + f, b0 = g(y)/m, all poles at -w_o.

    Discretised as a current (predict-correct) observer with the exact double-integrator
    transition and poles at beta = exp(-w_o T_s) (Miklosovic, Radke, Gao 2006), which
    stays exact for any w_o T_s instead of degrading like forward Euler. f_d_hat = -m z3,
    passed through two first-order low-passes at `leso_filter_cutoff` (0 = off): the
    observer's z3 carries the CCD noise amplified by ~w_o^3 up to Nyquist, which the
    current loop would turn into full-scale voltage chatter; the coil cannot follow
    above its current-loop bandwidth anyway, so the filter trades a little lag for most
    of that effort (docs/results.md, "LESO: rejection against effort").
    """

    name = "leso"

    def __init__(self, settings: EstimatorSettings) -> None:
        super().__init__(settings)
        h = settings.control_period
        beta = math.exp(-settings.leso_bandwidth * h)
        self.h = h
        self.l1 = 1.0 - beta**3
        self.l2 = 1.5 * (1.0 - beta) ** 2 * (1.0 + beta) / h
        self.l3 = (1.0 - beta) ** 3 / (h * h)
        self._reset()

    def _reset(self) -> None:
        h = self.h
        self.z1 = self.z2 = self.z3 = 0.0
        self.bu = 0.0  # b0 I held over the last period
        self.primed = False
        cutoff = self.settings.leso_filter_cutoff
        self.filters = (LowPass(cutoff, h), LowPass(cutoff, h)) if cutoff > 0.0 else ()

    def states(self) -> list[tuple[object, str]]:
        """The observer's z1, z2, z3, the held b0 I, then each output filter's output."""
        out: list[tuple[object, str]] = [(self, n) for n in ("z1", "z2", "z3", "bu")]
        return out + [(lp, "y") for lp in self.filters]

    def _update(self, y: float, current: float) -> float:
        h = self.h
        if not self.primed:
            self.z1, self.z2, self.z3 = y, 0.0, 0.0
            self.primed = True
        acc = self.z3 + self.bu
        p1 = self.z1 + h * self.z2 + 0.5 * h * h * acc
        p2 = self.z2 + h * acc
        e = y - p1
        self.z1 = p1 + self.l1 * e
        self.z2 = p2 + self.l2 * e
        self.z3 = self.z3 + self.l3 * e
        g = self.law.gain(self.z1)
        self.bu = g * current / self.m
        self.position = self.z1
        self.velocity = self.z2
        self.acceleration = self.z3 + self.bu
        self.em_force = g * current
        f = -self.m * self.z3
        for lp in self.filters:
            f = lp.update(f)
        return f


@functools.cache
def estimator_class(name: str) -> type[Estimator]:
    """The class of the estimator `name` (its entry in msbs.estimation.params.ESTIMATORS);
    ValueError naming the allowed ones, TypeError if the entry names no Estimator."""
    module, _, attr = estimator_kind(name).factory.partition(":")
    cls = getattr(importlib.import_module(module), attr)
    if not (isinstance(cls, type) and issubclass(cls, Estimator)):
        raise TypeError(f"estimator {name!r}: {module}:{attr} is not an Estimator class")
    return cls


def make_estimator(settings: EstimatorSettings) -> Estimator:
    """The estimator `settings.estimator` names (one of ESTIMATORS), built from `settings`."""
    return estimator_class(settings.estimator)(settings)
