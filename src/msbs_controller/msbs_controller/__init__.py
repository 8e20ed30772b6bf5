"""The node `dfcf_controller` (controller_node). The controllers it runs are the pure
library's (msbs.control), checked by the whole-loop check (msbs.loop.check).
"""
