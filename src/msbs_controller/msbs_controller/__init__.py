"""DFCF position controller of the MSBS axial axis."""
