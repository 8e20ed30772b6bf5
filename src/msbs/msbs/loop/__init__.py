"""The loop's home, pure: how the plant, the sensor, the estimator and the controller are
put together and stepped.

- `lockstep`: the deterministic sequencing (`Sequencer`, `Stepper`) every loop node uses;
- `simulator`: `simulate` (the offline loop `msbs sim` runs) and `settings`;
- `stability`: the whole loop linearised at the target (`ClosedLoop`: `jacobian()`,
  `eigenvalues()`, `spectral_radius()`, `frequency_response()`);
- `check`: the whole-loop parameter check every loop node runs on its values.
"""

from msbs.loop.lockstep import Sequencer, Stepper
from msbs.loop.stability import ClosedLoop

__all__ = ["ClosedLoop", "Sequencer", "Stepper"]
