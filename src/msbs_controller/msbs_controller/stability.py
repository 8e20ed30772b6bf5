"""Small-signal stability of the whole sampled loop, from the core's own code.

The closed loop (plant, estimator, controller, with the one-sample estimate delay) is
run one control period from its equilibrium at the target, each state perturbed in
turn; the finite differences give the Jacobian of the one-step map, and the loop is
stable when its spectral radius is below 1. Using the real step functions rather than a
hand-derived model means the check can never drift from what runs (fhan is linear in
the tiny perturbations used here). This is how the nodes refuse, say, a k_m above the
DFCF divergence threshold of the paper's Fig. 8 before it is applied.

Cost: the check runs in rclpy's on-set-parameters callback, on the loop's executor
thread, so it must stay under one control period (500 us). One loop object is built and
primed; each Jacobian column restores its state vector (`refs`, which holds every
dynamic state of the three blocks) instead of deep-copying the objects, which was 85 %
of the old 1.3-2.7 ms (bench/bench_stability_check.py).

`check_loop` adds what the linearisation cannot see: the target must keep the whole rod
between the coil planes (a margin of half the rod length l1 from each gap end; a target
of 0.2399 m with the gap ending at 0.24 m loses the rod in simulation).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from msbs_controller.dfcf import DfcfController
from msbs_estimator.estimators import Estimator, LesoEstimator, TdEstimator, make_estimator
from msbs_plant.plant import Plant

_EPS = 1e-9


Params = Mapping[str, object]


class _Loop:
    """Each block with its own values: the plant's physics, the estimator's and the
    controller's models of it may differ (each node holds its own)."""

    def __init__(self, plant: Params, estimator: Params, controller: Params) -> None:
        q = dict(plant)
        q["x0"] = controller["target"]
        self.plant = Plant(q)
        self.est: Estimator = make_estimator(estimator)
        self.ctl = DfcfController(controller)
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
        return out



def _state(refs: list[tuple[object, str]]) -> list[float]:
    return [getattr(o, n) for o, n in refs]


def _restore(refs: list[tuple[object, str]], x: list[float]) -> None:
    for (o, n), v in zip(refs, x, strict=True):
        setattr(o, n, v)


def spectral_radius(p: Params, estimator: Params | None = None,
                    controller: Params | None = None) -> float:
    """Largest |eigenvalue| of the loop linearised at the target (< 1: stable).

    `p` holds the plant's values, and the estimator's and controller's unless they are
    given apart (as the loop nodes do: each has its own model parameters)."""
    loop = _Loop(p, p if estimator is None else estimator, p if controller is None else controller)
    for _ in range(3):  # prime the filters at the equilibrium
        loop.step()
    refs = loop.refs()
    x0 = _state(refs)
    n = len(x0)
    out = np.empty((n + 1, n))  # row j: the state one step after perturbing state j
    for j in range(n + 1):  # the last row: one step from the equilibrium itself
        x = list(x0)
        if j < n:
            x[j] += _EPS
        _restore(refs, x)
        loop.step()
        out[j] = _state(refs)
    jac = ((out[:n] - out[n]) / _EPS).T
    return float(np.max(np.abs(np.linalg.eigvals(jac))))


def target_margin(p: Params) -> tuple[float, float]:
    """The targets that keep the whole rod between the coil planes: [l1/2, d - l1/2]."""
    half = 0.5 * float(p["rod_length"])  # type: ignore[arg-type]
    return half, float(p["coil_distance"]) - half  # type: ignore[arg-type]


def check_target(p: Params) -> str | None:
    """None when the target keeps the rod between the coils, else the reason."""
    lo, hi = target_margin(p)
    r = float(p["target"])  # type: ignore[arg-type]
    if not lo <= r <= hi:
        return (f"target={r:g} m leaves no margin from the gap ends: allowed [{lo:g}, {hi:g}] m "
                f"(half the rod length l1 from coil 0 at 0 and coil 9 at "
                f"{float(p['coil_distance']):g} m)")  # type: ignore[arg-type]
    return None


def check_stable(p: Params, estimator: Params | None = None,
                 controller: Params | None = None) -> str | None:
    """None when the loop with parameters `p` (see spectral_radius) is stable, else the
    reason."""
    rho = spectral_radius(p, estimator, controller)
    p = p if controller is None else controller
    if not rho < 1.0:
        return (f"the closed loop would be unstable (spectral radius {rho:.4f} >= 1 "
                f"at the target {float(p['target']):g} m)")  # type: ignore[arg-type]
    return None


def check_loop(p: Params, estimator: Params | None = None,
               controller: Params | None = None) -> str | None:
    """The whole loop's check: the target margin, then small-signal stability."""
    return check_target(p if controller is None else controller) \
        or check_stable(p, estimator, controller)
