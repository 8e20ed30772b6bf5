"""Small-signal stability of the whole sampled loop, from the core's own code.

`ClosedLoop(plant, estimator, controller)` is the public face, built from the cores'
settings: ``jacobian()`` (A of x(k+1) = A x(k) + B f_d(k)), ``state_space()`` (A, B, C),
``eigenvalues()``, ``spectral_radius()``, ``frequency_response(freqs_hz)`` and
``check()``; the functions below (`linearise`, `spectral_radius`, ...) do the same from
flat parameter values, as the nodes and `msbs sim` hold them. The loop linearised is
the paper's: the plant of Eqs. 10-14 (force law Eqs. 2-9), the TD estimator of Eqs.
19-24 (or the LESO, or the oracle), the double loop of Eq. 16 with the DFCF of Eq. 25.

The one-step map linearised is `msbs.loop.step.Loop.step`, the loop's one definition
of a period (sample, command with the estimate of the period before, estimate, hold)
that `simulate` and `msbs sim` run, here with ideal sensors: it is run one control
period from its equilibrium at the target, each state perturbed in turn; the finite
differences give the Jacobian of that step, and the loop is stable when its spectral
radius is below 1 (tests/msbs/test_step.py checks A against central differences of
`Loop.step` itself). Using the real step functions rather than a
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
from typing import Literal

import numpy as np

from msbs.control.dfcf import ControllerSettings, DfcfController
from msbs.control.oracle import ORACLE, OracleEstimator, is_oracle
from msbs.estimation.estimators import Estimator, EstimatorSettings, make_estimator
from msbs.loop.step import Controls, Loop, PlantSide
from msbs.plant.force import PlantModel
from msbs.plant.model import Plant, PlantSettings

_EPS = 1e-9
# Input step of the disturbance differences [N]: 1e-9 N would move x by ~4e-15 m in a
# step, near the rounding of x = 0.12 m; 1e-6 N is still deep in the linear range.
_EPS_F = 1e-6


Params = Mapping[str, object]
StateSpace = tuple[np.ndarray, np.ndarray, np.ndarray]


class _Cores:
    """The loop of `msbs.loop.step` (`Loop.step`, the one definition of a period) with
    ideal sensors, at rest at the controller's target, with each block's own values:
    the plant's physics, the estimator's and the controller's models of it may differ
    (each node holds its own). `f_in` is the disturbance input of the next step."""

    def __init__(
        self,
        plant: PlantSettings,
        estimator: EstimatorSettings | Literal["oracle"],
        controller: ControllerSettings,
    ) -> None:
        true = Plant(plant)
        true.reset(controller.gains.target)  # at the equilibrium: at rest at the target
        self.f_in = 0.0
        # The oracle's estimate is the true input (stateless: nothing to restore).
        est: Estimator | OracleEstimator = (
            make_estimator(estimator)
            if isinstance(estimator, EstimatorSettings)
            else OracleEstimator(self._truth, true.dt)
        )
        ctl = DfcfController(controller)
        ctl.excitation = None  # an added test signal is no part of the dynamics
        # Ideal sensors: noise, quantisation and dropouts have no small-signal model.
        self.loop = Loop(PlantSide(true), Controls(est, ctl))

    def _truth(self, _t: float) -> float:
        return self.f_in

    def step(self) -> None:
        """One control period of `Loop.step` with the disturbance `f_in`."""
        self.loop.step(self.f_in)

    def refs(self) -> list[tuple[object, str]]:
        """Every dynamic state of the loop, as (object, attribute); the plant's x first."""
        return state_refs(self.loop)


def state_refs(loop: Loop) -> list[tuple[object, str]]:
    """Every dynamic state of `loop` (what one `Loop.step` reads and writes), as
    (object, attribute), in ClosedLoop's state order: the plant's x, v, I, the
    controller's integral, last position and filtered velocity, the held estimate, then
    the estimator's states (none for the oracle)."""
    plant, controls = loop.plant, loop.controls
    pid = controls.controller.loop
    est = controls.estimator
    out: list[tuple[object, str]] = [
        (plant, "x"),
        (plant, "v"),
        (plant, "i"),
        (pid, "integral"),
        (pid, "y_prev"),
        (pid.vel, "y"),
        (controls, "f_hat"),
    ]
    if isinstance(est, Estimator):  # each estimator names its own states (Estimator.states)
        out += est.states()
    return out


def _state(refs: list[tuple[object, str]]) -> list[float]:
    return [getattr(o, n) for o, n in refs]


def _restore(refs: list[tuple[object, str]], x: list[float]) -> None:
    for (o, n), v in zip(refs, x, strict=True):
        setattr(o, n, v)


