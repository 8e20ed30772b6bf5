"""The live view's parameters (the `live_view` node, msbs_bringup.live_view_node), in a
module of their own without rclpy, so `msbs run --live` takes its default port from the
one definition while `msbs --help` stays fast."""

from __future__ import annotations

from msbs.params import ParamTable, spec

__all__ = ["LIVE_PARAMS"]

LIVE_PARAMS = ParamTable(
    (
        spec(
            "rate_hz",
            "Hz",
            50.0,
            1.0,
            200.0,
            "messages a second on each live channel (the newest of each topic per tick): a "
            "screen's rate, not the loop's 2 kHz; changeable while running",
        ),
        spec(
            "port",
            "",
            8765,
            0,
            65535,
            "TCP port of the Foxglove WebSocket server (8765: Foxglove's default; 0: any "
            "free port, logged at start-up); fixed after start-up",
        ),
        spec(
            "host",
            "",
            "127.0.0.1",
            None,
            None,
            "address the server listens on (127.0.0.1: this machine only; 0.0.0.0 lets "
            "other machines connect, with no authentication); fixed after start-up",
        ),
        spec(
            "dof",
            "",
            1,
            1,
            6,
            "which loop's topics are served: 1 the one-axis loop's, 6 the 6-DOF loop's "
            "(/msbs/sixdof/*; `msbs run --dof 6 --live` sets it); fixed after start-up",
        ),
    )
)
