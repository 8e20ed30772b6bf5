"""The balance, pure: the measured aerodynamic force, its filter and its quality
(`model`) and its parameter table (`params`). The node over it is in msbs_balance.
"""
