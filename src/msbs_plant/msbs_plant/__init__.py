"""Plant of the MSBS axial axis."""
