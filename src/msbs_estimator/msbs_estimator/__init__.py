"""Disturbance estimator of the MSBS axial axis (tracking differentiator or ESO)."""
