"""The disturbance estimators, pure: `make_estimator(EstimatorSettings...)` gives the
estimator of the one list ESTIMATORS the settings name: the paper's `TdEstimator` (Eqs.
19-24) or the `LesoEstimator`; `TrackingDifferentiator` and
`fhan` are Han's TD (Eqs. 19-20). The node over them is in msbs_estimator.
"""

from msbs.estimation.estimators import (
    Estimator,
    EstimatorSettings,
    LesoEstimator,
    TdEstimator,
    estimator_class,
    make_estimator,
)
from msbs.estimation.params import ESTIMATOR_PARAMS, ESTIMATORS, EstimatorKind
from msbs.estimation.td import TrackingDifferentiator, fhan

__all__ = [
    "ESTIMATORS",
    "ESTIMATOR_PARAMS",
    "Estimator",
    "EstimatorKind",
    "EstimatorSettings",
    "LesoEstimator",
    "TdEstimator",
    "TrackingDifferentiator",
    "estimator_class",
    "fhan",
    "make_estimator",
]
