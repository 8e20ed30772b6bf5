"""Small-signal stability of the whole sampled loop, from the core's own code.

The closed loop (plant, estimator, controller, with the one-sample estimate delay) is
run one control period from its equilibrium at the target, each state perturbed in
turn; the finite differences give the Jacobian of the one-step map, and the loop is
stable when its spectral radius is below 1. Using the real step functions rather than a
hand-derived model means the check can never drift from what runs (fhan is linear in
the tiny perturbations used here). This is how the nodes refuse, say, a k_m above the
DFCF divergence threshold of the paper's Fig. 8 before it is applied.

The same differences against the disturbance input give the loop's discrete state-space
model x(k+1) = A x(k) + B f_d(k), position = C x(k), and so its disturbance-to-position
frequency response C (zI - A)^-1 B at z = exp(j w T_s) (`frequency_response`, which
`msbs analyze` sets against sine sweeps of the simulator).

Cost: the check runs in rclpy's on-set-parameters callback, on the loop's executor
thread, so it must stay under one control period (500 us). One loop object is built and
primed; each difference restores its state vector (`refs`, which holds every dynamic
state of the three blocks) instead of deep-copying the objects, which was 85 % of the
old 1.2-1.9 ms of CPU (bench/bench_stability_check.py).

`check_loop` adds what the linearisation cannot see: the target must keep the whole rod
between the coil planes (a margin of half the rod length l1 from each gap end; a target
of 0.2399 m with the gap ending at 0.24 m loses the rod in simulation).
"""

from __future__ import annotations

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


Params = Mapping[str, object]


class _Loop:
    """Each block with its own values: the plant's physics, the estimator's and the
    controller's models of it may differ (each node holds its own)."""

    def __init__(self, plant: Params, estimator: Params, controller: Params) -> None:
        q = dict(plant)
        q["x0"] = controller["target"]
        self.plant = Plant(q)
        self.f_in = 0.0  # the disturbance input of the next step
        # The oracle's estimate is the true input (stateless: nothing to restore).
        self.est: Estimator | OracleEstimator = (
            OracleEstimator(self._truth, self.plant.dt) if is_oracle(estimator)
            else make_estimator(estimator))
        # An added test signal (the controller's excitation) is no part of the dynamics.
        self.ctl = DfcfController({**controller, "excitation": "none"})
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



def _state(refs: list[tuple[object, str]]) -> list[float]:
    return [getattr(o, n) for o, n in refs]


def _restore(refs: list[tuple[object, str]], x: list[float]) -> None:
    for (o, n), v in zip(refs, x, strict=True):
        setattr(o, n, v)


def linearise(p: Params, estimator: Params | None = None, controller: Params | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the sampled loop at the target: x(k+1) = A x(k) + B f_d(k) with
    f_d in N, the rod position x = C x(k) in m (C picks the plant's x state).

    `p` holds the plant's values, and the estimator's and controller's unless they are
    given apart (as the loop nodes do: each has its own model parameters)."""
    loop = _Loop(p, p if estimator is None else estimator, p if controller is None else controller)
    for _ in range(3):  # prime the filters at the equilibrium
        loop.step()
    refs = loop.refs()
    x0 = _state(refs)
    n = len(x0)
    # Row j < n: one step after perturbing state j; row n: from the equilibrium itself;
    # row n + 1: with the disturbance input perturbed.
    out = np.empty((n + 2, n))
    for j in range(n + 2):
        x = list(x0)
        if j < n:
            x[j] += _EPS
        _restore(refs, x)
        loop.f_in = _EPS_F if j == n + 1 else 0.0
        loop.step()
        out[j] = _state(refs)
    f0 = out[n]
    jac = ((out[:n] - f0) / _EPS).T
    b = ((out[n + 1] - f0) / _EPS_F).reshape(n, 1)
    c = np.zeros((1, n))
    c[0, 0] = 1.0  # refs() starts with the plant's x
    return jac, b, c


def spectral_radius(p: Params, estimator: Params | None = None,
                    controller: Params | None = None) -> float:
    """Largest |eigenvalue| of the loop linearised at the target (< 1: stable); the
    blocks' values as in `linearise`."""
    a, _, _ = linearise(p, estimator, controller)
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
    """None when the loop with parameters `p` (see linearise) is stable, else the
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
