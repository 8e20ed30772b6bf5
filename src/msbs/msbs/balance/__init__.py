"""The balance, pure: the measured aerodynamic force, its filter and its quality
(`model`), the filter span it shares with the 6-DOF balance (msbs.sixdof.balance): its
samples' sequencing, gap bridging and withheld readings (`span`), and its parameter table
(`params`). The node over it is in msbs_balance.
"""
