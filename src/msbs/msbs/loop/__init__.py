"""The loop's home, pure: how the plant, the sensor, the estimator and the controller are
put together and stepped.

- `step`: the loop's one definition of a control period (`Loop.step`: sample, command
  with the estimate of the period before, estimate, zero-order hold; its halves
  `PlantSide` and `Controls`; `LAGS`, the same timing per input channel);
- `lockstep`: the deterministic sequencing (`Sequencer`, `Stepper`) every loop node uses;
- `simulator`: `simulate` (the offline loop `msbs sim` runs: `Loop.step` per period),
  `settings` (a run's values) and `SimResult` (its series and `metrics()`);
- `stability`: `Loop.step` linearised at the target (`ClosedLoop`: `jacobian()`,
  `eigenvalues()`, `spectral_radius()`, `frequency_response()`);
- `check`: the whole-loop parameter check every loop node runs on its values.
"""

from msbs.loop.lockstep import Sequencer, Stepper
from msbs.loop.simulator import SimResult, settings, simulate
from msbs.loop.stability import ClosedLoop
from msbs.loop.step import LAGS, Controls, Loop, Period, PlantSide

__all__ = [
    "LAGS",
    "ClosedLoop",
    "Controls",
    "Loop",
    "Period",
    "PlantSide",
    "Sequencer",
    "SimResult",
    "Stepper",
    "settings",
    "simulate",
]
