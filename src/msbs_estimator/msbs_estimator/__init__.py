"""The node `disturbance_estimator` (estimator_node). The estimators it runs are the pure
library's (msbs.estimation).
"""
