"""Small-signal stability of the whole sampled loop, from the core's own code.

The closed loop (plant, estimator, controller, with the one-sample estimate delay) is
run one control period from its equilibrium at the target, each state perturbed in
turn; the finite differences give the Jacobian of the one-step map, and the loop is
stable when its spectral radius is below 1. Using the real step functions rather than a
hand-derived model means the check can never drift from what runs (fhan is linear in
the tiny perturbations used here). This is how the controller refuses, say, a k_m above
the DFCF divergence threshold of the paper's Fig. 8 before it is applied.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

import numpy as np

from msbs_controller.dfcf import DfcfController
from msbs_estimator.estimators import Estimator, LesoEstimator, TdEstimator, make_estimator
from msbs_plant.plant import Plant

_EPS = 1e-9


class _Loop:
    def __init__(self, p: Mapping[str, object]) -> None:
        q = dict(p)
        q["x0"] = p["target"]
        self.plant = Plant(q)
        self.est: Estimator = make_estimator(q)
        self.ctl = DfcfController(q)
        self.f_hat = 0.0

    def step(self) -> None:
        y, i = self.plant.x, self.plant.i
        u = self.ctl.update(y, True, i, True, self.f_hat).voltage
        self.f_hat = self.est.update(y, i)
        self.plant.step(u, 0.0)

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


def spectral_radius(p: Mapping[str, object]) -> float:
    """Largest |eigenvalue| of the loop linearised at the target (< 1: stable)."""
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
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


def check_stable(p: Mapping[str, object]) -> str | None:
    """None when the loop with parameters `p` is stable, else the reason."""
    rho = spectral_radius(p)
    if not rho < 1.0:
        return (f"the closed loop would be unstable (spectral radius {rho:.4f} >= 1 "
                f"at the target {float(p['target']):g} m)")  # type: ignore[arg-type]
    return None
