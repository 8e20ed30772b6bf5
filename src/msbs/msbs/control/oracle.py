"""The oracle: the bound on disturbance rejection that this sensor and actuator allow.

No estimator can know f_d(k) when u(k) is computed from sample k: in the loop's timing
the controller gets the estimate computed from sample k-1 (msbs.loop.simulator), so
the best an estimator can ever deliver is the true disturbance of the sample before,
f_d(k-1). The oracle is exactly that perfect estimator in front of our best controller
(`leso` in msbs.control.params.CONTROLLERS): the same position gains, current loop,
voltage and current limits, and the same sensor noise on the position and current
feedback, with current compensation at full cancellation (i_ref += f_d(k-1) / g(y),
dfcf.py). A controller's swing divided by the oracle's says how much of its residual is
its estimator's fault; the oracle's own swing is what the one-sample delay, the coil's
slew rate (u_max / L) and the sensor noise leave whatever the estimator.

The oracle needs the true disturbance, so it exists only where that is known: the
offline simulator (`msbs sim --controller oracle`) and the linearised loop
(stability.py), not the ROS graph.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

# Its `--controller` mode is the one list's entry `oracle` (msbs.control.params.CONTROLLERS,
# offline: only the offline loop knows the true disturbance).
from msbs.control.params import ORACLE

__all__ = ["ORACLE", "OracleEstimator", "is_oracle"]


class OracleEstimator:
    """Reports the true disturbance of each sample: f_d(k) from sample k, which the
    controller then uses at step k+1, exactly as it uses a real estimate.

    `truth(t)` is the disturbance applied over the period that starts at t = k T_s (the
    simulator's profile); the interface is the estimators' (msbs.estimation.estimators).
    """

    name = ORACLE

    def __init__(self, truth: Callable[[float], float], dt: float) -> None:
        self.truth = truth
        self.dt = dt
        self.k = 0
        self.disturbance = 0.0
        self.valid = False

    def update(self, y: float, current: float, y_valid: bool = True, i_valid: bool = True) -> float:
        """Take sample k (its values and flags are not needed: the estimators' signature,
        msbs.control.dfcf); returns f_d(k) [N]."""
        f = float(self.truth(self.k * self.dt))
        self.k += 1
        if not math.isfinite(f):
            raise ValueError(f"true disturbance at step {self.k - 1} is not finite: {f!r}")
        self.disturbance = f
        self.valid = True
        return f


def is_oracle(p: Mapping[str, object]) -> bool:
    """True when a settings mapping (msbs.loop.simulator.settings) asks for the oracle."""
    return p.get("controller") == ORACLE
