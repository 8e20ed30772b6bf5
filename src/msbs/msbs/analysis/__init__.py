"""Offline analysis, pure: the run metrics (`metrics`), the frequency responses
(`frequency`), the identification of g(x) and the coil from a run (`identify`) and the
balance's accuracy table (`balance_accuracy`).
"""
