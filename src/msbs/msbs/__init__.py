"""msbs: the pure library of the MSBS (no rclpy, no ROS messages; numpy, scipy, yaml).

The loop's one home: what a control engineer uses like python-control, and what every node
runs and reads its definitions from. By role:

- `params`: ParamSpec / ParamTable (one definition per parameter: name, unit, default per
  preset, range), the shared tables (plant, sensors, disturbance, loop, calibration) and
  `Settings`, the base of the typed, frozen settings objects built from them;
- `plant`: the rod and its coil (Eqs. 10-14), the force law g(x) (Eqs. 1-9), a measured
  g(x), the sensors and the disturbances;
- `estimation`: the paper's TD estimator (Eqs. 19-24) and the LESO;
- `control`: the double loop (Eq. 16), DFCF (Eq. 25) and the oracle;
- `loop`: the lockstep sequencing, the offline simulator, the whole loop linearised and
  its check;
- `analysis`: the metrics, frequency responses, identification, the balance's accuracy;
- `balance`: the measured aerodynamic force;
- `sixdof`: the ten-coil, six-degree-of-freedom system (docs/model-6dof.md);
- `runtime`: real-time helpers (scheduling, timing, the sample-index gate, the coil guard);
- `filters`: the first-order low-pass; `topics`: the loop's topic names and links.

Layer rule (docs/architecture.md, checked by tests/workspace/test_architecture.py): this
package imports only the standard library, numpy, scipy and yaml (the calibration file).
"""

from msbs.filters import LowPass
from msbs.loop.lockstep import Sequencer, Stepper
from msbs.params import (
    CALIBRATION_PARAMS,
    DISTURBANCE_PARAMS,
    GATE_PARAMS,
    LOOP_PARAMS,
    MODEL_PARAMS,
    PLANT_PARAMS,
    SENSOR_PARAMS,
    ParamError,
    ParamSpec,
    ParamTable,
    Settings,
    Value,
    spec,
)
from msbs.plant.calibration import Calibration, CalibrationError
from msbs.plant.force import ForceLaw, PlantModel
from msbs.runtime.sample_index import IndexGate
from msbs.runtime.timing import Latency, LoopStats, Ticker

__all__ = [
    "CALIBRATION_PARAMS",
    "DISTURBANCE_PARAMS",
    "GATE_PARAMS",
    "LOOP_PARAMS",
    "MODEL_PARAMS",
    "PLANT_PARAMS",
    "SENSOR_PARAMS",
    "Calibration",
    "CalibrationError",
    "ForceLaw",
    "IndexGate",
    "Latency",
    "LoopStats",
    "LowPass",
    "ParamError",
    "ParamSpec",
    "ParamTable",
    "PlantModel",
    "Sequencer",
    "Settings",
    "Stepper",
    "Ticker",
    "Value",
    "spec",
]
