"""The nodes of the MSBS axial axis's plant side: `plant_sim` (plant_node) and `ccd_sensor`
(ccd_node). The models they run are the pure library's (msbs.plant).
"""
