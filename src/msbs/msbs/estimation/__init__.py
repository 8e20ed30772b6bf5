"""The disturbance estimators, pure: `make_estimator(EstimatorSettings...)` gives the
paper's `TdEstimator` (Eqs. 19-24) or the `LesoEstimator`; `TrackingDifferentiator` and
`fhan` are Han's TD (Eqs. 19-20). The node over them is in msbs_estimator.
"""

from msbs.estimation.estimators import (
    Estimator,
    EstimatorSettings,
    LesoEstimator,
    TdEstimator,
    make_estimator,
)
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.estimation.td import TrackingDifferentiator, fhan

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
