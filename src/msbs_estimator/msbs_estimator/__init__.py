"""Disturbance estimator of the MSBS axial axis (tracking differentiator of the paper, or an extended state observer)."""
