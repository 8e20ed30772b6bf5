"""The balance of the MSBS: the measured aerodynamic force, its filter and its quality."""
