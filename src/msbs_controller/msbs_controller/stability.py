"""Small-signal stability of the whole sampled loop, from the core's own code.

The closed loop (plant, estimator, controller, with the one-sample estimate delay) is
run one control period from its equilibrium at the target, each state perturbed in
turn; the finite differences give the Jacobian of the one-step map, and the loop is
stable when its spectral radius is below 1. Using the real step functions rather than a
hand-derived model means the check can never drift from what runs (fhan is linear in
the tiny perturbations used here). This is how the controller refuses, say, a k_m above
the DFCF divergence threshold of the paper's Fig. 8 before it is applied.

The same differences against the disturbance input give the loop's discrete state-space
model x(k+1) = A x(k) + B f_d(k), position = C x(k), and so its disturbance-to-position
frequency response C (zI - A)^-1 B at z = exp(j w T_s) (`frequency_response`, which
`msbs analyze` sets against sine sweeps of the simulator).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import numpy as np

from msbs_controller.dfcf import DfcfController
from msbs_controller.oracle import OracleEstimator, is_oracle
from msbs_estimator.estimators import Estimator, LesoEstimator, TdEstimator, make_estimator
from msbs_plant.plant import Plant

_EPS = 1e-9
# Input step of the disturbance differences [N]: 1e-9 N would move x by ~4e-15 m in a
# step, near the rounding of x = 0.12 m; 1e-6 N is still deep in the linear range.
_EPS_F = 1e-6


class _Loop:
    def __init__(self, p: Mapping[str, object]) -> None:
        q = dict(p)
        q["x0"] = p["target"]
        q["excitation"] = "none"  # an added test signal is no part of the loop's dynamics
        self.plant = Plant(q)
        self.f_in = 0.0  # the disturbance input of the next step
        # The oracle's estimate is the true input (a bound method: deepcopy rebinds it).
        self.est: Estimator | OracleEstimator = (
            OracleEstimator(self._truth, self.plant.dt) if is_oracle(p) else make_estimator(q))
        self.ctl = DfcfController(q)
        self.f_hat = 0.0

    def _truth(self, _t: float) -> float:
        return self.f_in

    def step(self) -> None:
        y, i = self.plant.x, self.plant.i
        u = self.ctl.update(y, True, i, True, self.f_hat).voltage
        self.f_hat = self.est.update(y, i)
        self.plant.step(u, self.f_in)

    def refs(self) -> list[tuple[object, str]]:
        loop = self.ctl.loop
        out: list[tuple[object, str]] = [(self.plant, "x"), (self.plant, "v"), (self.plant, "i"),
                                         (loop, "integral"), (loop, "y_prev"), (loop.vel, "y"),
                                         (self, "f_hat")]
        if isinstance(self.est, TdEstimator):
            out += [(self.est.td, "x1"), (self.est.td, "x2"), (self.est.accel, "y")]
        elif isinstance(self.est, LesoEstimator):
            out += [(self.est, n) for n in ("z1", "z2", "z3", "bu")]
            out += [(lp, "y") for lp in self.est.filters]
        return out

    def state(self) -> np.ndarray:
        return np.array([getattr(o, n) for o, n in self.refs()], dtype=float)


def linearise(p: Mapping[str, object]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the sampled loop at the target: x(k+1) = A x(k) + B f_d(k) with
    f_d in N, the rod position x = C x(k) in m (C picks the plant's x state)."""
    base = _Loop(p)
    for _ in range(3):  # prime the filters at the equilibrium
        base.step()
    x0 = base.state()
    nxt = copy.deepcopy(base)
    nxt.step()
    f0 = nxt.state()
    n = len(x0)
    jac = np.empty((n, n))
    for j in range(n):
        pert = copy.deepcopy(base)
        obj, name = pert.refs()[j]
        setattr(obj, name, getattr(obj, name) + _EPS)
        pert.step()
        jac[:, j] = (pert.state() - f0) / _EPS
    pert = copy.deepcopy(base)
    pert.f_in = _EPS_F
    pert.step()
    b = ((pert.state() - f0) / _EPS_F).reshape(n, 1)
    c = np.zeros((1, n))
    c[0, 0] = 1.0  # refs() starts with the plant's x
    return jac, b, c


def spectral_radius(p: Mapping[str, object]) -> float:
    """Largest |eigenvalue| of the loop linearised at the target (< 1: stable)."""
    a, _, _ = linearise(p)
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def frequency_response(p: Mapping[str, object], freqs_hz: Sequence[float]) -> np.ndarray:
    """Complex disturbance-to-position response x/f_d [m/N] of the linearised loop at
    each frequency: C (zI - A)^-1 B at z = exp(j 2 pi f T_s), for f_d held over each
    period (as the plant applies it) and x sampled at the period's start."""
    a, b, c = linearise(p)
    dt = float(p["control_period"])  # type: ignore[arg-type]
    eye = np.eye(a.shape[0])
    out = np.empty(len(freqs_hz), dtype=complex)
    for k, f in enumerate(freqs_hz):
        z = np.exp(2j * np.pi * float(f) * dt)
        out[k] = (c @ np.linalg.solve(z * eye - a, b))[0, 0]
    return out


def check_stable(p: Mapping[str, object]) -> str | None:
    """None when the loop with parameters `p` is stable, else the reason."""
    rho = spectral_radius(p)
    if not rho < 1.0:
        return (f"the closed loop would be unstable (spectral radius {rho:.4f} >= 1 "
                f"at the target {float(p['target']):g} m)")  # type: ignore[arg-type]
    return None
