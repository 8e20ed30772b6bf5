"""Identification of the axial plant from a recorded excitation (Eqs. 10-11), and gains.

Coil (Eq. 10, u = L dI/dt + R I): output-error least squares. With the voltage held
over each period the exact discrete model is I(k+1) = a I(k) + (1 - a) u(k) / R,
a = exp(-R T_s / L); it is simulated from the applied voltages and fitted to the
measured current (scipy.optimize.least_squares over R, L and I(0)). The current noise is
then only in the residual, so the fit is unbiased even in closed loop (u depends on the
measured current, but u is what was applied).

Rod (Eq. 11, m x'' = g(x) I - f_d): the force coefficient as a scale kappa of the
model's g(x) shape and the moving mass. Both sides go through the same zero-phase
low-pass (Butterworth, `accel_cutoff`), the acceleration as the second difference of
the filtered position, so the position noise is in the regressand only:

    x''_f = (kappa / m) [g_model(x) I]_f - (1 / m) [f_d]_f + c

Only kappa / m is seen without a known force: `f_d` must be a known applied load (the
simulation's profile, a rig's calibration weights) with some variation, else the mass
is not identifiable and the fit says so. Confidence intervals: 95 %, from the
residual variance and the Jacobian (coil) or the regressors (rod), with the residual's
correlation time accounted for (samples are not independent after the filter).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from msbs.params import ParamError
from msbs.plant.force import ForceLaw, PlantModel
from msbs.settings import LoopSettings

Z95 = 1.959964


@dataclass
class Estimate:
    """An identified value and the half-width of its 95 % confidence interval."""

    value: float
    ci95: float  # half-width

    def text(self, unit: str, scale: float = 1.0) -> str:
        """`value +- ci unit`, both multiplied by `scale` (a unit change)."""
        return f"{self.value * scale:.5g} +- {self.ci95 * scale:.2g} {unit}"


def _effective_n(resid: np.ndarray) -> float:
    """Samples worth of independent information in a correlated residual (Bartlett)."""
    r = resid - resid.mean()
    n = len(r)
    var = float(r @ r) / n
    if var == 0.0:
        return float(n)
    s = 1.0
    for lag in range(1, min(n // 4, 2000)):
        rho = float(r[:-lag] @ r[lag:]) / (n * var)
        if rho < 0.05:
            break
        s += 2.0 * rho
    return n / s


def fit_coil(
    u: np.ndarray, i_meas: np.ndarray, dt: float, r0: float, l0: float
) -> dict[str, Estimate]:
    """R [ohm] and L [H] from applied voltages u(k) and measured currents I(k)."""
    from scipy.optimize import least_squares
    from scipy.signal import lfilter

    def model(theta: np.ndarray) -> np.ndarray:
        r, ll, i0 = theta
        a = math.exp(-r * dt / ll)
        b = (1.0 - a) / r
        forced = np.asarray(lfilter([0.0, b], [1.0, -a], u), dtype=float)
        return np.asarray(forced + i0 * a ** np.arange(len(u)), dtype=float)

    def resid(theta: np.ndarray) -> np.ndarray:
        return np.asarray(model(theta) - i_meas, dtype=float)

    sol = least_squares(
        resid,
        [r0, l0, float(i_meas[0])],
        x_scale=[r0, l0, 1.0],
        bounds=([1e-6, 1e-7, -np.inf], [np.inf, np.inf, np.inf]),
    )
    res = sol.fun
    dof = max(len(res) - 3, 1)
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.pinv(sol.jac.T @ sol.jac) * len(res) / _effective_n(res)
    half = Z95 * np.sqrt(np.diag(cov))
    return {
        "R": Estimate(float(sol.x[0]), float(half[0])),
        "L": Estimate(float(sol.x[1]), float(half[1])),
        "current_noise": Estimate(math.sqrt(s2), 0.0),
    }


def fit_rod(
    y: np.ndarray,
    i_meas: np.ndarray,
    f_known: np.ndarray,
    dt: float,
    model: Mapping[str, object],
    accel_cutoff: float = 40.0,
) -> dict[str, Estimate]:
    """kappa (g = kappa g_model), g at the mean position, and m from position, current
    and the known applied load."""
    from scipy.signal import butter, sosfiltfilt

    if np.ptp(f_known) <= 0.0:
        raise ParamError(
            "the known load never changes: only g/m is identifiable; apply a "
            "known load step (the simulation does) or give the mass"
        )
    law = ForceLaw(PlantModel.from_values(model))
    gi = np.array([law.gain(float(v)) for v in y]) * i_meas
    sos = butter(4, accel_cutoff, fs=1.0 / dt, output="sos")
    yf = sosfiltfilt(sos, y)
    acc = (yf[2:] - 2.0 * yf[1:-1] + yf[:-2]) / (dt * dt)

    # The second difference at k sees the forces of periods k-1 and k: average them.
    def mid(a: np.ndarray) -> np.ndarray:
        f = np.asarray(sosfiltfilt(sos, a), dtype=float)
        return np.asarray(0.5 * (f[:-2] + f[1:-1]), dtype=float)

    cut = round(0.2 / dt)  # the filters' edge transients
    sl = slice(cut, len(acc) - cut)
    a = np.column_stack((mid(gi)[sl], -mid(f_known)[sl], np.ones(len(acc))[sl]))
    b = acc[sl]
    coef, *_ = np.linalg.lstsq(a, b, rcond=None)
    res = b - a @ coef
    dof = max(len(b) - 3, 1)
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.inv(a.T @ a) * len(b) / _effective_n(res)
    th1, th2 = float(coef[0]), float(coef[1])
    if th2 <= 0.0:
        raise ParamError(
            f"identified 1/m = {th2:.3g} 1/kg is not positive: the known load "
            "does not explain the motion (wrong sign or too little of it)"
        )
    m = 1.0 / th2
    kappa = th1 / th2
    # First-order propagation through m = 1/th2, kappa = th1/th2.
    j_m = np.array([0.0, -1.0 / th2**2, 0.0])
    j_k = np.array([1.0 / th2, -th1 / th2**2, 0.0])
    x_mean = float(np.mean(y))
    g_mean = law.gain(x_mean)
    kappa_ci = Z95 * math.sqrt(j_k @ cov @ j_k)
    return {
        "mass": Estimate(m, Z95 * math.sqrt(j_m @ cov @ j_m)),
        "kappa": Estimate(kappa, kappa_ci),
        "g": Estimate(kappa * g_mean, abs(g_mean) * kappa_ci),
        "x_mean": Estimate(x_mean, 0.0),
    }


def propose_gains(
    values: Mapping[str, object], ident: Mapping[str, Estimate], preset_values: Mapping[str, object]
) -> dict[str, float]:
    """Gains for the identified plant by the tuning rules of docs/model.md, "The gains":
    keep the preset's position-loop natural frequency and damping (k_p |g| = m w_n^2,
    k_d |g| = 2 zeta m w_n), its integral time (k_i / k_p), its current-loop bandwidth
    (k_c / L), R_hat = R, and its fraction of full cancellation (k_m = f k_c / |g|)."""
    p0 = LoopSettings.from_values(preset_values)
    gains0 = p0.controller.gains
    g0 = abs(ForceLaw(p0.plant.model).gain(gains0.target))
    m0 = p0.plant.model.mass
    kp0, kd0, ki0 = gains0.k_p, gains0.k_d, gains0.k_i
    kc0, km0, l0 = gains0.k_c, p0.controller.k_m, p0.plant.inductance
    wn = math.sqrt(kp0 * g0 / m0)
    zeta = kd0 * g0 / (2.0 * m0 * wn)
    w_c = kc0 / l0
    frac = km0 * g0 / kc0
    kappa = ident["kappa"].value
    loop = LoopSettings.from_values(values)
    g = abs(ForceLaw(loop.plant.model).gain(loop.controller.gains.target)) * kappa
    m = ident["mass"].value
    k_c = w_c * ident["L"].value
    k_p = m * wn * wn / g
    return {
        "k_p": k_p,
        "k_i": k_p * ki0 / kp0,
        "k_d": 2.0 * zeta * m * wn / g,
        "k_c": k_c,
        "r_hat": ident["R"].value,
        "k_m": frac * k_c / g,
        "w_n_rad_s": wn,
        "zeta": zeta,
        "w_c_rad_s": w_c,
        "cancellation": frac,
    }