class ClosedLoop:
    """The sampled closed loop of plant, estimator and controller, linearised at the
    controller's target: the small-signal model a control engineer analyses.

    `plant` is the true plant (Eqs. 10-14); `estimator` the disturbance estimator (the
    TD chain of Eqs. 19-24 or the LESO) or ``"oracle"`` (msbs.control.oracle: the true
    disturbance one sample late); `controller` the double loop (Eq. 16) with its
    compensation (Eq. 25). The estimate reaches the controller one sample late, as in the
    graph. The model is that of the very step that runs (`msbs.loop.step.Loop.step`,
    with ideal sensors), by finite differences about the equilibrium at rest at the
    target (module docstring), so it cannot drift from the code; it is computed once, on
    first use (the settings are frozen).

    State vector: the plant's x, v, I, the controller's integral, last position and
    filtered velocity, the held estimate, then the estimator's states."""

    def __init__(
        self,
        plant: PlantSettings,
        estimator: EstimatorSettings | Literal["oracle"],
        controller: ControllerSettings,
    ) -> None:
        self.plant = plant
        self.estimator = estimator
        self.controller = controller
        self._model: StateSpace | None = None

    @classmethod
    def from_values(
        cls, p: Params, estimator: Params | None = None, controller: Params | None = None
    ) -> ClosedLoop:
        """From flat values: `p` holds the plant's, and the estimator's and controller's
        unless they are given apart (as the loop nodes do: each has its own model);
        ``p["controller"] == "oracle"`` (msbs.loop.simulator.settings) for the oracle."""
        est = p if estimator is None else estimator
        return cls(
            PlantSettings.from_values(p),
            ORACLE if is_oracle(est) else EstimatorSettings.from_values(est),
            ControllerSettings.from_values(p if controller is None else controller),
        )

    def state_space(self) -> StateSpace:
        """(A, B, C) of the sampled loop at the target: x(k+1) = A x(k) + B f_d(k), f_d
        in N held over the period (as the plant applies it), the rod position x = C x(k)
        in m (C picks the plant's x)."""
        if self._model is None:
            self._model = self._linearise()
        return self._model

    def jacobian(self) -> np.ndarray:
        """A: the Jacobian of the one-step map of the loop's state at the target."""
        return self.state_space()[0]

    def eigenvalues(self) -> np.ndarray:
        """The eigenvalues of A (the sampled loop's poles, in the z-plane)."""
        return np.linalg.eigvals(self.jacobian())

    def spectral_radius(self) -> float:
        """Largest |eigenvalue| of A: below 1 the loop is small-signal stable (the
        paper's Fig. 8 k_m = 105 V/N case is above 1)."""
        return float(np.max(np.abs(self.eigenvalues())))

    def frequency_response(self, freqs_hz: Sequence[float]) -> np.ndarray:
        """Complex disturbance-to-position response x/f_d [m/N] at each frequency [Hz]:
        C (zI - A)^-1 B at z = exp(j 2 pi f T_s), for f_d held over each period (as the
        plant applies it) and x sampled at the period's start."""
        a, b, c = self.state_space()
        dt = self.plant.control_period
        eye = np.eye(a.shape[0])
        out = np.empty(len(freqs_hz), dtype=complex)
        for k, f in enumerate(freqs_hz):
            z = np.exp(2j * np.pi * float(f) * dt)
            out[k] = (c @ np.linalg.solve(z * eye - a, b))[0, 0]
        return out

    def target_margin(self) -> tuple[float, float]:
        """The targets that keep the whole rod between the coil planes: [l1/2, d - l1/2]
        of the controller's model."""
        return _margin(self.controller.model)

    def check(self) -> str | None:
        """None when the target keeps the rod in the gap and the loop is small-signal
        stable, else the reason (the whole-loop check of the nodes)."""
        return _target_reason(self.controller) or _stability_reason(self)

    def _linearise(self) -> StateSpace:
        loop = _Cores(self.plant, self.estimator, self.controller)
        for _ in range(3):  # prime the filters at the equilibrium
            loop.step()
        refs = loop.refs()
        x0 = _state(refs)
        n = len(x0)
        # Row j < n: one step after perturbing state j; row n: from the equilibrium
        # itself; row n + 1: with the disturbance input perturbed.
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


def _margin(model: PlantModel) -> tuple[float, float]:
    half = 0.5 * model.rod_length
    return half, model.coil_distance - half


def _target_reason(controller: ControllerSettings) -> str | None:
    model = controller.model
    lo, hi = _margin(model)
    r = controller.gains.target
    if not lo <= r <= hi:
        return (
            f"target={r:g} m leaves no margin from the gap ends: allowed [{lo:g}, {hi:g}] m "
            f"(half the rod length l1 from coil 0 at 0 and coil 9 at "
            f"{model.coil_distance:g} m)"
        )
    return None


def _stability_reason(loop: ClosedLoop) -> str | None:
    rho = loop.spectral_radius()
    if not rho < 1.0:
        return (
            f"the closed loop would be unstable (spectral radius {rho:.4f} >= 1 "
            f"at the target {loop.controller.gains.target:g} m)"
        )
    return None


def linearise(
    p: Params, estimator: Params | None = None, controller: Params | None = None
) -> StateSpace:
    """(A, B, C) of the sampled loop at the target (ClosedLoop.state_space) from flat
    values, the blocks' as in ClosedLoop.from_values."""
    return ClosedLoop.from_values(p, estimator, controller).state_space()


def spectral_radius(
    p: Params, estimator: Params | None = None, controller: Params | None = None
) -> float:
    """Largest |eigenvalue| of the loop linearised at the target (< 1: stable); the
    blocks' values as in ClosedLoop.from_values."""
    return ClosedLoop.from_values(p, estimator, controller).spectral_radius()


def frequency_response(p: Params, freqs_hz: Sequence[float]) -> np.ndarray:
    """x/f_d [m/N] of the linearised loop at each frequency (ClosedLoop.frequency_response),
    every block with the values `p`."""
    return ClosedLoop.from_values(p).frequency_response(freqs_hz)


def check_target(p: Params) -> str | None:
    """None when the target keeps the rod between the coils, else the reason."""
    return _target_reason(ControllerSettings.from_values(p))


def check_stable(
    p: Params, estimator: Params | None = None, controller: Params | None = None
) -> str | None:
    """None when the loop with parameters `p` (see ClosedLoop.from_values) is stable,
    else the reason."""
    return _stability_reason(ClosedLoop.from_values(p, estimator, controller))


def check_loop(
    p: Params, estimator: Params | None = None, controller: Params | None = None
) -> str | None:
    """The whole loop's check: the target margin, then small-signal stability."""
    return check_target(p if controller is None else controller) or check_stable(
        p, estimator, controller
    )
