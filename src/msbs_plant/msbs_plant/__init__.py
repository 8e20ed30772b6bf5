"""Plant of the MSBS axial axis: simulator, sensors, hardware bridge, rig emulator."""
