"""msbs_core: the pure layer under every msbs package (no rclpy, no ROS messages).

What a control engineer uses without ROS, and what every node reads its definitions from:

- `params`: ParamSpec / ParamTable (one definition per parameter: name, unit, default per
  preset, range), the shared tables (plant, sensors, disturbance, loop, calibration) and
  `Settings`, the base of the cores' typed, frozen value objects built from them;
- `force`: the coil force law g(x) of the model (Eqs. 1-9) and `PlantModel`, the model a
  block carries; `calibration`: a measured g(x);
- `filters`: the first-order low-pass of the controller and the estimators;
- `lockstep`: the deterministic lockstep sequencing of every loop node;
- `sample_index`: the real-time sample-index gate (duplicates, jumps, resyncs);
- `timing`: loop statistics, latency histograms, the steady ticker;
- `realtime`: SCHED_FIFO, locked memory and cpu_dma_latency for a loop process;
- `topics`: the loop's topic names, its links and the start-up check on real matches.

Layer rule (docs/architecture.md, checked by tests/workspace/test_architecture.py): this package
imports only the standard library, numpy, scipy and yaml (the calibration file).
"""

from msbs_core.calibration import Calibration, CalibrationError
from msbs_core.filters import LowPass
from msbs_core.force import ForceLaw, PlantModel
from msbs_core.lockstep import Sequencer, Stepper
from msbs_core.params import (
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
from msbs_core.sample_index import IndexGate
from msbs_core.timing import Latency, LoopStats, Ticker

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
