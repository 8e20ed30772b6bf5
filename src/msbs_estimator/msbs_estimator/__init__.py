"""Disturbance estimator of the MSBS axial axis (tracking differentiator or ESO), and its
node `disturbance_estimator`.

The pure cores, usable without ROS: `make_estimator(EstimatorSettings...)` gives the
paper's `TdEstimator` (Eqs. 19-24) or the `LesoEstimator`; `TrackingDifferentiator` and
`fhan` are Han's TD (Eqs. 19-20).
"""

from msbs_estimator.estimators import (
    Estimator,
    EstimatorSettings,
    LesoEstimator,
    TdEstimator,
    make_estimator,
)
from msbs_estimator.params import ESTIMATOR_PARAMS
from msbs_estimator.td import TrackingDifferentiator, fhan

__all__ = [
    "ESTIMATOR_PARAMS",
    "Estimator",
    "EstimatorSettings",
    "LesoEstimator",
    "TdEstimator",
    "TrackingDifferentiator",
    "fhan",
    "make_estimator",
]
