"""The node `balance` (balance_node).

The balance it runs is the pure library's (msbs.balance).
"""
