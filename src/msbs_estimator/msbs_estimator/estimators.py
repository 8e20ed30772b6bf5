"""Disturbance estimators: the paper's TD chain (Eqs. 21-24) and a linear ESO (Gao).

Both take the measured position y(k) and coil current I(k) and estimate f_d in
m x'' = g(x) I - f_d: ``update(y, current, y_valid=True, i_valid=True)``, the order of
every core's update (msbs_controller.dfcf). Invalid or non-finite inputs leave the state
untouched and mark the estimate invalid, so one bad sample never poisons the filters.

``make_estimator(EstimatorSettings.from_table("paper-sim", {"estimator": "leso"}))``
builds one; the settings are the ESTIMATOR_PARAMS table's (units, defaults, ranges there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from msbs_core.calibration import force_law
from msbs_core.filters import LowPass
from msbs_core.force import PlantModel
from msbs_core.params import ParamTable, Settings
from msbs_estimator.params import ESTIMATOR_PARAMS
from msbs_estimator.td import TrackingDifferentiator


@dataclass(frozen=True, slots=True)
class EstimatorSettings(Settings):
    """Which estimator, its tuning and the plant model it carries (ESTIMATOR_PARAMS).

    ``r0``, ``h``, ``h0_factor`` and ``accel_cutoff`` tune the TD chain (Eqs. 19-24),
    ``leso_bandwidth`` and ``leso_filter_cutoff`` the LESO; ``calibration_file`` (may be
    empty) replaces the model's g(x) by a calibrated one (msbs_core.calibration)."""

    TABLE: ClassVar[ParamTable] = ESTIMATOR_PARAMS
    estimator: str
    r0: float
    h: float
    h0_factor: float
    accel_cutoff: float
    leso_bandwidth: float
    leso_filter_cutoff: float
    control_period: float
    model: PlantModel
    calibration_file: str


class Estimator:
    """Common outputs of the disturbance estimators; subclasses implement `_update`.

    After each update: ``position``, ``velocity``, ``acceleration`` (the estimator's),
    ``em_force`` = g I [N], ``disturbance`` = f_d_hat [N] and ``valid``."""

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

    def update(self, y: float, current: float, y_valid: bool = True, i_valid: bool = True) -> float:
        """Take sample k: position `y` [m], coil current `current` [A] and their validity;
        returns the disturbance estimate f_d_hat [N] (held when the sample is not valid)."""
        if not (y_valid and i_valid and math.isfinite(y) and math.isfinite(current)):
            self.valid = False
            return self.disturbance
        self._update(y, current)
        self.valid = True
        return self.disturbance

    def _update(self, y: float, current: float) -> None:
        """Advance the estimator with a valid sample (each estimator's own)."""
        raise NotImplementedError


class TdEstimator(Estimator):
    """Paper Section 4: TD velocity, its derivative low-passed (Eq. 21), then Eq. 24.

    Differencing x2_hat once more gives exactly fh, so `accel_cutoff` is the whole
    choice between "fh as acceleration" (a high cutoff) and the paper's filtered chain.
    """

    name = "td"

    def __init__(self, settings: EstimatorSettings) -> None:
        super().__init__(settings)
        h = settings.h
        self.td = TrackingDifferentiator(settings.r0, h, h * settings.h0_factor)
        self.accel = LowPass(settings.accel_cutoff, settings.control_period)

    def _update(self, y: float, current: float) -> None:
        td = self.td
        a = self.accel.update(td.update(y))
        self.position = td.x1
        self.velocity = td.x2
        self.acceleration = a
        self.em_force = self.law.gain(td.x1) * current  # Eq. 23
        self.disturbance = self.em_force - self.m * a  # Eq. 24: f_d = F_em - m x''


class LesoEstimator(Estimator):
    """Third-order linear ESO for x'' = b0 I + f, b0 = g(y)/m, all poles at -w_o.

    Discretised as a current (predict-correct) observer with the exact double-integrator
    transition and poles at beta = exp(-w_o T_s) (Miklosovic, Radke, Gao 2006), which
    stays exact for any w_o T_s instead of degrading like forward Euler. f_d_hat = -m z3,
    passed through two first-order low-passes at `leso_filter_cutoff` (0 = off): the
    observer's z3 carries the CCD noise amplified by ~w_o^3 up to Nyquist, which the
    current loop would turn into full-scale voltage chatter; the coil cannot follow
    above its current-loop bandwidth anyway, so the filter trades a little lag for most
    of that effort (README, "LESO: rejection against effort").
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
        self.z1 = self.z2 = self.z3 = 0.0
        self.bu = 0.0  # b0 I held over the last period
        self.primed = False
        cutoff = settings.leso_filter_cutoff
        self.filters = (LowPass(cutoff, h), LowPass(cutoff, h)) if cutoff > 0.0 else ()

    def _update(self, y: float, current: float) -> None:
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
        self.disturbance = f


def make_estimator(settings: EstimatorSettings) -> Estimator:
    """The estimator `settings.estimator` names (td or leso), built from `settings`."""
    kind = settings.estimator
    if kind == "td":
        return TdEstimator(settings)
    if kind == "leso":
        return LesoEstimator(settings)
    raise ValueError(f"estimator={kind!r} is unknown: allowed td, leso")
